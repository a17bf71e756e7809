//! The `moc` curriculum's config: every field, its default, and its check (a bad value is a
//! one-line error naming the field, never a silent clamp).

use moc_api::{MocError, Result};
use serde::{Deserialize, Serialize};

use super::shaping::ShapingConfig;

/// How the outer step differentiates the outer objective (`MocConfig::outer`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum OuterStep {
    /// `dJ_outer/dtheta_h` with the agent's parameters fixed.
    #[default]
    FirstOrder,
    /// `dJ_outer(phi'(theta_h))/dtheta_h` through one virtual agent update (`unrolled.rs`).
    Unrolled,
}

/// Config of the `moc` curriculum.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MocConfig {
    /// Curriculum modules (tables with `type`), one one-hot slot each, in this order.
    pub modules: Vec<serde_json::Value>,
    /// Outer objective (`bellman` or `ppo-loss`, or any registered objective).
    pub objective: serde_json::Value,
    /// Generate Base-RNN weights with the shared Hyper-RNN (false: independent curricula,
    /// each module owning its `theta_b`).
    pub hyper_rnn: bool,
    /// Hyper cell hidden size.
    pub hyper_hidden: usize,
    /// Main cell hidden size (the size of `z`).
    pub hidden: usize,
    /// Embedding size of the weight-scaling vectors.
    pub embedding: usize,
    /// Scale of the initial generated weights (heads drawn in `+-head_scale / sqrt(hidden)`).
    pub head_scale: f32,
    /// Condition the Hyper-RNN on the outer episode's target task (Algorithm 1, step 1):
    /// `I = [s_final, target, one-hot]`. `false` gives `I = [s_final, one-hot]`.
    pub condition_on_target: bool,
    /// Adam learning rate of the outer step.
    pub outer_lr: f64,
    /// Transitions per outer step (sampled from the transitions of the current generations).
    pub outer_batch: usize,
    /// Outer steps after each agent update.
    pub outer_steps: usize,
    /// How the outer step differentiates `J_outer`: `first-order` (the agent's parameters
    /// held fixed, the paper's appendix) or `unrolled` (through one virtual agent update,
    /// the paper's bilevel statement; docs/moc.md).
    pub outer: OuterStep,
    /// `eta` of the unrolled step's virtual update `phi' = phi - eta P dJ_inner/dphi`;
    /// default (absent): the agent's learning rate times its optimiser steps per update.
    pub virtual_step_size: Option<f32>,
    /// Env copies (the last ones) that run their target task every episode, with the
    /// evaluation context, no curriculum and no shaping (rows tagged 0): the target-task
    /// transitions of the `target-return` objective (which needs at least one). Default 0.
    pub target_copies: usize,
    /// Add the score-function (REINFORCE) term of the generated goals and initial states
    /// (score.rs, docs/moc.md): what their draws do in the env, each episode scored by its
    /// influence on `J_outer` through the virtual update, less a per-copy baseline. Needs
    /// `exploration_noise > 0` and `outer = "unrolled"`. Default false.
    pub score_function: bool,
    /// GAE lambda for the advantages handed to PPO-style objectives.
    pub gae_lambda: f32,
    /// How the potential becomes a shaping term (`form = "potential"` or `"paper"`).
    pub shaping: ShapingConfig,
    /// Gaussian exploration noise on generated goals and initial states, per episode, as a
    /// standard deviation in the box's `[-1, 1]` coordinates. 0 gives exactly the paper's
    /// deterministic curricula (no draw at all). The agent's context carries the noisy point it
    /// actually gets.
    pub exploration_noise: f32,
    /// Added to that standard deviation for every task of a copy the env rejected in a row
    /// (e.g. a goal inside a wall of the point maze), so a curriculum generated inside a wall
    /// finds free space; 0: a rejected curriculum stays rejected and, after the trainer's
    /// attempts, its copy runs target tasks (which the outer step does not use) until the
    /// next outer step. An addition: the paper's tasks are always feasible.
    pub rejection_noise: f32,
    /// When no module sets the goal: uniform goals instead of the target task's.
    pub random_goal: bool,
    /// When no module sets the initial state: uniform initial states.
    pub random_initial_state: bool,
    /// When no module sets the initial state: this one.
    pub fixed_initial_state: Option<Vec<f32>>,
    /// Start from the Hyper-RNN and memory saved by another run (`save_to` of that run).
    pub pretrained: Option<String>,
    /// Save the Hyper-RNN and memory here after every outer step (atomic write); the file
    /// name carries the run id (`CurriculumInit::run_path`: `hyper.json` ->
    /// `hyper.RUN_ID.json`, or `{run}` replaced).
    pub save_to: Option<String>,
}

