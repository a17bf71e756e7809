//! The TriFinger scene on rapier3d: three 3-joint fingers driven by PD joint motors, a floor,
//! a circular arena wall, blocks and an optional fixed block.

use rapier3d::prelude::*;

/// Angles of the three finger bases around the arena (radians).
pub const FINGER_ANGLES: [f32; 3] = [
    std::f32::consts::FRAC_PI_2,
    std::f32::consts::FRAC_PI_2 + 2.0 * std::f32::consts::FRAC_PI_3,
    std::f32::consts::FRAC_PI_2 + 4.0 * std::f32::consts::FRAC_PI_3,
];
/// Radial distance of a finger's upper joint from the arena centre (m).
pub const BASE_RADIUS: f32 = 0.10;
/// Height of a finger's upper joint above the floor (m).
pub const BASE_HEIGHT: f32 = 0.27;
/// Upper link length, joint 1 to joint 2 (m).
pub const L1: f32 = 0.16;
/// Lower link length, joint 2 to the fingertip centre (m).
pub const L2: f32 = 0.175;
/// Fingertip (and lower-link capsule) radius (m).
pub const TIP_RADIUS: f32 = 0.0095;
/// Joint limits per finger joint (CausalWorld's TriFinger limits).
pub const JOINT_LOW: [f32; 3] = [-1.57, 0.0, -2.7];
/// Upper joint limits per finger joint.
pub const JOINT_HIGH: [f32; 3] = [1.0, 1.57, 0.0];
/// Joint positions of the rest pose: fingertips lifted above any block.
pub const REST_POSE: [f32; 3] = [0.0, 0.9, -2.0];
/// PD stiffness (N m / rad), CausalWorld's.
pub const KP: f32 = 10.0;
/// PD damping per finger joint (N m s / rad); CausalWorld's 0.001 on the last joint left it
/// ringing at this link inertia, so that joint gets a little more.
pub const KD: [f32; 3] = [0.1, 0.3, 0.01];
/// Torque limit of each motor (N m), CausalWorld's.
pub const MAX_TORQUE: f32 = 0.36;
/// Half the side of a block (6.5 cm cubes).
pub const BLOCK_HALF: f32 = 0.0325;
/// Block mass (kg).
pub const BLOCK_MASS: f32 = 0.08;
/// Inner radius of the arena wall (m).
pub const ARENA_RADIUS: f32 = 0.19;
/// Physics step (250 Hz).
pub const DT: f32 = 0.004;
/// Physics steps per env step.
pub const SKIP_FRAME: usize = 10;
/// Half extents of pick_and_place's fixed dividing block, centred at the origin along x.
pub const DIVIDER_HALF: [f32; 3] = [0.18, 0.0075, 0.0325];

const FLOOR: Group = Group::GROUP_1;
const WALL: Group = Group::GROUP_2;
const BLOCK: Group = Group::GROUP_3;
const FINGER: Group = Group::GROUP_4;

fn groups(member: Group, filter: Group) -> InteractionGroups {
    InteractionGroups::new(member, filter, InteractionTestMode::And)
}

/// Unit radial and tangential directions of finger `i`.
pub fn finger_frame(i: usize) -> (Vector, Vector) {
    let (s, c) = FINGER_ANGLES[i].sin_cos();
    (Vector::new(c, s, 0.0), Vector::new(-s, c, 0.0))
}

/// Position of finger `i`'s upper joint.
pub fn finger_base(i: usize) -> Vector {
    let (u, _) = finger_frame(i);
    u * BASE_RADIUS + Vector::new(0.0, 0.0, BASE_HEIGHT)
}

/// Forward kinematics of finger `i`: fingertip centre for joint positions `q`.
pub fn fingertip(i: usize, q: [f32; 3]) -> Vector {
    let (u, t) = finger_frame(i);
    let vu = -(L1 * q[1].sin() + L2 * (q[1] + q[2]).sin());
    let vz = -(L1 * q[1].cos() + L2 * (q[1] + q[2]).cos());
    finger_base(i) + u * vu + t * (-vz * q[0].sin()) + Vector::Z * (vz * q[0].cos())
}

/// Inverse kinematics of finger `i` (elbow-back branch); `None` if `p` is out of reach.
pub fn inverse_kinematics(i: usize, p: Vector) -> Option<[f32; 3]> {
    let (u, t) = finger_frame(i);
    let a = p - finger_base(i);
    let (au, at, az) = (a.dot(u), a.dot(t), a.z);
    let rho = (at * at + az * az).sqrt();
    let q0 = at.atan2(-az);
    let (x, y) = (-au, rho);
    let d = (x * x + y * y - L1 * L1 - L2 * L2) / (2.0 * L1 * L2);
    if !(-1.0..=1.0).contains(&d) {
        return None;
    }
    let q2 = -d.acos();
    let q1 = x.atan2(y) - (L2 * q2.sin()).atan2(L1 + L2 * q2.cos());
    Some([q0, q1, q2])
}

