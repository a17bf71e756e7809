//! PPO (Schulman et al., 2017, "Proximal Policy Optimization Algorithms"), CleanRL-style, with
//! Stable-Baselines3's hyper-parameter names and a critic head `Q(s, a, c)` for MOC's outer
//! objective.
//!
//! Everything that is maths lives in the "PPO maths" section below, in one place:
//! GAE(lambda) with termination vs truncation, advantage normalisation, the clipped surrogate,
//! the value and Q losses, the Gaussian log-prob and entropy, global gradient-norm clipping and
//! Adam. Symbols in comments follow the paper / SB3:
//!
//! ```text
//! delta_t   = r_t + gamma * V(s_{t+1}) * (1 - done_t) - V(s_t)       (TD error)
//! A_t       = delta_t + gamma * lambda * (1 - done_t) * A_{t+1}      (GAE)
//! R_t       = A_t + V(s_t)                                           (lambda-return, value target)
//! ratio_t   = exp(log pi(a_t|s_t,c_t) - log pi_old(a_t|s_t,c_t))
//! L_clip    = -mean(min(ratio A, clip(ratio, 1-eps, 1+eps) A))
//! L_vf      = mean((V(s,c) - R)^2)
//! L_q       = mean((Q(s,a,c) - R)^2)
//! L         = L_clip - ent_coef * H[pi] + vf_coef * L_vf + q_coef * L_q
//! ```
//!
//! At a truncation (time limit) `V(s_{t+1})` is the value of the true final observation
//! (`Rollout::truncation_values`) and the GAE recursion is cut; at a termination there is no
//! bootstrap at all.
//!
//! Implementation notes (performance): the master copy of the parameters is a set of plain
//! `Vec<f32>` buffers. Acting (the hot path, once per env step on the batch of copies) is a
//! hand-written forward pass over those buffers: no burn op, no autodiff graph, buffers reused.
//! Learning builds autodiff leaves from the buffers once per minibatch, runs forward + backward
//! with burn, reads the gradients back, clips their global norm and applies Adam in plain Rust.
//! The optimiser state is therefore ordinary vectors that round-trip exactly through
//! [`Agent::save`] / [`Agent::load`].

use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use moc_api::agent::{ActOutput, Agent, AgentConfig, AgentInit, Critic, LearnStats, Rollout};
use moc_api::backend::{self, Device, Tensor};
use moc_api::error::{MocError, Result};

/// `0.5 * ln(2 pi)`.
const HALF_LN_2PI: f32 = 0.918_938_5;

// ------------------------------------------------------------------------------------------
// Config
// ------------------------------------------------------------------------------------------

/// Hidden-layer activation.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Activation {
    /// `max(0, x)` (the paper's choice; cheap on CPU).
    #[default]
    Relu,
    /// `tanh(x)` (SB3's default; ~30x costlier per element on burn-ndarray).
    Tanh,
}

/// PPO hyper-parameters, named as in Stable-Baselines3; defaults are the MOC paper's table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PpoConfig {
    /// Steps per env copy between updates (rollout length).
    pub n_steps: usize,
    /// Minibatch size.
    pub batch_size: usize,
    /// Passes over the rollout per update.
    pub n_epochs: usize,
    /// Discount `gamma`.
    pub gamma: f32,
    /// GAE `lambda`.
    pub gae_lambda: f32,
    /// Clipping `epsilon` of the surrogate.
    pub clip_range: f32,
    /// Entropy bonus coefficient.
    pub ent_coef: f32,
    /// Value loss coefficient.
    pub vf_coef: f32,
    /// Q-head loss coefficient (the critic MOC's outer objective uses).
    pub q_coef: f32,
    /// Maximum global gradient norm.
    pub max_grad_norm: f32,
    /// Adam step size.
    pub learning_rate: f32,
    /// Hidden sizes of each of the three nets (policy, value, Q).
    pub net_arch: Vec<usize>,
    /// Hidden activation.
    pub activation: Activation,
    /// Initial `log sigma` of the state-independent Gaussian (SB3: 0).
    pub log_std_init: f32,
    /// Normalise advantages per minibatch (SB3: true).
    pub normalize_advantage: bool,
}

impl Default for PpoConfig {
    fn default() -> Self {
        Self {
            n_steps: 5000,
            batch_size: 128,
            n_epochs: 10,
            gamma: 0.9995,
            gae_lambda: 0.95,
            clip_range: 0.3,
            ent_coef: 0.0,
            vf_coef: 0.5,
            q_coef: 0.5,
            max_grad_norm: 10.0,
            learning_rate: 2.5e-4,
            net_arch: vec![64, 64],
            activation: Activation::Relu,
            log_std_init: 0.0,
            normalize_advantage: true,
        }
    }
}

const KEYS: &str = "n_steps, batch_size, n_epochs, gamma, gae_lambda, clip_range, ent_coef, \
                    vf_coef, q_coef, max_grad_norm, learning_rate, net_arch, activation, \
                    log_std_init, normalize_advantage";

impl PpoConfig {
    fn validate(&self) -> Result<()> {
        let bad = |field: &str, want: &str, got: String| {
            Err(MocError::invalid(format!(
                "agent `ppo`: {field} = {got} must be {want}"
            )))
        };
        for (field, v) in [
            ("n_steps", self.n_steps),
            ("batch_size", self.batch_size),
            ("n_epochs", self.n_epochs),
        ] {
            if v == 0 {
                return bad(field, "positive", v.to_string());
            }
        }
        for (field, v) in [("gamma", self.gamma), ("gae_lambda", self.gae_lambda)] {
            if !(0.0..=1.0).contains(&v) {
                return bad(field, "in [0, 1]", v.to_string());
            }
        }
        for (field, v) in [
            ("clip_range", self.clip_range),
            ("learning_rate", self.learning_rate),
            ("max_grad_norm", self.max_grad_norm),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(field, "positive", v.to_string());
            }
        }
        if self.net_arch.contains(&0) {
            return bad("net_arch", "positive sizes", format!("{:?}", self.net_arch));
        }
        Ok(())
    }
}

#[typetag::serde(name = "ppo")]
impl AgentConfig for PpoConfig {
    fn build(&self, init: &AgentInit) -> Result<Box<dyn Agent>> {
        Ok(Box::new(PpoAgent::new(self.clone(), init.clone())?))
    }

