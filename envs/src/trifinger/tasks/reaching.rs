//! Reaching (reaching.py): move the three fingertips to three goal points. No blocks; the
//! start is the robot's joint positions; the goal reward is the mean absolute tip error.

use moc_api::rand::RngCore;
use moc_api::{BoxSpace, TaskSpec};
use rapier3d::prelude::Rotation;
use std::f32::consts::PI;

use super::{TaskRules, space, uniform};
use crate::trifinger::obs::ObsWriter;
use crate::trifinger::robot;
use crate::trifinger::sim::{BlockInit, Sim};
use crate::trifinger::task::{
    GOAL_SPHERE_RADIUS, GoalShape, Memory, REACHING_DEFAULT_TOP, SPACE_A_HEIGHT, SPACE_A_RADIUS,
    State, cylindrical, from_cylindrical, norm, tips_minus, velocity_change,
};

/// The reaching task.
pub struct Reaching;

trifinger_task!(
    Reaching,
    ReachingConfig,
    "trifinger/reaching",
    Reaching,
    "TriFinger (CausalWorld 1.2 reaching): move three fingertips to goal points"
);

impl TaskRules for Reaching {
    fn name(&self) -> &'static str {
        "trifinger/reaching"
    }

    fn n_blocks(&self) -> usize {
        0
    }

    fn n_goals(&self) -> usize {
        3
    }

    fn episode_seconds(&self) -> f64 {
        5.0
    }

    fn default_dense_weights(&self) -> &'static [f32] {
        &[100_000.0, 0.0, 0.0, 0.0]
    }

    fn paper_weights(&self) -> (&'static [f32], f32) {
        (&[100_000.0, 0.0, 0.0, 0.0], 0.0)
    }

    /// Goals: `goal_60/120/300` cylindrical positions, up to the default `goal_300` height
    /// (0.16, above space_a's 0.15); start: the robot's joint bounds (space_a's
    /// `joint_positions` box excludes the rest pose, so the robot's own range).
    fn spaces(&self) -> (BoxSpace, BoxSpace) {
        (
            space(
                &[0.0, -PI, GOAL_SPHERE_RADIUS],
                &[SPACE_A_RADIUS, PI, REACHING_DEFAULT_TOP],
                3,
            ),
            space(&robot::JOINT_LOW, &robot::JOINT_HIGH, 3),
        )
    }

    /// `default_goal_60/120/300` = (0, 0, 0.10 / 0.13 / 0.16), from the rest pose.
    fn default_task(&self) -> TaskSpec {
        let rest: Vec<f32> = (0..9).map(|k| robot::REST_POSE[k % 3]).collect();
        TaskSpec {
            initial_state: Some(rest),
            goal: Some(vec![0.0, 0.0, 0.10, 0.0, 0.0, 0.13, 0.0, 0.0, 0.16]),
        }
    }

    /// Radii uniform over the disc (`Stage.random_position`).
    fn draw_task(&self, rng: &mut dyn RngCore) -> TaskSpec {
        let mut t = self.default_task();
        let mut g = Vec::with_capacity(9);
        for _ in 0..3 {
            let theta = uniform(rng, -PI, PI);
            let r = uniform(rng, 0.0, SPACE_A_RADIUS * SPACE_A_RADIUS).sqrt();
            let z = uniform(rng, GOAL_SPHERE_RADIUS, SPACE_A_HEIGHT);
            g.extend_from_slice(&[r, theta, z]);
        }
        t.goal = Some(g);
        t
    }

    fn robot_start(&self, initial: &[f32]) -> [f32; 9] {
        std::array::from_fn(|k| initial[k])
    }

    fn blocks(&self, _initial: &[f32]) -> Vec<BlockInit> {
        vec![]
    }

    fn goals(&self, goal: &[f32]) -> Vec<GoalShape> {
        goal.chunks_exact(3)
            .map(|g| GoalShape {
                position: from_cylindrical(g[0], g[1], g[2]),
                rotation: Rotation::IDENTITY,
            })
            .collect()
    }

    /// The goal points only (no blocks).
    fn observe_objects(&self, w: &mut ObsWriter, _sim: &Sim, goals: &[GoalShape]) {
        for g in goals {
            w.position(g.position.to_array());
        }
    }

    /// The fingertips, cylindrical.
    fn achieved_goal(&self, sim: &Sim) -> Vec<f32> {
        sim.fingertips()
            .iter()
            .flat_map(|p| cylindrical(*p))
            .collect()
    }

    fn dense_terms(&self, prev: &Memory, now: &State, goals: &[GoalShape]) -> Vec<f32> {
        let before = norm(&tips_minus(goals, &prev.tips));
        let after = norm(&tips_minus(goals, &now.tips));
        vec![
            before - after,
            -after,
            -norm(&now.torques),
            -velocity_change(&now.joint_velocities, &prev.joint_velocities),
        ]
    }

    /// Mean absolute tip error.
    fn goal_reward(&self, now: &State, goals: &[GoalShape]) -> f32 {
        let e = tips_minus(goals, &now.tips);
        e.iter().map(|x| x.abs()).sum::<f32>() / e.len() as f32
    }

    /// Mean error below 1 cm.
    fn success(&self, goal_reward: f32) -> bool {
        goal_reward < 0.01
    }

    /// `_calculate_fractional_success`: `1 - (clip(e, 0.01, 0.03) - 0.01) / 0.02`.
    fn fractional_success(&self, goal_reward: f32) -> f32 {
        1.0 - (goal_reward.clamp(0.01, 0.03) - 0.01) / 0.02
    }
}
