//! `moc run`: a validated manifest ([`prepare`]) expanded into runs, run in parallel with
//! progress bars; each run logs its metrics, TensorBoard events and visit samples
//! ([`crate::runlog`]), checkpoints atomically and resumes from its last checkpoint
//! (`--resume`). The report is not written here: the CLI chains `run` and `report`.
//!
//! Layout of an output directory:
//! ```text
//! DIR/manifest.toml          the validated manifest (canonical form)
//! DIR/sweep.json             every run of the sweep (all shards), with its full configs
//! DIR/runs/ID/run.json       the run's plan
//! DIR/runs/ID/env.json       the env's spec (layout for pictures)
//! DIR/runs/ID/metrics.csv    one row per evaluation
//! DIR/runs/ID/events.out.tfevents.moc  TensorBoard events
//! DIR/runs/ID/visits.jsonl   sampled state snapshots (steps) and planned goals (episodes)
//! DIR/runs/ID/checkpoint.json  last checkpoint (atomic)
//! DIR/runs/ID/status.json    running / done / failed (+ diagnostic)
//! DIR/runs/ID/provenance.json  commit, version, machine and launch of each (re)start
//! ```

pub mod manifest;
pub mod store;
mod validate;

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};

use anyhow::Context;
use indicatif::{MultiProgress, ProgressBar, ProgressStyle};
use moc_api::{EnvSpec, Environment, EpisodeOutcome, EpisodePlan, StateSnapshot, Step};
use rayon::prelude::*;

use self::manifest::RunPlan;
use self::store::{RunState, write_atomic};
use crate::provenance::{Launch, Session};
use crate::runlog::{RunLog, VisitSampling};
use crate::train as trainer;

pub use validate::{Prepared, prepare};

/// The built-in quickstart manifest (`moc run` with no manifest).
pub const QUICKSTART: &str = include_str!("../quickstart.toml");

/// The name the quickstart has in error messages.
pub const QUICKSTART_FILE: &str = "<built-in quickstart>";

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

/// How a sweep runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RunOptions {
    /// Runs in parallel (at least 1).
    pub jobs: usize,
    /// Only the runs with `index % n == i`.
    pub shard: Option<(usize, usize)>,
    /// Continue this shard's runs that already have a directory: finished ones are skipped,
    /// unfinished and failed ones continue from their last checkpoint (or start over without
    /// one). Without it such a directory is an error.
    pub resume: bool,
}

/// What a sweep did.
#[derive(Debug, Default)]
pub struct SweepSummary {
    /// Runs that finished now.
    pub done: usize,
    /// Runs already finished before (skipped with `--resume`).
    pub skipped: usize,
    /// Failed runs: id and diagnostic.
    pub failed: Vec<(String, String)>,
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
    /// Continue runs that already have a directory (see [`RunOptions::resume`]).
    pub resume: bool,
    /// Only these tasks and methods (`moc run --tasks/--methods`).
    pub selection: Selection,
}

/// A part of a sweep (`moc run --tasks A,B --methods X,Y`): its runs go into the same
/// output directory layout as the whole sweep's, so parts run separately and a later report
/// on the directory sees their union. `None` selects everything.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Selection {
    /// Task labels.
    pub tasks: Option<Vec<String>>,
    /// Method names: a manifest method (all its sweep points) or one point (`NAME/pK`).
    pub methods: Option<Vec<String>>,
}

impl Selection {
    /// Checks every name against `sweep`: an unknown one is a one-line error naming the flag
    /// and the valid names.
    pub fn check(&self, sweep: &manifest::Expanded) -> anyhow::Result<()> {
        let methods = manifest_methods(sweep);
        for (flag, given, valid) in [
            ("--tasks", &self.tasks, &sweep.tasks),
            ("--methods", &self.methods, &methods),
        ] {
            for name in given.iter().flatten() {
                let known =
                    valid.contains(name) || (flag == "--methods" && sweep.methods.contains(name));
                anyhow::ensure!(
                    known,
                    "{flag}: no {} `{name}` in sweep `{}` (valid: {})",
                    if flag == "--tasks" { "task" } else { "method" },
                    sweep.name,
                    valid.join(", ")
                );
            }
        }
        Ok(())
    }

    /// Whether `plan` is in the selection.
    pub fn contains(&self, plan: &RunPlan) -> bool {
        let base = plan.method.split('/').next().unwrap_or(&plan.method);
        self.tasks.as_ref().is_none_or(|t| t.contains(&plan.task))
            && self
                .methods
                .as_ref()
                .is_none_or(|m| m.iter().any(|n| *n == plan.method || n == base))
    }
}

/// The manifest's method names (a swept method's points `NAME/pK` as `NAME`), in order.
fn manifest_methods(sweep: &manifest::Expanded) -> Vec<String> {
    let mut names: Vec<String> = Vec::new();
    for m in &sweep.methods {
        let base = m.split('/').next().unwrap_or(m).to_string();
        if !names.contains(&base) {
            names.push(base);
        }
    }
    names
}

