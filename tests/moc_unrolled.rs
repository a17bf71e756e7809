//! MOC's unrolled outer step (`outer = "unrolled"`, moc-plugins/src/moc/unrolled.rs): its
//! hypergradient against finite differences of the whole unrolled objective, determinism,
//! exact resume, and the errors of agents and configs that cannot run it.

mod moc_support;

use moc_api::{Agent, Curriculum};
use moc_plugins::agents::ppo::{Activation, PpoAgent, PpoConfig};
use moc_plugins::moc::{MocConfig, MocCurriculum, OuterStep};
use moc_support::*;

/// A small PPO agent with smooth nets (tanh: finite differences do not cross ReLU kinks)
/// and a fast learning rate, so that one virtual step moves the critic visibly.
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

fn unrolled(config: MocConfig) -> MocConfig {
    MocConfig {
        outer: OuterStep::Unrolled,
        ..config
    }
}

/// Catches a wrong hypergradient through the virtual step: the mixed term dropped or with
/// the wrong sign of `eta`, the direct term dropped, the mixed term's rows or `F`'s adjoint
/// wrong. Every entry of every parameter tensor of `dJ_outer(phi'(theta_h))/dtheta_h`
/// against central finite differences of the whole unrolled objective (curricula,
/// rewards, contexts, the virtual PPO step and the Bellman error of the updated Q all
/// recomputed), with all four modules, a written memory and non-zero recurrent states.
/// Tolerance (f32 losses, f32 DARTS differences): 5% of the entry plus 2% of the tensor's
/// largest entry, plus the f32 rounding of the two losses over 2h.
#[test]
fn the_unrolled_hypergradient_equals_finite_differences_of_the_whole_unrolled_objective() {
    let mut moc = moc(unrolled(MocConfig {
        exploration_noise: 0.0,
        virtual_step_size: Some(0.2),
        ..all_modules_tiny()
    }));
    let mut agent = ppo(moc.context_dim());
    for _ in 0..2 {
        let rollout = inner_loop(&mut moc, &mut agent, 12);
        agent.learn(&rollout).unwrap();
        moc.after_learn(&mut agent, &rollout).unwrap();
    }
    let rollout = inner_loop(&mut moc, &mut agent, 12);
    agent.learn(&rollout).unwrap();
    assert!(
        moc.hyper_state(0).iter().any(|v| v.abs() > 1e-3),
        "recurrent state is non-zero"
    );
    assert!(
        moc.attention(0)
            .iter()
            .any(|a| (a - 1.0 / 3.0).abs() > 1e-4),
        "memory attends"
    );
    let idx = moc.eligible_transitions(&rollout).unwrap();
    let loss_at =
        |m: &MocCurriculum| m.unrolled_outer_loss(&agent, &rollout, &idx, 5).unwrap() as f64;
    let grads = moc
        .unrolled_outer_gradients(&agent, &rollout, &idx, 5)
        .unwrap();
    let names = moc.parameter_names();
    let (mut checked, mut worst, mut failures) = (0, 0.0f64, vec![]);
    for (t, (name, _)) in names.iter().enumerate() {
        let g = &grads[t];
        let largest = g.iter().fold(0.0f32, |m, x| m.max(x.abs())) as f64;
        for (e, &ad) in g.iter().enumerate() {
            let h = 1e-2;
            moc.perturb(t, e, h);
            let up = loss_at(&moc);
            moc.perturb(t, e, -2.0 * h);
            let down = loss_at(&moc);
            moc.perturb(t, e, h);
            let fd = (up - down) / (2.0 * h as f64);
            let ad = ad as f64;
            let rounding = 4.0 * f32::EPSILON as f64 * up.abs().max(down.abs()) / (2.0 * h as f64);
            let allowed = 5e-2 * ad.abs().max(fd.abs()) + 2e-2 * largest + rounding;
            worst = worst.max((fd - ad).abs() / allowed);
            if (fd - ad).abs() > allowed {
                failures.push(format!(
                    "{name}[{e}]: hypergradient {ad} vs fd {fd} ({allowed})"
                ));
            }
            checked += 1;
        }
    }
    println!("{checked} entries checked, worst error / allowed = {worst:.3}");
    assert!(
        failures.is_empty(),
        "{} of {checked} entries differ, e.g. {:?}",
        failures.len(),
        &failures[..failures.len().min(4)]
    );
    assert!(checked > 100, "{checked} entries checked");
}

