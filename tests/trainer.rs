//! Integration tests of the training loop (`moc_host::train`): checkpoints never change a run,
//! a resumed run is the uninterrupted one, non-finite numbers are errors naming where, the
//! per-step observer hook sees every step.

use moc_api::testkit::{FakeAgent, FakeAgentConfig, FakeEnv, FakeEnvConfig};
use moc_api::{
    ActOutput, Agent, AgentConfig, AgentInit, Critic, EnvConfig, EnvSpec, Environment, EpisodePlan,
    LearnStats, Result as MocResult, Rollout, StateSnapshot, Step, TaskSpec,
};
use moc_host::train::{Checkpoint, EvalRow, RunSpec, TrainObserver, TrainResult, train};
use serde::{Deserialize, Serialize};
use serde_json::json;

fn setup() {
    moc_host::link_builtin_plugins();
}

fn ppo_spec(budget: u64, checkpoint_every: u64) -> RunSpec {
    setup();
    RunSpec {
        env: json!({ "type": "testkit/fake-env" }),
        agent: json!({ "type": "ppo", "n_steps": 128, "batch_size": 64, "n_epochs": 2,
                       "gamma": 0.99, "learning_rate": 1e-3 }),
        curriculum: None,
        teacher: None,
        budget,
        seed: 3,
        n_envs: 2,
        env_threads: 1,
        eval_every: 512,
        eval_episodes: 3,
        checkpoint_every,
        run_id: String::new(),
    }
}

/// Everything a run reports, through JSON for checkpoints as a runner stores them.
#[derive(Default)]
struct Record {
    evals: Vec<EvalRow>,
    updates: Vec<(u64, u64)>,           // (env steps, loss bits)
    episodes: Vec<(usize, u32, usize)>, // (copy, return bits, length)
    checkpoints: Vec<Checkpoint>,
    steps: u64,
}

impl TrainObserver for Record {
    fn on_eval(&mut self, row: &EvalRow) {
        self.evals.push(row.clone());
    }
    fn on_update(&mut self, env_steps: u64, stats: &LearnStats) {
        let loss = stats.get("loss").or(stats.get("updates")).expect("a loss");
        self.updates.push((env_steps, loss.to_bits()));
    }
    fn on_episode(
        &mut self,
        e: usize,
        _: &EpisodePlan,
        outcome: &moc_api::EpisodeOutcome,
        _: &StateSnapshot,
    ) {
        self.episodes
            .push((e, outcome.episode_return.to_bits(), outcome.length));
    }
    fn on_step(&mut self, _: u64, _: usize, _: &dyn Environment, _: &EpisodePlan, _: &Step) {
        self.steps += 1;
    }
    fn on_checkpoint(&mut self, checkpoint: &Checkpoint) -> TrainResult<()> {
        let s = serde_json::to_string(checkpoint)?;
        self.checkpoints.push(serde_json::from_str(&s)?);
        Ok(())
    }
    fn show_progress(&self) -> bool {
        false
    }
}

fn same_rows(a: &[EvalRow], b: &[EvalRow]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.same_outcome(y))
}

/// Equal in everything but wall-clock times.
fn same_checkpoint(a: &Checkpoint, b: &Checkpoint) -> bool {
    let timeless = |c: &Checkpoint| Checkpoint {
        wall_seconds: 0.0,
        eval_rows: vec![],
        ..c.clone()
    };
    timeless(a) == timeless(b) && same_rows(&a.eval_rows, &b.eval_rows)
}

#[test]
fn checkpoints_never_change_training_and_a_resume_is_the_uninterrupted_run() {
    // 256 env steps per update; checkpoints every 384 steps cut through running episodes of
    // 20 steps and through updates. The old trainer truncated every running episode at each
    // boundary, so the PPO runs differed from the first boundary on.
    let mut plain = Record::default();
    let a = train(&ppo_spec(2560, 0), None, &mut plain).unwrap();
    let mut with = Record::default();
    let b = train(&ppo_spec(2560, 384), None, &mut with).unwrap();
    assert!(same_rows(&a.eval_rows, &b.eval_rows), "{a:?}\n{b:?}");
    assert_eq!(plain.updates, with.updates);
    assert_eq!(plain.episodes, with.episodes);
    assert_eq!(a.episodes, b.episodes);
    assert!(plain.checkpoints.is_empty());
    assert_eq!(
        with.checkpoints.len(),
        6,
        "boundaries at 384, 768, ..., 2304"
    );
    // Mid-episode: the checkpoints hold running episodes with their actions.
    assert!(
        with.checkpoints[0]
            .running
            .iter()
            .any(|r| !r.actions.is_empty())
    );
    // Resumed from any checkpoint: the rest of the uninterrupted run, exactly.
    for (i, ck) in with.checkpoints.iter().enumerate() {
        let mut resumed = Record::default();
        let c = train(&ppo_spec(2560, 384), Some(ck.clone()), &mut resumed).unwrap();
        assert!(same_rows(&a.eval_rows, &c.eval_rows), "checkpoint {i}");
        assert_eq!(c.episodes, a.episodes, "checkpoint {i}");
        let tail = &plain.updates[plain.updates.len() - resumed.updates.len()..];
        assert_eq!(tail, &resumed.updates[..], "checkpoint {i}");
        let tail = &plain.episodes[plain.episodes.len() - resumed.episodes.len()..];
        assert_eq!(tail, &resumed.episodes[..], "checkpoint {i}");
        assert_eq!(
            a.mean_reward_last20.to_bits(),
            c.mean_reward_last20.to_bits()
        );
        for (x, y) in with.checkpoints[i + 1..].iter().zip(&resumed.checkpoints) {
            assert!(
                same_checkpoint(x, y),
                "later checkpoints equal (checkpoint {i})"
            );
        }
    }
    // The per-step hook saw every step of every copy.
    assert_eq!(plain.steps, a.env_steps);
}

