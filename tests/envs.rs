//! Integration tests of the environments: dimensions, determinism, robustness under random
//! and extreme actions, task specs, and scripted controllers that show the tasks are solvable.

use moc_api::rand::{Rng, SeedableRng};
use moc_api::rand_chacha::ChaCha8Rng;
use moc_api::{EnvConfig, Environment, PluginKind, TaskSpec};
use moc_envs::rapier3d::prelude::Vector;
use moc_envs::trifinger::sim::{self, BLOCK_HALF};
use moc_envs::trifinger::{Task, TriFinger, TriFingerConfig, from_cylindrical};

const TRIFINGER: [(&str, usize); 5] = [
    ("trifinger/reaching", 37),
    ("trifinger/pushing", 56),
    ("trifinger/picking", 56),
    ("trifinger/pick_and_place", 67),
    ("trifinger/stacking2", 84),
];

fn build(name: &str) -> Box<dyn Environment> {
    moc_envs::link();
    let config = moc_api::registry::typed_config::<dyn EnvConfig>(
        PluginKind::Env,
        &serde_json::json!({ "type": name }),
    )
    .unwrap();
    config.build().unwrap()
}

fn random_action(rng: &mut ChaCha8Rng, env: &dyn Environment) -> Vec<f32> {
    let a = &env.spec().action;
    a.low
        .iter()
        .zip(&a.high)
        .map(|(l, h)| rng.random_range(*l..=*h))
        .collect()
}

#[test]
fn dimensions() {
    for (name, obs) in TRIFINGER
        .iter()
        .copied()
        .chain([("point-maze", 6), ("classic/pendulum", 3)])
    {
        let mut env = build(name);
        let act = if name == "point-maze" {
            2
        } else if name == "classic/pendulum" {
            1
        } else {
            9
        };
        assert_eq!(env.spec().observation.dim(), obs, "{name}");
        assert_eq!(env.spec().action.dim(), act, "{name}");
        assert_eq!(
            env.reset(0, &TaskSpec::default()).unwrap().len(),
            obs,
            "{name}"
        );
        assert_eq!(env.step(&vec![0.0; act]).unwrap().obs.len(), obs, "{name}");
    }
    let spec = build("trifinger/pushing").spec().clone();
    assert_eq!(spec.episode_length, 250);
    assert_eq!(build("trifinger/stacking2").spec().episode_length, 500);
    assert_eq!(build("trifinger/reaching").spec().episode_length, 125);
    assert_eq!(build("classic/pendulum").spec().action.high, vec![2.0]);
}

fn trajectory(name: &str, seed: u64, steps: usize) -> Vec<u32> {
    let mut env = build(name);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut out: Vec<u32> = env
        .reset(seed, &TaskSpec::default())
        .unwrap()
        .iter()
        .map(|x| x.to_bits())
        .collect();
    for _ in 0..steps {
        let a = random_action(&mut rng, env.as_ref());
        let s = env.step(&a).unwrap();
        out.extend(s.obs.iter().map(|x| x.to_bits()));
        out.push(s.reward.to_bits());
        if s.done() {
            env.reset(seed + 1, &TaskSpec::default()).unwrap();
        }
    }
    out
}

#[test]
fn same_seed_same_actions_bit_identical() {
    for name in TRIFINGER
        .iter()
        .map(|(n, _)| *n)
        .chain(["point-maze", "classic/pendulum"])
    {
        let steps = if name.starts_with("trifinger") {
            150
        } else {
            1000
        };
        let a = trajectory(name, 7, steps);
        assert_eq!(a, trajectory(name, 7, steps), "{name}");
        assert_ne!(
            a,
            trajectory(name, 8, steps),
            "{name}: different seeds should differ"
        );
    }
}