    fn set(&mut self, key: &str, value: &str) -> Result<()> {
        fn num<T: std::str::FromStr>(key: &str, v: &str) -> Result<T>
        where
            T::Err: std::fmt::Display,
        {
            v.trim()
                .parse::<T>()
                .map_err(|e| MocError::invalid(format!("--set {key}={v}: {e}")))
        }
        match key {
            "n_steps" => self.n_steps = num(key, value)?,
            "batch_size" => self.batch_size = num(key, value)?,
            "n_epochs" => self.n_epochs = num(key, value)?,
            "gamma" => self.gamma = num(key, value)?,
            "gae_lambda" => self.gae_lambda = num(key, value)?,
            "clip_range" => self.clip_range = num(key, value)?,
            "ent_coef" => self.ent_coef = num(key, value)?,
            "vf_coef" => self.vf_coef = num(key, value)?,
            "q_coef" => self.q_coef = num(key, value)?,
            "max_grad_norm" => self.max_grad_norm = num(key, value)?,
            "learning_rate" => self.learning_rate = num(key, value)?,
            "log_std_init" => self.log_std_init = num(key, value)?,
            "normalize_advantage" => self.normalize_advantage = num(key, value)?,
            "net_arch" => {
                self.net_arch = value
                    .trim()
                    .trim_start_matches('[')
                    .trim_end_matches(']')
                    .split(',')
                    .filter(|s| !s.trim().is_empty())
                    .map(|s| num::<usize>(key, s))
                    .collect::<Result<_>>()?
            }
            "activation" => {
                self.activation = match value.trim().to_ascii_lowercase().as_str() {
                    "relu" => Activation::Relu,
                    "tanh" => Activation::Tanh,
                    other => {
                        return Err(MocError::invalid(format!(
                            "--set activation={other}: expected relu or tanh"
                        )));
                    }
                }
            }
            _ => {
                return Err(MocError::invalid(format!(
                    "--set {key}: unknown key for agent `ppo` (valid: {KEYS})"
                )));
            }
        }
        self.validate()
    }
}

moc_api::register_plugin!(
    Agent,
    "ppo",
    PpoConfig,
    "PPO: Gaussian policy, GAE, clipped surrogate, Adam; with a Q(s, a, c) critic head for MOC"
);

// ------------------------------------------------------------------------------------------
// PPO maths
// ------------------------------------------------------------------------------------------

pub use moc_api::agent::gae;

/// `A <- (A - mean) / (std + 1e-8)` (population std, as SB3/CleanRL); a no-op for one element.
pub fn normalize_advantages(adv: &mut [f32]) {
    if adv.len() < 2 {
        return;
    }
    let n = adv.len() as f64;
    let mean = adv.iter().map(|&a| a as f64).sum::<f64>() / n;
    let var = adv.iter().map(|&a| (a as f64 - mean).powi(2)).sum::<f64>() / n;
    let std = var.sqrt();
    for a in adv {
        *a = ((*a as f64 - mean) / (std + 1e-8)) as f32;
    }
}

/// `log N(a; mu, diag(sigma^2)) = sum_j -((a_j - mu_j)^2 / (2 sigma_j^2)) - log sigma_j - ln(2 pi)/2`.
pub fn gaussian_log_prob(action: &[f32], mean: &[f32], log_std: &[f32]) -> f32 {
    action
        .iter()
        .zip(mean)
        .zip(log_std)
        .map(|((a, m), ls)| {
            let z = (a - m) / ls.exp();
            -0.5 * z * z - ls - HALF_LN_2PI
        })
        .sum()
}

/// Entropy of the diagonal Gaussian: `H = sum_j (log sigma_j + (1 + ln 2 pi) / 2)`.
pub fn gaussian_entropy(log_std: &[f32]) -> f32 {
    log_std.iter().map(|ls| ls + 0.5 + HALF_LN_2PI).sum()
}

/// Clipped surrogate `L_clip = -mean(min(ratio * A, clip(ratio, 1 - eps, 1 + eps) * A))`,
/// shape `[1]`.
pub fn clipped_surrogate(ratio: Tensor<1>, adv: Tensor<1>, clip_range: f32) -> Tensor<1> {
    let unclipped = ratio.clone() * adv.clone();
    let clipped = ratio.clamp(1.0 - clip_range, 1.0 + clip_range) * adv;
    unclipped.min_pair(clipped).mean().neg()
}

/// `log pi(a | s, c)` for a batch: `mean [B, A]`, `log_std [1, A]`, `action [B, A]` -> `[B]`.
pub fn log_prob_t(mean: Tensor<2>, log_std: Tensor<2>, action: Tensor<2>) -> Tensor<1> {
    let z = (action - mean) / log_std.clone().exp();
    let per_dim = z.square() * (-0.5) - log_std - HALF_LN_2PI;
    per_dim.sum_dim(1).squeeze_dim::<1>(1)
}

/// Scales all gradients so that their global L2 norm is at most `max_norm` (as
/// `torch.nn.utils.clip_grad_norm_`: `g <- g * max_norm / (norm + 1e-6)` when `norm > max_norm`).
/// Returns the norm before clipping.
pub fn clip_grad_norm(grads: &mut [Vec<f32>], max_norm: f32) -> f32 {
    let norm = grads
        .iter()
        .flat_map(|g| g.iter())
        .map(|&g| (g as f64) * (g as f64))
        .sum::<f64>()
        .sqrt() as f32;
    if norm > max_norm {
        let scale = max_norm / (norm + 1e-6);
        for g in grads.iter_mut().flat_map(|g| g.iter_mut()) {
            *g *= scale;
        }
    }
    norm
}

/// Adam (Kingma & Ba) over flat parameter buffers, with PyTorch's bias correction and SB3's
/// `eps = 1e-5`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Adam {
    /// `beta_1`.
    pub beta1: f32,
    /// `beta_2`.
    pub beta2: f32,
    /// `epsilon`.
    pub eps: f32,
    /// Steps taken.
    pub t: u64,
    /// First moments, per parameter buffer.
    pub m: Vec<Vec<f32>>,
    /// Second moments, per parameter buffer.
    pub v: Vec<Vec<f32>>,
}

impl Adam {
    /// Zero state for buffers of the given sizes.
    pub fn new(sizes: &[usize]) -> Self {
        Self {
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-5,
            t: 0,
            m: sizes.iter().map(|&n| vec![0.0; n]).collect(),
            v: sizes.iter().map(|&n| vec![0.0; n]).collect(),
        }
    }

