//! Contract checks and synthetic students for [`Teacher`]s, so that a teacher written outside
//! this repository can be tested alone.
//!
//! [`check_teacher`] runs every property the trainer relies on, and returns an error naming the
//! first one that fails:
//! - every proposal sets the teacher's target and lies inside the env's boxes
//!   ([`TaskSpec::validate`]), also while the env rejects some tasks;
//! - the same seed gives the same proposals; another seed others (unless the teacher ignores
//!   its seed, e.g. a fixed task: [`TeacherCheck::seed_sensitive`]);
//! - `save` -> JSON text -> `load` into a teacher built with another seed is exact: the restored
//!   teacher saves the same JSON and continues with the same proposals;
//! - no panic on degenerate input: no data yet, all-equal outcomes, every proposal rejected,
//!   outcomes of tasks it never proposed (the trainer's fallback task), a 1-D task box
//!   ([`synthetic_env_1d`]), a box with a zero-width dimension ([`degenerate_env`]).
//!
//! [`check_teacher_ops`] runs one explicit sequence of [`TeacherOp`]s (proposals, outcomes,
//! rejections, checkpoint round trips) and checks the same invariants after each: a property
//! test generates the sequences.
//!
//! ```
//! use moc_api::testkit::teacher::{TeacherCheck, check_teacher};
//! # use moc_api::testkit::teacher::UniformGoalConfig;
//! // `UniformGoalConfig` stands for your own teacher's config.
//! check_teacher(&UniformGoalConfig::default(), &TeacherCheck::goal(100)).unwrap();
//! ```

use std::panic::{AssertUnwindSafe, catch_unwind};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::env::{EnvSpec, TaskSpec};
use crate::error::{MocError, Result};
use crate::space::BoxSpace;
use crate::teacher::{EpisodeOutcome, TaskTarget, Teacher, TeacherConfig, TeacherInit};

/// A 2-D env whose goal box is `[-1, 1] x [0, 4]` and whose start box is `[-2, 2] x [-1, 1]`.
pub fn synthetic_env() -> EnvSpec {
    env_with(
        "testkit/synthetic",
        BoxSpace::new(vec![-1.0, 0.0], vec![1.0, 4.0]).expect("valid box"),
        BoxSpace::new(vec![-2.0, -1.0], vec![2.0, 1.0]).expect("valid box"),
    )
}

/// The same env with 1-D boxes: goal `[0, 2]`, start `[-1, 1]`.
pub fn synthetic_env_1d() -> EnvSpec {
    env_with(
        "testkit/synthetic-1d",
        BoxSpace::uniform(1, 0.0, 2.0),
        BoxSpace::uniform(1, -1.0, 1.0),
    )
}

/// An env whose boxes have a zero-width first dimension: goal `[0.5, 0.5] x [0, 1]`, start
/// `[0, 0] x [-1, 1]` (a task parameter fixed by the env).
pub fn degenerate_env() -> EnvSpec {
    env_with(
        "testkit/degenerate",
        BoxSpace::new(vec![0.5, 0.0], vec![0.5, 1.0]).expect("valid box"),
        BoxSpace::new(vec![0.0, -1.0], vec![0.0, 1.0]).expect("valid box"),
    )
}

fn env_with(name: &str, goal: BoxSpace, start: BoxSpace) -> EnvSpec {
    let d = goal.dim();
    EnvSpec {
        name: name.into(),
        observation: BoxSpace::unbounded(2 * d),
        action: BoxSpace::uniform(d, -1.0, 1.0),
        goal: Some(goal),
        initial_state: Some(start),
        episode_length: 10,
        task_resample_every: 1,
        layout: None,
    }
}

/// A task of `env` that sets every settable part to its box centre (the `feasible_task` the
/// checks build teachers with).
pub fn centre_task(env: &EnvSpec) -> TaskSpec {
    let centre = |b: &BoxSpace| b.centre_and_half_width().0;
    TaskSpec {
        initial_state: env.initial_state.as_ref().map(centre),
        goal: env.goal.as_ref().map(centre),
    }
}

