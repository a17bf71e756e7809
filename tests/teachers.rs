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

// ------------------------------------------------------------------------------------------
// Point-maze toy: a synthetic student whose competence frontier grows where it practises
// ------------------------------------------------------------------------------------------

/// Geodesic distance from the maze's default start over free space (Dijkstra on a 0.05 grid).
struct MazeDistance {
    step: f32,
    n: usize,
    dist: Vec<f32>,
}

impl MazeDistance {
    fn new(maze: &moc_envs::point_maze::PointMaze) -> Self {
        let step = 0.05f32;
        let n = (moc_envs::point_maze::SIZE / step).round() as usize + 1;
        let free = |i: usize, j: usize| maze.is_free([i as f32 * step, j as f32 * step]);
        let mut dist = vec![f32::INFINITY; n * n];
        let start = moc_envs::point_maze::DEFAULT_START;
        let s = (
            (start[0] / step).round() as usize,
            (start[1] / step).round() as usize,
        );
        dist[s.0 * n + s.1] = 0.0;
        let mut heap = std::collections::BinaryHeap::new();
        heap.push((std::cmp::Reverse(0u64), s.0, s.1));
        while let Some((std::cmp::Reverse(dk), i, j)) = heap.pop() {
            let d = dk as f32 / 1e6;
            if d > dist[i * n + j] {
                continue;
            }
            for (di, dj) in [
                (-1i64, 0i64),
                (1, 0),
                (0, -1),
                (0, 1),
                (-1, -1),
                (-1, 1),
                (1, -1),
                (1, 1),
            ] {
                let (a, b) = (i as i64 + di, j as i64 + dj);
                if a < 0 || b < 0 || a >= n as i64 || b >= n as i64 {
                    continue;
                }
                let (a, b) = (a as usize, b as usize);
                if !free(a, b) || (di != 0 && dj != 0 && !(free(a, j) && free(i, b))) {
                    continue;
                }
                let nd = d + step * ((di * di + dj * dj) as f32).sqrt();
                if nd < dist[a * n + b] {
                    dist[a * n + b] = nd;
                    heap.push((std::cmp::Reverse((nd * 1e6) as u64), a, b));
                }
            }
        }
        Self { step, n, dist }
    }

    fn at(&self, g: &[f32]) -> f32 {
        let i = ((g[0] / self.step).round() as usize).min(self.n - 1);
        let j = ((g[1] / self.step).round() as usize).min(self.n - 1);
        self.dist[i * self.n + j]
    }
}

/// What one toy run measured.
#[derive(Debug, Default, Clone, Copy)]
struct ToyRun {
    /// Competence radius (geodesic) at the end.
    radius: f64,
    /// Share of proposals the maze rejected (inside the bar).
    rejected: f64,
    /// Share of episodes whose goal had success probability in [0.25, 0.75].
    band: f64,
    /// Whether every proposal was rejected.
    all_rejected: bool,
}

/// `episodes` goal episodes in the U-maze: success probability `sigmoid((R - d(g)) / 0.15)`,
/// `d` the geodesic distance from the start, `R` the competence radius (0.6 at first), which
/// grows by 0.003 after every episode whose success probability lies in [0.1, 0.9] (practice at
/// the frontier). A goal inside the bar is rejected (`task_rejected`) and the teacher asked
/// again, up to 8 times, then the episode runs on a uniform free goal, as the trainer does.
fn maze_toy(spec: &serde_json::Value, seed: u64, episodes: usize) -> ToyRun {
    use moc_envs::point_maze::{PointMaze, PointMazeConfig};
    let maze = PointMaze::new(PointMazeConfig::default()).unwrap();
    let geo = MazeDistance::new(&maze);
    let env_spec = moc_api::Environment::spec(&maze).clone();
    let feasible_task =
        moc_api::Environment::sample_task(&maze, &mut ChaCha8Rng::seed_from_u64(seed ^ 77));
    let mut teacher = config(spec.clone())
        .build(&TeacherInit {
            env: env_spec,
            seed,
            feasible_task,
        })
        .expect("teacher builds");
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 99);
    let (mut radius, mut proposals, mut rejected, mut band) = (0.6f64, 0usize, 0usize, 0usize);
    for _ in 0..episodes {
        let mut task = None;
        for _ in 0..8 {
            let t = teacher.propose();
            proposals += 1;
            let g = t.goal.clone().expect("goal teacher");
            if maze.is_free([g[0], g[1]]) {
                task = Some(t);
                break;
            }
            rejected += 1;
            teacher.task_rejected(&t);
        }
        let task = task.unwrap_or_else(|| {
            TaskSpec::with_goal(
                moc_api::Environment::sample_task(&maze, &mut rng)
                    .goal
                    .unwrap(),
            )
        });
        let d = geo.at(task.goal.as_ref().unwrap()) as f64;
        let p = 1.0 / (1.0 + (-(radius - d) / 0.15).exp());
        let success = rng.random::<f64>() < p;
        if (0.1..=0.9).contains(&p) {
            radius += 0.003;
        }
        if (0.25..=0.75).contains(&p) {
            band += 1;
        }
        let r = f32::from(u8::from(success));
        teacher.observe(
            &task,
            &EpisodeOutcome {
                episode_return: r,
                fractional_success: r,
                success,
                length: 20,
                ..Default::default()
            },
        );
    }
    ToyRun {
        radius,
        rejected: rejected as f64 / proposals as f64,
        band: band as f64 / episodes as f64,
        all_rejected: rejected == proposals,
    }
}

/// The toy for several teachers and seeds; prints one line per teacher.
#[test]
#[ignore = "measurement for docs/teachers.md: several minutes; run with --ignored --nocapture"]
fn point_maze_toy_measurements() {
    let episodes = 3000;
    let seeds: Vec<u64> = (0..5).collect();
    let specs = [
        json!({"type": "random"}),
        json!({"type": "alp-gmm"}),
        json!({"type": "riac"}),
        json!({"type": "covar-gmm"}),
        json!({"type": "adr"}),
        json!({"type": "plr"}),
        json!({"type": "goal-gan"}),
    ];
    for spec in &specs {
        let start = std::time::Instant::now();
        let runs: Vec<ToyRun> = seeds.iter().map(|s| maze_toy(spec, *s, episodes)).collect();
        let mean = |f: fn(&ToyRun) -> f64| runs.iter().map(f).sum::<f64>() / runs.len() as f64;
        println!(
            "{spec}: radius {:.2} (per seed {:?}), rejected {:.1}%, in band {:.1}%, all-rejected seeds {}/{}; {:.0} s",
            mean(|r| r.radius),
            runs.iter()
                .map(|r| (r.radius * 100.0).round() / 100.0)
                .collect::<Vec<_>>(),
            100.0 * mean(|r| r.rejected),
            100.0 * mean(|r| r.band),
            runs.iter().filter(|r| r.all_rejected).count(),
            runs.len(),
            start.elapsed().as_secs_f64()
        );
    }
}

/// ADR's start point over 50 seeds: how many runs have every one of 200 proposals rejected.
#[test]
#[ignore = "measurement for docs/teachers.md; run with --ignored --nocapture"]
fn adr_start_point_measurement() {
    let stuck = (0..50)
        .filter(|s| maze_toy(&json!({"type": "adr"}), *s, 200).all_rejected)
        .count();
    println!("adr: {stuck}/50 seeds with every proposal rejected in the U-maze");
}
