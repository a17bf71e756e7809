//! The training loop: one run of an agent on N env copies, optionally driven by a curriculum or
//! a teacher, with periodic evaluation, statistics per update, checkpoints and resume.
//!
//! One iteration of [`train`] is four named steps, each in its own file:
//!
//! 1. [`rollout`]: `n_steps` steps of every env copy; the curriculum plans each episode
//!    (`begin_episode`, `task_rejected`), shapes each reward (`shaping`) and learns from each
//!    finished episode (`end_episode`); observations, actions and rewards are checked finite.
//! 2. [`update`]: the agent learns from the rollout, then the curriculum's outer step
//!    (`after_learn`, MOC's Algorithm 1 step 6) runs on the same rollout.
//! 3. [`evaluate`]: at env step 0 (before any training: learning curves start there), every
//!    `eval_every` env steps and at the end, deterministic episodes on the env's own task
//!    distribution.
//! 4. [`checkpoint`]: every `checkpoint_every` env steps, the complete state, including each
//!    copy's running episode (so a checkpoint never changes training, and a resumed run is the
//!    uninterrupted one).
//!
//! [`setup`] builds the parts (also for manifest validation); `moc train` is `crate::traincmd`.
//!
//! Determinism: every random draw comes from ChaCha RNGs seeded from [`RunSpec::seed`]
//! (agent, curriculum, reset seeds, target tasks, evaluation seeds), so the same spec gives
//! bit-identical [`EvalRow`]s apart from `wall_seconds` (compare with [`EvalRow::same_outcome`]),
//! with or without checkpoints, interrupted and resumed or not.

mod checkpoint;
mod curricula;
mod evaluate;
mod observer;
mod rollout;
pub mod setup;
mod update;

use std::collections::VecDeque;
use std::io::IsTerminal;
use std::panic::AssertUnwindSafe;
use std::time::Instant;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use moc_api::{Agent, Curriculum, EnvSpec, Environment, LearnStats, Rollout, VecEnv};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

pub use checkpoint::{Checkpoint, EpisodeTrace};
pub use curricula::{NoCurriculum, TeacherCurriculum};
pub use evaluate::{EpisodeSeeds, evaluation_episode_seeds};
pub use observer::{NoObserver, TrainObserver};
pub use setup::{Learners, PartError, PartKind, build_learners};

use rollout::{HeldTarget, Slot};

/// `anyhow::Result`, named here so that crates without an `anyhow` dependency can implement
/// [`TrainObserver::on_checkpoint`].
pub type TrainResult<T> = anyhow::Result<T>;

/// Everything one run needs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunSpec {
    /// Env config table with `type` (e.g. `{"type": "point-maze", "layout": "open"}`).
    pub env: serde_json::Value,
    /// Agent config table with `type`.
    pub agent: serde_json::Value,
    /// Curriculum config table with `type` (exclusive with `teacher`).
    pub curriculum: Option<serde_json::Value>,
    /// Teacher config table with `type` (wrapped in a [`TeacherCurriculum`]).
    pub teacher: Option<serde_json::Value>,
    /// Env steps budget (all copies together); the last update may overshoot it.
    pub budget: u64,
    /// Seed of every random draw of the run.
    pub seed: u64,
    /// Env copies stepped together.
    pub n_envs: usize,
    /// Threads stepping the env copies (1: the training thread alone; at most `n_envs`).
    /// Results are the same bits whatever the count.
    #[serde(default = "one_thread")]
    pub env_threads: usize,
    /// Evaluation period in env steps, with a first evaluation at env step 0 (0: only a final
    /// evaluation).
    pub eval_every: u64,
    /// Episodes per evaluation (0: no evaluation).
    pub eval_episodes: usize,
    /// Checkpoint period in env steps (0: no checkpoints).
    pub checkpoint_every: u64,
    /// The run's id, unique in its sweep (given to the curriculum: files it writes carry it).
    #[serde(default)]
    pub run_id: String,
}

fn one_thread() -> usize {
    1
}

