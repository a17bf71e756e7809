//! Scripted controllers for the five tasks: fingertip waypoints turned into joint-position
//! targets by inverse kinematics. They show each task is solvable at CausalWorld's settings
//! (tests/envs.rs) and give a reference return for a solved episode.
//!
//! Blocks are grasped between fingertips pressed a few millimetres into opposite faces (the PD
//! error is the grip force), carried along straight segments while turning onto the goal's yaw
//! (the overlap compares bounding boxes, so yaw counts modulo a quarter turn), and let go by
//! backing the fingertips away from the faces.

use super::robot;
use super::task::{self, BLOCK_HALF, Task};
use super::{Environment, TriFinger};
use moc_api::{Result, TaskSpec};
use rapier3d::prelude::{Rotation, Vector};

/// Fingertip sphere radius (the tip of `edu/lower_link.stl`).
const TIP_RADIUS: f32 = 0.0095;
/// Height of a carried block's centre: clear of pick_and_place's 6.5 cm wall and of a block.
const CARRY_HEIGHT: f32 = 0.14;
/// Height the fingertips travel at between grasps.
const TRAVEL_HEIGHT: f32 = 0.12;
/// Distance of an open fingertip from its face.
const OPEN_GAP: f32 = 0.02;

/// What an episode of a scripted controller achieved.
#[derive(Clone, Debug, PartialEq)]
pub struct Outcome {
    /// `info.success` at the last step.
    pub success: bool,
    /// `info.fractional_success` at the last step.
    pub fractional_success: f32,
    /// Sum of the rewards.
    pub episode_return: f32,
    /// Steps taken.
    pub steps: usize,
}

/// Drives the env with the IK of fingertip targets, one waypoint after the other.
struct Driver<'a> {
    env: &'a mut TriFinger,
    q: [f32; 9],
    tips: [Vector; 3],
    outcome: Outcome,
}

impl<'a> Driver<'a> {
    fn new(env: &'a mut TriFinger) -> Self {
        let (q, _) = env.joint_state();
        let tips = env.fingertips();
        Self {
            env,
            q,
            tips,
            outcome: Outcome {
                success: false,
                fractional_success: 0.0,
                episode_return: 0.0,
                steps: 0,
            },
        }
    }

    /// Moves the targets to `tips` over the first 60% of `seconds`, then holds them.
    fn go(&mut self, seconds: f32, tips: [Vector; 3]) -> Result<()> {
        let n = ((seconds / self.env.dt()).round() as usize).max(1);
        let reach = ((n as f32 * 0.6).round() as usize).max(1);
        let from = self.tips;
        for s in 1..=n {
            if self.outcome.steps >= self.env.spec().episode_length {
                break;
            }
            let f = (s as f32 / reach as f32).min(1.0);
            for i in 0..3 {
                // An unreachable target leaves the finger where it was last sent.
                if let Some(j) = robot::inverse_kinematics(i, from[i] + (tips[i] - from[i]) * f) {
                    self.q[3 * i..3 * i + 3].copy_from_slice(&j);
                }
            }
            let step = self.env.step(&robot::normalize_action(&self.q))?;
            self.outcome.steps += 1;
            self.outcome.episode_return += step.reward;
            self.outcome.success = step.info.success;
            self.outcome.fractional_success = step.info.fractional_success;
        }
        self.tips = tips;
        Ok(())
    }

    /// Holds the last targets to the end of the episode.
    fn finish(&mut self) -> Result<()> {
        let left = self.env.spec().episode_length - self.outcome.steps;
        self.go(left as f32 * self.env.dt(), self.tips)
    }

    fn block(&self, k: usize) -> (Vector, f32) {
        let (p, r) = self.env.block_pose(k);
        (p, task::yaw_of(r))
    }
}

/// A finger's part in a grasp.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Role {
    /// On a face whose opposite face holds another finger: it presses.
    Paired(Vector),
    /// On a face with no opposite finger: it only steadies the block.
    Single(Vector),
    /// Not on the block (too few faces free): waits above its rest position.
    Parked,
}

