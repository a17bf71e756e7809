//! `moc run`: expands a manifest into runs, runs them in parallel with progress bars, writes
//! per-run metrics, checkpoints (atomically), state snapshots and status, resumes unfinished
//! runs, then writes the report.
//!
//! Layout of an output directory:
//! ```text
//! DIR/manifest.toml          the validated manifest (canonical form)
//! DIR/sweep.json             every run of the sweep (all shards), with its full configs
//! DIR/runs/ID/run.json       the run's plan
//! DIR/runs/ID/env.json       the env's spec (layout for pictures)
//! DIR/runs/ID/metrics.csv    one row per evaluation
//! DIR/runs/ID/visits.jsonl   sampled end-of-episode snapshots and planned goals
//! DIR/runs/ID/checkpoint.json  last checkpoint (atomic)
//! DIR/runs/ID/status.json    running / done / failed (+ diagnostic)
//! DIR/report.md, DIR/plots/  the report
//! ```

pub mod manifest;
pub mod store;

use std::collections::BTreeMap;
use std::io::Write;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};

use anyhow::Context;
use indicatif::{MultiProgress, ProgressBar, ProgressStyle};
use moc_api::{EnvSpec, EpisodeOutcome, EpisodePlan, StateSnapshot};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use self::manifest::{Expanded, Manifest, ManifestError, RunPlan};
use self::store::write_atomic;
use crate::train as trainer;

/// The built-in quickstart manifest (`moc run` with no manifest).
pub const QUICKSTART: &str = include_str!("../quickstart.toml");

/// The name the quickstart has in error messages.
pub const QUICKSTART_FILE: &str = "<built-in quickstart>";

/// Header of `metrics.csv`.
pub const METRICS_HEADER: &str =
    "env_steps,mean_episode_reward,fractional_success,success_rate,wall_seconds";

/// At most this many lines in a run's `visits.jsonl`.
pub const MAX_VISIT_LINES: u64 = 10_000;

/// `status.json` of a run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Status {
    /// `running`, `done` or `failed`.
    pub state: String,
    /// Why it failed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub diagnostic: Option<String>,
}

/// What `checkpoint.json` holds: the trainer's checkpoint and how far the run's files were.
#[derive(Deserialize)]
struct CheckpointFile {
    metrics_rows: u64,
    visit_lines: u64,
    episodes: u64,
    steps_seen: u64,
    checkpoint: trainer::Checkpoint,
}

/// Parses `--shard i/n`.
pub fn parse_shard(s: &str) -> anyhow::Result<(usize, usize)> {
    let bad = || anyhow::anyhow!("--shard {s}: expected i/n with 0 <= i < n (e.g. 0/4)");
    let (i, n) = s.split_once('/').ok_or_else(bad)?;
    let (i, n): (usize, usize) = (
        i.trim().parse().map_err(|_| bad())?,
        n.trim().parse().map_err(|_| bad())?,
    );
    if n == 0 || i >= n {
        return Err(bad());
    }
    Ok((i, n))
}

/// A manifest validated and expanded, with each task's env spec.
pub struct Prepared {
    /// The manifest.
    pub manifest: Manifest,
    /// Its expansion.
    pub expanded: Expanded,
    /// Env spec per task label.
    pub specs: BTreeMap<String, EnvSpec>,
}

/// Validates a manifest completely (including building each task's env once).
pub fn prepare(file: &str, text: &str, base: &Path) -> Result<Prepared, ManifestError> {
    let manifest = manifest::parse(file, text, base)?;
    let mut specs = BTreeMap::new();
    for (i, task) in manifest.tasks.iter().enumerate() {
        let spec = catch_unwind(AssertUnwindSafe(|| manifest::env_spec(&task.env)))
            .map_err(|p| anyhow::anyhow!("building the env panicked: {}", panic_message(&p)))
            .and_then(|r| r)
            .map_err(|e| ManifestError {
                file: file.to_string(),
                path: format!("tasks[{i}]"),
                message: format!("{e:#}"),
            })?;
        specs.insert(task.label.clone(), spec);
    }
    let expanded = manifest.expand();
    Ok(Prepared {
        manifest,
        expanded,
        specs,
    })
}

