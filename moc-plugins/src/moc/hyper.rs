//! The generator of the Base-RNNs' weights: the Hyper-RNN, a HyperLSTM (Ha et al.,
//! HyperNetworks, 2017) whose output `z` is projected into each module's Base-RNN parameters
//! `theta_b^k = <W_z^k, z>`; or, for the "independent curricula" ablation, one trainable
//! `theta_b^k` per module.
//!
//! Per row (one row per module k x generation), with input `I = [s_final, target, one-hot(k)]`:
//! ```text
//! hyper cell:  [i^,f^,g^,o^] = W^_x [I, h] + W^_h h^ + b^        (standard LSTM, small)
//!              c^' = s(f^) c^ + s(i^) tanh(g^),  h^' = s(o^) tanh(c^')
//! embeddings:  z_x = W_zx h^' + b_zx,  z_h = W_zh h^' + b_zh,  z_b = W_zb h^' + b_zb
//! main cell:   [i,f,g,o] = d_x(z_x) * (W_x I + b_x) + d_h(z_h) * (W_h h + b_h) + d_b(z_b)
//!              (d(z) = W_d z + b_d scales the gate rows)
//!              c' = s(f) c + s(i) tanh(g),  h' = s(o) tanh(c')
//! module k:    theta_b^k = W_z^k h' + b_z^k
//! ```
//! The parameters live in [`Params`]. The rollout's generations and the outer step run the
//! float form (`hyper/float.rs`, with its hand-written backward); [`Generator::thetas`] on
//! tensors of the parameters is the autodiff reference the float form is tested against.

mod float;

pub use float::GeneratorTape;
use moc_api::backend::Tensor;
use moc_api::burn::tensor::activation::sigmoid;
use rand::Rng;

use super::params::Params;

/// Sizes of a [`HyperRnn`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HyperSizes {
    /// Input size `|I|`.
    pub input: usize,
    /// Hyper cell hidden size.
    pub hyper_hidden: usize,
    /// Main cell hidden size (the size of `z`).
    pub hidden: usize,
    /// Size of the weight-scaling embeddings.
    pub embedding: usize,
    /// Scale of the initial head weights.
    pub head_scale: f32,
}

/// Recurrent state of the Hyper-RNN for a batch of rows, each `[R, n]`.
#[derive(Clone, Debug)]
pub struct HyperState {
    /// Hyper cell `(h^, c^)`.
    pub hyper: (Tensor<2>, Tensor<2>),
    /// Main cell `(h, c)`.
    pub main: (Tensor<2>, Tensor<2>),
}

/// A linear layer's `(weight, bias)` indices in [`Params`].
type Lin = (usize, usize);

fn linear(p: &[Tensor<2>], (w, b): Lin, x: Tensor<2>) -> Tensor<2> {
    x.matmul(p[w].clone()) + p[b].clone()
}

fn lstm_update(gates: Tensor<2>, c: Tensor<2>, n: usize) -> (Tensor<2>, Tensor<2>) {
    let b = gates.dims()[0];
    let chunk = |k: usize| gates.clone().slice([0..b, k * n..(k + 1) * n]);
    let (i, f, g, o) = (
        sigmoid(chunk(0)),
        sigmoid(chunk(1)),
        chunk(2).tanh(),
        sigmoid(chunk(3)),
    );
    let c_next = f * c + i * g;
    let h_next = o * c_next.clone().tanh();
    (h_next, c_next)
}

/// The HyperLSTM with one output head per module (indices of its tensors in [`Params`]).
#[derive(Clone, Debug)]
pub struct HyperRnn {
    /// Sizes.
    pub sizes: HyperSizes,
    hyper_x: Lin,
    hyper_h: Lin,
    z_x: Lin,
    z_h: Lin,
    z_b: Lin,
    d_x: Lin,
    d_h: Lin,
    d_b: Lin,
    main_x: Lin,
    main_h: Lin,
    heads: Vec<Lin>,
}

impl HyperRnn {
    /// Adds a HyperLSTM emitting `param_counts[k]` parameters for module `k` to `params`.
    /// Head weights are drawn in `+-head_scale / sqrt(hidden)` so the generated Base-RNNs
    /// start small (their tanh units unsaturated).
    fn new(
        rng: &mut impl Rng,
        sizes: HyperSizes,
        param_counts: &[usize],
        params: &mut Params,
    ) -> Self {
        let HyperSizes {
            input,
            hyper_hidden: hh,
            hidden: h,
            embedding: e,
            head_scale,
        } = sizes;
        let mut lin = |name: &str, i, o| params.add_linear(rng, name, i, o);
        let me = Self {
            sizes,
            hyper_x: lin("hyper_x", input + h, 4 * hh),
            hyper_h: lin("hyper_h", hh, 4 * hh),
            z_x: lin("z_x", hh, e),
            z_h: lin("z_h", hh, e),
            z_b: lin("z_b", hh, e),
            d_x: lin("d_x", e, 4 * h),
            d_h: lin("d_h", e, 4 * h),
            d_b: lin("d_b", e, 4 * h),
            main_x: lin("main_x", input, 4 * h),
            main_h: lin("main_h", h, 4 * h),
            heads: vec![],
        };
        let bound = head_scale / (h as f32).sqrt();
        let heads = param_counts
            .iter()
            .enumerate()
            .map(|(k, &n)| params.add_linear_with_bound(rng, &format!("head[{k}]"), h, n, bound))
            .collect();
        Self { heads, ..me }
    }

