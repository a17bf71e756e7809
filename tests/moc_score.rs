//! MOC's score-function term for generated starts and goals (`score_function = true`,
//! moc-plugins/src/moc/score.rs and unrolled.rs): each episode's `J_k` against finite
//! differences of the whole unrolled objective in its rows' weight, the REINFORCE estimate
//! against a known gradient, determinism, exact resume and the config's errors.

mod moc_support;

use moc_api::rand::SeedableRng;
use moc_api::rand_chacha::ChaCha8Rng;
use moc_api::{Agent, Curriculum};
use moc_plugins::agents::ppo::{Activation, PpoAgent, PpoConfig};
use moc_plugins::moc::score::{self, normal_cdf};
use moc_plugins::moc::{MocConfig, MocCurriculum, OuterStep};
use moc_support::*;

/// A small PPO agent with smooth nets (tanh) and a fast learning rate (as tests/moc_unrolled.rs).
fn ppo(context_dim: usize) -> PpoAgent {
    let config = PpoConfig {
        n_steps: 12,
        batch_size: 12,
        n_epochs: 2,
        learning_rate: 1e-2,
        net_arch: vec![8, 8],
        activation: Activation::Tanh,
        gamma: GAMMA,
        ..PpoConfig::default()
    };
    PpoAgent::new(config, agent_init(context_dim)).unwrap()
}

/// The unrolled step with the score-function term.
fn scored(config: MocConfig) -> MocConfig {
    MocConfig {
        outer: OuterStep::Unrolled,
        score_function: true,
        ..config
    }
}

/// Two outer episodes, then a third rollout of 48 steps (three episodes of the fake env's 20
/// steps per copy, the last cut by the rollout's end) the agent learned from: the state at
/// which an outer step runs, baselines set, recurrent state non-zero.
fn trained(config: MocConfig) -> (MocCurriculum, PpoAgent, moc_api::Rollout) {
    let mut moc = moc(config);
    let mut agent = ppo(moc.context_dim());
    for _ in 0..2 {
        let rollout = inner_loop(&mut moc, &mut agent, 12);
        agent.learn(&rollout).unwrap();
        moc.after_learn(&mut agent, &rollout).unwrap();
    }
    let rollout = inner_loop(&mut moc, &mut agent, 48);
    agent.learn(&rollout).unwrap();
    (moc, agent, rollout)
}

/// The row sets whose influence is checked: every copy's rows of this outer episode, and
/// every episode of them (rows of a column between episode ends).
fn row_sets(moc: &MocCurriculum, rollout: &moc_api::Rollout) -> Vec<(String, Vec<usize>)> {
    let eligible = moc.eligible_transitions(rollout).unwrap();
    let mut sets = vec![];
    for e in 0..rollout.n_envs {
        let rows: Vec<usize> = eligible
            .iter()
            .copied()
            .filter(|i| i % rollout.n_envs == e)
            .collect();
        if rows.is_empty() {
            continue;
        }
        let mut episode = vec![];
        for &i in &rows {
            episode.push(i);
            if rollout.terminated[i] || rollout.truncated[i] {
                sets.push((format!("copy {e}, episode ending at row {i}"), episode));
                episode = vec![];
            }
        }
        if !episode.is_empty() {
            sets.push((format!("copy {e}, last episode"), episode));
        }
        sets.push((format!("copy {e}"), rows));
    }
    sets
}

