//! The training loop: one run of an agent on N env copies, optionally driven by a curriculum or
//! a teacher, with periodic evaluation, metrics per update, checkpoints and resume; and the
//! `moc train` command.
//!
//! Library API (used by the manifest runner and MOC core): [`RunSpec`], [`train`],
//! [`TrainObserver`], [`EvalRow`], [`Checkpoint`], [`TrainSummary`], [`TeacherCurriculum`].
//!
//! Determinism: every random draw comes from ChaCha RNGs seeded from [`RunSpec::seed`]
//! (agent, curriculum, reset seeds, evaluation seeds), so the same spec gives bit-identical
//! [`EvalRow`]s apart from `wall_seconds` (compare with [`EvalRow::same_outcome`]).
//!
//! Checkpoints: an update *boundary* is an update during which `env_steps` crossed a multiple
//! of `checkpoint_every`. At every boundary, whether or not a checkpoint is written, all running
//! episodes are truncated (time-limit bootstrapped, reported to the curriculum as ended) and all
//! env copies are reset before the next rollout; a checkpoint is taken right after the
//! boundary's update (and evaluation). A resumed run therefore follows exactly the trajectory
//! of the uninterrupted one.

use std::collections::VecDeque;
use std::io::IsTerminal;
use std::panic::AssertUnwindSafe;
use std::time::Instant;

use anyhow::Context;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use moc_api::registry::{PluginKind, typed_config};
use moc_api::{
    Agent, AgentConfig, AgentInit, Curriculum, CurriculumConfig, CurriculumInit, EnvConfig,
    Environment, EpisodeOutcome, EpisodePlan, Info, LearnStats, MocError, Rollout, StateSnapshot,
    TaskSpec, Teacher, TeacherConfig, TeacherInit, VecEnv,
};
use rand::{RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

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
    /// Threads stepping the env copies (1: the training thread alone). Results are the same
    /// bits whatever the count.
    #[serde(default = "one_thread")]
    pub env_threads: usize,
    /// Evaluation period in env steps (0: only a final evaluation).
    pub eval_every: u64,
    /// Episodes per evaluation (0: no evaluation).
    pub eval_episodes: usize,
    /// Checkpoint period in env steps (0: no boundaries, no checkpoints).
    pub checkpoint_every: u64,
}

fn one_thread() -> usize {
    1
}

/// One evaluation: deterministic actions, `eval_episodes` episodes on the env's default task
/// distribution (`sample_task`, seeded), on a separate env copy, with the context
/// `Curriculum::evaluation_context` gives for the task.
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

impl EvalRow {
    /// Equal in everything but `wall_seconds` (bit-identical floats).
    pub fn same_outcome(&self, other: &EvalRow) -> bool {
        self.env_steps == other.env_steps
            && self.mean_episode_reward.to_bits() == other.mean_episode_reward.to_bits()
            && self.fractional_success.to_bits() == other.fractional_success.to_bits()
            && self.success_rate.to_bits() == other.success_rate.to_bits()
    }
}

