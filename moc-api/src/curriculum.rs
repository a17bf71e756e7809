//! Curricula: the MOC curriculum modules (whose Base-RNN weights a shared Hyper-RNN
//! generates), whole curricula that drive training (MOC itself, or a teacher), and the outer
//! objectives that train them.

use serde::{Deserialize, Serialize};

use crate::agent::{Agent, Critic, LearnStats, Rollout};
use crate::backend::Tensor;
use crate::env::{EnvSpec, TaskSpec};
use crate::error::{MocError, Result};
use crate::teacher::EpisodeOutcome;

/// Sizes of a module's Base-RNN `h' = tanh(x W_x + h W_h + b)`, `y = h' W_o + b_o`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct BaseRnnShape {
    /// Input size (the observation size for both [`BaseInput`] choices).
    pub input: usize,
    /// Hidden size.
    pub hidden: usize,
    /// Output size.
    pub output: usize,
}

impl BaseRnnShape {
    /// Number of generated parameters: `W_x, W_h, b, W_o, b_o`.
    pub fn param_count(&self) -> usize {
        let (i, h, o) = (self.input, self.hidden, self.output);
        i * h + h * h + h + h * o + o
    }
}

/// A Base-RNN whose weights were generated (by the Hyper-RNN): it has no parameters of its own.
#[derive(Clone, Debug)]
pub struct BaseRnn {
    /// Sizes.
    pub shape: BaseRnnShape,
    w_x: Tensor<2>,
    w_h: Tensor<2>,
    b: Tensor<1>,
    w_o: Tensor<2>,
    b_o: Tensor<1>,
}

impl BaseRnn {
    /// Splits a flat generated parameter vector `theta_b` (length
    /// [`BaseRnnShape::param_count`]) into the Base-RNN's weights; gradients flow back into
    /// `theta_b`.
    pub fn from_flat(theta: Tensor<1>, shape: BaseRnnShape) -> Result<Self> {
        let n = theta.dims()[0];
        if n != shape.param_count() {
            return Err(MocError::invalid(format!(
                "Base-RNN {shape:?} needs {} parameters, got {n}",
                shape.param_count()
            )));
        }
        let (i, h, o) = (shape.input, shape.hidden, shape.output);
        let mut at = 0;
        let mut take = |len: usize| {
            let t = theta.clone().slice(at..at + len);
            at += len;
            t
        };
        let w_x = take(i * h).reshape([i, h]);
        let w_h = take(h * h).reshape([h, h]);
        let b = take(h);
        let w_o = take(h * o).reshape([h, o]);
        let b_o = take(o);
        Ok(Self {
            shape,
            w_x,
            w_h,
            b,
            w_o,
            b_o,
        })
    }

    /// One step on a batch: `x [B, input]`, `h [B, hidden]` -> `(y [B, output], h' [B, hidden])`.
    pub fn step(&self, x: Tensor<2>, h: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        let pre = x.matmul(self.w_x.clone())
            + h.matmul(self.w_h.clone())
            + self.b.clone().unsqueeze_dim(0);
        let h_next = pre.tanh();
        let y = h_next.clone().matmul(self.w_o.clone()) + self.b_o.clone().unsqueeze_dim(0);
        (y, h_next)
    }
}

/// What a module's Base-RNN reads.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum BaseInput {
    /// Once per outer episode: the final observation of the last episode, with the Base-RNN's
    /// hidden state carried from outer episode to outer episode.
    #[default]
    LastFinalObservation,
    /// At every step: the current observation, from a zero hidden state (a generated function
    /// of the state, e.g. a potential `Phi(s)`).
    State,
}

/// How a module's output shapes the episode.
#[derive(Clone, Debug)]
pub enum ModuleEffect {
    /// An initial state inside the env's initial-state box, applied at reset.
    InitialState(Tensor<1>),
    /// A (sub)goal inside the env's goal box, applied at reset and given to the agent.
    Goal(Tensor<1>),
    /// An abstract memory write: erase `e` in `(0, 1)^M` and add `a` in `(-1, 1)^M`.
    MemoryWrite {
        /// Memory rows `K` (the columns `M` are the vectors' length).
        slots: usize,
        /// Erase vector `e`.
        erase: Tensor<1>,
        /// Add vector `a`.
        add: Tensor<1>,
    },
    /// A context vector given to the agent and its critic (for new kinds of curricula).
    Context(Tensor<1>),
    /// Potentials `Phi(s)` of a batch of states; shaping `F = mu Phi(s') - Phi(s)`.
    Potential {
        /// `Phi(s)` per row, `[B]`.
        phi: Tensor<1>,
        /// Discount-like factor `mu` of the shaping term.
        mu: f32,
    },
}