/// Random then extreme (+-1 per joint, switching every 10 steps) actions; checks every step.
fn robustness(name: &str, random_steps: usize, extreme_steps: usize) {
    let mut env = build(name);
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    env.reset(3, &TaskSpec::default()).unwrap();
    let dim = env.spec().action.dim();
    let mut extreme = vec![1.0f32; dim];
    let mut episode = 0;
    for t in 0..random_steps + extreme_steps {
        let a = if t < random_steps {
            random_action(&mut rng, env.as_ref())
        } else {
            if t % 10 == 0 {
                extreme = (0..dim)
                    .map(|_| if rng.random_bool(0.5) { 1.0 } else { -1.0 })
                    .collect();
            }
            let s = env.spec().action.high[0];
            extreme.iter().map(|x| x * s).collect()
        };
        let s = env.step(&a).unwrap();
        assert!(
            s.obs.iter().all(|x| x.is_finite()) && s.reward.is_finite(),
            "{name}: non-finite at step {t}"
        );
        for p in env.snapshot().of(moc_api::env::SnapshotRole::Block) {
            assert!(
                p[2] > BLOCK_HALF - 0.01,
                "{name}: block below the floor at step {t}: {p:?}"
            );
            assert!(
                (p[0] * p[0] + p[1] * p[1]).sqrt() < sim::ARENA_RADIUS,
                "{name}: block outside the arena at step {t}: {p:?}"
            );
        }
        for p in env.snapshot().of(moc_api::env::SnapshotRole::Fingertip) {
            assert!(
                p[2] > 0.0,
                "{name}: fingertip below the floor at step {t}: {p:?}"
            );
        }
        if s.done() {
            episode += 1;
            env.reset(3 + episode, &TaskSpec::default()).unwrap();
        }
    }
}

// TriFinger: 10,000 steps per task (5,000 random, 5,000 extreme) to keep the suite quick.
#[test]
fn robust_reaching() {
    robustness("trifinger/reaching", 10_000, 10_000);
}
#[test]
fn robust_pushing() {
    robustness("trifinger/pushing", 10_000, 10_000);
}
#[test]
fn robust_picking() {
    robustness("trifinger/picking", 10_000, 10_000);
}
#[test]
fn robust_pick_and_place() {
    robustness("trifinger/pick_and_place", 10_000, 10_000);
}
#[test]
fn robust_stacking2() {
    robustness("trifinger/stacking2", 10_000, 10_000);
}
#[test]
fn robust_point_maze_and_pendulum() {
    robustness("point-maze", 10_000, 10_000);
    robustness("classic/pendulum", 10_000, 10_000);
}

fn close(a: &[f32], b: &[f32]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-5)
}