/// Builds `config` for `env` and `seed`, with [`centre_task`] as the feasible task and the
/// goal box as the feasible goals.
pub fn build_teacher(
    config: &dyn TeacherConfig,
    env: &EnvSpec,
    seed: u64,
) -> Result<Box<dyn Teacher>> {
    config.build(&TeacherInit {
        env: env.clone(),
        seed,
        feasible_task: centre_task(env),
        // Every goal of the checks' synthetic envs is reachable.
        feasible_goals: env.goal.clone(),
    })
}

/// The task vector of `target`; an error naming the target when the task does not set it.
pub fn part(task: &TaskSpec, target: TaskTarget) -> Result<Vec<f32>> {
    target
        .get(task)
        .map(<[f32]>::to_vec)
        .ok_or_else(|| MocError::invalid(format!("proposal {task:?} does not set its {target:?}")))
}

/// A noisy synthetic outcome on `x` of `space`: success probability a bump
/// `exp(-|u|^2 / (2 * 0.4^2))` of `u`, the task mapped to `[-1, 1]^d`.
pub fn bump_outcome(x: &[f32], space: &BoxSpace, rng: &mut impl Rng) -> EpisodeOutcome {
    let p = bump(x, space);
    EpisodeOutcome {
        episode_return: p + 0.05 * rng.random::<f32>(),
        fractional_success: p,
        success: rng.random::<f32>() < p,
        length: 10,
        ..Default::default()
    }
}

/// The bump of [`bump_outcome`]: 1 at the box centre, ~0.04 at a corner of a 2-D box.
pub fn bump(x: &[f32], space: &BoxSpace) -> f32 {
    let u = space.to_unit(x);
    let r2: f32 = u.iter().map(|v| v * v).sum();
    (-r2 / (2.0 * 0.4 * 0.4)).exp()
}

/// Whether the env of the checks refuses `x`: the corner `u_0 > 0.6, u_1 < -0.6` of the box in
/// `[-1, 1]^d` units (a "wall", ~4% of a 2-D box; nothing in 1-D).
pub fn in_wall(x: &[f32], space: &BoxSpace) -> bool {
    let u = space.to_unit(x);
    u.len() >= 2 && u[0] > 0.6 && u[1] < -0.6
}

/// Runs `n` rounds: propose; a proposal [`in_wall`] is reported with `task_rejected`, any other
/// gets [`bump_outcome`]. Every proposal is checked against `env`; returns their target vectors.
pub fn run(
    teacher: &mut dyn Teacher,
    env: &EnvSpec,
    target: TaskTarget,
    n: usize,
    rng: &mut ChaCha8Rng,
) -> Result<Vec<Vec<f32>>> {
    let space = target.space(env)?.clone();
    let mut out = Vec::with_capacity(n);
    for _ in 0..n {
        let task = teacher.propose();
        let x = checked(&task, env, target)?;
        if in_wall(&x, &space) {
            teacher.task_rejected(&task);
        } else {
            let o = bump_outcome(&x, &space, rng);
            teacher.observe(&task, &o);
        }
        out.push(x);
    }
    Ok(out)
}

/// The target vector of a proposal, after checking it against `env`.
fn checked(task: &TaskSpec, env: &EnvSpec, target: TaskTarget) -> Result<Vec<f32>> {
    let x = part(task, target)?;
    task.validate(env)
        .map_err(|e| MocError::invalid(format!("proposal outside the task box: {e}")))?;
    Ok(x)
}

/// Share of `n` goal proposals for which `inside` holds, and the share of uniform goals.
pub fn shares(
    teacher: &mut dyn Teacher,
    space: &BoxSpace,
    inside: impl Fn(&[f32]) -> bool,
    n: usize,
) -> (f64, f64) {
    let share = (0..n)
        .filter(|_| {
            let task = teacher.propose();
            TaskTarget::Goal.get(&task).is_some_and(&inside)
        })
        .count() as f64
        / n as f64;
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let uniform = (0..n).filter(|_| inside(&space.sample(&mut rng))).count() as f64 / n as f64;
    (share, uniform)
}

