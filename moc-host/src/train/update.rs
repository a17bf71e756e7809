//! Step 2 of an iteration: the update. The agent learns from the rollout (the inner loop),
//! then the curriculum's `after_learn` hook (MOC's outer step) runs on the same rollout; their
//! statistics and the trainer's go to the observer.

use anyhow::Context;

use super::{EpisodeRecord, Trainer};

impl Trainer<'_> {
    /// Agent update, curriculum hook, statistics; `finished` are the episodes of the rollout.
    pub(super) fn update(&mut self, finished: Vec<EpisodeRecord>) -> anyhow::Result<()> {
        let env_steps = self.env_steps;
        let mut stats = self.agent.learn(&self.rollout).with_context(|| {
            format!("agent update {} at env step {env_steps}", self.updates + 1)
        })?;
        self.updates += 1;
        let updates = self.updates;
        for (k, v) in &stats {
            if !v.is_finite() && k != "explained_variance" {
                anyhow::bail!(
                    "numeric failure: agent stat `{k}` is {v} (update {updates}, env step {env_steps})"
                );
            }
        }
        let curriculum_stats = self
            .curriculum
            .after_learn(self.agent.as_mut(), &self.rollout)
            .with_context(|| format!("curriculum after update {updates}"))?;
        for (k, v) in curriculum_stats {
            if !v.is_finite() {
                anyhow::bail!(
                    "numeric failure: curriculum stat `{k}` is {v} (update {updates}, env step {env_steps})"
                );
            }
            stats.insert(format!("curriculum/{k}"), v);
        }
        stats.insert(
            "env_steps_per_second".into(),
            (env_steps - self.steps_at_start) as f64
                / self.started.elapsed().as_secs_f64().max(1e-9),
        );
        stats.insert("rejected_tasks".into(), self.rejected_tasks as f64);
        if !finished.is_empty() {
            let k = finished.len() as f64;
            let mean = |f: fn(&EpisodeRecord) -> f64| finished.iter().map(f).sum::<f64>() / k;
            stats.insert("episode_reward".into(), mean(|r| r.episode_return as f64));
            stats.insert(
                "fractional_success".into(),
                mean(|r| r.fractional_success as f64),
            );
            stats.insert("success_rate".into(), mean(|r| r.success as u8 as f64));
        }
        for rec in finished {
            if self.recent.len() == 20 {
                self.recent.pop_front();
            }
            self.recent.push_back(rec);
        }
        self.observer.on_update(env_steps, &stats);
        self.last_stats = stats;
        self.bar.set_position(env_steps.min(self.spec.budget));
        Ok(())
    }
}
