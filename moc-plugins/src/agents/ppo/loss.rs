//! PPO's loss on one minibatch and its gradient, written out by hand (Schulman et al., 2017;
//! the symbols of the paper and of SB3's `ppo.py`):
//!
//! ```text
//! delta_t   = r_t + gamma V(s_{t+1}) (1 - done_t) - V(s_t)         TD error
//! A_t       = delta_t + gamma lambda (1 - done_t) A_{t+1}          GAE(lambda) (moc_api::agent::gae)
//! R_t       = A_t + V(s_t)                                         lambda-return, value target
//! A_t      <- (A_t - mean A) / (std_{n-1} A + 1e-8)                per minibatch (normalize_advantages)
//! log pi(a|s,c) = sum_j -z_j^2 / 2 - log sigma_j - ln(2 pi) / 2,   z_j = (a_j - mu_j(s,c)) / sigma_j
//! r_t(theta)    = exp(log pi_theta(a_t|s_t,c_t) - log pi_old(a_t|s_t,c_t))
//! L^CLIP    = -mean_t min(r_t A_t, clip(r_t, 1 - eps, 1 + eps) A_t)
//! L^VF      = mean_t (V(s_t,c_t) - R_t)^2
//! L^Q       = mean_t (Q(s_t,a_t,c_t) - R_t)^2                      the critic MOC's outer step uses
//! H[pi]     = sum_j (log sigma_j + (1 + ln 2 pi) / 2)
//! L         = L^CLIP - c_ent H[pi] + c_vf L^VF + c_q L^Q
//! ```
//!
//! and its gradient (B rows):
//!
//! ```text
//! dL/dr_i          = -A_i / B, or 0 where the clipped term is the smaller one and flat
//!                    (A_i > 0 and r_i > 1 + eps, or A_i < 0 and r_i < 1 - eps)
//! dL/dlog pi_i     = dL/dr_i r_i
//! dL/dmu_ij        = dL/dlog pi_i z_ij / sigma_j
//! dL/dlog sigma_j  = sum_i dL/dlog pi_i (z_ij^2 - 1) - c_ent          (dH/dlog sigma_j = 1)
//! dL/dv_i          = 2 c_vf (v_i - R_i) / B
//! dL/dq_i          = 2 c_q (q_i - R_i) / B
//! ```
//!
//! then `dL/dmu`, `dL/dv`, `dL/dq` flow back through each MLP ([`Mlp::backward`](crate::numeric::dense::Mlp::backward)), and the
//! gradient norm is clipped as `torch.nn.utils.clip_grad_norm_` ([`clip_grad_norm`]).
//! At a truncation (time limit) `V(s_{t+1})` is the value of the true final observation
//! (`Rollout::truncation_values`) and the GAE recursion is cut; at a termination there is no
//! bootstrap at all. The burn forms ([`clipped_surrogate`], [`log_prob_t`]) are the reference
//! the hand-written gradient is tested against and what the critic differentiates.

use moc_api::backend::Tensor;

use super::nets::Nets;
use crate::numeric::dense::{self, MlpCache};

pub use moc_api::agent::gae;

/// `0.5 * ln(2 pi)`.
pub const HALF_LN_2PI: f32 = 0.918_938_5;

/// One dimension's term of the diagonal Gaussian's log-density at the standardised action
/// `z = (a - mu) / sigma`: `-z^2 / 2 - log sigma - ln(2 pi) / 2`. The one log-prob formula:
/// acting, the loss and the critic's float form sum it over dimensions.
#[inline(always)]
pub fn log_density(z: f32, log_std: f32) -> f32 {
    -0.5 * z * z - log_std - HALF_LN_2PI
}

/// `log N(a; mu, diag(sigma^2)) = sum_j log_density((a_j - mu_j) / sigma_j, log sigma_j)`.
pub fn gaussian_log_prob(action: &[f32], mean: &[f32], log_std: &[f32]) -> f32 {
    action
        .iter()
        .zip(mean)
        .zip(log_std)
        .map(|((a, m), ls)| log_density((a - m) / ls.exp(), *ls))
        .sum()
}

/// Entropy of the diagonal Gaussian: `H = sum_j (log sigma_j + (1 + ln 2 pi) / 2)`.
pub fn gaussian_entropy(log_std: &[f32]) -> f32 {
    log_std.iter().map(|ls| ls + 0.5 + HALF_LN_2PI).sum()
}

