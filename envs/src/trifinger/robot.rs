//! The TriFinger (edu) robot as CausalWorld 1.2 simulates it: geometry from
//! `assets/robot_properties_fingers/urdf/trifinger_edu.urdf`, the PD controller of
//! `envs/robot/trifinger.py`, the limits of `envs/robot/action.py`.
//!
//! Frames: the world is CausalWorld's task frame (z = 0 on the table top; CausalWorld subtracts
//! `WorldConstants.FLOOR_HEIGHT` = 0.011 m from PyBullet's z everywhere). Finger `i` is the
//! URDF's finger `0`, `120`, `240` (CausalWorld's `robot_finger_60/120/300` links, tip links
//! `finger_tip_link_0/120/240`), in that order in every 9-vector.

use rapier3d::math::{Pose, Rotation, Vector};

/// `WorldConstants.FLOOR_HEIGHT` (configs/world_constants.py): PyBullet z of the task frame.
pub const FLOOR_HEIGHT: f32 = 0.011;
/// `base_to_trifinger_base_joint` origin z (URDF): 0.34 m above PyBullet's z = 0.
pub const ROBOT_HEIGHT: f32 = 0.34;
/// Mount of each finger in the `trifinger_base_link` frame (URDF `base_to_finger_*`):
/// `(x, y, yaw)`.
pub const FINGER_MOUNTS: [(f32, f32, f32); 3] = [
    (-0.0455, 0.0, 0.0),
    (0.02275, 0.039_404_156, -2.094_395_1),
    (0.02275, -0.039_404_156, -4.188_790_2),
];
/// `finger_upper_to_middle_joint_*` origin in the upper link frame.
pub const MIDDLE_JOINT: [f32; 3] = [0.0, -0.014, 0.0];
/// `finger_middle_to_lower_joint_*` origin in the middle link frame.
pub const LOWER_JOINT: [f32; 3] = [0.0, -0.03745, -0.16];
/// `finger_lower_to_tip_joint_*` origin in the lower link frame (the tip CausalWorld reports).
pub const TIP: [f32; 3] = [0.0, -0.008, -0.16];

/// URDF joint limits, enforced by the simulator (`limit lower/upper`).
pub const URDF_JOINT_LOW: [f32; 3] = [
    -std::f32::consts::FRAC_PI_2,
    -std::f32::consts::FRAC_PI_2,
    -std::f32::consts::PI,
];
/// URDF upper joint limits.
pub const URDF_JOINT_HIGH: [f32; 3] = [
    std::f32::consts::FRAC_PI_2,
    std::f32::consts::FRAC_PI_2,
    std::f32::consts::PI,
];
/// Joint-position action and observation bounds (`TriFingerAction.joint_positions_lower_bounds`,
/// action.py; the same in observations.py).
pub const JOINT_LOW: [f32; 3] = [-1.57, -1.2, -3.0];
/// Upper joint-position bounds (`joint_positions_upper_bounds`).
pub const JOINT_HIGH: [f32; 3] = [1.0, 1.57, 3.0];
/// Rest pose (`TriFingerRobot.get_rest_pose`: `[0, pi/4, -pi/4]` per finger).
pub const REST_POSE: [f32; 3] = [
    0.0,
    std::f32::consts::FRAC_PI_4,
    -std::f32::consts::FRAC_PI_4,
];

/// PD position gains (`TriFingerRobot._position_gains`).
pub const KP: [f32; 3] = [10.0, 10.0, 10.0];
/// PD velocity gains (`_velocity_gains`).
pub const KD: [f32; 3] = [0.1, 0.3, 0.001];
/// Extra damping applied after the first clip (`_safety_kd`, `_safety_torque_check`).
pub const SAFETY_KD: [f32; 3] = [0.08, 0.08, 0.04];
/// Torque clip (`_max_motor_torque`), N m.
pub const MAX_TORQUE: f32 = 0.36;
/// Multibody linear and angular damping (`changeDynamics(..., linearDamping=0.5,
/// angularDamping=0.5)` in `CausalWorld._create_world`; Bullet applies both per link as
/// `m v (k + k|v|)` and `I w (k + k|w|)`, btMultiBody.cpp).
pub const LINK_DAMPING: f32 = 0.5;

