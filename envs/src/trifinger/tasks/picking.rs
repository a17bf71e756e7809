//! Picking (picking.py): lift a cube to a goal height above the centre.

use moc_api::rand::RngCore;
use moc_api::{BoxSpace, TaskSpec};
use std::f32::consts::PI;

use super::{TaskRules, cylindrical_pose, space, uniform};
use crate::trifinger::task::{
    BLOCK_HALF, BLOCK_SIZE, GoalShape, Memory, PICKING_GOAL_HEIGHT, SPACE_A_HEIGHT, SPACE_A_RADIUS,
    State, frobenius, velocity_change, xy,
};

/// The picking task.
pub struct Picking;

trifinger_task!(
    Picking,
    PickingConfig,
    "trifinger/picking",
    Picking,
    "TriFinger (CausalWorld 1.2 picking): lift a 6.5 cm cube to a goal height"
);

impl TaskRules for Picking {
    fn name(&self) -> &'static str {
        "trifinger/picking"
    }

    fn episode_seconds(&self) -> f64 {
        10.0
    }

    fn default_dense_weights(&self) -> &'static [f32] {
        &[250.0, 0.0, 125.0, 0.0, 750.0, 0.0, 0.0, 0.005]
    }

    fn paper_weights(&self) -> (&'static [f32], f32) {
        (&[250.0, 0.0, 125.0, 0.0, 750.0, 0.0, 0.0, 0.005], 1.0)
    }

    /// The goal is always above the centre (`_handle_contradictory_interventions` zeroes its
    /// radius and angle); the block may start lifted.
    fn spaces(&self) -> (BoxSpace, BoxSpace) {
        let h = BLOCK_HALF;
        (
            space(
                &[0.0, 0.0, PICKING_GOAL_HEIGHT[0], -PI],
                &[0.0, 0.0, PICKING_GOAL_HEIGHT[1], PI],
                1,
            ),
            space(
                &[0.0, -PI, h, -PI],
                &[SPACE_A_RADIUS, PI, SPACE_A_HEIGHT, PI],
                1,
            ),
        )
    }

    /// `tool_block_position=[0, 0, 0.0325]`, `goal_height=0.15`.
    fn default_task(&self) -> TaskSpec {
        TaskSpec {
            initial_state: Some(cylindrical_pose(0.0, 0.0, BLOCK_HALF).to_vec()),
            goal: Some(vec![0.0, 0.0, 0.15, 0.0]),
        }
    }

    /// Only the height is drawn; the goal keeps the default orientation.
    fn draw_task(&self, rng: &mut dyn RngCore) -> TaskSpec {
        let mut t = self.default_task();
        t.goal = Some(vec![
            0.0,
            0.0,
            uniform(rng, PICKING_GOAL_HEIGHT[0], PICKING_GOAL_HEIGHT[1]),
            0.0,
        ]);
        t
    }

    fn dense_terms(&self, prev: &Memory, now: &State, goals: &[GoalShape]) -> Vec<f32> {
        let b = now.blocks[0].0;
        let pb = prev.blocks[0].0;
        let h = goals[0].position.z;
        // Mean over each tip's coordinates of |tip - block| beyond the block size; the two
        // closest fingers count.
        let mut outside: Vec<f32> = now
            .tips
            .iter()
            .map(|t| {
                (*t - b)
                    .abs()
                    .to_array()
                    .iter()
                    .map(|d| if *d < BLOCK_SIZE { 0.0 } else { *d })
                    .sum::<f32>()
                    / 3.0
            })
            .collect();
        outside.sort_by(f32::total_cmp);
        vec![
            (pb.z - h).abs() - (b.z - h).abs(),
            -(b.z - h).abs(),
            xy(pb) - xy(b),
            -xy(b),
            frobenius(&prev.tips, pb) - frobenius(&now.tips, b),
            -frobenius(&now.tips, b),
            -(outside[0] + outside[1]),
            -velocity_change(&now.joint_velocities, &prev.joint_velocities),
        ]
    }
}