/// `log pi(a | s, c)` for a batch on tensors (the same formula as [`log_density`]):
/// `mean [B, A]`, `log_std [1, A]`, `action [B, A]` -> `[B]`.
pub fn log_prob_t(mean: Tensor<2>, log_std: Tensor<2>, action: Tensor<2>) -> Tensor<1> {
    let z = (action - mean) / log_std.clone().exp();
    let per_dim = z.square() * (-0.5) - log_std - HALF_LN_2PI;
    per_dim.sum_dim(1).squeeze_dim::<1>(1)
}

/// Clipped surrogate `L_clip = -mean(min(ratio * A, clip(ratio, 1 - eps, 1 + eps) * A))`,
/// shape `[1]` (burn; the reference the hand-written gradient is tested against).
pub fn clipped_surrogate(ratio: Tensor<1>, adv: Tensor<1>, clip_range: f32) -> Tensor<1> {
    let unclipped = ratio.clone() * adv.clone();
    let clipped = ratio.clamp(1.0 - clip_range, 1.0 + clip_range) * adv;
    unclipped.min_pair(clipped).mean().neg()
}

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
    /// Per-row weights `w_i` of the loss's row means (`None`: all 1): `L(w) = -1/B sum_i w_i
    /// min(..) - c_ent H + c_vf / B sum_i w_i (v_i - R_i)^2 + c_q / B sum_i w_i (q_i - R_i)^2`
    /// (MOC's per-episode influence; training never weights).
    pub weights: Option<&'a [f32]>,
}

/// The loss's coefficients: `eps`, `c_ent`, `c_vf`, `c_q`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LossCoefficients {
    /// Clipping `eps` of the surrogate.
    pub clip_range: f32,
    /// `c_ent`.
    pub ent_coef: f32,
    /// `c_vf`.
    pub vf_coef: f32,
    /// `c_q`.
    pub q_coef: f32,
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

/// Reused buffers of the minibatch update.
#[derive(Clone, Debug, Default)]
pub struct Workspace {
    pub(super) pi: MlpCache,
    pub(super) vf: MlpCache,
    pub(super) q: MlpCache,
    /// `dL/dmu`, `dL/dv`, `dL/dq` of the last [`ppo_loss_and_gradient`] (`d_q` empty when
    /// `q_coef` is 0).
    pub(super) d_mu: Vec<f32>,
    pub(super) d_v: Vec<f32>,
    pub(super) d_q: Vec<f32>,
}

/// Sums over a minibatch's rows of the policy terms.
struct PolicySums {
    /// `sum_i min(r_i A_i, clip(r_i) A_i)`.
    surrogate: f64,
    /// `sum_i (r_i - 1) - log r_i`.
    approx_kl: f64,
    /// Rows with `|r_i - 1| > eps`.
    clipped_rows: usize,
}

/// The policy part of the backward pass: `dL/dmu` into `d_mu` (`B x A`) and
/// `dL/dlog sigma` into `d_log_std` (which starts at `-c_ent`, the entropy's share).
fn policy_gradient(
    mu: &[f32],
    mb: &Minibatch,
    log_std: &[f32],
    c: &LossCoefficients,
    d_mu: &mut Vec<f32>,
    d_log_std: &mut [f32],
) -> PolicySums {
    let (b, ad) = (mb.old_log_probs.len(), log_std.len());
    let bf = b as f32;
    let inv_sigma: Vec<f32> = log_std.iter().map(|ls| (-ls).exp()).collect();
    d_mu.clear();
    d_mu.resize(b * ad, 0.0);
    d_log_std.fill(-c.ent_coef);
    let mut sums = PolicySums {
        surrogate: 0.0,
        approx_kl: 0.0,
        clipped_rows: 0,
    };
    for i in 0..b {
        let row = i * ad..(i + 1) * ad;
        let mut log_pi = 0.0f32;
        for ((&a, &m), (&ls, &is)) in mb.actions[row.clone()]
            .iter()
            .zip(&mu[row.clone()])
            .zip(log_std.iter().zip(&inv_sigma))
        {
            log_pi += log_density((a - m) * is, ls);
        }
        let log_ratio = log_pi - mb.old_log_probs[i];
        let ratio = log_ratio.exp();
        let adv = mb.advantages[i];
        let clipped = ratio.clamp(1.0 - c.clip_range, 1.0 + c.clip_range);
        let (unclipped_term, clipped_term) = (ratio * adv, clipped * adv);
        sums.surrogate += unclipped_term.min(clipped_term) as f64;
        sums.approx_kl += ((ratio - 1.0) - log_ratio) as f64;
        sums.clipped_rows += ((ratio - 1.0).abs() > c.clip_range) as usize;
        let flat = clipped_term < unclipped_term && clipped != ratio;
        let w = mb.weights.map_or(1.0, |w| w[i]);
        let d_ratio = if flat { 0.0 } else { -adv * w / bf };
        let d_log_pi = d_ratio * ratio;
        for j in 0..ad {
            let z = (mb.actions[i * ad + j] - mu[i * ad + j]) * inv_sigma[j];
            d_mu[i * ad + j] = d_log_pi * z * inv_sigma[j];
            d_log_std[j] += d_log_pi * (z * z - 1.0);
        }
    }
    sums
}

