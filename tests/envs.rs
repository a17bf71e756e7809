//! Integration tests of the environments: dimensions, determinism, robustness under random
//! and extreme actions, task specs, and scripted controllers that show the tasks are solvable.

use moc_api::rand::{Rng, SeedableRng};
use moc_api::rand_chacha::ChaCha8Rng;
use moc_api::{EnvConfig, Environment, PluginKind, TaskSpec};
use moc_envs::trifinger::{BLOCK_HALF, Task, TriFinger, TriFingerConfig, hulls, robot, scripted};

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
                (p[0] * p[0] + p[1] * p[1]).sqrt() < hulls::WALL_INNER_RADIUS,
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

// TriFinger: 3,000 steps per task (1,500 random, 1,500 extreme, several episodes each) keep
// the suite quick at the faithful physics (~2-5k env steps/s per core on a quiet machine).
#[test]
fn robust_reaching() {
    robustness("trifinger/reaching", 1_500, 1_500);
}
#[test]
fn robust_pushing() {
    robustness("trifinger/pushing", 1_500, 1_500);
}
#[test]
fn robust_picking() {
    robustness("trifinger/picking", 1_500, 1_500);
}
#[test]
fn robust_pick_and_place() {
    robustness("trifinger/pick_and_place", 1_500, 1_500);
}
#[test]
fn robust_stacking2() {
    robustness("trifinger/stacking2", 1_500, 1_500);
}
#[test]
fn robust_point_maze_and_pendulum() {
    robustness("point-maze", 10_000, 10_000);
    robustness("classic/pendulum", 10_000, 10_000);
}

fn close(a: &[f32], b: &[f32]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-5)
}

fn raw(name: &str) -> Box<dyn Environment> {
    moc_envs::link();
    moc_api::registry::typed_config::<dyn EnvConfig>(
        PluginKind::Env,
        &serde_json::json!({ "type": name, "normalize_observations": false }),
    )
    .unwrap()
    .build()
    .unwrap()
}

/// CausalWorld's `cyl2cart`, written out here rather than taken from the env it checks.
fn cyl2cart(r: f32, theta: f32, z: f32) -> [f32; 3] {
    [r * theta.cos(), r * theta.sin(), z]
}

/// A yaw as PyBullet's quaternion `[x, y, z, w]`.
fn yaw_quaternion(yaw: f32) -> [f32; 4] {
    [0.0, 0.0, (yaw / 2.0).sin(), (yaw / 2.0).cos()]
}

fn error(env: &mut dyn Environment, task: TaskSpec) -> String {
    env.reset(0, &task).unwrap_err().to_string()
}

