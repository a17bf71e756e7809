//! `abstract-memory`: the generated network emits the erase vector `e = sigmoid(.)` and the
//! add vector `a = tanh(.)` of a `K x M` memory the `moc` curriculum keeps (from a seeded
//! non-zero draw, see `moc/memory.rs`); the agent reads
//! `c_abs = alpha^T M` (write-only for the curriculum, read-only for the agent).

use moc_api::backend::Tensor;
use moc_api::burn::tensor::activation::sigmoid;
use moc_api::{
    BaseRnnShape, CurriculumModule, CurriculumModuleConfig, EnvSpec, MocError, ModuleEffect, Result,
};
use serde::{Deserialize, Serialize};

/// Config of the abstract-memory module.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AbstractMemoryConfig {
    /// Memory rows `K` (default 8).
    pub slots: usize,
    /// Memory columns `M`, the size of `c_abs` (default 4).
    pub width: usize,
    /// Base-RNN hidden size (default 16).
    pub hidden: usize,
}

impl Default for AbstractMemoryConfig {
    fn default() -> Self {
        Self {
            slots: 8,
            width: 4,
            hidden: 16,
        }
    }
}

/// The module; `slots()` tells the host the memory's row count.
pub struct AbstractMemory {
    config: AbstractMemoryConfig,
}

impl AbstractMemory {
    /// Memory rows `K`.
    pub fn slots(&self) -> usize {
        self.config.slots
    }
}

impl CurriculumModule for AbstractMemory {
    fn role(&self) -> &str {
        "abstract-memory"
    }

    fn shape(&self, env: &EnvSpec) -> Result<BaseRnnShape> {
        Ok(BaseRnnShape {
            input: env.observation.dim(),
            hidden: self.config.hidden,
            output: 2 * self.config.width,
        })
    }

    fn effect(&self, _env: &EnvSpec, y: Tensor<2>) -> Result<ModuleEffect> {
        let m = self.config.width;
        let row = y.slice(0..1).squeeze_dim::<1>(0);
        Ok(ModuleEffect::MemoryWrite {
            slots: self.config.slots,
            erase: sigmoid(row.clone().slice(0..m)),
            add: row.slice(m..2 * m).tanh(),
        })
    }
}

#[typetag::serde(name = "abstract-memory")]
impl CurriculumModuleConfig for AbstractMemoryConfig {
    fn build(&self) -> Result<Box<dyn CurriculumModule>> {
        if self.slots == 0 || self.width == 0 || self.hidden == 0 {
            return Err(MocError::invalid(
                "abstract-memory: slots, width and hidden must be positive",
            ));
        }
        Ok(Box::new(AbstractMemory {
            config: self.clone(),
        }))
    }
}

moc_api::register_plugin!(
    CurriculumModule,
    "abstract-memory",
    AbstractMemoryConfig,
    "MOC abstract memory: K x M matrix written with erase/add vectors, read by the agent"
);