/// Which face of a block each finger takes: the assignment of fingers to distinct faces that
/// best matches each finger's side (the direction of its rest fingertip), never a face whose
/// outward normal points along one of `avoid` (a wall or another block there); finger `skip`
/// stays out.
fn assign(p: Vector, yaw: f32, avoid: &[Vector], skip: Option<usize>) -> [Role; 3] {
    let rest = robot::fingertips(&std::array::from_fn(|k| robot::REST_POSE[k % 3]));
    let sides: [Vector; 3] = std::array::from_fn(|i| {
        let d = rest[i] - p;
        Vector::new(d.x, d.y, 0.0).normalize_or_zero()
    });
    let mut faces: Vec<Option<Vector>> = (0..4)
        .map(|k| {
            let a = yaw + k as f32 * std::f32::consts::FRAC_PI_2;
            Vector::new(a.cos(), a.sin(), 0.0)
        })
        .filter(|f| avoid.iter().all(|w| f.dot(*w) < 0.7))
        .map(Some)
        .collect();
    while faces.len() < 3 || (skip.is_some() && faces.iter().all(Option::is_some)) {
        faces.push(None);
    }
    let score = |i: usize, f: &Option<Vector>| match (skip == Some(i), f) {
        (true, None) => 10.0,
        (true, Some(_)) => -10.0,
        (false, None) => -1.5,
        (false, Some(f)) => sides[i].dot(*f),
    };
    let mut best = (f32::NEG_INFINITY, [0usize; 3]);
    for a in 0..faces.len() {
        for b in 0..faces.len() {
            for c in 0..faces.len() {
                let total = score(0, &faces[a]) + score(1, &faces[b]) + score(2, &faces[c]);
                if a != b && b != c && a != c && total > best.0 {
                    best = (total, [a, b, c]);
                }
            }
        }
    }
    let chosen = best.1.map(|k| faces[k]);
    chosen.map(|f| match f {
        Some(face) if chosen.iter().flatten().any(|o| o.dot(face) < -0.9) => Role::Paired(face),
        Some(face) => Role::Single(face),
        None => Role::Parked,
    })
}

/// Fingertip targets of a grasp of a block at `p`: `press` m into paired faces, 2 mm into a
/// single one; `gap` m outside every face when `press` is negative.
fn tips_of(p: Vector, roles: &[Role; 3], press: f32) -> [Vector; 3] {
    let rest = robot::fingertips(&std::array::from_fn(|k| robot::REST_POSE[k % 3]));
    std::array::from_fn(|i| match roles[i] {
        Role::Paired(f) => p + f * (BLOCK_HALF + TIP_RADIUS - press),
        Role::Single(f) => p + f * (BLOCK_HALF + TIP_RADIUS - press.min(0.0)),
        Role::Parked => Vector::new(rest[i].x, rest[i].y, TRAVEL_HEIGHT),
    })
}

fn raised(tips: [Vector; 3]) -> [Vector; 3] {
    tips.map(|t| Vector::new(t.x, t.y, t.z.max(TRAVEL_HEIGHT)))
}

/// The turn in `(-pi/4, pi/4]` that brings yaw `from` onto yaw `to` modulo a quarter turn.
fn quarter_turn(from: f32, to: f32) -> f32 {
    let q = std::f32::consts::FRAC_PI_2;
    let d = (to - from).rem_euclid(q);
    if d > q / 2.0 { d - q } else { d }
}

/// How a block is carried.
struct Carry<'a> {
    /// Grip (m pressed into the paired faces).
    press: f32,
    /// Turn about z on the way.
    turn: f32,
    /// Faces not to touch (normals).
    avoid: &'a [Vector],
    /// A finger that stays out.
    skip: Option<usize>,
    /// Seconds per metre of the last leg (down to the goal).
    settle: f32,
}