#[test]
fn reset_honours_task_spec_and_rejects_bad_tasks() {
    let h = BLOCK_HALF;
    // Raw observations: block pose at obs[32..39], first goal pose at obs[49..56].
    for (name, init, goal) in [
        (
            "trifinger/pushing",
            vec![0.05, 1.0, h, 0.3],
            vec![0.1, -2.0, h, 1.0],
        ),
        (
            "trifinger/picking",
            vec![0.05, 1.0, 0.1, 0.3],
            vec![0.0, 0.0, 0.15, 0.3],
        ),
        (
            "trifinger/pick_and_place",
            vec![0.1, -1.5, h, 0.0],
            vec![0.11, 1.2, h, 0.5],
        ),
    ] {
        let mut env = raw(name);
        let obs = env
            .reset(
                0,
                &TaskSpec {
                    initial_state: Some(init.clone()),
                    goal: Some(goal.clone()),
                },
            )
            .unwrap();
        let p = cyl2cart(init[0], init[1], init[2]);
        let q = yaw_quaternion(init[3]);
        assert!(
            close(&obs[32..35], &p) && close(&obs[35..39], &q),
            "{name}: block {:?}",
            &obs[32..39]
        );
        let g = cyl2cart(goal[0], goal[1], goal[2]);
        let gq = yaw_quaternion(goal[3]);
        assert!(
            close(&obs[49..52], &g) && close(&obs[52..56], &gq),
            "{name}: goal {:?}",
            &obs[49..56]
        );
        // Outside the declared bounds: an error naming the field, no clamp.
        let mut bad = goal.clone();
        bad[0] = 0.5;
        let e = error(env.as_mut(), TaskSpec::with_goal(bad));
        assert!(
            e.contains("task.goal[0]") && e.contains("0.5") && e.contains("outside the bounds"),
            "{name}: {e}"
        );
        let mut bad = init.clone();
        bad[2] = 0.5;
        assert!(
            error(env.as_mut(), TaskSpec::with_initial_state(bad))
                .contains("task.initial_state[2]")
        );
    }
    // Picking's goal is above the centre (CausalWorld zeroes its radius and angle).
    let e = error(
        raw("trifinger/picking").as_mut(),
        TaskSpec::with_goal(vec![0.05, 0.0, 0.1, 0.0]),
    );
    assert!(e.contains("task.goal[0]"), "{e}");
    // Pick-and-place: on a side, and the goal on the other side of the wall.
    let mut env = raw("trifinger/pick_and_place");
    let on_wall = TaskSpec {
        initial_state: Some(vec![0.1, 0.2, h, 0.0]),
        goal: Some(vec![0.1, -1.5, h, 0.0]),
    };
    let e = error(env.as_mut(), on_wall);
    assert!(
        e.contains("task.initial_state[1]") && e.contains("pi/6"),
        "{e}"
    );
    let same_side = TaskSpec {
        initial_state: Some(vec![0.1, 1.5, h, 0.0]),
        goal: Some(vec![0.1, 1.2, h, 0.0]),
    };
    let e = error(env.as_mut(), same_side);
    assert!(
        e.contains("task.goal[1]") && e.contains("other side"),
        "{e}"
    );
    // Only the goal given: the block starts on the other side (CausalWorld's pairing).
    let mut tf = TriFinger::new(Task::PickAndPlace, &TriFingerConfig::default()).unwrap();
    tf.reset(0, &TaskSpec::with_goal(vec![0.1, -1.5, h, 0.0]))
        .unwrap();
    assert!(tf.block_pose(0).0.y > 0.05, "{:?}", tf.block_pose(0));
    // Stacking2: two blocks and a tower; blocks 3 cm into each other are refused as CausalWorld
    // refuses them.
    let mut env = raw("trifinger/stacking2");
    let init = vec![0.06, 0.0, h, 0.0, 0.06, 3.0, h, 0.2];
    let obs = env
        .reset(
            0,
            &TaskSpec {
                initial_state: Some(init),
                goal: Some(vec![0.03, 1.0, 2.0 * h, 0.0]),
            },
        )
        .unwrap();
    assert!(close(&obs[32..35], &cyl2cart(0.06, 0.0, h)));
    assert!(close(&obs[49..52], &cyl2cart(0.06, 3.0, h)));
    assert!(close(&obs[66..69], &cyl2cart(0.03, 1.0, h)));
    assert!(close(&obs[77..80], &cyl2cart(0.03, 1.0, 3.0 * h)));
    let e = error(
        env.as_mut(),
        TaskSpec::with_initial_state(vec![0.01, 0.0, h, 0.0, 0.01, 3.0, h, 0.0]),
    );
    assert!(
        e.contains("task.initial_state") && e.contains("block 0 and block 1"),
        "{e}"
    );
    // Reaching: joints at obs[1..10], goals at obs[28..37].
    let mut env = raw("trifinger/reaching");
    let q = vec![0.1, 0.8, -1.8, -0.2, 0.9, -2.0, 0.0, 0.7, -1.9];
    let goal = vec![0.1, 0.5, 0.1, 0.05, 2.5, 0.08, 0.1, -1.5, 0.05];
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
        let g = cyl2cart(goal[3 * i], goal[3 * i + 1], goal[3 * i + 2]);
        assert!(close(&obs[28 + 3 * i..31 + 3 * i], &g));
    }
    let e = error(env.as_mut(), TaskSpec::with_initial_state(vec![2.0; 9]));
    assert!(
        e.contains("task.initial_state[0]") && e.contains("[-1.57, 1]"),
        "{e}"
    );
    // Two fingertips sent to one point: refused (CausalWorld's 9.5 mm robot penetration rule).
    let meet = moc_envs::rapier3d::math::Vector::new(0.05, 0.05, 0.1);
    let mut q: Vec<f32> = (0..9).map(|k| robot::REST_POSE[k % 3]).collect();
    q[0..3].copy_from_slice(&robot::inverse_kinematics(0, meet).expect("reachable"));
    q[3..6].copy_from_slice(&robot::inverse_kinematics(1, meet).expect("reachable"));
    let e = error(env.as_mut(), TaskSpec::with_initial_state(q));
    assert!(
        e.contains("task.initial_state") && e.contains("finger 0") && e.contains("finger 1"),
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
    let e = error(env.as_mut(), TaskSpec::with_goal(vec![1.0, 1.5]));
    assert!(e.contains("task.goal") && e.contains("wall"), "{e}");
    let mut env = build("classic/pendulum");
    let obs = env
        .reset(0, &TaskSpec::with_initial_state(vec![0.5, -0.5]))
        .unwrap();
    assert_eq!(obs, vec![0.5f32.cos(), 0.5f32.sin(), -0.5]);
    assert!(env.reset(0, &TaskSpec::with_goal(vec![0.0])).is_err());
}

