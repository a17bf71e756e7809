//! Property tests: every teacher under random sequences of proposals, outcomes, rejections,
//! foreign outcomes and checkpoint round trips, on a 2-D, a 1-D and a degenerate task box
//! (`moc_api::testkit::teacher::check_teacher_ops`: no panic, every proposal inside the box,
//! every round trip exact). Configs are small so that the fitted phases (GMM fits, RIAC
//! splits, GAN trainings, ADR moves, PLR replays) happen within a sequence. Case counts are in
//! `docs/teachers.md`.

use moc_api::registry::typed_config;
use moc_api::testkit::teacher::{
    TeacherOp, check_teacher_ops, degenerate_env, synthetic_env, synthetic_env_1d,
};
use moc_api::{EnvSpec, PluginKind, TaskTarget, TeacherConfig};
use proptest::prelude::*;
use serde_json::json;

fn op() -> impl Strategy<Value = TeacherOp> {
    let ret = prop_oneof![Just(0.0f32), Just(1.0f32), -5.0f32..5.0];
    prop_oneof![
        8 => Just(TeacherOp::Propose),
        6 => (ret.clone(), any::<bool>()).prop_map(|(episode_return, success)| {
            TeacherOp::Observe { episode_return, success }
        }),
        2 => Just(TeacherOp::RejectLast),
        1 => (proptest::collection::vec(0.0f32..=1.0, 1..3), ret)
            .prop_map(|(u, episode_return)| TeacherOp::ObserveForeign { u, episode_return }),
        1 => (0u64..1000).prop_map(|seed| TeacherOp::SaveLoad { seed }),
    ]
}

fn env() -> impl Strategy<Value = EnvSpec> {
    prop_oneof![
        Just(synthetic_env()),
        Just(synthetic_env_1d()),
        Just(degenerate_env())
    ]
}

fn check(
    spec: &serde_json::Value,
    target: TaskTarget,
    env: &EnvSpec,
    seed: u64,
    ops: &[TeacherOp],
) -> Result<(), TestCaseError> {
    let config = typed_config::<dyn TeacherConfig>(PluginKind::Teacher, spec)
        .map_err(|e| TestCaseError::fail(format!("{spec}: {e}")))?;
    check_teacher_ops(config.as_ref(), env, target, seed, ops)
        .map_err(|e| TestCaseError::fail(e.to_string()))
}

/// Cheap teachers: 96 cases of up to 150 ops each.
const CASES: u32 = 96;
/// GAN teachers (a training per 3 labelled goals): 32 cases of up to 150 ops each.
const GAN_CASES: u32 = 32;

fn tiny_gan(kind: &str) -> serde_json::Value {
    json!({
        "type": kind, "update_size": 3, "n_rollouts": 1, "n_iterations": 2,
        "gan": {"generator_hidden": 8, "discriminator_hidden": 8, "batch_size": 4},
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(CASES))]

    #[test]
    fn gmm_and_region_teachers_survive_any_sequence(
        which in 0usize..4,
        env in env(),
        seed in 0u64..1000,
        ops in proptest::collection::vec(op(), 0..150),
    ) {
        let spec = [
            json!({"type": "alp-gmm", "fit_rate": 10, "k_max": 3}),
            json!({"type": "covar-gmm", "fit_rate": 10, "k_max": 3}),
            json!({"type": "riac", "max_region_size": 8}),
            json!({"type": "riac", "max_region_size": 8, "sampling_in_leaves_only": true,
                   "target": "initial-state"}),
        ][which].clone();
        let target = if which == 3 { TaskTarget::InitialState } else { TaskTarget::Goal };
        check(&spec, target, &env, seed, &ops)?;
    }

    #[test]
    fn adr_plr_random_and_fixed_survive_any_sequence(
        which in 0usize..5,
        env in env(),
        seed in 0u64..1000,
        ops in proptest::collection::vec(op(), 0..150),
    ) {
        let centre: Vec<f32> = env.goal.as_ref().unwrap().centre_and_half_width().0;
        let spec = [
            json!({"type": "adr", "threshold_low": 0.2, "threshold_high": 0.8, "queue_len": 2}),
            json!({"type": "adr", "threshold_low": 0.2, "threshold_high": 0.8, "queue_len": 2,
                   "target": "initial-state"}),
            json!({"type": "plr", "n_levels": 5}),
            json!({"type": "random"}),
            json!({"type": "fixed", "task": centre}),
        ][which].clone();
        let target = if which == 1 { TaskTarget::InitialState } else { TaskTarget::Goal };
        check(&spec, target, &env, seed, &ops)?;
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(GAN_CASES))]

    #[test]
    fn gan_teachers_survive_any_sequence(
        initial in any::<bool>(),
        env in env(),
        seed in 0u64..1000,
        ops in proptest::collection::vec(op(), 0..150),
    ) {
        let (spec, target) = if initial {
            (tiny_gan("initial-gan"), TaskTarget::InitialState)
        } else {
            (tiny_gan("goal-gan"), TaskTarget::Goal)
        };
        check(&spec, target, &env, seed, &ops)?;
    }
}