/// A MOC curriculum module: a role, the shape of its Base-RNN, and how the Base-RNN's output
/// becomes its effect on the episode. The host generates the Base-RNN's weights with the shared
/// Hyper-RNN, conditioned on the module's role one-hot; modules have no weights of their own.
pub trait CurriculumModule: Send {
    /// Role name, unique in a run (it names the module's one-hot slot).
    fn role(&self) -> &str;

    /// Base-RNN sizes for `env`; an error when the env lacks what the module needs.
    fn shape(&self, env: &EnvSpec) -> Result<BaseRnnShape>;

    /// What the Base-RNN reads.
    fn input(&self) -> BaseInput {
        BaseInput::LastFinalObservation
    }

    /// Turns the Base-RNN output `y [B, output]` into the module's effect (`B = 1` for
    /// [`BaseInput::LastFinalObservation`]). Must stay differentiable in `y`.
    fn effect(&self, env: &EnvSpec, y: Tensor<2>) -> Result<ModuleEffect>;
}

/// A builder of curriculum modules (kind `curriculum-module`).
#[typetag::serde(tag = "type")]
pub trait CurriculumModuleConfig: Send + Sync + std::fmt::Debug {
    /// Builds the module.
    fn build(&self) -> Result<Box<dyn CurriculumModule>>;
}

/// What a curriculum fixes for one episode of one env copy.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct EpisodePlan {
    /// The task given to `reset`.
    pub task: TaskSpec,
    /// The curriculum context the agent acts on during the episode.
    pub context: Vec<f32>,
    /// Which generation of the curriculum issued this plan (e.g. MOC's outer episode). The
    /// trainer copies it into [`Rollout::tags`] for every transition of the episode, so a
    /// curriculum finds the transitions that ran under its current curricula by an integer
    /// compare. Curricula without generations leave it 0.
    pub tag: u64,
}

/// What a curriculum needs to know about the run it drives.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CurriculumInit {
    /// The environment.
    pub env: EnvSpec,
    /// Number of env copies stepped together.
    pub n_envs: usize,
    /// Discount of the agent (the outer objective's `gamma`).
    pub gamma: f32,
    /// Seed of every random draw of the curriculum.
    pub seed: u64,
    /// The run's id, unique in its sweep (the runner's `TASK__METHOD__sSEED`; empty outside a
    /// run, e.g. in unit tests). Files a curriculum writes carry it ([`CurriculumInit::run_path`]),
    /// so the runs of a sweep never write one file.
    #[serde(default)]
    pub run_id: String,
}

impl CurriculumInit {
    /// The run's own version of a file path a config names: `{run}` in `path` is replaced by
    /// the run id; a path without `{run}` gets `.RUN_ID` before its extension
    /// (`hyper.json` -> `hyper.point-maze__moc__s0.json`). With an empty run id, `path` as is.
    pub fn run_path(&self, path: &str) -> String {
        if self.run_id.is_empty() {
            return path.to_string();
        }
        if path.contains("{run}") {
            return path.replace("{run}", &self.run_id);
        }
        let p = std::path::Path::new(path);
        match (p.file_stem(), p.extension()) {
            (Some(stem), Some(ext)) => p
                .with_file_name(format!(
                    "{}.{}.{}",
                    stem.to_string_lossy(),
                    self.run_id,
                    ext.to_string_lossy()
                ))
                .to_string_lossy()
                .into_owned(),
            _ => format!("{path}.{}", self.run_id),
        }
    }
}

/// A whole curriculum driving a training run: MOC, a teacher, or none.
///
/// The trainer calls, per env copy, [`Curriculum::begin_episode`] before each reset,
/// [`Curriculum::shaping`] at every step, [`Curriculum::end_episode`] after each episode, and
/// [`Curriculum::after_learn`] after every agent update (MOC's outer step lives there).
pub trait Curriculum: Send {
    /// Size of the context vector the agent is conditioned on.
    fn context_dim(&self) -> usize;

    /// Plans the next episode of copy `env_index`. `target` is a task the trainer drew from the
    /// env's own distribution for this episode (Algorithm 1, step 1: the task the agent is
    /// ultimately asked to solve, both parts set where settable); a curriculum passes it on,
    /// conditions on it, or replaces parts of it.
    fn begin_episode(&mut self, env_index: usize, target: &TaskSpec) -> Result<EpisodePlan>;

    /// The shaping term `F(s, s')` added to the env reward for the transition
    /// `obs -> next_obs` of copy `env_index` (0 when the curriculum does not shape).
    /// `terminated` says `next_obs` is terminal (a potential-based `F` then uses
    /// `Phi(s') = 0`). The trainer stores `F` in [`Rollout::shaping`].
    fn shaping(
        &mut self,
        env_index: usize,
        obs: &[f32],
        next_obs: &[f32],
        terminated: bool,
    ) -> Result<f32> {
        let _ = (env_index, obs, next_obs, terminated);
        Ok(0.0)
    }

