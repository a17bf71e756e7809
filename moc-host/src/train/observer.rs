//! What a training run tells the outside: evaluations, updates, episodes, every step, and
//! checkpoints.

use moc_api::{Environment, EpisodeOutcome, EpisodePlan, LearnStats, StateSnapshot, Step};

use super::{Checkpoint, EvalEpisode, EvalRow, TrainResult};

/// Callbacks of a training run (all optional).
pub trait TrainObserver {
    /// After each evaluation.
    fn on_eval(&mut self, row: &EvalRow) {
        let _ = row;
    }
    /// After each evaluation, before [`TrainObserver::on_eval`]: its episodes, in order
    /// (their success rate is the row's).
    fn on_eval_episodes(&mut self, episodes: &[EvalEpisode]) {
        let _ = episodes;
    }
    /// After each update, with the agent's stats, the curriculum's (prefixed `curriculum/`)
    /// and the trainer's (`env_steps_per_second`, `rejected_tasks`, and `episode_reward`,
    /// `fractional_success`, `success_rate` over the episodes finished since the last update).
    fn on_update(&mut self, env_steps: u64, stats: &LearnStats) {
        let _ = (env_steps, stats);
    }
    /// After each finished training episode.
    fn on_episode(
        &mut self,
        env_index: usize,
        plan: &EpisodePlan,
        outcome: &EpisodeOutcome,
        snapshot: &StateSnapshot,
    ) {
        let _ = (env_index, plan, outcome, snapshot);
    }
    /// After every training step of every env copy (`env_steps` counts all copies, this step
    /// included), before an episode that ended is replaced: `env` is the copy in the state the
    /// step left it in (`env.snapshot()` for state-visitation maps). Called `n_envs` times per
    /// step of the rollout, so it must be cheap; the default does nothing.
    fn on_step(
        &mut self,
        env_steps: u64,
        env_index: usize,
        env: &dyn Environment,
        plan: &EpisodePlan,
        step: &Step,
    ) {
        let _ = (env_steps, env_index, env, plan, step);
    }
    /// At each checkpoint; an error stops the run.
    fn on_checkpoint(&mut self, checkpoint: &Checkpoint) -> TrainResult<()> {
        let _ = checkpoint;
        Ok(())
    }
    /// Whether the trainer draws its own progress bar (also hidden when stderr is no TTY).
    fn show_progress(&self) -> bool {
        true
    }
}

/// An observer that ignores everything (and draws no progress bar).
pub struct NoObserver;

impl TrainObserver for NoObserver {
    fn show_progress(&self) -> bool {
        false
    }
}
