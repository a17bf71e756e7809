//! PPO (Schulman et al., 2017, "Proximal Policy Optimization Algorithms"), CleanRL-style, with
//! Stable-Baselines3's hyper-parameter names and a critic head `Q(s, a, c)` for MOC's outer
//! objective.
//!
//! One file per concern, read in this order:
//! - `config.rs`: [`PpoConfig`] (SB3's names, the paper's defaults), checks, `--set`, the
//!   registration;
//! - `loss.rs`: the equations with the paper's symbols, the one Gaussian log-prob
//!   ([`log_density`]), advantage normalisation, the clipped loss and its hand-written
//!   gradient, the norm clip;
//! - `nets.rs`: the parameter layout of the policy, value and Q nets, SB3's orthogonal init,
//!   the input rows `[s, c]` / `[s, c, a]`, the burn forward;
//! - `critic.rs`: [`PpoCritic`], the tensor and float forms MOC differentiates through;
//! - `agent.rs`: [`PpoAgent`]: `act` and `learn` (GAE, epochs, minibatches, step, statistics);
//! - `checkpoint.rs`: the bytes of `save` / `load`;
//! - `unrolled.rs`: what MOC's unrolled outer step asks of the agent (the inner loss's
//!   gradients in the parameters and the curriculum's outputs, Adam as a preconditioner).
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
//! (forward, the loss's gradient, backward, Adam) are hand-written over them
//! ([`crate::numeric`]): no burn op in the hot path. burn serves the
//! [`Critic`](moc_api::Critic) MOC differentiates through; a unit test checks that the
//! hand-written gradients equal burn autodiff's. The optimiser state is ordinary vectors that
//! round-trip exactly through `Agent::save` / `Agent::load`.

mod agent;
mod checkpoint;
mod config;
mod critic;
mod loss;
mod nets;
#[cfg(test)]
mod tests;
mod unrolled;

pub use crate::numeric::Adam;
pub use crate::numeric::dense::Activation;
pub use agent::PpoAgent;
pub use config::PpoConfig;
pub use critic::PpoCritic;
#[cfg(test)]
pub(crate) use critic::random_critic;
pub use loss::{
    HALF_LN_2PI, LossCoefficients, Minibatch, MinibatchLosses, Workspace, clip_grad_norm,
    clipped_surrogate, gae, gaussian_entropy, gaussian_log_prob, log_density, log_prob_t,
    normalize_advantages, ppo_loss_and_gradient,
};
pub use nets::{Nets, orthogonal};
pub use unrolled::normalize_advantages_backward;