impl Default for MocConfig {
    fn default() -> Self {
        Self {
            modules: [
                "subgoal",
                "initial-state",
                "reward-shaping",
                "abstract-memory",
            ]
            .iter()
            .map(|t| serde_json::json!({ "type": t }))
            .collect(),
            objective: serde_json::json!({ "type": "bellman" }),
            hyper_rnn: true,
            hyper_hidden: 16,
            hidden: 32,
            embedding: 8,
            head_scale: 0.5,
            condition_on_target: true,
            outer_lr: 1e-3,
            outer_batch: 256,
            outer_steps: 1,
            outer: OuterStep::FirstOrder,
            virtual_step_size: None,
            target_copies: 0,
            score_function: false,
            gae_lambda: 0.95,
            shaping: ShapingConfig::default(),
            exploration_noise: 0.2,
            rejection_noise: 0.2,
            random_goal: false,
            random_initial_state: false,
            fixed_initial_state: None,
            pretrained: None,
            save_to: None,
        }
    }
}

impl MocConfig {
    /// Checks every scalar field; errors name the field.
    pub fn check(&self) -> Result<()> {
        let bad = |field: &str, why: String| Err(MocError::invalid(format!("moc.{field}: {why}")));
        if self.modules.is_empty() {
            return bad("modules", "at least one curriculum module is needed".into());
        }
        for (field, v) in [
            ("hyper_hidden", self.hyper_hidden),
            ("hidden", self.hidden),
            ("embedding", self.embedding),
            ("outer_batch", self.outer_batch),
            ("outer_steps", self.outer_steps),
        ] {
            if v == 0 {
                return bad(field, "must be a positive integer, got 0".into());
            }
        }
        if !(self.head_scale.is_finite() && self.head_scale > 0.0) {
            return bad(
                "head_scale",
                format!("must be positive, got {}", self.head_scale),
            );
        }
        if !(self.outer_lr.is_finite() && self.outer_lr > 0.0) {
            return bad(
                "outer_lr",
                format!("must be positive, got {}", self.outer_lr),
            );
        }
        if let Some(eta) = self.virtual_step_size
            && !(eta.is_finite() && eta > 0.0)
        {
            return bad("virtual_step_size", format!("must be positive, got {eta}"));
        }
        if !(0.0..=1.0).contains(&self.gae_lambda) {
            return bad(
                "gae_lambda",
                format!("must lie in [0, 1], got {}", self.gae_lambda),
            );
        }
        if !(self.exploration_noise.is_finite() && self.exploration_noise >= 0.0) {
            return bad(
                "exploration_noise",
                format!("must be >= 0, got {}", self.exploration_noise),
            );
        }
        if !(self.rejection_noise.is_finite() && self.rejection_noise >= 0.0) {
            return bad(
                "rejection_noise",
                format!("must be >= 0, got {}", self.rejection_noise),
            );
        }
        if self.random_initial_state && self.fixed_initial_state.is_some() {
            return bad(
                "random_initial_state",
                "cannot be combined with fixed_initial_state".into(),
            );
        }
        self.shaping.check()
    }
}
