//! Integration tests: the baseline teachers on synthetic students (no simulator).

use moc_api::rand::{Rng, SeedableRng};
use moc_api::rand_chacha::ChaCha8Rng;
use moc_api::registry::typed_config;
use moc_api::{
    BoxSpace, EnvSpec, EpisodeOutcome, PluginKind, TaskSpec, TaskTarget, Teacher, TeacherConfig,
    TeacherInit,
};
use serde_json::json;

/// A 2-D env whose goal box is `[-1, 1] x [0, 4]` and whose start box is `[-2, 2] x [-1, 1]`.
fn env() -> EnvSpec {
    EnvSpec {
        name: "synthetic".into(),
        observation: BoxSpace::unbounded(4),
        action: BoxSpace::uniform(2, -1.0, 1.0),
        goal: Some(BoxSpace::new(vec![-1.0, 0.0], vec![1.0, 4.0]).unwrap()),
        initial_state: Some(BoxSpace::new(vec![-2.0, -1.0], vec![2.0, 1.0]).unwrap()),
        episode_length: 10,
        layout: None,
    }
}

fn config(spec: serde_json::Value) -> Box<dyn TeacherConfig> {
    moc_plugins::link();
    typed_config::<dyn TeacherConfig>(PluginKind::Teacher, &spec).expect("teacher config")
}

fn build(spec: serde_json::Value, seed: u64) -> Box<dyn Teacher> {
    config(spec)
        .build(&TeacherInit::new(env(), seed))
        .expect("teacher builds")
}

/// The task vector of the teacher's target.
fn part(task: &TaskSpec, target: TaskTarget) -> Vec<f32> {
    target.get(task).expect("task sets the target").to_vec()
}

/// A deterministic synthetic outcome: success probability a smooth bump of the normalised task.
fn outcome(x: &[f32], space: &BoxSpace, rng: &mut ChaCha8Rng) -> EpisodeOutcome {
    let u = space.to_unit(x);
    let r2: f32 = u.iter().map(|v| v * v).sum();
    let p = (-r2 / (2.0 * 0.4 * 0.4)).exp();
    let success = rng.random::<f32>() < p;
    EpisodeOutcome {
        episode_return: p + 0.05 * rng.random::<f32>(),
        fractional_success: p,
        success,
        length: 10,
        ..Default::default()
    }
}

/// Runs `n` propose/observe rounds, returning the proposed vectors.
fn run(
    teacher: &mut dyn Teacher,
    target: TaskTarget,
    n: usize,
    rng: &mut ChaCha8Rng,
) -> Vec<Vec<f32>> {
    let e = env();
    let space = target.space(&e).unwrap().clone();
    (0..n)
        .map(|_| {
            let task = teacher.propose();
            let x = part(&task, target);
            let o = outcome(&x, &space, rng);
            teacher.observe(&task, &o);
            x
        })
        .collect()
}

/// Small-but-real configs of every teacher, so each reaches its fitted phase within the test.
fn all_teachers() -> Vec<(serde_json::Value, TaskTarget, usize)> {
    vec![
        (json!({"type": "random"}), TaskTarget::Goal, 200),
        (
            json!({"type": "random", "target": "initial-state"}),
            TaskTarget::InitialState,
            200,
        ),
        (
            json!({"type": "fixed", "task": [0.5, 3.0]}),
            TaskTarget::Goal,
            20,
        ),
        (
            json!({"type": "alp-gmm", "fit_rate": 60, "k_max": 4}),
            TaskTarget::Goal,
            300,
        ),
    ]
}

