//! PPO's unit tests: GAE, the loss and its hand-written gradient against burn's autodiff, the
//! critic's two forms, init, checkpoints.

use super::loss::*;
use super::nets::*;
use super::*;
use moc_api::BoxSpace;
use moc_api::agent::{Agent, AgentConfig, AgentInit, Critic, Rollout};
use moc_api::backend::{self, Tensor};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn init(obs: usize, act: usize, ctx: usize) -> AgentInit {
    AgentInit {
        obs_dim: obs,
        action: BoxSpace::uniform(act, -1.0, 1.0),
        context_dim: ctx,
        n_envs: 2,
        seed: 3,
    }
}

#[test]
fn gae_matches_hand_computed_values() {
    // One env, 3 steps, gamma 0.5, lambda 0.5, no episode end.
    let (g, l) = (0.5f32, 0.5f32);
    let r = [1.0, 2.0, 3.0];
    let v = [0.5, 1.0, 1.5];
    let last = [2.0];
    let (adv, ret) = gae(&r, &v, &[false; 3], &[false; 3], &[0.0; 3], &last, 1, g, l);
    // delta_2 = 3 + 0.5*2 - 1.5 = 2.5; A_2 = 2.5
    // delta_1 = 2 + 0.5*1.5 - 1 = 1.75; A_1 = 1.75 + 0.25*2.5 = 2.375
    // delta_0 = 1 + 0.5*1 - 0.5 = 1.0; A_0 = 1 + 0.25*2.375 = 1.59375
    assert_eq!(adv, vec![1.59375, 2.375, 2.5]);
    assert_eq!(ret, vec![2.09375, 3.375, 4.0]);

    // Termination after step 1: no bootstrap, recursion cut.
    let (adv, _) = gae(
        &r,
        &v,
        &[false, true, false],
        &[false; 3],
        &[0.0; 3],
        &last,
        1,
        g,
        l,
    );
    // A_2 = 2.5; delta_1 = 2 - 1 = 1 (A_1 = 1); A_0 = 1 + 0.25*1 = 1.25
    assert_eq!(adv, vec![1.25, 1.0, 2.5]);

    // Truncation after step 1 with V(final obs) = 4: bootstrap, recursion cut.
    let (adv, _) = gae(
        &r,
        &v,
        &[false; 3],
        &[false, true, false],
        &[0.0, 4.0, 0.0],
        &last,
        1,
        g,
        l,
    );
    // delta_1 = 2 + 0.5*4 - 1 = 3 (A_1 = 3); A_0 = 1 + 0.25*3 = 1.75
    assert_eq!(adv, vec![1.75, 3.0, 2.5]);

    // Two envs interleaved time-major: env 1 sees the same data as env 0.
    let r2 = [1.0, 1.0, 2.0, 2.0, 3.0, 3.0];
    let v2 = [0.5, 0.5, 1.0, 1.0, 1.5, 1.5];
    let (adv2, _) = gae(
        &r2,
        &v2,
        &[false; 6],
        &[false; 6],
        &[0.0; 6],
        &[2.0, 2.0],
        2,
        g,
        l,
    );
    assert_eq!(adv2, vec![1.59375, 1.59375, 2.375, 2.375, 2.5, 2.5]);
}

#[test]
fn clipped_surrogate_matches_hand_computed_value() {
    let dev = backend::device();
    let ratio = backend::tensor1(vec![0.5, 1.5, 1.1, 0.9], &dev);
    let adv = backend::tensor1(vec![1.0, 1.0, -2.0, -1.0], &dev);
    let l = backend::to_vec(clipped_surrogate(ratio, adv, 0.2))[0];
    // min(0.5, 0.8) = 0.5; min(1.5, 1.2) = 1.2; min(-2.2, -2.2) = -2.2; min(-0.9, -0.9) = -0.9
    // mean = (0.5 + 1.2 - 2.2 - 0.9) / 4 = -0.35; loss = 0.35
    assert!((l - 0.35).abs() < 1e-6, "{l}");
    let ratio = backend::tensor1(vec![0.5], &dev);
    let adv = backend::tensor1(vec![-1.0], &dev);
    // min(-0.5, -0.8) = -0.8 -> loss 0.8 (pessimistic bound)
    let l = backend::to_vec(clipped_surrogate(ratio, adv, 0.2))[0];
    assert!((l - 0.8).abs() < 1e-6, "{l}");
}

