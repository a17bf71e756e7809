//! Where a Slurm sweep stands: each run's state from its run directory, the array task that
//! holds it (the latest submission of its shard), that task's place in `squeue` and, for a
//! task that ended, how it ended (its log). Used by `moc slurm status` and by the report's
//! list of array tasks that left runs unfinished.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::Context;

use super::script;
use crate::rundir::plan::Expanded;
use crate::rundir::submissions::{Submission, read_submissions, task_of};
pub use crate::rundir::submissions::{TaskProblem, task_ending, task_problems};

/// One line of `squeue`: a job, or one task of an array job.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct QueueEntry {
    /// The array job id (the job id for a job that is not an array).
    pub array_job: String,
    /// The array index, for an array task.
    pub task: Option<usize>,
    /// `PENDING`, `RUNNING`, `COMPLETING`, ...
    pub state: String,
    /// Why it is pending (`Dependency`, `Resources`, `None` ...).
    pub reason: String,
}

impl QueueEntry {
    /// `JOB_TASK` or `JOB`, as Slurm writes it.
    pub fn label(&self) -> String {
        match self.task {
            Some(t) => format!("{}_{t}", self.array_job),
            None => self.array_job.clone(),
        }
    }
}

/// The `squeue` format [`parse_queue`] reads: array job id, array index, state, reason.
pub const SQUEUE_FORMAT: &str = "%F|%K|%T|%r";

/// Parses `squeue --noheader --array --format=SQUEUE_FORMAT` output (one line per array task).
pub fn parse_queue(text: &str) -> Vec<QueueEntry> {
    text.lines()
        .filter_map(|line| {
            let mut f = line.trim().split('|');
            let (job, task, state, reason) = (f.next()?, f.next()?, f.next()?, f.next()?);
            if job.is_empty() {
                return None;
            }
            Some(QueueEntry {
                array_job: job.to_string(),
                task: task.parse().ok(),
                state: state.to_string(),
                reason: reason.to_string(),
            })
        })
        .collect()
}

/// The caller's jobs in `squeue`; `None` when `squeue` is not installed.
pub fn query_queue() -> anyhow::Result<Option<Vec<QueueEntry>>> {
    let output = match Command::new("squeue")
        .args(["--me", "--noheader", "--array"])
        .arg(format!("--format={SQUEUE_FORMAT}"))
        .output()
    {
        Ok(o) => o,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(e).context("cannot run squeue"),
    };
    if !output.status.success() {
        let stderr = String::from_utf8_lossy(&output.stderr);
        let why = stderr
            .lines()
            .rev()
            .find(|l| !l.trim().is_empty())
            .unwrap_or("");
        anyhow::bail!("squeue failed ({}): {why}", output.status);
    }
    Ok(Some(parse_queue(&String::from_utf8_lossy(&output.stdout))))
}

/// Where one run stands.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Phase {
    /// Finished.
    Done,
    /// Its task is running it (or, without `squeue`, its status file says running).
    Running,
    /// Its task is queued, or running and has not reached it yet.
    Waiting,
    /// Failed, with the diagnostic.
    Failed(String),
    /// Its task ended while the run was running: killed, cancelled or out of time.
    Interrupted,
    /// Never started, and no task is queued for it.
    NotStarted,
}

impl Phase {
    /// The word `moc slurm status` prints.
    pub fn word(&self) -> &'static str {
        match self {
            Phase::Done => "done",
            Phase::Running => "running",
            Phase::Waiting => "waiting",
            Phase::Failed(_) => "failed",
            Phase::Interrupted => "interrupted",
            Phase::NotStarted => "not started",
        }
    }
}

/// One run in [`SweepStatus`].
#[derive(Clone, Debug)]
pub struct RunStatus {
    /// Run id.
    pub id: String,
    /// Where it stands.
    pub phase: Phase,
    /// Its array task (`JOB_TASK`), if a submission holds it.
    pub task: Option<String>,
    /// How its task ended, for an interrupted or unstarted run whose task is gone.
    pub ending: Option<String>,
}

