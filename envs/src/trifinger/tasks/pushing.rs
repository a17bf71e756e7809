//! Pushing (pushing.py): push a cube to a goal pose on the floor.

use moc_api::rand::RngCore;
use moc_api::{BoxSpace, TaskSpec};
use std::f32::consts::PI;

use super::{TaskRules, cylindrical_pose, space, uniform};
use crate::trifinger::task::{
    BLOCK_HALF, GoalShape, Memory, SPACE_A_RADIUS, State, angle_between, frobenius,
};

/// The pushing task.
pub struct Pushing;

trifinger_task!(
    Pushing,
    PushingConfig,
    "trifinger/pushing",
    Pushing,
    "TriFinger (CausalWorld 1.2 pushing): push a 6.5 cm cube to a goal pose on the floor"
);

impl TaskRules for Pushing {
    fn name(&self) -> &'static str {
        "trifinger/pushing"
    }

    fn episode_seconds(&self) -> f64 {
        10.0
    }

    fn default_dense_weights(&self) -> &'static [f32] {
        &[750.0, 250.0, 100.0]
    }

    fn paper_weights(&self) -> (&'static [f32], f32) {
        (&[750.0, 250.0, 0.0], 1.0)
    }

    /// Block and goal on the floor.
    fn spaces(&self) -> (BoxSpace, BoxSpace) {
        let h = BLOCK_HALF;
        let floor = space(&[0.0, -PI, h, -PI], &[SPACE_A_RADIUS, PI, h, PI], 1);
        (floor.clone(), floor)
    }

    /// `tool_block_position=[0, -0.08, 0.0325]`, `goal_block_position=[0, 0.08, 0.0325]`.
    fn default_task(&self) -> TaskSpec {
        TaskSpec {
            initial_state: Some(cylindrical_pose(0.0, -0.08, BLOCK_HALF).to_vec()),
            goal: Some(cylindrical_pose(0.0, 0.08, BLOCK_HALF).to_vec()),
        }
    }

    fn draw_task(&self, rng: &mut dyn RngCore) -> TaskSpec {
        let mut t = self.default_task();
        let g = vec![
            uniform(rng, 0.0, SPACE_A_RADIUS),
            uniform(rng, -PI, PI),
            BLOCK_HALF,
            uniform(rng, -PI, PI),
        ];
        t.goal = Some(g);
        t
    }

    fn dense_terms(&self, prev: &Memory, now: &State, goals: &[GoalShape]) -> Vec<f32> {
        let (b, bq) = now.blocks[0];
        let (pb, pq) = prev.blocks[0];
        let g = goals[0];
        vec![
            frobenius(&prev.tips, pb) - frobenius(&now.tips, b),
            (g.position - pb).length() - (g.position - b).length(),
            angle_between(g.rotation, pq) - angle_between(g.rotation, bq),
        ]
    }
}
