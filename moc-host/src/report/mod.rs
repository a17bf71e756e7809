//! `moc report`: merges run directories (also shards from several machines) into
//! `DIR/report.md` with summary tables, Welch tests against the reference method, the failed
//! runs, the Slurm array tasks that left runs unfinished (a `moc slurm` sweep) and plots
//! (learning curves, state-visitation heat maps, generated subgoals). The
//! output depends only on the runs' metrics and snapshots (never on wall times or paths), so
//! the same runs give the same report however they were sharded. (The per-run TensorBoard
//! events are for watching runs live: `tensorboard --logdir DIR/runs`.)

pub mod claims;
pub mod plots;
pub mod rliable;
pub mod stats;

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Context;
use moc_api::EnvSpec;

use crate::runlog::{METRICS_FILE, VISITS_FILE, VisitKind, VisitLine};
use crate::runner::manifest::{Expanded, RunPlan};
use crate::runner::store::{RunState, read_status};

/// One evaluation row of `metrics.csv` (the one schema, see [`crate::runlog`]).
pub type Row = crate::train::EvalRow;

/// A run as read back from its directory.
#[derive(Clone, Debug)]
pub struct RunData {
    /// The plan.
    pub plan: RunPlan,
    /// Its status; `None` when no directory holds the run.
    pub state: Option<RunState>,
    /// Diagnostic of a failed run.
    pub diagnostic: Option<String>,
    /// Evaluations.
    pub rows: Vec<Row>,
    /// Sampled snapshots.
    pub visits: Vec<VisitLine>,
    /// The env's spec, if written.
    pub env: Option<EnvSpec>,
}

/// Per-seed summary numbers of a finished run.
#[derive(Clone, Copy, Debug)]
pub struct Finals {
    /// Fractional success at the last evaluation.
    pub fractional_success: f64,
    /// Success rate at the last evaluation.
    pub success_rate: f64,
    /// Mean episode reward at the last evaluation.
    pub reward: f64,
    /// Normalised area under the fractional-success curve.
    pub auc: f64,
}

/// Area under the fractional-success curve (trapezoids over env steps, from the first to the
/// last evaluation) divided by its width: a mean success over training in `[0, 1]`.
pub fn auc(rows: &[Row]) -> f64 {
    match rows {
        [] => f64::NAN,
        [only] => only.fractional_success,
        _ => {
            let mut area = 0.0;
            for w in rows.windows(2) {
                let dx = w[1].env_steps as f64 - w[0].env_steps as f64;
                area += dx * 0.5 * (w[0].fractional_success + w[1].fractional_success);
            }
            let width = rows[rows.len() - 1].env_steps as f64 - rows[0].env_steps as f64;
            if width > 0.0 {
                area / width
            } else {
                rows[0].fractional_success
            }
        }
    }
}

impl RunData {
    /// Whether the run finished: marked done, and its last evaluation reached the budget.
    pub fn finished(&self) -> bool {
        self.state == Some(RunState::Done)
            && self
                .rows
                .last()
                .is_some_and(|r| r.env_steps >= self.plan.budget)
    }

    /// Why the run is not finished (for the report's list), `None` if it is, or failed.
    pub fn unfinished_because(&self) -> Option<String> {
        match self.state {
            None => Some("no directory holds it".into()),
            Some(RunState::Failed) => None,
            Some(RunState::Running) => Some("running or stopped".into()),
            Some(RunState::Done) => match self.rows.last() {
                None => Some("marked done without an evaluation".into()),
                Some(r) if r.env_steps < self.plan.budget => Some(format!(
                    "marked done, but its last evaluation is at {} of {} env steps",
                    r.env_steps, self.plan.budget
                )),
                Some(_) => None,
            },
        }
    }

    /// The summary numbers, if the run finished.
    pub fn finals(&self) -> Option<Finals> {
        if !self.finished() {
            return None;
        }
        let last = self.rows.last()?;
        Some(Finals {
            fractional_success: last.fractional_success,
            success_rate: last.success_rate,
            reward: last.mean_episode_reward,
            auc: auc(&self.rows),
        })
    }
}

fn read_run(dir: &Path) -> anyhow::Result<RunData> {
    let plan: RunPlan = serde_json::from_str(
        &std::fs::read_to_string(dir.join("run.json"))
            .with_context(|| format!("{}: cannot read run.json", dir.display()))?,
    )
    .with_context(|| format!("{}: bad run.json", dir.display()))?;
    let status = read_status(dir)?;
    let rows = crate::runlog::read_metrics(&dir.join(METRICS_FILE))?;
    let visits = crate::runlog::read_visits(&dir.join(VISITS_FILE))?;
    let env_path = dir.join("env.json");
    let env = match std::fs::read_to_string(&env_path) {
        Ok(t) => Some(
            serde_json::from_str(&t)
                .with_context(|| format!("{}: unreadable env spec", env_path.display()))?,
        ),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => None,
        Err(e) => return Err(e).with_context(|| format!("{}: cannot read", env_path.display())),
    };
    // A run directory without a status is one that is being created: it counts as running.
    Ok(RunData {
        plan,
        state: Some(status.as_ref().map_or(RunState::Running, |s| s.state)),
        diagnostic: status.and_then(|s| s.diagnostic),
        rows,
        visits,
        env,
    })
}

