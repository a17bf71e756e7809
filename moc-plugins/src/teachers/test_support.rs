//! Shared helpers for the teachers' unit tests (synthetic env, contract checks).

use moc_api::{
    BoxSpace, EnvSpec, EpisodeOutcome, TaskSpec, TaskTarget, Teacher, TeacherConfig, TeacherInit,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A 2-D env whose goal box is `[-1, 1] x [0, 4]` and whose start box is `[-2, 2] x [-1, 1]`.
pub fn env() -> EnvSpec {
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

/// The goal box of [`env`].
pub fn goal_box() -> BoxSpace {
    env().goal.unwrap()
}

/// The task vector of `target`.
pub fn part(task: &TaskSpec, target: TaskTarget) -> Vec<f32> {
    target.get(task).expect("task sets the target").to_vec()
}

/// A noisy synthetic outcome: success probability a bump around the box centre.
pub fn outcome(x: &[f32], space: &BoxSpace, rng: &mut ChaCha8Rng) -> EpisodeOutcome {
    let u = space.to_unit(x);
    let r2: f32 = u.iter().map(|v| v * v).sum();
    let p = (-r2 / (2.0 * 0.4 * 0.4)).exp();
    EpisodeOutcome {
        episode_return: p + 0.05 * rng.random::<f32>(),
        fractional_success: p,
        success: rng.random::<f32>() < p,
        length: 10,
        ..Default::default()
    }
}

/// Runs `n` propose/observe rounds with [`outcome`], returning the proposed vectors.
pub fn run(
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

/// Proposals inside the box, same seed -> same sequence, another seed -> another sequence,
/// and save -> JSON text -> load into a teacher built with another seed continues identically.
pub fn check_contract(config: &dyn TeacherConfig, target: TaskTarget, n: usize) {
    let e = env();
    let space = target.space(&e).unwrap().clone();
    let build = |seed| {
        config
            .build(&TeacherInit::new(e.clone(), seed))
            .expect("teacher builds")
    };
    let (mut a, mut b, mut c) = (build(7), build(7), build(8));
    let sa = run(a.as_mut(), target, n, &mut ChaCha8Rng::seed_from_u64(1));
    let sb = run(b.as_mut(), target, n, &mut ChaCha8Rng::seed_from_u64(1));
    let sc = run(c.as_mut(), target, n, &mut ChaCha8Rng::seed_from_u64(1));
    for x in &sa {
        assert!(space.contains(x), "{config:?}: {x:?} outside {space:?}");
    }
    assert_eq!(sa, sb, "{config:?}: same seed, different sequence");
    assert_ne!(sa, sc, "{config:?}: different seeds, same sequence");

    let mut student = ChaCha8Rng::seed_from_u64(2);
    let mut orig = build(11);
    run(orig.as_mut(), target, n / 2 + 3, &mut student);
    let text = serde_json::to_string(&orig.save().unwrap()).unwrap();
    let mut restored = build(999);
    restored.load(serde_json::from_str(&text).unwrap()).unwrap();
    let (mut s1, mut s2) = (student.clone(), student);
    let c1 = run(orig.as_mut(), target, n, &mut s1);
    let c2 = run(restored.as_mut(), target, n, &mut s2);
    assert_eq!(c1, c2, "{config:?}: restored checkpoint diverged");
}

/// Share of `n` goal proposals inside the `inside` predicate, and the share of uniform ones.
pub fn shares(teacher: &mut dyn Teacher, inside: impl Fn(&[f32]) -> bool, n: usize) -> (f64, f64) {
    let space = goal_box();
    let share = (0..n)
        .filter(|_| inside(&part(&teacher.propose(), TaskTarget::Goal)))
        .count() as f64
        / n as f64;
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let uniform = (0..n).filter(|_| inside(&space.sample(&mut rng))).count() as f64 / n as f64;
    (share, uniform)
}

/// Drives `teacher` for `episodes` goal episodes where competence grows only inside the
/// quarter `[0, 1] x [2, 4]` (reward = practice count inside / `episodes`, plus noise) and stays
/// 0 outside; returns the share of proposals in the quarter afterwards and the uniform share.
pub fn learnable_quarter(teacher: &mut dyn Teacher, episodes: usize) -> (f64, f64) {
    let space = goal_box();
    let inside = |x: &[f32]| x[0] >= 0.0 && x[1] >= 2.0;
    let mut noise = ChaCha8Rng::seed_from_u64(4);
    let mut practised = 0usize;
    for _ in 0..episodes {
        let task = teacher.propose();
        let x = part(&task, TaskTarget::Goal);
        assert!(space.contains(&x));
        let r = if inside(&x) {
            practised += 1;
            (practised as f32 / episodes as f32).min(1.0) + 0.01 * noise.random::<f32>()
        } else {
            0.0
        };
        let o = EpisodeOutcome {
            episode_return: r,
            fractional_success: r.min(1.0),
            ..Default::default()
        };
        teacher.observe(&task, &o);
    }
    shares(teacher, inside, 2000)
}

#[test]
fn new_teachers_are_registered_and_reject_unknown_fields() {
    use moc_api::PluginKind;
    use moc_api::registry::typed_config;
    use serde_json::json;
    for name in ["riac", "covar-gmm", "adr", "plr"] {
        let config = typed_config::<dyn TeacherConfig>(PluginKind::Teacher, &json!({"type": name}))
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        let mut t = config.build(&TeacherInit::new(env(), 0)).unwrap();
        assert!(goal_box().contains(&part(&t.propose(), TaskTarget::Goal)));
        let bad = json!({"type": name, "no_such_field": 1});
        assert!(typed_config::<dyn TeacherConfig>(PluginKind::Teacher, &bad).is_err());
    }
}