#[test]
fn log_prob_and_entropy_match_closed_forms() {
    let dev = backend::device();
    let mean = [0.3f32, -1.0];
    let log_std = [-0.5f32, 0.2];
    let a = [0.1f32, 0.5];
    // Closed form per dimension: -(a-mu)^2/(2 sigma^2) - ln sigma - ln(2 pi)/2.
    let expected: f64 = (0..2)
        .map(|j| {
            let s = (log_std[j] as f64).exp();
            let d = (a[j] - mean[j]) as f64;
            -d * d / (2.0 * s * s) - s.ln() - 0.5 * (2.0 * std::f64::consts::PI).ln()
        })
        .sum();
    assert!((gaussian_log_prob(&a, &mean, &log_std) as f64 - expected).abs() < 1e-5);
    let t = log_prob_t(
        backend::tensor2(mean.to_vec(), 1, 2, &dev),
        backend::tensor2(log_std.to_vec(), 1, 2, &dev),
        backend::tensor2(a.to_vec(), 1, 2, &dev),
    );
    assert!((backend::to_vec(t)[0] as f64 - expected).abs() < 1e-5);
    // Entropy of N(mu, sigma^2): 0.5 * ln(2 pi e sigma^2) per dimension.
    let h: f64 = log_std
        .iter()
        .map(|&ls| {
            let s2 = (2.0 * ls as f64).exp();
            0.5 * (2.0 * std::f64::consts::PI * std::f64::consts::E * s2).ln()
        })
        .sum();
    assert!((gaussian_entropy(&log_std) as f64 - h).abs() < 1e-5);
}

#[test]
fn act_log_probs_match_closed_form_and_critic() {
    let mut agent = PpoAgent::new(PpoConfig::default(), init(3, 2, 1)).unwrap();
    let obs = [0.1, -0.2, 0.3, 0.5, 0.4, -0.1];
    let ctx = [0.7, -0.7];
    let out = agent.act(&obs, &ctx, false);
    let det = agent.act(&obs, &ctx, true);
    let dev = backend::device();
    let critic = agent.critic().unwrap();
    let o = backend::tensor2(obs.to_vec(), 2, 3, &dev);
    let c = backend::tensor2(ctx.to_vec(), 2, 1, &dev);
    let a = backend::tensor2(out.actions.clone(), 2, 2, &dev);
    let lp = backend::to_vec(critic.log_prob(o.clone(), c.clone(), a));
    let v = backend::to_vec(critic.value(o, c));
    for r in 0..2 {
        let closed = gaussian_log_prob(
            &out.actions[r * 2..r * 2 + 2],
            &det.actions[r * 2..r * 2 + 2],
            agent.log_std(),
        );
        assert!((closed - out.log_probs[r]).abs() < 1e-4);
        assert!((lp[r] - out.log_probs[r]).abs() < 1e-4);
        assert!((v[r] - out.values[r]).abs() < 1e-5);
    }
}

#[test]
fn critic_gradients_reach_the_context() {
    let agent = PpoAgent::new(PpoConfig::default(), init(3, 2, 2)).unwrap();
    let critic = agent.critic().unwrap();
    let dev = backend::device();
    let obs = backend::tensor2(vec![0.1, 0.2, 0.3, -0.3, 0.0, 0.9], 2, 3, &dev);
    let ctx = backend::tensor2(vec![0.5, -0.5, 0.25, 1.0], 2, 2, &dev).require_grad();
    let (a, lp) = critic.sample_action(obs.clone(), ctx.clone(), 7);
    let q = critic.q_value(obs.clone(), a, ctx.clone());
    let v = critic.value(obs, ctx.clone());
    let total = q.sum() + v.sum() - lp.sum();
    let grads = total.backward();
    let g = backend::to_vec(ctx.grad(&grads).expect("context gradient"));
    assert!(g.iter().any(|x| x.abs() > 1e-6), "{g:?}");
    assert!(g.iter().all(|x| x.is_finite()));
}

