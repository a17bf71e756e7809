//! TriFinger manipulation tasks after CausalWorld, on rapier3d: `trifinger/reaching`,
//! `trifinger/pushing`, `trifinger/picking`, `trifinger/pick_and_place`, `trifinger/stacking2`.
//!
//! Actions in `[-1, 1]^9` map affinely onto the joint limits and become PD targets held for
//! `SKIP_FRAME` physics steps at 250 Hz. Goals and initial block poses are cylindrical
//! `[r, theta, z, yaw]` (CausalWorld's space A); reaching sets fingertip goals `[r, theta, z]` x 3
//! and initial joint positions.

pub mod sim;

use moc_api::env::{Layout, SnapshotRole};
use moc_api::rand::{Rng, RngCore, SeedableRng};
use moc_api::rand_chacha::ChaCha8Rng;
use moc_api::{
    BoxSpace, EnvConfig, EnvSpec, Environment, Info, MocError, Result, StateSnapshot, Step,
    TaskSpec,
};
use rapier3d::prelude::{Rotation, Vector};
use serde::{Deserialize, Serialize};
use sim::{BLOCK_HALF, BlockInit, DIVIDER_HALF, Sim};
use std::f32::consts::PI;

/// Largest radius of block centres and goals (m).
pub const MAX_BLOCK_RADIUS: f32 = 0.12;
/// Largest radius of fingertip goals (m).
pub const MAX_TIP_RADIUS: f32 = 0.18;

/// The five tasks.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Task {
    /// Move the three fingertips to three goal points.
    Reaching,
    /// Push a cube to a goal pose on the floor.
    Pushing,
    /// Lift a cube to a goal pose in the air.
    Picking,
    /// Carry a cube over a fixed dividing block to the other side.
    PickAndPlace,
    /// Build a two-cube tower.
    Stacking2,
}

impl Task {
    /// Registered name.
    pub fn name(self) -> &'static str {
        match self {
            Task::Reaching => "trifinger/reaching",
            Task::Pushing => "trifinger/pushing",
            Task::Picking => "trifinger/picking",
            Task::PickAndPlace => "trifinger/pick_and_place",
            Task::Stacking2 => "trifinger/stacking2",
        }
    }

    /// CausalWorld's episode length at skip_frame 10.
    pub fn default_episode_length(self) -> usize {
        match self {
            Task::Reaching => 125,
            Task::Pushing | Task::Picking => 250,
            Task::PickAndPlace | Task::Stacking2 => 500,
        }
    }

    /// Number of movable blocks.
    pub fn n_blocks(self) -> usize {
        match self {
            Task::Reaching => 0,
            Task::Stacking2 => 2,
            _ => 1,
        }
    }

    /// Observation dimension (CausalWorld's structured observation).
    pub fn obs_dim(self) -> usize {
        28 + 17 * self.n_blocks()
            + match self {
                Task::Reaching => 9,
                Task::PickAndPlace => 22,
                _ => 11 * self.n_blocks(),
            }
    }
}

/// `[r, theta, z]` to Cartesian.
pub fn from_cylindrical(r: f32, theta: f32, z: f32) -> Vector {
    Vector::new(r * theta.cos(), r * theta.sin(), z)
}

fn yaw_of(q: Rotation) -> f32 {
    (2.0 * (q.w * q.z + q.x * q.y)).atan2(1.0 - 2.0 * (q.y * q.y + q.z * q.z))
}

fn cylindrical(p: Vector) -> [f32; 3] {
    [(p.x * p.x + p.y * p.y).sqrt(), p.y.atan2(p.x), p.z]
}

/// World AABB `(min, max)` of a box with half extents `h` at `pos`, `rot`.
fn aabb(pos: Vector, rot: Rotation, h: [f32; 3]) -> (Vector, Vector) {
    let m = rapier3d::math::Matrix::from_quat(rot);
    let mut e = Vector::ZERO;
    for (j, hj) in h.iter().enumerate() {
        e += m.col(j).abs() * *hj;
    }
    (pos - e, pos + e)
}

fn overlap(a: (Vector, Vector), b: (Vector, Vector)) -> f32 {
    let d = (a.1.min(b.1) - a.0.max(b.0)).max(Vector::ZERO);
    d.x * d.y * d.z
}