#[test]
fn a_teacher_run_resumes_exactly_too() {
    let spec = RunSpec {
        teacher: Some(json!({ "type": "alp-gmm", "fit_rate": 10 })),
        ..ppo_spec(2048, 640)
    };
    let mut full = Record::default();
    let a = train(&spec, None, &mut full).unwrap();
    assert_eq!(full.checkpoints.len(), 3);
    let mut resumed = Record::default();
    let b = train(&spec, Some(full.checkpoints[1].clone()), &mut resumed).unwrap();
    assert!(same_rows(&a.eval_rows, &b.eval_rows));
    let tail = &full.episodes[full.episodes.len() - resumed.episodes.len()..];
    assert_eq!(tail, &resumed.episodes[..]);
    assert!(same_checkpoint(
        &full.checkpoints[2],
        &resumed.checkpoints[0]
    ));
}

// ---- Test plugins that misbehave on purpose -----------------------------------------------

/// The fake agent, with a NaN in `action[1]` of env copy 1 from its `nan_at`-th `act` call.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(default)]
struct NanAgentConfig {
    nan_at: usize,
}

#[typetag::serde(name = "test/nan-agent")]
impl AgentConfig for NanAgentConfig {
    fn build(&self, init: &AgentInit) -> MocResult<Box<dyn Agent>> {
        Ok(Box::new(NanAgent {
            inner: FakeAgent::new(FakeAgentConfig::default(), init.clone()),
            nan_at: self.nan_at,
            calls: 0,
        }))
    }
    fn set(&mut self, _: &str, _: &str) -> MocResult<()> {
        Ok(())
    }
}

moc_api::register_plugin!(Agent, "test/nan-agent", NanAgentConfig, "NaN actions");

struct NanAgent {
    inner: FakeAgent,
    nan_at: usize,
    calls: usize,
}

impl Agent for NanAgent {
    fn act(&mut self, obs: &[f32], context: &[f32], deterministic: bool) -> ActOutput {
        self.calls += 1;
        let mut out = self.inner.act(obs, context, deterministic);
        if self.calls >= self.nan_at && out.actions.len() >= 4 {
            out.actions[3] = f32::NAN;
        }
        out
    }
    fn values(&mut self, obs: &[f32], context: &[f32]) -> Vec<f32> {
        self.inner.values(obs, context)
    }
    fn rollout_steps(&self) -> usize {
        self.inner.rollout_steps()
    }
    fn learn(&mut self, rollout: &Rollout) -> MocResult<LearnStats> {
        self.inner.learn(rollout)
    }
    fn critic(&self) -> Option<&dyn Critic> {
        self.inner.critic()
    }
    fn save(&self) -> MocResult<Vec<u8>> {
        self.inner.save()
    }
    fn load(&mut self, bytes: &[u8]) -> MocResult<()> {
        self.inner.load(bytes)
    }
}

/// The fake env, broken on purpose: from its `at`-th step an observation or reward is NaN
/// (`what`), or (`what = "drift"`) every reset starts a little elsewhere than the last
/// (not deterministic: a resume must notice).
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(default)]
struct BrokenEnvConfig {
    what: String,
    at: u64,
}

#[typetag::serde(name = "test/broken-env")]
impl EnvConfig for BrokenEnvConfig {
    fn build(&self) -> MocResult<Box<dyn Environment>> {
        let mut inner = FakeEnv::new(FakeEnvConfig::default())?;
        let mut spec = inner.spec().clone();
        spec.name = "test/broken-env".into();
        let _ = inner.reset(0, &TaskSpec::default())?;
        Ok(Box::new(BrokenEnv {
            inner,
            spec,
            config: self.clone(),
            steps: 0,
            resets: 0,
        }))
    }
}