/// Every copy's and every episode's summed row influence against a central finite difference
/// of the whole unrolled `J_outer(phi'(w))` in a weight `w` on those rows (virtual step on
/// the weighted inner loss, `J_outer` at the new `phi'`). Tolerance: 3% of the larger value
/// plus 1e-3 of the largest influence (the DARTS points' f32 differences) plus the f32
/// rounding of the two losses over 2d.
fn assert_influences_are_finite_differences(config: MocConfig) {
    let (moc, agent, rollout) = trained(config);
    let idx = moc.eligible_transitions(&rollout).unwrap();
    let influence = moc.row_influences(&agent, &rollout, &idx, 5).unwrap();
    let largest = influence.iter().fold(0.0f32, |m, x| m.max(x.abs())) as f64;
    let d = 0.05f32;
    let (mut worst, mut failures, sets) = (0.0f64, vec![], row_sets(&moc, &rollout));
    for (what, rows) in &sets {
        let loss = |w: f32| {
            let mut weights = vec![1.0f32; rollout.len()];
            rows.iter().for_each(|&i| weights[i] = w);
            moc.unrolled_outer_loss_with_row_weights(&agent, &rollout, &idx, 5, &weights)
                .unwrap() as f64
        };
        let (up, down) = (loss(1.0 + d), loss(1.0 - d));
        let fd = (up - down) / (2.0 * d as f64);
        let got: f64 = rows.iter().map(|&i| influence[i] as f64).sum();
        let rounding = 4.0 * f32::EPSILON as f64 * up.abs().max(down.abs()) / (2.0 * d as f64);
        let allowed = 3e-2 * got.abs().max(fd.abs()) + 1e-3 * largest + rounding;
        worst = worst.max((fd - got).abs() / allowed);
        if (fd - got).abs() > allowed {
            failures.push(format!("{what}: influence {got} vs fd {fd} ({allowed})"));
        }
    }
    println!(
        "{} row sets, worst error / allowed = {worst:.3}, largest row influence {largest:.3e}",
        sets.len()
    );
    assert!(failures.is_empty(), "{failures:?}");
    let copies = sets.iter().filter(|(w, _)| !w.contains("episode")).count();
    assert!(
        sets.len() >= 4 * copies && largest > 1e-6,
        "three episodes per copy with influences worth comparing: {} sets",
        sets.len()
    );
}

/// Catches a wrong `J_k`: its sign flipped (a start whose data lowered `J_outer` would become
/// less likely), the row terms normalised differently from `J_inner` (e.g. per copy instead
/// of over the whole batch, or the entropy bonus counted per row), or the DARTS points'
/// factor wrong. The Bellman error of the updated Q, all four modules.
#[test]
fn each_episodes_influence_is_the_derivative_of_the_unrolled_objective_in_its_rows_weight() {
    assert_influences_are_finite_differences(scored(MocConfig {
        virtual_step_size: Some(0.2),
        ..all_modules_tiny()
    }));
}

/// The same proof with the `target-return` objective (copy 1 of 2 a target copy).
#[test]
fn with_target_return_each_episodes_influence_is_the_derivative_in_its_rows_weight() {
    assert_influences_are_finite_differences(scored(MocConfig {
        virtual_step_size: Some(0.2),
        objective: serde_json::json!({ "type": "target-return" }),
        target_copies: 1,
        ..all_modules_tiny()
    }));
}

/// `d E[(clamp(mu + sigma z, -1, 1) - x*)^2] / d mu` in closed form: the clamp's point masses
/// contribute nothing (their `J` is constant in `mu` at the boundary), so it is
/// `int_a^b 2 (mu + sigma z - x*) pdf(z) dz = 2 (mu - x*) (Phi(b) - Phi(a)) + 2 sigma (pdf(a) -
/// pdf(b))`, `a = (-1 - mu) / sigma`, `b = (1 - mu) / sigma`.
fn clamped_quadratic_gradient(mu: f64, sigma: f64, target: f64) -> f64 {
    let pdf = |x: f64| (-0.5 * x * x).exp() / (2.0 * std::f64::consts::PI).sqrt();
    let (a, b) = ((-1.0 - mu) / sigma, (1.0 - mu) / sigma);
    2.0 * (mu - target) * (normal_cdf(b) - normal_cdf(a)) + 2.0 * sigma * (pdf(a) - pdf(b))
}

/// The REINFORCE mean over `n` draws of a 2-d point with the estimate's standard error per
/// coordinate: `J = |u - x*|^2` fed as every draw's `J_k`, baseline `b`.
fn reinforce_estimate(
    mu: [f32; 2],
    sigma: f32,
    target: [f32; 2],
    baseline: f32,
    n: usize,
) -> ([f64; 2], [f64; 2]) {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let (mut sum, mut sum_sq) = ([0.0f64; 2], [0.0f64; 2]);
    for _ in 0..n {
        let (u, s): (Vec<f32>, Vec<f32>) =
            mu.iter().map(|&m| score::draw(&mut rng, m, sigma)).unzip();
        let j: f32 = u.iter().zip(&target).map(|(u, t)| (u - t).powi(2)).sum();
        let term = score::reinforce(&[j], &[&s], baseline);
        for d in 0..2 {
            sum[d] += term[d] as f64;
            sum_sq[d] += (term[d] as f64).powi(2);
        }
    }
    let nf = n as f64;
    let mean = [sum[0] / nf, sum[1] / nf];
    let se = [0, 1].map(|d| ((sum_sq[d] / nf - mean[d].powi(2)) / nf).sqrt());
    (mean, se)
}

