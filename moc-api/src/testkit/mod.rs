//! Test kit for testing plugins in isolation, without the host or the simulator.
//!
//! - Fakes: a deterministic [`FakeEnv`] with settable start and goal, a [`FakeAgent`] with a
//!   differentiable [`LinearCritic`], and a [`RecordingTeacher`]. They are registered as
//!   `testkit/fake-env` and `testkit/fake-agent` (usable in manifests, not listed by
//!   `moc plugins`).
//! - Contract checkers, each returning an error that names the broken rule: [`check_env`] (an
//!   env config), [`check_agent`] (an agent config, on the fake env), [`check_module`] (a
//!   curriculum module, with Base-RNN weights generated here, gradient included) and
//!   [`check_teacher`] (a teacher config; the synthetic envs and students are in [`teacher`]).

mod agent;
mod env;
mod module;

pub use agent::check_agent;
pub use env::check_env;
pub use module::check_module;

use std::sync::{Arc, Mutex};

pub mod teacher;
pub use teacher::{TeacherCheck, TeacherOp, check_teacher, check_teacher_ops};

use rand::{Rng, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::agent::{ActOutput, Agent, AgentConfig, AgentInit, Critic, LearnStats, Rollout};
use crate::backend::Tensor;
use crate::env::{
    EnvConfig, EnvSpec, Environment, Info, SnapshotRole, StateSnapshot, Step, TaskSpec,
};
use crate::error::{MocError, Result};
use crate::space::BoxSpace;
use crate::teacher::{EpisodeOutcome, Teacher};

/// A deterministic point in `[-1, 1]^dim` that moves by `0.1 * action` per step.
///
/// Observation `[position, goal]` (`2 * dim`); reward `-|position - goal|`; success when the
/// distance is below `success_radius`. Both the initial position and the goal are settable.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FakeEnvConfig {
    /// Dimension of position, goal and action.
    pub dim: usize,
    /// Episode length.
    pub episode_length: usize,
    /// Success radius.
    pub success_radius: f32,
    /// Panic on the `n`-th step (for failure-handling tests); 0 never.
    pub panic_at_step: u64,
    /// Declared [`EnvSpec::task_resample_every`] (episodes sharing a target task).
    pub task_resample_every: usize,
}

impl Default for FakeEnvConfig {
    fn default() -> Self {
        Self {
            dim: 2,
            episode_length: 20,
            success_radius: 0.1,
            panic_at_step: 0,
            task_resample_every: 1,
        }
    }
}

#[typetag::serde(name = "testkit/fake-env")]
impl EnvConfig for FakeEnvConfig {
    fn build(&self) -> Result<Box<dyn Environment>> {
        Ok(Box::new(FakeEnv::new(self.clone())?))
    }
}

crate::register_test_plugin!(
    Env,
    "testkit/fake-env",
    FakeEnvConfig,
    "test kit: deterministic point in [-1,1]^dim with settable start and goal"
);

/// The fake environment built by [`FakeEnvConfig`].
pub struct FakeEnv {
    config: FakeEnvConfig,
    spec: EnvSpec,
    position: Vec<f32>,
    goal: Vec<f32>,
    t: usize,
    total_steps: u64,
    /// Every task this env was reset with, in order.
    pub resets: Vec<TaskSpec>,
}

impl FakeEnv {
    /// A fake env; an error when `dim == 0` or `episode_length == 0`.
    pub fn new(config: FakeEnvConfig) -> Result<Self> {
        if config.dim == 0 || config.episode_length == 0 {
            return Err(MocError::invalid(
                "testkit/fake-env: dim and episode_length must be positive",
            ));
        }
        let d = config.dim;
        let spec = EnvSpec {
            name: "testkit/fake-env".into(),
            observation: BoxSpace::uniform(2 * d, -1.0, 1.0),
            action: BoxSpace::uniform(d, -1.0, 1.0),
            goal: Some(BoxSpace::uniform(d, -1.0, 1.0)),
            initial_state: Some(BoxSpace::uniform(d, -1.0, 1.0)),
            episode_length: config.episode_length,
            task_resample_every: config.task_resample_every.max(1),
            layout: Some(crate::env::Layout {
                x_range: [-1.0, 1.0],
                y_range: [-1.0, 1.0],
                walls: vec![],
                arena_radius: None,
            }),
        };
        Ok(Self {
            position: vec![0.0; d],
            goal: vec![0.0; d],
            config,
            spec,
            t: 0,
            total_steps: 0,
            resets: vec![],
        })
    }

    /// Current position.
    pub fn position(&self) -> &[f32] {
        &self.position
    }

    /// Current goal.
    pub fn goal(&self) -> &[f32] {
        &self.goal
    }

