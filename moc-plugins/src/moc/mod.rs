//! The `moc` curriculum: Algorithm 1 of "Learning Multi-Objective Curricula for Robotic Policy
//! Learning" (Kang et al., CoRL 2022), as this project implements it. A plugin like any other:
//! the host never interprets what a module's effect means.
//!
//! Per outer episode t' (one agent update = T_inner env steps per copy):
//! 1. the trainer samples a target task per episode; a copy's first episode of t' brings it
//!    into the Hyper-RNN's input `I = [s_final, target, one-hot(role)]`;
//! 2. the Hyper-RNN emits each module's Base-RNN parameters `theta_b` (`hyper.rs`);
//! 3. each Base-RNN (weights = `theta_b`, none of its own; `moc_api::BaseRnn`) turns the last
//!    final state into its curriculum: initial state, subgoal, memory write, or a potential
//!    `Phi(s)` (`generation.rs`, `memory.rs`);
//! 4. the inner loop trains the agent under these curricula (reset with `s0` and `g`, reward
//!    `r + F` with `F` from `shaping.rs`, context `c = [g, s0, c_abs, ...]`);
//! 5. the outer step minimises the outer objective (default: the paper's Bellman error of
//!    `Q(s, a, c)`) over `theta_h`, recomputing the curricula with autodiff from each
//!    generation's stored inputs, so the gradient reaches `theta_h` through `c` and `F`
//!    (`outer.rs`).
//!
//! Files, each readable top to bottom: `config.rs` (fields and checks), `layout.rs` (modules,
//! their parts, the combination checks, where each output sits in `I` and `c`), `hyper.rs`
//! (the generator), `generation.rs` (one generation), `memory.rs`, `shaping.rs`, `outer.rs`
//! (the outer step), `unrolled.rs` (the outer step through a virtual agent update), `score.rs` (the
//! score-function term of generated starts and goals),
//! `curriculum.rs` (the trainer's calls), `params.rs` (parameters and
//! Adam), `state.rs` (checkpoints and pre-training files), `exact.rs` (exact float storage).
//!
//! Ablations are configs: `modules` picks the modules (memory only, no memory, subgoal only),
//! `hyper_rnn = false` gives independent curricula (each module owns trainable Base-RNN
//! parameters), `random_goal` / `random_initial_state` / `fixed_initial_state` fill a part no
//! module sets, `shaping.form = "paper"` the paper's literal shaping term.

mod config;
mod curriculum;
mod exact;
mod generation;
mod hyper;
mod layout;
pub mod memory;
mod outer;
mod params;
pub mod score;
mod shaping;
mod state;
mod unrolled;

pub use config::{MocConfig, OuterStep};
pub use curriculum::MocCurriculum;
pub use layout::{Part, module_config};
pub use shaping::{PhiMap, ShapingConfig, ShapingForm};

use moc_api::{Curriculum, CurriculumConfig, CurriculumInit, Result};

#[typetag::serde(name = "moc")]
impl CurriculumConfig for MocConfig {
    fn build(&self, init: &CurriculumInit) -> Result<Box<dyn Curriculum>> {
        Ok(Box::new(MocCurriculum::new(self.clone(), init)?))
    }
}

moc_api::register_plugin!(
    Curriculum,
    "moc",
    MocConfig,
    "MOC: Hyper-RNN-generated multi-objective curricula with abstract memory (Kang et al. 2022)"
);