/// Catches a float critic that is not the tensor critic: a wrong input order, a missing
/// activation derivative, a gradient into the wrong columns, another action draw. Values
/// and vector-Jacobian products are compared with the tensor form and burn's autodiff.
#[test]
fn the_float_critic_is_the_tensor_critic_with_autodiff_gradients() {
    let (od, cd, ad, n) = (3, 2, 2, 5);
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let mut draw = |k: usize| -> Vec<f32> { (0..k).map(|_| rng.random_range(-1.0..1.0)).collect() };
    let (obs, ctx, act, w_q, w_a) = (
        draw(n * od),
        draw(n * cd),
        draw(n * ad),
        draw(n),
        draw(n * ad),
    );
    for activation in [Activation::Relu, Activation::Tanh] {
        // fast_tanh (the float nets) vs burn's tanh: equal to ~1e-7 per unit.
        let tol = 2e-5;
        let critic = random_critic(od, cd, ad, activation, 9);
        let float = Critic::values(&critic).expect("a float form");
        let dev = backend::device();
        let o = backend::tensor2(obs.clone(), n, od, &dev);
        let c = backend::tensor2(ctx.clone(), n, cd, &dev).require_grad();
        let a = backend::tensor2(act.clone(), n, ad, &dev).require_grad();
        let close = |x: &[f32], y: &[f32], what: &str| {
            assert_eq!(x.len(), y.len(), "{what}");
            for (i, (u, v)) in x.iter().zip(y).enumerate() {
                assert!(
                    (u - v).abs() <= tol * (1.0 + v.abs()),
                    "{activation:?} {what}[{i}]: {u} vs {v}"
                );
            }
        };
        // Q and its VJP for L = sum_i w_i Q_i.
        let q_t = Critic::q_value(&critic, o.clone(), a.clone(), c.clone());
        let grads = (q_t.clone() * backend::tensor1(w_q.clone(), &dev))
            .sum()
            .backward();
        let vjp = float
            .q_value_vjp(&obs, &act, &ctx, &mut |q: &[f32]| {
                assert_eq!(q.len(), n);
                w_q.clone()
            })
            .unwrap();
        close(&vjp.q, &backend::to_vec(q_t), "q");
        close(
            &vjp.d_action,
            &backend::to_vec(a.grad(&grads).unwrap()),
            "dQ/da",
        );
        close(
            &vjp.d_context,
            &backend::to_vec(c.grad(&grads).unwrap()),
            "dQ/dc",
        );
        // The reparameterised sample and its VJP for L = sum w_a a' + sum log pi'.
        let c = backend::tensor2(ctx.clone(), n, cd, &dev).require_grad();
        let (a_t, lp_t) = Critic::sample_action(&critic, o.clone(), c.clone(), 17);
        let (a_f, lp_f) = float.sample_action(&obs, &ctx, 17).unwrap();
        close(&a_f, &backend::to_vec(a_t.clone()), "a'");
        close(&lp_f, &backend::to_vec(lp_t.clone()), "log pi(a')");
        let loss = (a_t * backend::tensor2(w_a.clone(), n, ad, &dev)).sum() + lp_t.sum();
        let grads = loss.backward();
        let d_c = float
            .sample_action_vjp(&obs, &ctx, 17, &w_a, &vec![1.0; n])
            .unwrap();
        let d_c_t = backend::to_vec(c.grad(&grads).unwrap());
        assert!(
            d_c_t.iter().any(|g| g.abs() > 1e-3),
            "a gradient worth comparing"
        );
        close(&d_c, &d_c_t, "da'/dc");
    }
    // Wrong sizes are errors, not panics or silent truncation.
    let critic = random_critic(od, cd, ad, Activation::Relu, 9);
    let float = Critic::values(&critic).unwrap();
    assert!(float.sample_action(&obs[1..], &ctx, 1).is_err());
    assert!(
        float
            .q_value_vjp(&obs, &act[1..], &ctx, &mut |_| vec![0.0; n])
            .is_err()
    );
    assert!(
        float
            .q_value_vjp(&obs, &act, &ctx, &mut |_| vec![0.0; n - 1])
            .is_err()
    );
}