    /// One step for a batch of rows: the main output `z = h'` and the new state.
    fn step(
        &self,
        p: &[Tensor<2>],
        input: Tensor<2>,
        state: HyperState,
    ) -> (Tensor<2>, HyperState) {
        let (hh, h_dim) = (self.sizes.hyper_hidden, self.sizes.hidden);
        let (h_hat, c_hat) = state.hyper;
        let (h, c) = state.main;
        let hyper_in = Tensor::cat(vec![input.clone(), h.clone()], 1);
        let hyper_gates = linear(p, self.hyper_x, hyper_in) + linear(p, self.hyper_h, h_hat);
        let (h_hat, c_hat) = lstm_update(hyper_gates, c_hat, hh);
        let scale_x = linear(p, self.d_x, linear(p, self.z_x, h_hat.clone()));
        let scale_h = linear(p, self.d_h, linear(p, self.z_h, h_hat.clone()));
        let bias = linear(p, self.d_b, linear(p, self.z_b, h_hat.clone()));
        let gates =
            scale_x * linear(p, self.main_x, input) + scale_h * linear(p, self.main_h, h) + bias;
        let (h, c) = lstm_update(gates, c, h_dim);
        (
            h.clone(),
            HyperState {
                hyper: (h_hat, c_hat),
                main: (h, c),
            },
        )
    }
}

/// What generates `theta_b`.
#[derive(Clone, Debug)]
pub enum Generator {
    /// The shared Hyper-RNN.
    Hyper(HyperRnn),
    /// Independent curricula: module `k` owns `theta_b^k` (index in [`Params`]), shared by
    /// the env copies, with no Hyper-RNN.
    Independent(Vec<usize>),
}

impl Generator {
    /// The Hyper-RNN (or the independent parameters) for modules with `param_counts[k]`
    /// generated parameters each, and its freshly drawn parameters.
    pub fn new(
        rng: &mut impl Rng,
        hyper: Option<HyperSizes>,
        independent_scale: f32,
        param_counts: &[usize],
    ) -> (Self, Params) {
        let mut params = Params::new();
        let generator = match hyper {
            Some(sizes) => Generator::Hyper(HyperRnn::new(rng, sizes, param_counts, &mut params)),
            None => Generator::Independent(
                param_counts
                    .iter()
                    .enumerate()
                    .map(|(k, &n)| {
                        params.add_uniform(rng, format!("theta[{k}]"), [1, n], independent_scale)
                    })
                    .collect(),
            ),
        };
        (generator, params)
    }

    /// Values of one row of recurrent state (`[h^, c^, h, c]`); 0 without a Hyper-RNN.
    pub fn state_width(&self) -> usize {
        match self {
            Generator::Hyper(h) => 2 * h.sizes.hyper_hidden + 2 * h.sizes.hidden,
            Generator::Independent(_) => 0,
        }
    }

    /// `theta_b` of every module for `g` generations, `[g, P_k]` each, and the next recurrent
    /// state. `input [n_mod * g, |I|]` and the state's rows are module-major (`k * g + j`).
    pub fn thetas(
        &self,
        p: &[Tensor<2>],
        input: Tensor<2>,
        state: Option<HyperState>,
        g: usize,
    ) -> (Vec<Tensor<2>>, Option<HyperState>) {
        match self {
            Generator::Hyper(h) => {
                let state = state.expect("a Hyper-RNN generation has a recurrent state");
                let (z, next) = h.step(p, input, state);
                let d = z.dims()[1];
                let thetas = h
                    .heads
                    .iter()
                    .enumerate()
                    .map(|(k, &head)| linear(p, head, z.clone().slice([k * g..(k + 1) * g, 0..d])))
                    .collect();
                (thetas, Some(next))
            }
            Generator::Independent(idx) => (
                idx.iter().map(|&i| p[i].clone().repeat_dim(0, g)).collect(),
                None,
            ),
        }
    }

    /// Splits flat state rows (`[h^, c^, h, c]` each) into a [`HyperState`].
    pub fn state_from_rows(
        &self,
        rows: Vec<f32>,
        n_rows: usize,
        device: &moc_api::backend::Device,
    ) -> Option<HyperState> {
        let Generator::Hyper(h) = self else {
            return None;
        };
        let (hh, hd) = (h.sizes.hyper_hidden, h.sizes.hidden);
        let all = moc_api::backend::tensor2(rows, n_rows, 2 * hh + 2 * hd, device);
        let part = |a: usize, b: usize| all.clone().slice([0..n_rows, a..b]);
        Some(HyperState {
            hyper: (part(0, hh), part(hh, 2 * hh)),
            main: (
                part(2 * hh, 2 * hh + hd),
                part(2 * hh + hd, 2 * hh + 2 * hd),
            ),
        })
    }

    /// The inverse of [`Generator::state_from_rows`].
    pub fn state_to_rows(state: HyperState) -> Vec<f32> {
        let HyperState { hyper, main } = state;
        moc_api::backend::to_vec(Tensor::cat(vec![hyper.0, hyper.1, main.0, main.1], 1))
    }
}
