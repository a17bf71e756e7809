//! `initial-state`: the Base-RNN emits an initial state, squashed into the env's
//! initial-state box and applied at reset.

use moc_api::backend::Tensor;
use moc_api::{
    BaseRnnShape, CurriculumModule, CurriculumModuleConfig, EnvSpec, ModuleEffect, Result,
    TaskTarget,
};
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

struct InitialState {
    hidden: usize,
}

impl CurriculumModule for InitialState {
    fn role(&self) -> &str {
        "initial-state"
    }

    fn shape(&self, env: &EnvSpec) -> Result<BaseRnnShape> {
        let space = TaskTarget::InitialState.space(env)?;
        Ok(BaseRnnShape {
            input: env.observation.dim(),
            hidden: self.hidden,
            output: space.dim(),
        })
    }

    fn effect(&self, env: &EnvSpec, y: Tensor<2>) -> Result<ModuleEffect> {
        let space = TaskTarget::InitialState.space(env)?;
        Ok(ModuleEffect::InitialState(super::squash_into(space, y)?))
    }
}

#[typetag::serde(name = "initial-state")]
impl CurriculumModuleConfig for InitialStateConfig {
    fn build(&self) -> Result<Box<dyn CurriculumModule>> {
        Ok(Box::new(InitialState {
            hidden: self.hidden.max(1),
        }))
    }
}

moc_api::register_plugin!(
    CurriculumModule,
    "initial-state",
    InitialStateConfig,
    "MOC initial-state curriculum: tanh-squashed start inside the env's initial-state box"
);