/// Drives a goal teacher on [`synthetic_env`] for `episodes` episodes where competence grows
/// only inside the quarter `[0, 1] x [2, 4]` of the goal box (reward = episodes practised inside
/// / `episodes`, plus noise) and stays 0 outside; returns the share of its next 2000 proposals
/// in the quarter and the uniform share (25%).
pub fn learnable_quarter(teacher: &mut dyn Teacher, episodes: usize) -> Result<(f64, f64)> {
    let env = synthetic_env();
    let space = env.goal.clone().expect("synthetic env has a goal box");
    let inside = |x: &[f32]| x[0] >= 0.0 && x[1] >= 2.0;
    let mut noise = ChaCha8Rng::seed_from_u64(4);
    let mut practised = 0usize;
    for _ in 0..episodes {
        let task = teacher.propose();
        let x = checked(&task, &env, TaskTarget::Goal)?;
        let r = if inside(&x) {
            practised += 1;
            (practised as f32 / episodes as f32).min(1.0) + 0.01 * noise.random::<f32>()
        } else {
            0.0
        };
        let o = EpisodeOutcome {
            episode_return: r,
            fractional_success: r.min(1.0),
            length: 10,
            ..Default::default()
        };
        teacher.observe(&task, &o);
    }
    Ok(shares(teacher, &space, inside, 2000))
}

/// What [`check_teacher`] runs.
#[derive(Clone, Debug)]
pub struct TeacherCheck {
    /// The part of the task the teacher proposes.
    pub target: TaskTarget,
    /// Rounds of each sequence: enough for the teacher to leave its bootstrap phase (e.g. a
    /// GMM teacher's first fit), so the fitted phase is checked too.
    pub episodes: usize,
    /// Whether proposals depend on the seed (false for a teacher that ignores it, e.g. `fixed`).
    pub seed_sensitive: bool,
    /// The env of the main checks (default [`synthetic_env`]).
    pub env: EnvSpec,
    /// Envs of the degenerate-box checks (default [`synthetic_env_1d`] and [`degenerate_env`];
    /// empty for a config tied to the main env's dimension, e.g. a fixed task).
    pub degenerate_envs: Vec<EnvSpec>,
}

impl TeacherCheck {
    /// Checks of a goal teacher, `episodes` rounds per sequence.
    pub fn goal(episodes: usize) -> Self {
        Self {
            target: TaskTarget::Goal,
            episodes,
            seed_sensitive: true,
            env: synthetic_env(),
            degenerate_envs: vec![synthetic_env_1d(), degenerate_env()],
        }
    }

    /// Checks of an initial-state teacher, `episodes` rounds per sequence.
    pub fn initial_state(episodes: usize) -> Self {
        Self {
            target: TaskTarget::InitialState,
            ..Self::goal(episodes)
        }
    }

    /// The same checks for a teacher that ignores its seed.
    pub fn seed_insensitive(mut self) -> Self {
        self.seed_sensitive = false;
        self
    }

    /// The same checks on `env`, without degenerate boxes (for a config tied to `env`'s
    /// dimension; check it once per shape instead).
    pub fn on_env(mut self, env: EnvSpec) -> Self {
        self.env = env;
        self.degenerate_envs.clear();
        self
    }
}

/// Runs `f`, turning a panic into an error that names `what`.
fn no_panic<T>(what: &str, f: impl FnOnce() -> Result<T>) -> Result<T> {
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(r) => r.map_err(|e| MocError::invalid(format!("{what}: {e}"))),
        Err(payload) => {
            let msg = payload
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| payload.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_else(|| "unknown panic".into());
            Err(MocError::invalid(format!("{what}: panicked: {msg}")))
        }
    }
}

/// `save` -> JSON text -> `load` into a teacher built with `other_seed`; an error unless the
/// restored teacher saves exactly the same JSON.
fn round_trip(
    teacher: &dyn Teacher,
    config: &dyn TeacherConfig,
    env: &EnvSpec,
    other_seed: u64,
) -> Result<Box<dyn Teacher>> {
    let saved = teacher.save()?;
    let text = serde_json::to_string(&saved)
        .map_err(|e| MocError::invalid(format!("saved state is not JSON: {e}")))?;
    let parsed: serde_json::Value = serde_json::from_str(&text)
        .map_err(|e| MocError::invalid(format!("saved state does not parse back: {e}")))?;
    let mut restored = build_teacher(config, env, other_seed)?;
    restored.load(parsed)?;
    let again = restored.save()?;
    if again != saved {
        return Err(MocError::invalid(
            "save -> load -> save changed the state (the round trip is not exact)",
        ));
    }
    Ok(restored)
}

