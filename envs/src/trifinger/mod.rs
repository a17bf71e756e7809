//! TriFinger manipulation tasks faithful to CausalWorld 1.2, on rapier3d:
//! `trifinger/reaching`, `trifinger/pushing`, `trifinger/picking`, `trifinger/pick_and_place`,
//! `trifinger/stacking2`.
//!
//! Term for term after CausalWorld's source (`envs/causalworld.py`, `envs/robot/*`,
//! `task_generators/*.py`): 250 Hz physics with `skip_frame` physics steps per action; actions
//! in `[-1, 1]^9` map onto the joint bounds and become PD targets; observations in CausalWorld's
//! order, normalised by default; rewards `(sum w_i term_i + w_frac goal_reward) * dt`; tasks
//! from `space_a`, resampled on the schedule the config names. `docs/envs.md` lists every
//! item with its source and what still differs.
//!
//! Task vectors: block starts and goals are `[r, theta, z, yaw]` per block (cylindrical, as
//! CausalWorld's `cylindrical_position` and `euler_orientation` interventions); stacking2's
//! goal is the tower's `[r, theta, z, yaw]` with `z` its centre; reaching's goal is
//! `[r, theta, z]` per fingertip and its start the nine joint positions.

pub mod drive;
pub mod hulls;
pub mod obs;
pub mod robot;
pub mod scripted;
pub mod sim;
pub mod task;
pub mod tasks;

use moc_api::env::{Layout, SnapshotRole};
use moc_api::rand::{Rng, RngCore, SeedableRng};
use moc_api::rand_chacha::ChaCha8Rng;
use moc_api::{
    BoxSpace, EnvSpec, Environment, Info, MocError, Result, StateSnapshot, Step, TaskSpec,
};
use obs::ObsWriter;
use rapier3d::prelude::{Rotation, Vector};
use serde::{Deserialize, Serialize};
use sim::{BlockInit, Sim, SimParams};
pub use task::{BLOCK_HALF, GoalShape, Task, from_cylindrical};
pub use tasks::{
    PickAndPlaceConfig, PickingConfig, PushingConfig, ReachingConfig, Stacking2Config, TaskRules,
};

/// Which defaults the unset fields of a [`TriFingerConfig`] take.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Setting {
    /// CausalWorld's constructor defaults: `skip_frame` 10, normalised observations, the task
    /// generator's reward weights, the goal never resampled (the generator's default goal).
    #[default]
    Causalworld,
    /// The paper's runs: `skip_frame` 3, goals resampled every 2 episodes (stacking2: every
    /// episode), the weights of CausalWorld's `scripts/reproduce_experiments.py`.
    Paper,
}

/// Config of a TriFinger task (every field optional: unset fields follow `setting`).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TriFingerConfig {
    /// `causalworld` (default) or `paper`.
    pub setting: Setting,
    /// Physics steps of 1/250 s per action (CausalWorld's `skip_frame`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub skip_frame: Option<usize>,
    /// CausalWorld's `normalize_observations`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub normalize_observations: Option<bool>,
    /// `sample_task` draws a new task every this many episodes; 0 never (the default task).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub goal_resample_every: Option<usize>,
    /// `dense_reward_weights`, one per term of the task's `_calculate_dense_rewards`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub dense_reward_weights: Option<Vec<f32>>,
    /// `fractional_reward_weight`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fractional_reward_weight: Option<f32>,
    /// `activate_sparse_reward`: reward 1 on success, else 0 (still times dt).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sparse_reward: Option<bool>,
    /// Steps per episode (CausalWorld's `max_episode_length`); default its rule.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub episode_length: Option<usize>,
    /// Velocity solver iterations per physics step (rapier).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub solver_iterations: Option<usize>,
}

/// A config with every field resolved.
#[derive(Clone, Debug, PartialEq)]
pub struct Settings {
    /// Physics steps per action.
    pub skip_frame: usize,
    /// Normalised observations.
    pub normalize_observations: bool,
    /// Resampling period in episodes (0: never).
    pub goal_resample_every: usize,
    /// Dense reward weights.
    pub dense_reward_weights: Vec<f32>,
    /// Weight of the goal reward.
    pub fractional_reward_weight: f32,
    /// Sparse reward.
    pub sparse_reward: bool,
    /// Steps per episode.
    pub episode_length: usize,
    /// Seconds CausalWorld's time-left observation counts down from.
    pub episode_seconds: f64,
    /// Solver iterations.
    pub solver_iterations: usize,
}