/// Catches hidden non-determinism in the unrolled step (an unseeded draw, an order that
/// depends on a hash): two runs from the same seeds give the same parameters bit for bit.
#[test]
fn the_unrolled_step_is_deterministic() {
    let run = || {
        let mut moc = moc(unrolled(all_modules_tiny()));
        let mut agent = ppo(moc.context_dim());
        let mut losses = vec![];
        for _ in 0..3 {
            let rollout = inner_loop(&mut moc, &mut agent, 12);
            agent.learn(&rollout).unwrap();
            losses.push(moc.after_learn(&mut agent, &rollout).unwrap()["moc/outer_loss"].to_bits());
        }
        (moc.parameters(), losses)
    };
    let (a, b) = (run(), run());
    assert!(a == b, "two runs differ");
    let fresh = moc(unrolled(all_modules_tiny())).parameters();
    assert!(a.0 != fresh, "the unrolled step changed the parameters");
}

/// Catches state the unrolled step depends on that a checkpoint does not carry (the agent's
/// Adam moments behind `P`, the curriculum's RNG, the outer episode's generations): a
/// checkpoint mid outer episode continues bit for bit.
#[test]
fn a_checkpoint_mid_outer_episode_continues_bit_for_bit_with_the_unrolled_step() {
    let config = unrolled(all_modules_tiny());
    let mut a = moc(config.clone());
    let mut agent_a = ppo(a.context_dim());
    for _ in 0..2 {
        let rollout = inner_loop(&mut a, &mut agent_a, 12);
        agent_a.learn(&rollout).unwrap();
        a.after_learn(&mut agent_a, &rollout).unwrap();
    }
    a.begin_episode(0, &target(4)).unwrap();
    let text = serde_json::to_string(&a.save().unwrap()).unwrap();
    let mut b = moc(config);
    b.load(serde_json::from_str(&text).unwrap()).unwrap();
    let mut agent_b = ppo(b.context_dim());
    agent_b.load(&agent_a.save().unwrap()).unwrap();
    for _ in 0..2 {
        let ra = inner_loop(&mut a, &mut agent_a, 12);
        let rb = inner_loop(&mut b, &mut agent_b, 12);
        assert!(ra == rb, "same rollouts");
        agent_a.learn(&ra).unwrap();
        agent_b.learn(&rb).unwrap();
        let (sa, sb) = (
            a.after_learn(&mut agent_a, &ra).unwrap(),
            b.after_learn(&mut agent_b, &rb).unwrap(),
        );
        assert_eq!(
            sa["moc/outer_loss"].to_bits(),
            sb["moc/outer_loss"].to_bits()
        );
    }
    assert!(a.parameters() == b.parameters() && a.adam_moments() == b.adam_moments());
}

/// Catches a silent fallback: an agent without the unrolled API (the test kit's fake) makes
/// the unrolled step a one-line error naming the agent and the missing method, and bad
/// config values name the field and the valid choices.
#[test]
fn agents_and_configs_that_cannot_run_the_unrolled_step_are_errors() {
    let mut moc = moc(unrolled(all_modules_tiny()));
    let mut fake = agent(moc.context_dim());
    let rollout = inner_loop(&mut moc, &mut fake, 12);
    let err = moc
        .after_learn(&mut fake, &rollout)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("does not support the unrolled outer step")
            && err.contains("FakeAgent")
            && err.contains("first-order"),
        "{err}"
    );
    let bad: Result<MocConfig, _> = serde_json::from_value(serde_json::json!({"outer": "second"}));
    let err = bad.unwrap_err().to_string();
    assert!(
        err.contains("first-order") && err.contains("unrolled"),
        "{err}"
    );
    let err = try_moc(MocConfig {
        virtual_step_size: Some(0.0),
        ..all_modules_tiny()
    })
    .err()
    .expect("a zero step size is an error")
    .to_string();
    assert!(err.contains("moc.virtual_step_size"), "{err}");
}