/// Empty configs, budget 0, seed 0, one env copy on one thread, no evaluation or checkpoints.
impl Default for RunSpec {
    fn default() -> Self {
        Self {
            env: serde_json::Value::Null,
            agent: serde_json::Value::Null,
            curriculum: None,
            teacher: None,
            budget: 0,
            seed: 0,
            n_envs: 1,
            env_threads: 1,
            eval_every: 0,
            eval_episodes: 0,
            checkpoint_every: 0,
            run_id: String::new(),
        }
    }
}

/// One evaluation: deterministic actions, `eval_episodes` episodes on the env's default task
/// distribution (`sample_task`, seeded), on a separate env copy, with the context
/// `Curriculum::evaluation_context` gives for the task. Also the row of `metrics.csv`
/// ([`crate::runlog`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalRow {
    /// Env steps of training so far.
    pub env_steps: u64,
    /// Mean episode return (environment reward, no shaping).
    pub mean_episode_reward: f64,
    /// Mean fractional success at the last step.
    pub fractional_success: f64,
    /// Fraction of episodes solved at their last step.
    pub success_rate: f64,
    /// Wall-clock seconds of training so far (including time before a resume).
    pub wall_seconds: f64,
}

/// One episode of an evaluation: its task and outcome, for coverage maps over the goal space
/// (GoalGAN's figures). A line of `eval-episodes.jsonl` ([`crate::runlog`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalEpisode {
    /// Env steps of training at the evaluation (the [`EvalRow`]'s).
    pub env_steps: u64,
    /// The episode's index within its evaluation.
    pub episode: usize,
    /// The evaluated task's goal, if the env has goals.
    pub goal: Option<Vec<f32>>,
    /// The evaluated task's initial state, if the env sets one.
    pub initial_state: Option<Vec<f32>>,
    /// Solved at its last step.
    pub success: bool,
    /// Fractional success at its last step.
    pub fractional_success: f32,
    /// Episode return (environment reward).
    pub episode_return: f64,
}

impl EvalRow {
    /// Equal in everything but `wall_seconds` (bit-identical floats).
    pub fn same_outcome(&self, other: &EvalRow) -> bool {
        self.env_steps == other.env_steps
            && self.mean_episode_reward.to_bits() == other.mean_episode_reward.to_bits()
            && self.fractional_success.to_bits() == other.fractional_success.to_bits()
            && self.success_rate.to_bits() == other.success_rate.to_bits()
    }
}

/// A finished training episode, as kept for the last-20 statistics.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeRecord {
    /// Episode return (environment reward).
    pub episode_return: f32,
    /// Fractional success at the last step.
    pub fractional_success: f32,
    /// Solved at the last step.
    pub success: bool,
}

/// What a finished run reports.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TrainSummary {
    /// Env steps done.
    pub env_steps: u64,
    /// Updates done.
    pub updates: u64,
    /// Training episodes finished.
    pub episodes: u64,
    /// Wall-clock seconds (including before a resume).
    pub wall_seconds: f64,
    /// Env steps per second of this process's share of the run.
    pub env_steps_per_second: f64,
    /// Mean return of the last 20 training episodes (NaN if none).
    pub mean_reward_last20: f64,
    /// Success rate of the last 20 training episodes (NaN if none).
    pub success_rate_last20: f64,
    /// Every evaluation.
    pub eval_rows: Vec<EvalRow>,
    /// Stats of the last update.
    pub last_stats: LearnStats,
}

