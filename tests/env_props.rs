//! Property test of every registered env's `step`: arbitrary f32 action vectors (any length
//! around the action size, NaN, infinities, subnormals, huge values) give an error or a finite
//! step, never a panic; a refused action leaves the env's state unchanged (a twin copy that
//! only ever saw the accepted actions stays bit-identical). Case count: [`CASES_PER_ENV`] per
//! env (recorded in docs/manifest.md).

use moc_api::registry::{PluginKind, names, typed_config};
use moc_api::{EnvConfig, Environment, Step, TaskSpec};
use std::cell::Cell;

use proptest::prelude::*;
use proptest::test_runner::{Config, RngSeed, TestCaseError, TestRunner};

/// Action sequences per env.
const CASES_PER_ENV: u32 = 64;
/// Longest action sequence of a case.
const MAX_STEPS: usize = 12;

fn build(name: &str) -> Box<dyn Environment> {
    typed_config::<dyn EnvConfig>(PluginKind::Env, &serde_json::json!({ "type": name }))
        .unwrap()
        .build()
        .unwrap()
}

/// An action value: anything an f32 can be, with the special values often.
fn value() -> impl Strategy<Value = f32> {
    prop_oneof![
        4 => -1.5f32..1.5,
        1 => Just(f32::NAN),
        1 => Just(f32::INFINITY),
        1 => Just(f32::NEG_INFINITY),
        1 => Just(f32::MAX),
        1 => Just(-f32::MIN_POSITIVE / 2.0),
        2 => any::<f32>(),
    ]
}

fn same(a: &Step, b: &Step) -> bool {
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    bits(&a.obs) == bits(&b.obs)
        && a.reward.to_bits() == b.reward.to_bits()
        && a.terminated == b.terminated
        && a.truncated == b.truncated
}

fn check_env(name: &str) {
    let dim = build(name).spec().action.dim();
    let obs_dim = build(name).spec().observation.dim();
    let finite = prop_oneof![4 => -1.5f32..1.5, 1 => -f32::MAX..f32::MAX];
    let action = prop_oneof![
        // The right length with finite values (inside and far outside the box), with any
        // values, one too few or many, or empty.
        6 => proptest::collection::vec(finite, dim),
        3 => proptest::collection::vec(value(), dim),
        1 => proptest::collection::vec(value(), dim.saturating_sub(1)),
        1 => proptest::collection::vec(value(), dim + 1),
        1 => Just(vec![]),
    ];
    let mut runner = TestRunner::new(Config {
        cases: CASES_PER_ENV,
        rng_seed: RngSeed::Fixed(18),
        failure_persistence: None,
        ..Config::default()
    });
    let strategy = (
        any::<u64>(),
        proptest::collection::vec(action, 1..=MAX_STEPS),
    );
    let (accepted, refused) = (Cell::new(0u32), Cell::new(0u32));
    let result = runner.run(&strategy, |(seed, actions)| {
        let (mut env, mut twin) = (build(name), build(name));
        env.reset(seed, &TaskSpec::default()).unwrap();
        twin.reset(seed, &TaskSpec::default()).unwrap();
        for (t, a) in actions.iter().enumerate() {
            let valid = a.len() == dim && a.iter().all(|x| x.is_finite());
            match env.step(a) {
                Err(e) => {
                    refused.set(refused.get() + 1);
                    prop_assert!(!valid, "{name}: step {t}: valid action {a:?} refused: {e}");
                    let msg = e.to_string();
                    prop_assert!(msg.contains(name), "{name}: the error names no env: {msg}");
                }
                Ok(st) => {
                    accepted.set(accepted.get() + 1);
                    prop_assert!(valid, "{name}: step {t}: invalid action {a:?} accepted");
                    prop_assert_eq!(st.obs.len(), obs_dim);
                    prop_assert!(
                        st.obs.iter().all(|x| x.is_finite()) && st.reward.is_finite(),
                        "{name}: step {t}: non-finite step for {a:?}: {st:?}"
                    );
                    // The twin saw only the accepted actions: the same step, bit for bit.
                    let tw = twin
                        .step(a)
                        .map_err(|e| TestCaseError::fail(e.to_string()))?;
                    prop_assert!(
                        same(&st, &tw),
                        "{name}: step {t}: a refused action changed the state"
                    );
                    if st.done() {
                        env.reset(seed ^ t as u64, &TaskSpec::default()).unwrap();
                        twin.reset(seed ^ t as u64, &TaskSpec::default()).unwrap();
                    }
                }
            }
        }
        Ok(())
    });
    if let Err(e) = result {
        panic!("{name}: {e}");
    }
    let (accepted, refused) = (accepted.get(), refused.get());
    eprintln!("{name}: {accepted} steps, {refused} refused actions");
    assert!(
        accepted >= CASES_PER_ENV * 2 && refused >= CASES_PER_ENV,
        "{name}: {accepted} {refused}"
    );
}

#[test]
fn every_env_steps_any_f32_action_into_an_error_or_a_finite_step() {
    moc_host::link_builtin_plugins();
    let envs = names(PluginKind::Env);
    assert!(envs.len() >= 4, "{envs:?}");
    for name in envs {
        check_env(&name);
    }
}
