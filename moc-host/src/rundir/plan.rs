//! A sweep's plan as its output directory holds it: `sweep.json` (the whole expansion,
//! [`Expanded`]) and each run's `run.json` ([`RunPlan`]). The runner writes them, Slurm and the
//! report read them back; nothing here knows the manifest file.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};
use serde_json::Value;

/// One expanded run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunPlan {
    /// Position in the expansion (shards take `index % n == i`).
    pub index: usize,
    /// Stable id, also the run directory's name.
    pub id: String,
    /// Task label.
    pub task: String,
    /// Method name (with `/pK` for sweep point K).
    pub method: String,
    /// Position of the (expanded) method, for report ordering.
    pub method_index: usize,
    /// Sweep point values (`"table.field"` -> value), empty without a sweep.
    pub point: BTreeMap<String, Value>,
    /// Seed.
    pub seed: u64,
    /// Env config.
    pub env: Value,
    /// Agent config.
    pub agent: Value,
    /// Curriculum config.
    pub curriculum: Option<Value>,
    /// Teacher config.
    pub teacher: Option<Value>,
    /// Env steps.
    pub budget: u64,
    /// Env copies.
    pub n_envs: usize,
    /// Threads stepping the env copies (left out of `sweep.json` when 1, so sweeps written
    /// before the field existed resume unchanged).
    #[serde(default = "one_thread", skip_serializing_if = "is_one_thread")]
    pub env_threads: usize,
    /// Evaluation period.
    pub eval_every: u64,
    /// Episodes per evaluation.
    pub eval_episodes: usize,
    /// Checkpoint period.
    pub checkpoint_every: u64,
}

impl RunPlan {
    /// What the trainer needs to run this plan.
    pub fn run_spec(&self) -> crate::train::RunSpec {
        crate::train::RunSpec {
            env: self.env.clone(),
            agent: self.agent.clone(),
            curriculum: self.curriculum.clone(),
            teacher: self.teacher.clone(),
            budget: self.budget,
            seed: self.seed,
            n_envs: self.n_envs,
            env_threads: self.env_threads,
            eval_every: self.eval_every,
            eval_episodes: self.eval_episodes,
            checkpoint_every: self.checkpoint_every,
            run_id: self.id.clone(),
        }
    }
}

pub(crate) fn one_thread() -> usize {
    1
}

pub(crate) fn is_one_thread(n: &usize) -> bool {
    *n == 1
}

/// The whole expansion, written to `DIR/sweep.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Expanded {
    /// Sweep name.
    pub name: String,
    /// Reference method (expanded name).
    pub reference: Option<String>,
    /// Method names in report order.
    pub methods: Vec<String>,
    /// Task labels in report order.
    pub tasks: Vec<String>,
    /// Env steps per run.
    pub budget: u64,
    /// Every run of the sweep (all shards).
    pub runs: Vec<RunPlan>,
}

/// Replaces every character outside `[A-Za-z0-9._-]` with `-`.
pub fn sanitize(s: &str) -> String {
    s.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || "._-".contains(c) {
                c
            } else {
                '-'
            }
        })
        .collect()
}
