//! The Hyper-RNN: a HyperLSTM (Ha et al., HyperNetworks, 2017) whose output `z` is projected
//! into each curriculum module's Base-RNN parameters, `theta_b = <W_z, z>`.
//!
//! Per row (one row per module x env copy), with input `I = [s_final, role one-hot]`:
//! ```text
//! hyper cell:  [i^,f^,g^,o^] = W^_x [I, h] + W^_h h^ + b^        (standard LSTM, small)
//!              c^' = s(f^) c^ + s(i^) tanh(g^),  h^' = s(o^) tanh(c^')
//! embeddings:  z_x = W_zx h^',  z_h = W_zh h^',  z_b = W_zb h^'
//! main cell:   [i,f,g,o] = d(z_x) * (W_x I) + d(z_h) * (W_h h) + b(z_b)   (d(z) = W_d z scales rows)
//!              c' = s(f) c + s(i) tanh(g),  h' = s(o) tanh(c')
//! module k:    theta_b^k = W_z^k h' + b_z^k
//! ```

use burn::module::Module;
use burn::nn::Linear;
use burn::tensor::activation::sigmoid;
use moc_api::backend::{Device, Tensor, seeded_linear, seeded_linear_with_bound};
use rand::Rng;

/// Recurrent state of the Hyper-RNN for a batch of rows.
#[derive(Clone, Debug)]
pub struct HyperState {
    /// Hyper cell `(h^, c^)`, `[B, hyper_hidden]`.
    pub hyper: (Tensor<2>, Tensor<2>),
    /// Main cell `(h, c)`, `[B, hidden]`.
    pub main: (Tensor<2>, Tensor<2>),
}

impl HyperState {
    /// Zero state for `rows` rows.
    pub fn zeros(rows: usize, hyper_hidden: usize, hidden: usize, device: &Device) -> Self {
        let z = |n| Tensor::zeros([rows, n], device);
        Self {
            hyper: (z(hyper_hidden), z(hyper_hidden)),
            main: (z(hidden), z(hidden)),
        }
    }

    /// The same values, cut from the autodiff graph (truncated BPTT between outer episodes).
    pub fn detached(&self) -> Self {
        Self {
            hyper: (self.hyper.0.clone().detach(), self.hyper.1.clone().detach()),
            main: (self.main.0.clone().detach(), self.main.1.clone().detach()),
        }
    }
}

/// Sizes of a [`HyperRnn`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HyperSizes {
    /// Input size (observation + one-hot).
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

/// The HyperLSTM with one output head per curriculum module.
#[derive(Module, Debug)]
pub struct HyperRnn {
    hyper_x: Linear,
    hyper_h: Linear,
    z_x: Linear,
    z_h: Linear,
    z_b: Linear,
    d_x: Linear,
    d_h: Linear,
    d_b: Linear,
    main_x: Linear,
    main_h: Linear,
    heads: Vec<Linear>,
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

impl HyperRnn {
    /// A HyperLSTM for inputs of size `input`, emitting `param_counts[k]` parameters for
    /// module `k`. Head weights are drawn in `+-head_scale / sqrt(hidden)` so the generated
    /// Base-RNNs start small (their tanh units unsaturated).
    pub fn new(
        rng: &mut impl Rng,
        sizes: HyperSizes,
        param_counts: &[usize],
        device: &Device,
    ) -> Self {
        let HyperSizes {
            input,
            hyper_hidden,
            hidden,
            embedding,
            head_scale,
        } = sizes;
        let (hh, h, e) = (hyper_hidden, hidden, embedding);
        let head_bound = head_scale / (h as f32).sqrt();
        Self {
            hyper_x: seeded_linear(rng, input + h, 4 * hh, device),
            hyper_h: seeded_linear(rng, hh, 4 * hh, device),
            z_x: seeded_linear(rng, hh, e, device),
            z_h: seeded_linear(rng, hh, e, device),
            z_b: seeded_linear(rng, hh, e, device),
            d_x: seeded_linear(rng, e, 4 * h, device),
            d_h: seeded_linear(rng, e, 4 * h, device),
            d_b: seeded_linear(rng, e, 4 * h, device),
            main_x: seeded_linear(rng, input, 4 * h, device),
            main_h: seeded_linear(rng, h, 4 * h, device),
            heads: param_counts
                .iter()
                .map(|&p| seeded_linear_with_bound(rng, h, p, head_bound, head_bound, device))
                .collect(),
        }
    }