#[test]
fn reset_honours_task_spec_and_rejects_out_of_bounds() {
    let h = BLOCK_HALF;
    // Block tasks: block pose at obs[32..39], first goal pose at obs[49..56].
    for (name, init, goal) in [
        (
            "trifinger/pushing",
            vec![0.05, 1.0, h, 0.3],
            vec![0.1, -2.0, h, 1.0],
        ),
        (
            "trifinger/picking",
            vec![0.05, 1.0, h, 0.3],
            vec![0.05, 1.0, 0.15, 0.3],
        ),
        (
            "trifinger/pick_and_place",
            vec![0.1, -1.5, h, 0.0],
            vec![0.11, 1.2, h, 0.5],
        ),
    ] {
        let mut env = build(name);
        let obs = env
            .reset(
                0,
                &TaskSpec {
                    initial_state: Some(init.clone()),
                    goal: Some(goal.clone()),
                },
            )
            .unwrap();
        let p = from_cylindrical(init[0], init[1], init[2]);
        let q = moc_envs::rapier3d::math::Rotation::from_rotation_z(init[3]);
        assert!(
            close(&obs[32..35], &p.to_array()) && close(&obs[35..39], &q.to_array()),
            "{name}: block {:?}",
            &obs[32..39]
        );
        let g = from_cylindrical(goal[0], goal[1], goal[2]);
        let gq = moc_envs::rapier3d::math::Rotation::from_rotation_z(goal[3]);
        assert!(
            close(&obs[49..52], &g.to_array()) && close(&obs[52..56], &gq.to_array()),
            "{name}: goal {:?}",
            &obs[49..56]
        );
        let mut bad = goal.clone();
        bad[0] = 0.5;
        let e = env
            .reset(0, &TaskSpec::with_goal(bad))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("task.goal[0]") && e.contains("0.5") && e.contains("outside the bounds"),
            "{name}: {e}"
        );
        let mut bad = init.clone();
        bad[2] = 0.5;
        let e = env
            .reset(0, &TaskSpec::with_initial_state(bad))
            .unwrap_err()
            .to_string();
        assert!(e.contains("task.initial_state[2]"), "{name}: {e}");
    }
    // Stacking2: two blocks and a tower.
    let mut env = build("trifinger/stacking2");
    let init = vec![0.06, 0.0, h, 0.0, 0.06, 3.0, h, 0.2];
    let obs = env
        .reset(
            0,
            &TaskSpec {
                initial_state: Some(init.clone()),
                goal: Some(vec![0.03, 1.0, 0.4]),
            },
        )
        .unwrap();
    assert!(close(
        &obs[32..35],
        &from_cylindrical(0.06, 0.0, h).to_array()
    ));
    assert!(close(
        &obs[49..52],
        &from_cylindrical(0.06, 3.0, h).to_array()
    ));
    assert!(close(
        &obs[66..69],
        &from_cylindrical(0.03, 1.0, h).to_array()
    ));
    assert!(close(
        &obs[77..80],
        &from_cylindrical(0.03, 1.0, 3.0 * h).to_array()
    ));
    let e = env
        .reset(
            0,
            &TaskSpec::with_initial_state(vec![0.02, 0.0, h, 0.0, 0.02, 3.0, h, 0.0]),
        )
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("task.initial_state") && e.contains("overlap"),
        "{e}"
    );
    // Reaching: joints at obs[1..10], goals at obs[28..37].
    let mut env = build("trifinger/reaching");
    let q = vec![0.1, 0.8, -1.8, -0.2, 0.9, -2.0, 0.0, 0.7, -1.9];
    let goal = vec![0.1, 0.5, 0.1, 0.05, 2.5, 0.08, 0.12, -1.5, 0.05];
    let obs = env
        .reset(
            0,
            &TaskSpec {
                initial_state: Some(q.clone()),
                goal: Some(goal.clone()),
            },
        )
        .unwrap();
    assert!(close(&obs[1..10], &q), "{:?}", &obs[1..10]);
    for i in 0..3 {
        let g = from_cylindrical(goal[3 * i], goal[3 * i + 1], goal[3 * i + 2]);
        assert!(close(&obs[28 + 3 * i..31 + 3 * i], &g.to_array()));
    }
    let e = env
        .reset(0, &TaskSpec::with_initial_state(vec![2.0; 9]))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("task.initial_state[0]") && e.contains("[-1.57, 1]"),
        "{e}"
    );
    // Point maze and pendulum.
    let mut env = build("point-maze");
    let obs = env
        .reset(
            0,
            &TaskSpec {
                initial_state: Some(vec![2.5, 1.5]),
                goal: Some(vec![0.5, 2.5]),
            },
        )
        .unwrap();
    assert_eq!((&obs[0..2], &obs[4..6]), (&[2.5, 1.5][..], &[0.5, 2.5][..]));
    let e = env
        .reset(0, &TaskSpec::with_goal(vec![1.0, 1.5]))
        .unwrap_err()
        .to_string();
    assert!(e.contains("task.goal") && e.contains("wall"), "{e}");
    let mut env = build("classic/pendulum");
    let obs = env
        .reset(0, &TaskSpec::with_initial_state(vec![0.5, -0.5]))
        .unwrap();
    assert_eq!(obs, vec![0.5f32.cos(), 0.5f32.sin(), -0.5]);
    assert!(env.reset(0, &TaskSpec::with_goal(vec![0.0])).is_err());
}