/// SplitMix64 of `(a, b)`: independent seeds for the parts of a run.
pub fn mix(a: u64, b: u64) -> u64 {
    let mut z = a ^ b.wrapping_add(1).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Seed streams of a run (`mix(seed, stream)`), named once so that no two parts share one.
pub(crate) mod streams {
    /// The agent's parameters and action sampling.
    pub const AGENT: u64 = 1;
    /// The curriculum's or teacher's draws.
    pub const CURRICULUM: u64 = 2;
    /// Reset seeds of training episodes.
    pub const RESETS: u64 = 3;
    /// Evaluation tasks and resets.
    pub const EVALUATION: u64 = 4;
    /// Target tasks (Algorithm 1, step 1).
    pub const TARGETS: u64 = 5;
    /// The teacher's feasible task.
    pub const FEASIBLE_TASK: u64 = 6;
}

/// Trains `spec`, from `resume` if given, reporting to `observer`. A plugin panic becomes an
/// error; a NaN/Inf loss, action, observation or reward stops the run with an error naming it.
pub fn train(
    spec: &RunSpec,
    resume: Option<Checkpoint>,
    observer: &mut dyn TrainObserver,
) -> anyhow::Result<TrainSummary> {
    let run = || Trainer::start(spec, resume, observer)?.run();
    match std::panic::catch_unwind(AssertUnwindSafe(run)) {
        Ok(r) => r,
        Err(payload) => {
            let msg = payload
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| payload.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_else(|| "unknown panic".into());
            anyhow::bail!("training run panicked: {msg}")
        }
    }
}

/// Whether `every > 0` and a multiple of it lies in `(before, after]`.
fn crossed(before: u64, after: u64, every: u64) -> bool {
    every > 0 && before / every != after / every
}

/// Sizes of the run.
#[derive(Clone, Copy, Debug)]
struct Dims {
    /// Env copies.
    n_envs: usize,
    /// Observation size.
    obs: usize,
    /// Action size.
    act: usize,
    /// Context size.
    ctx: usize,
    /// Rollout steps per copy and update.
    n_steps: usize,
}

/// The state of a run in progress.
struct Trainer<'a> {
    spec: &'a RunSpec,
    observer: &'a mut dyn TrainObserver,
    envs: VecEnv,
    env_spec: EnvSpec,
    eval_env: Box<dyn Environment>,
    agent: Box<dyn Agent>,
    curriculum: Box<dyn Curriculum>,
    dims: Dims,
    /// Reset seeds.
    rng: ChaCha8Rng,
    /// Target tasks.
    task_rng: ChaCha8Rng,
    env_steps: u64,
    updates: u64,
    episodes: u64,
    rejected_tasks: u64,
    recent: VecDeque<EpisodeRecord>,
    eval_rows: Vec<EvalRow>,
    /// The running episode of each env copy.
    slots: Vec<Slot>,
    /// Each env copy's target task and the episodes it has served
    /// ([`EnvSpec::task_resample_every`]).
    targets: Vec<Option<HeldTarget>>,
    rollout: Rollout,
    obs_batch: Vec<f32>,
    ctx_batch: Vec<f32>,
    last_stats: LearnStats,
    started: Instant,
    wall_before: f64,
    steps_at_start: u64,
    bar: ProgressBar,
}

impl<'a> Trainer<'a> {
    /// Builds the parts and starts every env copy's first episode, or restores `resume`.
    fn start(
        spec: &'a RunSpec,
        resume: Option<Checkpoint>,
        observer: &'a mut dyn TrainObserver,
    ) -> anyhow::Result<Self> {
        let started = Instant::now();
        let parts = setup::build(spec)?;
        let env_spec = parts.envs.spec().clone();
        let dims = Dims {
            n_envs: spec.n_envs,
            obs: env_spec.observation.dim(),
            act: env_spec.action.dim(),
            ctx: parts.learners.curriculum.context_dim(),
            n_steps: parts.learners.agent.rollout_steps(),
        };
        let bar = if observer.show_progress() && std::io::stderr().is_terminal() {
            let b = ProgressBar::new(spec.budget);
            b.set_style(
                ProgressStyle::with_template(
                    "{elapsed_precise} [{bar:30}] {pos}/{len} env steps ({per_sec}) {msg}",
                )
                .expect("progress template")
                .progress_chars("=> "),
            );
            b
        } else {
            ProgressBar::with_draw_target(Some(spec.budget), ProgressDrawTarget::hidden())
        };
        let mut trainer = Trainer {
            spec,
            observer,
            envs: parts.envs,
            env_spec,
            eval_env: parts.eval_env,
            agent: parts.learners.agent,
            curriculum: parts.learners.curriculum,
            dims,
            rng: ChaCha8Rng::seed_from_u64(mix(spec.seed, streams::RESETS)),
            task_rng: ChaCha8Rng::seed_from_u64(mix(spec.seed, streams::TARGETS)),
            env_steps: 0,
            updates: 0,
            episodes: 0,
            rejected_tasks: 0,
            recent: VecDeque::with_capacity(21),
            eval_rows: vec![],
            slots: Vec::with_capacity(dims.n_envs),
            targets: vec![None; dims.n_envs],
            rollout: Rollout::with_capacity(
                dims.n_envs,
                dims.n_steps,
                dims.obs,
                dims.act,
                dims.ctx,
            ),
            obs_batch: Vec::with_capacity(dims.n_envs * dims.obs),
            ctx_batch: Vec::with_capacity(dims.n_envs * dims.ctx),
            last_stats: LearnStats::new(),
            started,
            wall_before: 0.0,
            steps_at_start: 0,
            bar,
        };
        match resume {
            Some(ck) => trainer.restore(ck)?,
            None => {
                for e in 0..dims.n_envs {
                    let slot = trainer.begin_episode(e)?;
                    trainer.slots.push(slot);
                }
            }
        }
        trainer.steps_at_start = trainer.env_steps;
        trainer.bar.set_position(trainer.env_steps.min(spec.budget));
        Ok(trainer)
    }