    /// `theta <- theta - lr * m_hat / (sqrt(v_hat) + eps)`.
    pub fn step(&mut self, lr: f32, params: &mut [Vec<f32>], grads: &[Vec<f32>]) {
        self.t += 1;
        let bc1 = 1.0 - self.beta1.powi(self.t as i32);
        let bc2 = 1.0 - self.beta2.powi(self.t as i32);
        let step = lr / bc1;
        let bc2_sqrt = bc2.sqrt();
        for (((p, g), m), v) in params
            .iter_mut()
            .zip(grads)
            .zip(&mut self.m)
            .zip(&mut self.v)
        {
            for (((p, &g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
                *m = self.beta1 * *m + (1.0 - self.beta1) * g;
                *v = self.beta2 * *v + (1.0 - self.beta2) * g * g;
                *p -= step * *m / ((*v).sqrt() / bc2_sqrt + self.eps);
            }
        }
    }
}

// ------------------------------------------------------------------------------------------
// Networks: parameter layout, burn forward (learning, critic), hand forward (acting)
// ------------------------------------------------------------------------------------------

/// Where each net's buffers are in the flat parameter list. Every buffer is a 2-D
/// `[rows, cols]` matrix: weights `[d_in, d_out]` (`y = x W + b`), biases and `log_std` `[1, n]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct Layout {
    obs_dim: usize,
    context_dim: usize,
    act_dim: usize,
    shapes: Vec<[usize; 2]>,
    pi: (usize, usize),
    vf: (usize, usize),
    q: (usize, usize),
    log_std: usize,
}

impl Layout {
    fn new(obs_dim: usize, context_dim: usize, act_dim: usize, hidden: &[usize]) -> Self {
        let input = obs_dim + context_dim;
        let mut shapes = Vec::new();
        let mut mlp = |d_in: usize, d_out: usize| {
            let start = shapes.len();
            let mut d = d_in;
            for &h in hidden.iter().chain(std::iter::once(&d_out)) {
                shapes.push([d, h]);
                shapes.push([1, h]);
                d = h;
            }
            (start, shapes.len())
        };
        let pi = mlp(input, act_dim);
        let vf = mlp(input, 1);
        let q = mlp(input + act_dim, 1);
        let log_std = shapes.len();
        shapes.push([1, act_dim]);
        Self {
            obs_dim,
            context_dim,
            act_dim,
            shapes,
            pi,
            vf,
            q,
            log_std,
        }
    }

    fn input_dim(&self) -> usize {
        self.obs_dim + self.context_dim
    }

    fn sizes(&self) -> Vec<usize> {
        self.shapes.iter().map(|[r, c]| r * c).collect()
    }
}

/// Parameter init from the run's seeded RNG (never burn's global RNG): hidden layers as
/// PyTorch's default (`moc_api::backend::seeded_linear`, uniform in `+-1/sqrt(d_in)`), the
/// policy's output layer scaled by 0.01 (SB3's orthogonal gain 0.01: near-zero initial mean),
/// `log_std = log_std_init`.
fn init_params(layout: &Layout, log_std_init: f32, rng: &mut ChaCha8Rng) -> Vec<Vec<f32>> {
    let dev = backend::inference_device();
    let mut params: Vec<Vec<f32>> = Vec::with_capacity(layout.shapes.len());
    for (i, shape) in layout.shapes.iter().enumerate() {
        if i == layout.log_std {
            params.push(vec![log_std_init; shape[1]]);
        } else if i % 2 == 0 {
            let lin = backend::seeded_linear(rng, shape[0], shape[1], &dev);
            let mut w = backend::to_vec(lin.weight.val());
            let b = backend::to_vec(lin.bias.expect("bias").val());
            if i + 2 == layout.pi.1 {
                w.iter_mut().for_each(|x| *x *= 0.01);
                params.push(w);
                params.push(b.iter().map(|_| 0.0).collect());
            } else {
                params.push(w);
                params.push(b);
            }
        }
    }
    params
}

fn act_t(x: Tensor<2>, act: Activation) -> Tensor<2> {
    match act {
        Activation::Relu => burn::tensor::activation::relu(x),
        Activation::Tanh => x.tanh(),
    }
}

/// Burn forward of the MLP whose buffers are `p[start..end]` (weight, bias pairs).
fn mlp_t(
    p: &[Tensor<2>],
    (start, end): (usize, usize),
    x: Tensor<2>,
    act: Activation,
) -> Tensor<2> {
    let mut h = x;
    let mut i = start;
    while i < end {
        h = h.matmul(p[i].clone()) + p[i + 1].clone();
        if i + 2 < end {
            h = act_t(h, act);
        }
        i += 2;
    }
    h
}

/// Concatenates along columns, skipping zero-width parts.
fn cat_cols(parts: Vec<Tensor<2>>) -> Tensor<2> {
    let parts: Vec<Tensor<2>> = parts.into_iter().filter(|t| t.dims()[1] > 0).collect();
    if parts.len() == 1 {
        parts.into_iter().next().expect("one part")
    } else {
        Tensor::cat(parts, 1)
    }
}

/// Hand-written forward of one MLP on plain buffers: `x [batch, d_in]` -> `out [batch, d_out]`.
/// `tmp` holds the hidden activations between layers (reused across calls).
#[allow(clippy::too_many_arguments)]
fn mlp_fwd(
    params: &[Vec<f32>],
    shapes: &[[usize; 2]],
    (start, end): (usize, usize),
    x: &[f32],
    batch: usize,
    act: Activation,
    tmp: &mut [Vec<f32>; 2],
    out: &mut Vec<f32>,
) {
    let mut i = start;
    let mut which = 0usize; // tmp index holding the current input (after the first layer)
    while i < end {
        let [d_in, d_out] = shapes[i];
        let (w, b) = (&params[i], &params[i + 1]);
        let last = i + 2 >= end;
        let [t0, t1] = tmp;
        let (input, output): (&[f32], &mut Vec<f32>) = match (i == start, last, which) {
            (true, true, _) => (x, &mut *out),
            (true, false, _) => (x, &mut *t0),
            (false, true, 0) => (&t0[..], &mut *out),
            (false, true, _) => (&t1[..], &mut *out),
            (false, false, 0) => (&t0[..], &mut *t1),
            (false, false, _) => (&t1[..], &mut *t0),
        };
        output.clear();
        output.resize(batch * d_out, 0.0);
        for r in 0..batch {
            let xr = &input[r * d_in..(r + 1) * d_in];
            let yr = &mut output[r * d_out..(r + 1) * d_out];
            yr.copy_from_slice(b);
            for (k, &xk) in xr.iter().enumerate() {
                if xk != 0.0 {
                    let wk = &w[k * d_out..(k + 1) * d_out];
                    for (y, &wv) in yr.iter_mut().zip(wk) {
                        *y += xk * wv;
                    }
                }
            }
            if !last {
                match act {
                    Activation::Relu => yr.iter_mut().for_each(|y| *y = y.max(0.0)),
                    Activation::Tanh => yr.iter_mut().for_each(|y| *y = y.tanh()),
                }
            }
        }
        if i != start {
            which ^= 1;
        }
        i += 2;
    }
}

/// The critic MOC differentiates through: constant (non-trainable) copies of the current
/// parameters on the autodiff device, so gradients reach only the caller's inputs (`context`).
pub struct PpoCritic {
    layout: Layout,
    act: Activation,
    p: Vec<Tensor<2>>,
}

impl PpoCritic {
    fn new(layout: &Layout, act: Activation, params: &[Vec<f32>]) -> Self {
        let dev = backend::device();
        let p = params
            .iter()
            .zip(&layout.shapes)
            .map(|(v, [r, c])| backend::tensor2(v.clone(), *r, *c, &dev))
            .collect();
        Self {
            layout: layout.clone(),
            act,
            p,
        }
    }