/// `moc run`.
pub fn cli_run(args: &crate::cli::RunArgs) -> anyhow::Result<()> {
    let request = RunRequest {
        manifest: args.manifest.clone(),
        out: args.out.clone(),
        jobs: args.jobs,
        shard: args.shard.as_deref().map(parse_shard).transpose()?,
        no_report: args.no_report,
    };
    let RunResult {
        report, summary, ..
    } = run_manifest(&request)?;
    let report = match report {
        Some(path) => path.display().to_string(),
        None => "not written (--no-report)".to_string(),
    };
    eprintln!(
        "moc: {} run(s) done, {} skipped (finished before), {} failed; report: {report}",
        summary.done,
        summary.skipped,
        summary.failed.len(),
    );
    if !summary.failed.is_empty() {
        eprintln!(
            "moc: warning: {} run(s) failed (see report.md):",
            summary.failed.len()
        );
        for (id, why) in &summary.failed {
            eprintln!("moc: warning:   {id}: {why}");
        }
    }
    Ok(())
}

/// What `moc run` is asked to do, in the library's own types (the CLI and the Python
/// bindings both go through [`run_manifest`]).
#[derive(Clone, Debug, Default)]
pub struct RunRequest {
    /// Manifest file (TOML); `None`: the built-in quickstart.
    pub manifest: Option<PathBuf>,
    /// Output directory; `None`: `moc-runs/<manifest name>`.
    pub out: Option<PathBuf>,
    /// Parallel runs; `None`: one per core.
    pub jobs: Option<usize>,
    /// Only shard `i` of `n`.
    pub shard: Option<(usize, usize)>,
    /// Do not write the report (a Slurm array task reports once after the array).
    pub no_report: bool,
}

/// What [`run_manifest`] did.
#[derive(Debug)]
pub struct RunResult {
    /// The output directory.
    pub out: PathBuf,
    /// The report written there (`None` with `no_report`).
    pub report: Option<PathBuf>,
    /// Runs done, skipped and failed.
    pub summary: SweepSummary,
}

/// `moc run` as a library call: validates the manifest, runs (this shard of) the sweep into
/// the output directory, resuming whatever is unfinished there, and writes the report (unless
/// `no_report`).
pub fn run_manifest(request: &RunRequest) -> anyhow::Result<RunResult> {
    let (file, text, base) = match &request.manifest {
        Some(p) => {
            let text = std::fs::read_to_string(p)
                .with_context(|| format!("{}: cannot read", p.display()))?;
            (
                p.display().to_string(),
                text,
                p.parent().map(Path::to_path_buf).unwrap_or_default(),
            )
        }
        None => (
            QUICKSTART_FILE.to_string(),
            QUICKSTART.to_string(),
            PathBuf::from("."),
        ),
    };
    if let Some((i, n)) = request.shard
        && (n == 0 || i >= n)
    {
        anyhow::bail!("shard {i}/{n}: expected i/n with 0 <= i < n (e.g. 0/4)");
    }
    if request.jobs == Some(0) {
        anyhow::bail!("--jobs 0: need at least one parallel run");
    }
    let prepared = prepare(&file, &text, &base)?;
    let out = request.out.clone().unwrap_or_else(|| {
        PathBuf::from("moc-runs").join(manifest::sanitize(&prepared.manifest.name))
    });
    let jobs = request.jobs.unwrap_or_else(|| {
        std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1)
    });
    let summary = run_sweep(&prepared, &out, jobs, request.shard)?;
    let report = if request.no_report {
        None
    } else {
        crate::report::write_report(&out, &[])?;
        Some(out.join("report.md"))
    };
    Ok(RunResult {
        report,
        out,
        summary,
    })
}

