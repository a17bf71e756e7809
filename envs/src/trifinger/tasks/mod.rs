//! One file per TriFinger task (CausalWorld 1.2's `task_generators/*.py`), each a
//! [`TaskRules`]: its spaces, default task and sampler, the checks beyond the box bounds, its
//! blocks and goals, what it observes of them, its achieved goal, dense terms and goal reward.
//! The env (`trifinger/mod.rs`) asks its task's rules and never matches on the task.
//!
//! A new task: a new file here implementing [`TaskRules`] and registering it with
//! [`trifinger_task!`] (its [`Task`] constant, its env config and its `moc plugins` entry),
//! plus its `mod` line below. Nothing else names the task.

/// Registers a TriFinger task from its own file: `trifinger_task!(Const, Config,
/// "trifinger/name", RULES, "one-line description")` makes `Task::Const`, the env config
/// `Config` (a [`crate::trifinger::TriFingerConfig`] under the env's name) and its registry
/// entry, and puts `RULES` in the task table that [`Task::rules`] reads.
macro_rules! trifinger_task {
    ($task:ident, $config:ident, $name:literal, $rules:expr, $doc:literal) => {
        impl $crate::trifinger::tasks::Task {
            #[doc = $doc]
            #[allow(non_upper_case_globals)]
            pub const $task: $crate::trifinger::tasks::Task = $crate::trifinger::tasks::Task($name);
        }

        inventory::submit! { $crate::trifinger::tasks::TaskRegistration(&$rules) }

        #[doc = $doc]
        #[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
        #[serde(transparent)]
        pub struct $config(pub $crate::trifinger::TriFingerConfig);

        #[typetag::serde(name = $name)]
        impl moc_api::EnvConfig for $config {
            fn build(&self) -> moc_api::Result<Box<dyn moc_api::Environment>> {
                let task = $crate::trifinger::tasks::Task::$task;
                Ok(Box::new($crate::trifinger::TriFinger::new(task, &self.0)?))
            }
        }

        moc_api::register_plugin!(Env, $name, $config, $doc);
    };
}

mod pick_and_place;
mod picking;
mod pushing;
mod reaching;
mod stacking2;

pub use pick_and_place::{PickAndPlace, PickAndPlaceConfig};
pub use picking::{Picking, PickingConfig};
pub use pushing::{Pushing, PushingConfig};
pub use reaching::{Reaching, ReachingConfig};
pub use stacking2::{Stacking2, Stacking2Config};

use moc_api::rand::RngCore;
use moc_api::{BoxSpace, Result, TaskSpec};
use rapier3d::prelude::{Rotation, Vector};

use super::obs::{self, ObsWriter};
use super::robot;
use super::sim::{BlockInit, Sim};
use super::task::{
    self, BLOCK_HALF, BLOCK_MASS, BLOCK_SIZE, GoalShape, Memory, State, bullet_quaternion, pose_of,
    pose_vector,
};

/// A fixed box of the stage (pick_and_place's wall): centre and half extents.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Obstacle {
    /// Centre.
    pub position: [f32; 3],
    /// Half extents.
    pub half: [f32; 3],
}

/// Everything the env needs to know about one task. The provided methods are what most
/// tasks share (one block, one goal block, the overlap reward); a task overrides what differs.
pub trait TaskRules: Sync {
    /// Registered env name.
    fn name(&self) -> &'static str;

    /// Number of movable blocks.
    fn n_blocks(&self) -> usize {
        1
    }

    /// Number of goal shapes (silhouettes): reaching's three spheres, the goal blocks.
    fn n_goals(&self) -> usize {
        1
    }

    /// Episode length in seconds (`BaseTask.get_default_max_episode_length`).
    fn episode_seconds(&self) -> f64;

    /// Dense reward weights of the task generator's constructor.
    fn default_dense_weights(&self) -> &'static [f32];

    /// `fractional_reward_weight` of the task generator's constructor.
    fn default_fractional_weight(&self) -> f32 {
        1.0
    }