/// Seconds per env step as CausalWorld computes them (`self.dt = self._simulation_time *
/// self._skip_frame` with `_simulation_time = 1. / 250`), in double precision like Python.
pub fn step_seconds(skip_frame: usize) -> f64 {
    1.0 / 250.0 * skip_frame as f64
}

/// Velocity solver iterations when the config leaves them out.
pub const DEFAULT_SOLVER_ITERATIONS: usize = 4;

impl TriFingerConfig {
    /// The config of `task` resolved against its setting; an error names the bad field.
    pub fn resolve(&self, task: Task) -> Result<Settings> {
        let name = task.name();
        let paper = self.setting == Setting::Paper;
        let skip_frame = self.skip_frame.unwrap_or(if paper { 3 } else { 10 });
        if skip_frame == 0 {
            return Err(MocError::invalid(format!(
                "env `{name}`: skip_frame must be at least 1"
            )));
        }
        let (paper_dense, paper_frac) = task.paper_weights();
        let dense = self.dense_reward_weights.clone().unwrap_or_else(|| {
            if paper {
                paper_dense.to_vec()
            } else {
                task.default_dense_weights().to_vec()
            }
        });
        let n_terms = task.default_dense_weights().len();
        if dense.len() != n_terms || dense.iter().any(|w| !w.is_finite()) {
            return Err(MocError::invalid(format!(
                "env `{name}`: dense_reward_weights must be {n_terms} finite numbers (one per term of its _calculate_dense_rewards), got {dense:?}"
            )));
        }
        let frac = self.fractional_reward_weight.unwrap_or(if paper {
            paper_frac
        } else {
            task.default_fractional_weight()
        });
        if !frac.is_finite() {
            return Err(MocError::invalid(format!(
                "env `{name}`: fractional_reward_weight must be finite, got {frac}"
            )));
        }
        // `CausalWorld.__init__`: `int(task.get_default_max_episode_length() / self.dt)`.
        let dt = step_seconds(skip_frame);
        let default_length = (task.episode_seconds() / dt) as usize;
        let episode_length = match self.episode_length {
            Some(0) => {
                return Err(MocError::invalid(format!(
                    "env `{name}`: episode_length must be at least 1 (leave it out for CausalWorld's {default_length})"
                )));
            }
            Some(n) => n,
            None => default_length,
        };
        let solver_iterations = self.solver_iterations.unwrap_or(DEFAULT_SOLVER_ITERATIONS);
        if solver_iterations == 0 {
            return Err(MocError::invalid(format!(
                "env `{name}`: solver_iterations must be at least 1"
            )));
        }
        Ok(Settings {
            skip_frame,
            normalize_observations: self.normalize_observations.unwrap_or(true),
            goal_resample_every: self.goal_resample_every.unwrap_or(if paper {
                task.rules().paper_goal_resample_every()
            } else {
                0
            }),
            dense_reward_weights: dense,
            fractional_reward_weight: frac,
            sparse_reward: self.sparse_reward.unwrap_or(false),
            episode_length,
            episode_seconds: match self.episode_length {
                Some(n) => n as f64 * dt,
                None => task.episode_seconds(),
            },
            solver_iterations,
        })
    }
}

/// `(goal, initial_state)` spaces of `task` (CausalWorld's `space_a`).
pub fn task_spaces(task: Task) -> (BoxSpace, BoxSpace) {
    task.rules().spaces()
}

/// The task generator's default task: its constructor's block poses and goal.
pub fn default_task(task: Task) -> TaskSpec {
    task.rules().default_task()
}

/// A fresh task as CausalWorld's `sample_new_goal` (space_a) draws it, applied to the default
/// start. Radii are uniform in `[0, 0.11]` except reaching's, uniform over the disc
/// (`Stage.random_position`).
pub fn draw_task(task: Task, rng: &mut impl Rng) -> TaskSpec {
    task.rules().draw_task(rng)
}