/// Checks the teacher contract of `config` (see the module docs); the error names the property
/// that fails and the config.
pub fn check_teacher(config: &dyn TeacherConfig, check: &TeacherCheck) -> Result<()> {
    let tag = |what: &str| format!("teacher {config:?}: {what}");
    let (env, target, n) = (&check.env, check.target, check.episodes);
    let build = |env: &EnvSpec, seed| build_teacher(config, env, seed);
    let student = || ChaCha8Rng::seed_from_u64(1);

    // Proposals in the box, and determinism for a seed.
    let sa = no_panic(&tag("proposals in the box"), || {
        run(build(env, 7)?.as_mut(), env, target, n, &mut student())
    })?;
    let sb = no_panic(&tag("proposals in the box"), || {
        run(build(env, 7)?.as_mut(), env, target, n, &mut student())
    })?;
    if sa != sb {
        let i = sa.iter().zip(&sb).position(|(a, b)| a != b).unwrap_or(0);
        return Err(MocError::invalid(tag(&format!(
            "not deterministic: the same seed gave {:?} then {:?} at proposal {i}",
            sa[i], sb[i]
        ))));
    }
    if check.seed_sensitive {
        let sc = no_panic(&tag("proposals in the box"), || {
            run(build(env, 8)?.as_mut(), env, target, n, &mut student())
        })?;
        if sa == sc {
            return Err(MocError::invalid(tag(
                "seeds 7 and 8 gave the same proposals (is the seed used?)",
            )));
        }
    }

    // Exact checkpoint round trip: fresh, mid-run, and the continuation after it.
    no_panic(&tag("checkpoint of a fresh teacher"), || {
        let fresh = build(env, 11)?;
        round_trip(fresh.as_ref(), config, env, 999).map(drop)
    })?;
    no_panic(&tag("checkpoint round trip"), || {
        let mut student = ChaCha8Rng::seed_from_u64(2);
        let mut orig = build(env, 11)?;
        run(orig.as_mut(), env, target, n / 2 + 3, &mut student)?;
        let mut restored = round_trip(orig.as_ref(), config, env, 999)?;
        let (mut s1, mut s2) = (student.clone(), student);
        let c1 = run(orig.as_mut(), env, target, n, &mut s1)?;
        let c2 = run(restored.as_mut(), env, target, n, &mut s2)?;
        if c1 != c2 {
            let i = c1.iter().zip(&c2).position(|(a, b)| a != b).unwrap_or(0);
            return Err(MocError::invalid(format!(
                "the restored teacher diverged at proposal {i}: {:?} vs {:?}",
                c1[i], c2[i]
            )));
        }
        Ok(())
    })?;

    check_degenerate_input(config, check)
}

/// No panic and proposals in the box on degenerate input: no data, constant outcomes, every
/// proposal rejected, outcomes of tasks it never proposed, degenerate boxes.
fn check_degenerate_input(config: &dyn TeacherConfig, check: &TeacherCheck) -> Result<()> {
    let tag = |what: &str| format!("teacher {config:?}: {what}");
    let (env, target, n) = (&check.env, check.target, check.episodes);
    let build = |env: &EnvSpec, seed| build_teacher(config, env, seed);
    let student = || ChaCha8Rng::seed_from_u64(1);
    no_panic(&tag("no data yet"), || {
        let mut t = build(env, 3)?;
        for _ in 0..5 {
            checked(&t.propose(), env, target)?;
        }
        Ok(())
    })?;
    for (what, reward) in [("all-zero outcomes", 0.0f32), ("all-one outcomes", 1.0)] {
        no_panic(&tag(what), || {
            let mut t = build(env, 3)?;
            let o = EpisodeOutcome {
                episode_return: reward,
                fractional_success: reward,
                success: reward > 0.5,
                length: 10,
                ..Default::default()
            };
            for _ in 0..n {
                let task = t.propose();
                checked(&task, env, target)?;
                t.observe(&task, &o);
            }
            round_trip(t.as_ref(), config, env, 4).map(drop)
        })?;
    }
    no_panic(&tag("every proposal rejected"), || {
        let mut t = build(env, 3)?;
        for _ in 0..n.min(500) {
            let task = t.propose();
            checked(&task, env, target)?;
            t.task_rejected(&task);
        }
        round_trip(t.as_ref(), config, env, 4).map(drop)
    })?;
    no_panic(&tag("outcomes of tasks it never proposed"), || {
        let mut t = build(env, 3)?;
        let space = target.space(env)?.clone();
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        for i in 0..n {
            let task = t.propose();
            checked(&task, env, target)?;
            // The trainer's fallback: the episode ran on the env's own task instead.
            let other = if i % 3 == 0 {
                TaskSpec::default()
            } else {
                target.task(space.sample(&mut rng))
            };
            let o = bump_outcome(&space.sample(&mut rng), &space, &mut rng);
            t.observe(&other, &o);
        }
        Ok(())
    })?;
    for degenerate in &check.degenerate_envs {
        let what = format!("degenerate box ({})", degenerate.name);
        no_panic(&tag(&what), || {
            let mut t = build(degenerate, 5)?;
            run(t.as_mut(), degenerate, target, n, &mut student())?;
            round_trip(t.as_ref(), config, degenerate, 6).map(drop)
        })?;
    }
    Ok(())
}