/// What `moc slurm status DIR` prints.
#[derive(Clone, Debug)]
pub struct SweepStatus {
    /// The directory.
    pub out: PathBuf,
    /// Sweep name.
    pub name: String,
    /// Every run, in sweep order.
    pub runs: Vec<RunStatus>,
    /// The submissions.
    pub submissions: Vec<Submission>,
    /// The queue (`None` without `squeue`), or why it could not be read.
    pub queue: Result<Option<Vec<QueueEntry>>, String>,
}

/// Reads where the sweep in `out` stands (run directories, submissions, `squeue`).
pub fn sweep_status(out: &Path) -> anyhow::Result<SweepStatus> {
    let sweep_path = out.join("sweep.json");
    let sweep: Expanded =
        serde_json::from_str(&std::fs::read_to_string(&sweep_path).with_context(|| {
            format!("{}: not a sweep directory (no sweep.json)", out.display())
        })?)
        .with_context(|| format!("{}: bad sweep.json", sweep_path.display()))?;
    let submissions = read_submissions(out)?;
    let queue = query_queue().map_err(|e| format!("{e:#}"));
    let runs = sweep
        .runs
        .iter()
        .map(|plan| {
            let status = crate::runner::read_status(&out.join("runs").join(&plan.id));
            let task = task_of(&submissions, plan.index);
            let entry = match (&queue, task) {
                (Ok(Some(q)), Some((s, t))) => q
                    .iter()
                    .find(|e| e.array_job == s.array_job && e.task == Some(t)),
                _ => None,
            };
            let queue_known = matches!(queue, Ok(Some(_)));
            let state = status.as_ref().map(|s| s.state.as_str());
            let phase = match (state, entry) {
                (Some("done"), _) => Phase::Done,
                (Some("running"), Some(e)) if e.state == "RUNNING" => Phase::Running,
                (_, Some(_)) => Phase::Waiting,
                (Some("failed"), None) => Phase::Failed(
                    status
                        .as_ref()
                        .and_then(|s| s.diagnostic.clone())
                        .unwrap_or_default(),
                ),
                (Some("running"), None) if !queue_known => Phase::Running,
                (Some(_), None) if task.is_some() && queue_known => Phase::Interrupted,
                (Some(_), None) => Phase::Running,
                (None, None) => Phase::NotStarted,
            };
            let ending = match (&phase, task) {
                (Phase::Interrupted | Phase::NotStarted, Some((s, t))) if queue_known => {
                    Some(task_ending(&script::task_log(out, &s.array_job, t)))
                }
                _ => None,
            };
            RunStatus {
                id: plan.id.clone(),
                phase,
                task: task.map(|(s, t)| format!("{}_{t}", s.array_job)),
                ending,
            }
        })
        .collect();
    Ok(SweepStatus {
        out: out.to_path_buf(),
        name: sweep.name,
        runs,
        submissions,
        queue,
    })
}

impl SweepStatus {
    /// Number of runs in `phase` (by its word).
    pub fn count(&self, word: &str) -> usize {
        self.runs.iter().filter(|r| r.phase.word() == word).count()
    }
}

