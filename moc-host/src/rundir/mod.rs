//! What a sweep's output directory holds beside the runs' own files (those are
//! [`crate::runlog`]'s and `crate::runner::store`'s): the plan (`sweep.json`, `run.json`) and
//! the Slurm record. The layer below the runner, Slurm and the report, which all read it.

pub mod plan;
pub mod submissions;
