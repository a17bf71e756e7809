//! PPO (Schulman et al., 2017, "Proximal Policy Optimization Algorithms"), CleanRL-style, with
//! Stable-Baselines3's hyper-parameter names and a critic head `Q(s, a, c)` for MOC's outer
//! objective.
//!
//! Everything that is maths lives in the "PPO maths" section below, in one place: GAE(lambda)
//! with termination vs truncation, advantage normalisation, the clipped surrogate, the value
//! and Q losses, the Gaussian log-prob and entropy, the loss's gradient, gradient-norm clipping
//! and Adam. Symbols in comments follow the paper / SB3:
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
//! As SB3 (read side by side with `stable_baselines3/ppo/ppo.py` and `common/policies.py`):
//! separate policy and value MLPs, a state-independent `log sigma`, orthogonal init (gain
//! `sqrt 2` hidden, 0.01 policy head, 1 value head, zero biases), advantages normalised per
//! minibatch with the `n - 1` standard deviation, one Adam (eps 1e-5) and one global
//! gradient-norm clip over the policy and value parameters. The Q net (not in SB3) has its own
//! norm clip, so its gradients never shrink the policy's and value's steps: with or without it,
//! the policy and value updates are SB3's. Defaults that differ from SB3's are the MOC paper's
//! (see [`PpoConfig`] and docs/benchmarks.md).
//!
//! Performance: the parameters are plain `Vec<f32>` buffers. Acting and the minibatch update
//! (forward, the loss's gradient written out below, backward, Adam) are hand-written over them
//! ([`super::dense`]): no burn op in the hot path. burn serves the [`Critic`] MOC
//! differentiates through; a unit test checks that the hand-written gradients equal burn
//! autodiff's. The optimiser state is ordinary vectors that round-trip exactly through
//! [`Agent::save`] / [`Agent::load`].

use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use super::dense::{self, Mlp, MlpCache};
use moc_api::agent::{
    ActOutput, Agent, AgentConfig, AgentInit, Critic, CriticValues, LearnStats, QValueVjp, Rollout,
};
use moc_api::backend::{self, Tensor};
use moc_api::error::{MocError, Result};

pub use super::dense::Activation;

/// `0.5 * ln(2 pi)`.
const HALF_LN_2PI: f32 = 0.918_938_5;

// ------------------------------------------------------------------------------------------
// Config
// ------------------------------------------------------------------------------------------

/// PPO hyper-parameters, named as in Stable-Baselines3; defaults are the MOC paper's table
/// where it gives one, SB3's otherwise. Differences from SB3's defaults: `n_steps` 5000
/// (SB3 2048), `batch_size` 128 (64), `gamma` 0.9995 (0.99), `clip_range` 0.3 (0.2),
/// `learning_rate` 2.5e-4 (3e-4), `max_grad_norm` 10 (0.5; not from the paper: a large bound
/// so that the clip rarely acts), `activation` relu (tanh).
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
    /// Maximum gradient norm, over the policy and value parameters together (as SB3) and
    /// separately over the Q net's.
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
    /// Orthogonal init as SB3 (gains `sqrt 2` hidden, 0.01 policy head, 1 value and Q heads,
    /// zero biases); `false`: PyTorch's default `nn.Linear` init (uniform in `+-1/sqrt(d_in)`)
    /// with the policy head scaled by 0.01.
    pub ortho_init: bool,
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
            ortho_init: true,
        }
    }
}

const KEYS: &str = "n_steps, batch_size, n_epochs, gamma, gae_lambda, clip_range, ent_coef, \
                    vf_coef, q_coef, max_grad_norm, learning_rate, net_arch, activation, \
                    log_std_init, normalize_advantage, ortho_init";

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
            "ortho_init" => self.ortho_init = num(key, value)?,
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

/// `A <- (A - mean) / (std + 1e-8)` with the sample standard deviation (`n - 1`, as
/// `torch.Tensor.std` in SB3); a no-op for fewer than two elements (SB3 skips it too).
pub fn normalize_advantages(adv: &mut [f32]) {
    if adv.len() < 2 {
        return;
    }
    let n = adv.len() as f64;
    let mean = adv.iter().map(|&a| a as f64).sum::<f64>() / n;
    let var = adv.iter().map(|&a| (a as f64 - mean).powi(2)).sum::<f64>() / (n - 1.0);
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
/// shape `[1]` (burn; the reference the hand-written gradient is tested against).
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

/// One minibatch: rows of `x = [s, c]`, `a`, `log pi_old(a | s, c)`, `A` (normalised) and `R`.
pub struct Minibatch<'a> {
    /// Rows `[s_i, c_i]`, `B x (obs_dim + context_dim)`.
    pub x: &'a [f32],
    /// Rows `[s_i, c_i, a_i]` (the Q net's input), `B x (obs_dim + context_dim + act_dim)`.
    pub xa: &'a [f32],
    /// Actions `a_i`, `B x act_dim`.
    pub actions: &'a [f32],
    /// `log pi_old(a_i | s_i, c_i)` at collection time.
    pub old_log_probs: &'a [f32],
    /// Advantages `A_i` (already normalised if the config says so).
    pub advantages: &'a [f32],
    /// Value targets `R_i`.
    pub returns: &'a [f32],
}

/// What [`ppo_loss_and_gradient`] reports: the loss terms and diagnostics.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct MinibatchLosses {
    /// `L_clip`.
    pub policy_loss: f64,
    /// `L_vf`.
    pub value_loss: f64,
    /// `L_q`.
    pub q_loss: f64,
    /// `H[pi]`.
    pub entropy: f64,
    /// `L`.
    pub loss: f64,
    /// `mean((ratio - 1) - log ratio)` (Schulman's k3 estimator, as SB3 logs it).
    pub approx_kl: f64,
    /// Fraction of rows with `|ratio - 1| > eps`.
    pub clip_fraction: f64,
}

