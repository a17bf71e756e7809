//! `moc slurm`: a sweep as a Slurm job array. One array task per shard runs `moc run MANIFEST
//! --out DIR --shard i/N --resume` into the shared output directory (each run writes only its
//! own run directory); a second job, submitted with `--dependency=afterany` on the array,
//! writes the report. `DIR/slurm/` holds the two scripts, the job logs and
//! `submissions.json` (every submission: job ids, shards, tasks), from which `moc slurm status`
//! and the report tell which array task left which run unfinished, and how the task ended.
//!
//! Submitting again with `--resume` submits only the shards that still have unfinished runs;
//! each continues its runs from their checkpoints.

pub mod script;
pub mod status;

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::Context;

pub use crate::rundir::submissions::{
    Submission, read_submissions, slurm_dir, submissions_path, task_of,
};
pub use crate::runner::manifest::{Directive, parse_table};
use crate::runner::{self, Prepared};
pub use script::ScriptInput;

/// What `moc slurm MANIFEST` is asked to do.
#[derive(Clone, Debug)]
pub struct SubmitOptions {
    /// The manifest, as given (errors name it so).
    pub manifest: PathBuf,
    /// The output directory, visible from every node.
    pub out: PathBuf,
    /// Native plugin libraries (`moc --plugin`), passed on to the array tasks.
    pub plugins: Vec<PathBuf>,
    /// Number of shards (array tasks); default one per run.
    pub shards: Option<usize>,
    /// `--partition`.
    pub partition: Option<String>,
    /// `--time` (a Slurm time limit).
    pub time: Option<String>,
    /// `--cpus-per-task`: also the number of parallel runs in a task.
    pub cpus_per_task: Option<usize>,
    /// Submit the shards with unfinished runs of an existing output directory again.
    pub resume: bool,
    /// Write nothing, submit nothing: return the scripts.
    pub dry_run: bool,
}

/// The result of [`submit`].
#[derive(Debug)]
pub enum SubmitOutcome {
    /// `--dry-run`: the scripts that would be written to these paths.
    DryRun {
        /// `(path, text)` of `array.sbatch` and `report.sbatch`.
        scripts: Vec<(PathBuf, String)>,
    },
    /// `--resume` found every run done: nothing submitted.
    AllDone {
        /// Number of runs.
        runs: usize,
    },
    /// Both jobs are queued.
    Submitted {
        /// The recorded submission.
        submission: Submission,
        /// Runs the submitted tasks hold that are not done.
        unfinished: usize,
        /// Runs of the sweep.
        runs: usize,
    },
}

/// Reads and validates the manifest like `moc run` (the same one-line errors).
fn prepare(manifest: &Path) -> anyhow::Result<Prepared> {
    let text = std::fs::read_to_string(manifest)
        .with_context(|| format!("{}: cannot read", manifest.display()))?;
    let base = manifest.parent().map(Path::to_path_buf).unwrap_or_default();
    Ok(runner::prepare(
        &manifest.display().to_string(),
        &text,
        &base,
    )?)
}

/// An absolute path every node can use in a script: `#SBATCH --output` takes no quoting, so
/// whitespace, quotes, `%` and `\` are refused in the output directory.
fn script_path(flag: &str, p: &Path, in_sbatch_line: bool) -> anyhow::Result<PathBuf> {
    let abs = std::path::absolute(p).with_context(|| format!("{flag} {}", p.display()))?;
    let s = abs.to_string_lossy();
    if s.chars().any(char::is_control)
        || (in_sbatch_line && s.chars().any(|c| c.is_whitespace() || "'\"%\\".contains(c)))
    {
        anyhow::bail!(
            "{flag} {}: Slurm's #SBATCH lines cannot hold this path (whitespace, quotes, % or \\); \
             choose another",
            p.display()
        );
    }
    Ok(abs)
}

/// Checks the command-line options (one-line errors naming the flag).
fn check_options(opts: &SubmitOptions, runs: usize) -> anyhow::Result<usize> {
    let shards = opts.shards.unwrap_or(runs);
    if shards == 0 || shards > runs {
        anyhow::bail!(
            "--shards {shards}: the sweep has {runs} run(s); use 1 to {runs} shards (one array task each)"
        );
    }
    if let Some(p) = &opts.partition {
        script::check_partition(p).map_err(|m| anyhow::anyhow!("--partition: {m}"))?;
    }
    if let Some(t) = &opts.time {
        script::check_time(t).map_err(|m| anyhow::anyhow!("--time: {m}"))?;
    }
    if opts.cpus_per_task == Some(0) {
        anyhow::bail!("--cpus-per-task 0: need at least one CPU per task");
    }
    Ok(shards)
}