    /// One step for a batch of rows: returns the main output `z = h'` and the new state.
    pub fn step(&self, input: Tensor<2>, state: &HyperState) -> (Tensor<2>, HyperState) {
        let hh = self.hyper_h.weight.dims()[0];
        let h_dim = self.main_h.weight.dims()[0];
        let (h_hat, c_hat) = state.hyper.clone();
        let (h, c) = state.main.clone();
        let hyper_in = Tensor::cat(vec![input.clone(), h.clone()], 1);
        let hyper_gates = self.hyper_x.forward(hyper_in) + self.hyper_h.forward(h_hat);
        let (h_hat, c_hat) = lstm_update(hyper_gates, c_hat, hh);
        let scale_x = self.d_x.forward(self.z_x.forward(h_hat.clone()));
        let scale_h = self.d_h.forward(self.z_h.forward(h_hat.clone()));
        let bias = self.d_b.forward(self.z_b.forward(h_hat.clone()));
        let gates = scale_x * self.main_x.forward(input) + scale_h * self.main_h.forward(h) + bias;
        let (h, c) = lstm_update(gates, c, h_dim);
        (
            h.clone(),
            HyperState {
                hyper: (h_hat, c_hat),
                main: (h, c),
            },
        )
    }

    /// `theta_b = W_z^k z + b_z^k` for module `k`'s rows of `z`.
    pub fn head(&self, k: usize, z: Tensor<2>) -> Tensor<2> {
        self.heads[k].forward(z)
    }

    /// Every parameter tensor's values, in a fixed order (for checkpoints and tests).
    pub fn linears(&self) -> Vec<&Linear> {
        let mut v = vec![
            &self.hyper_x,
            &self.hyper_h,
            &self.z_x,
            &self.z_h,
            &self.z_b,
            &self.d_x,
            &self.d_h,
            &self.d_b,
            &self.main_x,
            &self.main_h,
        ];
        v.extend(self.heads.iter());
        v
    }

    /// Mutable access in the order of [`HyperRnn::linears`].
    pub fn linears_mut(&mut self) -> Vec<&mut Linear> {
        let mut v = vec![
            &mut self.hyper_x,
            &mut self.hyper_h,
            &mut self.z_x,
            &mut self.z_h,
            &mut self.z_b,
            &mut self.d_x,
            &mut self.d_h,
            &mut self.d_b,
            &mut self.main_x,
            &mut self.main_h,
        ];
        v.extend(self.heads.iter_mut());
        v
    }
}

/// The "independent curricula" ablation: each module owns its Base-RNN parameters directly
/// (trainable, shared by the env copies), with no Hyper-RNN.
#[derive(Module, Debug)]
pub struct IndependentParams {
    thetas: Vec<Linear>,
}

impl IndependentParams {
    /// Parameters for modules with `param_counts[k]` parameters each, drawn in `+-scale`.
    pub fn new(rng: &mut impl Rng, param_counts: &[usize], scale: f32, device: &Device) -> Self {
        Self {
            // A 1 -> P linear layer fed with a constant 1 is a trainable vector (its bias is
            // zero-initialised so the weight row is the vector).
            thetas: param_counts
                .iter()
                .map(|&p| seeded_linear_with_bound(rng, 1, p, scale, 0.0, device))
                .collect(),
        }
    }

    /// Module `k`'s parameters repeated for `rows` rows, `[rows, P_k]`.
    pub fn theta(&self, k: usize, rows: usize, device: &Device) -> Tensor<2> {
        self.thetas[k].forward(Tensor::ones([rows, 1], device))
    }

    /// Every parameter tensor (for checkpoints and tests).
    pub fn linears(&self) -> Vec<&Linear> {
        self.thetas.iter().collect()
    }

    /// Mutable access in the order of [`IndependentParams::linears`].
    pub fn linears_mut(&mut self) -> Vec<&mut Linear> {
        self.thetas.iter_mut().collect()
    }
}
