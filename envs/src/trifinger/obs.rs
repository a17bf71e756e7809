//! CausalWorld's structured observation: the fields of `_task_robot_observation_keys` and
//! `_task_stage_observation_keys` in order, each normalised to `[-1, 1]` over its bounds
//! (`normalize_observation_for_key`, envs/robot/observations.py and envs/scene/observations.py)
//! unless its bounds are equal (the type ids).

use std::f32::consts::PI;

/// `time_left_for_task` lower bound (`BaseTask.init_task`: `[0, max_episode_length]` seconds).
pub const TIME_LOW: f32 = 0.0;
/// `joint_velocities` bounds (observations.py: +-50 rad/s).
pub const JOINT_VELOCITY: f32 = 50.0;
/// `end_effector_positions` and `*_cartesian_position` bounds (`[-0.5, -0.5, 0]`..`[0.5]*3`).
pub const POSITION_LOW: [f32; 3] = [-0.5, -0.5, 0.0];
/// Upper position bound.
pub const POSITION_HIGH: [f32; 3] = [0.5, 0.5, 0.5];
/// `*_orientation` bounds (objects.py: +-10 per quaternion component).
pub const ORIENTATION: f32 = 10.0;
/// `*_size` bounds (`[0.03]*3`..`[0.1]*3`).
pub const SIZE: [f32; 2] = [0.03, 0.1];
/// `*_linear_velocity` bounds (+-0.5 m/s).
pub const LINEAR_VELOCITY: f32 = 0.5;
/// `*_angular_velocity` bounds (+-pi rad/s).
pub const ANGULAR_VELOCITY: f32 = PI;
/// Type id of a cube (`Cuboid._define_type_id`).
pub const TYPE_BLOCK: f32 = 1.0;
/// Type id of a fixed cube (`StaticCuboid._define_type_id`).
pub const TYPE_OBSTACLE: f32 = 10.0;
/// Type id of a goal cube (`SCuboid._define_type_id`).
pub const TYPE_GOAL: f32 = 20.0;

/// Range of CausalWorld's type ids: `Cuboid` 1, `MeshObject` 2, `StaticCuboid` 10, `SCuboid`
/// 20, `SSphere` 21, `SMeshObject` 23 (objects.py, silhouette.py).
pub const TYPE_IDS: [f32; 2] = [1.0, 23.0];

/// Writes observation fields and records each dimension's declared bounds.
pub struct ObsWriter {
    normalize: bool,
    /// The observation.
    pub values: Vec<f32>,
    /// Declared lower bound of each dimension.
    pub low: Vec<f32>,
    /// Declared upper bound of each dimension.
    pub high: Vec<f32>,
}

impl ObsWriter {
    /// An empty observation; `normalize` maps every field but the type ids to `[-1, 1]`.
    pub fn new(normalize: bool, capacity: usize) -> Self {
        Self {
            normalize,
            values: Vec::with_capacity(capacity),
            low: Vec::with_capacity(capacity),
            high: Vec::with_capacity(capacity),
        }
    }

    /// One field with per-dimension bounds.
    pub fn field(&mut self, x: &[f32], lo: &[f32], hi: &[f32]) {
        let constant = lo == hi;
        for k in 0..x.len() {
            let (l, h) = (lo[k], hi[k]);
            if self.normalize && !constant {
                self.values.push(2.0 * (x[k] - l) / (h - l) - 1.0);
                self.low.push(-1.0);
                self.high.push(1.0);
            } else {
                self.values.push(x[k]);
                self.low.push(l);
                self.high.push(h);
            }
        }
    }

    /// A field that never changes, normalised like [`ObsWriter::field`], its declared bounds
    /// widened to contain it: CausalWorld normalises pick_and_place's 0.5 m obstacle over the
    /// size bounds `[0.03, 0.1]` (12.43 after normalisation) and declares `[-1, 1]`, which its
    /// own first observation violates (Gymnasium's checker refuses that).
    pub fn constant(&mut self, x: &[f32], lo: &[f32], hi: &[f32]) {
        let start = self.values.len();
        self.field(x, lo, hi);
        for k in start..self.values.len() {
            self.low[k] = self.low[k].min(self.values[k]);
            self.high[k] = self.high[k].max(self.values[k]);
        }
    }

    /// A field whose dimensions share the bounds `[lo, hi]`.
    pub fn uniform(&mut self, x: &[f32], lo: f32, hi: f32) {
        let n = x.len();
        self.field(x, &vec![lo; n], &vec![hi; n]);
    }

    /// A `*_type` field, never normalised. CausalWorld declares it `[id, id]`; we declare the
    /// range of its type ids, [`TYPE_IDS`], because Gymnasium's checker refuses a box with equal
    /// bounds (the Python bindings run it).
    pub fn type_id(&mut self, id: f32) {
        self.values.push(id);
        self.low.push(TYPE_IDS[0]);
        self.high.push(TYPE_IDS[1]);
    }

    /// A `*_cartesian_position` or `end_effector_positions` field.
    pub fn position(&mut self, p: [f32; 3]) {
        self.field(&p, &POSITION_LOW, &POSITION_HIGH);
    }

    /// A `*_size` field.
    pub fn size(&mut self, s: [f32; 3]) {
        self.uniform(&s, SIZE[0], SIZE[1]);
    }

    /// An `*_orientation` quaternion `[x, y, z, w]`.
    pub fn orientation(&mut self, q: [f32; 4]) {
        self.uniform(&q, -ORIENTATION, ORIENTATION);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normalises_over_bounds_and_keeps_type_ids() {
        let mut w = ObsWriter::new(true, 8);
        w.type_id(TYPE_GOAL);
        w.position([0.0, 0.08, 0.0325]);
        w.uniform(&[25.0], -JOINT_VELOCITY, JOINT_VELOCITY);
        w.size([0.065; 3]);
        // CausalWorld 1.2 prints [20, 0, 0.16, -0.87, 0.5, 0, 0, 0] for this goal block.
        let want = [20.0, 0.0, 0.16, -0.87, 0.5, 0.0, 0.0, 0.0];
        for (a, b) in w.values.iter().zip(want) {
            assert!((a - b).abs() < 1e-6, "{:?}", w.values);
        }
        assert_eq!(w.values[0], 20.0);
        assert_eq!((w.low[0], w.high[0]), (1.0, 23.0));
        assert_eq!((w.low[1], w.high[1]), (-1.0, 1.0));
        // A constant outside its bounds keeps CausalWorld's value and widens the declaration.
        let mut c = ObsWriter::new(true, 1);
        c.constant(&[0.5], &[SIZE[0]], &[SIZE[1]]);
        assert!((c.values[0] - 12.428_572).abs() < 1e-4, "{:?}", c.values);
        assert_eq!((c.low[0], c.high[0]), (-1.0, c.values[0]));
        let mut raw = ObsWriter::new(false, 3);
        raw.position([0.0, 0.08, 0.0325]);
        assert_eq!(raw.values, vec![0.0, 0.08, 0.0325]);
        assert_eq!(raw.low, POSITION_LOW.to_vec());
    }
}