/// A TriFinger environment.
pub struct TriFinger {
    task: Task,
    rules: &'static dyn TaskRules,
    settings: Settings,
    spec: EnvSpec,
    sim: Sim,
    t: usize,
    current: TaskSpec,
    goals: Vec<GoalShape>,
    memory: task::Memory,
    last_terms: Vec<f32>,
}

impl TriFinger {
    /// A TriFinger env for `task`, reset to the default task.
    pub fn new(task: Task, config: &TriFingerConfig) -> Result<Self> {
        let settings = config.resolve(task)?;
        let rules = task.rules();
        let (goal, initial_state) = rules.spaces();
        let params = SimParams {
            solver_iterations: settings.solver_iterations,
        };
        let rest: [f32; 9] = std::array::from_fn(|k| robot::REST_POSE[k % 3]);
        let mut env = Self {
            task,
            rules,
            spec: EnvSpec {
                name: task.name().into(),
                observation: BoxSpace::unbounded(0),
                action: BoxSpace::uniform(9, -1.0, 1.0),
                goal: Some(goal),
                initial_state: Some(initial_state),
                episode_length: settings.episode_length,
                task_resample_every: settings.goal_resample_every.max(1),
                layout: Some(Layout {
                    x_range: [-0.25, 0.25],
                    y_range: [-0.25, 0.25],
                    walls: rules
                        .obstacles()
                        .iter()
                        .map(|o| {
                            let ([x, y, _], [hx, _, _]) = (o.position, o.half);
                            [x - hx, y, x + hx, y]
                        })
                        .collect(),
                    arena_radius: Some(hulls::WALL_INNER_RADIUS),
                }),
            },
            settings,
            sim: Sim::new(&rest, &[0.0; 9], &[], params),
            t: 0,
            current: TaskSpec::default(),
            goals: vec![],
            memory: task::Memory::default(),
            last_terms: vec![],
        };
        env.reset(0, &default_task(task))?;
        let w = env.observe();
        env.spec.observation = BoxSpace::new(w.low, w.high)?;
        Ok(env)
    }

    /// The task.
    pub fn task(&self) -> Task {
        self.task
    }

    /// The resolved config.
    pub fn settings(&self) -> &Settings {
        &self.settings
    }

    /// Seconds per env step (`CausalWorld.dt`), the factor every reward is scaled by.
    pub fn dt(&self) -> f32 {
        step_seconds(self.settings.skip_frame) as f32
    }

    /// Fingertips.
    pub fn fingertips(&self) -> [Vector; 3] {
        self.sim.fingertips()
    }

    /// Joint positions and velocities.
    pub fn joint_state(&self) -> ([f32; 9], [f32; 9]) {
        self.sim.joint_state()
    }

    /// Centre and orientation of movable block `k`.
    pub fn block_pose(&self, k: usize) -> (Vector, Rotation) {
        let (p, r, _, _) = self.sim.block_state(k);
        (p, r)
    }

    /// Full state of movable block `k`: pose, linear and angular velocity.
    pub fn block_state(&self, k: usize) -> (Vector, Rotation, Vector, Vector) {
        self.sim.block_state(k)
    }

    /// The goal shapes: reaching's three points, the goal blocks.
    pub fn goal_shapes(&self) -> &[GoalShape] {
        &self.goals
    }

    /// Goal positions (the goal shapes' centres).
    pub fn goal_points(&self) -> Vec<Vector> {
        self.goals.iter().map(|g| g.position).collect()
    }

    /// The (complete) task of the current episode.
    pub fn current_task(&self) -> &TaskSpec {
        &self.current
    }

    /// The dense reward terms of the last step, before weighting and `dt`.
    pub fn last_terms(&self) -> &[f32] {
        &self.last_terms
    }

    /// The action in `[-1, 1]^9` that targets joint positions `q`.
    pub fn action_for(&self, q: &[f32; 9]) -> [f32; 9] {
        robot::normalize_action(q)
    }

