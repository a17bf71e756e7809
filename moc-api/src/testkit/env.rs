//! [`check_env`]: the contract every moc environment must meet, checked on its config alone
//! (no host, no agent). Every built-in env passes it in CI (`tests/plugins.rs`); a plugin
//! author calls it in a unit test: `moc_api::testkit::check_env(&MyEnvConfig::default())?`.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::env::{EnvConfig, EnvSpec, Environment, Step, TaskSpec};
use crate::error::{MocError, Result};

/// Episodes per twin run of the determinism and episode-end checks.
const EPISODES: u64 = 2;

/// Checks `config`'s environment against the contract of [`Environment`]; the error names the
/// env and the broken rule. The rules:
///
/// - **spec**: a non-empty observation; a non-empty, bounded action box; goal and initial-state
///   boxes (where present) non-empty and bounded; a positive episode length and task resample
///   period; every build declares the same spec.
/// - **tasks**: `sample_task` is a function of its RNG, sets exactly the settable parts, inside
///   their boxes, and the env accepts what it samples (so does `evaluation_task`; declared
///   `feasible_goals` lie inside the goal box); a reset refuses a part outside its box
///   (error naming `task.goal` / `task.initial_state`) and a part the env cannot set; a set
///   goal is the step's `desired_goal`; different initial states give different first
///   observations.
/// - **steps**: observations of the declared size, finite; finite rewards; fractional success
///   in `[0, 1]`; an achieved goal of the goal box's size; every episode ends by
///   `episode_length` steps; a reset after the end starts a new one.
/// - **determinism**: same seed, same task, same actions (some outside the action box, which
///   the env clips) give bit-identical steps, also with the default task.
/// - **bad actions**: a wrong-length or NaN action is an error and leaves the state unchanged.
pub fn check_env(config: &dyn EnvConfig) -> Result<()> {
    let mut env = config.build()?;
    let spec = env.spec().clone();
    let fail = |rule: &str, detail: String| {
        Err(MocError::invalid(format!(
            "check_env `{}`: {rule}: {detail}",
            spec.name
        )))
    };
    check_spec(&spec).or_else(|d| fail("spec", d))?;
    let twin_spec = config.build()?.spec().clone();
    if twin_spec != spec {
        return fail(
            "spec",
            "two builds of one config declare different specs".into(),
        );
    }
    check_tasks(env.as_mut(), config).or_else(|d| fail("tasks", d))?;
    for episode in 0..EPISODES {
        twin_episode(config, episode).or_else(|d| fail("steps", d))?;
    }
    bad_actions(config).or_else(|d| fail("bad actions", d))?;
    Ok(())
}

fn check_spec(spec: &EnvSpec) -> std::result::Result<(), String> {
    if spec.observation.dim() == 0 {
        return Err("the observation space has dimension 0".into());
    }
    if spec.action.dim() == 0 || !spec.action.is_bounded() {
        return Err(format!(
            "the action box must be non-empty and bounded, got low {:?} high {:?}",
            spec.action.low, spec.action.high
        ));
    }
    for (part, space) in [("goal", &spec.goal), ("initial_state", &spec.initial_state)] {
        if let Some(s) = space
            && (s.dim() == 0 || !s.is_bounded())
        {
            return Err(format!(
                "the {part} box must be non-empty and bounded, got low {:?} high {:?}",
                s.low, s.high
            ));
        }
    }
    if spec.episode_length == 0 || spec.task_resample_every == 0 {
        return Err(format!(
            "episode_length {} and task_resample_every {} must be positive",
            spec.episode_length, spec.task_resample_every
        ));
    }
    Ok(())
}