/// Everything a report is made from.
pub struct Merged {
    /// The sweep (the same in every directory).
    pub sweep: Expanded,
    /// Runs by id (every run of the sweep; the ones no directory holds have no state).
    pub runs: BTreeMap<String, RunData>,
}

/// Reads and merges the runs of `dirs`, which must hold the identical sweep (the same
/// `sweep.json`: e.g. shards of one manifest). A malformed metrics, visits or status file is
/// an error naming it.
pub fn merge_dirs(dirs: &[PathBuf]) -> anyhow::Result<Merged> {
    let mut sweep: Option<Expanded> = None;
    let mut runs: BTreeMap<String, RunData> = BTreeMap::new();
    for dir in dirs {
        let path = dir.join("sweep.json");
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("{}: not a run directory (no sweep.json)", dir.display()))?;
        let this: Expanded = serde_json::from_str(&text)
            .with_context(|| format!("{}: bad sweep.json", path.display()))?;
        match &sweep {
            None => sweep = Some(this),
            Some(s) if *s != this => {
                anyhow::bail!(
                    "{}: holds another sweep than {} (`{}`, {} runs vs `{}`, {} runs; --merge takes \
                     directories of the identical sweep.json, e.g. shards of one manifest)",
                    dir.display(),
                    dirs[0].display(),
                    this.name,
                    this.runs.len(),
                    s.name,
                    s.runs.len(),
                );
            }
            Some(_) => {}
        }
        let runs_dir = dir.join("runs");
        let entries = match std::fs::read_dir(&runs_dir) {
            Ok(entries) => entries,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => continue,
            Err(e) => {
                return Err(e).with_context(|| format!("{}: cannot list", runs_dir.display()));
            }
        };
        let mut names: Vec<PathBuf> = entries
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_dir())
            .collect();
        names.sort();
        for run_dir in names {
            if !run_dir.join("run.json").exists() {
                continue;
            }
            let data = read_run(&run_dir)?;
            let rank = |s: Option<RunState>| match s {
                Some(RunState::Done) => 3,
                Some(RunState::Failed) => 2,
                Some(RunState::Running) => 1,
                None => 0,
            };
            let keep_old = runs
                .get(&data.plan.id)
                .is_some_and(|old| rank(old.state) >= rank(data.state));
            if !keep_old {
                runs.insert(data.plan.id.clone(), data);
            }
        }
    }
    let sweep = sweep.ok_or_else(|| anyhow::anyhow!("no run directory given"))?;
    for plan in &sweep.runs {
        runs.entry(plan.id.clone()).or_insert_with(|| RunData {
            plan: plan.clone(),
            state: None,
            diagnostic: None,
            rows: vec![],
            visits: vec![],
            env: None,
        });
    }
    Ok(Merged { sweep, runs })
}

fn fmt_stat(x: &[f64]) -> String {
    if x.is_empty() {
        return "n/a".into();
    }
    let m = stats::mean(x);
    if x.len() < 2 {
        return format!("{m:.4}");
    }
    let (s, h) = (stats::std(x), stats::ci95_half(x));
    format!("{m:.4} ± {s:.4} [{:.4}, {:.4}]", m - h, m + h)
}

fn fmt_num(x: f64) -> String {
    if x.is_finite() {
        format!("{x:.4}")
    } else {
        format!("{x}")
    }
}