/// Splits a comma-separated list flag (`--tasks a,b`) into its names; empty names are an
/// error naming the flag.
pub fn parse_list(flag: &str, s: &str) -> anyhow::Result<Vec<String>> {
    let names: Vec<String> = s.split(',').map(|n| n.trim().to_string()).collect();
    anyhow::ensure!(
        names.iter().all(|n| !n.is_empty()),
        "{flag} {s:?}: expected comma-separated names (e.g. {flag} a,b)"
    );
    Ok(names)
}

/// What [`run_manifest`] did.
#[derive(Debug)]
pub struct RunResult {
    /// The output directory.
    pub out: PathBuf,
    /// Runs done, skipped and failed.
    pub summary: SweepSummary,
}

/// `moc run` as a library call: validates the manifest and the selection (nothing written on
/// an error) and runs (this shard of) the selected runs into the output directory. The
/// report is the caller's next step (`crate::cli::run_then_report`).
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
    request.selection.check(&prepared.expanded)?;
    let out = request.out.clone().unwrap_or_else(|| {
        PathBuf::from("moc-runs").join(manifest::sanitize(&prepared.manifest.name))
    });
    let jobs = request.jobs.unwrap_or_else(|| {
        std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1)
    });
    let summary = run_selected(
        &prepared,
        &out,
        &RunOptions {
            jobs,
            shard: request.shard,
            resume: request.resume,
        },
        &request.selection,
    )?;
    Ok(RunResult { out, summary })
}

enum Outcome {
    Done,
    Skipped,
    Failed(String),
}

/// Runs (this shard of) a prepared sweep into `out`. Before anything is written: a directory
/// holding another sweep is refused, and without `resume` so is one where a selected run
/// already started.
pub fn run_sweep(p: &Prepared, out: &Path, opts: &RunOptions) -> anyhow::Result<SweepSummary> {
    run_selected(p, out, opts, &Selection::default())
}