moc_api::register_plugin!(Env, "test/broken-env", BrokenEnvConfig, "breaks on purpose");

struct BrokenEnv {
    inner: FakeEnv,
    spec: EnvSpec,
    config: BrokenEnvConfig,
    steps: u64,
    resets: u64,
}

impl Environment for BrokenEnv {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }
    fn reset(&mut self, seed: u64, task: &TaskSpec) -> MocResult<Vec<f32>> {
        self.resets += 1;
        let mut task = task.clone();
        if self.config.what == "drift"
            && let Some(start) = &mut task.initial_state
        {
            start[0] = (start[0] + 1e-3 * self.resets as f32).clamp(-1.0, 1.0);
        }
        self.inner.reset(seed, &task)
    }
    fn step(&mut self, action: &[f32]) -> MocResult<Step> {
        self.steps += 1;
        let mut st = self.inner.step(action)?;
        if self.steps >= self.config.at {
            match self.config.what.as_str() {
                "obs" => st.obs[2] = f32::INFINITY,
                "reward" => st.reward = f32::NAN,
                _ => {}
            }
        }
        Ok(st)
    }
    fn sample_task(&self, rng: &mut dyn moc_api::rand::RngCore) -> TaskSpec {
        self.inner.sample_task(rng)
    }
    fn snapshot(&self) -> StateSnapshot {
        self.inner.snapshot()
    }
}

fn fake_spec(env: serde_json::Value, agent: serde_json::Value) -> RunSpec {
    setup();
    RunSpec {
        env,
        agent,
        curriculum: None,
        teacher: None,
        budget: 640,
        seed: 0,
        n_envs: 2,
        env_threads: 1,
        eval_every: 0,
        eval_episodes: 2,
        checkpoint_every: 0,
        run_id: String::new(),
    }
}

#[test]
fn non_finite_actions_observations_and_rewards_are_errors_naming_where() {
    let fake_env = json!({ "type": "testkit/fake-env" });
    let fake_agent = json!({ "type": "testkit/fake-agent" });
    let cases = [
        (
            fake_spec(
                fake_env.clone(),
                json!({ "type": "test/nan-agent", "nan_at": 5 }),
            ),
            vec![
                "agent `test/nan-agent`",
                "action[1] = NaN",
                "env copy 1",
                "env `testkit/fake-env`",
                "env step 8",
            ],
        ),
        (
            fake_spec(
                json!({ "type": "test/broken-env", "what": "obs", "at": 7 }),
                fake_agent.clone(),
            ),
            vec![
                "env `test/broken-env`",
                "observation[2] = inf",
                "after a step",
                "env copy 0",
                "env step 12",
            ],
        ),
        (
            fake_spec(
                json!({ "type": "test/broken-env", "what": "reward", "at": 3 }),
                fake_agent,
            ),
            vec!["env `test/broken-env`", "reward NaN", "env step 4"],
        ),
    ];
    for (spec, needles) in cases {
        let err = format!(
            "{:#}",
            train(&spec, None, &mut Record::default()).unwrap_err()
        );
        for n in needles {
            assert!(err.contains(n), "`{n}` missing in: {err}");
        }
    }
}

#[test]
fn a_resume_refuses_an_env_that_is_not_deterministic() {
    let mut spec = fake_spec(
        json!({ "type": "test/broken-env", "what": "drift" }),
        json!({ "type": "testkit/fake-agent" }),
    );
    spec.checkpoint_every = 100;
    let mut rec = Record::default();
    train(&spec, None, &mut rec).unwrap();
    let ck = rec.checkpoints[0].clone();
    let err = format!(
        "{:#}",
        train(&spec, Some(ck), &mut Record::default()).unwrap_err()
    );
    assert!(err.contains("not deterministic"), "{err}");
    // The deterministic fake env resumes from the same kind of checkpoint.
    spec.env = json!({ "type": "testkit/fake-env" });
    let mut rec = Record::default();
    train(&spec, None, &mut rec).unwrap();
    train(
        &spec,
        Some(rec.checkpoints[0].clone()),
        &mut Record::default(),
    )
    .unwrap();
}

/// The tasks of every finished episode, per env copy.
#[derive(Default)]
struct Tasks {
    per_copy: Vec<Vec<TaskSpec>>,
    checkpoints: Vec<Checkpoint>,
}

impl TrainObserver for Tasks {
    fn on_episode(
        &mut self,
        e: usize,
        plan: &EpisodePlan,
        _: &moc_api::EpisodeOutcome,
        _: &StateSnapshot,
    ) {
        if self.per_copy.len() <= e {
            self.per_copy.resize(e + 1, vec![]);
        }
        self.per_copy[e].push(plan.task.clone());
    }
    fn on_checkpoint(&mut self, checkpoint: &Checkpoint) -> TrainResult<()> {
        let s = serde_json::to_string(checkpoint)?;
        self.checkpoints.push(serde_json::from_str(&s)?);
        Ok(())
    }
    fn show_progress(&self) -> bool {
        false
    }
}