fn fixed_rollout(agent: &mut PpoAgent, n_steps: usize) -> Rollout {
    let n_envs = 2;
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let mut ro = Rollout::with_capacity(n_envs, n_steps, 3, 2, 1);
    for _ in 0..n_steps {
        let obs: Vec<f32> = (0..n_envs * 3)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let ctx: Vec<f32> = (0..n_envs).map(|_| rng.random_range(-1.0..1.0)).collect();
        let out = agent.act(&obs, &ctx, false);
        for e in 0..n_envs {
            // Reward: prefer a_0 close to obs_0.
            let r = -(out.actions[e * 2] - obs[e * 3]).powi(2);
            ro.rewards.push(r);
            ro.shaping.push(0.0);
            ro.tags.push(0);
            ro.terminated.push(false);
            ro.truncated.push(false);
            ro.truncation_values.push(0.0);
        }
        ro.next_obs.extend_from_slice(&obs);
        ro.obs.extend(obs);
        ro.contexts.extend(ctx);
        ro.actions.extend(out.actions);
        ro.log_probs.extend(out.log_probs);
        ro.values.extend(out.values);
        ro.n_steps += 1;
    }
    ro.last_values = vec![0.0; n_envs];
    ro
}

/// The surrogate (+ value) loss of the whole rollout as a full batch, under current params.
fn full_batch_loss(agent: &PpoAgent, ro: &Rollout) -> (f64, f64) {
    let dev = backend::device();
    let critic = agent.critic().unwrap();
    let n = ro.len();
    let (adv, ret) = gae(
        &ro.rewards,
        &ro.values,
        &ro.terminated,
        &ro.truncated,
        &ro.truncation_values,
        &ro.last_values,
        ro.n_envs,
        agent.config.gamma,
        agent.config.gae_lambda,
    );
    let mut adv = adv;
    normalize_advantages(&mut adv);
    let o = backend::tensor2(ro.obs.clone(), n, 3, &dev);
    let c = backend::tensor2(ro.contexts.clone(), n, 1, &dev);
    let a = backend::tensor2(ro.actions.clone(), n, 2, &dev);
    let lp = critic.log_prob(o.clone(), c.clone(), a);
    let ratio = (lp - backend::tensor1(ro.log_probs.clone(), &dev)).exp();
    let pg = backend::to_vec(clipped_surrogate(ratio, backend::tensor1(adv, &dev), 0.2))[0];
    let v = critic.value(o, c);
    let vl = backend::to_vec((v - backend::tensor1(ret, &dev)).square().mean())[0];
    (pg as f64, vl as f64)
}

#[test]
fn one_update_lowers_the_surrogate_loss() {
    let config = PpoConfig {
        n_steps: 64,
        batch_size: 128,
        n_epochs: 4,
        gamma: 0.9,
        clip_range: 0.2,
        learning_rate: 3e-3,
        ..PpoConfig::default()
    };
    let mut agent = PpoAgent::new(config, init(3, 2, 1)).unwrap();
    let ro = fixed_rollout(&mut agent, 64);
    let (pg0, vl0) = full_batch_loss(&agent, &ro);
    let stats = agent.learn(&ro).unwrap();
    let (pg1, vl1) = full_batch_loss(&agent, &ro);
    assert!(pg1 < pg0 - 1e-4, "surrogate {pg0} -> {pg1}");
    assert!(vl1 < vl0, "value loss {vl0} -> {vl1}");
    assert!(stats["approx_kl"].is_finite() && stats["clip_fraction"] >= 0.0);
}

#[test]
fn save_load_round_trips_exactly() {
    let config = PpoConfig {
        n_steps: 16,
        batch_size: 8,
        n_epochs: 2,
        ..PpoConfig::default()
    };
    let mut a = PpoAgent::new(config.clone(), init(3, 2, 1)).unwrap();
    let ro = fixed_rollout(&mut a, 16);
    a.learn(&ro).unwrap();
    let bytes = a.save().unwrap();
    let mut b = PpoAgent::new(
        config,
        AgentInit {
            seed: 99,
            ..init(3, 2, 1)
        },
    )
    .unwrap();
    b.load(&bytes).unwrap();
    assert_eq!(b.save().unwrap(), bytes);
    let (sa, sb) = (a.learn(&ro).unwrap(), b.learn(&ro).unwrap());
    assert_eq!(sa, sb);
    assert_eq!(a.params, b.params);
    let obs = [0.1, 0.2, 0.3];
    assert_eq!(a.act(&obs, &[0.0], false), b.act(&obs, &[0.0], false));
}