/// Callbacks of a training run (all optional).
pub trait TrainObserver {
    /// After each evaluation.
    fn on_eval(&mut self, row: &EvalRow) {
        let _ = row;
    }
    /// After each update, with the agent's stats, the curriculum's (prefixed `curriculum/`)
    /// and the trainer's (`env_steps_per_second`, `episode_reward`, `fractional_success`,
    /// `success_rate` over the episodes finished since the last update).
    fn on_update(&mut self, env_steps: u64, stats: &LearnStats) {
        let _ = (env_steps, stats);
    }
    /// After each finished training episode (including those cut at a boundary).
    fn on_episode(
        &mut self,
        env_index: usize,
        plan: &EpisodePlan,
        outcome: &EpisodeOutcome,
        snapshot: &StateSnapshot,
    ) {
        let _ = (env_index, plan, outcome, snapshot);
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

/// Resumable state of a run, written at update boundaries.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Checkpoint {
    /// Env steps done.
    pub env_steps: u64,
    /// Updates done.
    pub updates: u64,
    /// Training episodes finished.
    pub episodes: u64,
    /// [`Agent::save`] bytes (hex in JSON).
    #[serde(with = "hex_bytes")]
    pub agent: Vec<u8>,
    /// [`Curriculum::save`] state (also the teacher's or the env-task sampler's).
    pub curriculum: serde_json::Value,
    /// The trainer's RNG (reset seeds).
    pub rng: ChaCha8Rng,
    /// The trainer's RNG of target tasks.
    pub task_rng: ChaCha8Rng,
    /// The last 20 training episodes (floats stored as bits: exact through JSON).
    #[serde(with = "exact_records")]
    pub recent: Vec<EpisodeRecord>,
    /// Evaluations so far (floats stored as bits: exact through JSON).
    #[serde(with = "exact_rows")]
    pub eval_rows: Vec<EvalRow>,
    /// Wall-clock seconds so far.
    pub wall_seconds: f64,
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

mod hex_bytes {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(bytes: &[u8], s: S) -> Result<S::Ok, S::Error> {
        let mut out = String::with_capacity(bytes.len() * 2);
        for b in bytes {
            out.push_str(&format!("{b:02x}"));
        }
        s.serialize_str(&out)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<u8>, D::Error> {
        let s = String::deserialize(d)?;
        if s.len() % 2 != 0 {
            return Err(serde::de::Error::custom("odd hex length"));
        }
        (0..s.len())
            .step_by(2)
            .map(|i| u8::from_str_radix(&s[i..i + 2], 16).map_err(serde::de::Error::custom))
            .collect()
    }
}

// serde_json (without its `float_roundtrip` feature) may change the last bit of a float on the
// way back; checkpoints must be exact, so their floats travel as bit patterns.
mod exact_rows {
    use super::EvalRow;
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    type Bits = (u64, u64, u64, u64, u64);

    pub fn serialize<S: Serializer>(rows: &[EvalRow], s: S) -> Result<S::Ok, S::Error> {
        let v: Vec<Bits> = rows
            .iter()
            .map(|r| {
                (
                    r.env_steps,
                    r.mean_episode_reward.to_bits(),
                    r.fractional_success.to_bits(),
                    r.success_rate.to_bits(),
                    r.wall_seconds.to_bits(),
                )
            })
            .collect();
        v.serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<EvalRow>, D::Error> {
        let v = Vec::<Bits>::deserialize(d)?;
        Ok(v.into_iter()
            .map(|(e, m, f, r, w)| EvalRow {
                env_steps: e,
                mean_episode_reward: f64::from_bits(m),
                fractional_success: f64::from_bits(f),
                success_rate: f64::from_bits(r),
                wall_seconds: f64::from_bits(w),
            })
            .collect())
    }
}

mod exact_records {
    use super::EpisodeRecord;
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    pub fn serialize<S: Serializer>(recs: &[EpisodeRecord], s: S) -> Result<S::Ok, S::Error> {
        let v: Vec<(u32, u32, bool)> = recs
            .iter()
            .map(|r| {
                (
                    r.episode_return.to_bits(),
                    r.fractional_success.to_bits(),
                    r.success,
                )
            })
            .collect();
        v.serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<EpisodeRecord>, D::Error> {
        let v = Vec::<(u32, u32, bool)>::deserialize(d)?;
        Ok(v.into_iter()
            .map(|(r, f, s)| EpisodeRecord {
                episode_return: f32::from_bits(r),
                fractional_success: f32::from_bits(f),
                success: s,
            })
            .collect())
    }
}

/// SplitMix64 of `(a, b)`: independent seeds for the parts of a run.
pub fn mix(a: u64, b: u64) -> u64 {
    let mut z = a ^ b.wrapping_add(1).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

// ------------------------------------------------------------------------------------------
// Curriculum adapters
// ------------------------------------------------------------------------------------------

/// A [`Teacher`] as a [`Curriculum`]: `begin_episode` proposes, `end_episode` observes; no
/// context (`context_dim` 0), no shaping.
pub struct TeacherCurriculum {
    /// The teacher.
    pub teacher: Box<dyn Teacher>,
}

impl Curriculum for TeacherCurriculum {
    fn context_dim(&self) -> usize {
        0
    }

    fn begin_episode(
        &mut self,
        _env_index: usize,
        _target: &TaskSpec,
    ) -> moc_api::Result<EpisodePlan> {
        Ok(EpisodePlan {
            task: self.teacher.propose(),
            ..EpisodePlan::default()
        })
    }

    fn task_rejected(&mut self, _env_index: usize, plan: &EpisodePlan, _reason: &MocError) {
        self.teacher.task_rejected(&plan.task);
    }

    fn end_episode(&mut self, _env_index: usize, plan: &EpisodePlan, outcome: &EpisodeOutcome) {
        self.teacher.observe(&plan.task, outcome);
    }

    fn save(&self) -> moc_api::Result<serde_json::Value> {
        self.teacher.save()
    }

    fn load(&mut self, state: serde_json::Value) -> moc_api::Result<()> {
        self.teacher.load(state)
    }
}

/// No curriculum: every episode runs on its target task (the env's own distribution).
pub struct NoCurriculum;

impl Curriculum for NoCurriculum {
    fn context_dim(&self) -> usize {
        0
    }

    fn begin_episode(
        &mut self,
        _env_index: usize,
        target: &TaskSpec,
    ) -> moc_api::Result<EpisodePlan> {
        Ok(EpisodePlan {
            task: target.clone(),
            ..EpisodePlan::default()
        })
    }

    fn end_episode(&mut self, _: usize, _: &EpisodePlan, _: &EpisodeOutcome) {}

    fn save(&self) -> moc_api::Result<serde_json::Value> {
        Ok(serde_json::Value::Null)
    }

    fn load(&mut self, _state: serde_json::Value) -> moc_api::Result<()> {
        Ok(())
    }
}

// ------------------------------------------------------------------------------------------
// The loop
// ------------------------------------------------------------------------------------------

/// Trains `spec`, from `resume` if given, reporting to `observer`. A plugin panic becomes an
/// error; a NaN/Inf loss stops the run with an error naming it.
pub fn train(
    spec: &RunSpec,
    resume: Option<Checkpoint>,
    observer: &mut dyn TrainObserver,
) -> anyhow::Result<TrainSummary> {
    match std::panic::catch_unwind(AssertUnwindSafe(|| train_inner(spec, resume, observer))) {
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

struct Slot {
    obs: Vec<f32>,
    plan: EpisodePlan,
    ret: f32,
    len: usize,
    info: Info,
}

fn crossed(before: u64, after: u64, every: u64) -> bool {
    every > 0 && before / every != after / every
}

fn train_inner(
    spec: &RunSpec,
    resume: Option<Checkpoint>,
    observer: &mut dyn TrainObserver,
) -> anyhow::Result<TrainSummary> {
    let started = Instant::now();
    if spec.n_envs == 0 {
        anyhow::bail!("n_envs must be at least 1");
    }
    if spec.curriculum.is_some() && spec.teacher.is_some() {
        anyhow::bail!("a run takes a curriculum or a teacher, not both");
    }
    let env_cfg = typed_config::<dyn EnvConfig>(PluginKind::Env, &spec.env)?;
    let agent_cfg = typed_config::<dyn AgentConfig>(PluginKind::Agent, &spec.agent)?;
    let mut envs = VecEnv::new(env_cfg.as_ref(), spec.n_envs)?;
    envs.set_threads(spec.env_threads)?;
    let env_spec = envs.spec().clone();
    let mut eval_env = env_cfg.build()?;
    let n = spec.n_envs;
    let (od, ad) = (env_spec.observation.dim(), env_spec.action.dim());

    // The agent's discount with its defaults filled (a manifest usually leaves it out).
    let gamma = moc_api::registry::config_json(&*agent_cfg)?
        .get("gamma")
        .and_then(|g| g.as_f64())
        .unwrap_or(0.99) as f32;
    let mut curriculum: Box<dyn Curriculum> = if let Some(c) = &spec.curriculum {
        let cfg = typed_config::<dyn CurriculumConfig>(PluginKind::Curriculum, c)?;
        cfg.build(&CurriculumInit {
            env: env_spec.clone(),
            n_envs: n,
            gamma,
            seed: mix(spec.seed, 2),
        })?
    } else if let Some(t) = &spec.teacher {
        let cfg = typed_config::<dyn TeacherConfig>(PluginKind::Teacher, t)?;
        let feasible_task = eval_env.sample_task(&mut ChaCha8Rng::seed_from_u64(mix(spec.seed, 6)));
        Box::new(TeacherCurriculum {
            teacher: cfg.build(&TeacherInit {
                env: env_spec.clone(),
                seed: mix(spec.seed, 2),
                feasible_task,
            })?,
        })
    } else {
        Box::new(NoCurriculum)
    };
    let cd = curriculum.context_dim();
    let mut agent = agent_cfg.build(&AgentInit {
        obs_dim: od,
        action: env_spec.action.clone(),
        context_dim: cd,
        n_envs: n,
        seed: mix(spec.seed, 1),
    })?;
    let n_steps = agent.rollout_steps();
    if n_steps == 0 {
        anyhow::bail!("agent asks for rollouts of 0 steps");
    }

    let mut rng = ChaCha8Rng::seed_from_u64(mix(spec.seed, 3));
    // Target tasks (Algorithm 1, step 1), drawn from the env's own distribution.
    let mut task_rng = ChaCha8Rng::seed_from_u64(mix(spec.seed, 5));
    let mut env_steps = 0u64;
    let mut updates = 0u64;
    let mut episodes = 0u64;
    let mut recent: VecDeque<EpisodeRecord> = VecDeque::with_capacity(21);
    let mut eval_rows: Vec<EvalRow> = vec![];
    let mut wall_before = 0.0f64;
    if let Some(ck) = resume {
        agent.load(&ck.agent).context("resume: agent state")?;
        curriculum
            .load(ck.curriculum)
            .context("resume: curriculum state")?;
        rng = ck.rng;
        task_rng = ck.task_rng;
        env_steps = ck.env_steps;
        updates = ck.updates;
        episodes = ck.episodes;
        recent = ck.recent.into_iter().collect();
        eval_rows = ck.eval_rows;
        wall_before = ck.wall_seconds;
    }
    let steps_at_start = env_steps;
    let wall = |started: &Instant| wall_before + started.elapsed().as_secs_f64();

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
    bar.set_position(env_steps.min(spec.budget));

    let mut slots: Vec<Slot> = Vec::with_capacity(n);
    let mut rollout = Rollout::with_capacity(n, n_steps, od, ad, cd);
    let mut last_stats = LearnStats::new();
    let mut obs_batch = Vec::with_capacity(n * od);
    let mut ctx_batch = Vec::with_capacity(n * cd);

    // Tasks the env rejected at reset (replaced by its default distribution).
    let rejected = std::cell::Cell::new(0u64);
    // Starts a fresh episode in copy `e`.
    let begin = |e: usize,
                 envs: &mut VecEnv,
                 curriculum: &mut Box<dyn Curriculum>,
                 rng: &mut ChaCha8Rng,
                 task_rng: &mut ChaCha8Rng|
     -> anyhow::Result<Slot> {
        // A task the env rejects (e.g. a goal inside a wall) is reported to the curriculum as a
        // rejection (not an episode outcome), which is asked again (up to MAX_TASK_ATTEMPTS times);
        // then the episode runs on its target task, with the context the curriculum gives that
        // task (the agent is never told a goal it is not pursuing).
        const MAX_TASK_ATTEMPTS: usize = 8;
        let seed = rng.next_u64();
        let target = envs.env(e).sample_task(task_rng);
        let mut attempt = 0;
        let (plan, obs) = loop {
            let mut plan = curriculum.begin_episode(e, &target)?;
            if plan.context.len() != cd {
                anyhow::bail!(
                    "curriculum gave a context of {} values, declared {cd}",
                    plan.context.len()
                );
            }
            match envs.reset(e, seed, &plan.task) {
                Ok(obs) => break (plan, obs),
                Err(reason @ MocError::Invalid(_)) if plan.task != TaskSpec::default() => {
                    rejected.set(rejected.get() + 1);
                    curriculum.task_rejected(e, &plan, &reason);
                    attempt += 1;
                    if attempt == MAX_TASK_ATTEMPTS {
                        plan.task = target.clone();
                        plan.context = curriculum.evaluation_context(&plan.task);
                        let obs = envs
                            .reset(e, seed, &plan.task)
                            .with_context(|| format!("reset of env copy {e}"))?;
                        break (plan, obs);
                    }
                }
                Err(err) => {
                    return Err(anyhow::Error::new(err).context(format!("reset of env copy {e}")));
                }
            }
        };
        Ok(Slot {
            obs,
            plan,
            ret: 0.0,
            len: 0,
            info: Info::default(),
        })
    };

    while env_steps < spec.budget {
        if slots.is_empty() {
            for e in 0..n {
                let s = begin(e, &mut envs, &mut curriculum, &mut rng, &mut task_rng)?;
                slots.push(s);
            }
        }
        let steps_before = env_steps;
        let mut finished = Vec::<EpisodeRecord>::new();
        rollout.clear();
        for _t in 0..n_steps {
            obs_batch.clear();
            ctx_batch.clear();
            for s in &slots {
                obs_batch.extend_from_slice(&s.obs);
                ctx_batch.extend_from_slice(&s.plan.context);
            }
            let out = agent.act(&obs_batch, &ctx_batch, false);
            if out.actions.len() != n * ad || out.values.len() != n || out.log_probs.len() != n {
                anyhow::bail!("agent returned a batch of the wrong size");
            }
            let steps = envs
                .step(&out.actions)
                .with_context(|| format!("env step {env_steps}"))?;
            let mut trunc_rows: Vec<(usize, usize)> = vec![]; // (env, rollout row)
            for (e, st) in steps.iter().enumerate() {
                let slot = &mut slots[e];
                if !st.reward.is_finite() {
                    anyhow::bail!(
                        "numeric failure: env reward is {} (env copy {e}, env step {})",
                        st.reward,
                        env_steps
                    );
                }
                let shaping = curriculum
                    .shaping(e, &slot.obs, &st.obs, st.terminated)
                    .with_context(|| format!("curriculum shaping (env copy {e})"))?;
                let row = rollout.rewards.len();
                rollout.obs.extend_from_slice(&slot.obs);
                rollout.contexts.extend_from_slice(&slot.plan.context);
                rollout
                    .actions
                    .extend_from_slice(&out.actions[e * ad..(e + 1) * ad]);
                rollout.log_probs.push(out.log_probs[e]);
                rollout.values.push(out.values[e]);
                rollout.rewards.push(st.reward + shaping);
                rollout.shaping.push(shaping);
                rollout.tags.push(slot.plan.tag);
                rollout.terminated.push(st.terminated);
                rollout.truncated.push(st.truncated && !st.terminated);
                rollout.truncation_values.push(0.0);
                rollout.next_obs.extend_from_slice(&st.obs);
                slot.ret += st.reward;
                slot.len += 1;
                slot.info = st.info.clone();
                if st.truncated && !st.terminated {
                    trunc_rows.push((e, row));
                }
            }
            env_steps += n as u64;
            rollout.n_steps += 1;
            // Time-limit bootstrapping: V(s_{t+1}, c) of the true final observation.
            if !trunc_rows.is_empty() {
                let mut o = Vec::with_capacity(trunc_rows.len() * od);
                let mut c = Vec::with_capacity(trunc_rows.len() * cd);
                for &(e, _) in &trunc_rows {
                    o.extend_from_slice(&steps[e].obs);
                    c.extend_from_slice(&slots[e].plan.context);
                }
                let v = agent.values(&o, &c);
                for (&(_, row), v) in trunc_rows.iter().zip(v) {
                    rollout.truncation_values[row] = v;
                }
            }
            for (e, st) in steps.into_iter().enumerate() {
                if st.done() {
                    let snapshot = envs.env(e).snapshot();
                    let rec = finish_episode(
                        e,
                        &mut slots[e],
                        st.obs,
                        &mut *curriculum,
                        &snapshot,
                        observer,
                    );
                    episodes += 1;
                    finished.push(rec);
                    slots[e] = begin(e, &mut envs, &mut curriculum, &mut rng, &mut task_rng)?;
                } else {
                    slots[e].obs = st.obs;
                }
            }
        }
        obs_batch.clear();
        ctx_batch.clear();
        for s in &slots {
            obs_batch.extend_from_slice(&s.obs);
            ctx_batch.extend_from_slice(&s.plan.context);
        }
        rollout.last_values = agent.values(&obs_batch, &ctx_batch);

        // Boundary: truncate every running episode (bootstrapped with V(s_T)), reset later.
        let boundary = crossed(steps_before, env_steps, spec.checkpoint_every);
        if boundary {
            let last = (rollout.n_steps - 1) * n;
            #[allow(clippy::needless_range_loop)] // e indexes slots, envs and rollout rows
            for e in 0..n {
                let row = last + e;
                if !(rollout.terminated[row] || rollout.truncated[row]) {
                    rollout.truncated[row] = true;
                    rollout.truncation_values[row] = rollout.last_values[e];
                    let snapshot = envs.env(e).snapshot();
                    let final_obs = slots[e].obs.clone();
                    let rec = finish_episode(
                        e,
                        &mut slots[e],
                        final_obs,
                        &mut *curriculum,
                        &snapshot,
                        observer,
                    );
                    episodes += 1;
                    finished.push(rec);
                }
            }
            slots.clear();
        }

        let mut stats = agent
            .learn(&rollout)
            .with_context(|| format!("agent update {} at env step {env_steps}", updates + 1))?;
        updates += 1;
        for (k, v) in &stats {
            if !v.is_finite() && k != "explained_variance" {
                anyhow::bail!(
                    "numeric failure: agent stat `{k}` is {v} (update {updates}, env step {env_steps})"
                );
            }
        }
        let cstats = curriculum
            .after_learn(agent.as_mut(), &rollout)
            .with_context(|| format!("curriculum after update {updates}"))?;
        for (k, v) in cstats {
            if !v.is_finite() {
                anyhow::bail!(
                    "numeric failure: curriculum stat `{k}` is {v} (update {updates}, env step {env_steps})"
                );
            }
            stats.insert(format!("curriculum/{k}"), v);
        }
        let elapsed = started.elapsed().as_secs_f64();
        stats.insert(
            "env_steps_per_second".into(),
            (env_steps - steps_at_start) as f64 / elapsed.max(1e-9),
        );
        stats.insert("rejected_tasks".into(), rejected.get() as f64);
        if !finished.is_empty() {
            let k = finished.len() as f64;
            stats.insert(
                "episode_reward".into(),
                finished
                    .iter()
                    .map(|r| r.episode_return as f64)
                    .sum::<f64>()
                    / k,
            );
            stats.insert(
                "fractional_success".into(),
                finished
                    .iter()
                    .map(|r| r.fractional_success as f64)
                    .sum::<f64>()
                    / k,
            );
            stats.insert(
                "success_rate".into(),
                finished.iter().filter(|r| r.success).count() as f64 / k,
            );
        }
        for rec in finished {
            if recent.len() == 20 {
                recent.pop_front();
            }
            recent.push_back(rec);
        }
        observer.on_update(env_steps, &stats);
        last_stats = stats;
        bar.set_position(env_steps.min(spec.budget));

        let last_round = env_steps >= spec.budget;
        let eval_now = spec.eval_episodes > 0
            && (crossed(steps_before, env_steps, spec.eval_every)
                || (last_round && eval_rows.last().map(|r| r.env_steps) != Some(env_steps)));
        if eval_now {
            let mut row = evaluate(
                agent.as_mut(),
                eval_env.as_mut(),
                spec,
                curriculum.as_ref(),
                eval_rows.len() as u64,
            )?;
            row.env_steps = env_steps;
            row.wall_seconds = wall(&started);
            bar.set_message(format!(
                "eval reward {:.2} success {:.2}",
                row.mean_episode_reward, row.success_rate
            ));
            observer.on_eval(&row);
            eval_rows.push(row);
        }
        if boundary {
            let ck = Checkpoint {
                env_steps,
                updates,
                episodes,
                agent: agent.save()?,
                curriculum: curriculum.save()?,
                rng: rng.clone(),
                task_rng: task_rng.clone(),
                recent: recent.iter().cloned().collect(),
                eval_rows: eval_rows.clone(),
                wall_seconds: wall(&started),
            };
            observer.on_checkpoint(&ck).context("checkpoint")?;
        }
    }
    bar.finish_and_clear();

    let wall_seconds = wall(&started);
    let k = recent.len() as f64;
    let (mean_reward_last20, success_rate_last20) = if recent.is_empty() {
        (f64::NAN, f64::NAN)
    } else {
        (
            recent.iter().map(|r| r.episode_return as f64).sum::<f64>() / k,
            recent.iter().filter(|r| r.success).count() as f64 / k,
        )
    };
    Ok(TrainSummary {
        env_steps,
        updates,
        episodes,
        wall_seconds,
        env_steps_per_second: (env_steps - steps_at_start) as f64
            / started.elapsed().as_secs_f64().max(1e-9),
        mean_reward_last20,
        success_rate_last20,
        eval_rows,
        last_stats,
    })
}

fn finish_episode(
    e: usize,
    slot: &mut Slot,
    final_obs: Vec<f32>,
    curriculum: &mut dyn Curriculum,
    snapshot: &StateSnapshot,
    observer: &mut dyn TrainObserver,
) -> EpisodeRecord {
    let outcome = EpisodeOutcome {
        episode_return: slot.ret,
        fractional_success: slot.info.fractional_success,
        success: slot.info.success,
        length: slot.len,
        final_obs,
        achieved_goal: slot.info.achieved_goal.clone(),
    };
    curriculum.end_episode(e, &slot.plan, &outcome);
    observer.on_episode(e, &slot.plan, &outcome, snapshot);
    EpisodeRecord {
        episode_return: outcome.episode_return,
        fractional_success: outcome.fractional_success,
        success: outcome.success,
    }
}

/// Deterministic evaluation on the env's default task distribution.
fn evaluate(
    agent: &mut dyn Agent,
    env: &mut dyn Environment,
    spec: &RunSpec,
    curriculum: &dyn Curriculum,
    eval_index: u64,
) -> anyhow::Result<EvalRow> {
    let max_len = env.spec().episode_length.saturating_mul(2) + 10;
    let context_dim = curriculum.context_dim();
    let (mut ret_sum, mut frac_sum, mut solved) = (0.0f64, 0.0f64, 0usize);
    let base = mix(mix(spec.seed, 4), eval_index);
    for k in 0..spec.eval_episodes {
        // A task of the env's own distribution, and the context the curriculum gives for it.
        let mut task_rng = ChaCha8Rng::seed_from_u64(mix(base, 2 * k as u64 + 1));
        let task = env.sample_task(&mut task_rng);
        let ctx = curriculum.evaluation_context(&task);
        if ctx.len() != context_dim {
            anyhow::bail!(
                "curriculum gave an evaluation context of {} values, declared {context_dim}",
                ctx.len()
            );
        }
        let mut obs = env
            .reset(mix(base, 2 * k as u64), &task)
            .context("evaluation reset")?;
        let mut ret = 0.0f64;
        let mut info = Info::default();
        for _ in 0..max_len {
            let out = agent.act(&obs, &ctx, true);
            let st = env.step(&out.actions).context("evaluation step")?;
            ret += st.reward as f64;
            info = st.info.clone();
            obs = st.obs;
            if st.terminated || st.truncated {
                break;
            }
        }
        ret_sum += ret;
        frac_sum += info.fractional_success as f64;
        solved += info.success as usize;
    }
    let m = spec.eval_episodes.max(1) as f64;
    Ok(EvalRow {
        env_steps: 0,
        mean_episode_reward: ret_sum / m,
        fractional_success: frac_sum / m,
        success_rate: solved as f64 / m,
        wall_seconds: 0.0,
    })
}

// ------------------------------------------------------------------------------------------
// `moc train`
// ------------------------------------------------------------------------------------------

fn json_value(v: &str) -> serde_json::Value {
    serde_json::from_str(v).unwrap_or_else(|_| serde_json::Value::String(v.to_string()))
}

fn set_field(table: &mut serde_json::Value, key: &str, value: &str) -> anyhow::Result<()> {
    let obj = table
        .as_object_mut()
        .ok_or_else(|| anyhow::anyhow!("config is not a table"))?;
    obj.insert(key.to_string(), json_value(value));
    Ok(())
}

/// Builds the [`RunSpec`] of `moc train` from its arguments (defaults: 1 env copy, 20
/// evaluations of 10 episodes, no checkpoints). `--set` keys: `n_envs`, `env_threads`, `eval_every`,
/// `eval_episodes`, `checkpoint_every` (run), `env.K`, `curriculum.K`, `teacher.K`, and
/// otherwise the agent's (`agent.` prefix optional, applied through `AgentConfig::set`).
pub fn spec_from_args(args: &crate::cli::TrainArgs) -> anyhow::Result<RunSpec> {
    let mut env = serde_json::json!({ "type": args.env });
    let mut curriculum = args
        .curriculum
        .as_ref()
        .map(|c| serde_json::json!({ "type": c }));
    let mut teacher = args
        .teacher
        .as_ref()
        .map(|t| serde_json::json!({ "type": t }));
    let mut spec = RunSpec {
        env: serde_json::Value::Null,
        agent: serde_json::Value::Null,
        curriculum: None,
        teacher: None,
        budget: args.steps,
        seed: args.seed,
        n_envs: 1,
        env_threads: 1,
        eval_every: (args.steps / 20).max(1),
        eval_episodes: 10,
        checkpoint_every: 0,
    };
    let mut agent_sets = vec![];
    for kv in &args.set {
        let (k, v) = kv
            .split_once('=')
            .ok_or_else(|| anyhow::anyhow!("--set {kv}: expected key=value"))?;
        let parse_u = |v: &str| {
            v.parse::<u64>()
                .with_context(|| format!("--set {k}={v}: expected an integer"))
        };
        match k {
            "n_envs" => spec.n_envs = parse_u(v)? as usize,
            "env_threads" => spec.env_threads = parse_u(v)? as usize,
            "eval_every" => spec.eval_every = parse_u(v)?,
            "eval_episodes" => spec.eval_episodes = parse_u(v)? as usize,
            "checkpoint_every" => spec.checkpoint_every = parse_u(v)?,
            _ => {
                if let Some(f) = k.strip_prefix("env.") {
                    set_field(&mut env, f, v)?;
                } else if let Some(f) = k.strip_prefix("curriculum.") {
                    let c = curriculum
                        .as_mut()
                        .ok_or_else(|| anyhow::anyhow!("--set {k}: no --curriculum given"))?;
                    set_field(c, f, v)?;
                } else if let Some(f) = k.strip_prefix("teacher.") {
                    let t = teacher
                        .as_mut()
                        .ok_or_else(|| anyhow::anyhow!("--set {k}: no --teacher given"))?;
                    set_field(t, f, v)?;
                } else {
                    agent_sets.push((k.strip_prefix("agent.").unwrap_or(k).to_string(), v));
                }
            }
        }
    }
    let mut agent_cfg = typed_config::<dyn AgentConfig>(
        PluginKind::Agent,
        &serde_json::json!({ "type": args.agent }),
    )?;
    for (k, v) in agent_sets {
        agent_cfg.set(&k, v)?;
    }
    spec.agent = moc_api::registry::config_json(&*agent_cfg)?;
    spec.env = env;
    spec.curriculum = curriculum;
    spec.teacher = teacher;
    Ok(spec)
}

/// A TTY-free CSV of evaluation rows.
pub fn metrics_csv(rows: &[EvalRow]) -> String {
    let mut s = String::from(
        "env_steps,mean_episode_reward,fractional_success,success_rate,wall_seconds\n",
    );
    for r in rows {
        s.push_str(&format!(
            "{},{},{},{},{}\n",
            r.env_steps,
            r.mean_episode_reward,
            r.fractional_success,
            r.success_rate,
            r.wall_seconds
        ));
    }
    s
}

struct CliObserver {
    out: Option<std::path::PathBuf>,
    rows: Vec<EvalRow>,
    error: Option<anyhow::Error>,
}

impl TrainObserver for CliObserver {
    fn on_eval(&mut self, row: &EvalRow) {
        self.rows.push(row.clone());
        if let Some(dir) = &self.out
            && let Err(e) = crate::fsutil::write_atomic(
                &dir.join("metrics.csv"),
                metrics_csv(&self.rows).as_bytes(),
            )
            && self.error.is_none()
        {
            self.error = Some(anyhow::anyhow!("{}: {e}", dir.display()));
        }
    }
}

/// `moc train`: one run; writes DIR/metrics.csv (one row per evaluation, atomically) and
/// prints a last line of JSON with `env_steps`, `wall_seconds`, `env_steps_per_second`,
/// `mean_reward_last20`, `success_rate_last20` (over the last 20 training episodes).
pub fn cli_train(args: &crate::cli::TrainArgs) -> anyhow::Result<()> {
    let spec = spec_from_args(args)?;
    let mut obs = CliObserver {
        out: args.out.clone(),
        rows: vec![],
        error: None,
    };
    if let Some(dir) = &args.out {
        std::fs::create_dir_all(dir).with_context(|| format!("{}", dir.display()))?;
        crate::fsutil::write_atomic(&dir.join("metrics.csv"), metrics_csv(&[]).as_bytes())
            .with_context(|| format!("{}", dir.display()))?;
    }
    let summary = train(&spec, None, &mut obs)?;
    if let Some(e) = obs.error {
        return Err(e);
    }
    let num = |x: f64| {
        if x.is_finite() {
            serde_json::json!(x)
        } else {
            serde_json::Value::Null
        }
    };
    println!(
        "{}",
        serde_json::json!({
            "env_steps": summary.env_steps,
            "wall_seconds": num(summary.wall_seconds),
            "env_steps_per_second": num(summary.env_steps_per_second),
            "mean_reward_last20": num(summary.mean_reward_last20),
            "success_rate_last20": num(summary.success_rate_last20),
        })
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hex_round_trip_and_crossing() {
        let ck_bytes = vec![0u8, 1, 254, 255, 16];
        #[derive(Serialize, Deserialize)]
        struct W(#[serde(with = "hex_bytes")] Vec<u8>);
        let s = serde_json::to_string(&W(ck_bytes.clone())).unwrap();
        assert_eq!(s, "\"0001feff10\"");
        let back: W = serde_json::from_str(&s).unwrap();
        assert_eq!(back.0, ck_bytes);
        assert!(crossed(90, 110, 100));
        assert!(!crossed(100, 190, 100));
        assert!(!crossed(0, 50, 0));
    }
}