    fn state(&self) -> task::State {
        let (_, v) = self.sim.joint_state();
        task::State {
            tips: self.sim.fingertips(),
            joint_velocities: v,
            torques: self.sim.torques(),
            blocks: (0..self.rules.n_blocks())
                .map(|k| {
                    let (p, r) = self.block_pose(k);
                    (p, task::bullet_quaternion(r))
                })
                .collect(),
        }
    }

    fn observe(&self) -> ObsWriter {
        let mut w = ObsWriter::new(self.settings.normalize_observations, 84);
        let seconds = self.settings.episode_seconds as f32;
        // `_calculate_time_left`: max length (s) minus (control_index + 1) * dt.
        let left = (self.settings.episode_seconds
            - self.t as f64 * step_seconds(self.settings.skip_frame)) as f32;
        w.field(&[left], &[obs::TIME_LOW], &[seconds]);
        let (q, v) = self.sim.joint_state();
        w.field(
            &q,
            &robot::JOINT_LOW.repeat(3),
            &robot::JOINT_HIGH.repeat(3),
        );
        w.uniform(&v, -obs::JOINT_VELOCITY, obs::JOINT_VELOCITY);
        let tips: Vec<f32> = self
            .sim
            .fingertips()
            .iter()
            .flat_map(|p| p.to_array())
            .collect();
        w.field(
            &tips,
            &obs::POSITION_LOW.repeat(3),
            &obs::POSITION_HIGH.repeat(3),
        );
        self.rules.observe_objects(&mut w, &self.sim, &self.goals);
        w
    }

    /// Fills the parts of `task` left out, from the default distribution drawn with `seed`;
    /// pick_and_place keeps block and goal on opposite sides of the wall.
    fn complete(&self, seed: u64, task: &TaskSpec) -> (Vec<f32>, Vec<f32>) {
        let fresh = if self.settings.goal_resample_every == 0 {
            self.rules.default_task()
        } else {
            self.rules.draw_task(&mut ChaCha8Rng::seed_from_u64(seed))
        };
        let (fi, fg) = (fresh.initial_state.expect("set"), fresh.goal.expect("set"));
        match (&task.initial_state, &task.goal) {
            (Some(i), Some(g)) => (i.clone(), g.clone()),
            (None, None) => (fi, fg),
            (Some(i), None) => (i.clone(), self.rules.goal_for_start(i, fg)),
            (None, Some(g)) => (self.rules.start_for_goal(g, fi), g.clone()),
        }
    }

    /// Replaces the simulation after checking CausalWorld's feasibility rules.
    fn install(&mut self, sim: Sim, field: &str) -> Result<()> {
        let ((robot_depth, robot_pair), (stage_depth, stage_pair)) = sim.penetrations();
        if robot_depth > sim::ROBOT_PENETRATION_LIMIT {
            return Err(MocError::invalid(format!(
                "{field}: {robot_pair} would interpenetrate by {robot_depth:.4} m (CausalWorld rejects robot states deeper than {} m)",
                sim::ROBOT_PENETRATION_LIMIT
            )));
        }
        if stage_depth > sim::STAGE_PENETRATION_LIMIT {
            return Err(MocError::invalid(format!(
                "{field}: {stage_pair} would interpenetrate by {stage_depth:.4} m (CausalWorld rejects stage states deeper than {} m)",
                sim::STAGE_PENETRATION_LIMIT
            )));
        }
        self.sim = sim;
        Ok(())
    }

    fn params(&self) -> SimParams {
        SimParams {
            solver_iterations: self.settings.solver_iterations,
        }
    }

    /// Sets the robot and block state without stepping (PyBullet's `resetJointState` and
    /// `resetBasePositionAndOrientation`) and scores the change as a step would: reward,
    /// terms and info from the remembered previous state to this one. The step counter does
    /// not advance. For the peer comparison (benches/peers) and tests.
    pub fn teleport(
        &mut self,
        q: &[f32; 9],
        v: &[f32; 9],
        blocks: &[(Vector, Rotation, Vector, Vector)],
    ) -> Result<Step> {
        if blocks.len() != self.rules.n_blocks() {
            return Err(MocError::invalid(format!(
                "env `{}`: teleport needs {} blocks, got {}",
                self.spec.name,
                self.rules.n_blocks(),
                blocks.len()
            )));
        }
        let mut init = self
            .rules
            .blocks(self.current.initial_state.as_deref().unwrap_or(&[]));
        for (b, (p, r, lv, av)) in init.iter_mut().zip(blocks) {
            *b = BlockInit {
                position: *p,
                rotation: *r,
                linvel: *lv,
                angvel: *av,
                ..*b
            };
        }
        let sim = Sim::new(q, v, &init, self.params());
        self.install(sim, "teleport")?;
        Ok(self.score())
    }

