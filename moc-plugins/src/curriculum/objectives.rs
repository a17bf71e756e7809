//! Outer objectives of MOC (kind `objective`): what the Hyper-RNN's parameters `theta_h`
//! minimise. Gradients reach `theta_h` through the curriculum tensors of the [`OuterBatch`]:
//! the context `c = (c_goal, c_init, c_abs, ...)` fed to the critic and the shaping `F`.

use moc_api::backend::Tensor;
use moc_api::{Critic, ObjectiveConfig, OuterBatch, OuterObjective, Result};
use serde::{Deserialize, Serialize};

/// The paper's objective (Eq. 3):
/// `J_outer = E[(Q(s, a, c) - y)^2]`,
/// `y = r + F(s, s') + gamma * (1 - d) * (Q(s', a', c) - alpha * log pi(a' | s', c))`,
/// `a' ~ pi(. | s', c)` (reparameterised). Nothing is detached: the target depends on the
/// curricula too (through `F` and `c`), as the paper writes it.
///
/// `alpha` defaults to the agent's entropy coefficient ([`OuterBatch::entropy_coef`]): the
/// target is then the one the agent's critic is trained towards (PPO's critic learns plain
/// returns, `alpha = ent_coef = 0` by default), and a perfect critic has zero Bellman error.
/// With the paper's `alpha = 1` every target carries a shift of `-gamma log pi` the
/// curricula would be trained to absorb.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BellmanConfig {
    /// Entropy weight `alpha` on `log pi(a' | s', c)`; default (absent): the agent's entropy
    /// coefficient.
    pub entropy_weight: Option<f32>,
}

struct Bellman {
    alpha: Option<f32>,
}

impl OuterObjective for Bellman {
    fn loss(&self, b: &OuterBatch, critic: &dyn Critic) -> Result<Tensor<1>> {
        let alpha = self.alpha.unwrap_or(b.entropy_coef);
        let (a_next, logp_next) =
            critic.sample_action(b.next_obs.clone(), b.context.clone(), b.seed);
        // Q(s, a, c) and Q(s', a', c) in one pass over 2B rows (half the ops of two passes).
        let n = b.obs.dims()[0];
        let q_both = critic.q_value(
            Tensor::cat(vec![b.obs.clone(), b.next_obs.clone()], 0),
            Tensor::cat(vec![b.actions.clone(), a_next], 0),
            Tensor::cat(vec![b.context.clone(), b.context.clone()], 0),
        );
        let q = q_both.clone().slice(0..n);
        let q_next = q_both.slice(n..2 * n);
        let soft_next = q_next - logp_next * alpha;
        let y = b.rewards.clone() + b.shaping.clone() + soft_next * b.not_done.clone() * b.gamma;
        let td = q - y;
        Ok((td.clone() * td).mean())
    }
}

#[typetag::serde(name = "bellman")]
impl ObjectiveConfig for BellmanConfig {
    fn build(&self) -> Result<Box<dyn OuterObjective>> {
        if let Some(a) = self.entropy_weight
            && !(a.is_finite() && a >= 0.0)
        {
            return Err(moc_api::MocError::invalid(format!(
                "bellman.entropy_weight: must be >= 0, got {a}"
            )));
        }
        Ok(Box::new(Bellman {
            alpha: self.entropy_weight,
        }))
    }
}

moc_api::register_plugin!(
    Objective,
    "bellman",
    BellmanConfig,
    "the paper's outer objective: soft Bellman error of Q(s,a,c) with shaping F in the target"
);

/// The public code's variant: the PPO loss with the curricula fed to the policy and value
/// head, `L = -min(rho A, clip(rho, 1 +- eps) A) + vf_coef (V(s, c) - R)^2`,
/// `rho = pi(a | s, c) / pi_old(a | s, c_old)`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PpoLossConfig {
    /// Clip range `eps` (default 0.2).
    pub clip_range: f32,
    /// Weight of the value term (default 0.5).
    pub vf_coef: f32,
}

impl Default for PpoLossConfig {
    fn default() -> Self {
        Self {
            clip_range: 0.2,
            vf_coef: 0.5,
        }
    }
}

struct PpoLoss {
    clip: f32,
    vf_coef: f32,
}

impl OuterObjective for PpoLoss {
    fn loss(&self, b: &OuterBatch, critic: &dyn Critic) -> Result<Tensor<1>> {
        let (Some(adv), Some(returns)) = (b.advantages.clone(), b.returns.clone()) else {
            return Err(moc_api::MocError::invalid(
                "ppo-loss: the outer batch carries no advantages (needs_advantages is true)",
            ));
        };
        let logp = critic.log_prob(b.obs.clone(), b.context.clone(), b.actions.clone());
        let ratio = (logp - b.old_log_probs.clone()).exp();
        let unclipped = ratio.clone() * adv.clone();
        let clipped = ratio.clamp(1.0 - self.clip, 1.0 + self.clip) * adv;
        let policy = unclipped.min_pair(clipped).mean().neg();
        let v = critic.value(b.obs.clone(), b.context.clone());
        let dv = v - returns;
        Ok(policy + (dv.clone() * dv).mean() * self.vf_coef)
    }

    fn needs_advantages(&self) -> bool {
        true
    }
}

#[typetag::serde(name = "ppo-loss")]
impl ObjectiveConfig for PpoLossConfig {
    fn build(&self) -> Result<Box<dyn OuterObjective>> {
        Ok(Box::new(PpoLoss {
            clip: self.clip_range,
            vf_coef: self.vf_coef,
        }))
    }
}

moc_api::register_plugin!(
    Objective,
    "ppo-loss",
    PpoLossConfig,
    "the public code's outer objective: PPO loss with the curricula fed to the policy and value"
);