#[test]
fn scripted_reaching_succeeds() {
    let mut env = TriFinger::new(Task::Reaching, TriFingerConfig::default()).unwrap();
    let mut wins = 0;
    for trial in 0..10u64 {
        let task = env.sample_task(&mut ChaCha8Rng::seed_from_u64(100 + trial));
        env.reset(trial, &task).unwrap();
        let goals: Vec<Vector> = env.goal_points().to_vec();
        let mut q = [0.0f32; 9];
        for i in 0..3 {
            q[3 * i..3 * i + 3]
                .copy_from_slice(&sim::inverse_kinematics(i, goals[i]).expect("goal reachable"));
        }
        let a = env.action_for(&q);
        let mut frac = 0.0;
        for _ in 0..50 {
            frac = env.step(&a).unwrap().info.fractional_success;
        }
        wins += (frac > 0.9) as usize;
    }
    assert!(wins >= 9, "scripted reaching succeeded on {wins}/10 goals");
}

#[test]
fn scripted_push_moves_cube_halfway() {
    let mut env = TriFinger::new(Task::Pushing, TriFingerConfig::default()).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut wins = 0;
    let mut report = vec![];
    for trial in 0..10u64 {
        let (r0, th0) = (
            rng.random_range(0.0..0.04f32),
            rng.random_range(-3.1..3.1f32),
        );
        let p0 = from_cylindrical(r0, th0, BLOCK_HALF);
        let ang = rng.random_range(-3.1..3.1f32);
        let dir = Vector::new(ang.cos(), ang.sin(), 0.0);
        let g = p0 + dir * 0.08;
        let gc = [
            (g.x * g.x + g.y * g.y).sqrt(),
            g.y.atan2(g.x),
            BLOCK_HALF,
            0.0,
        ];
        let init = vec![r0, th0, BLOCK_HALF, 0.0];
        env.reset(
            trial,
            &TaskSpec {
                initial_state: Some(init),
                goal: Some(gc.to_vec()),
            },
        )
        .unwrap();
        // The finger whose base lies most behind the block pushes; the others stay at rest.
        let f = (0..3)
            .max_by(|a, b| {
                let da = -sim::finger_frame(*a).0.dot(dir);
                let db = -sim::finger_frame(*b).0.dot(dir);
                da.partial_cmp(&db).unwrap()
            })
            .unwrap();
        let mut q: [f32; 9] = std::array::from_fn(|k| sim::REST_POSE[k % 3]);
        let back = BLOCK_HALF + sim::TIP_RADIUS + 0.01;
        for t in 0..200 {
            let (p, _) = env.block_pose(0);
            let behind = Vector::new(p.x, p.y, 0.03) - dir * back;
            let target = if t < 15 {
                behind + Vector::Z * 0.08
            } else if t < 30 {
                behind
            } else {
                // Push hard while the goal is ahead, ease off near it so the cube stops there.
                behind + dir * ((g - p).dot(dir) + 0.01).clamp(0.0, 0.06)
            };
            if let Some(j) = sim::inverse_kinematics(f, target) {
                q[3 * f..3 * f + 3].copy_from_slice(&j);
            }
            let a = env.action_for(&q);
            env.step(&a).unwrap();
            if std::env::var("PUSH_DEBUG").is_ok() && t % 20 == 0 {
                eprintln!(
                    "trial {trial} t {t} f {f} tip {:?} target {target:?} block {p:?}",
                    env.fingertips()[f]
                );
            }
        }
        let d = env.block_pose(0).0.distance(g);
        report.push(d);
        wins += (d <= 0.04) as usize;
    }
    assert!(
        wins >= 8,
        "scripted push got half way in {wins}/10 trials; final distances {report:?}"
    );
}
