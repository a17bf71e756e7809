//! `subgoal`: the Base-RNN emits a goal, squashed into the env's goal box, applied at reset
//! and given to the agent's context (a universal value function conditions on it).

use moc_api::backend::Tensor;
use moc_api::{
    BaseRnnShape, CurriculumModule, CurriculumModuleConfig, EnvSpec, ModuleEffect, Result,
    TaskTarget,
};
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

struct Subgoal {
    hidden: usize,
}

impl CurriculumModule for Subgoal {
    fn role(&self) -> &str {
        "subgoal"
    }

    fn shape(&self, env: &EnvSpec) -> Result<BaseRnnShape> {
        let space = TaskTarget::Goal.space(env)?;
        Ok(BaseRnnShape {
            input: env.observation.dim(),
            hidden: self.hidden,
            output: space.dim(),
        })
    }

    fn effect(&self, env: &EnvSpec, y: Tensor<2>) -> Result<ModuleEffect> {
        let space = TaskTarget::Goal.space(env)?;
        Ok(ModuleEffect::Goal(super::squash_into(space, y)?))
    }
}

#[typetag::serde(name = "subgoal")]
impl CurriculumModuleConfig for SubgoalConfig {
    fn build(&self) -> Result<Box<dyn CurriculumModule>> {
        Ok(Box::new(Subgoal {
            hidden: self.hidden.max(1),
        }))
    }
}

moc_api::register_plugin!(
    CurriculumModule,
    "subgoal",
    SubgoalConfig,
    "MOC subgoal curriculum: tanh-squashed goal inside the env's goal box, fed to the agent"
);