/// Catches a biased score: the sign flipped, `z / sigma^2` instead of `z / sigma`, or a
/// baseline that enters the expectation. On `J = |u - x*|^2` with a known
/// `dE[J]/dmu` (closed form above), one coordinate inside the box and one near an edge, the
/// mean of 200k seeded draws lies within 4 standard errors (each from the same draws; a
/// correct estimator misses by more with probability 6e-5 per coordinate).
#[test]
fn the_score_function_estimate_is_unbiased_on_a_known_gradient() {
    let (target, n) = ([0.2f32, -0.4], 200_000);
    for (mu, sigma, baseline) in [
        ([0.3f32, 0.9], 0.2f32, 0.0f32),
        ([-0.85, 0.1], 0.3, 0.5),
        ([0.95, -0.9], 0.5, 1.0),
    ] {
        let (mean, se) = reinforce_estimate(mu, sigma, target, baseline, n);
        for d in 0..2 {
            let want = clamped_quadratic_gradient(mu[d] as f64, sigma as f64, target[d] as f64);
            println!(
                "mu {} sigma {sigma}: {:.4} vs {want:.4} (se {:.4})",
                mu[d], mean[d], se[d]
            );
            assert!(
                (mean[d] - want).abs() <= 4.0 * se[d],
                "mu {} sigma {sigma} b {baseline}: estimate {} vs dE/dmu {want} (se {})",
                mu[d],
                mean[d],
                se[d]
            );
            assert!(want.abs() > 8.0 * se[d], "a flipped sign would fail");
        }
    }
}

/// Catches a score in the wrong coordinates (the box's `[-1, 1]` instead of the context's,
/// where the outer step's chain takes it), drawn from another noise than the episode got, or
/// a rejected plan's draw kept as an episode's: through the curriculum's own draws, 40k
/// episodes of one generation (an initial-state module, the fake env's spec with a start box
/// of half-widths 4 and 1), `J = |s0 - x*|^2` of the start each episode ran from, the
/// estimate of `dE[J]/dc` against the closed form scaled to the box.
#[test]
fn the_curriculums_episode_scores_estimate_the_gradient_in_context_coordinates() {
    moc_plugins::link();
    let config = scored(modules(&[
        serde_json::json!({"type": "initial-state", "hidden": 3}),
    ]));
    let mut init = init(GAMMA, 0.0);
    let space = moc_api::BoxSpace::new(vec![-3.0, 0.0], vec![5.0, 2.0]).unwrap();
    init.env.initial_state = Some(space.clone());
    let mut moc = MocCurriculum::new(config, &init).unwrap();
    let n = 40_000;
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let tasks: Vec<moc_api::TaskSpec> = (0..7)
        .map(|k| moc_api::TaskSpec {
            initial_state: Some(space.sample(&mut rng)),
            ..target(k)
        })
        .collect();
    let (mut starts, x_star) = (vec![], [0.5f32, 1.2]);
    for k in 0..n {
        let plan = moc.begin_episode(0, &tasks[k % 7]).unwrap();
        starts.push(plan.task.initial_state.unwrap());
    }
    let plan = moc.begin_episode(0, &tasks[0]).unwrap();
    moc.task_rejected(0, &plan, &moc_api::MocError::invalid("inside a wall"));
    let scores = moc.episode_scores(0);
    assert_eq!(
        scores.len(),
        n,
        "one draw per episode, none for the rejected plan"
    );
    let generated = moc.current_initial_state(0).unwrap();
    let mu_unit = space.to_unit(&generated);
    let sigma = MocConfig::default().exploration_noise as f64;
    for d in 0..2 {
        let half = ((space.high[d] - space.low[d]) / 2.0) as f64;
        let centre = ((space.high[d] + space.low[d]) / 2.0) as f64;
        let (mut sum, mut sum_sq) = (0.0f64, 0.0f64);
        for (s0, score) in starts.iter().zip(&scores) {
            let j: f64 = s0
                .iter()
                .zip(&x_star)
                .map(|(x, t)| ((x - t) as f64).powi(2))
                .sum();
            let term = j * score[d] as f64;
            sum += term;
            sum_sq += term * term;
        }
        let mean = sum / n as f64;
        let se = ((sum_sq / n as f64 - mean * mean) / n as f64).sqrt();
        // J = half^2 (u - u*)^2 in box coordinates; dc = half du.
        let u_target = (x_star[d] as f64 - centre) / half;
        let want = half * clamped_quadratic_gradient(mu_unit[d] as f64, sigma, u_target);
        assert!(
            (mean - want).abs() <= 4.0 * se && want.abs() > 8.0 * se,
            "coordinate {d}: estimate {mean} vs dE/dc {want} (se {se})"
        );
    }
}