    fn mean(&self, obs: Tensor<2>, context: Tensor<2>) -> Tensor<2> {
        mlp_t(
            &self.p,
            self.layout.pi,
            cat_cols(vec![obs, context]),
            self.act,
        )
    }
}

impl Critic for PpoCritic {
    fn q_value(&self, obs: Tensor<2>, action: Tensor<2>, context: Tensor<2>) -> Tensor<1> {
        let x = cat_cols(vec![obs, context, action]);
        mlp_t(&self.p, self.layout.q, x, self.act).squeeze_dim::<1>(1)
    }

    fn sample_action(
        &self,
        obs: Tensor<2>,
        context: Tensor<2>,
        seed: u64,
    ) -> (Tensor<2>, Tensor<1>) {
        // Reparameterisation: a' = mu(s, c) + sigma * eps, eps ~ N(0, I) from `seed`.
        let mean = self.mean(obs, context);
        let [b, a] = mean.dims();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let eps: Vec<f32> = (0..b * a).map(|_| rng.sample(StandardNormal)).collect();
        let eps = backend::tensor2(eps, b, a, &mean.device());
        let log_std = self.p[self.layout.log_std].clone();
        let action = mean.clone() + log_std.clone().exp() * eps;
        let lp = log_prob_t(mean, log_std, action.clone());
        (action, lp)
    }

    fn value(&self, obs: Tensor<2>, context: Tensor<2>) -> Tensor<1> {
        let x = cat_cols(vec![obs, context]);
        mlp_t(&self.p, self.layout.vf, x, self.act).squeeze_dim::<1>(1)
    }

    fn log_prob(&self, obs: Tensor<2>, context: Tensor<2>, action: Tensor<2>) -> Tensor<1> {
        let mean = self.mean(obs, context);
        log_prob_t(mean, self.p[self.layout.log_std].clone(), action)
    }
}

// ------------------------------------------------------------------------------------------
// The agent
// ------------------------------------------------------------------------------------------

/// The PPO agent built by [`PpoConfig`].
pub struct PpoAgent {
    config: PpoConfig,
    layout: Layout,
    params: Vec<Vec<f32>>,
    adam: Adam,
    rng: ChaCha8Rng,
    updates: u64,
    critic: PpoCritic,
    // Reused buffers of the hot path.
    x_buf: Vec<f32>,
    tmp: [Vec<f32>; 2],
    mean_buf: Vec<f32>,
    v_buf: Vec<f32>,
}

/// What [`Agent::save`] writes (besides the raw `f32` buffers).
#[derive(Serialize, Deserialize)]
struct SavedHeader {
    format: u32,
    layout: Layout,
    rng: ChaCha8Rng,
    updates: u64,
    adam_t: u64,
}

impl PpoAgent {
    /// A freshly initialised agent (parameters drawn from `init.seed`).
    pub fn new(config: PpoConfig, init: AgentInit) -> Result<Self> {
        config.validate()?;
        if init.obs_dim == 0 || init.action.dim() == 0 {
            return Err(MocError::invalid(
                "agent `ppo`: obs and action sizes must be positive",
            ));
        }
        let layout = Layout::new(
            init.obs_dim,
            init.context_dim,
            init.action.dim(),
            &config.net_arch,
        );
        let mut rng = ChaCha8Rng::seed_from_u64(init.seed);
        let params = init_params(&layout, config.log_std_init, &mut rng);
        let adam = Adam::new(&layout.sizes());
        let critic = PpoCritic::new(&layout, config.activation, &params);
        Ok(Self {
            config,
            layout,
            params,
            adam,
            rng,
            updates: 0,
            critic,
            x_buf: Vec::new(),
            tmp: [Vec::new(), Vec::new()],
            mean_buf: Vec::new(),
            v_buf: Vec::new(),
        })
    }

    /// The current `log sigma` per action dimension.
    pub fn log_std(&self) -> &[f32] {
        &self.params[self.layout.log_std]
    }

    /// Fills `x_buf` with rows `[obs, context]`; returns the batch size.
    fn fill_input(&mut self, obs: &[f32], context: &[f32]) -> usize {
        let (od, cd) = (self.layout.obs_dim, self.layout.context_dim);
        let n = obs.len() / od;
        assert_eq!(obs.len(), n * od, "ppo: obs batch size");
        assert_eq!(context.len(), n * cd, "ppo: context batch size");
        self.x_buf.clear();
        for r in 0..n {
            self.x_buf.extend_from_slice(&obs[r * od..(r + 1) * od]);
            self.x_buf.extend_from_slice(&context[r * cd..(r + 1) * cd]);
        }
        n
    }

