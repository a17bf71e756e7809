//! The agent contract: acts on (observation, curriculum context), learns from rollouts, and
//! exposes the critic that MOC's outer objective differentiates through.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::backend::Tensor;
use crate::error::Result;
use crate::space::BoxSpace;

/// Sizes an agent is built for.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AgentInit {
    /// Observation size.
    pub obs_dim: usize,
    /// Action space (the agent's outputs are mapped into it by the env's clipping).
    pub action: BoxSpace,
    /// Size of the curriculum context concatenated to the observation (0 for none).
    pub context_dim: usize,
    /// Number of environment copies stepped together.
    pub n_envs: usize,
    /// Seed of the agent's parameter init and action sampling.
    pub seed: u64,
}

/// Actions for a batch of observations.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ActOutput {
    /// `batch * action_dim` actions, row-major.
    pub actions: Vec<f32>,
    /// `log pi(a | s, c)` per row.
    pub log_probs: Vec<f32>,
    /// `V(s, c)` per row.
    pub values: Vec<f32>,
}

/// `n_steps x n_envs` transitions, time-major (`index = t * n_envs + env`).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Rollout {
    /// Copies stepped together.
    pub n_envs: usize,
    /// Steps per copy.
    pub n_steps: usize,
    /// Observation size.
    pub obs_dim: usize,
    /// Action size.
    pub act_dim: usize,
    /// Context size (0 for none).
    pub context_dim: usize,
    /// Observations `s_t`.
    pub obs: Vec<f32>,
    /// Curriculum contexts `c_t` the agent acted on.
    pub contexts: Vec<f32>,
    /// Actions `a_t`.
    pub actions: Vec<f32>,
    /// `log pi(a_t | s_t, c_t)` at collection time.
    pub log_probs: Vec<f32>,
    /// `V(s_t, c_t)` at collection time.
    pub values: Vec<f32>,
    /// Rewards `r_t` the agent learns from: environment reward plus the curriculum's shaping
    /// `F(s_t, s_{t+1})`.
    pub rewards: Vec<f32>,
    /// The curriculum's shaping `F(s_t, s_{t+1})` included in `rewards[t]` (0 without
    /// shaping), so `rewards - shaping` is the environment reward.
    pub shaping: Vec<f32>,
    /// [`crate::EpisodePlan::tag`] of the episode each transition belongs to.
    pub tags: Vec<u64>,
    /// The episode ended in a terminal state after step `t`.
    pub terminated: Vec<bool>,
    /// The episode was truncated after step `t`.
    pub truncated: Vec<bool>,
    /// `V(s_{t+1})` of the final observation where `truncated[t]` (0 elsewhere): time-limit
    /// bootstrapping.
    pub truncation_values: Vec<f32>,
    /// Observations `s_{t+1}` (the true next observation, also at episode ends).
    pub next_obs: Vec<f32>,
    /// `V(s_T, c_T)` of the observation after the last step, per copy.
    pub last_values: Vec<f32>,
}

impl Rollout {
    /// An empty rollout with capacity for `n_steps * n_envs` transitions.
    pub fn with_capacity(
        n_envs: usize,
        n_steps: usize,
        obs_dim: usize,
        act_dim: usize,
        context_dim: usize,
    ) -> Self {
        let n = n_envs * n_steps;
        Self {
            n_envs,
            n_steps: 0,
            obs_dim,
            act_dim,
            context_dim,
            obs: Vec::with_capacity(n * obs_dim),
            contexts: Vec::with_capacity(n * context_dim),
            actions: Vec::with_capacity(n * act_dim),
            log_probs: Vec::with_capacity(n),
            values: Vec::with_capacity(n),
            rewards: Vec::with_capacity(n),
            shaping: Vec::with_capacity(n),
            tags: Vec::with_capacity(n),
            terminated: Vec::with_capacity(n),
            truncated: Vec::with_capacity(n),
            truncation_values: Vec::with_capacity(n),
            next_obs: Vec::with_capacity(n * obs_dim),
            last_values: Vec::new(),
        }
    }

    /// Number of transitions (`n_steps * n_envs`).
    pub fn len(&self) -> usize {
        self.rewards.len()
    }

