//! `subgoal`: the Base-RNN emits a goal, squashed into the env's goal box, applied at reset
//! and given to the agent's context (a universal value function conditions on it).

use moc_api::{CurriculumModule, CurriculumModuleConfig, Result, TaskTarget};

use super::BoxTargetModule;
use serde::{Deserialize, Serialize};

/// Config of the subgoal module.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SubgoalConfig {
    /// Base-RNN hidden size (default 16).
    pub hidden: usize,
}

impl Default for SubgoalConfig {
    fn default() -> Self {
        Self { hidden: 16 }
    }
}

#[typetag::serde(name = "subgoal")]
impl CurriculumModuleConfig for SubgoalConfig {
    fn build(&self) -> Result<Box<dyn CurriculumModule>> {
        if self.hidden == 0 {
            return Err(moc_api::MocError::invalid(
                "subgoal.hidden: must be a positive integer, got 0",
            ));
        }
        Ok(Box::new(BoxTargetModule {
            role: "subgoal",
            target: TaskTarget::Goal,
            hidden: self.hidden,
        }))
    }
}

moc_api::register_plugin!(
    CurriculumModule,
    "subgoal",
    SubgoalConfig,
    "MOC subgoal curriculum: tanh-squashed goal inside the env's goal box, fed to the agent"
);