#[test]
fn the_target_task_is_held_for_the_envs_resample_period_also_across_a_resume() {
    // CausalWorld keeps its goal across resets (the paper resampled every 2 episodes): the
    // env declares the period and the trainer holds each copy's target task that long.
    let spec = RunSpec {
        env: json!({ "type": "testkit/fake-env", "episode_length": 10, "task_resample_every": 3 }),
        budget: 1200,
        checkpoint_every: 400,
        ..fake_spec(json!(null), json!({ "type": "testkit/fake-agent" }))
    };
    let mut full = Tasks::default();
    train(&spec, None, &mut full).unwrap();
    for tasks in &full.per_copy {
        assert!(tasks.len() >= 9, "{} episodes", tasks.len());
        for (k, group) in tasks.chunks(3).enumerate() {
            assert!(
                group.iter().all(|t| *t == group[0]),
                "group {k} shares a task"
            );
        }
        assert!(
            tasks
                .chunks(3)
                .collect::<Vec<_>>()
                .windows(2)
                .all(|w| w[0][0] != w[1][0]),
            "a new task after every 3 episodes"
        );
    }
    // Resumed mid-period: the remaining episodes get exactly the uninterrupted run's tasks.
    let ck = full.checkpoints[0].clone();
    assert!(
        ck.targets.iter().flatten().any(|t| t.episodes % 3 != 0),
        "mid-period"
    );
    let mut resumed = Tasks::default();
    train(&spec, Some(ck), &mut resumed).unwrap();
    for (e, tail) in resumed.per_copy.iter().enumerate() {
        let all = &full.per_copy[e];
        assert_eq!(&all[all.len() - tail.len()..], &tail[..], "copy {e}");
    }
}

/// The rows and the per-episode records of every evaluation.
#[derive(Default)]
struct EvalRecord {
    rows: Vec<EvalRow>,
    episodes: Vec<Vec<moc_host::train::EvalEpisode>>,
}

impl TrainObserver for EvalRecord {
    fn on_eval_episodes(&mut self, episodes: &[moc_host::train::EvalEpisode]) {
        self.episodes.push(episodes.to_vec());
    }
    fn on_eval(&mut self, row: &EvalRow) {
        self.rows.push(row.clone());
    }
    fn show_progress(&self) -> bool {
        false
    }
}

#[test]
fn every_evaluation_reports_its_episodes_and_they_add_up_to_its_row() {
    setup();
    // A wide terminal radius, so some evaluated goals are solved from the start and some not.
    let spec = RunSpec {
        env: json!({ "type": "point-nd", "dim": 2, "episode_length": 20, "terminal_eps": 2.5 }),
        agent: json!({ "type": "ppo", "n_steps": 128, "batch_size": 64, "n_epochs": 1 }),
        budget: 1024,
        eval_every: 512,
        eval_episodes: 8,
        ..ppo_spec(0, 0)
    };
    let mut rec = EvalRecord::default();
    train(&spec, None, &mut rec).unwrap();
    assert_eq!(
        rec.rows.len(),
        3,
        "evaluations at 0, 512 and 1024 env steps"
    );
    assert_eq!(rec.episodes.len(), rec.rows.len());
    let (mut solved, mut failed) = (0, 0);
    for (row, eps) in rec.rows.iter().zip(&rec.episodes) {
        assert_eq!(eps.len(), 8);
        let n = eps.len() as f64;
        let successes = eps.iter().filter(|e| e.success).count();
        let returns: f64 = eps.iter().map(|e| e.episode_return).sum();
        let fractional: f64 = eps.iter().map(|e| e.fractional_success as f64).sum();
        assert_eq!((successes as f64 / n).to_bits(), row.success_rate.to_bits());
        assert_eq!((returns / n).to_bits(), row.mean_episode_reward.to_bits());
        assert_eq!((fractional / n).to_bits(), row.fractional_success.to_bits());
        for (k, e) in eps.iter().enumerate() {
            assert_eq!((e.episode, e.env_steps), (k, row.env_steps));
            // Evaluation goals come from the feasible box [-1, 1] x [-5, 5], training goals
            // from [-5, 5]^2.
            let g = e.goal.as_ref().expect("point-nd evaluates goals");
            assert!(g[0].abs() <= 1.0 && g[1].abs() <= 5.0, "{g:?}");
        }
        solved += successes;
        failed += eps.len() - successes;
    }
    assert!(solved > 0 && failed > 0, "{solved} solved, {failed} failed");
    // The same seed evaluates the same goals in the same order.
    let mut again = EvalRecord::default();
    train(&spec, None, &mut again).unwrap();
    assert_eq!(again.episodes, rec.episodes);
}