    fn obs(&self) -> Vec<f32> {
        self.position.iter().chain(&self.goal).copied().collect()
    }

    fn distance(&self) -> f32 {
        self.position
            .iter()
            .zip(&self.goal)
            .map(|(p, g)| (p - g) * (p - g))
            .sum::<f32>()
            .sqrt()
    }
}

impl Environment for FakeEnv {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, seed: u64, task: &TaskSpec) -> Result<Vec<f32>> {
        task.validate(&self.spec)?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let sampled = self.sample_task(&mut rng);
        self.position = task
            .initial_state
            .clone()
            .or(sampled.initial_state)
            .expect("fake env samples a start");
        self.goal = task
            .goal
            .clone()
            .or(sampled.goal)
            .expect("fake env samples a goal");
        self.t = 0;
        self.resets.push(task.clone());
        Ok(self.obs())
    }

    fn step(&mut self, action: &[f32]) -> Result<Step> {
        self.spec.check_action(action)?;
        self.total_steps += 1;
        if self.config.panic_at_step != 0 && self.total_steps == self.config.panic_at_step {
            panic!(
                "testkit/fake-env: panic_at_step {} reached",
                self.total_steps
            );
        }
        let a = self.spec.action.clip(action);
        for (p, a) in self.position.iter_mut().zip(&a) {
            *p = (*p + 0.1 * a).clamp(-1.0, 1.0);
        }
        self.t += 1;
        let d = self.distance();
        let success = d < self.config.success_radius;
        Ok(Step {
            obs: self.obs(),
            reward: -d,
            terminated: success,
            truncated: !success && self.t >= self.config.episode_length,
            info: Info {
                fractional_success: (1.0 - d / 2.0).clamp(0.0, 1.0),
                success,
                achieved_goal: self.position.clone(),
                desired_goal: self.goal.clone(),
            },
        })
    }

    fn sample_task(&self, rng: &mut dyn RngCore) -> TaskSpec {
        let d = self.config.dim;
        let mut rng = ChaCha8Rng::seed_from_u64(rng.next_u64());
        TaskSpec {
            initial_state: Some((0..d).map(|_| rng.random_range(-1.0..=1.0)).collect()),
            goal: Some((0..d).map(|_| rng.random_range(-1.0..=1.0)).collect()),
        }
    }

    fn snapshot(&self) -> StateSnapshot {
        let p = |v: &[f32]| [v[0], *v.get(1).unwrap_or(&0.0), 0.0];
        StateSnapshot {
            points: vec![
                (SnapshotRole::Agent, p(&self.position)),
                (SnapshotRole::Goal, p(&self.goal)),
            ],
        }
    }
}

/// A fake agent: acts `gain * (goal - position)` read from the fake env's observation layout
/// (plus seeded noise), counts its updates, and has a differentiable linear critic
/// `Q(s, a, c) = w . [s, a, c]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FakeAgentConfig {
    /// Proportional gain towards the goal.
    pub gain: f32,
    /// Standard deviation of the action noise.
    pub noise: f32,
    /// Steps per copy between updates.
    pub rollout_steps: usize,
}

impl Default for FakeAgentConfig {
    fn default() -> Self {
        Self {
            gain: 5.0,
            noise: 0.1,
            rollout_steps: 16,
        }
    }
}

#[typetag::serde(name = "testkit/fake-agent")]
impl AgentConfig for FakeAgentConfig {
    fn build(&self, init: &AgentInit) -> Result<Box<dyn Agent>> {
        Ok(Box::new(FakeAgent::new(self.clone(), init.clone())))
    }

    fn set(&mut self, key: &str, value: &str) -> Result<()> {
        let parse = |v: &str| {
            v.parse::<f64>()
                .map_err(|e| MocError::invalid(format!("--set {key}={v}: {e}")))
        };
        match key {
            "gain" => self.gain = parse(value)? as f32,
            "noise" => self.noise = parse(value)? as f32,
            "rollout_steps" => self.rollout_steps = parse(value)? as usize,
            _ => {
                return Err(MocError::invalid(format!(
                    "--set {key}: unknown key (valid: gain, noise, rollout_steps)"
                )));
            }
        }
        Ok(())
    }
}

crate::register_test_plugin!(
    Agent,
    "testkit/fake-agent",
    FakeAgentConfig,
    "test kit: proportional controller towards the goal with a linear critic"
);

/// The agent built by [`FakeAgentConfig`].
pub struct FakeAgent {
    config: FakeAgentConfig,
    init: AgentInit,
    rng: ChaCha8Rng,
    /// Number of `learn` calls so far.
    pub updates: usize,
    /// Transitions seen by `learn` so far.
    pub transitions: usize,
    critic: LinearCritic,
}