    /// Rollout, update, evaluation and checkpoint until the budget is spent.
    fn run(mut self) -> anyhow::Result<TrainSummary> {
        if self.evaluation_at_start_due() {
            self.evaluate_now()?;
        }
        while self.env_steps < self.spec.budget {
            let steps_before = self.env_steps;
            let finished = self.collect_rollout()?;
            self.update(finished)?;
            if self.evaluation_due(steps_before) {
                self.evaluate_now()?;
            }
            if crossed(steps_before, self.env_steps, self.spec.checkpoint_every) {
                self.checkpoint()?;
            }
        }
        self.bar.finish_and_clear();
        Ok(self.summary())
    }

    /// Wall-clock seconds of the run (including before a resume).
    fn wall(&self) -> f64 {
        self.wall_before + self.started.elapsed().as_secs_f64()
    }

    /// The agent's `type`, for messages.
    fn agent_name(&self) -> &str {
        self.spec
            .agent
            .get("type")
            .and_then(|t| t.as_str())
            .unwrap_or("?")
    }

    fn summary(&self) -> TrainSummary {
        let k = self.recent.len() as f64;
        let (mean_reward_last20, success_rate_last20) = if self.recent.is_empty() {
            (f64::NAN, f64::NAN)
        } else {
            (
                self.recent
                    .iter()
                    .map(|r| r.episode_return as f64)
                    .sum::<f64>()
                    / k,
                self.recent.iter().filter(|r| r.success).count() as f64 / k,
            )
        };
        TrainSummary {
            env_steps: self.env_steps,
            updates: self.updates,
            episodes: self.episodes,
            wall_seconds: self.wall(),
            env_steps_per_second: (self.env_steps - self.steps_at_start) as f64
                / self.started.elapsed().as_secs_f64().max(1e-9),
            mean_reward_last20,
            success_rate_last20,
            eval_rows: self.eval_rows.clone(),
            last_stats: self.last_stats.clone(),
        }
    }
}

/// The first non-finite value of `values`, as `(index, value)`.
fn first_non_finite(values: &[f32]) -> Option<(usize, f32)> {
    values
        .iter()
        .position(|v| !v.is_finite())
        .map(|i| (i, values[i]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crossing_a_period() {
        assert!(crossed(90, 110, 100));
        assert!(crossed(99, 100, 100));
        assert!(!crossed(100, 190, 100));
        assert!(!crossed(0, 50, 0));
    }

    #[test]
    fn first_non_finite_names_the_index() {
        assert_eq!(first_non_finite(&[0.0, 1.0]), None);
        let (i, v) = first_non_finite(&[0.0, f32::INFINITY, f32::NAN]).unwrap();
        assert_eq!(i, 1);
        assert!(v.is_infinite());
    }
}