/// The two named settings, as a manifest gives them: CausalWorld's defaults and the paper's.
#[test]
fn causalworld_and_paper_settings() {
    moc_envs::link();
    let make = |v: serde_json::Value| {
        moc_api::registry::typed_config::<dyn EnvConfig>(PluginKind::Env, &v)
            .unwrap()
            .build()
            .unwrap()
    };
    let cw = make(serde_json::json!({ "type": "trifinger/pushing" }));
    let paper = make(serde_json::json!({ "type": "trifinger/pushing", "setting": "paper" }));
    assert_eq!(
        (cw.spec().episode_length, paper.spec().episode_length),
        (250, 833)
    );
    for (name, len) in [("trifinger/reaching", 416), ("trifinger/stacking2", 1666)] {
        let env = make(serde_json::json!({ "type": name, "setting": "paper" }));
        assert_eq!(env.spec().episode_length, len, "{name}");
    }
    // CausalWorld's defaults keep the generator's default task; the paper's resample the goal
    // every two episodes (stacking2 every episode): the env draws afresh and declares the
    // period, which the trainer holds (tests/trainer.rs).
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let a: Vec<TaskSpec> = (0..4).map(|_| cw.sample_task(&mut rng)).collect();
    assert!(a.windows(2).all(|w| w[0] == w[1]));
    let b: Vec<TaskSpec> = (0..4).map(|_| paper.sample_task(&mut rng)).collect();
    assert!(b.windows(2).all(|w| w[0] != w[1]), "{b:?}");
    assert_eq!(paper.spec().task_resample_every, 2);
    let stack = make(serde_json::json!({ "type": "trifinger/stacking2", "setting": "paper" }));
    assert_eq!(stack.spec().task_resample_every, 1);
    let c: Vec<TaskSpec> = (0..3).map(|_| stack.sample_task(&mut rng)).collect();
    assert!(c[0] != c[1] && c[1] != c[2], "{c:?}");
    // Every draw stays inside the declared spaces, and a config field overrides the setting.
    for t in b.iter().chain(&c) {
        let env = if t.goal.as_ref().unwrap().len() == 4
            && t.initial_state.as_ref().unwrap().len() == 8
        {
            &stack
        } else {
            &paper
        };
        t.validate(env.spec()).unwrap();
    }
    let seven = make(
        serde_json::json!({ "type": "trifinger/pushing", "setting": "paper", "skip_frame": 7 }),
    );
    // The paper's 10 s episodes at 250 Hz physics: 2500 / 7 = 357.1 control steps.
    assert_eq!(seven.spec().episode_length, 357);
    let bad = moc_api::registry::typed_config::<dyn EnvConfig>(
        PluginKind::Env,
        &serde_json::json!({ "type": "trifinger/pushing", "setting": "papr" }),
    );
    let e = bad.err().unwrap().to_string();
    assert!(e.contains("papr") && e.contains("paper"), "{e}");
}