/// Grasps block `k`, carries its centre through `path` and lets go at the end of the path.
fn carry(d: &mut Driver, k: usize, path: &[Vector], how: Carry) -> Result<()> {
    let Carry {
        press,
        turn,
        avoid,
        skip,
        settle,
    } = how;
    let (p, yaw) = d.block(k);
    let roles = assign(p, yaw, avoid, skip);
    d.go(0.8, raised(tips_of(p, &roles, -OPEN_GAP)))?;
    d.go(0.6, tips_of(p, &roles, -OPEN_GAP))?;
    d.go(0.6, tips_of(p, &roles, press))?;
    let held = tips_of(Vector::ZERO, &roles, press);
    let target_yaw = yaw + turn;
    // Where the grasp centre is and how it is turned, versus where the block went: the
    // carried block lags the fingertips (gravity, grip), so the last leg corrects for it.
    let (mut centre, mut angle) = (p, 0.0f32);
    let place = |d: &Driver, centre: Vector, angle: f32| -> [Vector; 3] {
        let r = Rotation::from_rotation_z(angle);
        std::array::from_fn(|i| match roles[i] {
            Role::Parked => d.tips[i],
            _ => centre + r * held[i],
        })
    };
    for (j, w) in path.iter().enumerate() {
        let last = j + 1 == path.len();
        let mut target = *w;
        let mut goal_angle = turn * (j + 1) as f32 / path.len() as f32;
        if last {
            for _ in 0..2 {
                let (b, by) = d.block(k);
                let above = path[j.saturating_sub(1)];
                target += Vector::new(above.x - b.x, above.y - b.y, 0.0);
                goal_angle += quarter_turn(by, target_yaw);
                let (c, a) = (
                    centre + Vector::new(above.x - b.x, above.y - b.y, 0.0),
                    angle + quarter_turn(by, target_yaw),
                );
                d.go(0.4, place(d, c, a))?;
                (centre, angle) = (c, a);
            }
            target.z = w.z;
        }
        let pace = if last { settle } else { 6.0 };
        let seconds = 0.5 + pace * (target - centre).length() + 0.8 * (goal_angle - angle).abs();
        d.go(seconds, place(d, target, goal_angle))?;
        (centre, angle) = (target, goal_angle);
    }
    // Let go: the single finger backs off first (alone it would push the block off), then the
    // pair, then all rise.
    let (p, _) = d.block(k);
    let back = |t: Vector| {
        let away = Vector::new(t.x - p.x, t.y - p.y, 0.0).normalize_or_zero();
        t + away * (OPEN_GAP + press)
    };
    let mut tips = d.tips;
    for (i, role) in roles.iter().enumerate() {
        if matches!(role, Role::Single(_)) {
            tips[i] = back(tips[i]);
        }
    }
    d.go(0.3, tips)?;
    for (i, role) in roles.iter().enumerate() {
        if matches!(role, Role::Paired(_)) {
            tips[i] = back(tips[i]);
        }
    }
    d.go(0.5, tips)?;
    d.go(0.6, raised(d.tips))
}

/// Grip of a carried block (m pressed into the faces).
const LIFT_PRESS: f32 = 0.008;
/// Grip of a block slid along the floor.
const SLIDE_PRESS: f32 = 0.006;

/// How far the fingertip targets go into the faces of a gripped block (m).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Grip {
    /// A carried block (picking, pick_and_place, stacking2).
    pub lift_press: f32,
    /// A block slid along the floor (pushing).
    pub slide_press: f32,
}

impl Grip {
    /// The scripted controller's grip.
    pub const SCRIPTED: Grip = Grip {
        lift_press: LIFT_PRESS,
        slide_press: SLIDE_PRESS,
    };
}

/// Runs one episode of the scripted controller of the env's task on `task`.
pub fn run_episode(env: &mut TriFinger, seed: u64, task: &TaskSpec) -> Result<Outcome> {
    run_episode_with(env, seed, task, Grip::SCRIPTED)
}