impl std::fmt::Display for SweepStatus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "sweep `{}` in {}: {} runs",
            self.name,
            self.out.display(),
            self.runs.len()
        );
        let words = [
            "done",
            "running",
            "waiting",
            "failed",
            "interrupted",
            "not started",
        ];
        let counts: Vec<String> = words
            .iter()
            .map(|w| format!("{} {w}", self.count(w)))
            .collect();
        let _ = writeln!(s, "  {}", counts.join(", "));
        for r in self.runs.iter().filter(|r| r.phase != Phase::Done) {
            let task = r
                .task
                .as_ref()
                .map(|t| format!(" (array task {t})"))
                .unwrap_or_default();
            let detail = match (&r.phase, &r.ending) {
                (Phase::Failed(d), _) => format!(": {d}"),
                (_, Some(e)) => format!(": task ended, {e}"),
                _ => String::new(),
            };
            let _ = writeln!(s, "  {:<12} {}{task}{detail}", r.phase.word(), r.id);
        }
        match &self.queue {
            Ok(Some(queue)) => {
                for sub in &self.submissions {
                    let mine: Vec<&QueueEntry> = queue
                        .iter()
                        .filter(|e| e.array_job == sub.array_job || e.array_job == sub.report_job)
                        .collect();
                    let described: Vec<String> = mine
                        .iter()
                        .map(|e| format!("{} {} ({})", e.label(), e.state, e.reason))
                        .collect();
                    let _ = writeln!(
                        s,
                        "  array job {} (shard(s) {} of {}), report job {}: {}",
                        sub.array_job,
                        script::array_spec(&sub.tasks),
                        sub.shards,
                        sub.report_job,
                        if described.is_empty() {
                            "not in the queue (ended)".to_string()
                        } else {
                            described.join(", ")
                        }
                    );
                }
            }
            Ok(None) => {
                let _ = writeln!(
                    s,
                    "  (squeue not found: running/failed come from the run directories only)"
                );
            }
            Err(e) => {
                let _ = writeln!(
                    s,
                    "  ({e}: running/failed come from the run directories only)"
                );
            }
        }
        if self.submissions.is_empty() {
            let _ = writeln!(
                s,
                "  (no Slurm submission recorded in DIR/slurm/submissions.json)"
            );
        }
        f.write_str(s.trim_end())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn squeue_lines_become_entries() {
        let q =
            parse_queue("12|0|RUNNING|None\n12|3|PENDING|Resources\n13|N/A|PENDING|Dependency\n\n");
        assert_eq!(q.len(), 3);
        assert_eq!(q[0].label(), "12_0");
        assert_eq!(q[1].task, Some(3));
        assert_eq!(q[1].reason, "Resources");
        assert_eq!(q[2].task, None);
        assert_eq!(q[2].label(), "13");
    }

    #[test]
    fn a_task_log_tells_how_the_task_ended() {
        let tmp = tempfile::tempdir().unwrap();
        let log = |name: &str, text: &str| {
            let p = tmp.path().join(name);
            std::fs::write(&p, text).unwrap();
            task_ending(&p)
        };
        assert_eq!(
            log(
                "a",
                "moc: 2 run(s) done\nslurmstepd-n1: error: *** JOB 7 ON n1 CANCELLED AT 2026-01-01T00:00:00 ***\n\
                 moc-slurm: SIGTERM (scancel, time limit or preemption)\n"
            ),
            "terminated by SIGTERM: slurmstepd-n1: error: *** JOB 7 ON n1 CANCELLED AT 2026-01-01T00:00:00 ***"
        );
        assert_eq!(
            log(
                "b",
                "moc: error: m.toml: budget: must be positive\nmoc-slurm: exit status 2\n"
            ),
            "exit status 2: moc: error: m.toml: budget: must be positive"
        );
        // The step's SIGTERM can reach moc (which exits 143) before the script's trap runs.
        assert_eq!(
            log(
                "d",
                "slurmstepd-n1: error: *** JOB 8 ON n1 CANCELLED AT 2026-01-01T00:00:00 ***\n\
                 moc-slurm: exit status 143\n"
            ),
            "terminated by SIGTERM: slurmstepd-n1: error: *** JOB 8 ON n1 CANCELLED AT 2026-01-01T00:00:00 ***"
        );
        assert_eq!(
            log("c", "moc: 1 run(s) done\n"),
            "no exit status (killed, or still running)"
        );
        assert!(task_ending(&tmp.path().join("missing")).contains("never started"));
    }
}
