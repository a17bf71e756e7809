//! A run directory's own files: `status.json`, `checkpoint.json` and `provenance.json`
//! (atomic writes through `crate::fsutil`). A file that exists but cannot be read is an error, never taken for a
//! missing one (a run does not silently start over).

use std::path::Path;

use anyhow::Context;
use serde::{Deserialize, Serialize};

use crate::provenance::{RunProvenance, Session};
use crate::runlog::LogPosition;
use crate::train::Checkpoint;

/// File name of a run's status.
pub const STATUS_FILE: &str = "status.json";
/// File name of a run's checkpoint.
pub const CHECKPOINT_FILE: &str = "checkpoint.json";
/// File name of a run's provenance (the binary, machine and launch of each session).
pub const PROVENANCE_FILE: &str = "provenance.json";

/// [`crate::fsutil::write_atomic`], with the path in the error.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    crate::fsutil::write_atomic(path, bytes)
        .with_context(|| format!("{}: cannot write", path.display()))
}

/// Reads `path`, `None` when it does not exist; any other failure is an error.
fn read_if_exists(path: &Path) -> anyhow::Result<Option<Vec<u8>>> {
    match std::fs::read(path) {
        Ok(bytes) => Ok(Some(bytes)),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(e).with_context(|| format!("{}: cannot read", path.display())),
    }
}

/// Where a run is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RunState {
    /// Started, not finished (or killed).
    Running,
    /// Finished its budget.
    Done,
    /// Stopped by an error.
    Failed,
}

impl RunState {
    /// `running`, `done`, `failed`.
    pub fn as_str(&self) -> &'static str {
        match self {
            Self::Running => "running",
            Self::Done => "done",
            Self::Failed => "failed",
        }
    }
}

/// `status.json` of a run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Status {
    /// Where the run is.
    pub state: RunState,
    /// Why it failed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub diagnostic: Option<String>,
}

/// The run's status, `None` if it has none yet.
pub fn read_status(dir: &Path) -> anyhow::Result<Option<Status>> {
    let path = dir.join(STATUS_FILE);
    read_if_exists(&path)?
        .map(|bytes| {
            serde_json::from_slice(&bytes)
                .with_context(|| format!("{}: unreadable status", path.display()))
        })
        .transpose()
}

/// Writes the run's status.
pub fn write_status(dir: &Path, state: RunState, diagnostic: Option<String>) -> anyhow::Result<()> {
    let s = Status { state, diagnostic };
    write_atomic(
        &dir.join(STATUS_FILE),
        serde_json::to_string_pretty(&s)?.as_bytes(),
    )
}

/// What `checkpoint.json` holds: the trainer's checkpoint and where the log files were.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CheckpointFile {
    /// The log files at the checkpoint.
    pub log: LogPosition,
    /// The trainer's checkpoint.
    pub checkpoint: Checkpoint,
}

#[derive(Serialize)]
struct CheckpointFileRef<'a> {
    log: LogPosition,
    checkpoint: &'a Checkpoint,
}

/// The run's last checkpoint, `None` if it has none; a checkpoint that exists but cannot be
/// read is an error (not a restart from zero).
pub fn read_checkpoint(dir: &Path) -> anyhow::Result<Option<CheckpointFile>> {
    let path = dir.join(CHECKPOINT_FILE);
    read_if_exists(&path)?
        .map(|bytes| {
            serde_json::from_slice(&bytes).with_context(|| {
                format!(
                    "{}: unreadable checkpoint (delete the run's directory to start it over)",
                    path.display()
                )
            })
        })
        .transpose()
}

/// Writes the run's checkpoint atomically.
pub fn write_checkpoint(
    dir: &Path,
    log: LogPosition,
    checkpoint: &Checkpoint,
) -> anyhow::Result<()> {
    let file = CheckpointFileRef { log, checkpoint };
    write_atomic(&dir.join(CHECKPOINT_FILE), &serde_json::to_vec(&file)?)
}

/// The run's provenance, `None` if it has none (a run from before provenance was recorded).
pub fn read_provenance(dir: &Path) -> anyhow::Result<Option<RunProvenance>> {
    let path = dir.join(PROVENANCE_FILE);
    read_if_exists(&path)?
        .map(|bytes| {
            serde_json::from_slice(&bytes)
                .with_context(|| format!("{}: unreadable provenance", path.display()))
        })
        .transpose()
}

/// Records that `session` starts work on the run in `dir`: added after the earlier sessions
/// when it continues from a checkpoint (`continues`), else the run's only session (a run that
/// starts over keeps nothing of the earlier ones).
pub fn record_session(dir: &Path, session: Session, continues: bool) -> anyhow::Result<()> {
    let mut provenance = if continues {
        read_provenance(dir)?.unwrap_or_default()
    } else {
        RunProvenance::default()
    };
    provenance.sessions.push(session);
    write_atomic(
        &dir.join(PROVENANCE_FILE),
        serde_json::to_string_pretty(&provenance)?.as_bytes(),
    )
}
