//! Stand-in for the training loop of `crate::train` with the same API (`RunSpec`, `EvalRow`,
//! `TrainObserver`, `Checkpoint`, `train`), used until that lands. It trains a plain agent
//! (no curriculum, no teacher) and checkpoints at update boundaries, resetting every env copy
//! there so that a resumed run continues bit-identically.

use moc_api::registry::{PluginKind, typed_config};
use moc_api::{
    AgentConfig, AgentInit, EnvConfig, EpisodeOutcome, EpisodePlan, Rollout, StateSnapshot,
    TaskSpec, VecEnv,
};
use serde::{Deserialize, Serialize};

/// Everything one run needs.
#[derive(Clone, Debug)]
pub struct RunSpec {
    /// Env table with `type`.
    pub env: serde_json::Value,
    /// Agent table with `type`.
    pub agent: serde_json::Value,
    /// Curriculum table.
    pub curriculum: Option<serde_json::Value>,
    /// Teacher table.
    pub teacher: Option<serde_json::Value>,
    /// Env steps.
    pub budget: u64,
    /// Seed.
    pub seed: u64,
    /// Env copies.
    pub n_envs: usize,
    /// Evaluation period in env steps.
    pub eval_every: u64,
    /// Episodes per evaluation.
    pub eval_episodes: usize,
    /// Checkpoint period in env steps.
    pub checkpoint_every: u64,
}

/// One evaluation.
#[derive(Clone, Debug, PartialEq)]
pub struct EvalRow {
    /// Env steps so far.
    pub env_steps: u64,
    /// Mean episode return.
    pub mean_episode_reward: f64,
    /// Mean final fractional success.
    pub fractional_success: f64,
    /// Fraction of solved episodes.
    pub success_rate: f64,
    /// Wall-clock seconds since the start.
    pub wall_seconds: f64,
}

/// Callbacks of a training run.
pub trait TrainObserver {
    /// After each evaluation.
    fn on_eval(&mut self, row: &EvalRow) {
        let _ = row;
    }
    /// After each finished training episode.
    fn on_episode(
        &mut self,
        env_index: usize,
        plan: &EpisodePlan,
        outcome: &EpisodeOutcome,
        snapshot: &StateSnapshot,
    ) {
        let _ = (env_index, plan, outcome, snapshot);
    }
    /// At each checkpoint.
    fn on_checkpoint(&mut self, checkpoint: &Checkpoint) -> anyhow::Result<()> {
        let _ = checkpoint;
        Ok(())
    }
}

/// Resumable state.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Checkpoint {
    env_steps: u64,
    episodes: u64,
    next_eval: u64,
    evals: u64,
    next_checkpoint: u64,
    agent: Vec<u8>,
}

/// Summary of a run.
#[derive(Clone, Debug, Default)]
pub struct TrainSummary {
    /// Env steps done.
    pub env_steps: u64,
}