/// A summary metric: its name and how to read it from a run's [`Finals`].
type Metric = (&'static str, fn(&Finals) -> f64);

const METRICS: [Metric; 4] = [
    ("final fractional success", |f| f.fractional_success),
    ("success rate", |f| f.success_rate),
    ("mean episode reward", |f| f.reward),
    ("AUC", |f| f.auc),
];

/// Writes `dir/report.md` (and `dir/plots/`) from the runs of `dir` and `merge`.
pub fn write_report(dir: &Path, merge: &[PathBuf]) -> anyhow::Result<()> {
    let mut dirs = vec![dir.to_path_buf()];
    dirs.extend(merge.iter().cloned());
    let merged = merge_dirs(&dirs)?;
    let md = render(&merged, dir)?;
    crate::runner::store::write_atomic(&dir.join("report.md"), md.as_bytes())
}

/// Renders the report (writing the plots under `dir/plots`) and returns the markdown.
pub fn render(merged: &Merged, dir: &Path) -> anyhow::Result<String> {
    let sweep = &merged.sweep;
    let plot_dir = dir.join("plots");
    std::fs::create_dir_all(&plot_dir)
        .with_context(|| format!("{}: cannot create", plot_dir.display()))?;
    let done = merged.runs.values().filter(|r| r.finished()).count();
    let failed_count = merged
        .runs
        .values()
        .filter(|r| r.state == Some(RunState::Failed))
        .count();
    let mut md = String::new();
    let _ = writeln!(md, "# Report: {}\n", sweep.name);
    let _ = writeln!(
        md,
        "{} runs: {} done, {} failed, {} unfinished. Budget: {} env steps per run.\n",
        merged.runs.len(),
        done,
        failed_count,
        merged.runs.len() - done - failed_count,
        sweep.budget
    );
    let _ = writeln!(
        md,
        "Numbers are over seeds, from each finished run's last evaluation: mean ± standard \
         deviation [95% confidence interval of the mean, Student t]. AUC is the area under the \
         fractional-success curve divided by its width (mean success over training).\n"
    );
    let mut plot_errors = Vec::new();
    for task in &sweep.tasks {
        let _ = writeln!(md, "## Task `{task}`\n");
        let by_method: Vec<(&String, Vec<&RunData>)> = sweep
            .methods
            .iter()
            .map(|m| {
                let mut runs: Vec<&RunData> = merged
                    .runs
                    .values()
                    .filter(|r| &r.plan.task == task && &r.plan.method == m)
                    .collect();
                runs.sort_by_key(|r| r.plan.seed);
                (m, runs)
            })
            .collect();
        let _ = writeln!(
            md,
            "| method | seeds done | {} |",
            METRICS.map(|m| m.0).join(" | ")
        );
        let _ = writeln!(md, "|---|---|{}", "---|".repeat(METRICS.len()));
        let finals_of =
            |runs: &[&RunData]| -> Vec<Finals> { runs.iter().filter_map(|r| r.finals()).collect() };
        for (m, runs) in &by_method {
            let f = finals_of(runs);
            let cells: Vec<String> = METRICS
                .iter()
                .map(|(_, get)| fmt_stat(&f.iter().map(get).collect::<Vec<_>>()))
                .collect();
            let _ = writeln!(
                md,
                "| {m} | {}/{} | {} |",
                f.len(),
                runs.len(),
                cells.join(" | ")
            );
        }
        let points: Vec<String> = by_method
            .iter()
            .filter_map(|(m, runs)| {
                let p = &runs.first()?.plan.point;
                (!p.is_empty()).then(|| {
                    let kv: Vec<String> = p.iter().map(|(k, v)| format!("{k} = {v}")).collect();
                    format!("- `{m}`: {}", kv.join(", "))
                })
            })
            .collect();
        if !points.is_empty() {
            let _ = writeln!(md, "\nSweep points:\n\n{}", points.join("\n"));
        }
        md.push('\n');
        if let Some(reference) = &sweep.reference {
            let ref_runs = by_method
                .iter()
                .find(|(m, _)| *m == reference)
                .map(|(_, r)| finals_of(r))
                .unwrap_or_default();
            let _ = writeln!(md, "### Welch t-test against `{reference}`\n");
            let _ = writeln!(md, "| method | metric | difference | t | df | p |");
            let _ = writeln!(md, "|---|---|---|---|---|---|");
            for (m, runs) in &by_method {
                if *m == reference {
                    continue;
                }
                let f = finals_of(runs);
                for (name, get) in METRICS {
                    let a: Vec<f64> = f.iter().map(get).collect();
                    let b: Vec<f64> = ref_runs.iter().map(get).collect();
                    match stats::welch(&a, &b) {
                        Ok(w) => {
                            let _ = writeln!(
                                md,
                                "| {m} | {name} | {} | {} | {} | {} |",
                                fmt_num(w.difference),
                                fmt_num(w.t),
                                fmt_num(w.df),
                                fmt_num(w.p)
                            );
                        }
                        Err(why) => {
                            let _ = writeln!(md, "| {m} | {name} | n/a ({why}) | | | |");
                        }
                    }
                }
            }
            md.push('\n');
        }
        // Plots.
        let stem = crate::runner::manifest::sanitize(task);
        let layout = by_method
            .iter()
            .flat_map(|(_, r)| r.iter())
            .find_map(|r| r.env.as_ref().and_then(|e| e.layout.clone()));
        let curves: Vec<(String, Vec<Vec<Row>>)> = by_method
            .iter()
            .map(|(m, runs)| {
                (
                    m.to_string(),
                    runs.iter()
                        .filter(|r| r.finished())
                        .map(|r| r.rows.clone())
                        .collect(),
                )
            })
            .collect();
        let name = format!("{stem}-curves");
        match plots::curves(&plot_dir, &name, task, &curves) {
            Ok(()) => {
                let _ = writeln!(
                    md,
                    "### Learning curves\n\n![learning curves of {task}](plots/{name}.svg)\n\n[PNG](plots/{name}.png)\n"
                );
            }
            Err(e) => plot_errors.push(format!("{name}: {e}")),
        }
        if let Some(layout) = &layout {
            let mut heat = String::new();
            let mut goals = String::new();
            for (m, runs) in &by_method {
                let of_kind = |kind: VisitKind| -> Vec<&VisitLine> {
                    runs.iter()
                        .flat_map(|r| r.visits.iter())
                        .filter(|v| v.kind == kind)
                        .collect()
                };
                let (steps, episodes) = (of_kind(VisitKind::Step), of_kind(VisitKind::Episode));
                if steps.is_empty() && episodes.is_empty() {
                    continue;
                }
                let mstem = crate::runner::manifest::sanitize(m);
                let name = format!("{stem}-{mstem}-visits");
                match plots::heatmap(&plot_dir, &name, &format!("{task}: {m}"), layout, &steps) {
                    Ok(()) => {
                        let _ = writeln!(
                            heat,
                            "![state visits of {m}](plots/{name}.svg) [PNG](plots/{name}.png)\n"
                        );
                    }
                    Err(e) => plot_errors.push(format!("{name}: {e}")),
                }
                if episodes
                    .iter()
                    .any(|v| v.goal.as_ref().is_some_and(|g| g.len() >= 2))
                {
                    let name = format!("{stem}-{mstem}-subgoals");
                    match plots::subgoals(
                        &plot_dir,
                        &name,
                        &format!("{task}: {m}"),
                        layout,
                        &episodes,
                    ) {
                        Ok(()) => {
                            let _ = writeln!(
                                goals,
                                "![subgoals of {m}](plots/{name}.svg) [PNG](plots/{name}.png)\n"
                            );
                        }
                        Err(e) => plot_errors.push(format!("{name}: {e}")),
                    }
                }
            }
            if !heat.is_empty() {
                let _ = writeln!(
                    md,
                    "### State visitation (top-down, sampled training steps; early vs late third of training)\n\n{heat}"
                );
            }
            if !goals.is_empty() {
                let _ = writeln!(
                    md,
                    "### Generated subgoals over training (colour: early = dark, late = bright)\n\n{goals}"
                );
            }
        }
    }
    let failed: Vec<&RunData> = merged
        .runs
        .values()
        .filter(|r| r.state == Some(RunState::Failed))
        .collect();
    if !failed.is_empty() {
        let _ = writeln!(md, "## Failed runs\n\n| run | diagnostic |\n|---|---|");
        for r in failed {
            let d = r.diagnostic.clone().unwrap_or_default().replace('|', "\\|");
            let _ = writeln!(md, "| {} | {d} |", r.plan.id);
        }
        md.push('\n');
    }
    let unfinished: Vec<(&RunData, String)> = merged
        .runs
        .values()
        .filter_map(|r| r.unfinished_because().map(|why| (r, why)))
        .collect();
    if !unfinished.is_empty() {
        let _ = writeln!(md, "## Unfinished runs\n");
        for (r, why) in unfinished {
            let _ = writeln!(md, "- {} ({why})", r.plan.id);
        }
        md.push('\n');
    }
    // A sweep run by `moc slurm`: which array task left which runs unfinished, and how it ended.
    let tasks = crate::slurm::status::task_problems(
        dir,
        merged
            .runs
            .values()
            .map(|r| (&r.plan, r.state.map_or("missing", |s| s.as_str()))),
    )?;
    if !tasks.is_empty() {
        let _ = writeln!(
            md,
            "## Slurm array tasks with unfinished runs\n\n| array task | runs not done | how the task ended | log |\n|---|---|---|---|"
        );
        for t in tasks {
            let runs: Vec<String> = t
                .runs
                .iter()
                .map(|(id, st)| format!("{id} ({st})"))
                .collect();
            let log = t
                .log
                .strip_prefix(dir)
                .unwrap_or(&t.log)
                .display()
                .to_string();
            let _ = writeln!(
                md,
                "| {} | {} | {} | {log} |",
                t.task,
                runs.join(", "),
                t.ending.replace('|', "\\|")
            );
        }
        md.push('\n');
    }
    if !plot_errors.is_empty() {
        let _ = writeln!(md, "## Plot errors\n");
        for e in plot_errors {
            let _ = writeln!(md, "- {}", e.replace('\n', " "));
        }
    }
    Ok(md)
}