/// What a sweep did.
#[derive(Debug, Default)]
pub struct SweepSummary {
    /// Runs that finished now.
    pub done: usize,
    /// Runs already finished before.
    pub skipped: usize,
    /// Failed runs: id and diagnostic.
    pub failed: Vec<(String, String)>,
}

enum Outcome {
    Done,
    Skipped,
    Failed(String),
}

/// Runs (this shard of) a prepared sweep into `out`, resuming whatever is unfinished there.
pub fn run_sweep(
    p: &Prepared,
    out: &Path,
    jobs: usize,
    shard: Option<(usize, usize)>,
) -> anyhow::Result<SweepSummary> {
    init_out_dir(p, out)?;
    let selected: Vec<&RunPlan> = p
        .expanded
        .runs
        .iter()
        .filter(|r| shard.is_none_or(|(i, n)| r.index % n == i))
        .collect();
    let multi = MultiProgress::new();
    let overall = multi.add(ProgressBar::new(selected.len() as u64));
    overall.set_style(
        ProgressStyle::with_template("{prefix:>12} [{bar:30}] {pos}/{len} runs {elapsed}")
            .expect("template")
            .progress_chars("=> "),
    );
    overall.set_prefix("sweep");
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(jobs)
        .build()
        .context("cannot start the run pool")?;
    let outcomes: Vec<(String, Outcome)> = pool.install(|| {
        selected
            .par_iter()
            .map(|plan| {
                let spec = &p.specs[&plan.task];
                let outcome = run_one(plan, spec, &out.join("runs").join(&plan.id), &multi);
                overall.inc(1);
                (plan.id.clone(), outcome)
            })
            .collect()
    });
    overall.finish_and_clear();
    let mut summary = SweepSummary::default();
    for (id, o) in outcomes {
        match o {
            Outcome::Done => summary.done += 1,
            Outcome::Skipped => summary.skipped += 1,
            Outcome::Failed(why) => summary.failed.push((id, why)),
        }
    }
    Ok(summary)
}

/// Refuses an output directory that holds a different sweep (writes nothing).
pub fn check_out_dir(p: &Prepared, out: &Path) -> anyhow::Result<()> {
    let sweep_json = serde_json::to_string_pretty(&p.expanded)?;
    let sweep_path = out.join("sweep.json");
    if sweep_path.exists() {
        let old = std::fs::read_to_string(&sweep_path)
            .with_context(|| format!("{}: cannot read", sweep_path.display()))?;
        if old != sweep_json {
            anyhow::bail!(
                "{}: holds a different sweep than this manifest; pick another --out (or delete it)",
                out.display()
            );
        }
    }
    Ok(())
}

/// Makes `out` the output directory of this sweep: refuses a directory holding a different
/// sweep, creates `out/runs/` and writes `manifest.toml` and `sweep.json`.
pub fn init_out_dir(p: &Prepared, out: &Path) -> anyhow::Result<()> {
    check_out_dir(p, out)?;
    std::fs::create_dir_all(out.join("runs"))
        .with_context(|| format!("{}: cannot create", out.display()))?;
    write_atomic(&out.join("manifest.toml"), p.manifest.to_toml().as_bytes())?;
    let sweep_json = serde_json::to_string_pretty(&p.expanded)?;
    write_atomic(&out.join("sweep.json"), sweep_json.as_bytes())
}

/// The text of a panic payload.
pub fn panic_message(p: &Box<dyn std::any::Any + Send>) -> String {
    if let Some(s) = p.downcast_ref::<&str>() {
        s.to_string()
    } else if let Some(s) = p.downcast_ref::<String>() {
        s.clone()
    } else {
        "panic with a non-string payload".into()
    }
}

/// The `status.json` of run directory `dir`, if it has a readable one.
pub fn read_status(dir: &Path) -> Option<Status> {
    let text = std::fs::read_to_string(dir.join("status.json")).ok()?;
    serde_json::from_str(&text).ok()
}