    fn forward_value(&mut self, n: usize) {
        mlp_fwd(
            &self.params,
            &self.layout.shapes,
            self.layout.vf,
            &self.x_buf,
            n,
            self.config.activation,
            &mut self.tmp,
            &mut self.v_buf,
        );
    }

    /// One gradient step on a minibatch; returns the named losses (checked finite).
    #[allow(clippy::too_many_arguments)]
    fn minibatch_step(
        &mut self,
        dev: &Device,
        x: Vec<f32>,
        actions: Vec<f32>,
        old_log_probs: Vec<f32>,
        mut adv: Vec<f32>,
        returns: Vec<f32>,
    ) -> Result<[f64; 8]> {
        let cfg = &self.config;
        let l = &self.layout;
        let b = old_log_probs.len();
        if cfg.normalize_advantage {
            normalize_advantages(&mut adv);
        }
        // Trainable leaves built from the master buffers.
        let p: Vec<Tensor<2>> = self
            .params
            .iter()
            .zip(&l.shapes)
            .map(|(v, [r, c])| backend::tensor2(v.clone(), *r, *c, dev).require_grad())
            .collect();
        let x = backend::tensor2(x, b, l.input_dim(), dev);
        let a = backend::tensor2(actions, b, l.act_dim, dev);
        let old_lp = backend::tensor1(old_log_probs, dev);
        let adv = backend::tensor1(adv, dev);
        let ret = backend::tensor1(returns, dev);

        // pi(a | s, c): Gaussian with mean mu(s, c) and state-independent log sigma.
        let mean = mlp_t(&p, l.pi, x.clone(), cfg.activation);
        let log_std = p[l.log_std].clone();
        let new_lp = log_prob_t(mean, log_std.clone(), a.clone());
        let log_ratio = new_lp - old_lp;
        let ratio = log_ratio.clone().exp();
        // L_clip
        let pg_loss = clipped_surrogate(ratio.clone(), adv, cfg.clip_range);
        // H[pi] = sum_j (log sigma_j + (1 + ln 2 pi) / 2), state-independent.
        let entropy = (log_std + (0.5 + HALF_LN_2PI)).sum();
        // L_vf = mean((V(s, c) - R)^2)
        let v = mlp_t(&p, l.vf, x.clone(), cfg.activation).squeeze_dim::<1>(1);
        let v_loss = (v - ret.clone()).square().mean();
        // L_q = mean((Q(s, a, c) - R)^2)
        let q = mlp_t(&p, l.q, cat_cols(vec![x, a]), cfg.activation).squeeze_dim::<1>(1);
        let q_loss = (q - ret).square().mean();
        let loss = pg_loss.clone() - entropy.clone() * cfg.ent_coef
            + v_loss.clone() * cfg.vf_coef
            + q_loss.clone() * cfg.q_coef;

        let scalar = |t: &Tensor<1>| backend::to_vec(t.clone())[0] as f64;
        let (pg, ent, vl, ql, tot) = (
            scalar(&pg_loss),
            scalar(&entropy),
            scalar(&v_loss),
            scalar(&q_loss),
            scalar(&loss),
        );
        for (name, value) in [
            ("policy_loss", pg),
            ("entropy", ent),
            ("value_loss", vl),
            ("q_loss", ql),
            ("loss", tot),
        ] {
            if !value.is_finite() {
                return Err(MocError::Numeric(format!(
                    "ppo: {name} is {value} (update {})",
                    self.updates + 1
                )));
            }
        }
        // Diagnostics: approx KL = mean((ratio - 1) - log ratio), clip fraction.
        let lr = backend::to_vec(log_ratio.detach());
        let kl = lr.iter().map(|&x| (x.exp() - 1.0 - x) as f64).sum::<f64>() / b as f64;
        let clip_frac = lr
            .iter()
            .filter(|&&x| (x.exp() - 1.0).abs() > cfg.clip_range)
            .count() as f64
            / b as f64;
        drop(ratio);

        let grads = loss.backward();
        let mut g: Vec<Vec<f32>> = p
            .iter()
            .zip(&self.params)
            .map(|(t, v)| match t.grad(&grads) {
                Some(gr) => backend::to_vec(gr),
                None => vec![0.0; v.len()],
            })
            .collect();
        let norm = clip_grad_norm(&mut g, cfg.max_grad_norm);
        if !norm.is_finite() {
            return Err(MocError::Numeric(format!(
                "ppo: gradient norm is {norm} (update {})",
                self.updates + 1
            )));
        }
        let lr_ = cfg.learning_rate;
        self.adam.step(lr_, &mut self.params, &g);
        Ok([pg, vl, ql, ent, tot, kl, clip_frac, norm as f64])
    }
}

impl Agent for PpoAgent {
    fn act(&mut self, obs: &[f32], context: &[f32], deterministic: bool) -> ActOutput {
        let n = self.fill_input(obs, context);
        let ad = self.layout.act_dim;
        mlp_fwd(
            &self.params,
            &self.layout.shapes,
            self.layout.pi,
            &self.x_buf,
            n,
            self.config.activation,
            &mut self.tmp,
            &mut self.mean_buf,
        );
        self.forward_value(n);
        let log_std = &self.params[self.layout.log_std];
        let mut actions = Vec::with_capacity(n * ad);
        let mut log_probs = Vec::with_capacity(n);
        for r in 0..n {
            let mut lp = 0.0f32;
            #[allow(clippy::needless_range_loop)]
            for j in 0..ad {
                // a = mu + sigma * eps; log pi(a) = sum_j -eps_j^2/2 - log sigma_j - ln(2 pi)/2
                let eps: f32 = if deterministic {
                    0.0
                } else {
                    self.rng.sample(StandardNormal)
                };
                actions.push(self.mean_buf[r * ad + j] + log_std[j].exp() * eps);
                lp += -0.5 * eps * eps - log_std[j] - HALF_LN_2PI;
            }
            log_probs.push(lp);
        }
        ActOutput {
            actions,
            log_probs,
            values: self.v_buf.clone(),
        }
    }

    fn values(&mut self, obs: &[f32], context: &[f32]) -> Vec<f32> {
        let n = self.fill_input(obs, context);
        self.forward_value(n);
        self.v_buf.clone()
    }

    fn rollout_steps(&self) -> usize {
        self.config.n_steps
    }