#[test]
fn clip_grad_norm_scales_to_max() {
    let mut g = vec![vec![3.0, 0.0], vec![7.0], vec![4.0]];
    let n = clip_grad_norm(&mut g, &[0, 2], 1.0);
    assert_eq!(n, 5.0);
    let after = (g[0][0] * g[0][0] + g[2][0] * g[2][0]).sqrt();
    assert!((after - 1.0).abs() < 1e-5);
    assert_eq!(g[1], vec![7.0], "a buffer outside the group is untouched");
    // Below the bound nothing changes.
    let mut g = vec![vec![0.3, 0.4]];
    assert_eq!(clip_grad_norm(&mut g, &[0], 1.0), 0.5);
    assert_eq!(g, vec![vec![0.3, 0.4]]);
}

#[test]
fn set_parses_and_rejects() {
    let mut c = PpoConfig::default();
    c.set("net_arch", "[32, 16]").unwrap();
    c.set("gamma", "0.9").unwrap();
    c.set("activation", "tanh").unwrap();
    assert_eq!(c.net_arch, vec![32, 16]);
    assert_eq!(c.activation, Activation::Tanh);
    let e = c.set("gama", "0.9").unwrap_err().to_string();
    assert!(e.contains("valid:") && e.contains("gamma"), "{e}");
}

#[test]
fn advantages_are_normalised_with_the_sample_std() {
    // mean 2, sample std 1 (population std would be 0.816: -1.22, 0, 1.22)
    let mut a = vec![1.0, 2.0, 3.0];
    normalize_advantages(&mut a);
    for (x, want) in a.iter().zip([-1.0, 0.0, 1.0]) {
        assert!((x - want).abs() < 1e-6, "{a:?}");
    }
    let mut one = vec![5.0];
    normalize_advantages(&mut one);
    assert_eq!(one, vec![5.0]);
}

/// `M M^T` (rows x rows) of a row-major `rows x cols` matrix.
fn gram_rows(m: &[f32], rows: usize, cols: usize) -> Vec<f64> {
    let mut g = vec![0.0; rows * rows];
    for i in 0..rows {
        for j in 0..rows {
            g[i * rows + j] = (0..cols)
                .map(|k| m[i * cols + k] as f64 * m[j * cols + k] as f64)
                .sum();
        }
    }
    g
}

fn assert_scaled_identity(g: &[f64], n: usize, scale: f64, what: &str) {
    for i in 0..n {
        for j in 0..n {
            let want = if i == j { scale } else { 0.0 };
            assert!(
                (g[i * n + j] - want).abs() < 1e-5,
                "{what} [{i},{j}] = {}",
                g[i * n + j]
            );
        }
    }
}

#[test]
fn orthogonal_init_has_sb3_gains_and_zero_biases() {
    let agent = PpoAgent::new(PpoConfig::default(), init(3, 2, 1)).unwrap();
    let l = &agent.layout;
    let p = &agent.params;
    // First layer [4 x 64]: orthonormal rows times sqrt 2 (torch: orthonormal columns of
    // the [64 x 4] weight).
    assert_eq!(l.shapes[l.pi.0], [4, 64]);
    assert_scaled_identity(&gram_rows(&p[l.pi.0], 4, 64), 4, 2.0, "pi W0 W0^T");
    // Hidden [64 x 64]: orthogonal times sqrt 2.
    assert_scaled_identity(&gram_rows(&p[l.vf.0 + 2], 64, 64), 64, 2.0, "V W1 W1^T");
    // Heads [64 x n_out]: orthonormal columns times the head's gain.
    let col_norm = |w: &[f32], cols: usize, c: usize| {
        w.iter()
            .skip(c)
            .step_by(cols)
            .map(|x| (*x as f64).powi(2))
            .sum::<f64>()
            .sqrt()
    };
    for c in 0..2 {
        assert!(
            (col_norm(&p[l.pi.1 - 2], 2, c) - 0.01).abs() < 1e-6,
            "policy head"
        );
    }
    assert!(
        (col_norm(&p[l.vf.1 - 2], 1, 0) - 1.0).abs() < 1e-5,
        "value head"
    );
    assert!((col_norm(&p[l.q.1 - 2], 1, 0) - 1.0).abs() < 1e-5, "Q head");
    for i in (1..l.log_std).step_by(2) {
        assert!(p[i].iter().all(|&b| b == 0.0), "bias {i} is not zero");
    }
    assert_eq!(p[l.log_std], vec![0.0, 0.0]);
    // Different seeds, different weights; the same seed, the same weights.
    let other = PpoAgent::new(
        PpoConfig::default(),
        AgentInit {
            seed: 4,
            ..init(3, 2, 1)
        },
    );
    assert_ne!(other.unwrap().params[0], p[0]);
    let same = PpoAgent::new(PpoConfig::default(), init(3, 2, 1)).unwrap();
    assert_eq!(same.params, *p);
}