#[test]
fn proposals_inside_bounds_same_seed_same_sequence_and_checkpoints_resume() {
    for (spec, target, n) in all_teachers() {
        let e = env();
        let space = target.space(&e).unwrap().clone();
        let mut a = build(spec.clone(), 7);
        let mut b = build(spec.clone(), 7);
        let mut c = build(spec.clone(), 8);
        let sa = run(a.as_mut(), target, n, &mut ChaCha8Rng::seed_from_u64(1));
        let sb = run(b.as_mut(), target, n, &mut ChaCha8Rng::seed_from_u64(1));
        let sc = run(c.as_mut(), target, n, &mut ChaCha8Rng::seed_from_u64(1));
        for x in &sa {
            assert!(
                space.contains(x),
                "{spec}: proposal {x:?} outside {space:?}"
            );
        }
        assert_eq!(sa, sb, "{spec}: same seed, different sequence");
        if spec["type"] != "fixed" {
            assert_ne!(sa, sc, "{spec}: different seeds, same sequence");
        }

        // Checkpoint mid-run (through JSON text, as a file would), restore into a fresh teacher,
        // continue both: identical continuations.
        let mut student = ChaCha8Rng::seed_from_u64(2);
        let mut orig = build(spec.clone(), 11);
        run(orig.as_mut(), target, n / 2 + 3, &mut student);
        let text = serde_json::to_string(&orig.save().unwrap()).unwrap();
        let mut restored = build(spec.clone(), 999);
        restored.load(serde_json::from_str(&text).unwrap()).unwrap();
        let mut s1 = student.clone();
        let mut s2 = student.clone();
        let c1 = run(orig.as_mut(), target, n, &mut s1);
        let c2 = run(restored.as_mut(), target, n, &mut s2);
        assert_eq!(c1, c2, "{spec}: restored checkpoint diverged");
    }
}

#[test]
fn fixed_rejects_a_task_outside_the_box_naming_field_and_bounds() {
    let err = match config(json!({"type": "fixed", "task": [0.0, 5.0]}))
        .build(&TeacherInit::new(env(), 0))
    {
        Ok(_) => panic!("a task outside the box must be rejected"),
        Err(e) => e.to_string(),
    };
    assert!(err.contains("task[1]") && err.contains("[0, 4]"), "{err}");
    assert!(
        config(json!({"type": "fixed", "task": [0.0]}))
            .build(&TeacherInit::new(env(), 0))
            .is_err()
    );
    let unknown = typed_config::<dyn TeacherConfig>(
        PluginKind::Teacher,
        &json!({"type": "alp-gmm", "fit_rat": 3}),
    );
    assert!(unknown.is_err());
}

/// Competence grows only inside the sub-box `[0, 1] x [2, 4]` (a quarter of the goal box):
/// the reward there is the number of episodes practised inside so far / 2000 (plus noise);
/// outside it stays 0.
#[test]
fn alp_gmm_concentrates_on_the_learnable_quarter() {
    let e = env();
    let space = e.goal.clone().unwrap();
    let inside = |x: &[f32]| x[0] >= 0.0 && x[1] >= 2.0;
    let mut teacher = build(json!({"type": "alp-gmm"}), 3);
    let mut noise = ChaCha8Rng::seed_from_u64(4);
    let mut practised = 0usize;
    for _ in 0..2000 {
        let task = teacher.propose();
        let x = part(&task, TaskTarget::Goal);
        assert!(space.contains(&x));
        let r = if inside(&x) {
            practised += 1;
            (practised as f32 / 2000.0).min(1.0) + 0.01 * noise.random::<f32>()
        } else {
            0.0
        };
        teacher.observe(
            &task,
            &EpisodeOutcome {
                episode_return: r,
                ..Default::default()
            },
        );
    }
    let n = 2000;
    let share = (0..n)
        .filter(|_| inside(&part(&teacher.propose(), TaskTarget::Goal)))
        .count() as f64
        / n as f64;
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let random_share = (0..n).filter(|_| inside(&space.sample(&mut rng))).count() as f64 / n as f64;
    println!(
        "alp-gmm: {:.1}% of proposals in the learnable quarter after 2000 episodes (uniform: {:.1}%)",
        100.0 * share,
        100.0 * random_share
    );
    assert!(share >= 0.60, "alp-gmm share {share}");
}