    fn learn(&mut self, ro: &Rollout) -> Result<LearnStats> {
        let l = self.layout.clone();
        let (od, cd, ad) = (l.obs_dim, l.context_dim, l.act_dim);
        let n = ro.len();
        if n == 0 {
            return Ok(LearnStats::new());
        }
        if ro.obs.len() != n * od || ro.contexts.len() != n * cd || ro.actions.len() != n * ad {
            return Err(MocError::invalid(format!(
                "ppo: rollout sizes do not match the agent (obs {od}, context {cd}, action {ad})"
            )));
        }
        let (adv, returns) = ro.gae(self.config.gamma, self.config.gae_lambda);
        let dev = backend::device();
        let input = l.input_dim();
        let mut idx: Vec<usize> = (0..n).collect();
        let mut sums = [0.0f64; 8];
        let mut count = 0usize;
        for _epoch in 0..self.config.n_epochs {
            idx.shuffle(&mut self.rng);
            for mb in idx.chunks(self.config.batch_size) {
                let b = mb.len();
                let mut x = Vec::with_capacity(b * input);
                let mut a = Vec::with_capacity(b * ad);
                let (mut olp, mut madv, mut mret) = (
                    Vec::with_capacity(b),
                    Vec::with_capacity(b),
                    Vec::with_capacity(b),
                );
                for &i in mb {
                    x.extend_from_slice(&ro.obs[i * od..(i + 1) * od]);
                    x.extend_from_slice(&ro.contexts[i * cd..(i + 1) * cd]);
                    a.extend_from_slice(&ro.actions[i * ad..(i + 1) * ad]);
                    olp.push(ro.log_probs[i]);
                    madv.push(adv[i]);
                    mret.push(returns[i]);
                }
                let s = self.minibatch_step(&dev, x, a, olp, madv, mret)?;
                for (acc, v) in sums.iter_mut().zip(s) {
                    *acc += v;
                }
                count += 1;
            }
        }
        self.updates += 1;
        self.critic = PpoCritic::new(&self.layout, self.config.activation, &self.params);

        // Explained variance of the collection-time values: 1 - Var[R - V] / Var[R].
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        let var = |v: &[f64]| {
            let m = mean(v);
            v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len() as f64
        };
        let r64: Vec<f64> = returns.iter().map(|&x| x as f64).collect();
        let d64: Vec<f64> = returns
            .iter()
            .zip(&ro.values)
            .map(|(r, v)| (r - v) as f64)
            .collect();
        let var_r = var(&r64);
        let ev = if var_r > 0.0 {
            1.0 - var(&d64) / var_r
        } else {
            f64::NAN
        };

        let c = count.max(1) as f64;
        let mut stats = LearnStats::new();
        for (k, i) in [
            ("policy_loss", 0),
            ("value_loss", 1),
            ("q_loss", 2),
            ("entropy", 3),
            ("loss", 4),
            ("approx_kl", 5),
            ("clip_fraction", 6),
            ("grad_norm", 7),
        ] {
            stats.insert(k.into(), sums[i] / c);
        }
        if ev.is_finite() {
            stats.insert("explained_variance".into(), ev);
        }
        let std = self.log_std().iter().map(|x| x.exp() as f64).sum::<f64>() / ad as f64;
        stats.insert("std".into(), std);
        stats.insert("updates".into(), self.updates as f64);
        Ok(stats)
    }

    fn critic(&self) -> Option<&dyn Critic> {
        Some(&self.critic)
    }

    fn save(&self) -> Result<Vec<u8>> {
        let header = SavedHeader {
            format: 1,
            layout: self.layout.clone(),
            rng: self.rng.clone(),
            updates: self.updates,
            adam_t: self.adam.t,
        };
        let h =
            serde_json::to_vec(&header).map_err(|e| MocError::invalid(format!("ppo save: {e}")))?;
        let mut out =
            Vec::with_capacity(8 + h.len() + 12 * self.layout.sizes().iter().sum::<usize>());
        out.extend_from_slice(&(h.len() as u64).to_le_bytes());
        out.extend_from_slice(&h);
        for buf in self.params.iter().chain(&self.adam.m).chain(&self.adam.v) {
            for x in buf {
                out.extend_from_slice(&x.to_le_bytes());
            }
        }
        Ok(out)
    }