/// The three nets and their forward caches: `mu = pi(x)`, `v = V(x)`, `q = Q([x, a])`.
#[derive(Clone, Debug)]
pub struct Nets {
    /// Policy mean `mu(s, c)`.
    pub pi: Mlp,
    /// Value `V(s, c)`.
    pub vf: Mlp,
    /// `Q(s, a, c)`.
    pub q: Mlp,
    /// Index of the `log sigma` buffer.
    pub log_std: usize,
}

/// Reused buffers of the minibatch update.
#[derive(Clone, Debug, Default)]
pub struct Workspace {
    pi: MlpCache,
    vf: MlpCache,
    q: MlpCache,
    d_mu: Vec<f32>,
    d_v: Vec<f32>,
    d_q: Vec<f32>,
}

/// `L` of one minibatch and its gradient `dL/dtheta` for every parameter buffer, written into
/// `grads` (same indexing as `params`). The forward pass, then the backward pass by hand:
///
/// ```text
/// z_ij      = (a_ij - mu_ij) / sigma_j
/// log pi_i  = sum_j -z_ij^2 / 2 - log sigma_j - ln(2 pi) / 2
/// ratio_i   = exp(log pi_i - log pi_old_i)
/// dL/dratio_i = -A_i / B, or 0 where the clipped term is the smaller one and flat
///               (A_i > 0 and ratio_i > 1 + eps, or A_i < 0 and ratio_i < 1 - eps)
/// dL/dlog pi_i      = dL/dratio_i * ratio_i
/// dL/dmu_ij         = dL/dlog pi_i * z_ij / sigma_j
/// dL/dlog sigma_j   = sum_i dL/dlog pi_i * (z_ij^2 - 1) - ent_coef       (dH/dlog sigma_j = 1)
/// dL/dv_i           = 2 vf_coef (v_i - R_i) / B
/// dL/dq_i           = 2 q_coef (q_i - R_i) / B
/// ```
/// then `dL/dmu`, `dL/dv`, `dL/dq` flow back through each MLP ([`Mlp::backward`]).
#[allow(clippy::too_many_arguments)]
pub fn ppo_loss_and_gradient(
    nets: &Nets,
    params: &[Vec<f32>],
    mb: &Minibatch,
    clip_range: f32,
    ent_coef: f32,
    vf_coef: f32,
    q_coef: f32,
    ws: &mut Workspace,
    grads: &mut [Vec<f32>],
) -> MinibatchLosses {
    let b = mb.old_log_probs.len();
    let ad = nets.pi.dims[nets.pi.layers()];
    let bf = b as f32;
    nets.pi.forward(params, mb.x, b, &mut ws.pi);
    nets.vf.forward(params, mb.x, b, &mut ws.vf);
    let log_std = &params[nets.log_std];
    let inv_sigma: Vec<f32> = log_std.iter().map(|ls| (-ls).exp()).collect();

    // Policy: L_clip and dL/dmu, dL/dlog sigma.
    let mu = ws.pi.output();
    ws.d_mu.clear();
    ws.d_mu.resize(b * ad, 0.0);
    let d_log_std = &mut grads[nets.log_std];
    d_log_std.fill(-ent_coef);
    let (mut pg_sum, mut kl_sum, mut clipped_rows) = (0.0f64, 0.0f64, 0usize);
    for i in 0..b {
        let row = i * ad..(i + 1) * ad;
        let mut log_pi = 0.0f32;
        for ((&a, &m), (&ls, &is)) in mb.actions[row.clone()]
            .iter()
            .zip(&mu[row.clone()])
            .zip(log_std.iter().zip(&inv_sigma))
        {
            let z = (a - m) * is;
            log_pi += -0.5 * z * z - ls - HALF_LN_2PI;
        }
        let log_ratio = log_pi - mb.old_log_probs[i];
        let ratio = log_ratio.exp();
        let adv = mb.advantages[i];
        let clipped = ratio.clamp(1.0 - clip_range, 1.0 + clip_range);
        let (unclipped_term, clipped_term) = (ratio * adv, clipped * adv);
        pg_sum += unclipped_term.min(clipped_term) as f64;
        kl_sum += ((ratio - 1.0) - log_ratio) as f64;
        clipped_rows += ((ratio - 1.0).abs() > clip_range) as usize;
        let flat = clipped_term < unclipped_term && clipped != ratio;
        let d_ratio = if flat { 0.0 } else { -adv / bf };
        let d_log_pi = d_ratio * ratio;
        for j in 0..ad {
            let z = (mb.actions[i * ad + j] - mu[i * ad + j]) * inv_sigma[j];
            ws.d_mu[i * ad + j] = d_log_pi * z * inv_sigma[j];
            d_log_std[j] += d_log_pi * (z * z - 1.0);
        }
    }
    let policy_loss = -pg_sum / b as f64;
    let entropy = gaussian_entropy(log_std) as f64;

    // Value: L_vf and dL/dv.
    let (mut vl_sum, v) = (0.0f64, ws.vf.output());
    ws.d_v.clear();
    for (&v, &r) in v.iter().zip(mb.returns) {
        vl_sum += ((v - r) as f64).powi(2);
        ws.d_v.push(2.0 * vf_coef * (v - r) / bf);
    }
    let value_loss = vl_sum / b as f64;

    // Q: L_q and dL/dq (skipped when q_coef is 0: its gradient is then exactly zero).
    let mut q_loss = 0.0f64;
    let q_buffers = nets.q.first..nets.q.first + 2 * nets.q.layers();
    if q_coef != 0.0 {
        nets.q.forward(params, mb.xa, b, &mut ws.q);
        ws.d_q.clear();
        for (&q, &r) in ws.q.output().iter().zip(mb.returns) {
            q_loss += ((q - r) as f64).powi(2);
            ws.d_q.push(2.0 * q_coef * (q - r) / bf);
        }
        q_loss /= b as f64;
        nets.q.backward(params, &ws.d_q, &mut ws.q, grads);
    } else {
        grads[q_buffers].iter_mut().for_each(|g| g.fill(0.0));
    }

    nets.pi.backward(params, &ws.d_mu, &mut ws.pi, grads);
    nets.vf.backward(params, &ws.d_v, &mut ws.vf, grads);
    let loss = policy_loss - ent_coef as f64 * entropy
        + vf_coef as f64 * value_loss
        + q_coef as f64 * q_loss;
    MinibatchLosses {
        policy_loss,
        value_loss,
        q_loss,
        entropy,
        loss,
        approx_kl: kl_sum / b as f64,
        clip_fraction: clipped_rows as f64 / b as f64,
    }
}