    /// Whether no transition is stored.
    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }

    /// Empties the rollout, keeping its buffers.
    pub fn clear(&mut self) {
        self.n_steps = 0;
        for v in [
            &mut self.obs,
            &mut self.contexts,
            &mut self.actions,
            &mut self.log_probs,
            &mut self.values,
            &mut self.rewards,
            &mut self.shaping,
            &mut self.truncation_values,
            &mut self.next_obs,
            &mut self.last_values,
        ] {
            v.clear();
        }
        self.tags.clear();
        self.terminated.clear();
        self.truncated.clear();
    }

    /// GAE(lambda) advantages and returns of this rollout (see [`gae`]).
    pub fn gae(&self, gamma: f32, lambda: f32) -> (Vec<f32>, Vec<f32>) {
        gae(
            &self.rewards,
            &self.values,
            &self.terminated,
            &self.truncated,
            &self.truncation_values,
            &self.last_values,
            self.n_envs,
            gamma,
            lambda,
        )
    }
}

/// GAE(lambda) over a time-major rollout (`index = t * n_envs + env`).
///
/// * `terminated[i]`: no bootstrap after step `i` (`V(s_{t+1}) := 0`), recursion cut.
/// * `truncated[i]` (and not terminated): bootstrap with `truncation_values[i]` (the value of
///   the true final observation), recursion cut (the next row is a new episode).
/// * otherwise bootstrap with `V(s_{t+1})` of the next row, or `last_values` after the last step.
///
/// Returns `(advantages A_t, returns R_t = A_t + V(s_t))`.
#[allow(clippy::too_many_arguments)]
pub fn gae(
    rewards: &[f32],
    values: &[f32],
    terminated: &[bool],
    truncated: &[bool],
    truncation_values: &[f32],
    last_values: &[f32],
    n_envs: usize,
    gamma: f32,
    lambda: f32,
) -> (Vec<f32>, Vec<f32>) {
    let n = rewards.len();
    assert!(
        n_envs > 0 && n.is_multiple_of(n_envs),
        "gae: rollout size {n} vs n_envs {n_envs}"
    );
    let n_steps = n / n_envs;
    let mut adv = vec![0.0f32; n];
    #[allow(clippy::needless_range_loop)] // e indexes the interleaved rows, not just last_values
    for e in 0..n_envs {
        let mut next_adv = 0.0f32; // A_{t+1}
        for t in (0..n_steps).rev() {
            let i = t * n_envs + e;
            let (delta, carry) = if terminated[i] {
                (rewards[i] - values[i], 0.0)
            } else if truncated[i] {
                (rewards[i] + gamma * truncation_values[i] - values[i], 0.0)
            } else {
                let v_next = if t + 1 == n_steps {
                    last_values[e]
                } else {
                    values[i + n_envs]
                };
                (rewards[i] + gamma * v_next - values[i], 1.0)
            };
            next_adv = delta + gamma * lambda * carry * next_adv;
            adv[i] = next_adv;
        }
    }
    let returns = adv.iter().zip(values).map(|(a, v)| a + v).collect();
    (adv, returns)
}

/// The adjoint of [`gae`]: given `d_adv = dL/dA_t` per row, `dL/dr_t` per row.
///
/// GAE is linear in the rewards: `A_t = sum_{k >= t} (gamma lambda)^{k - t} delta_k` up to the
/// first episode end at or after `t`, and `delta_k` holds `r_k` with weight 1, so
/// `dL/dr_k = sum_{t <= k} (gamma lambda)^{k - t} dL/dA_t` over the rows of `k`'s episode up to
/// `k`: the forward recursion `acc_k = dL/dA_k + gamma lambda carry_{k-1} acc_{k-1}`, where
/// `carry_{k-1}` is 0 after a termination or truncation at `k - 1`. A gradient of the returns
/// `R_t = A_t + V(s_t)` (values constant) adds to `d_adv` unchanged.
pub fn gae_adjoint(
    d_adv: &[f32],
    terminated: &[bool],
    truncated: &[bool],
    n_envs: usize,
    gamma: f32,
    lambda: f32,
) -> Vec<f32> {
    let n = d_adv.len();
    assert!(
        n_envs > 0 && n.is_multiple_of(n_envs),
        "gae_adjoint: rollout size {n} vs n_envs {n_envs}"
    );
    let mut d_rewards = vec![0.0f32; n];
    for e in 0..n_envs {
        let mut acc = 0.0f32;
        for t in 0..n / n_envs {
            let i = t * n_envs + e;
            acc += d_adv[i];
            d_rewards[i] = acc;
            let carry = if terminated[i] || truncated[i] {
                0.0
            } else {
                1.0
            };
            acc *= gamma * lambda * carry;
        }
    }
    d_rewards
}

