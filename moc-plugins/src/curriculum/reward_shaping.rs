//! `reward-shaping`: the Base-RNN is a generated potential `phi(s) = y(s)` evaluated at every
//! state (from a zero hidden state). The `moc` curriculum turns it into the shaping term added
//! to every reward: by default the potential-based `F = gamma Phi(s') - Phi(s)` with
//! `Phi = w tanh(phi)`, or the paper's literal `F = w sigmoid(mu phi(s') - phi(s))`
//! (`moc.shaping.form`, see `moc/shaping.rs`).

use moc_api::backend::Tensor;
use moc_api::{
    BaseInput, BaseRnnShape, CurriculumModule, CurriculumModuleConfig, EnvSpec, ModuleEffect,
    Result,
};
use serde::{Deserialize, Serialize};

/// Config of the reward-shaping module.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RewardShapingConfig {
    /// Base-RNN hidden size (default 16).
    pub hidden: usize,
    /// `mu` of the paper's form `F = w sigmoid(mu phi(s') - phi(s))` (default 0.99); the
    /// potential-based default form uses the agent's `gamma` instead.
    pub mu: f32,
}

impl Default for RewardShapingConfig {
    fn default() -> Self {
        Self {
            hidden: 16,
            mu: 0.99,
        }
    }
}

struct RewardShaping {
    hidden: usize,
    mu: f32,
}

impl CurriculumModule for RewardShaping {
    fn role(&self) -> &str {
        "reward-shaping"
    }

    fn shape(&self, env: &EnvSpec) -> Result<BaseRnnShape> {
        Ok(BaseRnnShape {
            input: env.observation.dim(),
            hidden: self.hidden,
            output: 1,
        })
    }

    fn input(&self) -> BaseInput {
        BaseInput::State
    }

    fn effect(&self, _env: &EnvSpec, y: Tensor<2>) -> Result<ModuleEffect> {
        let b = y.dims()[0];
        Ok(ModuleEffect::Potential {
            phi: y.slice([0..b, 0..1]).squeeze_dim::<1>(1),
            mu: self.mu,
        })
    }
}

#[typetag::serde(name = "reward-shaping")]
impl CurriculumModuleConfig for RewardShapingConfig {
    fn build(&self) -> Result<Box<dyn CurriculumModule>> {
        if !self.mu.is_finite() {
            return Err(moc_api::MocError::invalid(
                "reward-shaping.mu must be finite",
            ));
        }
        if self.hidden == 0 {
            return Err(moc_api::MocError::invalid(
                "reward-shaping.hidden: must be a positive integer, got 0",
            ));
        }
        Ok(Box::new(RewardShaping {
            hidden: self.hidden,
            mu: self.mu,
        }))
    }
}

moc_api::register_plugin!(
    CurriculumModule,
    "reward-shaping",
    RewardShapingConfig,
    "MOC reward curriculum: generated potential Phi(s), shaping F = gamma Phi(s') - Phi(s) (or the paper's form)"
);