impl FakeAgent {
    /// A fake agent for the given sizes.
    pub fn new(config: FakeAgentConfig, init: AgentInit) -> Self {
        let act_dim = init.action.dim();
        let critic = LinearCritic::new(init.obs_dim, act_dim, init.context_dim, init.seed);
        Self {
            rng: ChaCha8Rng::seed_from_u64(init.seed),
            config,
            init,
            updates: 0,
            transitions: 0,
            critic,
        }
    }
}

impl Agent for FakeAgent {
    fn act(&mut self, obs: &[f32], _context: &[f32], deterministic: bool) -> ActOutput {
        let od = self.init.obs_dim;
        let ad = self.init.action.dim();
        let n = obs.len() / od.max(1);
        let mut actions = Vec::with_capacity(n * ad);
        for row in obs.chunks_exact(od.max(1)) {
            for j in 0..ad {
                let (p, g) = (row[j], *row.get(ad + j).unwrap_or(&0.0));
                let noise = if deterministic {
                    0.0
                } else {
                    self.config.noise * (self.rng.random::<f32>() * 2.0 - 1.0)
                };
                actions.push((self.config.gain * (g - p) + noise).clamp(-1.0, 1.0));
            }
        }
        ActOutput {
            actions,
            log_probs: vec![0.0; n],
            values: vec![0.0; n],
        }
    }

    fn values(&mut self, obs: &[f32], _context: &[f32]) -> Vec<f32> {
        vec![0.0; obs.len() / self.init.obs_dim.max(1)]
    }

    fn rollout_steps(&self) -> usize {
        self.config.rollout_steps
    }

    fn learn(&mut self, rollout: &Rollout) -> Result<LearnStats> {
        self.updates += 1;
        self.transitions += rollout.len();
        let mut stats = LearnStats::new();
        stats.insert("updates".into(), self.updates as f64);
        Ok(stats)
    }

    fn critic(&self) -> Option<&dyn Critic> {
        Some(&self.critic)
    }

    fn save(&self) -> Result<Vec<u8>> {
        let state = (self.updates, self.transitions, &self.rng);
        serde_json::to_vec(&state).map_err(|e| MocError::invalid(format!("fake agent: {e}")))
    }

    fn load(&mut self, bytes: &[u8]) -> Result<()> {
        let (u, t, rng): (usize, usize, ChaCha8Rng) = serde_json::from_slice(bytes)
            .map_err(|e| MocError::invalid(format!("fake agent checkpoint: {e}")))?;
        self.updates = u;
        self.transitions = t;
        self.rng = rng;
        Ok(())
    }
}

/// `Q(s, a, c) = w_s . s + w_a . a + w_c . c`, `V(s, c) = w_s . s + w_c . c`, and a unit
/// Gaussian policy with mean `tanh(c_0)` (so gradients reach the context through every output).
pub struct LinearCritic {
    w_s: Tensor<1>,
    w_a: Tensor<1>,
    w_c: Tensor<1>,
}

impl LinearCritic {
    /// Fixed weights drawn from `seed`.
    pub fn new(obs_dim: usize, act_dim: usize, context_dim: usize, seed: u64) -> Self {
        let dev = crate::backend::device();
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xC0FFEE);
        Self {
            w_s: crate::backend::uniform1(&mut rng, obs_dim, 1.0, &dev),
            w_a: crate::backend::uniform1(&mut rng, act_dim, 1.0, &dev),
            w_c: crate::backend::uniform1(&mut rng, context_dim, 1.0, &dev),
        }
    }

    fn dot(x: Tensor<2>, w: &Tensor<1>) -> Tensor<1> {
        if w.dims()[0] == 0 {
            let b = x.dims()[0];
            return Tensor::zeros([b], &x.device());
        }
        x.matmul(w.clone().unsqueeze_dim(1)).squeeze_dim::<1>(1)
    }

    fn mean(&self, obs: &Tensor<2>, context: &Tensor<2>) -> Tensor<2> {
        let [b, _] = obs.dims();
        let ad = self.w_a.dims()[0];
        let c0 = if context.dims()[1] > 0 {
            context.clone().slice([0..b, 0..1]).tanh()
        } else {
            Tensor::zeros([b, 1], &obs.device())
        };
        c0.repeat_dim(1, ad)
    }
}

impl Critic for LinearCritic {
    fn q_value(&self, obs: Tensor<2>, action: Tensor<2>, context: Tensor<2>) -> Tensor<1> {
        Self::dot(obs, &self.w_s) + Self::dot(action, &self.w_a) + Self::dot(context, &self.w_c)
    }

