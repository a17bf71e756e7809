//! `moc bench ...`: benchmarks printed as ratios against a reference.
//!
//! `moc bench ppo --env classic/pendulum --steps N`: PPO training env-steps per second
//! (rollout + update, one thread) with RL-Zoo's Pendulum-v1 settings (n_envs 4, n_steps 1024,
//! gae_lambda 0.95, gamma 0.9, n_epochs 10, lr 1e-3, clip 0.2, SB3's batch 64 and
//! max_grad_norm 0.5), next to Stable-Baselines3 2.9's ~1,100 env-steps/s on one thread of
//! this kind of machine.

use crate::train::{NoObserver, RunSpec, train};

/// SB3 2.9 PPO (PyTorch CPU, one thread, MlpPolicy) on Pendulum-v1 with the settings above.
pub const SB3_PPO_PENDULUM_STEPS_PER_SECOND: f64 = 1100.0;

/// The RL-Zoo Pendulum-v1 PPO config (with SB3's defaults where RL-Zoo sets none), as `ppo`
/// agent JSON.
pub fn rl_zoo_pendulum_agent() -> serde_json::Value {
    serde_json::json!({
        "type": "ppo",
        "n_steps": 1024,
        "batch_size": 64,
        "n_epochs": 10,
        "gamma": 0.9,
        "gae_lambda": 0.95,
        "clip_range": 0.2,
        "ent_coef": 0.0,
        "vf_coef": 0.5,
        "max_grad_norm": 0.5,
        "learning_rate": 1e-3,
    })
}

/// Runs benchmark `which` (`ppo`, `moc-overhead`) on `env` for `steps` env steps.
pub fn cli_bench(which: &str, env: &str, steps: u64) -> anyhow::Result<()> {
    match which {
        "ppo" => bench_ppo(env, steps),
        "moc-overhead" => bench_moc_overhead(env, steps),
        other => anyhow::bail!("unknown benchmark `{other}` (available: ppo, moc-overhead)"),
    }
}

fn bench_ppo(env: &str, steps: u64) -> anyhow::Result<()> {
    // One thread for every rayon-parallel op of the backend (ignored if a pool exists).
    let _ = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build_global();
    let summary = train(
        &bench_spec(env, rl_zoo_pendulum_agent(), None, steps),
        None,
        &mut NoObserver,
    )?;
    let ours = summary.env_steps_per_second;
    println!(
        "ppo on {env}: {:.0} env-steps/s (rollout + update, one thread, {} env steps in {:.1} s)",
        ours, summary.env_steps, summary.wall_seconds
    );
    println!(
        "reference: Stable-Baselines3 2.9 PPO, same settings, one thread: ~{:.0} env-steps/s",
        SB3_PPO_PENDULUM_STEPS_PER_SECOND
    );
    println!(
        "{}",
        serde_json::json!({
            "bench": "ppo",
            "env": env,
            "env_steps": summary.env_steps,
            "wall_seconds": summary.wall_seconds,
            "env_steps_per_second": ours,
            "sb3_env_steps_per_second": SB3_PPO_PENDULUM_STEPS_PER_SECOND,
            "ratio_vs_sb3": ours / SB3_PPO_PENDULUM_STEPS_PER_SECOND,
        })
    );
    Ok(())
}

/// The agent both sides of `moc bench moc-overhead` train (the ablations manifest's).
pub fn overhead_agent() -> serde_json::Value {
    serde_json::json!({
        "type": "ppo", "n_steps": 512, "batch_size": 256, "n_epochs": 4,
        "gamma": 0.99, "learning_rate": 1e-3,
    })
}

/// `moc bench moc-overhead --env E --steps N`: wall time of MOC (all four modules, Bellman
/// objective) over plain PPO on the same env, agent, budget and seed, measured back to back in
/// one process. Goal: <= 1.15.
fn bench_moc_overhead(env: &str, steps: u64) -> anyhow::Result<()> {
    let _ = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build_global();
    let env = if env == "classic/pendulum" {
        "point-maze"
    } else {
        env
    };
    let run = |curriculum: Option<serde_json::Value>| {
        train(
            &bench_spec(env, overhead_agent(), curriculum, steps),
            None,
            &mut NoObserver,
        )
    };
    let ppo = run(None)?;
    let moc = run(Some(serde_json::json!({ "type": "moc" })))?;
    let ratio = moc.wall_seconds / ppo.wall_seconds;
    println!(
        "{env}, {} env steps: PPO {:.2} s, MOC {:.2} s, MOC / PPO = {ratio:.3} (goal <= 1.15)",
        ppo.env_steps, ppo.wall_seconds, moc.wall_seconds
    );
    println!(
        "{}",
        serde_json::json!({
            "bench": "moc-overhead",
            "env": env,
            "env_steps": ppo.env_steps,
            "ppo_wall_seconds": ppo.wall_seconds,
            "moc_wall_seconds": moc.wall_seconds,
            "ratio": ratio,
        })
    );
    Ok(())
}

/// A benchmark run: 4 env copies, seed 0, no evaluation, no checkpoints.
fn bench_spec(
    env: &str,
    agent: serde_json::Value,
    curriculum: Option<serde_json::Value>,
    steps: u64,
) -> RunSpec {
    RunSpec {
        env: serde_json::json!({ "type": env }),
        agent,
        curriculum,
        teacher: None,
        budget: steps,
        seed: 0,
        n_envs: 4,
        eval_every: 0,
        eval_episodes: 0,
        checkpoint_every: 0,
        run_id: String::new(),
    }
}
