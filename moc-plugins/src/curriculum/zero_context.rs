//! `zero-context`: the control for a curriculum's input width. Every episode runs on its
//! target task (as no curriculum) and the agent is conditioned on a context of `width`
//! zeros: the same agent as under a curriculum with contexts of that width, with none of the
//! curriculum's work. `moc bench moc-overhead` uses it to separate what MOC's machinery costs
//! from what the agent's wider input costs.

use moc_api::{
    Curriculum, CurriculumConfig, CurriculumInit, EpisodeOutcome, EpisodePlan, MocError, Result,
    TaskSpec,
};
use serde::{Deserialize, Serialize};

/// Config of the `zero-context` curriculum.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ZeroContextConfig {
    /// Context width (at least 1; default 1).
    pub width: usize,
}

impl Default for ZeroContextConfig {
    fn default() -> Self {
        Self { width: 1 }
    }
}

struct ZeroContext {
    width: usize,
}

#[typetag::serde(name = "zero-context")]
impl CurriculumConfig for ZeroContextConfig {
    fn build(&self, _init: &CurriculumInit) -> Result<Box<dyn Curriculum>> {
        if self.width == 0 {
            return Err(MocError::invalid(
                "zero-context.width: must be a positive integer, got 0 (no context: leave the \
                 curriculum out)",
            ));
        }
        Ok(Box::new(ZeroContext { width: self.width }))
    }
}

impl Curriculum for ZeroContext {
    fn context_dim(&self) -> usize {
        self.width
    }

    fn begin_episode(&mut self, _env_index: usize, target: &TaskSpec) -> Result<EpisodePlan> {
        Ok(EpisodePlan {
            task: target.clone(),
            context: vec![0.0; self.width],
            ..EpisodePlan::default()
        })
    }

    fn end_episode(&mut self, _: usize, _: &EpisodePlan, _: &EpisodeOutcome) {}

    fn save(&self) -> Result<serde_json::Value> {
        Ok(serde_json::Value::Null)
    }

    fn load(&mut self, _state: serde_json::Value) -> Result<()> {
        Ok(())
    }
}

moc_api::register_plugin!(
    Curriculum,
    "zero-context",
    ZeroContextConfig,
    "control for input width: target tasks, and a context of `width` zeros for the agent"
);

#[cfg(test)]
mod tests {
    use super::*;
    use moc_api::testkit::{FakeEnv, FakeEnvConfig};
    use moc_api::{Environment, rand::SeedableRng};

    #[test]
    fn target_tasks_pass_through_with_a_zero_context_of_the_width() {
        let env = FakeEnv::new(FakeEnvConfig::default()).unwrap();
        let init = CurriculumInit {
            env: env.spec().clone(),
            n_envs: 2,
            gamma: 0.99,
            entropy_coef: 0.0,
            seed: 1,
            run_id: String::new(),
        };
        let mut c = ZeroContextConfig { width: 3 }.build(&init).unwrap();
        let target = env.sample_task(&mut moc_api::rand_chacha::ChaCha8Rng::seed_from_u64(4));
        let plan = c.begin_episode(1, &target).unwrap();
        assert_eq!(plan.task, target);
        assert_eq!(plan.context, vec![0.0; 3]);
        assert_eq!(c.context_dim(), 3);
        assert_eq!(c.evaluation_context(&target), vec![0.0; 3]);
        assert_eq!(c.shaping(0, &[0.0; 4], &[1.0; 4], false).unwrap(), 0.0);
        let err = ZeroContextConfig { width: 0 }.build(&init).err().unwrap();
        assert!(err.to_string().contains("zero-context.width"), "{err}");
    }
}