fn check_tasks(
    env: &mut dyn Environment,
    config: &dyn EnvConfig,
) -> std::result::Result<(), String> {
    let spec = env.spec().clone();
    let e = |m: MocError| m.to_string();
    let a = env.sample_task(&mut ChaCha8Rng::seed_from_u64(11));
    let b = config
        .build()
        .map_err(e)?
        .sample_task(&mut ChaCha8Rng::seed_from_u64(11));
    if a != b {
        return Err(format!(
            "sample_task differs for one RNG seed: {a:?} vs {b:?}"
        ));
    }
    for seed in 0..16 {
        // Even seeds check the training distribution, odd ones the evaluation's.
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (task, what) = if seed % 2 == 0 {
            (env.sample_task(&mut rng), "sample_task")
        } else {
            (env.evaluation_task(&mut rng), "evaluation_task")
        };
        if task.goal.is_some() != spec.goal.is_some()
            || task.initial_state.is_some() != spec.initial_state.is_some()
        {
            return Err(format!(
                "{what} must set exactly the settable parts, got {task:?}"
            ));
        }
        task.validate(&spec)
            .map_err(|m| format!("{what} gave a task outside the spec: {m}"))?;
        env.reset(seed, &task)
            .map_err(|m| format!("reset refused a task of {what} ({task:?}): {m}"))?;
    }
    if let Some(feasible) = env.feasible_goals() {
        let goal = spec
            .goal
            .as_ref()
            .ok_or("feasible_goals without a goal box")?;
        let inside = feasible.dim() == goal.dim()
            && goal.contains(&feasible.low)
            && goal.contains(&feasible.high);
        if !inside {
            return Err(format!(
                "feasible_goals {feasible:?} does not lie inside the goal box {goal:?}"
            ));
        }
    }

    check_set_parts(env, &spec)
}

/// The parts a task sets: out-of-box parts and parts the env cannot set are refused with an
/// error naming the field, a set goal is the one pursued, a set start changes the start.
fn check_set_parts(env: &mut dyn Environment, spec: &EnvSpec) -> std::result::Result<(), String> {
    let e = |m: MocError| m.to_string();
    // Out-of-box parts and parts the env cannot set.
    for (part, space) in [("goal", &spec.goal), ("initial_state", &spec.initial_state)] {
        let field = format!("task.{part}");
        let value = match space {
            Some(s) => s.high.iter().map(|h| h + 1.0).collect(),
            None => vec![0.0],
        };
        let task = if part == "goal" {
            TaskSpec::with_goal(value)
        } else {
            TaskSpec::with_initial_state(value)
        };
        match env.reset(0, &task) {
            Ok(_) => return Err(format!("reset accepted {task:?}")),
            Err(m) if !m.to_string().contains(&field) => {
                return Err(format!(
                    "refusing {task:?} the error must name `{field}`: {m}"
                ));
            }
            Err(_) => {}
        }
    }

    // A set goal is the goal the episode pursues.
    if let Some(g) = &spec.goal {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut task = env.sample_task(&mut rng);
        task.goal = Some(g.sample(&mut rng));
        let wanted = task.goal.clone();
        env.reset(3, &task).map_err(e)?;
        let s = env.step(&centre(spec)).map_err(e)?;
        if Some(&s.info.desired_goal) != wanted.as_ref() {
            return Err(format!(
                "reset with goal {wanted:?} gave desired_goal {:?}",
                s.info.desired_goal
            ));
        }
    }
    // A set initial state changes where the episode starts.
    if spec.initial_state.is_some() {
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let first = env.sample_task(&mut rng);
        let second = (0..16)
            .map(|_| env.sample_task(&mut rng))
            .find(|t| t.initial_state != first.initial_state);
        if let Some(second) = second {
            let o1 = env.reset(4, &first).map_err(e)?;
            let o2 = env.reset(4, &second).map_err(e)?;
            if o1 == o2 {
                return Err(format!(
                    "initial states {:?} and {:?} gave the same first observation",
                    first.initial_state, second.initial_state
                ));
            }
        }
    }
    Ok(())
}

fn centre(spec: &EnvSpec) -> Vec<f32> {
    spec.action.centre_and_half_width().0
}

/// Actions from a seeded RNG over 1.5 times the action box (the env clips).
fn action(spec: &EnvSpec, rng: &mut ChaCha8Rng) -> Vec<f32> {
    let (c, h) = spec.action.centre_and_half_width();
    c.iter()
        .zip(&h)
        .map(|(c, h)| c + 1.5 * h * rng.random_range(-1.0f32..=1.0))
        .collect()
}