/// One step of a [`check_teacher_ops`] sequence.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum TeacherOp {
    /// Ask for a proposal (checked against the env).
    Propose,
    /// The last proposal ran, with this return (also its fractional success, clipped to
    /// `[0, 1]`) and success flag; without a proposal yet, a task at the box centre ran.
    Observe {
        /// Episode return.
        episode_return: f32,
        /// Whether it ended solved.
        success: bool,
    },
    /// The env rejected the last proposal.
    RejectLast,
    /// An episode ran on a task the teacher did not propose: the point `u` of `[0, 1]^d`
    /// (cycled or cut to the box's dimension) of the target box.
    ObserveForeign {
        /// Position in the unit box.
        u: Vec<f32>,
        /// Episode return.
        episode_return: f32,
    },
    /// Checkpoint round trip into a teacher built with `seed`; later ops go to the restored one.
    SaveLoad {
        /// Seed of the teacher that loads the state.
        seed: u64,
    },
}

/// Runs `ops` on a teacher built from `config` for `env` with `seed`, checking after each that
/// nothing panicked, every proposal sets `target` inside the env's boxes, and every checkpoint
/// round trip is exact.
pub fn check_teacher_ops(
    config: &dyn TeacherConfig,
    env: &EnvSpec,
    target: TaskTarget,
    seed: u64,
    ops: &[TeacherOp],
) -> Result<()> {
    let mut teacher = build_teacher(config, env, seed)?;
    let space = target.space(env)?.clone();
    let mut last: Option<TaskSpec> = None;
    for (i, op) in ops.iter().enumerate() {
        let what = format!("teacher {config:?}: op {i} ({op:?})");
        no_panic(&what, || {
            match op {
                TeacherOp::Propose => {
                    let task = teacher.propose();
                    checked(&task, env, target)?;
                    last = Some(task);
                }
                TeacherOp::Observe {
                    episode_return,
                    success,
                } => {
                    let task = last
                        .clone()
                        .unwrap_or_else(|| target.task(space.centre_and_half_width().0));
                    let o = EpisodeOutcome {
                        episode_return: *episode_return,
                        fractional_success: episode_return.clamp(0.0, 1.0),
                        success: *success,
                        length: 10,
                        ..Default::default()
                    };
                    teacher.observe(&task, &o);
                }
                TeacherOp::RejectLast => {
                    if let Some(task) = &last {
                        teacher.task_rejected(task);
                    }
                }
                TeacherOp::ObserveForeign { u, episode_return } => {
                    let d = space.dim();
                    let unit: Vec<f32> = (0..d)
                        .map(|j| u.get(j % u.len().max(1)).copied().unwrap_or(0.5))
                        .map(|v| 2.0 * v.clamp(0.0, 1.0) - 1.0)
                        .collect();
                    let x = space.clip(&space.from_unit(&unit));
                    let o = EpisodeOutcome {
                        episode_return: *episode_return,
                        fractional_success: episode_return.clamp(0.0, 1.0),
                        length: 10,
                        ..Default::default()
                    };
                    teacher.observe(&target.task(x), &o);
                }
                TeacherOp::SaveLoad { seed } => {
                    teacher = round_trip(teacher.as_ref(), config, env, *seed)?;
                }
            }
            Ok(())
        })?;
    }
    Ok(())
}