fn space(low: &[f32], high: &[f32], reps: usize) -> BoxSpace {
    BoxSpace::new(low.repeat(reps), high.repeat(reps)).expect("static bounds")
}

/// Config shared by the TriFinger tasks.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TriFingerConfig {
    /// Steps after which an episode is truncated (0: CausalWorld's length for the task).
    pub episode_length: usize,
    /// Velocity solver iterations per physics step (speed versus contact stiffness).
    pub solver_iterations: usize,
}

impl Default for TriFingerConfig {
    fn default() -> Self {
        Self {
            episode_length: 0,
            solver_iterations: 2,
        }
    }
}

macro_rules! trifinger_task {
    ($config:ident, $name:literal, $task:expr, $doc:literal) => {
        #[doc = $doc]
        #[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
        #[serde(default, deny_unknown_fields)]
        pub struct $config {
            /// Steps after which an episode is truncated (0: CausalWorld's length).
            pub episode_length: usize,
            /// Velocity solver iterations per physics step (0: the default, 2).
            pub solver_iterations: usize,
        }

        #[typetag::serde(name = $name)]
        impl EnvConfig for $config {
            fn build(&self) -> Result<Box<dyn Environment>> {
                let c = TriFingerConfig {
                    episode_length: self.episode_length,
                    solver_iterations: if self.solver_iterations == 0 {
                        2
                    } else {
                        self.solver_iterations
                    },
                };
                Ok(Box::new(TriFinger::new($task, c)?))
            }
        }

        moc_api::register_plugin!(Env, $name, $config, $doc);
    };
}

trifinger_task!(
    ReachingConfig,
    "trifinger/reaching",
    Task::Reaching,
    "TriFinger: move three fingertips to goal points (CausalWorld reaching)"
);
trifinger_task!(
    PushingConfig,
    "trifinger/pushing",
    Task::Pushing,
    "TriFinger: push a 6.5 cm cube to a goal pose on the floor"
);
trifinger_task!(
    PickingConfig,
    "trifinger/picking",
    Task::Picking,
    "TriFinger: lift a 6.5 cm cube to a goal pose in the air"
);
trifinger_task!(
    PickAndPlaceConfig,
    "trifinger/pick_and_place",
    Task::PickAndPlace,
    "TriFinger: carry a cube over a fixed dividing block to a goal"
);
trifinger_task!(
    Stacking2Config,
    "trifinger/stacking2",
    Task::Stacking2,
    "TriFinger: stack two cubes into a goal tower"
);

/// A TriFinger environment.
pub struct TriFinger {
    task: Task,
    spec: EnvSpec,
    solver_iterations: usize,
    sim: Sim,
    t: usize,
    goal: Vec<f32>,
    /// Reaching: fingertip goals; block tasks: goal block centres.
    goal_points: Vec<Vector>,
    goal_rot: Vec<Rotation>,
    prev: [f32; 3],
    joint_low: [f32; 9],
    joint_high: [f32; 9],
}