fn check_step(spec: &EnvSpec, s: &Step) -> std::result::Result<(), String> {
    if s.obs.len() != spec.observation.dim() {
        return Err(format!(
            "an observation has {} values, the spec declares {}",
            s.obs.len(),
            spec.observation.dim()
        ));
    }
    if let Some(i) = s.obs.iter().position(|v| !v.is_finite()) {
        return Err(format!("observation[{i}] is {}", s.obs[i]));
    }
    if !s.reward.is_finite() {
        return Err(format!("the reward is {}", s.reward));
    }
    let f = s.info.fractional_success;
    if !(0.0..=1.0).contains(&f) {
        return Err(format!("fractional_success is {f} (must be in [0, 1])"));
    }
    if let Some(g) = &spec.goal
        && s.info.achieved_goal.len() != g.dim()
    {
        return Err(format!(
            "achieved_goal has {} values, the goal box {}",
            s.info.achieved_goal.len(),
            g.dim()
        ));
    }
    Ok(())
}

/// Runs one episode on two builds with the same seed, task and actions; every step must be
/// bit-identical, valid, and the episode must end by `episode_length` steps. Episode 0 uses the
/// default task, the others a sampled one.
fn twin_episode(config: &dyn EnvConfig, episode: u64) -> std::result::Result<(), String> {
    let e = |m: MocError| m.to_string();
    let (mut a, mut b) = (config.build().map_err(e)?, config.build().map_err(e)?);
    let spec = a.spec().clone();
    let task = if episode == 0 {
        TaskSpec::default()
    } else {
        a.sample_task(&mut ChaCha8Rng::seed_from_u64(100 + episode))
    };
    let (oa, ob) = (
        a.reset(episode, &task).map_err(e)?,
        b.reset(episode, &task).map_err(e)?,
    );
    if oa.len() != spec.observation.dim() || oa.iter().any(|v| !v.is_finite()) {
        return Err(format!("reset gave the observation {oa:?}"));
    }
    if bits(&oa) != bits(&ob) {
        return Err(format!(
            "two resets with seed {episode} and {task:?} differ"
        ));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(episode);
    for t in 1..=spec.episode_length {
        let act = action(&spec, &mut rng);
        let (sa, sb) = (a.step(&act).map_err(e)?, b.step(&act).map_err(e)?);
        check_step(&spec, &sa).map_err(|m| format!("step {t}: {m}"))?;
        if !same_step(&sa, &sb) {
            return Err(format!(
                "step {t} of episode {episode} differs between two copies with one seed, task and actions"
            ));
        }
        let _ = a.snapshot();
        if sa.done() {
            // A new episode starts after the end.
            let again = a.reset(episode + 1, &task).map_err(e)?;
            if again.len() != spec.observation.dim() {
                return Err("reset after the end of an episode failed".into());
            }
            return Ok(());
        }
    }
    Err(format!(
        "episode {episode} did not end after episode_length = {} steps",
        spec.episode_length
    ))
}

fn bad_actions(config: &dyn EnvConfig) -> std::result::Result<(), String> {
    let e = |m: MocError| m.to_string();
    let (mut a, mut b) = (config.build().map_err(e)?, config.build().map_err(e)?);
    let spec = a.spec().clone();
    let task = a.sample_task(&mut ChaCha8Rng::seed_from_u64(9));
    a.reset(9, &task).map_err(e)?;
    b.reset(9, &task).map_err(e)?;
    let mut short = centre(&spec);
    short.pop();
    let mut long = centre(&spec);
    long.push(0.0);
    let mut nan = centre(&spec);
    nan[0] = f32::NAN;
    let mut inf = centre(&spec);
    inf[0] = f32::INFINITY;
    for (what, bad) in [
        ("short", short),
        ("long", long),
        ("NaN", nan),
        ("infinite", inf),
    ] {
        if a.step(&bad).is_ok() {
            return Err(format!("a {what} action {bad:?} was accepted"));
        }
    }
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let act = action(&spec, &mut rng);
    let (sa, sb) = (a.step(&act).map_err(e)?, b.step(&act).map_err(e)?);
    if !same_step(&sa, &sb) {
        return Err("a refused action changed the env's state".into());
    }
    Ok(())
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

fn same_step(a: &Step, b: &Step) -> bool {
    bits(&a.obs) == bits(&b.obs)
        && a.reward.to_bits() == b.reward.to_bits()
        && a.terminated == b.terminated
        && a.truncated == b.truncated
        && a.info.success == b.info.success
        && a.info.fractional_success.to_bits() == b.info.fractional_success.to_bits()
        && bits(&a.info.achieved_goal) == bits(&b.info.achieved_goal)
        && bits(&a.info.desired_goal) == bits(&b.info.desired_goal)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::BoxSpace;
    use crate::testkit::{FakeEnv, FakeEnvConfig};
    use rand::RngCore;
    use serde::{Deserialize, Serialize};

    #[test]
    fn the_fake_env_passes() {
        check_env(&FakeEnvConfig::default()).unwrap();
    }

    /// The fake env with one contract broken at a time: each must be caught, by its rule.
    #[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq)]
    enum Break {
        NeverEnds,
        IgnoresGoal,
        NanObservation,
        AcceptsShortAction,
        RandomSample,
        FractionalAboveOne,
        AcceptsOutOfBoxGoal,
        UnseededStep,
    }

    #[derive(Debug, Serialize, Deserialize)]
    struct Broken(Break);

    #[typetag::serde(name = "testkit-check-env/broken")]
    impl EnvConfig for Broken {
        fn build(&self) -> Result<Box<dyn Environment>> {
            Ok(Box::new(BrokenEnv {
                inner: FakeEnv::new(FakeEnvConfig::default())?,
                fault: self.0,
                spec: FakeEnv::new(FakeEnvConfig::default())?.spec().clone(),
            }))
        }
    }

    struct BrokenEnv {
        inner: FakeEnv,
        fault: Break,
        spec: EnvSpec,
    }

    impl Environment for BrokenEnv {
        fn spec(&self) -> &EnvSpec {
            &self.spec
        }
        fn reset(&mut self, seed: u64, task: &TaskSpec) -> Result<Vec<f32>> {
            if self.fault == Break::AcceptsOutOfBoxGoal && task.goal.is_some() {
                let mut t = task.clone();
                t.goal = t.goal.map(|g| BoxSpace::uniform(2, -1.0, 1.0).clip(&g));
                return self.inner.reset(seed, &t);
            }
            let mut t = task.clone();
            if self.fault == Break::IgnoresGoal && task.validate(&self.spec).is_ok() {
                t.goal = Some(vec![0.0, 0.0]);
            }
            self.inner.reset(seed, &t)
        }
        fn step(&mut self, action: &[f32]) -> Result<Step> {
            if self.fault == Break::AcceptsShortAction && action.len() == 1 {
                return self.inner.step(&[action[0], 0.0]);
            }
            let mut s = self.inner.step(action)?;
            match self.fault {
                Break::NeverEnds => {
                    s.truncated = false;
                    s.terminated = false;
                }
                Break::NanObservation => s.obs[0] = f32::NAN,
                Break::FractionalAboveOne => s.info.fractional_success = 1.5,
                Break::UnseededStep => s.reward += rand::random::<f32>(),
                _ => {}
            }
            Ok(s)
        }
        fn sample_task(&self, rng: &mut dyn RngCore) -> TaskSpec {
            if self.fault == Break::RandomSample {
                let fresh = rand::random::<u64>();
                return self
                    .inner
                    .sample_task(&mut ChaCha8Rng::seed_from_u64(fresh));
            }
            self.inner.sample_task(rng)
        }
        fn snapshot(&self) -> crate::env::StateSnapshot {
            self.inner.snapshot()
        }
    }

    #[test]
    fn each_broken_rule_is_caught_and_named() {
        for (fault, rule) in [
            (Break::NeverEnds, "did not end"),
            (Break::IgnoresGoal, "desired_goal"),
            (Break::NanObservation, "observation[0] is NaN"),
            (Break::AcceptsShortAction, "short action"),
            (Break::RandomSample, "sample_task differs"),
            (Break::FractionalAboveOne, "fractional_success is 1.5"),
            (Break::AcceptsOutOfBoxGoal, "reset accepted"),
            (Break::UnseededStep, "differs between two copies"),
        ] {
            let err = check_env(&Broken(fault)).expect_err(&format!("{fault:?} caught"));
            let err = err.to_string();
            assert!(
                err.contains(rule) && err.starts_with("check_env `testkit/fake-env`"),
                "{fault:?}: {err}"
            );
        }
    }
}