/// Mass properties of one link as PyBullet simulates it: mass, centre of mass and principal
/// inertia frame (link frame), principal inertia. Probed with `getDynamicsInfo` after a reset:
/// CausalWorld reloads the URDF at every reset and PyBullet then keeps the URDF's masses and
/// centres of mass but not its inertia values (the first episode uses the URDF's).
#[derive(Clone, Copy, Debug)]
pub struct LinkInertial {
    /// Mass (kg), URDF `<mass>`.
    pub mass: f32,
    /// Centre of mass in the link frame, URDF `<inertial><origin>`.
    pub com: [f32; 3],
    /// Principal inertia (kg m^2).
    pub inertia: [f32; 3],
    /// Principal inertia frame as a quaternion `[x, y, z, w]`.
    pub frame: [f32; 4],
}

/// `finger_upper_link_*`.
pub const UPPER_INERTIAL: LinkInertial = LinkInertial {
    mass: 0.14854,
    com: [-0.079, 0.0, 0.0],
    inertia: [9.430_364e-5, 5.744_23e-4, 6.043_568e-4],
    frame: [0.0, 0.0, -0.064_286_57, 0.997_931_5],
};
/// `finger_middle_link_*`.
pub const MIDDLE_INERTIAL: LinkInertial = LinkInertial {
    mass: 0.14854,
    com: [0.0, -0.019, -0.079],
    inertia: [5.934_85e-4, 5.635_802e-4, 9.279_074e-5],
    frame: [0.064_286_57, 0.0, 0.0, 0.997_931_5],
};
/// `finger_lower_link_*`.
pub const LOWER_INERTIAL: LinkInertial = LinkInertial {
    mass: 0.0307,
    com: [0.0, -0.009, -0.089],
    inertia: [9.385_363e-5, 9.482_211e-5, 4.941_089e-6],
    frame: [0.0, 0.0, 0.0, 1.0],
};
/// `finger_tip_link_*`, fixed to the lower link at [`TIP`].
pub const TIP_INERTIAL: LinkInertial = LinkInertial {
    mass: 0.01,
    com: TIP,
    inertia: [1.666_666_7e-7; 3],
    frame: [0.0, 0.0, 0.0, 1.0],
};

fn v3(a: [f32; 3]) -> Vector {
    Vector::new(a[0], a[1], a[2])
}

/// World pose of finger `i`'s base frame (`finger_base_link_*`), where its upper joint sits.
pub fn finger_base(i: usize) -> Pose {
    let (x, y, yaw) = FINGER_MOUNTS[i];
    let trifinger_base = Pose::from_parts(
        Vector::new(0.0, 0.0, ROBOT_HEIGHT - FLOOR_HEIGHT),
        Rotation::from_rotation_z(-std::f32::consts::FRAC_PI_2),
    );
    trifinger_base * Pose::from_parts(Vector::new(x, y, 0.0), Rotation::from_rotation_z(yaw))
}

/// World poses of finger `i`'s upper, middle and lower link frames for joint positions `q`.
pub fn link_poses(i: usize, q: [f32; 3]) -> [Pose; 3] {
    // Axes: upper `-x`, middle and lower `+y` (URDF `<axis>`).
    let upper = finger_base(i) * Pose::from_rotation(Rotation::from_rotation_x(-q[0]));
    let middle = upper * Pose::from_parts(v3(MIDDLE_JOINT), Rotation::from_rotation_y(q[1]));
    let lower = middle * Pose::from_parts(v3(LOWER_JOINT), Rotation::from_rotation_y(q[2]));
    [upper, middle, lower]
}