    /// Dense and fractional weights of the paper's baselines.
    fn paper_weights(&self) -> (&'static [f32], f32);

    /// Episodes per goal in the paper's runs.
    fn paper_goal_resample_every(&self) -> usize {
        2
    }

    /// `(goal, initial_state)` spaces (CausalWorld's `space_a`).
    fn spaces(&self) -> (BoxSpace, BoxSpace);

    /// The task generator's default task: its constructor's block poses and goal.
    fn default_task(&self) -> TaskSpec;

    /// A fresh task as CausalWorld's `sample_new_goal` (space_a) draws it.
    fn draw_task(&self, rng: &mut dyn RngCore) -> TaskSpec;

    /// The goal drawn for a caller's start `initial` (default: the fresh draw as it is).
    fn goal_for_start(&self, _initial: &[f32], fresh_goal: Vec<f32>) -> Vec<f32> {
        fresh_goal
    }

    /// The start drawn for a caller's `goal` (default: the fresh draw as it is).
    fn start_for_goal(&self, _goal: &[f32], fresh_start: Vec<f32>) -> Vec<f32> {
        fresh_start
    }

    /// Checks beyond the box bounds; an error names the field and the rule.
    fn check(&self, _initial: &[f32], _goal: &[f32]) -> Result<()> {
        Ok(())
    }

    /// Joint positions at reset (default: the rest pose).
    fn robot_start(&self, _initial: &[f32]) -> [f32; 9] {
        std::array::from_fn(|k| robot::REST_POSE[k % 3])
    }

    /// The stage's fixed obstacles.
    fn obstacles(&self) -> &'static [Obstacle] {
        &[]
    }

    /// The movable blocks of a start (default: one `[r, theta, z, yaw]` pose per block).
    fn blocks(&self, initial: &[f32]) -> Vec<BlockInit> {
        pose_blocks(initial)
    }

    /// The goal shapes of a goal vector (default: one goal block at the pose `goal`).
    fn goals(&self, goal: &[f32]) -> Vec<GoalShape> {
        let (position, rotation) = pose_of(goal);
        vec![GoalShape {
            position,
            rotation: bullet_quaternion(rotation),
        }]
    }

    /// The observation after time, joints and fingertips (default: every block, every goal
    /// block, every obstacle, as CausalWorld's structured observation).
    fn observe_objects(&self, w: &mut ObsWriter, sim: &Sim, goals: &[GoalShape]) {
        write_objects(w, sim, self.n_blocks(), goals, self.obstacles());
    }

    /// `info['achieved_goal']` (default: block 0's pose `[r, theta, z, yaw]`).
    fn achieved_goal(&self, sim: &Sim) -> Vec<f32> {
        let (p, r, _, _) = sim.block_state(0);
        pose_vector(p, r).to_vec()
    }

    /// The terms of `_calculate_dense_rewards`, in CausalWorld's order, for the step from
    /// `prev` to `now` toward `goals`.
    fn dense_terms(&self, prev: &Memory, now: &State, goals: &[GoalShape]) -> Vec<f32>;

    /// `_goal_reward` (default: the blocks' fractional overlap with the goal blocks).
    fn goal_reward(&self, now: &State, goals: &[GoalShape]) -> f32 {
        task::overlap_reward(now, goals)
    }

    /// `_check_preliminary_success` (default: overlap above 0.9).
    fn success(&self, goal_reward: f32) -> bool {
        goal_reward > 0.9
    }

    /// `info['fractional_success']` (default: the goal reward itself).
    fn fractional_success(&self, goal_reward: f32) -> f32 {
        goal_reward
    }

    /// `_update_task_state` after a reward (default: tips, blocks and joint velocities).
    fn update_memory(&self, memory: &mut Memory, now: &State) {
        memory.tips = now.tips;
        memory.blocks = now.blocks.clone();
        memory.joint_velocities = now.joint_velocities;
    }
}

/// A TriFinger task, by its registered env name (`Task::Reaching`, ... are the constants
/// each task's file registers with [`trifinger_task!`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Task(&'static str);