/// [`run_sweep`] of the runs in `selection` only (checked with [`Selection::check`]); the
/// directory's `sweep.json` is the whole sweep's, as for every part.
pub fn run_selected(
    p: &Prepared,
    out: &Path,
    opts: &RunOptions,
    selection: &Selection,
) -> anyhow::Result<SweepSummary> {
    anyhow::ensure!(opts.jobs > 0, "--jobs 0: need at least one parallel run");
    selection.check(&p.expanded)?;
    check_out_dir(p, out)?;
    let selected: Vec<&RunPlan> = p
        .expanded
        .runs
        .iter()
        .filter(|r| opts.shard.is_none_or(|(i, n)| r.index % n == i))
        .filter(|r| selection.contains(r))
        .collect();
    let runs_dir = out.join("runs");
    if !opts.resume {
        let started: Vec<&str> = selected
            .iter()
            .filter(|r| runs_dir.join(&r.id).exists())
            .map(|r| r.id.as_str())
            .collect();
        if let Some(first) = started.first() {
            anyhow::bail!(
                "{}: {} of the runs to do already started there (e.g. {first}); add --resume to \
                 continue them (finished runs are skipped, the others continue from their last \
                 checkpoint), or pick another --out",
                out.display(),
                started.len()
            );
        }
    }
    init_out_dir(p, out)?;
    let manifest = (p.file != QUICKSTART_FILE).then(|| Path::new(&p.file));
    let launch = Launch::of_manifest(manifest, Some(opts.jobs));

    let multi = MultiProgress::new();
    let overall = multi.add(ProgressBar::new(selected.len() as u64));
    overall.set_style(
        ProgressStyle::with_template("{prefix:>12} [{bar:30}] {pos}/{len} runs {elapsed}")
            .expect("template")
            .progress_chars("=> "),
    );
    overall.set_prefix("sweep");
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(opts.jobs)
        .build()
        .context("cannot start the run pool")?;
    let outcomes: Vec<(String, Outcome)> = pool.install(|| {
        selected
            .par_iter()
            .map(|plan| {
                let spec = &p.specs[&plan.task];
                let outcome = run_one(plan, spec, &runs_dir.join(&plan.id), &multi, &launch);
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

/// Refuses an output directory whose `sweep.json` holds a different sweep (writes nothing).
pub fn check_out_dir(p: &Prepared, out: &Path) -> anyhow::Result<()> {
    let sweep_path = out.join("sweep.json");
    match std::fs::read_to_string(&sweep_path) {
        Ok(old) => {
            let old: manifest::Expanded = serde_json::from_str(&old)
                .with_context(|| format!("{}: unreadable", sweep_path.display()))?;
            if old != p.expanded {
                anyhow::bail!(
                    "{}: holds a different sweep than this manifest; pick another --out (or delete it)",
                    out.display()
                );
            }
            Ok(())
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(e).with_context(|| format!("{}: cannot read", sweep_path.display())),
    }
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

/// The `status.json` of run directory `dir`, if it has a readable one (`store::read_status`
/// tells an unreadable one from a missing one).
pub fn read_status(dir: &Path) -> Option<store::Status> {
    store::read_status(dir).ok().flatten()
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

fn run_one(
    plan: &RunPlan,
    spec: &EnvSpec,
    dir: &Path,
    multi: &MultiProgress,
    launch: &Launch,
) -> Outcome {
    match store::read_status(dir) {
        Ok(Some(s)) if s.state == RunState::Done => return Outcome::Skipped,
        Ok(_) => {}
        Err(e) => return Outcome::Failed(format!("{e:#}")),
    }
    let bar = multi.add(ProgressBar::new(plan.budget));
    bar.set_style(
        ProgressStyle::with_template("{prefix:>12} [{bar:30}] {pos}/{len} steps {msg}")
            .expect("template")
            .progress_chars("=> "),
    );
    bar.set_prefix(plan.id.chars().take(40).collect::<String>());
    let result = catch_unwind(AssertUnwindSafe(|| execute(plan, spec, dir, &bar, launch)))
        .unwrap_or_else(|p| Err(anyhow::anyhow!("panicked: {}", panic_message(&p))));
    bar.finish_and_clear();
    multi.remove(&bar);
    match result {
        Ok(()) => match store::write_status(dir, RunState::Done, None) {
            Ok(()) => Outcome::Done,
            Err(e) => Outcome::Failed(format!("{e:#}")),
        },
        Err(e) => {
            let why = format!("{e:#}").replace('\n', " ");
            let _ = store::write_status(dir, RunState::Failed, Some(why.clone()));
            Outcome::Failed(why)
        }
    }
}

fn execute(
    plan: &RunPlan,
    spec: &EnvSpec,
    dir: &Path,
    bar: &ProgressBar,
    launch: &Launch,
) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("{}: cannot create", dir.display()))?;
    write_atomic(
        &dir.join("run.json"),
        serde_json::to_string_pretty(plan)?.as_bytes(),
    )?;
    write_atomic(
        &dir.join("env.json"),
        serde_json::to_string_pretty(spec)?.as_bytes(),
    )?;
    let resume = store::read_checkpoint(dir)?;
    let from_env_steps = resume.as_ref().map_or(0, |c| c.checkpoint.env_steps);
    let session = Session::now(from_env_steps, launch.clone());
    store::record_session(dir, session, resume.is_some())?;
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
    store::write_status(dir, RunState::Running, None)?;
    let sampling = VisitSampling::for_run(plan.budget, plan.n_envs, spec);
    let log = RunLog::open(dir, resume.as_ref().map(|c| &c.log), sampling)?;
    let mut observer = RunObserver {
        dir,
        log,
        bar: bar.clone(),
    };
    bar.set_position(
        resume
            .as_ref()
            .map_or(0, |c| c.log.env_steps)
            .min(plan.budget),
    );
    trainer::train(
        &plan.run_spec(),
        resume.map(|c| c.checkpoint),
        &mut observer,
    )?;
    observer.log.sync()?;
    Ok(())
}

/// Logs a run and writes its checkpoints.
struct RunObserver<'a> {
    dir: &'a Path,
    log: RunLog,
    bar: ProgressBar,
}

impl trainer::TrainObserver for RunObserver<'_> {
    fn show_progress(&self) -> bool {
        false
    }

    fn on_eval_episodes(&mut self, episodes: &[trainer::EvalEpisode]) {
        self.log.eval_episodes(episodes);
    }

    fn on_eval(&mut self, row: &trainer::EvalRow) {
        self.log.eval(row);
        self.bar.set_position(row.env_steps);
        self.bar
            .set_message(format!("success {:.2}", row.fractional_success));
    }

    fn on_update(&mut self, env_steps: u64, stats: &moc_api::LearnStats) {
        self.log.update(env_steps, stats);
        self.bar.set_position(env_steps);
    }

    fn on_step(
        &mut self,
        env_steps: u64,
        env_index: usize,
        env: &dyn Environment,
        plan: &EpisodePlan,
        step: &Step,
    ) {
        self.log.step(env_steps, env_index, env, plan, step);
    }

    fn on_episode(
        &mut self,
        env_index: usize,
        plan: &EpisodePlan,
        outcome: &EpisodeOutcome,
        snapshot: &StateSnapshot,
    ) {
        self.log.episode(env_index, plan, outcome, snapshot);
    }

    fn on_checkpoint(&mut self, checkpoint: &trainer::Checkpoint) -> anyhow::Result<()> {
        let log = self.log.sync()?;
        store::write_checkpoint(self.dir, log, checkpoint)
    }
}
