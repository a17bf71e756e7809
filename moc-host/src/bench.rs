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

/// Runs a benchmark.
pub fn cli_bench(args: &crate::cli::BenchArgs) -> anyhow::Result<()> {
    match args.which.as_str() {
        "ppo" => bench_ppo(&args.env, args.steps),
        other => anyhow::bail!("unknown benchmark `{other}` (available: ppo)"),
    }
}

fn bench_ppo(env: &str, steps: u64) -> anyhow::Result<()> {
    // One thread for every rayon-parallel op of the backend (ignored if a pool exists).
    let _ = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build_global();
    let spec = RunSpec {
        env: serde_json::json!({ "type": env }),
        agent: rl_zoo_pendulum_agent(),
        curriculum: None,
        teacher: None,
        budget: steps,
        seed: 0,
        n_envs: 4,
        eval_every: 0,
        eval_episodes: 0,
        checkpoint_every: 0,
    };
    let summary = train(&spec, None, &mut NoObserver)?;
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
