//! `moc bench ...`: benchmarks printed as ratios against a reference.
//!
//! `moc bench ppo --env classic/pendulum --steps N`: PPO training env-steps per second
//! (rollout + update, one thread) with RL-Zoo's Pendulum-v1 settings (n_envs 4, n_steps 1024,
//! gae_lambda 0.95, gamma 0.9, n_epochs 10, lr 1e-3, clip 0.2, SB3's batch 64 and
//! max_grad_norm 0.5), next to Stable-Baselines3 2.9's ~1,100 env-steps/s on one thread of
//! this kind of machine.

use anyhow::Context;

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

/// Runs benchmark `which` (`ppo`, `moc-overhead`) on `env` for `steps` env steps;
/// `moc-overhead` measures `repeats` alternating pairs.
pub fn cli_bench(which: &str, env: &str, steps: u64, repeats: usize) -> anyhow::Result<()> {
    match which {
        "ppo" => bench_ppo(env, steps),
        "moc-overhead" => bench_moc_overhead(env, steps, repeats),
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

/// `moc bench moc-overhead --env E --steps N --repeats R`: wall time of MOC (all four
/// modules, Bellman objective) over plain PPO on the same env, agent, budget and seed, as `R`
/// alternating pairs (PPO, MOC, PPO, MOC, ...) in one process, so a change of machine load
/// hits both sides; prints every pair and min / median / max of the ratios. Goal: <= 1.10.
fn bench_moc_overhead(env: &str, steps: u64, repeats: usize) -> anyhow::Result<()> {
    let _ = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build_global();
    if repeats == 0 {
        anyhow::bail!("--repeats: must be at least 1");
    }
    let run = |curriculum: Option<serde_json::Value>| {
        train(
            &bench_spec(env, overhead_agent(), curriculum, steps),
            None,
            &mut NoObserver,
        )
        .with_context(|| format!("moc-overhead on {env} (MOC needs an env with goal and initial-state boxes, e.g. point-maze or trifinger/reaching)"))
    };
    let load = || {
        std::fs::read_to_string("/proc/loadavg")
            .ok()
            .and_then(|l| l.split_whitespace().next().map(str::to_string))
            .unwrap_or_else(|| "unknown".into())
    };
    let load_before = load();
    let (mut ppo, mut moc, mut ratios, mut cpu_ratios) = (vec![], vec![], vec![], vec![]);
    let mut env_steps = 0;
    for pair in 0..repeats {
        let c0 = thread_cpu_seconds();
        let p = run(None)?;
        let c1 = thread_cpu_seconds();
        let m = run(Some(serde_json::json!({ "type": "moc" })))?;
        let c2 = thread_cpu_seconds();
        env_steps = p.env_steps;
        let ratio = m.wall_seconds / p.wall_seconds;
        let cpu = match (c0, c1, c2) {
            (Some(a), Some(b), Some(c)) if b > a => {
                cpu_ratios.push((c - b) / (b - a));
                format!(
                    ", CPU {:.2} s / {:.2} s = {:.3}",
                    c - b,
                    b - a,
                    (c - b) / (b - a)
                )
            }
            _ => String::new(),
        };
        println!(
            "pair {}: PPO {:.2} s, MOC {:.2} s, MOC / PPO = {ratio:.3}{cpu}",
            pair + 1,
            p.wall_seconds,
            m.wall_seconds
        );
        ppo.push(p.wall_seconds);
        moc.push(m.wall_seconds);
        ratios.push(ratio);
    }
    let stats = |v: &[f64]| {
        let mut s = v.to_vec();
        s.sort_by(f64::total_cmp);
        let median = if s.len() % 2 == 1 {
            s[s.len() / 2]
        } else {
            (s[s.len() / 2 - 1] + s[s.len() / 2]) / 2.0
        };
        (s[0], median, s[s.len() - 1])
    };
    let (r, p, m) = (stats(&ratios), stats(&ppo), stats(&moc));
    let cpu = (!cpu_ratios.is_empty()).then(|| stats(&cpu_ratios));
    if let Some(c) = cpu {
        println!(
            "CPU time of the training thread (less sensitive to machine load): MOC / PPO min {:.3} median {:.3} max {:.3}",
            c.0, c.1, c.2
        );
    }
    println!(
        "{env}, {env_steps} env steps, {repeats} alternating pairs, load {load_before} -> {}: \
         MOC / PPO min {:.3} median {:.3} max {:.3} (goal <= 1.10); PPO median {:.2} s, MOC median {:.2} s",
        load(),
        r.0,
        r.1,
        r.2,
        p.1,
        m.1
    );
    println!(
        "{}",
        serde_json::json!({
            "bench": "moc-overhead",
            "env": env,
            "env_steps": env_steps,
            "repeats": repeats,
            "ppo_wall_seconds": ppo,
            "moc_wall_seconds": moc,
            "ratio_min": r.0,
            "ratio_median": r.1,
            "ratio_max": r.2,
            "cpu_ratio_median": cpu.map(|c| c.1),
            "load_before": load_before,
            "load_after": load(),
        })
    );
    Ok(())
}

/// CPU seconds (user + system) of the calling thread, from `/proc/thread-self/stat` (Linux;
/// `None` elsewhere). The benchmark trains on one thread, so this is the run's CPU time.
fn thread_cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/thread-self/stat").ok()?;
    // Fields after the parenthesised command name; utime and stime are fields 14 and 15.
    let rest = &stat[stat.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0) // USER_HZ is 100 on Linux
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
