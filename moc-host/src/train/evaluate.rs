//! Step 3 of an iteration: evaluation. Deterministic actions on `eval_episodes` tasks of the
//! env's evaluation distribution (`Environment::evaluation_task`: its own distribution, or its
//! feasible part), seeded per evaluation so every method of a sweep is measured on the same
//! tasks, on a separate env copy, with the context the curriculum gives each task.

use anyhow::Context;
use moc_api::Info;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::{EvalEpisode, EvalRow, Trainer, crossed, first_non_finite, mix, streams};

/// The seeds of episode `k` of evaluation `eval_index` of a run seeded `run_seed`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct EpisodeSeeds {
    /// The seed of the `ChaCha8Rng` that draws the episode's task
    /// (`Environment::evaluation_task`).
    pub task: u64,
    /// The seed of the episode's reset.
    pub reset: u64,
}

/// The seeds every evaluation uses, so that a peer (`moc bench ppo-learning --peer`) can play
/// the same episodes.
pub fn evaluation_episode_seeds(run_seed: u64, eval_index: u64, k: usize) -> EpisodeSeeds {
    let base = mix(mix(run_seed, streams::EVALUATION), eval_index);
    EpisodeSeeds {
        task: mix(base, 2 * k as u64 + 1),
        reset: mix(base, 2 * k as u64),
    }
}

impl Trainer<'_> {
    /// Whether the update that started at `steps_before` ends with an evaluation: one every
    /// `eval_every` env steps, and one at the end of the budget.
    pub(super) fn evaluation_due(&self, steps_before: u64) -> bool {
        let last_round = self.env_steps >= self.spec.budget;
        self.spec.eval_episodes > 0
            && (crossed(steps_before, self.env_steps, self.spec.eval_every)
                || (last_round
                    && self.eval_rows.last().map(|r| r.env_steps) != Some(self.env_steps)))
    }

    /// Whether the run starts with an evaluation at env step 0 (the untrained agent, so a
    /// learning curve starts at 0): with periodic evaluations, on a fresh run (a resumed run
    /// has that row in its checkpoint already).
    pub(super) fn evaluation_at_start_due(&self) -> bool {
        self.spec.eval_episodes > 0
            && self.spec.eval_every > 0
            && self.env_steps == 0
            && self.eval_rows.is_empty()
    }

    /// Evaluates now and reports the row.
    pub(super) fn evaluate_now(&mut self) -> anyhow::Result<()> {
        let (mut row, mut episodes) = self.evaluate(self.eval_rows.len() as u64)?;
        row.env_steps = self.env_steps;
        row.wall_seconds = self.wall();
        for e in &mut episodes {
            e.env_steps = self.env_steps;
        }
        self.observer.on_eval_episodes(&episodes);
        self.bar.set_message(format!(
            "eval reward {:.2} success {:.2}",
            row.mean_episode_reward, row.success_rate
        ));
        self.observer.on_eval(&row);
        self.eval_rows.push(row);
        Ok(())
    }

    /// The `eval_index`-th evaluation and its episodes (`env_steps` and `wall_seconds` left 0).
    fn evaluate(&mut self, eval_index: u64) -> anyhow::Result<(EvalRow, Vec<EvalEpisode>)> {
        let env = self.eval_env.as_mut();
        let max_len = env.spec().episode_length.saturating_mul(2) + 10;
        let context_dim = self.curriculum.context_dim();
        let (mut ret_sum, mut frac_sum, mut solved) = (0.0f64, 0.0f64, 0usize);
        let episodes = self.spec.eval_episodes;
        let mut records = Vec::with_capacity(episodes);
        let where_ = |k: usize, t: usize| format!("evaluation {eval_index}, episode {k}, step {t}");
        for k in 0..episodes {
            // A task of the env's own distribution, and the context the curriculum gives for it.
            let seeds = evaluation_episode_seeds(self.spec.seed, eval_index, k);
            let mut task_rng = ChaCha8Rng::seed_from_u64(seeds.task);
            let task = env.evaluation_task(&mut task_rng);
            let ctx = self.curriculum.evaluation_context(&task);
            if ctx.len() != context_dim {
                anyhow::bail!(
                    "curriculum gave an evaluation context of {} values, declared {context_dim}",
                    ctx.len()
                );
            }
            let mut obs = env.reset(seeds.reset, &task).context("evaluation reset")?;
            let mut ret = 0.0f64;
            let mut info = Info::default();
            for t in 0..max_len {
                if let Some((i, v)) = first_non_finite(&obs) {
                    anyhow::bail!(
                        "numeric failure: env `{}` gave observation[{i}] = {v} ({})",
                        self.env_spec.name,
                        where_(k, t)
                    );
                }
                let out = self.agent.act(&obs, &ctx, true);
                if let Some((i, v)) = first_non_finite(&out.actions) {
                    anyhow::bail!(
                        "numeric failure: agent `{}` gave action[{i}] = {v} ({})",
                        self.spec
                            .agent
                            .get("type")
                            .and_then(|t| t.as_str())
                            .unwrap_or("?"),
                        where_(k, t)
                    );
                }
                let st = env
                    .step(&out.actions)
                    .with_context(|| format!("evaluation step ({})", where_(k, t)))?;
                if !st.reward.is_finite() {
                    anyhow::bail!(
                        "numeric failure: env `{}` gave the reward {} ({})",
                        self.env_spec.name,
                        st.reward,
                        where_(k, t)
                    );
                }
                ret += st.reward as f64;
                info = st.info.clone();
                obs = st.obs;
                if st.terminated || st.truncated {
                    break;
                }
            }
            ret_sum += ret;
            frac_sum += info.fractional_success as f64;
            solved += info.success as usize;
            records.push(EvalEpisode {
                env_steps: 0,
                episode: k,
                goal: task.goal,
                initial_state: task.initial_state,
                success: info.success,
                fractional_success: info.fractional_success,
                episode_return: ret,
            });
        }
        let m = episodes.max(1) as f64;
        let row = EvalRow {
            env_steps: 0,
            mean_episode_reward: ret_sum / m,
            fractional_success: frac_sum / m,
            success_rate: solved as f64 / m,
            wall_seconds: 0.0,
        };
        Ok((row, records))
    }
}