/// Config of a minimal uniform goal teacher (typetag name `testkit/uniform-goal`; not in the
/// plugin registry), the example of the module docs.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct UniformGoalConfig {}

#[typetag::serde(name = "testkit/uniform-goal")]
impl TeacherConfig for UniformGoalConfig {
    fn build(&self, init: &TeacherInit) -> Result<Box<dyn Teacher>> {
        let space = TaskTarget::Goal.space(&init.env)?.clone();
        Ok(Box::new(UniformGoal {
            space,
            rng: ChaCha8Rng::seed_from_u64(init.seed),
        }))
    }
}

/// The teacher built by [`UniformGoalConfig`].
pub struct UniformGoal {
    space: BoxSpace,
    rng: ChaCha8Rng,
}

impl Teacher for UniformGoal {
    fn propose(&mut self) -> TaskSpec {
        TaskSpec::with_goal(self.space.sample(&mut self.rng))
    }

    fn observe(&mut self, _task: &TaskSpec, _outcome: &EpisodeOutcome) {}

    fn save(&self) -> Result<serde_json::Value> {
        crate::teacher::save_state(&self.rng)
    }

    fn load(&mut self, state: serde_json::Value) -> Result<()> {
        self.rng = crate::teacher::load_state(state)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use std::sync::atomic::{AtomicU64, Ordering};

    use super::*;

    /// A teacher broken in one chosen way.
    #[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
    enum Flaw {
        /// Proposes slightly outside the box once it has seen an outcome.
        OutOfBox,
        /// Draws from a process-wide counter, not its seed.
        IgnoresSeed,
        /// Saves its state but `load` ignores it: a restored teacher starts over.
        LoadDropsState,
        /// Panics when every reward so far was equal.
        PanicsOnEqualRewards,
        /// Panics on the outcome of a task it did not propose.
        PanicsOnForeignTask,
        /// Panics in a 1-D box.
        PanicsIn1d,
        /// Proposes the initial state instead of the goal.
        WrongTarget,
    }

    #[derive(Clone, Debug, Serialize, Deserialize)]
    struct FlawedConfig {
        flaw: Option<Flaw>,
    }

    static COUNTER: AtomicU64 = AtomicU64::new(0);

    struct Flawed {
        flaw: Option<Flaw>,
        space: BoxSpace,
        rng: ChaCha8Rng,
        rewards: Vec<f32>,
        proposed: Vec<TaskSpec>,
    }

    #[typetag::serde(name = "testkit/flawed-teacher")]
    impl TeacherConfig for FlawedConfig {
        fn build(&self, init: &TeacherInit) -> Result<Box<dyn Teacher>> {
            let space = init.env.goal.clone().expect("goal box");
            if self.flaw == Some(Flaw::PanicsIn1d) && space.dim() == 1 {
                panic!("1-D box");
            }
            Ok(Box::new(Flawed {
                flaw: self.flaw,
                space,
                rng: ChaCha8Rng::seed_from_u64(init.seed),
                rewards: vec![],
                proposed: vec![],
            }))
        }
    }

    impl Teacher for Flawed {
        fn propose(&mut self) -> TaskSpec {
            let mut x = if self.flaw == Some(Flaw::IgnoresSeed) {
                let mut rng = ChaCha8Rng::seed_from_u64(COUNTER.fetch_add(1, Ordering::SeqCst));
                self.space.sample(&mut rng)
            } else {
                self.space.sample(&mut self.rng)
            };
            if self.flaw == Some(Flaw::OutOfBox) && !self.rewards.is_empty() {
                x[0] = self.space.high[0] + 1e-3;
            }
            let task = if self.flaw == Some(Flaw::WrongTarget) {
                TaskSpec::with_initial_state(vec![0.0; x.len()])
            } else {
                TaskSpec::with_goal(x)
            };
            self.proposed.push(task.clone());
            task
        }

        fn observe(&mut self, task: &TaskSpec, outcome: &EpisodeOutcome) {
            if self.flaw == Some(Flaw::PanicsOnForeignTask) && !self.proposed.contains(task) {
                panic!("unknown task");
            }
            self.rewards.push(outcome.episode_return);
            if self.flaw == Some(Flaw::PanicsOnEqualRewards)
                && self.rewards.len() > 20
                && self.rewards.iter().all(|r| *r == self.rewards[0])
            {
                panic!("zero variance");
            }
        }

        fn save(&self) -> Result<serde_json::Value> {
            crate::teacher::save_state(&(&self.rng, &self.rewards, &self.proposed))
        }

        fn load(&mut self, state: serde_json::Value) -> Result<()> {
            if self.flaw == Some(Flaw::LoadDropsState) {
                return Ok(());
            }
            (self.rng, self.rewards, self.proposed) = crate::teacher::load_state(state)?;
            Ok(())
        }
    }

    #[test]
    fn a_correct_teacher_passes_every_check() {
        check_teacher(&UniformGoalConfig::default(), &TeacherCheck::goal(60)).unwrap();
        check_teacher(&FlawedConfig { flaw: None }, &TeacherCheck::goal(60)).unwrap();
    }

    /// Each flaw is caught, by the check that names it.
    #[test]
    fn each_broken_property_is_reported_by_name() {
        let cases = [
            (Flaw::OutOfBox, "outside the task box"),
            (Flaw::IgnoresSeed, "not deterministic"),
            (Flaw::LoadDropsState, "not exact"),
            (Flaw::PanicsOnEqualRewards, "all-zero outcomes: panicked"),
            (Flaw::PanicsOnForeignTask, "never proposed: panicked"),
            (Flaw::PanicsIn1d, "(testkit/synthetic-1d): panicked"),
            (Flaw::WrongTarget, "does not set its Goal"),
        ];
        for (flaw, expected) in cases {
            let err = check_teacher(&FlawedConfig { flaw: Some(flaw) }, &TeacherCheck::goal(60))
                .expect_err("a flawed teacher must fail")
                .to_string();
            assert!(err.contains(expected), "{flaw:?}: {err}");
        }
    }

    #[test]
    fn a_seed_insensitive_teacher_needs_the_flag() {
        #[derive(Clone, Debug, Serialize, Deserialize)]
        struct Centre;
        struct CentreTeacher(Vec<f32>);
        #[typetag::serde(name = "testkit/centre-teacher")]
        impl TeacherConfig for Centre {
            fn build(&self, init: &TeacherInit) -> Result<Box<dyn Teacher>> {
                let g = init.env.goal.as_ref().expect("goal box");
                Ok(Box::new(CentreTeacher(g.centre_and_half_width().0)))
            }
        }
        impl Teacher for CentreTeacher {
            fn propose(&mut self) -> TaskSpec {
                TaskSpec::with_goal(self.0.clone())
            }
            fn observe(&mut self, _: &TaskSpec, _: &EpisodeOutcome) {}
            fn save(&self) -> Result<serde_json::Value> {
                Ok(serde_json::Value::Null)
            }
            fn load(&mut self, _: serde_json::Value) -> Result<()> {
                Ok(())
            }
        }
        let err = check_teacher(&Centre, &TeacherCheck::goal(20)).unwrap_err();
        assert!(err.to_string().contains("same proposals"), "{err}");
        check_teacher(&Centre, &TeacherCheck::goal(20).seed_insensitive()).unwrap();
    }

    #[test]
    fn op_sequences_catch_a_forgetful_checkpoint_and_out_of_box_proposals() {
        let env = synthetic_env();
        let ops = [
            TeacherOp::Propose,
            TeacherOp::Observe {
                episode_return: 1.0,
                success: true,
            },
            TeacherOp::RejectLast,
            TeacherOp::ObserveForeign {
                u: vec![0.2],
                episode_return: 0.0,
            },
            TeacherOp::SaveLoad { seed: 3 },
            TeacherOp::Propose,
        ];
        check_teacher_ops(
            &UniformGoalConfig::default(),
            &env,
            TaskTarget::Goal,
            1,
            &ops,
        )
        .unwrap();
        let out = FlawedConfig {
            flaw: Some(Flaw::OutOfBox),
        };
        let err = check_teacher_ops(&out, &env, TaskTarget::Goal, 1, &ops).unwrap_err();
        assert!(err.to_string().contains("op 5"), "{err}");
        let forgetful = FlawedConfig {
            flaw: Some(Flaw::LoadDropsState),
        };
        let err = check_teacher_ops(&forgetful, &env, TaskTarget::Goal, 1, &ops).unwrap_err();
        assert!(err.to_string().contains("op 4"), "{err}");
    }
}