/// Forward kinematics: finger `i`'s tip (CausalWorld's end-effector position) for `q`.
pub fn fingertip(i: usize, q: [f32; 3]) -> Vector {
    link_poses(i, q)[2].transform_point(v3(TIP))
}

/// The three tips for nine joint positions.
pub fn fingertips(q: &[f32; 9]) -> [Vector; 3] {
    std::array::from_fn(|i| fingertip(i, [q[3 * i], q[3 * i + 1], q[3 * i + 2]]))
}

/// Inverse kinematics of finger `i` (the elbow branch of the rest pose, lower joint negative);
/// `None` if `p` is out of reach. Exact inverse of [`fingertip`] on that branch.
pub fn inverse_kinematics(i: usize, p: Vector) -> Option<[f32; 3]> {
    // In the base frame the tip is Rx(-q0) (x_a, d, z_a) with d the summed y offsets and
    // (x_a, z_a) a planar two-link arm of links L1 = L2 = 0.16 in the (x, z) plane.
    let local = finger_base(i).inverse_transform_point(p);
    let d = MIDDLE_JOINT[1] + LOWER_JOINT[1] + TIP[1];
    let (l1, l2) = (-LOWER_JOINT[2], -TIP[2]);
    let rho2 = local.y * local.y + local.z * local.z - d * d;
    if rho2 < 0.0 {
        return None;
    }
    let z_a = -rho2.sqrt();
    // (y, z) = Rx(-q0) (d, z_a): y = d c + z_a s, z = -d s + z_a c.
    let q0 = (local.y * z_a - local.z * d).atan2(local.y * d + local.z * z_a);
    let x_a = local.x;
    // x_a = -l1 sin q1 - l2 sin(q1 + q2), z_a = -l1 cos q1 - l2 cos(q1 + q2).
    let c2 = (x_a * x_a + z_a * z_a - l1 * l1 - l2 * l2) / (2.0 * l1 * l2);
    if !(-1.0..=1.0).contains(&c2) {
        return None;
    }
    let q2 = -c2.acos();
    let q1 = (-x_a).atan2(-z_a) - (l2 * q2.sin()).atan2(l1 + l2 * q2.cos());
    Some([q0, q1, q2])
}

/// CausalWorld's joint torques for one physics step (`compute_pd_control_torques` then
/// `_safety_torque_check`): `clip(clip(kp (q* - q) - kd v) - safety_kd v)` with the clip at
/// +-[`MAX_TORQUE`].
pub fn pd_torques(target: &[f32; 9], q: &[f32; 9], v: &[f32; 9]) -> [f32; 9] {
    std::array::from_fn(|k| {
        let j = k % 3;
        let pd = (KP[j] * (target[k] - q[k]) - KD[j] * v[k]).clamp(-MAX_TORQUE, MAX_TORQUE);
        (pd - SAFETY_KD[j] * v[k]).clamp(-MAX_TORQUE, MAX_TORQUE)
    })
}

/// Joint targets for a normalised action in `[-1, 1]^9` (`TriFingerAction.denormalize_action`
/// after `clip_action`).
pub fn denormalize_action(action: &[f32]) -> [f32; 9] {
    std::array::from_fn(|k| {
        let (l, h) = (JOINT_LOW[k % 3], JOINT_HIGH[k % 3]);
        let a = action[k].clamp(-1.0, 1.0);
        l + (a + 1.0) / 2.0 * (h - l)
    })
}

