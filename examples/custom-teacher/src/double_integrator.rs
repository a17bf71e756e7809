//! `custom/double-integrator`: a 1-D point mass to bring to rest on a goal.
//!
//! State `x` in `[-1, 1]` (walls at the ends stop the mass) and velocity `v`; the action is a
//! force `a` in `[-1, 1]`: `v <- 0.95 v + 0.2 a` (clamped to `[-1, 1]`), `x <- x + 0.1 v`.
//! Observation `[x, v, goal]`; reward `-|x - goal|`; solved when `|x - goal| < radius` and
//! `|v| < 0.1`. Both the start `x_0` and the goal are settable tasks.

use moc_api::env::SnapshotRole;
use moc_api::{
    BoxSpace, EnvConfig, EnvSpec, Environment, Info, MocError, Result, StateSnapshot, Step,
    TaskSpec,
};
use rand::{Rng, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Config of `custom/double-integrator`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DoubleIntegratorConfig {
    /// Steps before truncation (default 100).
    pub episode_length: usize,
    /// Success radius around the goal (default 0.05).
    pub radius: f32,
}

impl Default for DoubleIntegratorConfig {
    fn default() -> Self {
        Self {
            episode_length: 100,
            radius: 0.05,
        }
    }
}

#[typetag::serde(name = "custom/double-integrator")]
impl EnvConfig for DoubleIntegratorConfig {
    fn build(&self) -> Result<Box<dyn Environment>> {
        Ok(Box::new(DoubleIntegrator::new(self.clone())?))
    }
}

moc_api::register_plugin!(
    Env,
    "custom/double-integrator",
    DoubleIntegratorConfig,
    "example crate: 1-D point mass brought to rest on a goal"
);

/// The env built by [`DoubleIntegratorConfig`].
pub struct DoubleIntegrator {
    config: DoubleIntegratorConfig,
    spec: EnvSpec,
    x: f32,
    v: f32,
    goal: f32,
    t: usize,
}

impl DoubleIntegrator {
    /// An env; errors name the bad field.
    pub fn new(config: DoubleIntegratorConfig) -> Result<Self> {
        if config.episode_length == 0 {
            return Err(MocError::invalid(
                "env `custom/double-integrator`: field `episode_length`: must be positive",
            ));
        }
        if !(config.radius > 0.0 && config.radius < 2.0) {
            return Err(MocError::invalid(format!(
                "env `custom/double-integrator`: field `radius`: {} is not in (0, 2)",
                config.radius
            )));
        }
        let spec = EnvSpec {
            name: "custom/double-integrator".into(),
            observation: BoxSpace::uniform(3, -1.0, 1.0),
            action: BoxSpace::uniform(1, -1.0, 1.0),
            goal: Some(BoxSpace::uniform(1, -1.0, 1.0)),
            initial_state: Some(BoxSpace::uniform(1, -1.0, 1.0)),
            episode_length: config.episode_length,
            task_resample_every: 1,
            layout: None,
        };
        Ok(Self {
            config,
            spec,
            x: 0.0,
            v: 0.0,
            goal: 0.0,
            t: 0,
        })
    }

    fn obs(&self) -> Vec<f32> {
        vec![self.x, self.v, self.goal]
    }
}

impl Environment for DoubleIntegrator {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, seed: u64, task: &TaskSpec) -> Result<Vec<f32>> {
        task.validate(&self.spec)?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let sampled = self.sample_task(&mut rng);
        let pick = |set: &Option<Vec<f32>>, drawn: Option<Vec<f32>>| {
            set.as_ref().or(drawn.as_ref()).map_or(0.0, |v| v[0])
        };
        self.x = pick(&task.initial_state, sampled.initial_state);
        self.goal = pick(&task.goal, sampled.goal);
        self.v = 0.0;
        self.t = 0;
        Ok(self.obs())
    }

    fn step(&mut self, action: &[f32]) -> Result<Step> {
        self.spec.check_action(action)?;
        let a = action[0].clamp(-1.0, 1.0);
        self.v = (0.95 * self.v + 0.2 * a).clamp(-1.0, 1.0);
        self.x += 0.1 * self.v;
        if !(-1.0..=1.0).contains(&self.x) {
            self.x = self.x.clamp(-1.0, 1.0);
            self.v = 0.0;
        }
        self.t += 1;
        let d = (self.x - self.goal).abs();
        let success = d < self.config.radius && self.v.abs() < 0.1;
        Ok(Step {
            obs: self.obs(),
            reward: -d,
            terminated: success,
            truncated: !success && self.t >= self.config.episode_length,
            info: Info {
                fractional_success: 1.0 - d / 2.0,
                success,
                achieved_goal: vec![self.x],
                desired_goal: vec![self.goal],
            },
        })
    }

    fn sample_task(&self, rng: &mut dyn RngCore) -> TaskSpec {
        let mut rng = ChaCha8Rng::seed_from_u64(rng.next_u64());
        TaskSpec {
            initial_state: Some(vec![rng.random_range(-1.0..=1.0)]),
            goal: Some(vec![rng.random_range(-1.0..=1.0)]),
        }
    }

    fn snapshot(&self) -> StateSnapshot {
        StateSnapshot {
            points: vec![
                (SnapshotRole::Agent, [self.x, 0.0, 0.0]),
                (SnapshotRole::Goal, [self.goal, 0.0, 0.0]),
            ],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn passes_the_env_contract_of_the_test_kit() {
        moc_api::testkit::check_env(&DoubleIntegratorConfig::default()).unwrap();
    }

    #[test]
    fn a_pd_controller_brings_the_mass_to_rest_on_the_goal() {
        let mut env = DoubleIntegrator::new(DoubleIntegratorConfig::default()).unwrap();
        let task = TaskSpec {
            initial_state: Some(vec![-0.8]),
            goal: Some(vec![0.6]),
        };
        let mut obs = env.reset(0, &task).unwrap();
        assert_eq!(obs, vec![-0.8, 0.0, 0.6]);
        let mut solved = false;
        for _ in 0..100 {
            let a = (4.0 * (obs[2] - obs[0]) - 3.0 * obs[1]).clamp(-1.0, 1.0);
            let s = env.step(&[a]).unwrap();
            obs = s.obs;
            if s.terminated {
                solved = s.info.success;
                break;
            }
        }
        assert!(solved, "stopped at {obs:?}");
    }
}