fn write_status(dir: &Path, state: &str, diagnostic: Option<String>) -> anyhow::Result<()> {
    let s = Status {
        state: state.into(),
        diagnostic,
    };
    write_atomic(
        &dir.join("status.json"),
        serde_json::to_string_pretty(&s)?.as_bytes(),
    )
}

fn run_one(plan: &RunPlan, spec: &EnvSpec, dir: &Path, multi: &MultiProgress) -> Outcome {
    if read_status(dir).is_some_and(|s| s.state == "done") {
        return Outcome::Skipped;
    }
    let bar = multi.add(ProgressBar::new(plan.budget));
    bar.set_style(
        ProgressStyle::with_template("{prefix:>12} [{bar:30}] {pos}/{len} steps {msg}")
            .expect("template")
            .progress_chars("=> "),
    );
    bar.set_prefix(plan.id.chars().take(40).collect::<String>());
    let result = catch_unwind(AssertUnwindSafe(|| execute(plan, spec, dir, &bar)))
        .unwrap_or_else(|p| Err(anyhow::anyhow!("panicked: {}", panic_message(&p))));
    bar.finish_and_clear();
    multi.remove(&bar);
    match result {
        Ok(()) => match write_status(dir, "done", None) {
            Ok(()) => Outcome::Done,
            Err(e) => Outcome::Failed(format!("{e:#}")),
        },
        Err(e) => {
            let why = format!("{e:#}").replace('\n', " ");
            let _ = write_status(dir, "failed", Some(why.clone()));
            Outcome::Failed(why)
        }
    }
}

/// Keeps the first `lines` lines of a file (header excluded when `header` is given: the file
/// is rewritten as header + the first `lines` rows); a missing file becomes just the header.
fn truncate_lines(path: &Path, header: Option<&str>, lines: u64) -> anyhow::Result<()> {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let mut it = text.split_inclusive('\n').filter(|l| l.ends_with('\n'));
    let mut out = String::new();
    if let Some(h) = header {
        out.push_str(h);
        out.push('\n');
        it.next();
    }
    for l in it.take(lines as usize) {
        out.push_str(l);
    }
    write_atomic(path, out.as_bytes())
}

fn execute(plan: &RunPlan, spec: &EnvSpec, dir: &Path, bar: &ProgressBar) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("{}: cannot create", dir.display()))?;
    write_atomic(
        &dir.join("run.json"),
        serde_json::to_string_pretty(plan)?.as_bytes(),
    )?;
    write_atomic(
        &dir.join("env.json"),
        serde_json::to_string_pretty(spec)?.as_bytes(),
    )?;
    let ck_path = dir.join("checkpoint.json");
    let resume: Option<CheckpointFile> = match std::fs::read(&ck_path) {
        Ok(bytes) => Some(
            serde_json::from_slice(&bytes)
                .with_context(|| format!("{}: unreadable checkpoint", ck_path.display()))?,
        ),
        Err(_) => None,
    };
    if let Some(c) = &resume {
        // Said in the log too (a Slurm task's log has no progress bars).
        let line = format!(
            "moc: {}: continuing from its checkpoint at {} env steps",
            plan.id, c.checkpoint.env_steps
        );
        if bar.is_hidden() {
            eprintln!("{line}");
        } else {
            bar.println(line);
        }
    }
    let (rows, visits, episodes, steps_seen) = resume
        .as_ref()
        .map(|c| (c.metrics_rows, c.visit_lines, c.episodes, c.steps_seen))
        .unwrap_or_default();
    let metrics_path = dir.join("metrics.csv");
    let visits_path = dir.join("visits.jsonl");
    truncate_lines(&metrics_path, Some(METRICS_HEADER), rows)?;
    truncate_lines(&visits_path, None, visits)?;
    write_status(dir, "running", None)?;
    let open = |p: &Path| {
        std::fs::OpenOptions::new()
            .append(true)
            .open(p)
            .with_context(|| format!("{}: cannot open", p.display()))
    };
    let est_episodes = plan.budget / spec.episode_length.max(1) as u64;
    let mut observer = Observer {
        dir: dir.to_path_buf(),
        metrics: open(&metrics_path)?,
        visits: open(&visits_path)?,
        rows,
        visit_lines: visits,
        episodes,
        steps_seen,
        stride: (est_episodes / 1500).max(1),
        bar: bar.clone(),
        error: None,
    };
    bar.set_position(steps_seen.min(plan.budget));
    let run_spec = plan.run_spec();
    trainer::train(&run_spec, resume.map(|c| c.checkpoint), &mut observer)?;
    if let Some(e) = observer.error.take() {
        return Err(e);
    }
    observer.metrics.sync_all()?;
    observer.visits.sync_all()?;
    Ok(())
}