fn mix(a: u64, b: u64) -> u64 {
    let mut z = a ^ b.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Trains `spec` (from `resume` if given), reporting to `observer`.
pub fn train(
    spec: &RunSpec,
    resume: Option<Checkpoint>,
    observer: &mut dyn TrainObserver,
) -> anyhow::Result<TrainSummary> {
    if spec.curriculum.is_some() || spec.teacher.is_some() {
        anyhow::bail!("curricula and teachers need the trainer of moc-host/src/train.rs");
    }
    let start = std::time::Instant::now();
    let env_config = typed_config::<dyn EnvConfig>(PluginKind::Env, &spec.env)?;
    let agent_config = typed_config::<dyn AgentConfig>(PluginKind::Agent, &spec.agent)?;
    let mut envs = VecEnv::new(env_config.as_ref(), spec.n_envs)?;
    let mut eval_env = env_config.build()?;
    let obs_dim = envs.spec().observation.dim();
    let act_dim = envs.spec().action.dim();
    let n = spec.n_envs;
    let mut agent = agent_config.build(&AgentInit {
        obs_dim,
        action: envs.spec().action.clone(),
        context_dim: 0,
        n_envs: n,
        seed: spec.seed,
    })?;
    let mut ck = match resume {
        Some(c) => {
            agent.load(&c.agent)?;
            c
        }
        None => Checkpoint {
            env_steps: 0,
            episodes: 0,
            next_eval: spec.eval_every,
            evals: 0,
            next_checkpoint: spec.checkpoint_every,
            agent: vec![],
        },
    };
    let plan = EpisodePlan::default();
    let mut obs = vec![0.0f32; n * obs_dim];
    let mut returns = vec![0.0f32; n];
    let mut lengths = vec![0usize; n];
    let reset_all =
        |envs: &mut VecEnv, ck: &mut Checkpoint, obs: &mut [f32]| -> anyhow::Result<()> {
            for i in 0..n {
                let o = envs.reset(i, mix(spec.seed, ck.episodes), &TaskSpec::default())?;
                ck.episodes += 1;
                obs[i * obs_dim..(i + 1) * obs_dim].copy_from_slice(&o);
            }
            Ok(())
        };
    reset_all(&mut envs, &mut ck, &mut obs)?;
    while ck.env_steps < spec.budget {
        let mut rollout = Rollout::with_capacity(n, agent.rollout_steps(), obs_dim, act_dim, 0);
        for _ in 0..agent.rollout_steps() {
            let out = agent.act(&obs, &[], false);
            let steps = envs.step(&out.actions);
            rollout.obs.extend_from_slice(&obs);
            rollout.actions.extend_from_slice(&out.actions);
            rollout.log_probs.extend_from_slice(&out.log_probs);
            rollout.values.extend_from_slice(&out.values);
            for (i, s) in steps.iter().enumerate() {
                rollout.rewards.push(s.reward);
                rollout.terminated.push(s.terminated);
                rollout.truncated.push(s.truncated);
                rollout.truncation_values.push(0.0);
                rollout.next_obs.extend_from_slice(&s.obs);
                returns[i] += s.reward;
                lengths[i] += 1;
                let mut o = s.obs.clone();
                if s.done() {
                    let outcome = EpisodeOutcome {
                        episode_return: returns[i],
                        fractional_success: s.info.fractional_success,
                        success: s.info.success,
                        length: lengths[i],
                        final_obs: s.obs.clone(),
                        achieved_goal: s.info.achieved_goal.clone(),
                    };
                    observer.on_episode(i, &plan, &outcome, &envs.env(i).snapshot());
                    returns[i] = 0.0;
                    lengths[i] = 0;
                    o = envs.reset(i, mix(spec.seed, ck.episodes), &TaskSpec::default())?;
                    ck.episodes += 1;
                }
                obs[i * obs_dim..(i + 1) * obs_dim].copy_from_slice(&o);
            }
            rollout.n_steps += 1;
            ck.env_steps += n as u64;
        }
        rollout.last_values = vec![0.0; n];
        agent.learn(&rollout)?;
        let done = ck.env_steps >= spec.budget;
        if ck.env_steps >= ck.next_eval || done {
            while ck.next_eval <= ck.env_steps {
                ck.next_eval += spec.eval_every;
            }
            let (mut r, mut f, mut s) = (0.0f64, 0.0f64, 0.0f64);
            for e in 0..spec.eval_episodes {
                let mut o = eval_env.reset(
                    mix(!spec.seed, ck.evals * 1000 + e as u64),
                    &TaskSpec::default(),
                )?;
                loop {
                    let a = agent.act(&o, &[], true);
                    let st = eval_env.step(&a.actions);
                    r += st.reward as f64;
                    o = st.obs.clone();
                    if st.done() {
                        f += st.info.fractional_success as f64;
                        s += st.info.success as u8 as f64;
                        break;
                    }
                }
            }
            ck.evals += 1;
            let k = spec.eval_episodes.max(1) as f64;
            observer.on_eval(&EvalRow {
                env_steps: ck.env_steps,
                mean_episode_reward: r / k,
                fractional_success: f / k,
                success_rate: s / k,
                wall_seconds: start.elapsed().as_secs_f64(),
            });
        }
        if ck.env_steps >= ck.next_checkpoint && !done {
            while ck.next_checkpoint <= ck.env_steps {
                ck.next_checkpoint += spec.checkpoint_every;
            }
            reset_all(&mut envs, &mut ck, &mut obs)?;
            returns.iter_mut().for_each(|r| *r = 0.0);
            lengths.iter_mut().for_each(|l| *l = 0);
            ck.agent = agent.save()?;
            observer.on_checkpoint(&ck)?;
        }
    }
    Ok(TrainSummary {
        env_steps: ck.env_steps,
    })
}