impl TriFinger {
    /// A TriFinger env for `task`.
    pub fn new(task: Task, config: TriFingerConfig) -> Result<Self> {
        let episode_length = if config.episode_length == 0 {
            task.default_episode_length()
        } else {
            config.episode_length
        };
        let joint_low: [f32; 9] = std::array::from_fn(|k| sim::JOINT_LOW[k % 3]);
        let joint_high: [f32; 9] = std::array::from_fn(|k| sim::JOINT_HIGH[k % 3]);
        let h = BLOCK_HALF;
        let floor_pose = space(&[0.0, -PI, h, -PI], &[MAX_BLOCK_RADIUS, PI, h, PI], 1);
        let (goal, initial_state) = match task {
            Task::Reaching => (
                space(&[0.0, -PI, 0.01], &[MAX_TIP_RADIUS, PI, 0.25], 3),
                BoxSpace::new(joint_low.to_vec(), joint_high.to_vec())?,
            ),
            Task::Pushing => (floor_pose.clone(), floor_pose),
            Task::Picking => (
                space(&[0.0, -PI, h, -PI], &[MAX_BLOCK_RADIUS, PI, 0.2, PI], 1),
                floor_pose,
            ),
            Task::PickAndPlace => (
                space(&[0.09, 0.64, h, -PI], &[0.13, 2.5, h, PI], 1),
                space(&[0.09, -2.5, h, -PI], &[0.13, -0.64, h, PI], 1),
            ),
            Task::Stacking2 => (
                space(&[0.0, -PI, -PI], &[MAX_BLOCK_RADIUS, PI, PI], 1),
                space(&[0.0, -PI, h, -PI], &[MAX_BLOCK_RADIUS, PI, h, PI], 2),
            ),
        };
        let n = task.obs_dim();
        let mut low = vec![-10.0f32; n];
        let mut high = vec![10.0f32; n];
        low[0] = 0.0;
        high[0] = 1.0;
        low[1..10].copy_from_slice(&joint_low);
        high[1..10].copy_from_slice(&joint_high);
        for k in 10..19 {
            (low[k], high[k]) = (-100.0, 100.0);
        }
        for k in 28..n {
            (low[k], high[k]) = (-100.0, 100.0);
        }
        let spec = EnvSpec {
            name: task.name().into(),
            observation: BoxSpace::new(low, high)?,
            action: BoxSpace::uniform(9, -1.0, 1.0),
            goal: Some(goal),
            initial_state: Some(initial_state),
            episode_length,
            layout: Some(Layout {
                x_range: [-0.2, 0.2],
                y_range: [-0.2, 0.2],
                walls: if task == Task::PickAndPlace {
                    vec![[-DIVIDER_HALF[0], 0.0, DIVIDER_HALF[0], 0.0]]
                } else {
                    vec![]
                },
                arena_radius: Some(sim::ARENA_RADIUS),
            }),
        };
        let rest: [f32; 9] = std::array::from_fn(|k| sim::REST_POSE[k % 3]);
        let solver_iterations = config.solver_iterations.max(1);
        let mut env = Self {
            task,
            spec,
            solver_iterations,
            sim: Sim::new(&rest, &[], solver_iterations),
            t: 0,
            goal: vec![],
            goal_points: vec![],
            goal_rot: vec![],
            prev: [0.0; 3],
            joint_low,
            joint_high,
        };
        let task_spec = env.sample_task(&mut ChaCha8Rng::seed_from_u64(0));
        env.reset(0, &task_spec)?;
        Ok(env)
    }

    /// The task.
    pub fn task(&self) -> Task {
        self.task
    }

    /// Fingertip centres.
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

    /// Goal points: fingertip goals (reaching) or goal block centres.
    pub fn goal_points(&self) -> &[Vector] {
        &self.goal_points
    }

    /// The action in `[-1, 1]^9` that targets joint positions `q`.
    pub fn action_for(&self, q: &[f32; 9]) -> [f32; 9] {
        std::array::from_fn(|k| {
            let (l, h) = (self.joint_low[k], self.joint_high[k]);
            (2.0 * (q[k] - l) / (h - l) - 1.0).clamp(-1.0, 1.0)
        })
    }

    fn sample_goal_tips(&self, rng: &mut ChaCha8Rng) -> Vec<f32> {
        let mut out = Vec::with_capacity(9);
        for i in 0..3 {
            loop {
                let q = [
                    rng.random_range(-0.6..0.6),
                    rng.random_range(0.3..1.4),
                    rng.random_range(-2.4..-0.4),
                ];
                let p = sim::fingertip(i, q);
                let c = cylindrical(p);
                if c[0] <= MAX_TIP_RADIUS && (0.03..=0.25).contains(&c[2]) {
                    out.extend_from_slice(&c);
                    break;
                }
            }
        }
        out
    }

    fn sample_block_poses(&self, rng: &mut ChaCha8Rng, space: &BoxSpace, n: usize) -> Vec<f32> {
        loop {
            let v = space.sample(rng);
            if n < 2 || blocks_apart(&v).is_ok() {
                return v;
            }
        }
    }

    fn mean_tip_distance(&self, tips: &[Vector; 3], to: &[Vector]) -> f32 {
        match to.len() {
            0 => 0.0,
            3 if self.task == Task::Reaching => {
                tips.iter()
                    .zip(to)
                    .map(|(a, b)| a.distance(*b))
                    .sum::<f32>()
                    / 3.0
            }
            _ => tips.iter().map(|a| a.distance(to[0])).sum::<f32>() / 3.0,
        }
    }