/// A task's rules in the task table (submitted by [`trifinger_task!`]).
pub struct TaskRegistration(pub &'static dyn TaskRules);

inventory::collect!(TaskRegistration);

impl Task {
    /// Every registered task, by name.
    pub fn all() -> Vec<Task> {
        let mut all: Vec<Task> = inventory::iter::<TaskRegistration>
            .into_iter()
            .map(|r| Task(r.0.name()))
            .collect();
        all.sort();
        all
    }

    /// The task registered as `name`, if there is one.
    pub fn named(name: &str) -> Option<Task> {
        Task::all().into_iter().find(|t| t.0 == name)
    }

    /// The task's rules: the one place a task name meets its file.
    pub fn rules(self) -> &'static dyn TaskRules {
        inventory::iter::<TaskRegistration>
            .into_iter()
            .find(|r| r.0.name() == self.0)
            .map(|r| r.0)
            .expect("every Task constant is registered with its rules by trifinger_task!")
    }

    /// Registered env name.
    pub fn name(self) -> &'static str {
        self.0
    }

    /// Number of movable blocks.
    pub fn n_blocks(self) -> usize {
        self.rules().n_blocks()
    }

    /// Number of goal shapes.
    pub fn n_goals(self) -> usize {
        self.rules().n_goals()
    }

    /// Episode length in seconds.
    pub fn episode_seconds(self) -> f64 {
        self.rules().episode_seconds()
    }

    /// Dense reward weights of the task generator's constructor.
    pub fn default_dense_weights(self) -> &'static [f32] {
        self.rules().default_dense_weights()
    }

    /// `fractional_reward_weight` of the task generator's constructor.
    pub fn default_fractional_weight(self) -> f32 {
        self.rules().default_fractional_weight()
    }

    /// Weights of the paper's baselines: `scripts/reproduce_experiments.py` (pushing, picking,
    /// pick_and_place, stacking2) and `scripts/baselines/model_free/multi_task/reaching/her_sac.py`
    /// (reaching, `fractional_reward_weight=0`).
    pub fn paper_weights(self) -> (&'static [f32], f32) {
        self.rules().paper_weights()
    }
}

/// A box space of `reps` copies of `[low, high]`.
pub(crate) fn space(low: &[f32], high: &[f32], reps: usize) -> BoxSpace {
    BoxSpace::new(low.repeat(reps), high.repeat(reps)).expect("static bounds")
}

/// `[r, theta, z, 0]` of the Cartesian point `(x, y, z)` (a default block or goal pose).
pub(crate) fn cylindrical_pose(x: f32, y: f32, z: f32) -> [f32; 4] {
    let c = task::cylindrical(Vector::new(x, y, z));
    [c[0], c[1], c[2], 0.0]
}

/// `a + (b - a) u` with `u` uniform in `[0, 1)` from `rng`.
pub(crate) fn uniform(rng: &mut dyn RngCore, a: f32, b: f32) -> f32 {
    use moc_api::rand::Rng;
    a + (b - a) * rng.random::<f32>()
}

/// Blocks at rest at the poses `[r, theta, z, yaw]` of `initial`.
pub(crate) fn pose_blocks(initial: &[f32]) -> Vec<BlockInit> {
    initial
        .chunks_exact(4)
        .map(|b| {
            let (p, r) = pose_of(b);
            BlockInit::at_rest(p, r, [BLOCK_HALF; 3], BLOCK_MASS)
        })
        .collect()
}

/// CausalWorld's structured observation of the objects: each block (type, size, position,
/// orientation, velocities), each goal block (type, size, pose), each obstacle (type, size,
/// pose).
pub(crate) fn write_objects(
    w: &mut ObsWriter,
    sim: &Sim,
    n_blocks: usize,
    goals: &[GoalShape],
    obstacles: &[Obstacle],
) {
    let size = [BLOCK_SIZE; 3];
    for k in 0..n_blocks {
        let (p, r, lv, av) = sim.block_state(k);
        w.type_id(obs::TYPE_BLOCK);
        w.size(size);
        w.position(p.to_array());
        w.orientation(bullet_quaternion(r).to_array());
        w.uniform(&lv.to_array(), -obs::LINEAR_VELOCITY, obs::LINEAR_VELOCITY);
        w.uniform(
            &av.to_array(),
            -obs::ANGULAR_VELOCITY,
            obs::ANGULAR_VELOCITY,
        );
    }
    for g in goals {
        w.type_id(obs::TYPE_GOAL);
        w.size(size);
        w.position(g.position.to_array());
        w.orientation(g.rotation.to_array());
    }
    for o in obstacles {
        w.type_id(obs::TYPE_OBSTACLE);
        w.constant(
            &o.half.map(|x| 2.0 * x),
            &[obs::SIZE[0]; 3],
            &[obs::SIZE[1]; 3],
        );
        w.position(o.position);
        w.orientation([0.0, 0.0, 0.0, 1.0]);
    }
}

/// A fixed obstacle as a simulated block.
pub(crate) fn obstacle_block(o: &Obstacle) -> BlockInit {
    let mut wall = BlockInit::at_rest(Vector::from(o.position), Rotation::IDENTITY, o.half, 0.0);
    wall.fixed = true;
    wall
}
