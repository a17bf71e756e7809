//! [`check_agent`]: the contract of an agent, checked on the test kit's fake env without the
//! host: it acts, collects one rollout the way the trainer does, learns from it, and
//! round-trips its state.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::agent::{Agent, AgentConfig, AgentInit, Critic, Rollout};
use crate::backend::{device, tensor2, to_vec};
use crate::env::{Environment, TaskSpec};
use crate::error::{MocError, Result};
use crate::testkit::{FakeEnv, FakeEnvConfig};

/// Env copies of the check (a batch of more than one row).
const N_ENVS: usize = 2;
/// Context size of the check (a curriculum's context reaches the agent).
const CONTEXT: usize = 2;

/// Checks `config`'s agent on the fake env (observation 4, action 2, context 2, 2 copies);
/// the error names the broken rule. The rules:
///
/// - `rollout_steps() > 0`; `act` returns `batch * action_dim` finite actions and one finite
///   log-probability and value per row; `values` one finite value per row;
/// - seeded: two agents built from one init act identically, sampled or deterministic, and
///   deterministic acting repeats itself;
/// - `learn` on a rollout collected as the trainer collects it returns finite stats (only
///   `explained_variance` may be NaN) and changes the policy;
/// - `save` then `load` into a fresh agent continues with identical actions (RNG included);
/// - a critic, if any, gives `[B]` values, Q-values and log-probabilities and a `[B, act]`
///   sample, all finite.
pub fn check_agent(config: &dyn AgentConfig) -> Result<()> {
    let env_config = FakeEnvConfig::default();
    let spec = FakeEnv::new(env_config.clone())?.spec().clone();
    let init = AgentInit {
        obs_dim: spec.observation.dim(),
        action: spec.action.clone(),
        context_dim: CONTEXT,
        n_envs: N_ENVS,
        seed: 5,
    };
    let fail = |rule: &str, detail: String| {
        Err(MocError::invalid(format!("check_agent: {rule}: {detail}")))
    };
    let (mut a, mut b) = (config.build(&init)?, config.build(&init)?);
    let steps = a.rollout_steps();
    if steps == 0 {
        return fail("rollout_steps", "0 steps per rollout".into());
    }
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let obs: Vec<f32> = (0..N_ENVS * init.obs_dim)
        .map(|_| rng.random_range(-1.0f32..=1.0))
        .collect();
    let ctx: Vec<f32> = (0..N_ENVS * CONTEXT)
        .map(|_| rng.random_range(-1.0f32..=1.0))
        .collect();
    let ad = init.action.dim();

    let out = a.act(&obs, &ctx, false);
    if out.actions.len() != N_ENVS * ad
        || out.log_probs.len() != N_ENVS
        || out.values.len() != N_ENVS
    {
        return fail(
            "act",
            format!(
                "{} actions, {} log-probs, {} values for {N_ENVS} rows of action size {ad}",
                out.actions.len(),
                out.log_probs.len(),
                out.values.len()
            ),
        );
    }
    let all_finite = |v: &[f32]| v.iter().all(|x| x.is_finite());
    if !(all_finite(&out.actions) && all_finite(&out.log_probs) && all_finite(&out.values)) {
        return fail("act", format!("non-finite output {out:?}"));
    }
    if b.act(&obs, &ctx, false) != out {
        return fail(
            "seeded",
            "two agents of one init sample different actions".into(),
        );
    }
    let (d1, d2) = (a.act(&obs, &ctx, true), a.act(&obs, &ctx, true));
    if d1.actions != d2.actions || b.act(&obs, &ctx, true).actions != d1.actions {
        return fail(
            "seeded",
            "deterministic actions differ between calls or agents".into(),
        );
    }
    let v = a.values(&obs, &ctx);
    if v.len() != N_ENVS || !all_finite(&v) {
        return fail("values", format!("{v:?} for {N_ENVS} rows"));
    }

    let rollout = collect(a.as_mut(), &env_config, &ctx, steps)?;
    let before = a.act(&obs, &ctx, true).actions;
    let stats = a.learn(&rollout)?;
    if let Some((k, v)) = stats
        .iter()
        .find(|(k, v)| !v.is_finite() && k.as_str() != "explained_variance")
    {
        return fail("learn", format!("stat `{k}` is {v}"));
    }
    if a.act(&obs, &ctx, true).actions == before {
        return fail(
            "learn",
            "the deterministic policy is unchanged after an update".into(),
        );
    }

    let saved = a.save()?;
    let mut c = config.build(&AgentInit {
        seed: 99,
        ..init.clone()
    })?;
    c.load(&saved)?;
    for deterministic in [true, false, false] {
        if a.act(&obs, &ctx, deterministic) != c.act(&obs, &ctx, deterministic) {
            return fail(
                "save/load",
                format!("a loaded agent acts differently (deterministic = {deterministic})"),
            );
        }
    }

    match a.critic() {
        Some(critic) => check_critic(critic, &obs, &ctx, &out.actions, init.obs_dim, ad),
        None => Ok(()),
    }
}