/// Success of the scripted controller on tasks from the env's own sampler (goals resampled
/// every episode, CausalWorld's other defaults: skip_frame 10, normalised observations).
fn scripted(task: Task, episodes: u64) -> Vec<scripted::Outcome> {
    scripted_with(task, episodes, scripted::Grip::SCRIPTED)
}

/// [`scripted`] with another grip.
fn scripted_with(task: Task, episodes: u64, grip: scripted::Grip) -> Vec<scripted::Outcome> {
    let config = TriFingerConfig {
        goal_resample_every: Some(1),
        ..TriFingerConfig::default()
    };
    let mut env = TriFinger::new(task, &config).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    (0..episodes)
        .map(|k| {
            let t = env.sample_task(&mut rng);
            let out = scripted::run_episode_with(&mut env, k, &t, grip).unwrap();
            if std::env::var("SCRIPT_DEBUG").is_ok() {
                eprintln!("{task:?} {k}: {out:?} task {t:?}");
            }
            out
        })
        .collect()
}

fn successes(outs: &[scripted::Outcome]) -> usize {
    outs.iter().filter(|o| o.success).count()
}

/// Every picked block ends at its goal: fractional success >= 0.99 in each episode (0.992 to
/// 1.0 measured at the scripted grip's lift press, 8 mm into the faces). The press is what
/// holds it there: with none the block sags below its goal (0.905 to 0.988, mean 0.93, on the
/// same tasks), and a harder squeeze tilts it (0.983 to 0.997 at 10 mm, 0.975 to 0.979 at
/// 12 mm). Presses of 2 to 6 mm pick as well as 8 mm (1.0): this test does not tell them apart.
#[test]
fn scripted_picking() {
    let outs = scripted(Task::Picking, 4);
    assert!(
        outs.iter()
            .all(|o| o.success && o.fractional_success >= 0.99),
        "{outs:?}"
    );
    let no_press = scripted::Grip {
        lift_press: 0.0,
        ..scripted::Grip::SCRIPTED
    };
    let loose = scripted_with(Task::Picking, 4, no_press);
    let mean = loose.iter().map(|o| o.fractional_success).sum::<f32>() / loose.len() as f32;
    assert!(
        mean < 0.95,
        "without a press the block still reaches {mean}: {loose:?}"
    );
}

#[test]
fn scripted_reaching() {
    let outs = scripted(Task::Reaching, 6);
    assert!(successes(&outs) >= 6, "{outs:?}");
}

#[test]
fn scripted_pushing() {
    let outs = scripted(Task::Pushing, 6);
    assert!(successes(&outs) >= 6, "{outs:?}");
}

#[test]
fn scripted_pick_and_place() {
    let outs = scripted(Task::PickAndPlace, 8);
    assert!(successes(&outs) >= 3, "{outs:?}");
}

#[test]
fn scripted_stacking2() {
    let outs = scripted(Task::Stacking2, 8);
    assert!(successes(&outs) >= 2, "{outs:?}");
}

/// Every TriFinger task registers itself from its own file: a `Task` constant whose rules carry
/// its name, and an env plugin of that name; `Task::all` is what the registry lists.
#[test]
fn every_trifinger_task_is_registered_by_its_own_file() {
    moc_envs::link();
    let tasks: Vec<&str> = Task::all().into_iter().map(Task::name).collect();
    let mut want: Vec<&str> = TRIFINGER.iter().map(|(n, _)| *n).collect();
    want.sort();
    assert_eq!(tasks, want);
    for t in Task::all() {
        assert_eq!(t.rules().name(), t.name(), "{t:?}'s rules are its own");
        assert_eq!(Task::named(t.name()), Some(t));
    }
    assert_eq!(Task::PickAndPlace.name(), "trifinger/pick_and_place");
    assert_eq!(Task::named("trifinger/nope"), None);
    let registered: Vec<String> = moc_api::registry::names(PluginKind::Env)
        .into_iter()
        .filter(|n| n.starts_with("trifinger/"))
        .collect();
    assert_eq!(registered, want);
}