/// `mean (y_i - R_i)^2` and its gradient `2 coef w_i (y_i - R_i) / B` into `d_y` (`w_i` the
/// row weights, default 1; the value is unweighted).
fn squared_error(
    y: &[f32],
    returns: &[f32],
    coef: f32,
    weights: Option<&[f32]>,
    d_y: &mut Vec<f32>,
) -> f64 {
    let (mut sum, bf) = (0.0f64, returns.len() as f32);
    d_y.clear();
    for (i, (&y, &r)) in y.iter().zip(returns).enumerate() {
        sum += ((y - r) as f64).powi(2);
        let w = weights.map_or(1.0, |w| w[i]);
        d_y.push(2.0 * coef * w * (y - r) / bf);
    }
    sum / returns.len() as f64
}

/// `L` of one minibatch and its gradient `dL/dtheta` for every parameter buffer, written into
/// `grads` (same indexing as `params`): the forward pass ([`ppo_loss_outputs`]), then the
/// backward pass of the module's equations through the three nets.
pub fn ppo_loss_and_gradient(
    nets: &Nets,
    params: &[Vec<f32>],
    mb: &Minibatch,
    c: &LossCoefficients,
    ws: &mut Workspace,
    grads: &mut [Vec<f32>],
) -> MinibatchLosses {
    let losses = ppo_loss_outputs(nets, params, mb, c, ws, &mut grads[nets.log_std]);
    if c.q_coef != 0.0 {
        nets.q.backward(params, &ws.d_q, &mut ws.q, grads);
    } else {
        // Its gradient is exactly zero.
        let q_buffers = nets.q.first..nets.q.first + 2 * nets.q.layers();
        grads[q_buffers].iter_mut().for_each(|g| g.fill(0.0));
    }
    nets.pi.backward(params, &ws.d_mu, &mut ws.pi, grads);
    nets.vf.backward(params, &ws.d_v, &mut ws.vf, grads);
    losses
}

/// The forward half of [`ppo_loss_and_gradient`]: `L` of one minibatch, with `dL/dmu`,
/// `dL/dv` and `dL/dq` left in `ws` beside the nets' caches (ready for a backward pass;
/// `d_q` empty and the Q net not run when `q_coef` is 0) and `dL/dlog sigma` written into
/// `d_log_std`. Nothing flows back through the nets.
pub fn ppo_loss_outputs(
    nets: &Nets,
    params: &[Vec<f32>],
    mb: &Minibatch,
    c: &LossCoefficients,
    ws: &mut Workspace,
    d_log_std: &mut [f32],
) -> MinibatchLosses {
    let b = mb.old_log_probs.len();
    nets.pi.forward(params, mb.x, b, &mut ws.pi);
    nets.vf.forward(params, mb.x, b, &mut ws.vf);
    let log_std = &params[nets.log_std];

    // Policy: L_clip and dL/dmu, dL/dlog sigma.
    let policy = policy_gradient(ws.pi.output(), mb, log_std, c, &mut ws.d_mu, d_log_std);
    let policy_loss = -policy.surrogate / b as f64;
    let entropy = gaussian_entropy(log_std) as f64;

    // Value: L_vf and dL/dv.
    let value_loss = squared_error(
        ws.vf.output(),
        mb.returns,
        c.vf_coef,
        mb.weights,
        &mut ws.d_v,
    );

    // Q: L_q and dL/dq (skipped when q_coef is 0: its gradient is then exactly zero).
    let mut q_loss = 0.0f64;
    if c.q_coef != 0.0 {
        nets.q.forward(params, mb.xa, b, &mut ws.q);
        q_loss = squared_error(ws.q.output(), mb.returns, c.q_coef, mb.weights, &mut ws.d_q);
    } else {
        ws.d_q.clear();
    }
    let loss = policy_loss - c.ent_coef as f64 * entropy
        + c.vf_coef as f64 * value_loss
        + c.q_coef as f64 * q_loss;
    MinibatchLosses {
        policy_loss,
        value_loss,
        q_loss,
        entropy,
        loss,
        approx_kl: policy.approx_kl / b as f64,
        clip_fraction: policy.clipped_rows as f64 / b as f64,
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