/// [`run_episode`] with another grip (to measure what the press does).
pub fn run_episode_with(
    env: &mut TriFinger,
    seed: u64,
    task: &TaskSpec,
    grip: Grip,
) -> Result<Outcome> {
    env.reset(seed, task)?;
    let goals = env.goal_points();
    let goal_yaw = task::yaw_of(env.goal_shapes()[0].rotation);
    let mut d = Driver::new(env);
    let lift = |p: Vector, z: f32| Vector::new(p.x, p.y, z);
    match d.env.task() {
        Task::Reaching => d.go(2.0, [goals[0], goals[1], goals[2]])?,
        // A push in a grasp that slides the block 1 cm above the floor: it can turn the block.
        Task::Pushing => {
            let (p, yaw) = d.block(0);
            let g = goals[0];
            let path = [lift(p, BLOCK_HALF + 0.01), lift(g, BLOCK_HALF + 0.01), g];
            let how = Carry {
                press: grip.slide_press,
                turn: quarter_turn(yaw, goal_yaw),
                avoid: &[],
                skip: None,
                settle: 6.0,
            };
            carry(&mut d, 0, &path, how)?;
        }
        Task::Picking => {
            let (p, yaw) = d.block(0);
            let roles = assign(p, yaw, &[], None);
            d.go(0.8, raised(tips_of(p, &roles, -OPEN_GAP)))?;
            d.go(0.6, tips_of(p, &roles, -OPEN_GAP))?;
            d.go(0.6, tips_of(p, &roles, grip.lift_press))?;
            let g = goals[0];
            d.go(2.0, d.tips.map(|t| t + (g - p)))?;
        }
        // The face that looks away from the wall at the start looks at it at the goal, with no
        // room for a finger there: the grasp takes the other three. Finger 0, the one mounted
        // on the +y side, cannot reach down beyond the wall: for a goal on the -y side it stays
        // out and fingers 1 and 2 pinch the faces along the wall.
        Task::PickAndPlace => {
            let (p, yaw) = d.block(0);
            let g = goals[0];
            let path = [lift(p, CARRY_HEIGHT), lift(g, CARRY_HEIGHT), g];
            let away = Vector::new(0.0, p.y.signum(), 0.0);
            let (avoid, skip) = if g.y < 0.0 {
                (vec![away, -away], Some(0))
            } else {
                (vec![away], None)
            };
            // Slowly down to the goal: the two sides of a pinch lag differently and twist it.
            let how = Carry {
                press: grip.lift_press,
                turn: quarter_turn(yaw, goal_yaw),
                avoid: &avoid,
                skip,
                settle: 15.0,
            };
            carry(&mut d, 0, &path, how)?;
        }
        // Block 1 onto the lower goal, block 2 onto it; no finger between the two blocks.
        Task::Stacking2 => {
            let toward = |d: &Driver, k: usize| {
                let (a, b) = (d.block(k).0, d.block(1 - k).0);
                let v = Vector::new(b.x - a.x, b.y - a.y, 0.0);
                if v.length() < 0.13 {
                    vec![v.normalize()]
                } else {
                    vec![]
                }
            };
            for (k, g) in [(0, goals[0]), (1, goals[1] + Vector::Z * 0.005)] {
                let (p, yaw) = d.block(k);
                let path = [lift(p, CARRY_HEIGHT), lift(g, CARRY_HEIGHT), g];
                let avoid = toward(&d, k);
                let how = Carry {
                    press: grip.lift_press,
                    turn: quarter_turn(yaw, goal_yaw),
                    avoid: &avoid,
                    skip: None,
                    settle: 6.0,
                };
                carry(&mut d, k, &path, how)?;
            }
        }
        other => {
            return Err(moc_api::MocError::invalid(format!(
                "{}: no scripted controller for this task",
                other.name()
            )));
        }
    }
    d.finish()?;
    Ok(d.outcome)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grasps_take_opposite_faces_and_skip_avoided_ones() {
        let roles = assign(Vector::new(0.0, 0.0, BLOCK_HALF), 0.0, &[], None);
        let paired = roles
            .iter()
            .filter(|r| matches!(r, Role::Paired(_)))
            .count();
        assert_eq!(paired, 2, "{roles:?}");
        // A neighbour at +y: no finger on the +y face.
        let roles = assign(Vector::new(0.0, 0.0, BLOCK_HALF), 0.0, &[Vector::Y], None);
        for r in roles {
            if let Role::Paired(f) | Role::Single(f) = r {
                assert!(f.dot(Vector::Y) < 0.7, "{roles:?}");
            }
        }
        // Two faces avoided: a pinch, one finger parked.
        let roles = assign(
            Vector::new(0.0, 0.0, BLOCK_HALF),
            0.0,
            &[Vector::Y, -Vector::Y],
            None,
        );
        assert_eq!(
            roles.iter().filter(|r| **r == Role::Parked).count(),
            1,
            "{roles:?}"
        );
        // A finger told to stay out stays out.
        let roles = assign(
            Vector::new(0.0, 0.0, BLOCK_HALF),
            0.0,
            &[Vector::Y, -Vector::Y],
            Some(0),
        );
        assert_eq!(roles[0], Role::Parked, "{roles:?}");
        assert!(
            roles[1..].iter().all(|r| matches!(r, Role::Paired(_))),
            "{roles:?}"
        );
        assert!((quarter_turn(0.0, 1.5) - (1.5 - std::f32::consts::FRAC_PI_2)).abs() < 1e-6);
        assert!((quarter_turn(0.1, 0.3) - 0.2).abs() < 1e-6);
    }
}
