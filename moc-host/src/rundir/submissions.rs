//! The Slurm record of a sweep's output directory: `DIR/slurm/submissions.json` (every
//! submission: job ids, shards, tasks) and the array tasks' logs. `moc slurm` writes them;
//! `moc slurm status` and the report read them to tell which array task left which run
//! unfinished, and how the task ended.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::Context;
use serde::{Deserialize, Serialize};

use super::plan::RunPlan;

/// One submission, as recorded in `DIR/slurm/submissions.json`.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Submission {
    /// Job id of the array.
    pub array_job: String,
    /// Job id of the report job.
    pub report_job: String,
    /// Number of shards `N` of `--shard i/N`.
    pub shards: usize,
    /// The array's indices (shards) submitted.
    pub tasks: Vec<usize>,
    /// Whether it was a `--resume` submission.
    pub resume: bool,
}

/// `DIR/slurm/`.
pub fn slurm_dir(out: &Path) -> PathBuf {
    out.join("slurm")
}

pub fn submissions_path(out: &Path) -> PathBuf {
    slurm_dir(out).join("submissions.json")
}

/// The submissions recorded in `DIR/slurm/submissions.json`, oldest first (none if absent).
pub fn read_submissions(out: &Path) -> anyhow::Result<Vec<Submission>> {
    let path = submissions_path(out);
    match std::fs::read_to_string(&path) {
        Ok(text) => serde_json::from_str(&text)
            .with_context(|| format!("{}: not a list of submissions", path.display())),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(Vec::new()),
        Err(e) => Err(e).with_context(|| format!("{}: cannot read", path.display())),
    }
}

/// The latest submission that runs sweep run `index`, and its array index there.
pub fn task_of(submissions: &[Submission], index: usize) -> Option<(&Submission, usize)> {
    submissions.iter().rev().find_map(|s| {
        let task = index % s.shards;
        s.tasks.contains(&task).then_some((s, task))
    })
}

/// Where the logs of the jobs go: `DIR/slurm/logs/`.
pub fn log_dir(out: &Path) -> PathBuf {
    out.join("slurm").join("logs")
}

/// Log file of array task `task` of array job `job`.
pub fn task_log(out: &Path, job: &str, task: usize) -> PathBuf {
    log_dir(out).join(format!("array-{job}_{task}.log"))
}

/// Start of the line the array script writes last into its log, before the exit status.
pub const EXIT_MARK: &str = "moc-slurm: exit status ";
/// Written by the array script when Slurm sends SIGTERM (scancel, time limit, preemption).
pub const SIGTERM_MARK: &str = "moc-slurm: SIGTERM";

/// How an array task ended, from its log: the exit status (or SIGTERM, or none: killed or
/// still running) and the last error line (Slurm's `slurmstepd: error: *** ... CANCELLED ...`
/// first, then moc's `moc: error: ...`).
pub fn task_ending(log: &Path) -> String {
    let Ok(text) = std::fs::read_to_string(log) else {
        return format!("no log {} (the task never started)", log.display());
    };
    let last = |pred: &dyn Fn(&str) -> bool| text.lines().rev().find(|l| pred(l)).map(str::trim);
    let how = if let Some(l) = last(&|l| l.starts_with(EXIT_MARK)) {
        match l.trim_start_matches(EXIT_MARK) {
            // moc's own SIGTERM exit: the signal reached moc before the script's trap ran.
            "143" => "terminated by SIGTERM".to_string(),
            code => format!("exit status {code}"),
        }
    } else if last(&|l| l.starts_with(SIGTERM_MARK)).is_some() {
        "terminated by SIGTERM".to_string()
    } else {
        "no exit status (killed, or still running)".to_string()
    };
    let error = last(&|l| l.contains("slurmstepd") && l.contains("error"))
        .or_else(|| last(&|l| l.starts_with("moc: error:")))
        .or_else(|| last(&|l| l.contains("oom-kill") || l.contains("Killed")));
    match error {
        Some(e) => format!("{how}: {e}"),
        None => how,
    }
}

/// An array task that holds runs which are not done.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TaskProblem {
    /// `JOB_TASK`.
    pub task: String,
    /// Its runs that are not done: `(id, state)`.
    pub runs: Vec<(String, String)>,
    /// How the task ended ([`task_ending`]).
    pub ending: String,
    /// Its log.
    pub log: PathBuf,
}

/// The array tasks of `out`'s submissions that hold runs not done (`runs`: plan and state),
/// in task order; empty without submissions.
pub fn task_problems<'a>(
    out: &Path,
    runs: impl IntoIterator<Item = (&'a RunPlan, &'a str)>,
) -> anyhow::Result<Vec<TaskProblem>> {
    let submissions = read_submissions(out)?;
    let mut by_task: BTreeMap<(u64, String, usize), Vec<(String, String)>> = BTreeMap::new();
    for (plan, state) in runs {
        if state == "done" {
            continue;
        }
        if let Some((s, task)) = task_of(&submissions, plan.index) {
            let order = s.array_job.parse().unwrap_or(u64::MAX);
            by_task
                .entry((order, s.array_job.clone(), task))
                .or_default()
                .push((plan.id.clone(), state.to_string()));
        }
    }
    Ok(by_task
        .into_iter()
        .map(|((_, job, task), mut runs)| {
            runs.sort();
            let log = task_log(out, &job, task);
            TaskProblem {
                task: format!("{job}_{task}"),
                runs,
                ending: task_ending(&log),
                log,
            }
        })
        .collect())
}