/// Scales the buffers `which` of `grads` so that their joint L2 norm is at most `max_norm`
/// (as `torch.nn.utils.clip_grad_norm_`: `g <- g * max_norm / (norm + 1e-6)` when
/// `norm > max_norm`). Returns the norm before clipping.
pub fn clip_grad_norm(grads: &mut [Vec<f32>], which: &[usize], max_norm: f32) -> f32 {
    let norm = which
        .iter()
        .map(|&i| dense::sum_squares(&grads[i]))
        .sum::<f64>()
        .sqrt() as f32;
    if norm > max_norm {
        let scale = max_norm / (norm + 1e-6);
        for &i in which {
            dense::scale(&mut grads[i], scale);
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
        for (((p, g), m), v) in params
            .iter_mut()
            .zip(grads)
            .zip(&mut self.m)
            .zip(&mut self.v)
        {
            dense::adam_update(
                p,
                g,
                m,
                v,
                self.beta1,
                self.beta2,
                lr / bc1,
                1.0 / bc2.sqrt(),
                self.eps,
            );
        }
    }
}

// ------------------------------------------------------------------------------------------
// Networks: parameter layout, init, burn forward (the critic)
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

    /// The hand-written nets over these buffers.
    fn nets(&self, act: Activation) -> Nets {
        let mlp = |(start, end): (usize, usize)| Mlp {
            dims: std::iter::once(self.shapes[start][0])
                .chain((start..end).step_by(2).map(|i| self.shapes[i][1]))
                .collect(),
            first: start,
            act,
        };
        Nets {
            pi: mlp(self.pi),
            vf: mlp(self.vf),
            q: mlp(self.q),
            log_std: self.log_std,
        }
    }

    /// The buffers under the policy-and-value norm clip (SB3's `policy.parameters()`).
    fn policy_value_buffers(&self) -> Vec<usize> {
        (self.pi.0..self.pi.1)
            .chain(self.vf.0..self.vf.1)
            .chain(std::iter::once(self.log_std))
            .collect()
    }

    /// The Q net's buffers (their own norm clip).
    fn q_buffers(&self) -> Vec<usize> {
        (self.q.0..self.q.1).collect()
    }
}

/// A `[d_in, d_out]` weight as `torch.nn.init.orthogonal_(weight, gain)` makes it for an
/// `nn.Linear(d_in, d_out)`: orthonormal columns if `d_in >= d_out`, else orthonormal rows,
/// times `gain`. (A Gaussian matrix orthonormalised by modified Gram-Schmidt in `f64`: the `Q`
/// of its QR decomposition with a positive diagonal of `R`, as torch's sign correction.)
pub fn orthogonal(d_in: usize, d_out: usize, gain: f32, rng: &mut impl Rng) -> Vec<f32> {
    let (tall, short) = (d_in.max(d_out), d_in.min(d_out));
    let mut cols: Vec<Vec<f64>> = (0..short)
        .map(|_| (0..tall).map(|_| rng.sample(StandardNormal)).collect())
        .collect();
    for j in 0..short {
        let (done, rest) = cols.split_at_mut(j);
        let v = &mut rest[0];
        for q in done.iter() {
            let d: f64 = q.iter().zip(v.iter()).map(|(a, b)| a * b).sum();
            v.iter_mut().zip(q).for_each(|(x, q)| *x -= d * q);
        }
        let norm = v.iter().map(|x| x * x).sum::<f64>().sqrt();
        v.iter_mut().for_each(|x| *x /= norm);
    }
    let mut w = vec![0.0f32; d_in * d_out];
    for r in 0..d_in {
        for c in 0..d_out {
            // Q is tall x short; W = Q when d_in is the tall side, else W = Q^T.
            let q = if d_in >= d_out {
                cols[c][r]
            } else {
                cols[r][c]
            };
            w[r * d_out + c] = gain * q as f32;
        }
    }
    w
}