    /// Reward, info and observation of the transition from the memory to the current state.
    fn score(&mut self) -> Step {
        let state = self.state();
        let terms = self.rules.dense_terms(&self.memory, &state, &self.goals);
        let goal_reward = self.rules.goal_reward(&state, &self.goals);
        let solved = self.rules.success(goal_reward);
        let reward = if self.settings.sparse_reward {
            solved as u8 as f32
        } else {
            terms
                .iter()
                .zip(&self.settings.dense_reward_weights)
                .map(|(r, w)| r * w)
                .sum::<f32>()
                + self.settings.fractional_reward_weight * goal_reward
        };
        self.rules.update_memory(&mut self.memory, &state);
        self.last_terms = terms;
        Step {
            obs: self.observe().values,
            reward: reward * self.dt(),
            terminated: false,
            truncated: self.t >= self.settings.episode_length,
            info: Info {
                fractional_success: self.rules.fractional_success(goal_reward),
                success: solved,
                achieved_goal: self.rules.achieved_goal(&self.sim),
                desired_goal: self.current.goal.clone().unwrap_or_default(),
            },
        }
    }
}

impl Environment for TriFinger {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, seed: u64, task: &TaskSpec) -> Result<Vec<f32>> {
        task.validate(&self.spec)?;
        let (initial, goal) = self.complete(seed, task);
        self.rules.check(&initial, &goal)?;
        let q = self.rules.robot_start(&initial);
        let sim = Sim::new(&q, &[0.0; 9], &self.rules.blocks(&initial), self.params());
        self.install(sim, "task.initial_state")?;
        self.goals = self.rules.goals(&goal);
        self.current = TaskSpec {
            initial_state: Some(initial),
            goal: Some(goal),
        };
        self.t = 0;
        self.memory = task::Memory::at_reset(&self.state());
        self.last_terms.clear();
        Ok(self.observe().values)
    }

    fn step(&mut self, action: &[f32]) -> Result<Step> {
        self.spec.check_action(action)?;
        self.sim.set_targets(&robot::denormalize_action(action));
        self.sim.step(self.settings.skip_frame);
        self.t += 1;
        Ok(self.score())
    }

    /// CausalWorld's goal actor: a fresh `space_a` task, or with `goal_resample_every = 0` the
    /// task generator's default task. One draw is taken from `rng` per call. The schedule
    /// (a task held for `goal_resample_every` episodes) is the trainer's, declared in
    /// `EnvSpec::task_resample_every`, so this stays a pure function of `rng` and a resumed
    /// run holds the same task as the uninterrupted one.
    fn sample_task(&self, rng: &mut dyn RngCore) -> TaskSpec {
        let seed = rng.next_u64();
        if self.settings.goal_resample_every == 0 {
            return self.rules.default_task();
        }
        self.rules.draw_task(&mut ChaCha8Rng::seed_from_u64(seed))
    }

    fn snapshot(&self) -> StateSnapshot {
        let mut points: Vec<(SnapshotRole, [f32; 3])> = self
            .sim
            .fingertips()
            .iter()
            .map(|p| (SnapshotRole::Fingertip, p.to_array()))
            .collect();
        for b in 0..self.rules.n_blocks() {
            points.push((SnapshotRole::Block, self.block_pose(b).0.to_array()));
        }
        for g in &self.goals {
            points.push((SnapshotRole::Goal, g.position.to_array()));
        }
        for o in self.rules.obstacles() {
            points.push((SnapshotRole::Obstacle, o.position));
        }
        StateSnapshot { points }
    }

    /// CausalWorld's stage from one of its cameras (`crate::render::trifinger`).
    fn render(&self, options: &moc_api::RenderOptions) -> Result<Option<moc_api::Frame>> {
        crate::render::trifinger::render(self, options).map(Some)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn env(task: Task) -> TriFinger {
        TriFinger::new(task, &TriFingerConfig::default()).unwrap()
    }

    #[test]
    fn observation_dims_and_causalworld_default_observation() {
        for (task, dim) in [
            (Task::Reaching, 37),
            (Task::Pushing, 56),
            (Task::Picking, 56),
            (Task::PickAndPlace, 67),
            (Task::Stacking2, 84),
        ] {
            let mut env = env(task);
            assert_eq!(env.spec().observation.dim(), dim);
            assert_eq!(env.reset(0, &TaskSpec::default()).unwrap().len(), dim);
            assert_eq!(env.step(&[0.0; 9]).unwrap().obs.len(), dim);
        }
        // CausalWorld 1.2's first pushing observation, to 1e-4 (printed by
        // benches/peers/probe_first_observation.py).
        let want = [
            1.0, 0.22179, 0.4335, -0.2618, 0.22179, 0.4335, -0.2618, 0.22179, 0.4335, -0.2618, 0.0,
            0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -0.1189, 0.31727, -0.77655, 0.33422, -0.05567,
            -0.77655, -0.21532, -0.26161, -0.77655, 1.0, 0.0, 0.0, 0.0, 0.0, -0.16, -0.87, 0.0,
            0.0, 0.0, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 20.0, 0.0, 0.0, 0.0, 0.0, 0.16, -0.87,
            0.0, 0.0, 0.0, 0.1,
        ];
        let obs = env(Task::Pushing).reset(0, &TaskSpec::default()).unwrap();
        for (k, (a, b)) in obs.iter().zip(want).enumerate() {
            assert!((a - b).abs() < 1e-4, "obs[{k}] = {a}, CausalWorld {b}");
        }
    }

    #[test]
    fn episode_lengths_follow_causalworld_rule() {
        for (task, skip, len) in [
            (Task::Reaching, 10, 125),
            (Task::Reaching, 3, 416),
            (Task::Pushing, 3, 833),
            (Task::Pushing, 10, 250),
            (Task::PickAndPlace, 3, 1666),
            (Task::Stacking2, 1, 5000),
        ] {
            let config = TriFingerConfig {
                skip_frame: Some(skip),
                ..TriFingerConfig::default()
            };
            assert_eq!(
                config.resolve(task).unwrap().episode_length,
                len,
                "{task:?} {skip}"
            );
        }
        let paper = TriFingerConfig {
            setting: Setting::Paper,
            ..TriFingerConfig::default()
        };
        let s = paper.resolve(Task::Pushing).unwrap();
        assert_eq!((s.skip_frame, s.goal_resample_every), (3, 2));
        assert_eq!(s.dense_reward_weights, vec![750.0, 250.0, 0.0]);
        assert_eq!(
            paper.resolve(Task::Stacking2).unwrap().goal_resample_every,
            1
        );
        assert_eq!(
            paper
                .resolve(Task::PickAndPlace)
                .unwrap()
                .fractional_reward_weight,
            1.0
        );
        let cw = TriFingerConfig::default()
            .resolve(Task::PickAndPlace)
            .unwrap();
        assert_eq!((cw.skip_frame, cw.goal_resample_every), (10, 0));
        assert_eq!(cw.fractional_reward_weight, 0.0);
    }

    #[test]
    fn bad_config_fields_are_named() {
        let bad = TriFingerConfig {
            dense_reward_weights: Some(vec![1.0, 2.0]),
            ..TriFingerConfig::default()
        };
        let e = bad.resolve(Task::Pushing).unwrap_err().to_string();
        assert!(
            e.contains("dense_reward_weights") && e.contains("3 finite"),
            "{e}"
        );
        let bad = TriFingerConfig {
            skip_frame: Some(0),
            ..TriFingerConfig::default()
        };
        assert!(
            bad.resolve(Task::Reaching)
                .unwrap_err()
                .to_string()
                .contains("skip_frame")
        );
    }

    #[test]
    fn time_left_runs_from_one_to_minus_one() {
        let mut env = env(Task::Reaching);
        let obs = env.reset(0, &TaskSpec::default()).unwrap();
        assert_eq!(obs[0], 1.0);
        let mut last = None;
        for t in 1..=125 {
            let s = env.step(&[0.0; 9]).unwrap();
            assert_eq!(s.truncated, t == 125, "step {t}");
            assert!(!s.terminated);
            last = Some(s.obs[0]);
        }
        assert!((last.unwrap() + 1.0).abs() < 1e-5, "{last:?}");
    }

    #[test]
    fn paper_setting_declares_its_schedule_and_samples_fresh_goals() {
        let paper = TriFingerConfig {
            setting: Setting::Paper,
            ..TriFingerConfig::default()
        };
        let env = TriFinger::new(Task::Pushing, &paper).unwrap();
        assert_eq!(env.spec().task_resample_every, 2);
        let stacking = TriFinger::new(Task::Stacking2, &paper).unwrap();
        assert_eq!(stacking.spec().task_resample_every, 1);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let tasks: Vec<TaskSpec> = (0..6).map(|_| env.sample_task(&mut rng)).collect();
        // Every call draws afresh (the trainer holds a task for two episodes).
        assert!(tasks.windows(2).all(|w| w[0] != w[1]));
        // The start stays CausalWorld's default; only the goal moves.
        assert!(
            tasks
                .iter()
                .all(|t| t.initial_state == default_task(Task::Pushing).initial_state)
        );
        let defaults = env_default_samples(Task::Pushing);
        assert!(defaults.iter().all(|t| *t == default_task(Task::Pushing)));
    }

    #[test]
    fn reward_is_weighted_terms_plus_weighted_overlap_times_dt() {
        let h = BLOCK_HALF;
        let config = TriFingerConfig {
            dense_reward_weights: Some(vec![1.0, 2.0, 3.0]),
            fractional_reward_weight: Some(5.0),
            ..TriFingerConfig::default()
        };
        let mut env = TriFinger::new(Task::Pushing, &config).unwrap();
        let task = TaskSpec {
            initial_state: Some(vec![0.05, 0.0, h, 0.0]),
            goal: Some(vec![0.02, 0.0, h, 0.0]),
        };
        env.reset(0, &task).unwrap();
        let rest: [f32; 9] = std::array::from_fn(|k| robot::REST_POSE[k % 3]);
        let block = (
            Vector::new(0.03, 0.0, h),
            Rotation::IDENTITY,
            Vector::ZERO,
            Vector::ZERO,
        );
        let s = env.teleport(&rest, &[0.0; 9], &[block]).unwrap();
        let t = env.last_terms().to_vec();
        // The block moved 2 cm toward the goal; it covers (6.5 - 1) / 6.5 of it.
        assert!((t[1] - 0.02).abs() < 1e-5, "{t:?}");
        let overlap = (0.065 - 0.01) / 0.065;
        assert!((s.info.fractional_success - overlap).abs() < 1e-5);
        let want = (t[0] + 2.0 * t[1] + 3.0 * t[2] + 5.0 * overlap) * 0.04;
        assert!((s.reward - want).abs() < 1e-6, "{} vs {want}", s.reward);
        assert!(!s.info.success);
        // Sparse: 1 x dt on success, else 0.
        let sparse = TriFingerConfig {
            sparse_reward: Some(true),
            ..TriFingerConfig::default()
        };
        let mut env = TriFinger::new(Task::Pushing, &sparse).unwrap();
        env.reset(0, &task).unwrap();
        let on = (
            Vector::new(0.02, 0.0, h),
            Rotation::IDENTITY,
            Vector::ZERO,
            Vector::ZERO,
        );
        let s = env.teleport(&rest, &[0.0; 9], &[on]).unwrap();
        assert!(s.info.success && (s.reward - 0.04).abs() < 1e-7, "{s:?}");
        let s = env.teleport(&rest, &[0.0; 9], &[block]).unwrap();
        assert_eq!(s.reward, 0.0);
    }

    fn env_default_samples(task: Task) -> Vec<TaskSpec> {
        let env = env(task);
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        (0..3).map(|_| env.sample_task(&mut rng)).collect()
    }
}