/// The loss of [`ppo_loss_and_gradient`] built as a burn graph, and burn autodiff's
/// gradient of it for every parameter buffer: the reference the hand-written backward
/// pass must equal.
#[allow(clippy::too_many_arguments)]
fn burn_loss_and_gradient(
    layout: &Layout,
    act: Activation,
    params: &[Vec<f32>],
    mb: &Minibatch,
    clip_range: f32,
    ent_coef: f32,
    vf_coef: f32,
    q_coef: f32,
) -> (f64, Vec<Vec<f32>>) {
    let dev = backend::device();
    let b = mb.old_log_probs.len();
    let p: Vec<Tensor<2>> = params
        .iter()
        .zip(&layout.shapes)
        .map(|(v, [r, c])| backend::tensor2(v.clone(), *r, *c, &dev).require_grad())
        .collect();
    let x = backend::tensor2(mb.x.to_vec(), b, layout.input_dim(), &dev);
    let a = backend::tensor2(mb.actions.to_vec(), b, layout.act_dim, &dev);
    let old_lp = backend::tensor1(mb.old_log_probs.to_vec(), &dev);
    let adv = backend::tensor1(mb.advantages.to_vec(), &dev);
    let ret = backend::tensor1(mb.returns.to_vec(), &dev);
    let mean = mlp_t(&p, layout.pi, x.clone(), act);
    let log_std = p[layout.log_std].clone();
    let ratio = (log_prob_t(mean, log_std.clone(), a.clone()) - old_lp).exp();
    let pg_loss = clipped_surrogate(ratio, adv, clip_range);
    let entropy = (log_std + (0.5 + HALF_LN_2PI)).sum();
    let v = mlp_t(&p, layout.vf, x.clone(), act).squeeze_dim::<1>(1);
    let v_loss = (v - ret.clone()).square().mean();
    let q = mlp_t(&p, layout.q, cat_cols(vec![x, a]), act).squeeze_dim::<1>(1);
    let q_loss = (q - ret).square().mean();
    let loss = pg_loss - entropy * ent_coef + v_loss * vf_coef + q_loss * q_coef;
    let value = backend::to_vec(loss.clone())[0] as f64;
    let grads = loss.backward();
    let g = p
        .iter()
        .zip(params)
        .map(|(t, v)| match t.grad(&grads) {
            Some(gr) => backend::to_vec(gr),
            None => vec![0.0; v.len()],
        })
        .collect();
    (value, g)
}

