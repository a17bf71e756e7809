//! `moc env describe`, `moc env bench` and `moc env trace`: an env's spec as JSON, its
//! single-core speed, and a TriFinger env driven by JSON lines (the CausalWorld peer test).

use std::time::Instant;

use anyhow::Context;
use moc_api::rand::{Rng, SeedableRng};
use moc_api::rand_chacha::ChaCha8Rng;
use moc_api::{BoxSpace, EnvConfig, Environment, PluginKind, TaskSpec};
use serde_json::{Value, json};

/// Builds the env registered as `name` with its default config.
pub fn build(name: &str) -> anyhow::Result<Box<dyn Environment>> {
    let config = moc_api::registry::typed_config::<dyn EnvConfig>(
        PluginKind::Env,
        &json!({ "type": name }),
    )?;
    config
        .build()
        .with_context(|| format!("building env `{name}`"))
}

/// A bound as JSON: finite numbers as numbers, infinities as the strings `"inf"` / `"-inf"`.
fn bound(x: f32) -> Value {
    if x.is_finite() {
        json!(x)
    } else if x > 0.0 {
        json!("inf")
    } else if x < 0.0 {
        json!("-inf")
    } else {
        Value::Null
    }
}

/// A box space as `{shape, low, high}`.
pub fn space_json(space: &BoxSpace) -> Value {
    json!({
        "shape": [space.dim()],
        "low": space.low.iter().map(|x| bound(*x)).collect::<Vec<_>>(),
        "high": space.high.iter().map(|x| bound(*x)).collect::<Vec<_>>(),
    })
}

/// Prints the spec of env `name` as JSON.
pub fn describe(name: &str) -> anyhow::Result<()> {
    let env = build(name)?;
    let spec = env.spec();
    let out = json!({
        "name": spec.name,
        "observation": space_json(&spec.observation),
        "action": space_json(&spec.action),
        "goal": spec.goal.as_ref().map(space_json),
        "initial_state": spec.initial_state.as_ref().map(space_json),
        "episode_length": spec.episode_length,
    });
    println!("{}", serde_json::to_string_pretty(&out)?);
    Ok(())
}

/// Steps one copy of env `name` `steps` times with seeded uniform random actions (resetting
/// when an episode ends) and prints a last line of JSON with the speed.
pub fn bench(name: &str, steps: u64, seed: u64) -> anyhow::Result<()> {
    let mut env = build(name)?;
    let action_space = env.spec().action.clone();
    anyhow::ensure!(
        action_space.is_bounded(),
        "env `{name}`: action space is unbounded"
    );
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut action = vec![0.0f32; action_space.dim()];
    let mut episode = 0u64;
    let start = Instant::now();
    env.reset(seed, &TaskSpec::default())?;
    for _ in 0..steps {
        for (a, (l, h)) in action
            .iter_mut()
            .zip(action_space.low.iter().zip(&action_space.high))
        {
            *a = rng.random_range(*l..=*h);
        }
        if env.step(&action)?.done() {
            episode += 1;
            env.reset(seed.wrapping_add(episode), &TaskSpec::default())?;
        }
    }
    let seconds = start.elapsed().as_secs_f64();
    let out = json!({
        "env": name,
        "steps": steps,
        "seconds": seconds,
        "steps_per_second": steps as f64 / seconds.max(1e-12),
    });
    println!("{out}");
    Ok(())
}

/// Runs the TriFinger trace protocol (`moc_envs::trifinger::trace`) on stdin and stdout for env
/// `name` with config fields `config` (a JSON object).
pub fn trace(name: &str, config: &str) -> anyhow::Result<()> {
    let config: Value =
        serde_json::from_str(config).with_context(|| format!("--config is not JSON: {config}"))?;
    let stdin = std::io::stdin();
    moc_envs::trifinger::trace::run(name, &config, stdin.lock(), std::io::stdout().lock())?;
    Ok(())
}
