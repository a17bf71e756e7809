//! Stacking2 (stacking2.py): stack two cubes into a goal tower; the goal is the tower's pose,
//! its two goal blocks at half and 3/2 of the tower height.

use moc_api::rand::RngCore;
use moc_api::{BoxSpace, TaskSpec};
use rapier3d::prelude::Rotation;
use std::f32::consts::PI;

use super::{TaskRules, cylindrical_pose, space, uniform};
use crate::trifinger::sim::Sim;
use crate::trifinger::task::{
    BLOCK_HALF, GoalShape, Memory, SPACE_A_HEIGHT, SPACE_A_RADIUS, State, TOWER_HEIGHT,
    bullet_quaternion, frobenius, from_cylindrical, pose_vector, velocity_change,
};

/// The stacking2 task.
pub struct Stacking2;

trifinger_task!(
    Stacking2,
    Stacking2Config,
    "trifinger/stacking2",
    Stacking2,
    "TriFinger (CausalWorld 1.2 stacking2): stack two cubes into a goal tower"
);

impl TaskRules for Stacking2 {
    fn name(&self) -> &'static str {
        "trifinger/stacking2"
    }

    fn n_blocks(&self) -> usize {
        2
    }

    fn n_goals(&self) -> usize {
        2
    }

    fn episode_seconds(&self) -> f64 {
        20.0
    }

    fn default_dense_weights(&self) -> &'static [f32] {
        &[750.0, 250.0, 250.0, 125.0, 0.005]
    }

    fn paper_weights(&self) -> (&'static [f32], f32) {
        (&[750.0, 250.0, 250.0, 125.0, 0.005], 1.0)
    }

    /// The paper resamples stacking2's tower every episode.
    fn paper_goal_resample_every(&self) -> usize {
        1
    }

    /// The tower on the floor; both blocks may start lifted.
    fn spaces(&self) -> (BoxSpace, BoxSpace) {
        let h = BLOCK_HALF;
        (
            space(
                &[0.0, -PI, TOWER_HEIGHT, -PI],
                &[SPACE_A_RADIUS, PI, TOWER_HEIGHT, PI],
                1,
            ),
            space(
                &[0.0, -PI, h, -PI],
                &[SPACE_A_RADIUS, PI, SPACE_A_HEIGHT, PI],
                2,
            ),
        )
    }

    /// Blocks at (0, 0) and (0.01, 0.08), the tower at (-0.06, -0.06).
    fn default_task(&self) -> TaskSpec {
        let h = BLOCK_HALF;
        TaskSpec {
            initial_state: Some(
                [
                    cylindrical_pose(0.0, 0.0, h),
                    cylindrical_pose(0.01, 0.08, h),
                ]
                .concat(),
            ),
            goal: Some(cylindrical_pose(-0.06, -0.06, TOWER_HEIGHT).to_vec()),
        }
    }

    /// `apply_task_generator_interventions` applies the tower's position and drops its
    /// sampled orientation (`elif`), so the tower stays unrotated.
    fn draw_task(&self, rng: &mut dyn RngCore) -> TaskSpec {
        let mut t = self.default_task();
        t.goal = Some(vec![
            uniform(rng, 0.0, SPACE_A_RADIUS),
            uniform(rng, -PI, PI),
            TOWER_HEIGHT,
            0.0,
        ]);
        t
    }

    /// `goal_block_1` at half the tower height, `goal_block_2` at 3/2 of it.
    fn goals(&self, goal: &[f32]) -> Vec<GoalShape> {
        (0..2)
            .map(|k| GoalShape {
                position: from_cylindrical(goal[0], goal[1], goal[2] * (0.5 + k as f32)),
                rotation: bullet_quaternion(Rotation::from_rotation_z(goal[3])),
            })
            .collect()
    }

    /// The pose of the two blocks' midpoint, with block 0's orientation.
    fn achieved_goal(&self, sim: &Sim) -> Vec<f32> {
        let (a, r, _, _) = sim.block_state(0);
        let (b, _, _, _) = sim.block_state(1);
        pose_vector((a + b) * 0.5, r).to_vec()
    }

    fn dense_terms(&self, prev: &Memory, now: &State, goals: &[GoalShape]) -> Vec<f32> {
        let (b1, b2) = (now.blocks[0].0, now.blocks[1].0);
        let (p1, p2) = (prev.blocks[0].0, prev.blocks[1].0);
        let (g1, g2) = (goals[0].position, goals[1].position);
        let mut r = vec![0.0f32; 5];
        if (b1 - g1).length() >= 0.02 {
            r[0] = frobenius(&prev.tips, p1) - frobenius(&now.tips, b1);
            r[1] = (g1 - p1).length() - (g1 - b1).length();
        } else {
            r[0] = frobenius(&prev.tips, p2) - frobenius(&now.tips, b2);
            let above = (b1.truncate() - b2.truncate()).length() < 0.005;
            if !above {
                r[2] = (p2.z - g2.z).abs() - (b2.z - g2.z).abs();
            }
            if b2.z > g2.z {
                r[3] = (p1.truncate() - p2.truncate()).length()
                    - (b1.truncate() - b2.truncate()).length();
            }
        }
        r[4] = -velocity_change(&now.joint_velocities, &prev.joint_velocities);
        r
    }
}