/// The normalised action that targets joint positions `q` (`normalize_action`), clipped.
pub fn normalize_action(q: &[f32; 9]) -> [f32; 9] {
    std::array::from_fn(|k| {
        let (l, h) = (JOINT_LOW[k % 3], JOINT_HIGH[k % 3]);
        (2.0 * (q[k] - l) / (h - l) - 1.0).clamp(-1.0, 1.0)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: Vector, b: [f32; 3], tol: f32) -> bool {
        a.distance(v3(b)) < tol
    }

    #[test]
    fn forward_kinematics_matches_pybullet() {
        // `end_effector_positions` printed by CausalWorld 1.2 for these joint positions
        // (benches/peers/probe_kinematics.py).
        let zero = fingertips(&[0.0; 9]);
        assert!(close(zero[0], [-0.05945, 0.0455, 0.009], 1e-5), "{zero:?}");
        assert!(close(zero[1], [0.06913, 0.02874, 0.009], 1e-5), "{zero:?}");
        assert!(
            close(zero[2], [-0.00968, -0.07424, 0.009], 1e-5),
            "{zero:?}"
        );
        let rest = fingertips(&std::array::from_fn(|k| REST_POSE[k % 3]));
        assert!(
            close(rest[0], [-0.05945, 0.15864, 0.05586], 1e-4),
            "{rest:?}"
        );
        assert!(
            close(rest[1], [0.16711, -0.02783, 0.05586], 1e-4),
            "{rest:?}"
        );
        assert!(
            close(rest[2], [-0.10766, -0.1308, 0.05586], 1e-4),
            "{rest:?}"
        );
        let q = fingertips(&[0.3, 0.5, -1.0, 0.3, 0.5, -1.0, 0.3, 0.5, -1.0]);
        assert!(close(q[0], [-0.13978, 0.0455, 0.07828], 1e-4), "{q:?}");
        assert!(close(q[1], [0.1093, 0.09831, 0.07828], 1e-4), "{q:?}");
        assert!(close(q[2], [0.03049, -0.14381, 0.07828], 1e-4), "{q:?}");
    }

    #[test]
    fn inverse_kinematics_inverts_forward() {
        for i in 0..3 {
            for q in [[0.3, 0.8, -1.5], [-0.6, -0.4, -0.3], [0.0, 1.2, -2.5]] {
                let p = fingertip(i, q);
                let q2 = inverse_kinematics(i, p).expect("reachable");
                assert!(fingertip(i, q2).distance(p) < 1e-5, "{q:?} -> {q2:?}");
                for k in 0..3 {
                    assert!((q[k] - q2[k]).abs() < 1e-3, "finger {i}: {q:?} vs {q2:?}");
                }
            }
        }
        assert!(inverse_kinematics(0, Vector::new(0.0, 0.0, 1.0)).is_none());
    }

    #[test]
    fn pd_law_clips_then_damps_then_clips() {
        let mut target = [0.0; 9];
        let q = [0.0; 9];
        let mut v = [0.0; 9];
        // Small error: kp e (no clip, no velocity).
        target[0] = 0.01;
        assert!((pd_torques(&target, &q, &v)[0] - 0.1).abs() < 1e-6);
        // Large error: clipped to 0.36, then the safety damping acts on the clipped torque.
        target[1] = 1.0;
        v[1] = 1.0;
        let t = pd_torques(&target, &q, &v)[1];
        assert!((t - (0.36 - 0.08)).abs() < 1e-6, "{t}");
        // The lower joint's kd is 0.001 and its extra damping 0.04.
        target[2] = 0.0;
        v[2] = 2.0;
        let t = pd_torques(&target, &q, &v)[2];
        assert!((t - (-0.002 - 0.08)).abs() < 1e-6, "{t}");
    }

    #[test]
    fn actions_map_onto_the_joint_bounds() {
        let low = denormalize_action(&[-1.0; 9]);
        let high = denormalize_action(&[1.0; 9]);
        for k in 0..9 {
            assert!((low[k] - JOINT_LOW[k % 3]).abs() < 1e-6, "{low:?}");
            assert!((high[k] - JOINT_HIGH[k % 3]).abs() < 1e-6, "{high:?}");
        }
        let q = [0.1, 0.2, -0.3, 0.4, -0.5, 0.6, -0.7, 0.8, -0.9];
        let back = denormalize_action(&normalize_action(&q));
        for k in 0..9 {
            assert!((back[k] - q[k]).abs() < 1e-6);
        }
        // Out-of-range actions are clipped, as `clip_action` does.
        assert_eq!(denormalize_action(&[5.0; 9]), high);
    }
}
