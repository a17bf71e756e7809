//! The curricula the trainer makes itself: a teacher as a curriculum, and none.

use moc_api::{Curriculum, EpisodeOutcome, EpisodePlan, MocError, TaskSpec, Teacher};

/// A [`Teacher`] as a [`Curriculum`]: `begin_episode` proposes, `end_episode` observes; no
/// context (`context_dim` 0), no shaping.
pub struct TeacherCurriculum {
    /// The teacher.
    pub teacher: Box<dyn Teacher>,
}

impl Curriculum for TeacherCurriculum {
    fn context_dim(&self) -> usize {
        0
    }

    fn begin_episode(
        &mut self,
        _env_index: usize,
        _target: &TaskSpec,
    ) -> moc_api::Result<EpisodePlan> {
        Ok(EpisodePlan {
            task: self.teacher.try_propose()?,
            ..EpisodePlan::default()
        })
    }

    fn task_rejected(&mut self, _env_index: usize, plan: &EpisodePlan, _reason: &MocError) {
        self.teacher.task_rejected(&plan.task);
    }

    fn end_episode(&mut self, _env_index: usize, plan: &EpisodePlan, outcome: &EpisodeOutcome) {
        self.teacher.observe(&plan.task, outcome);
    }

    fn save(&self) -> moc_api::Result<serde_json::Value> {
        self.teacher.save()
    }

    fn load(&mut self, state: serde_json::Value) -> moc_api::Result<()> {
        self.teacher.load(state)
    }
}

/// No curriculum: every episode runs on its target task (the env's own distribution).
pub struct NoCurriculum;

impl Curriculum for NoCurriculum {
    fn context_dim(&self) -> usize {
        0
    }

    fn begin_episode(
        &mut self,
        _env_index: usize,
        target: &TaskSpec,
    ) -> moc_api::Result<EpisodePlan> {
        Ok(EpisodePlan {
            task: target.clone(),
            ..EpisodePlan::default()
        })
    }

    fn end_episode(&mut self, _: usize, _: &EpisodePlan, _: &EpisodeOutcome) {}

    fn save(&self) -> moc_api::Result<serde_json::Value> {
        Ok(serde_json::Value::Null)
    }

    fn load(&mut self, _state: serde_json::Value) -> moc_api::Result<()> {
        Ok(())
    }
}