/// Named scalar metrics of one update (losses, KL, clip fraction, ...).
pub type LearnStats = BTreeMap<String, f64>;

/// The agent's inner loss on a rollout at given parameters and its gradients
/// ([`Agent::inner_gradient`]): what MOC's unrolled outer step differentiates through.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct InnerGradient {
    /// `J_inner(phi)` on the rollout.
    pub loss: f32,
    /// `dJ_inner/dphi`, flat in the order of [`Agent::parameters`].
    pub parameters: Vec<f32>,
    /// `dJ_inner/dr_t` per row of the rollout (the reward curriculum's `F` enters the rewards,
    /// so this is also `dJ_inner/dF_t`).
    pub rewards: Vec<f32>,
    /// `dJ_inner/dc_t`, `[n * context_dim]`, per row of the rollout.
    pub contexts: Vec<f32>,
    /// The per-row terms `l_t` of `J_inner` (empty if the agent does not split its loss):
    /// `J_inner = sum_t l_t + (terms of no row, e.g. PPO's entropy bonus)`, batch statistics
    /// (e.g. the advantages' normalisation) held as constants. The weighted inner loss of
    /// [`Agent::weighted_inner_gradient`] is `sum_t w_t l_t + (the same other terms)`.
    pub row_terms: Vec<f32>,
}

/// Which gradients [`Agent::inner_gradient`] computes; one not asked for comes back empty
/// (each costs a backward pass through the agent's nets).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct InnerParts {
    /// `dJ_inner/dphi` ([`InnerGradient::parameters`]).
    pub parameters: bool,
    /// `dJ_inner/dr` and `dJ_inner/dc` ([`InnerGradient::rewards`], [`InnerGradient::contexts`]).
    pub curriculum: bool,
}

impl InnerParts {
    /// Every gradient.
    pub const ALL: Self = Self {
        parameters: true,
        curriculum: true,
    };
    /// `dJ_inner/dphi` only (the virtual step).
    pub const PARAMETERS: Self = Self {
        parameters: true,
        curriculum: false,
    };
    /// The curriculum outputs' gradients only (the mixed term's differences).
    pub const CURRICULUM: Self = Self {
        parameters: false,
        curriculum: true,
    };
    /// No gradient: the loss and its row terms ([`InnerGradient::row_terms`]), a forward pass.
    pub const ROW_TERMS: Self = Self {
        parameters: false,
        curriculum: false,
    };
}

/// The agent's optimiser as a frozen diagonal preconditioner ([`Agent::preconditioner`]).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Preconditioner {
    /// `P` per parameter (flat, the order of [`Agent::parameters`]): for Adam
    /// `1 / (sqrt(v_hat) + eps)` of its current second moments.
    pub diagonal: Vec<f32>,
    /// What one update moves along `-P dJ/dphi`: the learning rate times the optimiser steps
    /// of one [`Agent::learn`] on a rollout of the given size.
    pub step_size: f32,
}

/// The error of an [`Agent`] method the agent does not implement for MOC's unrolled outer
/// step (`outer = "unrolled"`).
pub fn unrolled_unsupported(agent: &str, method: &str) -> crate::MocError {
    crate::MocError::invalid(format!(
        "agent {agent} does not support the unrolled outer step (Agent::{method}); use moc's \
         outer = \"first-order\""
    ))
}

/// The differentiable critic MOC's outer objective needs.
///
/// Tensors are on the autodiff device; gradients flow from the outputs into the `context`
/// inputs (and so into whatever produced them), never into the agent's own parameters unless
/// the caller asks for it.
pub trait Critic {
    /// `Q(s, a, c)` for a batch: `obs [B, obs_dim]`, `action [B, act_dim]`,
    /// `context [B, context_dim]` -> `[B]`.
    fn q_value(&self, obs: Tensor<2>, action: Tensor<2>, context: Tensor<2>) -> Tensor<1>;