#[test]
fn aic_picks_three_components_on_three_separated_gaussians() {
    use moc_plugins::teachers::gmm::{Criterion, EmOptions, fit_best};
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let centres = [[0.0, 0.0, 0.0], [5.0, 5.0, 0.0], [-5.0, 5.0, 5.0]];
    let normal = |rng: &mut ChaCha8Rng| {
        let (u1, u2): (f64, f64) = (1.0 - rng.random::<f64>(), rng.random());
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    };
    let data: Vec<Vec<f64>> = (0..300)
        .map(|i| {
            centres[i % 3]
                .iter()
                .map(|c| c + 0.5 * normal(&mut rng))
                .collect()
        })
        .collect();
    let (best, scores) = fit_best(
        &data,
        2..=10,
        Criterion::Aic,
        &EmOptions::default(),
        &mut rng,
    )
    .unwrap();
    println!("AIC by k: {scores:?}");
    assert_eq!(best.k(), 3, "AIC scores {scores:?}");
}

/// Success probability of a goal: a smooth bump `exp(-|u|^2 / (2 * 0.4^2))` of the goal mapped
/// to `[-1, 1]^2`; its band [0.25, 0.75] is an annulus covering ~28% of the box.
fn success_prob(space: &BoxSpace, x: &[f32]) -> f64 {
    let u = space.to_unit(x);
    let r2: f32 = u.iter().map(|v| v * v).sum();
    (-(r2 as f64) / (2.0 * 0.4 * 0.4)).exp()
}

/// Trains a GAN teacher on the synthetic success map until `updates` GAN updates are done;
/// returns the share of its next 1000 proposals whose success probability is in [0.25, 0.75],
/// and the uniform share.
fn gan_band_share(spec: serde_json::Value, updates: usize) -> (f64, f64) {
    let e = env();
    let space = e.goal.clone().unwrap();
    let config = config(spec.clone());
    let mut teacher = config.build(&TeacherInit::new(e.clone(), 21)).unwrap();
    let settings: serde_json::Value = serde_json::to_value(&config).unwrap();
    let per_update = settings["update_size"].as_u64().unwrap() as usize
        * settings["n_rollouts"].as_u64().unwrap() as usize;
    let mut rng = ChaCha8Rng::seed_from_u64(22);
    let start = std::time::Instant::now();
    for _ in 0..updates * per_update {
        let task = teacher.propose();
        let x = part(&task, TaskTarget::Goal);
        let success = rng.random::<f64>() < success_prob(&space, &x);
        teacher.observe(
            &task,
            &EpisodeOutcome {
                success,
                ..Default::default()
            },
        );
    }
    let in_band = |x: &[f32]| (0.25..=0.75).contains(&success_prob(&space, x));
    let n = 1000;
    let share = (0..n)
        .filter(|_| in_band(&part(&teacher.propose(), TaskTarget::Goal)))
        .count() as f64
        / n as f64;
    let uniform = (0..n).filter(|_| in_band(&space.sample(&mut rng))).count() as f64 / n as f64;
    println!(
        "{spec}: {updates} updates in {:.1} s: {:.1}% of proposals with success prob in [0.25, 0.75] (uniform: {:.1}%)",
        start.elapsed().as_secs_f64(),
        100.0 * share,
        100.0 * uniform
    );
    (share, uniform)
}

/// CI-sized: default nets, batch and update size, fewer iterations per update.
#[test]
fn goal_gan_generates_goals_of_intermediate_difficulty() {
    let (share, uniform) = gan_band_share(json!({"type": "goal-gan", "n_iterations": 100}), 10);
    assert!(
        share >= 0.5 && share > uniform,
        "goal-gan share {share} (uniform {uniform})"
    );
}

/// The full TeachMyAgent defaults (250 iterations per update of 100 goals x 2 rollouts).
#[test]
#[ignore = "full defaults: about a minute; run with --ignored"]
fn goal_gan_full_defaults_generate_goals_of_intermediate_difficulty() {
    let (share, uniform) = gan_band_share(json!({"type": "goal-gan"}), 20);
    assert!(
        share >= 0.5 && share > uniform,
        "goal-gan share {share} (uniform {uniform})"
    );
}