/// Parameter init from the run's seeded RNG (never burn's global RNG). `ortho_init`: SB3's
/// orthogonal init (gain `sqrt 2` hidden, 0.01 policy head, 1 value and Q heads, zero
/// biases); otherwise PyTorch's default `nn.Linear` init with the policy head scaled by 0.01
/// and its bias zeroed. `log_std = log_std_init`.
fn init_params(
    layout: &Layout,
    ortho_init: bool,
    log_std_init: f32,
    rng: &mut ChaCha8Rng,
) -> Vec<Vec<f32>> {
    let dev = backend::inference_device();
    let mut params: Vec<Vec<f32>> = Vec::with_capacity(layout.shapes.len());
    let is_head = |i: usize| i + 2 == layout.pi.1 || i + 2 == layout.vf.1 || i + 2 == layout.q.1;
    for (i, &[d_in, d_out]) in layout.shapes.iter().enumerate() {
        if i == layout.log_std {
            params.push(vec![log_std_init; d_out]);
        } else if i % 2 == 1 {
            continue; // a bias, pushed with its weight
        } else if ortho_init {
            let gain = if i + 2 == layout.pi.1 {
                0.01
            } else if is_head(i) {
                1.0
            } else {
                std::f32::consts::SQRT_2
            };
            params.push(orthogonal(d_in, d_out, gain, rng));
            params.push(vec![0.0; d_out]);
        } else {
            let lin = backend::seeded_linear(rng, d_in, d_out, &dev);
            let mut w = backend::to_vec(lin.weight.val());
            let mut b = backend::to_vec(lin.bias.expect("bias").val());
            if i + 2 == layout.pi.1 {
                w.iter_mut().for_each(|x| *x *= 0.01);
                b.fill(0.0);
            }
            params.push(w);
            params.push(b);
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

/// The critic MOC differentiates through: constant (non-trainable) copies of the current
/// parameters on the autodiff device, so gradients reach only the caller's inputs (`context`).
pub struct PpoCritic {
    layout: Layout,
    act: Activation,
    p: Vec<Tensor<2>>,
    /// The same parameters as values, and the nets over them (the float form).
    values: Vec<Vec<f32>>,
    nets: Nets,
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
            values: params.to_vec(),
            nets: layout.nets(act),
        }
    }

    /// `[x_0, x_1, ...]` row by row: the nets' input rows from column blocks of `n` rows.
    fn rows(parts: &[(&[f32], usize)], n: usize) -> Vec<f32> {
        let width: usize = parts.iter().map(|(_, w)| w).sum();
        let mut x = Vec::with_capacity(n * width);
        for r in 0..n {
            for (v, w) in parts {
                x.extend_from_slice(&v[r * w..(r + 1) * w]);
            }
        }
        x
    }

    /// Rows of `obs` (checked against `context`, `[n * context_dim]`).
    fn batch_of(&self, obs: &[f32], context: &[f32]) -> Result<usize> {
        let (od, cd) = (self.layout.obs_dim, self.layout.context_dim);
        let n = obs.len() / od;
        if obs.len() != n * od || context.len() != n * cd {
            return Err(MocError::invalid(format!(
                "ppo critic: {} observation and {} context values for observations of {od} \
                 and contexts of {cd}",
                obs.len(),
                context.len()
            )));
        }
        Ok(n)
    }

    /// Columns `from..from + w` of `n` rows of width `width`.
    fn columns(x: &[f32], n: usize, width: usize, from: usize, w: usize) -> Vec<f32> {
        (0..n)
            .flat_map(|r| x[r * width + from..r * width + from + w].iter().copied())
            .collect()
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

    fn values(&self) -> Option<&dyn CriticValues> {
        Some(self)
    }
}

/// The float form: the hand-written nets ([`Mlp::forward`], [`Mlp::input_gradient`]) over the
/// same parameters, the tensor form's functions exactly (the tests compare them with burn).
impl CriticValues for PpoCritic {
    fn q_value_vjp(
        &self,
        obs: &[f32],
        action: &[f32],
        context: &[f32],
        upstream: &mut dyn FnMut(&[f32]) -> Vec<f32>,
    ) -> Result<QValueVjp> {
        let l = &self.layout;
        let (od, cd, ad) = (l.obs_dim, l.context_dim, l.act_dim);
        let n = self.batch_of(obs, context)?;
        if action.len() != n * ad {
            return Err(MocError::invalid(format!(
                "ppo critic: {} action values for {n} rows of {ad}",
                action.len()
            )));
        }
        // Q's input is [s, c, a] (as `Critic::q_value`).
        let x = Self::rows(&[(obs, od), (context, cd), (action, ad)], n);
        let mut cache = MlpCache::default();
        self.nets.q.forward(&self.values, &x, n, &mut cache);
        let q = cache.output().to_vec();
        let d_q = upstream(&q);
        if d_q.len() != n {
            return Err(MocError::invalid(format!(
                "ppo critic: {} gradient values for {n} Q values",
                d_q.len()
            )));
        }
        let mut d_x = Vec::new();
        self.nets
            .q
            .input_gradient(&self.values, &d_q, &mut cache, &mut d_x);
        let width = od + cd + ad;
        Ok(QValueVjp {
            q,
            d_action: Self::columns(&d_x, n, width, od + cd, ad),
            d_context: Self::columns(&d_x, n, width, od, cd),
        })
    }

    fn sample_action(
        &self,
        obs: &[f32],
        context: &[f32],
        seed: u64,
    ) -> Result<(Vec<f32>, Vec<f32>)> {
        let l = &self.layout;
        let (od, cd, ad) = (l.obs_dim, l.context_dim, l.act_dim);
        let n = self.batch_of(obs, context)?;
        let x = Self::rows(&[(obs, od), (context, cd)], n);
        let mut cache = MlpCache::default();
        self.nets.pi.forward(&self.values, &x, n, &mut cache);
        let mean = cache.output();
        let log_std = &self.values[l.log_std];
        // The tensor form's draw: eps row-major from ChaCha8(seed).
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let action: Vec<f32> = (0..n * ad)
            .map(|i| {
                let eps: f32 = rng.sample(StandardNormal);
                mean[i] + log_std[i % ad].exp() * eps
            })
            .collect();
        let log_probs = (0..n)
            .map(|r| {
                gaussian_log_prob(
                    &action[r * ad..(r + 1) * ad],
                    &mean[r * ad..(r + 1) * ad],
                    log_std,
                )
            })
            .collect();
        Ok((action, log_probs))
    }

    fn sample_action_vjp(
        &self,
        obs: &[f32],
        context: &[f32],
        _seed: u64,
        d_action: &[f32],
        d_log_prob: &[f32],
    ) -> Result<Vec<f32>> {
        let l = &self.layout;
        let (od, cd, ad) = (l.obs_dim, l.context_dim, l.act_dim);
        let n = self.batch_of(obs, context)?;
        if d_action.len() != n * ad || d_log_prob.len() != n {
            return Err(MocError::invalid(format!(
                "ppo critic: {} action and {} log-prob gradient values for {n} rows",
                d_action.len(),
                d_log_prob.len()
            )));
        }
        // a' = mu(s, c) + sigma eps: da'/dmu = I. log pi(a') = sum -eps^2/2 - log sigma - ..
        // with eps fixed by the seed does not depend on mu (sigma is state-independent), so
        // d_log_prob adds nothing to dL/dc.
        let x = Self::rows(&[(obs, od), (context, cd)], n);
        let mut cache = MlpCache::default();
        self.nets.pi.forward(&self.values, &x, n, &mut cache);
        let mut d_x = Vec::new();
        self.nets
            .pi
            .input_gradient(&self.values, d_action, &mut cache, &mut d_x);
        Ok(Self::columns(&d_x, n, od + cd, od, cd))
    }
}

// ------------------------------------------------------------------------------------------
// The agent
// ------------------------------------------------------------------------------------------

/// The PPO agent built by [`PpoConfig`].
pub struct PpoAgent {
    config: PpoConfig,
    layout: Layout,
    nets: Nets,
    params: Vec<Vec<f32>>,
    adam: Adam,
    rng: ChaCha8Rng,
    updates: u64,
    critic: PpoCritic,
    // Reused buffers of acting and learning.
    x_buf: Vec<f32>,
    act_pi: MlpCache,
    act_vf: MlpCache,
    ws: Workspace,
    grads: Vec<Vec<f32>>,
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
        let params = init_params(&layout, config.ortho_init, config.log_std_init, &mut rng);
        let adam = Adam::new(&layout.sizes());
        let critic = PpoCritic::new(&layout, config.activation, &params);
        let grads = layout.sizes().iter().map(|&n| vec![0.0; n]).collect();
        Ok(Self {
            nets: layout.nets(config.activation),
            config,
            layout,
            params,
            adam,
            rng,
            updates: 0,
            critic,
            x_buf: Vec::new(),
            act_pi: MlpCache::default(),
            act_vf: MlpCache::default(),
            ws: Workspace::default(),
            grads,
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

    /// One gradient step on a minibatch: `L` and its gradient, the two norm clips, Adam.
    /// Returns the named losses (checked finite) and the policy-and-value gradient norm.
    fn minibatch_step(&mut self, mb: &Minibatch) -> Result<(MinibatchLosses, f64)> {
        let cfg = &self.config;
        let losses = ppo_loss_and_gradient(
            &self.nets,
            &self.params,
            mb,
            cfg.clip_range,
            cfg.ent_coef,
            cfg.vf_coef,
            cfg.q_coef,
            &mut self.ws,
            &mut self.grads,
        );
        for (name, value) in [
            ("policy_loss", losses.policy_loss),
            ("entropy", losses.entropy),
            ("value_loss", losses.value_loss),
            ("q_loss", losses.q_loss),
            ("loss", losses.loss),
        ] {
            if !value.is_finite() {
                return Err(MocError::Numeric(format!(
                    "ppo: {name} is {value} (update {})",
                    self.updates + 1
                )));
            }
        }
        let norm = clip_grad_norm(
            &mut self.grads,
            &self.layout.policy_value_buffers(),
            cfg.max_grad_norm,
        );
        let q_norm = clip_grad_norm(&mut self.grads, &self.layout.q_buffers(), cfg.max_grad_norm);
        if !norm.is_finite() || !q_norm.is_finite() {
            return Err(MocError::Numeric(format!(
                "ppo: gradient norm is {norm} (Q net: {q_norm}) (update {})",
                self.updates + 1
            )));
        }
        self.adam
            .step(cfg.learning_rate, &mut self.params, &self.grads);
        Ok((losses, norm as f64))
    }
}

impl Agent for PpoAgent {
    fn act(&mut self, obs: &[f32], context: &[f32], deterministic: bool) -> ActOutput {
        let n = self.fill_input(obs, context);
        let ad = self.layout.act_dim;
        self.nets
            .pi
            .forward(&self.params, &self.x_buf, n, &mut self.act_pi);
        self.nets
            .vf
            .forward(&self.params, &self.x_buf, n, &mut self.act_vf);
        let mean = self.act_pi.output();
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
                actions.push(mean[r * ad + j] + log_std[j].exp() * eps);
                lp += -0.5 * eps * eps - log_std[j] - HALF_LN_2PI;
            }
            log_probs.push(lp);
        }
        ActOutput {
            actions,
            log_probs,
            values: self.act_vf.output().to_vec(),
        }
    }

    fn values(&mut self, obs: &[f32], context: &[f32]) -> Vec<f32> {
        let n = self.fill_input(obs, context);
        self.nets
            .vf
            .forward(&self.params, &self.x_buf, n, &mut self.act_vf);
        self.act_vf.output().to_vec()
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
        let (input, b_max) = (l.input_dim(), self.config.batch_size.min(n));
        let mut idx: Vec<usize> = (0..n).collect();
        let mut x = Vec::with_capacity(b_max * input);
        let mut xa = Vec::with_capacity(b_max * (input + ad));
        let mut a = Vec::with_capacity(b_max * ad);
        let (mut olp, mut madv, mut mret) = (
            Vec::with_capacity(b_max),
            Vec::with_capacity(b_max),
            Vec::with_capacity(b_max),
        );
        let mut sums = [0.0f64; 8];
        let mut count = 0usize;
        for _epoch in 0..self.config.n_epochs {
            idx.shuffle(&mut self.rng);
            for mb in idx.chunks(self.config.batch_size) {
                for v in [&mut x, &mut xa, &mut a, &mut olp, &mut madv, &mut mret] {
                    v.clear();
                }
                for &i in mb {
                    let (s, c, act) = (
                        &ro.obs[i * od..(i + 1) * od],
                        &ro.contexts[i * cd..(i + 1) * cd],
                        &ro.actions[i * ad..(i + 1) * ad],
                    );
                    x.extend_from_slice(s);
                    x.extend_from_slice(c);
                    xa.extend_from_slice(s);
                    xa.extend_from_slice(c);
                    xa.extend_from_slice(act);
                    a.extend_from_slice(act);
                    olp.push(ro.log_probs[i]);
                    madv.push(adv[i]);
                    mret.push(returns[i]);
                }
                if self.config.normalize_advantage {
                    normalize_advantages(&mut madv);
                }
                let batch = Minibatch {
                    x: &x,
                    xa: &xa,
                    actions: &a,
                    old_log_probs: &olp,
                    advantages: &madv,
                    returns: &mret,
                };
                let (s, norm) = self.minibatch_step(&batch)?;
                for (acc, v) in sums.iter_mut().zip([
                    s.policy_loss,
                    s.value_loss,
                    s.q_loss,
                    s.entropy,
                    s.loss,
                    s.approx_kl,
                    s.clip_fraction,
                    norm,
                ]) {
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

/// A critic with every parameter drawn in `+-0.5` (no zero biases, no 0.01 policy head), so
/// that its input gradients are not near zero: for tests of the float form.
#[cfg(test)]
pub(crate) fn random_critic(
    obs_dim: usize,
    context_dim: usize,
    act_dim: usize,
    act: Activation,
    seed: u64,
) -> PpoCritic {
    let layout = Layout::new(obs_dim, context_dim, act_dim, &[16, 16]);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let params: Vec<Vec<f32>> = layout
        .sizes()
        .iter()
        .map(|&n| (0..n).map(|_| rng.random_range(-0.5..0.5)).collect())
        .collect();
    PpoCritic::new(&layout, act, &params)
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

    /// Catches a float critic that is not the tensor critic: a wrong input order, a missing
    /// activation derivative, a gradient into the wrong columns, another action draw. Values
    /// and vector-Jacobian products are compared with the tensor form and burn's autodiff.
    #[test]
    fn the_float_critic_is_the_tensor_critic_with_autodiff_gradients() {
        let (od, cd, ad, n) = (3, 2, 2, 5);
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let mut draw =
            |k: usize| -> Vec<f32> { (0..k).map(|_| rng.random_range(-1.0..1.0)).collect() };
        let (obs, ctx, act, w_q, w_a) = (
            draw(n * od),
            draw(n * cd),
            draw(n * ad),
            draw(n),
            draw(n * ad),
        );
        for activation in [Activation::Relu, Activation::Tanh] {
            // fast_tanh (the float nets) vs burn's tanh: equal to ~1e-7 per unit.
            let tol = 2e-5;
            let critic = random_critic(od, cd, ad, activation, 9);
            let float = Critic::values(&critic).expect("a float form");
            let dev = backend::device();
            let o = backend::tensor2(obs.clone(), n, od, &dev);
            let c = backend::tensor2(ctx.clone(), n, cd, &dev).require_grad();
            let a = backend::tensor2(act.clone(), n, ad, &dev).require_grad();
            let close = |x: &[f32], y: &[f32], what: &str| {
                assert_eq!(x.len(), y.len(), "{what}");
                for (i, (u, v)) in x.iter().zip(y).enumerate() {
                    assert!(
                        (u - v).abs() <= tol * (1.0 + v.abs()),
                        "{activation:?} {what}[{i}]: {u} vs {v}"
                    );
                }
            };
            // Q and its VJP for L = sum_i w_i Q_i.
            let q_t = Critic::q_value(&critic, o.clone(), a.clone(), c.clone());
            let grads = (q_t.clone() * backend::tensor1(w_q.clone(), &dev))
                .sum()
                .backward();
            let vjp = float
                .q_value_vjp(&obs, &act, &ctx, &mut |q: &[f32]| {
                    assert_eq!(q.len(), n);
                    w_q.clone()
                })
                .unwrap();
            close(&vjp.q, &backend::to_vec(q_t), "q");
            close(
                &vjp.d_action,
                &backend::to_vec(a.grad(&grads).unwrap()),
                "dQ/da",
            );
            close(
                &vjp.d_context,
                &backend::to_vec(c.grad(&grads).unwrap()),
                "dQ/dc",
            );
            // The reparameterised sample and its VJP for L = sum w_a a' + sum log pi'.
            let c = backend::tensor2(ctx.clone(), n, cd, &dev).require_grad();
            let (a_t, lp_t) = Critic::sample_action(&critic, o.clone(), c.clone(), 17);
            let (a_f, lp_f) = float.sample_action(&obs, &ctx, 17).unwrap();
            close(&a_f, &backend::to_vec(a_t.clone()), "a'");
            close(&lp_f, &backend::to_vec(lp_t.clone()), "log pi(a')");
            let loss = (a_t * backend::tensor2(w_a.clone(), n, ad, &dev)).sum() + lp_t.sum();
            let grads = loss.backward();
            let d_c = float
                .sample_action_vjp(&obs, &ctx, 17, &w_a, &vec![1.0; n])
                .unwrap();
            let d_c_t = backend::to_vec(c.grad(&grads).unwrap());
            assert!(
                d_c_t.iter().any(|g| g.abs() > 1e-3),
                "a gradient worth comparing"
            );
            close(&d_c, &d_c_t, "da'/dc");
        }
        // Wrong sizes are errors, not panics or silent truncation.
        let critic = random_critic(od, cd, ad, Activation::Relu, 9);
        let float = Critic::values(&critic).unwrap();
        assert!(float.sample_action(&obs[1..], &ctx, 1).is_err());
        assert!(
            float
                .q_value_vjp(&obs, &act[1..], &ctx, &mut |_| vec![0.0; n])
                .is_err()
        );
        assert!(
            float
                .q_value_vjp(&obs, &act, &ctx, &mut |_| vec![0.0; n - 1])
                .is_err()
        );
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
        let mut g = vec![vec![3.0, 0.0], vec![7.0], vec![4.0]];
        let n = clip_grad_norm(&mut g, &[0, 2], 1.0);
        assert_eq!(n, 5.0);
        let after = (g[0][0] * g[0][0] + g[2][0] * g[2][0]).sqrt();
        assert!((after - 1.0).abs() < 1e-5);
        assert_eq!(g[1], vec![7.0], "a buffer outside the group is untouched");
        // Below the bound nothing changes.
        let mut g = vec![vec![0.3, 0.4]];
        assert_eq!(clip_grad_norm(&mut g, &[0], 1.0), 0.5);
        assert_eq!(g, vec![vec![0.3, 0.4]]);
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

    #[test]
    fn adam_matches_pytorch_formulas() {
        // Two steps on two parameters, against torch.optim.Adam's update written in f64:
        // m_t = b1 m + (1 - b1) g, v_t = b2 v + (1 - b2) g^2,
        // p -= lr / (1 - b1^t) * m_t / (sqrt(v_t) / sqrt(1 - b2^t) + eps).
        let mut adam = Adam::new(&[2]);
        let mut p = vec![vec![1.0f32, -2.0]];
        let grads = [[0.5f32, -3.0], [-0.25, 1.0]];
        let (mut m, mut v, mut want) = ([0.0f64; 2], [0.0f64; 2], [1.0f64, -2.0]);
        for (t, g) in grads.iter().enumerate() {
            adam.step(0.1, &mut p, &[g.to_vec()]);
            let t = t as i32 + 1;
            for i in 0..2 {
                let g = g[i] as f64;
                m[i] = 0.9 * m[i] + 0.1 * g;
                v[i] = 0.999 * v[i] + 0.001 * g * g;
                let denom = v[i].sqrt() / (1.0 - 0.999f64.powi(t)).sqrt() + 1e-5;
                want[i] -= 0.1 / (1.0 - 0.9f64.powi(t)) * m[i] / denom;
            }
            for i in 0..2 {
                assert!(
                    (p[0][i] as f64 - want[i]).abs() < 1e-6,
                    "step {t}: {:?} vs {want:?}",
                    p[0]
                );
            }
        }
        assert_eq!(adam.t, 2);
    }

    #[test]
    fn advantages_are_normalised_with_the_sample_std() {
        // mean 2, sample std 1 (population std would be 0.816: -1.22, 0, 1.22)
        let mut a = vec![1.0, 2.0, 3.0];
        normalize_advantages(&mut a);
        for (x, want) in a.iter().zip([-1.0, 0.0, 1.0]) {
            assert!((x - want).abs() < 1e-6, "{a:?}");
        }
        let mut one = vec![5.0];
        normalize_advantages(&mut one);
        assert_eq!(one, vec![5.0]);
    }

    /// `M M^T` (rows x rows) of a row-major `rows x cols` matrix.
    fn gram_rows(m: &[f32], rows: usize, cols: usize) -> Vec<f64> {
        let mut g = vec![0.0; rows * rows];
        for i in 0..rows {
            for j in 0..rows {
                g[i * rows + j] = (0..cols)
                    .map(|k| m[i * cols + k] as f64 * m[j * cols + k] as f64)
                    .sum();
            }
        }
        g
    }

    fn assert_scaled_identity(g: &[f64], n: usize, scale: f64, what: &str) {
        for i in 0..n {
            for j in 0..n {
                let want = if i == j { scale } else { 0.0 };
                assert!(
                    (g[i * n + j] - want).abs() < 1e-5,
                    "{what} [{i},{j}] = {}",
                    g[i * n + j]
                );
            }
        }
    }

    #[test]
    fn orthogonal_init_has_sb3_gains_and_zero_biases() {
        let agent = PpoAgent::new(PpoConfig::default(), init(3, 2, 1)).unwrap();
        let l = &agent.layout;
        let p = &agent.params;
        // First layer [4 x 64]: orthonormal rows times sqrt 2 (torch: orthonormal columns of
        // the [64 x 4] weight).
        assert_eq!(l.shapes[l.pi.0], [4, 64]);
        assert_scaled_identity(&gram_rows(&p[l.pi.0], 4, 64), 4, 2.0, "pi W0 W0^T");
        // Hidden [64 x 64]: orthogonal times sqrt 2.
        assert_scaled_identity(&gram_rows(&p[l.vf.0 + 2], 64, 64), 64, 2.0, "V W1 W1^T");
        // Heads [64 x n_out]: orthonormal columns times the head's gain.
        let col_norm = |w: &[f32], cols: usize, c: usize| {
            w.iter()
                .skip(c)
                .step_by(cols)
                .map(|x| (*x as f64).powi(2))
                .sum::<f64>()
                .sqrt()
        };
        for c in 0..2 {
            assert!(
                (col_norm(&p[l.pi.1 - 2], 2, c) - 0.01).abs() < 1e-6,
                "policy head"
            );
        }
        assert!(
            (col_norm(&p[l.vf.1 - 2], 1, 0) - 1.0).abs() < 1e-5,
            "value head"
        );
        assert!((col_norm(&p[l.q.1 - 2], 1, 0) - 1.0).abs() < 1e-5, "Q head");
        for i in (1..l.log_std).step_by(2) {
            assert!(p[i].iter().all(|&b| b == 0.0), "bias {i} is not zero");
        }
        assert_eq!(p[l.log_std], vec![0.0, 0.0]);
        // Different seeds, different weights; the same seed, the same weights.
        let other = PpoAgent::new(
            PpoConfig::default(),
            AgentInit {
                seed: 4,
                ..init(3, 2, 1)
            },
        );
        assert_ne!(other.unwrap().params[0], p[0]);
        let same = PpoAgent::new(PpoConfig::default(), init(3, 2, 1)).unwrap();
        assert_eq!(same.params, *p);
    }

    /// The loss of [`ppo_loss_and_gradient`] built as a burn graph, and burn autodiff's
    /// gradient of it for every parameter buffer: the reference the hand-written backward
    /// pass must equal.
    #[allow(clippy::too_many_arguments)]
    fn burn_loss_and_gradient(
        layout: &Layout,
        act: Activation,
        params: &[Vec<f32>],
        mb: &Minibatch,
        clip_range: f32,
        ent_coef: f32,
        vf_coef: f32,
        q_coef: f32,
    ) -> (f64, Vec<Vec<f32>>) {
        let dev = backend::device();
        let b = mb.old_log_probs.len();
        let p: Vec<Tensor<2>> = params
            .iter()
            .zip(&layout.shapes)
            .map(|(v, [r, c])| backend::tensor2(v.clone(), *r, *c, &dev).require_grad())
            .collect();
        let x = backend::tensor2(mb.x.to_vec(), b, layout.input_dim(), &dev);
        let a = backend::tensor2(mb.actions.to_vec(), b, layout.act_dim, &dev);
        let old_lp = backend::tensor1(mb.old_log_probs.to_vec(), &dev);
        let adv = backend::tensor1(mb.advantages.to_vec(), &dev);
        let ret = backend::tensor1(mb.returns.to_vec(), &dev);
        let mean = mlp_t(&p, layout.pi, x.clone(), act);
        let log_std = p[layout.log_std].clone();
        let ratio = (log_prob_t(mean, log_std.clone(), a.clone()) - old_lp).exp();
        let pg_loss = clipped_surrogate(ratio, adv, clip_range);
        let entropy = (log_std + (0.5 + HALF_LN_2PI)).sum();
        let v = mlp_t(&p, layout.vf, x.clone(), act).squeeze_dim::<1>(1);
        let v_loss = (v - ret.clone()).square().mean();
        let q = mlp_t(&p, layout.q, cat_cols(vec![x, a]), act).squeeze_dim::<1>(1);
        let q_loss = (q - ret).square().mean();
        let loss = pg_loss - entropy * ent_coef + v_loss * vf_coef + q_loss * q_coef;
        let value = backend::to_vec(loss.clone())[0] as f64;
        let grads = loss.backward();
        let g = p
            .iter()
            .zip(params)
            .map(|(t, v)| match t.grad(&grads) {
                Some(gr) => backend::to_vec(gr),
                None => vec![0.0; v.len()],
            })
            .collect();
        (value, g)
    }

    #[test]
    fn hand_written_gradients_equal_burn_autodiff() {
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        let (od, cd, ad, b) = (4, 2, 3, 10);
        for (act, hidden) in [
            (Activation::Tanh, vec![20, 7]),
            (Activation::Relu, vec![20, 7]),
            (Activation::Tanh, vec![64, 64]),
        ] {
            let layout = Layout::new(od, cd, ad, &hidden);
            let nets = layout.nets(act);
            let mut u = |n: usize, s: f32| -> Vec<f32> {
                (0..n).map(|_| rng.random_range(-s..s)).collect()
            };
            let params: Vec<Vec<f32>> = layout
                .shapes
                .iter()
                .map(|[r, c]| u(r * c, 1.0 / (*r as f32).sqrt()))
                .collect();
            let x = u(b * (od + cd), 1.0);
            let actions = u(b * ad, 1.5);
            let advantages = u(b, 2.0);
            let returns = u(b, 3.0);
            // Old log-probs around the current ones, so that ratios fall on both sides of the
            // clip range.
            let mut ws = Workspace::default();
            nets.pi.forward(&params, &x, b, &mut ws.pi);
            let noise = u(b, 0.3);
            let old_log_probs: Vec<f32> = (0..b)
                .map(|i| {
                    let r = i * ad..(i + 1) * ad;
                    gaussian_log_prob(
                        &actions[r.clone()],
                        &ws.pi.output()[r],
                        &params[layout.log_std],
                    ) + noise[i]
                })
                .collect();
            let xa: Vec<f32> = (0..b)
                .flat_map(|i| {
                    x[i * (od + cd)..(i + 1) * (od + cd)]
                        .iter()
                        .chain(&actions[i * ad..(i + 1) * ad])
                        .copied()
                        .collect::<Vec<_>>()
                })
                .collect();
            let mb = Minibatch {
                x: &x,
                xa: &xa,
                actions: &actions,
                old_log_probs: &old_log_probs,
                advantages: &advantages,
                returns: &returns,
            };
            let (clip, ent, vf, qc) = (0.2, 0.01, 0.5, 0.7);
            let mut grads: Vec<Vec<f32>> = params.iter().map(|p| vec![f32::NAN; p.len()]).collect();
            let losses =
                ppo_loss_and_gradient(&nets, &params, &mb, clip, ent, vf, qc, &mut ws, &mut grads);
            assert!(
                losses.clip_fraction > 0.1 && losses.clip_fraction < 0.9,
                "both sides of the clip are exercised: {}",
                losses.clip_fraction
            );
            let (loss, reference) =
                burn_loss_and_gradient(&layout, act, &params, &mb, clip, ent, vf, qc);
            assert!(
                (losses.loss - loss).abs() < 1e-5 * (1.0 + loss.abs()),
                "{losses:?} vs {loss}"
            );
            for (i, (g, r)) in grads.iter().zip(&reference).enumerate() {
                assert!(
                    r.iter().any(|&v| v != 0.0),
                    "buffer {i} has a zero reference gradient"
                );
                for (e, (g, r)) in g.iter().zip(r).enumerate() {
                    assert!(
                        (g - r).abs() <= 1e-5 + 1e-3 * r.abs(),
                        "{act:?} {hidden:?} buffer {i} {:?} [{e}]: hand {g}, burn {r}",
                        layout.shapes[i]
                    );
                }
            }
        }
    }

    #[test]
    fn q_net_never_shrinks_the_policy_and_value_steps() {
        // A huge Q loss (q_coef 1000) with a tight norm bound: under one global clip it would
        // scale the policy's and value's gradients down; with its own clip they are SB3's.
        let config = |q_coef| PpoConfig {
            n_steps: 32,
            batch_size: 16,
            n_epochs: 2,
            max_grad_norm: 0.5,
            q_coef,
            ..PpoConfig::default()
        };
        let mut small = PpoAgent::new(config(0.0), init(3, 2, 1)).unwrap();
        let mut huge = PpoAgent::new(config(1000.0), init(3, 2, 1)).unwrap();
        let ro = fixed_rollout(&mut small, 32);
        let _ = fixed_rollout(&mut huge, 32); // same RNG draws in both agents
        small.learn(&ro).unwrap();
        huge.learn(&ro).unwrap();
        let pv = small.layout.policy_value_buffers();
        for &i in &pv {
            assert_eq!(small.params[i], huge.params[i], "buffer {i} differs");
        }
        let q = small.layout.q_buffers();
        assert!(
            q.iter().any(|&i| small.params[i] != huge.params[i]),
            "Q net did not learn"
        );
        // q_coef = 0: the Q net does not move at all.
        let fresh = PpoAgent::new(config(0.0), init(3, 2, 1)).unwrap();
        for &i in &q {
            assert_eq!(small.params[i], fresh.params[i]);
        }
    }
}
