//! `initial-state`: the Base-RNN emits an initial state, squashed into the env's
//! initial-state box and applied at reset.

use moc_api::{CurriculumModule, CurriculumModuleConfig, Result, TaskTarget};

use super::BoxTargetModule;
use serde::{Deserialize, Serialize};

/// Config of the initial-state module.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct InitialStateConfig {
    /// Base-RNN hidden size (default 16).
    pub hidden: usize,
}

impl Default for InitialStateConfig {
    fn default() -> Self {
        Self { hidden: 16 }
    }
}

#[typetag::serde(name = "initial-state")]
impl CurriculumModuleConfig for InitialStateConfig {
    fn build(&self) -> Result<Box<dyn CurriculumModule>> {
        if self.hidden == 0 {
            return Err(moc_api::MocError::invalid(
                "initial-state.hidden: must be a positive integer, got 0",
            ));
        }
        Ok(Box::new(BoxTargetModule {
            role: "initial-state",
            target: TaskTarget::InitialState,
            hidden: self.hidden,
        }))
    }
}

moc_api::register_plugin!(
    CurriculumModule,
    "initial-state",
    InitialStateConfig,
    "MOC initial-state curriculum: tanh-squashed start inside the env's initial-state box"
);