    /// The context the agent acts on when evaluated on `task` (a task of the env's own
    /// distribution, both parts set where settable). Default: zeros.
    fn evaluation_context(&self, task: &TaskSpec) -> Vec<f32> {
        let _ = task;
        vec![0.0; self.context_dim()]
    }

    /// Learns from a finished episode of copy `env_index`.
    fn end_episode(&mut self, env_index: usize, plan: &EpisodePlan, outcome: &EpisodeOutcome);

    /// The env refused `plan.task` at reset (e.g. a goal inside a wall of the point maze):
    /// no episode ran, and the trainer asks [`Curriculum::begin_episode`] again. `reason` is
    /// the env's error. Default: nothing (a rejection is not an episode outcome).
    fn task_rejected(&mut self, env_index: usize, plan: &EpisodePlan, reason: &MocError) {
        let _ = (env_index, plan, reason);
    }

    /// Called after every agent update with the rollout it learned from (the outer loop).
    fn after_learn(&mut self, agent: &mut dyn Agent, rollout: &Rollout) -> Result<LearnStats> {
        let _ = (agent, rollout);
        Ok(LearnStats::new())
    }

    /// The complete state, for checkpoints.
    fn save(&self) -> Result<serde_json::Value>;

    /// Restores a state written by [`Curriculum::save`].
    fn load(&mut self, state: serde_json::Value) -> Result<()>;
}

/// A builder of curricula (kind `curriculum`).
#[typetag::serde(tag = "type")]
pub trait CurriculumConfig: Send + Sync + std::fmt::Debug {
    /// Builds the curriculum for a run.
    fn build(&self, init: &CurriculumInit) -> Result<Box<dyn Curriculum>>;
}

/// Replay data for the outer objective; every curriculum-dependent tensor is differentiable
/// back to the Hyper-RNN's parameters.
#[derive(Clone, Debug)]
pub struct OuterBatch {
    /// `s`, `[B, obs_dim]`.
    pub obs: Tensor<2>,
    /// `a`, `[B, act_dim]`.
    pub actions: Tensor<2>,
    /// Environment rewards `r`, `[B]`.
    pub rewards: Tensor<1>,
    /// `s'`, `[B, obs_dim]`.
    pub next_obs: Tensor<2>,
    /// `1 - terminated`, `[B]`.
    pub not_done: Tensor<1>,
    /// Curriculum context `c` of each transition, `[B, context_dim]`.
    pub context: Tensor<2>,
    /// Shaping `F(s, s')` (zeros when no module shapes), `[B]`.
    pub shaping: Tensor<1>,
    /// `log pi(a | s, c)` at collection time, `[B]`.
    pub old_log_probs: Tensor<1>,
    /// GAE advantages of the rollout (for PPO-style objectives), `[B]`.
    pub advantages: Tensor<1>,
    /// Returns `advantages + V_old` (for PPO-style objectives), `[B]`.
    pub returns: Tensor<1>,
    /// Discount `gamma`.
    pub gamma: f32,
    /// Seed for the objective's action samples.
    pub seed: u64,
}

/// The outer objective MOC minimises over the Hyper-RNN's parameters (kind `objective`).
pub trait OuterObjective: Send {
    /// The scalar loss (shape `[1]`), differentiable in the batch's curriculum tensors.
    fn loss(&self, batch: &OuterBatch, critic: &dyn Critic) -> Result<Tensor<1>>;
}

/// A builder of outer objectives (kind `objective`).
#[typetag::serde(tag = "type")]
pub trait ObjectiveConfig: Send + Sync + std::fmt::Debug {
    /// Builds the objective.
    fn build(&self) -> Result<Box<dyn OuterObjective>>;
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::space::BoxSpace;

    #[test]
    fn run_path_puts_the_run_id_in_the_file_name() {
        let mut init = CurriculumInit {
            env: EnvSpec {
                name: "e".into(),
                observation: BoxSpace::uniform(1, -1.0, 1.0),
                action: BoxSpace::uniform(1, -1.0, 1.0),
                goal: None,
                initial_state: None,
                episode_length: 1,
                task_resample_every: 1,
                layout: None,
            },
            n_envs: 1,
            gamma: 0.9,
            seed: 0,
            run_id: String::new(),
        };
        assert_eq!(init.run_path("out/hyper.json"), "out/hyper.json");
        init.run_id = "maze__moc__s1".into();
        assert_eq!(
            init.run_path("out/hyper.json"),
            "out/hyper.maze__moc__s1.json"
        );
        assert_eq!(
            init.run_path("out/{run}/h.json"),
            "out/maze__moc__s1/h.json"
        );
        assert_eq!(init.run_path("hyper"), "hyper.maze__moc__s1");
    }
}