/// The critic's Q-value, value, log-prob and sampled actions: one finite number per row, an
/// action per row.
fn check_critic(
    critic: &dyn Critic,
    obs: &[f32],
    ctx: &[f32],
    actions: &[f32],
    obs_dim: usize,
    ad: usize,
) -> Result<()> {
    let fail = |rule: &str, detail: String| {
        Err(MocError::invalid(format!("check_agent: {rule}: {detail}")))
    };
    let all_finite = |v: &[f32]| v.iter().all(|x| x.is_finite());
    let dev = device();
    let o = tensor2(obs.to_vec(), N_ENVS, obs_dim, &dev);
    let c = tensor2(ctx.to_vec(), N_ENVS, CONTEXT, &dev);
    let act = tensor2(actions.to_vec(), N_ENVS, ad, &dev);
    let (sample, lp) = critic.sample_action(o.clone(), c.clone(), 3);
    let parts = [
        (
            "q_value",
            to_vec(critic.q_value(o.clone(), act.clone(), c.clone())),
        ),
        ("value", to_vec(critic.value(o.clone(), c.clone()))),
        ("log_prob", to_vec(critic.log_prob(o, c, act))),
        ("sample_action log-prob", to_vec(lp)),
    ];
    for (what, v) in parts {
        if v.len() != N_ENVS || !all_finite(&v) {
            return fail("critic", format!("{what} gave {v:?} for {N_ENVS} rows"));
        }
    }
    if sample.dims() != [N_ENVS, ad] {
        return fail(
            "critic",
            format!("sample_action gave shape {:?}", sample.dims()),
        );
    }
    Ok(())
}

/// One rollout of `steps` steps per copy on the fake env, filled as the trainer fills it
/// (time-major, time-limit bootstrapping, the next episode started after an end).
fn collect(
    agent: &mut dyn Agent,
    env_config: &FakeEnvConfig,
    ctx: &[f32],
    steps: usize,
) -> Result<Rollout> {
    let mut envs: Vec<FakeEnv> = (0..N_ENVS)
        .map(|_| FakeEnv::new(env_config.clone()))
        .collect::<Result<_>>()?;
    let od = envs[0].spec().observation.dim();
    let ad = envs[0].spec().action.dim();
    let mut obs: Vec<Vec<f32>> = envs
        .iter_mut()
        .enumerate()
        .map(|(i, e)| e.reset(i as u64, &TaskSpec::default()))
        .collect::<Result<_>>()?;
    let mut rollout = Rollout::with_capacity(N_ENVS, steps, od, ad, CONTEXT);
    let mut resets = N_ENVS as u64;
    for _ in 0..steps {
        let batch: Vec<f32> = obs.concat();
        let out = agent.act(&batch, ctx, false);
        for (e, env) in envs.iter_mut().enumerate() {
            let a = &out.actions[e * ad..(e + 1) * ad];
            let clipped = env.spec().action.clip(a);
            let st = env.step(&clipped)?;
            rollout.obs.extend_from_slice(&obs[e]);
            rollout
                .contexts
                .extend_from_slice(&ctx[e * CONTEXT..(e + 1) * CONTEXT]);
            rollout.actions.extend_from_slice(a);
            rollout.log_probs.push(out.log_probs[e]);
            rollout.values.push(out.values[e]);
            rollout.rewards.push(st.reward);
            rollout.shaping.push(0.0);
            rollout.tags.push(0);
            rollout.terminated.push(st.terminated);
            let truncated = st.truncated && !st.terminated;
            rollout.truncated.push(truncated);
            rollout.truncation_values.push(if truncated {
                agent.values(&st.obs, &ctx[e * CONTEXT..(e + 1) * CONTEXT])[0]
            } else {
                0.0
            });
            rollout.next_obs.extend_from_slice(&st.obs);
            obs[e] = if st.done() {
                resets += 1;
                env.reset(resets, &TaskSpec::default())?
            } else {
                st.obs
            };
        }
        rollout.n_steps += 1;
    }
    rollout.last_values = agent.values(&obs.concat(), ctx);
    Ok(rollout)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testkit::FakeAgentConfig;

    #[test]
    fn the_fake_agent_fails_the_learning_rule_it_does_not_meet() {
        // The fake agent counts updates but never changes its policy: check_agent says so.
        let err = check_agent(&FakeAgentConfig::default())
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("check_agent: learn: the deterministic policy is unchanged"),
            "{err}"
        );
    }
}