    fn sample_action(
        &self,
        obs: Tensor<2>,
        context: Tensor<2>,
        seed: u64,
    ) -> (Tensor<2>, Tensor<1>) {
        let mean = self.mean(&obs, &context);
        let [b, ad] = mean.dims();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let eps = crate::backend::tensor2(
            (0..b * ad)
                .map(|_| rng.random::<f32>() * 2.0 - 1.0)
                .collect(),
            b,
            ad,
            &obs.device(),
        );
        let a = mean.clone() + eps;
        let lp = self.log_prob(obs, context, a.clone());
        (a, lp)
    }

    fn value(&self, obs: Tensor<2>, context: Tensor<2>) -> Tensor<1> {
        Self::dot(obs, &self.w_s) + Self::dot(context, &self.w_c)
    }

    fn log_prob(&self, obs: Tensor<2>, context: Tensor<2>, action: Tensor<2>) -> Tensor<1> {
        let mean = self.mean(&obs, &context);
        let ad = mean.dims()[1] as f32;
        let d = action - mean;
        (d.clone() * d).sum_dim(1).squeeze_dim::<1>(1) * (-0.5)
            - ad * 0.5 * (2.0 * std::f32::consts::PI).ln()
    }
}

/// What a [`RecordingTeacher`] saw, shared with the test that made it.
#[derive(Clone, Debug, Default)]
pub struct Recording {
    /// Every proposed task.
    pub proposed: Vec<TaskSpec>,
    /// Every observed `(task, outcome)`.
    pub observed: Vec<(TaskSpec, EpisodeOutcome)>,
}

/// A teacher that proposes uniform goals from a seeded RNG and records everything.
pub struct RecordingTeacher {
    space: BoxSpace,
    rng: ChaCha8Rng,
    /// The shared record.
    pub recording: Arc<Mutex<Recording>>,
}

impl RecordingTeacher {
    /// A recording teacher over `goal_space`, seeded.
    pub fn new(goal_space: BoxSpace, seed: u64) -> Self {
        Self {
            space: goal_space,
            rng: ChaCha8Rng::seed_from_u64(seed),
            recording: Arc::default(),
        }
    }
}

impl Teacher for RecordingTeacher {
    fn propose(&mut self) -> TaskSpec {
        let task = TaskSpec::with_goal(self.space.sample(&mut self.rng));
        self.recording
            .lock()
            .expect("recording")
            .proposed
            .push(task.clone());
        task
    }

    fn observe(&mut self, task: &TaskSpec, outcome: &EpisodeOutcome) {
        self.recording
            .lock()
            .expect("recording")
            .observed
            .push((task.clone(), outcome.clone()));
    }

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
    use super::*;

    #[test]
    fn fake_env_honours_task_and_is_deterministic() {
        let mut env = FakeEnv::new(FakeEnvConfig::default()).unwrap();
        let task = TaskSpec {
            initial_state: Some(vec![0.5, -0.5]),
            goal: Some(vec![0.0, 0.25]),
        };
        let obs = env.reset(1, &task).unwrap();
        assert_eq!(obs, vec![0.5, -0.5, 0.0, 0.25]);
        let s = env.step(&[1.0, 1.0]).unwrap();
        assert_eq!(s.obs[..2], [0.6, -0.4]);
        let bad = TaskSpec::with_goal(vec![2.0, 0.0]);
        let err = env.reset(1, &bad).unwrap_err().to_string();
        assert!(err.contains("task.goal[0]"), "{err}");
        let mut a = FakeEnv::new(FakeEnvConfig::default()).unwrap();
        let mut b = FakeEnv::new(FakeEnvConfig::default()).unwrap();
        assert_eq!(
            a.reset(9, &TaskSpec::default()).unwrap(),
            b.reset(9, &TaskSpec::default()).unwrap()
        );
    }

    #[test]
    fn fake_agent_drives_towards_goal() {
        let init = AgentInit {
            obs_dim: 4,
            action: BoxSpace::uniform(2, -1.0, 1.0),
            context_dim: 0,
            n_envs: 1,
            seed: 0,
        };
        let mut agent = FakeAgent::new(FakeAgentConfig::default(), init);
        let mut env = FakeEnv::new(FakeEnvConfig::default()).unwrap();
        let mut obs = env
            .reset(
                0,
                &TaskSpec {
                    initial_state: Some(vec![-0.5, -0.5]),
                    goal: Some(vec![0.5, 0.5]),
                },
            )
            .unwrap();
        let mut solved = false;
        for _ in 0..20 {
            let a = agent.act(&obs, &[], true);
            let s = env.step(&a.actions).unwrap();
            obs = s.obs.clone();
            if s.info.success {
                solved = true;
                break;
            }
        }
        assert!(solved);
    }
}