#[test]
fn hand_written_gradients_equal_burn_autodiff() {
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let (od, cd, ad, b) = (4, 2, 3, 10);
    for (act, hidden) in [
        (Activation::Tanh, vec![20, 7]),
        (Activation::Relu, vec![20, 7]),
        (Activation::Tanh, vec![64, 64]),
    ] {
        let layout = Layout::new(od, cd, ad, &hidden);
        let nets = layout.nets(act);
        let mut u =
            |n: usize, s: f32| -> Vec<f32> { (0..n).map(|_| rng.random_range(-s..s)).collect() };
        let params: Vec<Vec<f32>> = layout
            .shapes
            .iter()
            .map(|[r, c]| u(r * c, 1.0 / (*r as f32).sqrt()))
            .collect();
        let x = u(b * (od + cd), 1.0);
        let actions = u(b * ad, 1.5);
        let advantages = u(b, 2.0);
        let returns = u(b, 3.0);
        // Old log-probs around the current ones, so that ratios fall on both sides of the
        // clip range.
        let mut ws = Workspace::default();
        nets.pi.forward(&params, &x, b, &mut ws.pi);
        let noise = u(b, 0.3);
        let old_log_probs: Vec<f32> = (0..b)
            .map(|i| {
                let r = i * ad..(i + 1) * ad;
                gaussian_log_prob(
                    &actions[r.clone()],
                    &ws.pi.output()[r],
                    &params[layout.log_std],
                ) + noise[i]
            })
            .collect();
        let xa: Vec<f32> = (0..b)
            .flat_map(|i| {
                x[i * (od + cd)..(i + 1) * (od + cd)]
                    .iter()
                    .chain(&actions[i * ad..(i + 1) * ad])
                    .copied()
                    .collect::<Vec<_>>()
            })
            .collect();
        let mb = Minibatch {
            x: &x,
            xa: &xa,
            actions: &actions,
            old_log_probs: &old_log_probs,
            advantages: &advantages,
            returns: &returns,
            weights: None,
        };
        let (clip, ent, vf, qc) = (0.2, 0.01, 0.5, 0.7);
        let mut grads: Vec<Vec<f32>> = params.iter().map(|p| vec![f32::NAN; p.len()]).collect();
        let coefficients = LossCoefficients {
            clip_range: clip,
            ent_coef: ent,
            vf_coef: vf,
            q_coef: qc,
        };
        let losses = ppo_loss_and_gradient(&nets, &params, &mb, &coefficients, &mut ws, &mut grads);
        assert!(
            losses.clip_fraction > 0.1 && losses.clip_fraction < 0.9,
            "both sides of the clip are exercised: {}",
            losses.clip_fraction
        );
        let (loss, reference) =
            burn_loss_and_gradient(&layout, act, &params, &mb, clip, ent, vf, qc);
        assert!(
            (losses.loss - loss).abs() < 1e-5 * (1.0 + loss.abs()),
            "{losses:?} vs {loss}"
        );
        for (i, (g, r)) in grads.iter().zip(&reference).enumerate() {
            assert!(
                r.iter().any(|&v| v != 0.0),
                "buffer {i} has a zero reference gradient"
            );
            for (e, (g, r)) in g.iter().zip(r).enumerate() {
                assert!(
                    (g - r).abs() <= 1e-5 + 1e-3 * r.abs(),
                    "{act:?} {hidden:?} buffer {i} {:?} [{e}]: hand {g}, burn {r}",
                    layout.shapes[i]
                );
            }
        }
    }
}

#[test]
fn q_net_never_shrinks_the_policy_and_value_steps() {
    // A huge Q loss (q_coef 1000) with a tight norm bound: under one global clip it would
    // scale the policy's and value's gradients down; with its own clip they are SB3's.
    let config = |q_coef| PpoConfig {
        n_steps: 32,
        batch_size: 16,
        n_epochs: 2,
        max_grad_norm: 0.5,
        q_coef,
        ..PpoConfig::default()
    };
    let mut small = PpoAgent::new(config(0.0), init(3, 2, 1)).unwrap();
    let mut huge = PpoAgent::new(config(1000.0), init(3, 2, 1)).unwrap();
    let ro = fixed_rollout(&mut small, 32);
    let _ = fixed_rollout(&mut huge, 32); // same RNG draws in both agents
    small.learn(&ro).unwrap();
    huge.learn(&ro).unwrap();
    let pv = small.layout.policy_value_buffers();
    for &i in &pv {
        assert_eq!(small.params[i], huge.params[i], "buffer {i} differs");
    }
    let q = small.layout.q_buffers();
    assert!(
        q.iter().any(|&i| small.params[i] != huge.params[i]),
        "Q net did not learn"
    );
    // q_coef = 0: the Q net does not move at all.
    let fresh = PpoAgent::new(config(0.0), init(3, 2, 1)).unwrap();
    for &i in &q {
        assert_eq!(small.params[i], fresh.params[i]);
    }
}