/// A block to place in the scene: centre, orientation, half extents, dynamic or fixed.
#[derive(Clone, Copy, Debug)]
pub struct BlockInit {
    /// Centre.
    pub position: Vector,
    /// Orientation.
    pub rotation: Rotation,
    /// Half extents.
    pub half: [f32; 3],
    /// Fixed (the dividing block) rather than dynamic.
    pub fixed: bool,
}

/// The physics world of one TriFinger env.
pub struct Sim {
    pipeline: PhysicsPipeline,
    params: IntegrationParameters,
    islands: IslandManager,
    broad: BroadPhaseBvh,
    narrow: NarrowPhase,
    bodies: RigidBodySet,
    colliders: ColliderSet,
    impulse_joints: ImpulseJointSet,
    multibody: MultibodyJointSet,
    soft: SoftBodySet,
    ccd: CCDSolver,
    joints: [MultibodyJointHandle; 9],
    lower_links: [RigidBodyHandle; 3],
    /// Handles of the blocks, in `BlockInit` order.
    pub blocks: Vec<RigidBodyHandle>,
}

impl Sim {
    /// A scene with the fingers at joint positions `q` (holding them) and the given blocks.
    pub fn new(q: &[f32; 9], blocks: &[BlockInit], solver_iterations: usize) -> Self {
        let params = IntegrationParameters {
            dt: DT,
            num_solver_iterations: solver_iterations.max(1),
            ..Default::default()
        };
        let mut bodies = RigidBodySet::new();
        let mut colliders = ColliderSet::new();
        let mut multibody = MultibodyJointSet::new();

        // Floor: collides with blocks and fingers.
        let floor = bodies.insert(RigidBodyBuilder::fixed());
        colliders.insert_with_parent(
            ColliderBuilder::cuboid(0.3, 0.3, 0.01)
                .translation(Vector::new(0.0, 0.0, -0.01))
                .friction(0.3)
                .collision_groups(groups(FLOOR, BLOCK | FINGER)),
            floor,
            &mut bodies,
        );
        // Arena wall and lid: only blocks meet them, so they can be tall and cheap.
        let n = 16;
        let seg = ARENA_RADIUS * (std::f32::consts::PI / n as f32).tan() + 0.01;
        for k in 0..n {
            let a = k as f32 * std::f32::consts::TAU / n as f32;
            let pos = Vector::new(
                (ARENA_RADIUS + 0.01) * a.cos(),
                (ARENA_RADIUS + 0.01) * a.sin(),
                0.2,
            );
            colliders.insert_with_parent(
                ColliderBuilder::cuboid(0.01, seg, 0.2)
                    .position(Pose::from_parts(pos, Rotation::from_rotation_z(a)))
                    .collision_groups(groups(WALL, BLOCK)),
                floor,
                &mut bodies,
            );
        }
        colliders.insert_with_parent(
            ColliderBuilder::cuboid(0.3, 0.3, 0.01)
                .translation(Vector::new(0.0, 0.0, 0.41))
                .collision_groups(groups(WALL, BLOCK)),
            floor,
            &mut bodies,
        );

        let mut joints = Vec::with_capacity(9);
        let mut lower_links = Vec::with_capacity(3);
        for i in 0..3 {
            let (u, t) = finger_frame(i);
            let b = finger_base(i);
            let base = bodies.insert(RigidBodyBuilder::fixed().translation(b));
            let link = |pos: Vector, com: Vector, mass: f32, inertia: f32| {
                RigidBodyBuilder::dynamic()
                    .translation(pos)
                    .can_sleep(false)
                    .additional_mass_properties(MassProperties::new(
                        com,
                        mass,
                        Vector::splat(inertia),
                    ))
            };
            let l0 = bodies.insert(link(b, Vector::ZERO, 0.05, 2e-5));
            let l1 = bodies.insert(link(b, Vector::new(0.0, 0.0, -L1 / 2.0), 0.1, 2.2e-4));
            let knee = b - Vector::Z * L1;
            let l2 = bodies.insert(link(knee, Vector::new(0.0, 0.0, -L2 / 2.0), 0.05, 1.3e-4));
            // Only the lower link touches anything: one capsule ending in the fingertip.
            colliders.insert_with_parent(
                ColliderBuilder::capsule_from_endpoints(
                    Vector::new(0.0, 0.0, -0.06),
                    Vector::new(0.0, 0.0, -L2),
                    TIP_RADIUS,
                )
                .density(0.0)
                .friction(1.0)
                .collision_groups(groups(FINGER, FLOOR | BLOCK)),
                l2,
                &mut bodies,
            );
            let axes = [u, t, t];
            let chain = [
                (base, l0, Vector::ZERO),
                (l0, l1, Vector::ZERO),
                (l1, l2, Vector::new(0.0, 0.0, -L1)),
            ];
            for (j, (parent, child, anchor)) in chain.into_iter().enumerate() {
                let joint = RevoluteJointBuilder::new(axes[j])
                    .local_anchor1(anchor)
                    .local_anchor2(Vector::ZERO)
                    .limits([JOINT_LOW[j], JOINT_HIGH[j]])
                    .motor_model(MotorModel::ForceBased)
                    .motor_position(q[3 * i + j], KP, KD[j])
                    .motor_max_force(MAX_TORQUE);
                joints.push(
                    multibody
                        .insert(parent, child, joint, true)
                        .expect("finger joint"),
                );
            }
            lower_links.push(l2);
        }
        // Put the joints at `q` (one displacement per joint, whatever multibody it is in),
        // then forward kinematics.
        for (k, h) in joints.iter().enumerate() {
            let (mb, id) = multibody.get_mut(*h).expect("finger multibody");
            let link = mb.link(id).expect("finger link");
            let mut disp = vec![0.0; mb.ndofs()];
            disp[link.assembly_id()] = q[k] - link.joint.coords()[3];
            mb.apply_displacements(&disp);
            mb.forward_kinematics(&bodies, true);
            mb.update_rigid_bodies(&mut bodies, true);
        }

        let mut handles = Vec::with_capacity(blocks.len());
        for blk in blocks {
            let pose = Pose::from_parts(blk.position, blk.rotation);
            let builder = if blk.fixed {
                RigidBodyBuilder::fixed()
            } else {
                RigidBodyBuilder::dynamic().can_sleep(false)
            };
            let h = bodies.insert(builder.pose(pose));
            let filter = if blk.fixed {
                BLOCK | FINGER
            } else {
                FLOOR | WALL | BLOCK | FINGER
            };
            let coll = ColliderBuilder::cuboid(blk.half[0], blk.half[1], blk.half[2])
                .friction(1.0)
                .collision_groups(groups(if blk.fixed { FLOOR } else { BLOCK }, filter));
            let coll = if blk.fixed {
                coll
            } else {
                coll.mass(BLOCK_MASS)
            };
            colliders.insert_with_parent(coll, h, &mut bodies);
            handles.push(h);
        }

        Self {
            pipeline: PhysicsPipeline::new(),
            params,
            islands: IslandManager::new(),
            broad: BroadPhaseBvh::new(),
            narrow: NarrowPhase::new(),
            bodies,
            colliders,
            impulse_joints: ImpulseJointSet::new(),
            multibody,
            soft: SoftBodySet::new(),
            ccd: CCDSolver::new(),
            joints: joints.try_into().expect("nine joints"),
            lower_links: lower_links.try_into().expect("three fingers"),
            blocks: handles,
        }
    }