    /// `(block-goal distance, tips-to-target distance, fractional success)`.
    fn progress(&self, tips: &[Vector; 3]) -> [f32; 3] {
        if self.task == Task::Reaching {
            let d = self.mean_tip_distance(tips, &self.goal_points);
            return [0.0, d, ((0.03 - d) / 0.02).clamp(0.0, 1.0)];
        }
        let nb = self.task.n_blocks();
        let mut dist = 0.0;
        let mut inter = 0.0;
        let mut vol = 0.0;
        let mut unplaced = None;
        for g in 0..self.goal_points.len() {
            let gb = aabb(self.goal_points[g], self.goal_rot[g], [BLOCK_HALF; 3]);
            vol += overlap(gb, gb);
            for b in 0..nb {
                let (p, r) = self.block_pose(b);
                inter += overlap(aabb(p, r, [BLOCK_HALF; 3]), gb);
            }
            let (p, _) = self.block_pose(g.min(nb - 1));
            let d = p.distance(self.goal_points[g]);
            dist += d;
            if unplaced.is_none() && d > 0.02 {
                unplaced = Some(p);
            }
        }
        let target = unplaced.unwrap_or_else(|| self.block_pose(nb - 1).0);
        let reach = self.mean_tip_distance(tips, &[target]);
        [dist, reach, (inter / vol).clamp(0.0, 1.0)]
    }

    fn obs(&self) -> Vec<f32> {
        let mut o = Vec::with_capacity(self.task.obs_dim());
        let len = self.spec.episode_length as f32;
        o.push((len - self.t as f32).max(0.0) / len);
        let (q, v) = self.sim.joint_state();
        o.extend_from_slice(&q);
        o.extend_from_slice(&v);
        for p in self.sim.fingertips() {
            o.extend_from_slice(&p.to_array());
        }
        let size = 2.0 * BLOCK_HALF;
        for b in 0..self.task.n_blocks() {
            let (p, r, lv, av) = self.sim.block_state(b);
            o.extend_from_slice(&[1.0, size, size, size]);
            o.extend_from_slice(&p.to_array());
            o.extend_from_slice(&r.to_array());
            o.extend_from_slice(&lv.to_array());
            o.extend_from_slice(&av.to_array());
        }
        if self.task == Task::Reaching {
            for p in &self.goal_points {
                o.extend_from_slice(&p.to_array());
            }
        } else {
            for (p, r) in self.goal_points.iter().zip(&self.goal_rot) {
                o.extend_from_slice(&[3.0, size, size, size]);
                o.extend_from_slice(&p.to_array());
                o.extend_from_slice(&r.to_array());
            }
        }
        if self.task == Task::PickAndPlace {
            o.extend_from_slice(&[
                2.0,
                2.0 * DIVIDER_HALF[0],
                2.0 * DIVIDER_HALF[1],
                2.0 * DIVIDER_HALF[2],
            ]);
            o.extend_from_slice(&[0.0, 0.0, DIVIDER_HALF[2], 0.0, 0.0, 0.0, 1.0]);
        }
        debug_assert_eq!(o.len(), self.task.obs_dim());
        o
    }

    fn achieved_goal(&self) -> Vec<f32> {
        match self.task {
            Task::Reaching => self
                .sim
                .fingertips()
                .iter()
                .flat_map(|p| cylindrical(*p))
                .collect(),
            Task::Stacking2 => {
                let (a, r) = self.block_pose(0);
                let (b, _) = self.block_pose(1);
                let c = cylindrical((a + b) * 0.5);
                vec![c[0], c[1], yaw_of(r)]
            }
            _ => {
                let (p, r) = self.block_pose(0);
                let c = cylindrical(p);
                vec![c[0], c[1], c[2], yaw_of(r)]
            }
        }
    }
}

