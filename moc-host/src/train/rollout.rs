//! Step 1 of an iteration: the rollout. Every env copy runs `n_steps` steps under the agent;
//! the curriculum hooks run around it: `begin_episode` (and `task_rejected`) before each
//! reset, `shaping` at every step, `end_episode` after each episode. Every observation,
//! action and reward is checked finite; an error names the env, the copy and the env step.

use anyhow::Context;
use moc_api::{ActOutput, EpisodeOutcome, EpisodePlan, Info, MocError, Step, TaskSpec};
use rand::RngCore;

use super::{EpisodeRecord, Trainer, first_non_finite};

/// The running episode of one env copy.
#[derive(Clone, Debug)]
pub(super) struct Slot {
    /// Seed of the episode's reset.
    pub reset_seed: u64,
    /// What the curriculum planned (the task given to reset, the agent's context).
    pub plan: EpisodePlan,
    /// Actions since the reset, flattened (kept only when the run checkpoints: a resume
    /// replays them).
    pub actions: Vec<f32>,
    /// The current observation.
    pub obs: Vec<f32>,
    /// Environment return so far.
    pub ret: f32,
    /// Steps so far.
    pub len: usize,
    /// Info of the last step.
    pub info: Info,
}

/// An env copy's target task, held for [`moc_api::EnvSpec::task_resample_every`] episodes.
#[derive(Clone, Debug, PartialEq)]
pub struct HeldTarget {
    /// The task.
    pub task: TaskSpec,
    /// Episodes it has been the target of so far.
    pub episodes: usize,
}

/// A task the env rejects is asked again this many times, then the target task is used.
const MAX_TASK_ATTEMPTS: usize = 8;