    /// Samples `a' ~ pi(. | s, c)` with the reparameterisation trick (so gradients flow into
    /// `context`) and returns `(a', log pi(a' | s, c))`, shapes `[B, act_dim]` and `[B]`.
    fn sample_action(
        &self,
        obs: Tensor<2>,
        context: Tensor<2>,
        seed: u64,
    ) -> (Tensor<2>, Tensor<1>);

    /// `V(s, c)` for a batch, `[B]`.
    fn value(&self, obs: Tensor<2>, context: Tensor<2>) -> Tensor<1>;

    /// `log pi(a | s, c)` for a batch, `[B]`.
    fn log_prob(&self, obs: Tensor<2>, context: Tensor<2>, action: Tensor<2>) -> Tensor<1>;

    /// The same critic on plain floats with vector-Jacobian products, if it has that form: the
    /// outer step's fast path (no tensors, no autodiff graph). `None` (the default): the
    /// outer step differentiates the tensor methods above.
    fn values(&self) -> Option<&dyn CriticValues> {
        None
    }
}

/// `Q(s, a, c)` of a batch with the gradients of a loss in its inputs
/// ([`CriticValues::q_value_vjp`]).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct QValueVjp {
    /// `Q(s, a, c)`, one per row.
    pub q: Vec<f32>,
    /// `dL/da`, `[B * act_dim]`.
    pub d_action: Vec<f32>,
    /// `dL/dc`, `[B * context_dim]`.
    pub d_context: Vec<f32>,
}

/// The float form of a [`Critic`]: the same functions on row-major `f32` slices (`obs`
/// `[B * obs_dim]`, `action` `[B * act_dim]`, `context` `[B * context_dim]`), each with its
/// vector-Jacobian product into the inputs a curriculum produces. Values and gradients agree
/// with the tensor methods and burn's autodiff up to rounding (the agent's tests check it).
pub trait CriticValues {
    /// `Q(s, a, c)` of the rows, then, with `d_q = upstream(q)` (`dL/dQ` per row, which may
    /// depend on the values), `dL/da` and `dL/dc`.
    fn q_value_vjp(
        &self,
        obs: &[f32],
        action: &[f32],
        context: &[f32],
        upstream: &mut dyn FnMut(&[f32]) -> Vec<f32>,
    ) -> Result<QValueVjp>;

    /// `(a', log pi(a' | s, c))` exactly as [`Critic::sample_action`] draws them from `seed`.
    fn sample_action(
        &self,
        obs: &[f32],
        context: &[f32],
        seed: u64,
    ) -> Result<(Vec<f32>, Vec<f32>)>;

    /// `dL/dc` through the reparameterised sample of [`CriticValues::sample_action`] (same
    /// `seed`), given `d_action = dL/da'` and `d_log_prob = dL/d log pi(a' | s, c)`.
    fn sample_action_vjp(
        &self,
        obs: &[f32],
        context: &[f32],
        seed: u64,
        d_action: &[f32],
        d_log_prob: &[f32],
    ) -> Result<Vec<f32>>;
}

/// A learning agent.
pub trait Agent: Send {
    /// Acts on a batch: `obs` is `batch * obs_dim`, `context` is `batch * context_dim`.
    /// Sampling uses the agent's own seeded RNG; `deterministic` takes the mode.
    fn act(&mut self, obs: &[f32], context: &[f32], deterministic: bool) -> ActOutput;

    /// `V(s, c)` for a batch (used for time-limit bootstrapping).
    fn values(&mut self, obs: &[f32], context: &[f32]) -> Vec<f32>;

    /// How many steps per copy the agent wants before each [`Agent::learn`].
    fn rollout_steps(&self) -> usize;

    /// One learning phase on a rollout; returns named metrics. A NaN or Inf loss is a
    /// [`crate::MocError::Numeric`] naming the loss.
    fn learn(&mut self, rollout: &Rollout) -> Result<LearnStats>;

    /// The critic for MOC's outer objective, if the agent has one.
    fn critic(&self) -> Option<&dyn Critic>;

    /// The complete state (parameters, optimiser, RNG), for checkpoints.
    fn save(&self) -> Result<Vec<u8>>;

