//! Pick and place (pick_and_place.py): carry a cube over a fixed wall to a goal on the other
//! side. Block and goal lie in the sectors `|theta|` in `[pi/6, 5 pi/6]` on opposite sides.

use moc_api::rand::{Rng, RngCore};
use moc_api::{BoxSpace, MocError, Result, TaskSpec};
use std::f32::consts::PI;

use super::{Obstacle, TaskRules, cylindrical_pose, obstacle_block, pose_blocks, space, uniform};
use crate::trifinger::sim::BlockInit;
use crate::trifinger::task::{
    BLOCK_HALF, GoalShape, Memory, OBSTACLE_HALF, PICK_AND_PLACE_CARRY_HEIGHT,
    PICK_AND_PLACE_RADIUS, PICK_AND_PLACE_SECTOR, State, angle_between, frobenius,
    pick_and_place_side, pick_and_place_start, sign, velocity_change,
};

/// The pick-and-place task.
pub struct PickAndPlace;

trifinger_task!(
    PickAndPlace,
    PickAndPlaceConfig,
    "trifinger/pick_and_place",
    PickAndPlace,
    "TriFinger (CausalWorld 1.2 pick_and_place): carry a cube over a wall to a goal"
);

/// The wall (`size=[0.5, 0.015, 0.065]` at `[0, 0, 0.0325]`, `_set_up_stage_arena`).
const WALL: [Obstacle; 1] = [Obstacle {
    position: [0.0, 0.0, OBSTACLE_HALF[2]],
    half: OBSTACLE_HALF,
}];

impl TaskRules for PickAndPlace {
    fn name(&self) -> &'static str {
        "trifinger/pick_and_place"
    }

    /// 10 s per rigid object; the fixed obstacle counts.
    fn episode_seconds(&self) -> f64 {
        20.0
    }

    fn default_dense_weights(&self) -> &'static [f32] {
        &[750.0, 50.0, 250.0, 0.0, 0.005]
    }

    fn default_fractional_weight(&self) -> f32 {
        0.0
    }

    fn paper_weights(&self) -> (&'static [f32], f32) {
        (&[750.0, 50.0, 250.0, 0.0, 0.005], 1.0)
    }

    /// Either side of the wall; the sectors and the sides are checked at reset.
    fn spaces(&self) -> (BoxSpace, BoxSpace) {
        let h = BLOCK_HALF;
        let s = space(
            &[PICK_AND_PLACE_RADIUS[0], -PICK_AND_PLACE_SECTOR[1], h, -PI],
            &[PICK_AND_PLACE_RADIUS[1], PICK_AND_PLACE_SECTOR[1], h, PI],
            1,
        );
        (s.clone(), s)
    }

    /// `tool_block_position=[0, -0.09, 0.0325]`, `goal_block_position=[0, 0.09, 0.0325]`.
    fn default_task(&self) -> TaskSpec {
        TaskSpec {
            initial_state: Some(cylindrical_pose(0.0, -0.09, BLOCK_HALF).to_vec()),
            goal: Some(cylindrical_pose(0.0, 0.09, BLOCK_HALF).to_vec()),
        }
    }

    /// The block goes to a random side, the goal anywhere in the other side's sector.
    fn draw_task(&self, rng: &mut dyn RngCore) -> TaskSpec {
        let mut t = self.default_task();
        let side = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
        t.initial_state = Some(pick_and_place_start(side).to_vec());
        t.goal = Some(vec![
            uniform(rng, PICK_AND_PLACE_RADIUS[0], PICK_AND_PLACE_RADIUS[1]),
            -side * uniform(rng, PICK_AND_PLACE_SECTOR[0], PICK_AND_PLACE_SECTOR[1]),
            BLOCK_HALF,
            uniform(rng, -PI, PI),
        ]);
        t
    }

    /// A drawn goal on the start's side moves to the other side.
    fn goal_for_start(&self, initial: &[f32], mut fresh_goal: Vec<f32>) -> Vec<f32> {
        if let (Some(si), Some(sg)) = (
            pick_and_place_side(initial[1]),
            pick_and_place_side(fresh_goal[1]),
        ) && si == sg
        {
            fresh_goal[1] = -fresh_goal[1];
        }
        fresh_goal
    }

    /// The start for a caller's goal is the block on the other side.
    fn start_for_goal(&self, goal: &[f32], fresh_start: Vec<f32>) -> Vec<f32> {
        match pick_and_place_side(goal[1]) {
            Some(side) => pick_and_place_start(-side).to_vec(),
            None => fresh_start,
        }
    }

    /// The sectors and sides of `space_a`.
    fn check(&self, initial: &[f32], goal: &[f32]) -> Result<()> {
        let sector = "|theta| in [pi/6, 5 pi/6], either side of the wall (space_a)";
        let Some(si) = pick_and_place_side(initial[1]) else {
            return Err(MocError::invalid(format!(
                "task.initial_state[1] = {}: pick_and_place's block must start with {sector}",
                initial[1]
            )));
        };
        let Some(sg) = pick_and_place_side(goal[1]) else {
            return Err(MocError::invalid(format!(
                "task.goal[1] = {}: pick_and_place's goal must lie with {sector}",
                goal[1]
            )));
        };
        if si == sg {
            return Err(MocError::invalid(format!(
                "task.goal[1] = {}: pick_and_place's goal must be on the other side of the wall from the block (task.initial_state[1] = {})",
                goal[1], initial[1]
            )));
        }
        Ok(())
    }

    fn obstacles(&self) -> &'static [Obstacle] {
        &WALL
    }

    /// The block, then the fixed wall.
    fn blocks(&self, initial: &[f32]) -> Vec<BlockInit> {
        let mut blocks = pose_blocks(initial);
        blocks.extend(WALL.iter().map(obstacle_block));
        blocks
    }

    fn dense_terms(&self, prev: &Memory, now: &State, goals: &[GoalShape]) -> Vec<f32> {
        let (b, bq) = now.blocks[0];
        let (pb, pq) = prev.blocks[0];
        let g = goals[0];
        let target = if sign(b.y) != sign(g.position.y) {
            PICK_AND_PLACE_CARRY_HEIGHT
        } else {
            BLOCK_HALF
        };
        let gxy = g.position.truncate();
        vec![
            frobenius(&prev.tips, pb) - frobenius(&now.tips, b),
            (gxy - pb.truncate()).length() - (gxy - b.truncate()).length(),
            (pb.z - target).abs() - (b.z - target).abs(),
            angle_between(g.rotation, pq) - angle_between(g.rotation, bq),
            -velocity_change(&now.joint_velocities, &prev.joint_velocities),
        ]
    }

    /// `_update_task_state` leaves `previous_joint_velocities` at its reset value.
    fn update_memory(&self, memory: &mut Memory, now: &State) {
        memory.tips = now.tips;
        memory.blocks = now.blocks.clone();
    }
}
