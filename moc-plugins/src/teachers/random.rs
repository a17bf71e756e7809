//! `random`: tasks drawn uniformly from the task box.

use moc_api::teacher::{load_state, save_state};
use moc_api::{
    BoxSpace, EpisodeOutcome, Result, TaskSpec, TaskTarget, Teacher, TeacherConfig, TeacherInit,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::bounded_space;

/// Config of the `random` teacher.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RandomConfig {
    /// Which part of the task to propose (default: the goal).
    pub target: TaskTarget,
}

#[typetag::serde(name = "random")]
impl TeacherConfig for RandomConfig {
    fn build(&self, init: &TeacherInit) -> Result<Box<dyn Teacher>> {
        let (env, seed) = (&init.env, init.seed);
        let space = bounded_space(self.target.space(env)?, "random")?;
        Ok(Box::new(RandomTeacher {
            target: self.target,
            space,
            rng: ChaCha8Rng::seed_from_u64(seed),
        }))
    }
}

moc_api::register_plugin!(
    Teacher,
    "random",
    RandomConfig,
    "uniform tasks over the task box"
);

/// The teacher built by [`RandomConfig`].
pub struct RandomTeacher {
    target: TaskTarget,
    space: BoxSpace,
    rng: ChaCha8Rng,
}

impl Teacher for RandomTeacher {
    fn propose(&mut self) -> TaskSpec {
        let x = self.space.sample(&mut self.rng);
        self.target.task(x)
    }

    fn observe(&mut self, _task: &TaskSpec, _outcome: &EpisodeOutcome) {}

    fn save(&self) -> Result<serde_json::Value> {
        save_state(&self.rng)
    }

    fn load(&mut self, state: serde_json::Value) -> Result<()> {
        self.rng = load_state(state)?;
        Ok(())
    }
}