/// Checks that two floor blocks `[r, theta, z, yaw] x 2` do not overlap.
fn blocks_apart(v: &[f32]) -> Result<()> {
    let a = from_cylindrical(v[0], v[1], v[2]);
    let b = from_cylindrical(v[4], v[5], v[6]);
    let need = 2.0 * BLOCK_HALF * std::f32::consts::SQRT_2;
    let d = (a - b).length();
    if d < need {
        return Err(MocError::invalid(format!(
            "task.initial_state: blocks 0 and 1 overlap (centres {d:.4} m apart, need >= {need:.4} m)"
        )));
    }
    Ok(())
}

impl Environment for TriFinger {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, seed: u64, task: &TaskSpec) -> Result<Vec<f32>> {
        task.validate(&self.spec)?;
        let sampled = if task.goal.is_none() || task.initial_state.is_none() {
            self.sample_task(&mut ChaCha8Rng::seed_from_u64(seed))
        } else {
            TaskSpec::default()
        };
        let init = task
            .initial_state
            .clone()
            .or(sampled.initial_state)
            .expect("initial state");
        let goal = task.goal.clone().or(sampled.goal).expect("goal");
        let h = BLOCK_HALF;
        let mut q: [f32; 9] = std::array::from_fn(|k| sim::REST_POSE[k % 3]);
        let mut blocks = Vec::with_capacity(3);
        self.goal_points.clear();
        self.goal_rot.clear();
        match self.task {
            Task::Reaching => {
                q.copy_from_slice(&init);
                for i in 0..3 {
                    let tip = sim::fingertip(i, [q[3 * i], q[3 * i + 1], q[3 * i + 2]]);
                    if tip.z < sim::TIP_RADIUS {
                        return Err(MocError::invalid(format!(
                            "task.initial_state: finger {i}'s tip would be {:.4} m below the floor",
                            sim::TIP_RADIUS - tip.z
                        )));
                    }
                }
                for g in goal.chunks_exact(3) {
                    self.goal_points.push(from_cylindrical(g[0], g[1], g[2]));
                }
            }
            _ => {
                if self.task == Task::Stacking2 {
                    blocks_apart(&init)?;
                }
                for b in init.chunks_exact(4) {
                    blocks.push(BlockInit {
                        position: from_cylindrical(b[0], b[1], b[2]),
                        rotation: Rotation::from_rotation_z(b[3]),
                        half: [h; 3],
                        fixed: false,
                    });
                }
                if self.task == Task::Stacking2 {
                    for k in 0..2 {
                        self.goal_points.push(from_cylindrical(
                            goal[0],
                            goal[1],
                            h * (1.0 + 2.0 * k as f32),
                        ));
                        self.goal_rot.push(Rotation::from_rotation_z(goal[2]));
                    }
                } else {
                    self.goal_points
                        .push(from_cylindrical(goal[0], goal[1], goal[2]));
                    self.goal_rot.push(Rotation::from_rotation_z(goal[3]));
                }
                if self.task == Task::PickAndPlace {
                    blocks.push(BlockInit {
                        position: Vector::new(0.0, 0.0, DIVIDER_HALF[2]),
                        rotation: Rotation::IDENTITY,
                        half: DIVIDER_HALF,
                        fixed: true,
                    });
                }
            }
        }
        self.sim = Sim::new(&q, &blocks, self.solver_iterations);
        self.goal = goal;
        self.t = 0;
        self.prev = self.progress(&self.sim.fingertips());
        Ok(self.obs())
    }

    fn step(&mut self, action: &[f32]) -> Result<Step> {
        self.spec.check_action(action)?;
        let q: [f32; 9] = std::array::from_fn(|k| {
            let a = action[k].clamp(-1.0, 1.0);
            let (l, h) = (self.joint_low[k], self.joint_high[k]);
            l + (a + 1.0) * 0.5 * (h - l)
        });
        self.sim.set_targets(&q);
        self.sim.step(sim::SKIP_FRAME);
        self.t += 1;
        let tips = self.sim.fingertips();
        let now = self.progress(&tips);
        let (d_goal, d_reach) = (self.prev[0] - now[0], self.prev[1] - now[1]);
        let reward = match self.task {
            Task::Reaching => 100.0 * d_reach,
            Task::Pushing | Task::PickAndPlace | Task::Stacking2 => {
                750.0 * d_goal + 250.0 * d_reach
            }
            Task::Picking => 750.0 * d_goal + 125.0 * d_reach,
        };
        self.prev = now;
        Ok(Step {
            obs: self.obs(),
            reward,
            terminated: false,
            truncated: self.t >= self.spec.episode_length,
            info: Info {
                fractional_success: now[2],
                success: now[2] > 0.9,
                achieved_goal: self.achieved_goal(),
                desired_goal: self.goal.clone(),
            },
        })
    }

    fn sample_task(&self, rng: &mut dyn RngCore) -> TaskSpec {
        let mut rng = ChaCha8Rng::seed_from_u64(rng.next_u64());
        let init_space = self.spec.initial_state.as_ref().expect("settable start");
        let goal_space = self.spec.goal.as_ref().expect("settable goal");
        match self.task {
            Task::Reaching => TaskSpec {
                initial_state: Some((0..9).map(|k| sim::REST_POSE[k % 3]).collect()),
                goal: Some(self.sample_goal_tips(&mut rng)),
            },
            Task::Picking => {
                let init = init_space.sample(&mut rng);
                let z = rng.random_range(0.08..=0.2);
                TaskSpec {
                    goal: Some(vec![init[0], init[1], z, init[3]]),
                    initial_state: Some(init),
                }
            }
            _ => {
                let init = self.sample_block_poses(&mut rng, init_space, self.task.n_blocks());
                TaskSpec {
                    initial_state: Some(init),
                    goal: Some(goal_space.sample(&mut rng)),
                }
            }
        }
    }

    fn snapshot(&self) -> StateSnapshot {
        let mut points: Vec<(SnapshotRole, [f32; 3])> = self
            .sim
            .fingertips()
            .iter()
            .map(|p| (SnapshotRole::Fingertip, p.to_array()))
            .collect();
        for b in 0..self.task.n_blocks() {
            points.push((SnapshotRole::Block, self.block_pose(b).0.to_array()));
        }
        for g in &self.goal_points {
            points.push((SnapshotRole::Goal, g.to_array()));
        }
        if self.task == Task::PickAndPlace {
            points.push((SnapshotRole::Obstacle, [0.0, 0.0, DIVIDER_HALF[2]]));
        }
        StateSnapshot { points }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inverse_kinematics_inverts_forward() {
        for i in 0..3 {
            let q = [0.3, 0.8, -1.5];
            let p = sim::fingertip(i, q);
            let q2 = inverse_kinematics_check(i, p);
            for k in 0..3 {
                assert!((q[k] - q2[k]).abs() < 1e-4, "{q:?} vs {q2:?}");
            }
        }
    }

    fn inverse_kinematics_check(i: usize, p: Vector) -> [f32; 3] {
        sim::inverse_kinematics(i, p).expect("reachable")
    }

    #[test]
    fn simulated_fingertips_match_forward_kinematics() {
        let mut env = TriFinger::new(Task::Reaching, TriFingerConfig::default()).unwrap();
        let q = [0.2, 0.7, -1.8, -0.3, 1.0, -1.8, 0.1, 0.6, -1.6];
        env.reset(1, &TaskSpec::with_initial_state(q.to_vec()))
            .unwrap();
        let (q_sim, _) = env.joint_state();
        for k in 0..9 {
            assert!(
                (q_sim[k] - q[k]).abs() < 1e-5,
                "joint {k}: {} vs {}",
                q_sim[k],
                q[k]
            );
        }
        let tips = env.fingertips();
        for i in 0..3 {
            let p = sim::fingertip(i, [q[3 * i], q[3 * i + 1], q[3 * i + 2]]);
            assert!(
                tips[i].distance(p) < 1e-4,
                "finger {i}: {:?} vs {p:?}",
                tips[i]
            );
        }
    }

    #[test]
    fn observation_dims() {
        for (task, dim) in [
            (Task::Reaching, 37),
            (Task::Pushing, 56),
            (Task::Picking, 56),
            (Task::PickAndPlace, 67),
            (Task::Stacking2, 84),
        ] {
            let mut env = TriFinger::new(task, TriFingerConfig::default()).unwrap();
            assert_eq!(env.spec().observation.dim(), dim);
            assert_eq!(env.reset(0, &TaskSpec::default()).unwrap().len(), dim);
            assert_eq!(env.step(&[0.0; 9]).unwrap().obs.len(), dim);
        }
    }
}