struct Observer {
    dir: PathBuf,
    metrics: std::fs::File,
    visits: std::fs::File,
    rows: u64,
    visit_lines: u64,
    episodes: u64,
    steps_seen: u64,
    stride: u64,
    bar: ProgressBar,
    error: Option<anyhow::Error>,
}

/// One line of `visits.jsonl`.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct VisitLine {
    /// Env steps of finished training episodes so far (all copies).
    pub t: u64,
    /// Planned goal of the episode (a curriculum's subgoal), if set.
    #[serde(default)]
    pub goal: Option<Vec<f32>>,
    /// Planned initial state, if set.
    #[serde(default)]
    pub init: Option<Vec<f32>>,
    /// Whether the episode ended solved.
    pub success: bool,
    /// End-of-episode snapshot: `(role, [x, y, z])`.
    pub points: Vec<(moc_api::env::SnapshotRole, [f32; 3])>,
}

impl Observer {
    fn record(&mut self, r: std::io::Result<()>) {
        if let Err(e) = r
            && self.error.is_none()
        {
            self.error = Some(anyhow::anyhow!("{}: write failed: {e}", self.dir.display()));
        }
    }
}

impl trainer::TrainObserver for Observer {
    fn show_progress(&self) -> bool {
        false
    }

    fn on_eval(&mut self, row: &trainer::EvalRow) {
        let line = format!(
            "{},{},{},{},{}\n",
            row.env_steps,
            row.mean_episode_reward,
            row.fractional_success,
            row.success_rate,
            row.wall_seconds
        );
        let r = self.metrics.write_all(line.as_bytes());
        self.record(r);
        self.rows += 1;
        self.bar.set_position(row.env_steps);
        self.bar
            .set_message(format!("success {:.2}", row.fractional_success));
    }

    fn on_episode(
        &mut self,
        _env_index: usize,
        plan: &EpisodePlan,
        outcome: &EpisodeOutcome,
        snapshot: &StateSnapshot,
    ) {
        self.steps_seen += outcome.length as u64;
        self.episodes += 1;
        if self.episodes.is_multiple_of(self.stride) && self.visit_lines < MAX_VISIT_LINES {
            let line = VisitLine {
                t: self.steps_seen,
                goal: plan.task.goal.clone(),
                init: plan.task.initial_state.clone(),
                success: outcome.success,
                points: snapshot.points.clone(),
            };
            let mut s = serde_json::to_string(&line).expect("visit line serialises");
            s.push('\n');
            let r = self.visits.write_all(s.as_bytes());
            self.record(r);
            self.visit_lines += 1;
        }
    }

    fn on_checkpoint(&mut self, checkpoint: &trainer::Checkpoint) -> anyhow::Result<()> {
        if let Some(e) = self.error.take() {
            return Err(e);
        }
        self.metrics.sync_all()?;
        self.visits.sync_all()?;
        // The same fields as `CheckpointFile`, borrowing the trainer's checkpoint.
        let file = serde_json::json!({
            "metrics_rows": self.rows,
            "visit_lines": self.visit_lines,
            "episodes": self.episodes,
            "steps_seen": self.steps_seen,
            "checkpoint": checkpoint,
        });
        write_atomic(
            &self.dir.join("checkpoint.json"),
            &serde_json::to_vec(&file)?,
        )
    }
}