/// Finds a program on `PATH`.
fn on_path(program: &str) -> Option<PathBuf> {
    let path = std::env::var_os("PATH")?;
    std::env::split_paths(&path)
        .map(|d| d.join(program))
        .find(|p| p.is_file())
}

/// Runs `sbatch --parsable ARGS SCRIPT` and returns the job id.
fn sbatch(args: &[String], script: &Path) -> anyhow::Result<String> {
    let output = Command::new("sbatch")
        .arg("--parsable")
        .args(args)
        .arg(script)
        .output()
        .context("cannot run sbatch")?;
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    if !output.status.success() {
        let why = stderr
            .lines()
            .rev()
            .find(|l| !l.trim().is_empty())
            .unwrap_or("no message");
        anyhow::bail!(
            "sbatch {} failed ({}): {why}",
            script.display(),
            output.status
        );
    }
    // `--parsable` prints `JOBID` or `JOBID;CLUSTER`.
    let id = stdout
        .lines()
        .next()
        .unwrap_or("")
        .split(';')
        .next()
        .unwrap_or("")
        .trim();
    if id.is_empty() || !id.chars().all(|c| c.is_ascii_digit()) {
        anyhow::bail!(
            "sbatch {}: expected a job id on its output, got {:?}",
            script.display(),
            stdout.trim()
        );
    }
    Ok(id.to_string())
}

/// `moc slurm MANIFEST --out DIR ...`: validates the manifest and the options, writes
/// `DIR/slurm/array.sbatch` and `DIR/slurm/report.sbatch`, submits the array and then the
/// report with `--dependency=afterany` on it, and records the submission. Nothing is written or
/// submitted when the manifest, an option or the directory is wrong.
pub fn submit(opts: &SubmitOptions) -> anyhow::Result<SubmitOutcome> {
    let prepared = prepare(&opts.manifest)?;
    let runs = &prepared.expanded.runs;
    let shards = check_options(opts, runs.len())?;
    let out = script_path("--out", &opts.out, true)?;
    let manifest = script_path("manifest", &opts.manifest, false)?;
    let moc = std::env::current_exe().context("cannot find the moc binary's path")?;
    let plugins = opts
        .plugins
        .iter()
        .map(|p| script_path("--plugin", p, false))
        .collect::<anyhow::Result<Vec<_>>>()?;

    // The directory: the same sweep, and without --resume no runs or submissions yet.
    runner::check_out_dir(&prepared, &out)?;
    let submissions = read_submissions(&out)?;
    let (states, tasks) = shards_to_submit(opts, &prepared, &out, &submissions, shards)?;
    if tasks.is_empty() {
        return Ok(SubmitOutcome::AllDone { runs: runs.len() });
    }
    let input = ScriptInput {
        moc,
        plugins,
        manifest,
        out: out.clone(),
        name: prepared.manifest.name.clone(),
        shards,
        tasks: tasks.clone(),
        partition: opts.partition.clone(),
        time: opts.time.clone(),
        cpus_per_task: opts.cpus_per_task,
        directives: prepared.manifest.slurm.clone(),
    };
    let array_path = slurm_dir(&out).join("array.sbatch");
    let report_path = slurm_dir(&out).join("report.sbatch");
    let (array_text, report_text) = (input.array_script(), input.report_script());
    if opts.dry_run {
        return Ok(SubmitOutcome::DryRun {
            scripts: vec![(array_path, array_text), (report_path, report_text)],
        });
    }

    refuse_to_submit_twice(&out, &submissions)?;
    runner::init_out_dir(&prepared, &out)?;
    let logs = script::log_dir(&out);
    std::fs::create_dir_all(&logs).with_context(|| format!("{}: cannot create", logs.display()))?;
    runner::store::write_atomic(&array_path, array_text.as_bytes())?;
    runner::store::write_atomic(&report_path, report_text.as_bytes())?;

    let (array_job, report_job) = submit_both(&array_path, &report_path)?;
    let submission = Submission {
        array_job,
        report_job,
        shards,
        tasks,
        resume: opts.resume,
    };
    let mut all = submissions;
    all.push(submission.clone());
    runner::store::write_atomic(
        &submissions_path(&out),
        serde_json::to_string_pretty(&all)?.as_bytes(),
    )
    .with_context(|| {
        format!(
            "submitted array job {} and report job {}, but could not record them",
            submission.array_job, submission.report_job
        )
    })?;
    let unfinished = runs
        .iter()
        .zip(&states)
        .filter(|(r, s)| {
            s.as_deref() != Some("done") && submission.tasks.contains(&(r.index % shards))
        })
        .count();
    Ok(SubmitOutcome::Submitted {
        submission,
        unfinished,
        runs: runs.len(),
    })
}