    /// Sets the PD targets of the nine joints.
    pub fn set_targets(&mut self, q: &[f32; 9]) {
        for (k, h) in self.joints.iter().enumerate() {
            if let Some((mb, id)) = self.multibody.get_mut(*h)
                && let Some(link) = mb.link_mut(id)
            {
                link.joint
                    .data
                    .set_motor_position(JointAxis::AngX, q[k], KP, KD[k % 3]);
            }
        }
    }

    /// Advances the physics by `n` steps.
    pub fn step(&mut self, n: usize) {
        for _ in 0..n {
            self.pipeline.step(
                Vector::new(0.0, 0.0, -9.81),
                &self.params,
                &mut self.islands,
                &mut self.broad,
                &mut self.narrow,
                &mut self.bodies,
                &mut self.colliders,
                &mut self.impulse_joints,
                &mut self.multibody,
                &mut self.soft,
                &mut self.ccd,
                &(),
                &(),
            );
        }
    }

    /// Joint positions and velocities.
    pub fn joint_state(&self) -> ([f32; 9], [f32; 9]) {
        let (mut q, mut v) = ([0.0; 9], [0.0; 9]);
        for (k, h) in self.joints.iter().enumerate() {
            if let Some((mb, id)) = self.multibody.get(*h)
                && let Some(link) = mb.link(id)
            {
                q[k] = link.joint.coords()[3];
                v[k] = mb.joint_velocity(link)[0];
            }
        }
        (q, v)
    }

    /// Fingertip centres.
    pub fn fingertips(&self) -> [Vector; 3] {
        self.lower_links.map(|h| {
            self.bodies[h]
                .position()
                .transform_point(Vector::new(0.0, 0.0, -L2))
        })
    }

    /// Pose, linear and angular velocity of block `k`.
    pub fn block_state(&self, k: usize) -> (Vector, Rotation, Vector, Vector) {
        let rb = &self.bodies[self.blocks[k]];
        let p = rb.position();
        (p.translation, p.rotation, rb.linvel(), rb.angvel())
    }
}