    fn load(&mut self, bytes: &[u8]) -> Result<()> {
        let err = |m: &str| MocError::invalid(format!("ppo checkpoint: {m}"));
        if bytes.len() < 8 {
            return Err(err("too short"));
        }
        let hl = u64::from_le_bytes(bytes[..8].try_into().expect("8 bytes")) as usize;
        let body = bytes
            .get(8..8 + hl)
            .ok_or_else(|| err("truncated header"))?;
        let header: SavedHeader = serde_json::from_slice(body).map_err(|e| err(&e.to_string()))?;
        if header.format != 1 {
            return Err(err(&format!("unknown format {}", header.format)));
        }
        if header.layout != self.layout {
            return Err(err("network sizes differ from this agent's"));
        }
        let sizes = self.layout.sizes();
        let total: usize = sizes.iter().sum();
        let data = &bytes[8 + hl..];
        if data.len() != 12 * total {
            return Err(err("parameter data has the wrong length"));
        }
        let mut floats = data
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")));
        let mut take = || -> Vec<Vec<f32>> {
            sizes
                .iter()
                .map(|&n| floats.by_ref().take(n).collect())
                .collect()
        };
        self.params = take();
        self.adam.m = take();
        self.adam.v = take();
        self.adam.t = header.adam_t;
        self.rng = header.rng;
        self.updates = header.updates;
        self.critic = PpoCritic::new(&self.layout, self.config.activation, &self.params);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use moc_api::BoxSpace;

    fn init(obs: usize, act: usize, ctx: usize) -> AgentInit {
        AgentInit {
            obs_dim: obs,
            action: BoxSpace::uniform(act, -1.0, 1.0),
            context_dim: ctx,
            n_envs: 2,
            seed: 3,
        }
    }

    #[test]
    fn gae_matches_hand_computed_values() {
        // One env, 3 steps, gamma 0.5, lambda 0.5, no episode end.
        let (g, l) = (0.5f32, 0.5f32);
        let r = [1.0, 2.0, 3.0];
        let v = [0.5, 1.0, 1.5];
        let last = [2.0];
        let (adv, ret) = gae(&r, &v, &[false; 3], &[false; 3], &[0.0; 3], &last, 1, g, l);
        // delta_2 = 3 + 0.5*2 - 1.5 = 2.5; A_2 = 2.5
        // delta_1 = 2 + 0.5*1.5 - 1 = 1.75; A_1 = 1.75 + 0.25*2.5 = 2.375
        // delta_0 = 1 + 0.5*1 - 0.5 = 1.0; A_0 = 1 + 0.25*2.375 = 1.59375
        assert_eq!(adv, vec![1.59375, 2.375, 2.5]);
        assert_eq!(ret, vec![2.09375, 3.375, 4.0]);

        // Termination after step 1: no bootstrap, recursion cut.
        let (adv, _) = gae(
            &r,
            &v,
            &[false, true, false],
            &[false; 3],
            &[0.0; 3],
            &last,
            1,
            g,
            l,
        );
        // A_2 = 2.5; delta_1 = 2 - 1 = 1 (A_1 = 1); A_0 = 1 + 0.25*1 = 1.25
        assert_eq!(adv, vec![1.25, 1.0, 2.5]);

        // Truncation after step 1 with V(final obs) = 4: bootstrap, recursion cut.
        let (adv, _) = gae(
            &r,
            &v,
            &[false; 3],
            &[false, true, false],
            &[0.0, 4.0, 0.0],
            &last,
            1,
            g,
            l,
        );
        // delta_1 = 2 + 0.5*4 - 1 = 3 (A_1 = 3); A_0 = 1 + 0.25*3 = 1.75
        assert_eq!(adv, vec![1.75, 3.0, 2.5]);

        // Two envs interleaved time-major: env 1 sees the same data as env 0.
        let r2 = [1.0, 1.0, 2.0, 2.0, 3.0, 3.0];
        let v2 = [0.5, 0.5, 1.0, 1.0, 1.5, 1.5];
        let (adv2, _) = gae(
            &r2,
            &v2,
            &[false; 6],
            &[false; 6],
            &[0.0; 6],
            &[2.0, 2.0],
            2,
            g,
            l,
        );
        assert_eq!(adv2, vec![1.59375, 1.59375, 2.375, 2.375, 2.5, 2.5]);
    }

    #[test]
    fn clipped_surrogate_matches_hand_computed_value() {
        let dev = backend::device();
        let ratio = backend::tensor1(vec![0.5, 1.5, 1.1, 0.9], &dev);
        let adv = backend::tensor1(vec![1.0, 1.0, -2.0, -1.0], &dev);
        let l = backend::to_vec(clipped_surrogate(ratio, adv, 0.2))[0];
        // min(0.5, 0.8) = 0.5; min(1.5, 1.2) = 1.2; min(-2.2, -2.2) = -2.2; min(-0.9, -0.9) = -0.9
        // mean = (0.5 + 1.2 - 2.2 - 0.9) / 4 = -0.35; loss = 0.35
        assert!((l - 0.35).abs() < 1e-6, "{l}");
        let ratio = backend::tensor1(vec![0.5], &dev);
        let adv = backend::tensor1(vec![-1.0], &dev);
        // min(-0.5, -0.8) = -0.8 -> loss 0.8 (pessimistic bound)
        let l = backend::to_vec(clipped_surrogate(ratio, adv, 0.2))[0];
        assert!((l - 0.8).abs() < 1e-6, "{l}");
    }

    #[test]
    fn log_prob_and_entropy_match_closed_forms() {
        let dev = backend::device();
        let mean = [0.3f32, -1.0];
        let log_std = [-0.5f32, 0.2];
        let a = [0.1f32, 0.5];
        // Closed form per dimension: -(a-mu)^2/(2 sigma^2) - ln sigma - ln(2 pi)/2.
        let expected: f64 = (0..2)
            .map(|j| {
                let s = (log_std[j] as f64).exp();
                let d = (a[j] - mean[j]) as f64;
                -d * d / (2.0 * s * s) - s.ln() - 0.5 * (2.0 * std::f64::consts::PI).ln()
            })
            .sum();
        assert!((gaussian_log_prob(&a, &mean, &log_std) as f64 - expected).abs() < 1e-5);
        let t = log_prob_t(
            backend::tensor2(mean.to_vec(), 1, 2, &dev),
            backend::tensor2(log_std.to_vec(), 1, 2, &dev),
            backend::tensor2(a.to_vec(), 1, 2, &dev),
        );
        assert!((backend::to_vec(t)[0] as f64 - expected).abs() < 1e-5);
        // Entropy of N(mu, sigma^2): 0.5 * ln(2 pi e sigma^2) per dimension.
        let h: f64 = log_std
            .iter()
            .map(|&ls| {
                let s2 = (2.0 * ls as f64).exp();
                0.5 * (2.0 * std::f64::consts::PI * std::f64::consts::E * s2).ln()
            })
            .sum();
        assert!((gaussian_entropy(&log_std) as f64 - h).abs() < 1e-5);
    }

    #[test]
    fn act_log_probs_match_closed_form_and_critic() {
        let mut agent = PpoAgent::new(PpoConfig::default(), init(3, 2, 1)).unwrap();
        let obs = [0.1, -0.2, 0.3, 0.5, 0.4, -0.1];
        let ctx = [0.7, -0.7];
        let out = agent.act(&obs, &ctx, false);
        let det = agent.act(&obs, &ctx, true);
        let dev = backend::device();
        let critic = agent.critic().unwrap();
        let o = backend::tensor2(obs.to_vec(), 2, 3, &dev);
        let c = backend::tensor2(ctx.to_vec(), 2, 1, &dev);
        let a = backend::tensor2(out.actions.clone(), 2, 2, &dev);
        let lp = backend::to_vec(critic.log_prob(o.clone(), c.clone(), a));
        let v = backend::to_vec(critic.value(o, c));
        for r in 0..2 {
            let closed = gaussian_log_prob(
                &out.actions[r * 2..r * 2 + 2],
                &det.actions[r * 2..r * 2 + 2],
                agent.log_std(),
            );
            assert!((closed - out.log_probs[r]).abs() < 1e-4);
            assert!((lp[r] - out.log_probs[r]).abs() < 1e-4);
            assert!((v[r] - out.values[r]).abs() < 1e-5);
        }
    }

    #[test]
    fn critic_gradients_reach_the_context() {
        let agent = PpoAgent::new(PpoConfig::default(), init(3, 2, 2)).unwrap();
        let critic = agent.critic().unwrap();
        let dev = backend::device();
        let obs = backend::tensor2(vec![0.1, 0.2, 0.3, -0.3, 0.0, 0.9], 2, 3, &dev);
        let ctx = backend::tensor2(vec![0.5, -0.5, 0.25, 1.0], 2, 2, &dev).require_grad();
        let (a, lp) = critic.sample_action(obs.clone(), ctx.clone(), 7);
        let q = critic.q_value(obs.clone(), a, ctx.clone());
        let v = critic.value(obs, ctx.clone());
        let total = q.sum() + v.sum() - lp.sum();
        let grads = total.backward();
        let g = backend::to_vec(ctx.grad(&grads).expect("context gradient"));
        assert!(g.iter().any(|x| x.abs() > 1e-6), "{g:?}");
        assert!(g.iter().all(|x| x.is_finite()));
    }

    fn fixed_rollout(agent: &mut PpoAgent, n_steps: usize) -> Rollout {
        let n_envs = 2;
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut ro = Rollout::with_capacity(n_envs, n_steps, 3, 2, 1);
        for _ in 0..n_steps {
            let obs: Vec<f32> = (0..n_envs * 3)
                .map(|_| rng.random_range(-1.0..1.0))
                .collect();
            let ctx: Vec<f32> = (0..n_envs).map(|_| rng.random_range(-1.0..1.0)).collect();
            let out = agent.act(&obs, &ctx, false);
            for e in 0..n_envs {
                // Reward: prefer a_0 close to obs_0.
                let r = -(out.actions[e * 2] - obs[e * 3]).powi(2);
                ro.rewards.push(r);
                ro.shaping.push(0.0);
                ro.tags.push(0);
                ro.terminated.push(false);
                ro.truncated.push(false);
                ro.truncation_values.push(0.0);
            }
            ro.next_obs.extend_from_slice(&obs);
            ro.obs.extend(obs);
            ro.contexts.extend(ctx);
            ro.actions.extend(out.actions);
            ro.log_probs.extend(out.log_probs);
            ro.values.extend(out.values);
            ro.n_steps += 1;
        }
        ro.last_values = vec![0.0; n_envs];
        ro
    }

    /// The surrogate (+ value) loss of the whole rollout as a full batch, under current params.
    fn full_batch_loss(agent: &PpoAgent, ro: &Rollout) -> (f64, f64) {
        let dev = backend::device();
        let critic = agent.critic().unwrap();
        let n = ro.len();
        let (adv, ret) = gae(
            &ro.rewards,
            &ro.values,
            &ro.terminated,
            &ro.truncated,
            &ro.truncation_values,
            &ro.last_values,
            ro.n_envs,
            agent.config.gamma,
            agent.config.gae_lambda,
        );
        let mut adv = adv;
        normalize_advantages(&mut adv);
        let o = backend::tensor2(ro.obs.clone(), n, 3, &dev);
        let c = backend::tensor2(ro.contexts.clone(), n, 1, &dev);
        let a = backend::tensor2(ro.actions.clone(), n, 2, &dev);
        let lp = critic.log_prob(o.clone(), c.clone(), a);
        let ratio = (lp - backend::tensor1(ro.log_probs.clone(), &dev)).exp();
        let pg = backend::to_vec(clipped_surrogate(ratio, backend::tensor1(adv, &dev), 0.2))[0];
        let v = critic.value(o, c);
        let vl = backend::to_vec((v - backend::tensor1(ret, &dev)).square().mean())[0];
        (pg as f64, vl as f64)
    }

    #[test]
    fn one_update_lowers_the_surrogate_loss() {
        let config = PpoConfig {
            n_steps: 64,
            batch_size: 128,
            n_epochs: 4,
            gamma: 0.9,
            clip_range: 0.2,
            learning_rate: 3e-3,
            ..PpoConfig::default()
        };
        let mut agent = PpoAgent::new(config, init(3, 2, 1)).unwrap();
        let ro = fixed_rollout(&mut agent, 64);
        let (pg0, vl0) = full_batch_loss(&agent, &ro);
        let stats = agent.learn(&ro).unwrap();
        let (pg1, vl1) = full_batch_loss(&agent, &ro);
        assert!(pg1 < pg0 - 1e-4, "surrogate {pg0} -> {pg1}");
        assert!(vl1 < vl0, "value loss {vl0} -> {vl1}");
        assert!(stats["approx_kl"].is_finite() && stats["clip_fraction"] >= 0.0);
    }

    #[test]
    fn save_load_round_trips_exactly() {
        let config = PpoConfig {
            n_steps: 16,
            batch_size: 8,
            n_epochs: 2,
            ..PpoConfig::default()
        };
        let mut a = PpoAgent::new(config.clone(), init(3, 2, 1)).unwrap();
        let ro = fixed_rollout(&mut a, 16);
        a.learn(&ro).unwrap();
        let bytes = a.save().unwrap();
        let mut b = PpoAgent::new(
            config,
            AgentInit {
                seed: 99,
                ..init(3, 2, 1)
            },
        )
        .unwrap();
        b.load(&bytes).unwrap();
        assert_eq!(b.save().unwrap(), bytes);
        let (sa, sb) = (a.learn(&ro).unwrap(), b.learn(&ro).unwrap());
        assert_eq!(sa, sb);
        assert_eq!(a.params, b.params);
        let obs = [0.1, 0.2, 0.3];
        assert_eq!(a.act(&obs, &[0.0], false), b.act(&obs, &[0.0], false));
    }

    #[test]
    fn clip_grad_norm_scales_to_max() {
        let mut g = vec![vec![3.0, 0.0], vec![4.0]];
        let n = clip_grad_norm(&mut g, 1.0);
        assert_eq!(n, 5.0);
        let after: f32 = g.iter().flatten().map(|x| x * x).sum::<f32>().sqrt();
        assert!((after - 1.0).abs() < 1e-5);
    }

    #[test]
    fn set_parses_and_rejects() {
        let mut c = PpoConfig::default();
        c.set("net_arch", "[32, 16]").unwrap();
        c.set("gamma", "0.9").unwrap();
        c.set("activation", "tanh").unwrap();
        assert_eq!(c.net_arch, vec![32, 16]);
        assert_eq!(c.activation, Activation::Tanh);
        let e = c.set("gama", "0.9").unwrap_err().to_string();
        assert!(e.contains("valid:") && e.contains("gamma"), "{e}");
    }
}
