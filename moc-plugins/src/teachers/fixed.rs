//! `fixed`: always the same task.

use moc_api::{
    EpisodeOutcome, MocError, Result, TaskSpec, TaskTarget, Teacher, TeacherConfig, TeacherInit,
};
use serde::{Deserialize, Serialize};

/// Config of the `fixed` teacher.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FixedConfig {
    /// Which part of the task to set (default: the goal).
    pub target: TaskTarget,
    /// The task vector (default empty: must be given; its length must match the task box).
    pub task: Vec<f32>,
}

#[typetag::serde(name = "fixed")]
impl TeacherConfig for FixedConfig {
    fn build(&self, init: &TeacherInit) -> Result<Box<dyn Teacher>> {
        let env = &init.env;
        let space = self.target.space(env)?;
        space
            .check("task", &self.task)
            .map_err(|e| MocError::invalid(format!("teacher `fixed`: {e}")))?;
        Ok(Box::new(FixedTeacher {
            task: self.target.task(self.task.clone()),
        }))
    }
}

moc_api::register_plugin!(
    Teacher,
    "fixed",
    FixedConfig,
    "one given task, every episode"
);

/// The teacher built by [`FixedConfig`]: stateless.
pub struct FixedTeacher {
    task: TaskSpec,
}

impl Teacher for FixedTeacher {
    fn propose(&mut self) -> TaskSpec {
        self.task.clone()
    }

    fn observe(&mut self, _task: &TaskSpec, _outcome: &EpisodeOutcome) {}

    fn save(&self) -> Result<serde_json::Value> {
        Ok(serde_json::Value::Null)
    }

    fn load(&mut self, _state: serde_json::Value) -> Result<()> {
        Ok(())
    }
}