/// Each run's state in `out` (`None`: not started) and the shards that hold runs not done.
/// Without `--resume`, a directory with started runs or submissions is refused.
fn shards_to_submit(
    opts: &SubmitOptions,
    prepared: &Prepared,
    out: &Path,
    submissions: &[Submission],
    shards: usize,
) -> anyhow::Result<(Vec<Option<String>>, Vec<usize>)> {
    let runs = &prepared.expanded.runs;
    let states: Vec<Option<String>> = runs
        .iter()
        .map(|r| {
            runner::read_status(&out.join("runs").join(&r.id)).map(|s| s.state.as_str().to_string())
        })
        .collect();
    let done = states
        .iter()
        .filter(|s| s.as_deref() == Some("done"))
        .count();
    let started = states.iter().filter(|s| s.is_some()).count();
    if !opts.resume && (started > 0 || !submissions.is_empty()) {
        anyhow::bail!(
            "{}: already holds sweep `{}` ({done} of {} runs done, {} submission(s)); add --resume \
             to submit the shards with unfinished runs again",
            out.display(),
            prepared.manifest.name,
            runs.len(),
            submissions.len()
        );
    }
    let mut tasks: Vec<usize> = runs
        .iter()
        .zip(&states)
        .filter(|(_, s)| s.as_deref() != Some("done"))
        .map(|(r, _)| r.index % shards)
        .collect();
    tasks.sort_unstable();
    tasks.dedup();
    Ok((states, tasks))
}

/// Refuses to submit without `sbatch`, or while array tasks of an earlier submission into
/// `out` are queued or running (two at once would run the same runs twice).
fn refuse_to_submit_twice(out: &Path, submissions: &[Submission]) -> anyhow::Result<()> {
    if on_path("sbatch").is_none() {
        anyhow::bail!(
            "sbatch not found on PATH: submit from a Slurm login node (`moc slurm --dry-run` \
             prints the scripts without submitting)"
        );
    }
    if let Some(queue) = status::query_queue()? {
        let active: Vec<String> = submissions
            .iter()
            .flat_map(|s| {
                queue
                    .iter()
                    .filter(|e| e.array_job == s.array_job)
                    .map(|e| format!("{} {}", e.label(), e.state))
            })
            .collect();
        if !active.is_empty() {
            anyhow::bail!(
                "{}: array tasks of an earlier submission are still queued or running ({}); wait \
                 for them or scancel them, then submit with --resume",
                out.display(),
                active.join(", ")
            );
        }
    }
    Ok(())
}

/// Submits the array, then the report job after it: `(array job, report job)`. Nothing is
/// left half-submitted: when the report job fails, the array is cancelled.
fn submit_both(array_path: &Path, report_path: &Path) -> anyhow::Result<(String, String)> {
    let array_job = sbatch(&[], array_path)?;
    match sbatch(&[format!("--dependency=afterany:{array_job}")], report_path) {
        Ok(report_job) => Ok((array_job, report_job)),
        Err(e) => {
            let cancelled = Command::new("scancel")
                .arg(&array_job)
                .status()
                .is_ok_and(|s| s.success());
            let what = if cancelled {
                format!("array job {array_job} cancelled")
            } else {
                format!("array job {array_job} could not be cancelled: scancel {array_job}")
            };
            Err(e.context(format!("the report job was not submitted ({what})")))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sub(job: &str, shards: usize, tasks: &[usize]) -> Submission {
        Submission {
            array_job: job.into(),
            report_job: format!("{job}r"),
            shards,
            tasks: tasks.to_vec(),
            resume: false,
        }
    }

    #[test]
    fn a_run_belongs_to_the_latest_submission_of_its_shard() {
        let subs = [sub("10", 2, &[0, 1]), sub("12", 3, &[2])];
        // Run 5: 5 % 3 = 2 is in the resubmission; run 4: 4 % 3 = 1 is not, so 4 % 2 = 0 of 10.
        assert_eq!(
            task_of(&subs, 5).map(|(s, t)| (s.array_job.as_str(), t)),
            Some(("12", 2))
        );
        assert_eq!(
            task_of(&subs, 4).map(|(s, t)| (s.array_job.as_str(), t)),
            Some(("10", 0))
        );
        assert_eq!(task_of(&[], 4), None);
        assert_eq!(task_of(&[sub("9", 2, &[1])], 4), None);
    }
}