    /// Restores a state written by [`Agent::save`].
    fn load(&mut self, bytes: &[u8]) -> Result<()>;

    /// The agent's name in error messages (default: its Rust type).
    fn name(&self) -> &str {
        std::any::type_name::<Self>()
    }

    // The unrolled outer step of MOC (`outer = "unrolled"`): a virtual update
    // `phi' = phi - eta P dJ_inner/dphi` and gradients through it. An agent without these
    // methods keeps working with the first-order outer step; each default is a clear error.

    /// The learnable parameters `phi`, flat (the order every method below uses).
    fn parameters(&self) -> Result<Vec<f32>> {
        Err(unrolled_unsupported(self.name(), "parameters"))
    }

    /// Replaces the learnable parameters by `phi` (same length and order as
    /// [`Agent::parameters`]); the optimiser state is unchanged.
    fn set_parameters(&mut self, phi: &[f32]) -> Result<()> {
        let _ = phi;
        Err(unrolled_unsupported(self.name(), "set_parameters"))
    }

    /// The inner loss `J_inner` that [`Agent::learn`] minimises, on the whole `rollout` as one
    /// batch at parameters `phi`, with its gradients in `phi` and in the curriculum's outputs
    /// per row: the rewards (which carry `F`) and the contexts. The rollout's collection-time
    /// `log_probs` and `values` are constants. `parts` says which gradients are needed (the
    /// others may come back empty).
    fn inner_gradient(
        &self,
        phi: &[f32],
        rollout: &Rollout,
        parts: InnerParts,
    ) -> Result<InnerGradient> {
        let _ = (phi, rollout, parts);
        Err(unrolled_unsupported(self.name(), "inner_gradient"))
    }

    /// [`Agent::inner_gradient`] of the row-weighted inner loss
    /// `J_inner(phi; w) = sum_t w_t l_t + (terms of no row)` ([`InnerGradient::row_terms`]),
    /// `row_weights` one per rollout row (all ones: [`Agent::inner_gradient`]). MOC's
    /// score-function term measures each episode's influence on the outer objective as the
    /// derivative in its rows' weights; this is its finite-difference reference.
    fn weighted_inner_gradient(
        &self,
        phi: &[f32],
        rollout: &Rollout,
        parts: InnerParts,
        row_weights: &[f32],
    ) -> Result<InnerGradient> {
        let _ = (phi, rollout, parts, row_weights);
        Err(unrolled_unsupported(self.name(), "weighted_inner_gradient"))
    }

    /// The critic with parameters `phi` instead of the agent's own (the critic of the
    /// virtually updated agent).
    fn critic_at(&self, phi: &[f32]) -> Result<Box<dyn Critic>> {
        let _ = phi;
        Err(unrolled_unsupported(self.name(), "critic_at"))
    }

    /// `dJ/dphi` of an outer objective at parameters `phi`: `objective` gets the critic at
    /// `phi` with the parameters tracked by autodiff and returns the scalar `J` (`[1]`).
    fn objective_parameter_gradient(
        &self,
        phi: &[f32],
        objective: &mut dyn FnMut(&dyn Critic) -> Result<Tensor<1>>,
    ) -> Result<Vec<f32>> {
        let _ = (phi, objective);
        Err(unrolled_unsupported(
            self.name(),
            "objective_parameter_gradient",
        ))
    }

    /// The optimiser's current state as a frozen diagonal preconditioner, with the step size
    /// of one [`Agent::learn`] on `rollout_len` transitions.
    fn preconditioner(&self, rollout_len: usize) -> Result<Preconditioner> {
        let _ = rollout_len;
        Err(unrolled_unsupported(self.name(), "preconditioner"))
    }
}

/// A builder of agents: the `#[typetag::serde]` config a manifest names by `type`.
#[typetag::serde(tag = "type")]
pub trait AgentConfig: Send + Sync + std::fmt::Debug {
    /// Builds an agent for the given sizes.
    fn build(&self, init: &AgentInit) -> Result<Box<dyn Agent>>;