impl Trainer<'_> {
    /// Starts a fresh episode in copy `e`: a target task from the env's own distribution
    /// (Algorithm 1, step 1), the curriculum's plan for it, and the reset.
    ///
    /// A task the env rejects (e.g. a goal inside a wall) is reported to the curriculum as a
    /// rejection (not an episode outcome), which is asked again (up to [`MAX_TASK_ATTEMPTS`]
    /// times); then the episode runs on its target task, with the context the curriculum gives
    /// that task (the agent is never told a goal it is not pursuing).
    pub(super) fn begin_episode(&mut self, e: usize) -> anyhow::Result<Slot> {
        let cd = self.dims.ctx;
        let reset_seed = self.rng.next_u64();
        let target = self.target_task(e);
        let mut attempt = 0;
        let (plan, obs) = loop {
            let mut plan = self
                .curriculum
                .begin_episode(e, &target)
                .with_context(|| format!("curriculum: planning an episode of env copy {e}"))?;
            if plan.context.len() != cd {
                anyhow::bail!(
                    "curriculum gave a context of {} values, declared {cd}",
                    plan.context.len()
                );
            }
            match self.envs.reset(e, reset_seed, &plan.task) {
                Ok(obs) => break (plan, obs),
                Err(reason @ MocError::Invalid(_)) if plan.task != TaskSpec::default() => {
                    self.rejected_tasks += 1;
                    self.curriculum.task_rejected(e, &plan, &reason);
                    attempt += 1;
                    if attempt == MAX_TASK_ATTEMPTS {
                        plan.task = target.clone();
                        plan.context = self.curriculum.evaluation_context(&plan.task);
                        plan.tag = 0; // issued by no generation of the curriculum
                        let obs = self
                            .envs
                            .reset(e, reset_seed, &plan.task)
                            .with_context(|| format!("reset of env copy {e}"))?;
                        break (plan, obs);
                    }
                }
                Err(err) => {
                    return Err(anyhow::Error::new(err).context(format!("reset of env copy {e}")));
                }
            }
        };
        self.check_observation(e, &obs, "after reset")?;
        Ok(Slot {
            reset_seed,
            plan,
            actions: Vec::new(),
            obs,
            ret: 0.0,
            len: 0,
            info: Info::default(),
        })
    }

    /// The target task of copy `e`'s next episode: the held one while it has served fewer than
    /// `task_resample_every` episodes, else a fresh draw from the env's own distribution.
    fn target_task(&mut self, e: usize) -> TaskSpec {
        let every = self.env_spec.task_resample_every.max(1);
        match &mut self.targets[e] {
            Some(held) if held.episodes < every => {
                held.episodes += 1;
                held.task.clone()
            }
            slot => {
                let task = self.envs.env(e).sample_task(&mut self.task_rng);
                *slot = Some(HeldTarget {
                    task: task.clone(),
                    episodes: 1,
                });
                task
            }
        }
    }

    /// Runs `n_steps` steps of every copy into `self.rollout` (with `last_values` of the
    /// observations after the last step); returns the episodes that finished.
    pub(super) fn collect_rollout(&mut self) -> anyhow::Result<Vec<EpisodeRecord>> {
        let (n, od, ad, cd) = (
            self.dims.n_envs,
            self.dims.obs,
            self.dims.act,
            self.dims.ctx,
        );
        let keep_actions = self.spec.checkpoint_every > 0;
        let mut finished = Vec::new();
        self.rollout.clear();
        for _ in 0..self.dims.n_steps {
            self.fill_batches();
            let out = self.agent.act(&self.obs_batch, &self.ctx_batch, false);
            self.check_agent_output(&out)?;
            let steps = self
                .envs
                .step(&out.actions)
                .with_context(|| format!("env step {}", self.env_steps))?;
            let mut truncated_rows: Vec<(usize, usize)> = vec![]; // (env copy, rollout row)
            for (e, st) in steps.iter().enumerate() {
                self.check_step(e, st)?;
                let slot = &mut self.slots[e];
                let shaping = self
                    .curriculum
                    .shaping(e, &slot.obs, &st.obs, st.terminated)
                    .with_context(|| format!("curriculum shaping (env copy {e})"))?;
                if !shaping.is_finite() {
                    anyhow::bail!(
                        "numeric failure: curriculum shaping is {shaping} (env copy {e}, env step {})",
                        self.env_steps
                    );
                }
                let action = &out.actions[e * ad..(e + 1) * ad];
                let r = &mut self.rollout;
                let row = r.rewards.len();
                r.obs.extend_from_slice(&slot.obs);
                r.contexts.extend_from_slice(&slot.plan.context);
                r.actions.extend_from_slice(action);
                r.log_probs.push(out.log_probs[e]);
                r.values.push(out.values[e]);
                r.rewards.push(st.reward + shaping);
                r.shaping.push(shaping);
                r.tags.push(slot.plan.tag);
                r.terminated.push(st.terminated);
                r.truncated.push(st.truncated && !st.terminated);
                r.truncation_values.push(0.0);
                r.next_obs.extend_from_slice(&st.obs);
                slot.ret += st.reward;
                slot.len += 1;
                slot.info = st.info.clone();
                if keep_actions {
                    slot.actions.extend_from_slice(action);
                }
                if st.truncated && !st.terminated {
                    truncated_rows.push((e, row));
                }
            }
            self.env_steps += n as u64;
            self.rollout.n_steps += 1;
            // Time-limit bootstrapping: V(s_{t+1}, c) of the true final observation.
            if !truncated_rows.is_empty() {
                let mut o = Vec::with_capacity(truncated_rows.len() * od);
                let mut c = Vec::with_capacity(truncated_rows.len() * cd);
                for &(e, _) in &truncated_rows {
                    o.extend_from_slice(&steps[e].obs);
                    c.extend_from_slice(&self.slots[e].plan.context);
                }
                let v = self.agent.values(&o, &c);
                for (&(_, row), v) in truncated_rows.iter().zip(v) {
                    self.rollout.truncation_values[row] = v;
                }
            }
            for (e, st) in steps.into_iter().enumerate() {
                self.observer.on_step(
                    self.env_steps,
                    e,
                    self.envs.env(e),
                    &self.slots[e].plan,
                    &st,
                );
                if st.done() {
                    finished.push(self.finish_episode(e, st.obs));
                    self.slots[e] = self.begin_episode(e)?;
                } else {
                    self.slots[e].obs = st.obs;
                }
            }
        }
        self.fill_batches();
        self.rollout.last_values = self.agent.values(&self.obs_batch, &self.ctx_batch);
        Ok(finished)
    }

    /// The episode of copy `e` ended with `final_obs`: the curriculum and the observer learn
    /// its outcome.
    fn finish_episode(&mut self, e: usize, final_obs: Vec<f32>) -> EpisodeRecord {
        let slot = &self.slots[e];
        let outcome = EpisodeOutcome {
            episode_return: slot.ret,
            fractional_success: slot.info.fractional_success,
            success: slot.info.success,
            length: slot.len,
            final_obs,
            achieved_goal: slot.info.achieved_goal.clone(),
        };
        self.curriculum.end_episode(e, &slot.plan, &outcome);
        let snapshot = self.envs.env(e).snapshot();
        self.observer.on_episode(e, &slot.plan, &outcome, &snapshot);
        self.episodes += 1;
        EpisodeRecord {
            episode_return: outcome.episode_return,
            fractional_success: outcome.fractional_success,
            success: outcome.success,
        }
    }

    /// The slots' observations and contexts as the agent's batch.
    fn fill_batches(&mut self) {
        self.obs_batch.clear();
        self.ctx_batch.clear();
        for s in &self.slots {
            self.obs_batch.extend_from_slice(&s.obs);
            self.ctx_batch.extend_from_slice(&s.plan.context);
        }
    }

    /// The agent's batch has the right sizes and finite actions and values.
    fn check_agent_output(&self, out: &ActOutput) -> anyhow::Result<()> {
        let (n, ad) = (self.dims.n_envs, self.dims.act);
        if out.actions.len() != n * ad || out.values.len() != n || out.log_probs.len() != n {
            anyhow::bail!(
                "agent `{}` returned {} actions, {} values and {} log-probabilities for {n} env \
                 copies of action size {ad}",
                self.agent_name(),
                out.actions.len(),
                out.values.len(),
                out.log_probs.len()
            );
        }
        if let Some((i, v)) = first_non_finite(&out.actions) {
            anyhow::bail!(
                "numeric failure: agent `{}` gave action[{}] = {v} for env copy {} of env `{}` \
                 at env step {}",
                self.agent_name(),
                i % ad,
                i / ad,
                self.env_spec.name,
                self.env_steps
            );
        }
        if let Some((e, v)) = first_non_finite(&out.values) {
            anyhow::bail!(
                "numeric failure: agent `{}` gave the value {v} for env copy {e} at env step {}",
                self.agent_name(),
                self.env_steps
            );
        }
        Ok(())
    }

    /// The env's step has a finite observation of the declared size and a finite reward.
    fn check_step(&self, e: usize, st: &Step) -> anyhow::Result<()> {
        self.check_observation(e, &st.obs, "after a step")?;
        if !st.reward.is_finite() {
            anyhow::bail!(
                "numeric failure: env `{}` gave the reward {} (env copy {e}, env step {})",
                self.env_spec.name,
                st.reward,
                self.env_steps
            );
        }
        Ok(())
    }

    fn check_observation(&self, e: usize, obs: &[f32], when: &str) -> anyhow::Result<()> {
        if obs.len() != self.dims.obs {
            anyhow::bail!(
                "env `{}` gave an observation of {} values {when}, declared {} (env copy {e}, \
                 env step {})",
                self.env_spec.name,
                obs.len(),
                self.dims.obs,
                self.env_steps
            );
        }
        if let Some((i, v)) = first_non_finite(obs) {
            anyhow::bail!(
                "numeric failure: env `{}` gave observation[{i}] = {v} {when} (env copy {e}, \
                 env step {})",
                self.env_spec.name,
                self.env_steps
            );
        }
        Ok(())
    }
}