/// Catches hidden non-determinism with the term on (an unseeded draw, a hash order over the
/// generations): two runs from the same seeds give the same parameters bit for bit, and the
/// term changes them (against the same run without it).
#[test]
fn the_score_function_term_is_deterministic_and_changes_the_step() {
    let run = |score_function: bool| {
        let mut moc = moc(MocConfig {
            score_function,
            ..scored(all_modules_tiny())
        });
        let mut agent = ppo(moc.context_dim());
        for _ in 0..3 {
            let rollout = inner_loop(&mut moc, &mut agent, 12);
            agent.learn(&rollout).unwrap();
            moc.after_learn(&mut agent, &rollout).unwrap();
        }
        moc.parameters()
    };
    let a = run(true);
    assert!(a == run(true), "two runs differ");
    assert!(a != run(false), "the score-function term changed nothing");
}

/// Catches score-function state a checkpoint does not carry: each copy's baseline (set by
/// the first outer steps, used by the later ones) and the draws of the outer episode's
/// episodes (the checkpoint falls after its rollout, before its outer step). A checkpoint
/// there continues bit for bit.
#[test]
fn a_checkpoint_mid_outer_episode_continues_bit_for_bit_with_the_score_function_term() {
    let config = scored(all_modules_tiny());
    let mut a = moc(config.clone());
    let mut agent_a = ppo(a.context_dim());
    for _ in 0..2 {
        let rollout = inner_loop(&mut a, &mut agent_a, 12);
        agent_a.learn(&rollout).unwrap();
        a.after_learn(&mut agent_a, &rollout).unwrap();
    }
    let rollout = inner_loop(&mut a, &mut agent_a, 12);
    let text = serde_json::to_string(&a.save().unwrap()).unwrap();
    let mut b = moc(config);
    b.load(serde_json::from_str(&text).unwrap()).unwrap();
    let mut agent_b = ppo(b.context_dim());
    agent_b.load(&agent_a.save().unwrap()).unwrap();
    agent_a.learn(&rollout).unwrap();
    agent_b.learn(&rollout).unwrap();
    a.after_learn(&mut agent_a, &rollout).unwrap();
    b.after_learn(&mut agent_b, &rollout).unwrap();
    assert!(
        a.parameters() == b.parameters(),
        "the outer step after the checkpoint"
    );
    for _ in 0..2 {
        let ra = inner_loop(&mut a, &mut agent_a, 12);
        let rb = inner_loop(&mut b, &mut agent_b, 12);
        assert!(ra == rb, "same rollouts");
        agent_a.learn(&ra).unwrap();
        agent_b.learn(&rb).unwrap();
        a.after_learn(&mut agent_a, &ra).unwrap();
        b.after_learn(&mut agent_b, &rb).unwrap();
    }
    assert!(a.parameters() == b.parameters() && a.adam_moments() == b.adam_moments());
}

/// Catches a silent no-op: the term without noise to score, with the first-order step, or
/// with no generated goal or start is a one-line error naming the field and what it needs.
#[test]
fn score_function_configs_that_cannot_work_are_errors() {
    for (config, needs) in [
        (
            MocConfig {
                exploration_noise: 0.0,
                ..scored(all_modules_tiny())
            },
            "exploration_noise > 0",
        ),
        (
            MocConfig {
                outer: OuterStep::FirstOrder,
                ..scored(all_modules_tiny())
            },
            "outer = \"unrolled\"",
        ),
        (
            scored(modules(&[
                serde_json::json!({"type": "reward-shaping", "hidden": 3}),
            ])),
            "subgoal or initial-state module",
        ),
    ] {
        let err = build_error(config);
        assert!(
            err.contains("moc.score_function") && err.contains(needs),
            "{err}"
        );
    }
}