    /// Applies a `key=value` override (the CLI's `--set`); an unknown key lists the valid ones.
    fn set(&mut self, key: &str, value: &str) -> Result<()>;
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::backend::{device, tensor1, to_vec};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// GAE on tensors, one row at a time: the autodiff reference of [`gae_adjoint`].
    #[allow(clippy::too_many_arguments)]
    fn gae_tensor(
        rewards: &Tensor<1>,
        values: &[f32],
        terminated: &[bool],
        truncated: &[bool],
        truncation_values: &[f32],
        last_values: &[f32],
        n_envs: usize,
        gamma: f32,
        lambda: f32,
    ) -> Vec<Tensor<1>> {
        let n = values.len();
        let dev = rewards.device();
        let mut adv: Vec<Option<Tensor<1>>> = vec![None; n];
        #[allow(clippy::needless_range_loop)] // e indexes the interleaved rows too
        for e in 0..n_envs {
            let mut next: Option<Tensor<1>> = None;
            for t in (0..n / n_envs).rev() {
                let i = t * n_envs + e;
                let r = rewards.clone().slice(i..i + 1);
                let (bootstrap, carry) = if terminated[i] {
                    (0.0, false)
                } else if truncated[i] {
                    (gamma * truncation_values[i], false)
                } else if t + 1 == n / n_envs {
                    (gamma * last_values[e], true)
                } else {
                    (gamma * values[i + n_envs], true)
                };
                let delta = r + tensor1(vec![bootstrap - values[i]], &dev);
                let a = match (&next, carry) {
                    (Some(a_next), true) => delta + a_next.clone() * (gamma * lambda),
                    _ => delta,
                };
                next = Some(a.clone());
                adv[i] = Some(a);
            }
        }
        adv.into_iter().map(|a| a.expect("every row")).collect()
    }

    /// Catches a GAE adjoint that drops the episode-end mask (gradient leaking across an
    /// episode boundary), runs backwards, or has the wrong power of `gamma lambda`: every
    /// entry of `dL/dr` against burn's autodiff through GAE, for
    /// `L = sum w_t A_t + sum u_t R_t` on 3 copies x 9 steps with terminations and truncations
    /// inside the rollout.
    #[test]
    fn the_gae_adjoint_is_autodiff_through_gae() {
        let (n_envs, n_steps, gamma, lambda) = (3, 9, 0.9, 0.8);
        let n = n_envs * n_steps;
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut draw =
            |k: usize| -> Vec<f32> { (0..k).map(|_| rng.random_range(-1.0..1.0)).collect() };
        let (rewards, values, trunc_v, last, w, u) =
            (draw(n), draw(n), draw(n), draw(n_envs), draw(n), draw(n));
        let terminated: Vec<bool> = (0..n).map(|i| i == 7 || i == 14 || i == 19).collect();
        let truncated: Vec<bool> = (0..n).map(|i| i == 10 || i == 21).collect();
        let trunc_v: Vec<f32> = (0..n)
            .map(|i| if truncated[i] { trunc_v[i] } else { 0.0 })
            .collect();
        let dev = device();
        let r = tensor1(rewards.clone(), &dev).require_grad();
        let adv = gae_tensor(
            &r,
            &values,
            &terminated,
            &truncated,
            &trunc_v,
            &last,
            n_envs,
            gamma,
            lambda,
        );
        let (want_adv, _) = gae(
            &rewards,
            &values,
            &terminated,
            &truncated,
            &trunc_v,
            &last,
            n_envs,
            gamma,
            lambda,
        );
        let mut loss = tensor1(vec![0.0], &dev);
        for (i, a) in adv.into_iter().enumerate() {
            let got = to_vec(a.clone())[0];
            assert!(
                (got - want_adv[i]).abs() < 1e-5,
                "A[{i}]: {got} vs {}",
                want_adv[i]
            );
            let ret = a.clone() + tensor1(vec![values[i]], &dev);
            loss = loss + a * w[i] + ret * u[i];
        }
        let want = to_vec(r.grad(&loss.backward()).expect("rewards get a gradient"));
        let upstream: Vec<f32> = w.iter().zip(&u).map(|(a, b)| a + b).collect();
        let got = gae_adjoint(&upstream, &terminated, &truncated, n_envs, gamma, lambda);
        for (i, (g, y)) in got.iter().zip(&want).enumerate() {
            assert!(
                (g - y).abs() <= 1e-5 * (1.0 + y.abs()),
                "dL/dr[{i}]: {g} vs autodiff {y}"
            );
        }
    }
}
