//! The results page (`moc report DIR --claims FILE --results PAGE`): per claim the verdict
//! decided by the intervals ([`claims::judge`]) with the numbers beside it and one figure, the
//! summary tables, performance profiles and learning curves, and where the numbers come from:
//! the commit, the machine and the sweep's wall time. Figures are PNGs in the directory named
//! like the page without its extension (`docs/results.md` -> `docs/results/`).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::SystemTime;

use anyhow::Context;

use super::analysis::{self, Analysis, Settings};
use super::claims::{self, Claim, Judged, Kind, Verdict};
use super::figures::Figures;
use super::plots::{self, IntervalPanel, IntervalRow};
use super::rliable::{self, Scores};
use super::tables;

mod builds;
use super::{Merged, RunData};
use crate::provenance::Build;
use crate::runner::store::RunState;
pub use builds::{RunBuilds, changed_files_section, regeneration_command};
use builds::{commit_row, mixed_warning, runs_word};

/// A claim and what became of it.
#[derive(Clone, Debug)]
pub enum ClaimOutcome {
    /// Judged by its intervals.
    Judged(Judged),
    /// Not judged: the sweep lacks what the claim compares (said why).
    NotJudged(Claim, String),
}

impl ClaimOutcome {
    /// The claim.
    pub fn claim(&self) -> &Claim {
        match self {
            Self::Judged(j) => &j.claim,
            Self::NotJudged(c, _) => c,
        }
    }

    /// `holds`, `does not hold`, `inconclusive` or `not judged`.
    pub fn label(&self) -> &'static str {
        match self {
            Self::Judged(j) => j.verdict.label(),
            Self::NotJudged(..) => "not judged",
        }
    }
}

/// Judges `claim` on the finished runs of `merged` (a claim naming a method or task the
/// sweep does not have is not judged, with the reason).
pub fn judge_claim(claim: &Claim, merged: &Merged, settings: &Settings) -> ClaimOutcome {
    let sweep = &merged.sweep;
    for m in std::iter::once(&claim.method).chain(&claim.than) {
        if !sweep.methods.contains(m) {
            return ClaimOutcome::NotJudged(
                claim.clone(),
                format!(
                    "method `{m}` is not in the sweep (its methods: {})",
                    sweep.methods.join(", ")
                ),
            );
        }
    }
    // A claim names a task by its sweep label (`point-maze#1`) or by its env type, which
    // stands for every task of that type (`point-maze` for `point-maze#0` and `#1`).
    let mut claim = claim.clone();
    let mut tasks: Vec<String> = vec![];
    for t in &claim.tasks {
        let matching: Vec<&String> = sweep
            .tasks
            .iter()
            .filter(|label| *label == t || label.split_once('#').is_some_and(|(ty, _)| ty == t))
            .collect();
        if matching.is_empty() {
            return ClaimOutcome::NotJudged(
                claim.clone(),
                format!(
                    "task `{t}` is not in the sweep (its tasks: {})",
                    sweep.tasks.join(", ")
                ),
            );
        }
        for label in matching {
            if !tasks.contains(label) {
                tasks.push(label.clone());
            }
        }
    }
    claim.tasks = tasks;
    let lookup = |m: &str, t: &str, metric| {
        let s = analysis::scores(merged, t, m, metric);
        (!s.is_empty()).then_some(s)
    };
    match claims::judge(&claim, &sweep.tasks, &lookup, &settings.points) {
        Ok(j) => ClaimOutcome::Judged(j),
        Err(e) => ClaimOutcome::NotJudged(claim, format!("{e:#}")),
    }
}

/// The numbers of a judged claim, as written beside its verdict.
pub fn evidence_text(j: &Judged) -> String {
    let f = |e: &rliable::Estimate| tables::fmt_estimate(e, 3);
    match j.claim.kind {
        Kind::Beats => j
            .evidence
            .iter()
            .map(|ev| {
                format!(
                    "P({} > {}) = {}",
                    j.claim.method,
                    ev.against,
                    f(&ev.estimate)
                )
            })
            .collect::<Vec<_>>()
            .join("; "),
        Kind::AtLeast => format!(
            "IQM of {} = {} (claimed at least {})",
            j.claim.metric.name(),
            f(&j.evidence[0].estimate),
            j.claim.value.unwrap_or(f64::NAN)
        ),
    }
}

/// The rule that gave the verdict, in words.
fn rule_text(j: &Judged) -> &'static str {
    match (j.claim.kind, j.verdict) {
        (Kind::Beats, Verdict::Holds) => "every P interval lies above 0.5",
        (Kind::Beats, Verdict::DoesNotHold) => {
            "some P interval lies at or below 0.5: the other method is as good or better"
        }
        (Kind::Beats, Verdict::Inconclusive) => "some P interval contains 0.5",
        (Kind::AtLeast, Verdict::Holds) => "the IQM interval lies at or above the level",
        (Kind::AtLeast, Verdict::DoesNotHold) => "the IQM interval lies below the level",
        (Kind::AtLeast, Verdict::Inconclusive) => "the IQM interval contains the level",
    }
}

fn method_color(merged: &Merged, method: &str) -> plotters::style::RGBColor {
    let i = merged
        .sweep
        .methods
        .iter()
        .position(|m| m == method)
        .unwrap_or(0);
    plots::method_color(i)
}

/// The IQM of `method` over `tasks` (every task needs a finished run).
fn iqm_over(
    merged: &Merged,
    method: &str,
    tasks: &[String],
    metric: claims::Metric,
    settings: &Settings,
) -> Option<rliable::Estimate> {
    let columns: Vec<Vec<f64>> = tasks
        .iter()
        .map(|t| analysis::scores(merged, t, method, metric))
        .collect();
    let s = Scores::new(columns).ok()?;
    Some(settings.points.estimate(&s, rliable::iqm))
}

/// The panels of a claim's figure.
fn claim_panels(j: &Judged, merged: &Merged, settings: &Settings) -> Vec<IntervalPanel> {
    let c = &j.claim;
    let tasks = j.tasks.join(", ");
    let metric = c.metric;
    let iqm_rows = |methods: Vec<&String>| -> Vec<IntervalRow> {
        methods
            .into_iter()
            .filter_map(|m| {
                Some(IntervalRow {
                    label: m.clone(),
                    estimate: iqm_over(merged, m, &j.tasks, metric, settings)?,
                    color: method_color(merged, m),
                })
            })
            .collect()
    };
    let x_range = |rows: &[IntervalRow], extra: Option<f64>| {
        metric.range().unwrap_or_else(|| {
            let vals = rows
                .iter()
                .flat_map(|r| [r.estimate.low, r.estimate.high])
                .chain(extra);
            let (lo, hi) = vals.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
                (a.min(v), b.max(v))
            });
            let pad = ((hi - lo) * 0.1).max(1e-3);
            (lo - pad, hi + pad)
        })
    };
    match c.kind {
        Kind::Beats => {
            let rows = iqm_rows(std::iter::once(&c.method).chain(&c.than).collect());
            let range = x_range(&rows, None);
            let iqm = IntervalPanel {
                caption: format!("IQM on {tasks}"),
                x_desc: format!("{} (IQM over runs, 95% CI)", metric.name()),
                x_range: range,
                rows,
                line: None,
            };
            let poi = IntervalPanel {
                caption: format!("P({} > other) on {tasks}", c.method),
                x_desc: "probability of improvement (95% CI)".into(),
                x_range: (0.0, 1.0),
                rows: j
                    .evidence
                    .iter()
                    .map(|ev| IntervalRow {
                        label: format!("vs {}", ev.against),
                        estimate: ev.estimate,
                        color: method_color(merged, &ev.against),
                    })
                    .collect(),
                line: Some((0.5, "0.5: no difference".into())),
            };
            vec![iqm, poi]
        }
        Kind::AtLeast => {
            let level = c.value.unwrap_or(f64::NAN);
            let mut methods: Vec<&String> = vec![&c.method];
            methods.extend(merged.sweep.methods.iter().filter(|m| **m != c.method));
            let rows = iqm_rows(methods);
            let range = x_range(&rows, Some(level));
            vec![IntervalPanel {
                caption: format!("IQM on {tasks} (the claim is about {})", c.method),
                x_desc: format!("{} (IQM over runs, 95% CI)", metric.name()),
                x_range: range,
                rows,
                line: Some((level, format!("claimed level {level}"))),
            }]
        }
    }
}

/// The figures directory of a results page: the page's path without its extension.
pub fn figures_dir(page: &Path) -> PathBuf {
    page.with_extension("")
}

fn file_stem(s: &str) -> String {
    crate::rundir::plan::sanitize(s)
}

/// `3 h 05 min`, `12 min 30 s`, `42.0 s`.
pub fn fmt_duration(seconds: f64) -> String {
    if !seconds.is_finite() {
        return "unknown".into();
    }
    let s = seconds.round() as u64;
    if s >= 3600 {
        format!("{} h {:02} min", s / 3600, (s % 3600) / 60)
    } else if s >= 60 {
        format!("{} min {:02} s", s / 60, s % 60)
    } else {
        format!("{seconds:.1} s")
    }
}

/// The sweep's wall time: the sum of the runs' wall seconds (each run's last evaluation,
/// including time before a resume), the longest run, and the span from the earliest run start
/// (its end time minus its wall seconds) to the latest run end (`status.json`'s time).
pub fn wall_time(runs: &[&RunData]) -> String {
    let walls: Vec<(f64, Option<SystemTime>)> = runs
        .iter()
        .filter_map(|r| Some((r.rows.last()?.wall_seconds, r.ended_at)))
        .collect();
    if walls.is_empty() {
        return "no run has an evaluation".into();
    }
    let sum: f64 = walls.iter().map(|w| w.0).sum();
    let longest = walls.iter().map(|w| w.0).fold(0.0, f64::max);
    let secs = |t: SystemTime| {
        t.duration_since(SystemTime::UNIX_EPOCH)
            .map_or(f64::NAN, |d| d.as_secs_f64())
    };
    let ends: Vec<(f64, f64)> = walls
        .iter()
        .filter_map(|(w, t)| t.map(|t| (secs(t) - w, secs(t))))
        .collect();
    let span = if ends.len() == walls.len() {
        let start = ends.iter().map(|e| e.0).fold(f64::INFINITY, f64::min);
        let end = ends.iter().map(|e| e.1).fold(f64::NEG_INFINITY, f64::max);
        fmt_duration(end - start)
    } else {
        "unknown (a run has no status time)".into()
    };
    format!(
        "{} summed over {} runs (longest run {}); span {span} from the first run's start to the last run's end",
        fmt_duration(sum),
        walls.len(),
        fmt_duration(longest)
    )
}

/// Everything the page is made of.
pub struct ResultsInput<'a> {
    /// The runs.
    pub merged: &'a Merged,
    /// Their numbers.
    pub analysis: &'a Analysis,
    /// The bootstrap settings.
    pub settings: &'a Settings,
    /// The claims and the claims file's notes (markdown put at the top of the page).
    pub claims: &'a [Claim],
    /// Notes from the claims file.
    pub notes: Option<&'a str>,
    /// The claims file, as named on the command line.
    pub claims_file: Option<&'a Path>,
    /// The run directories, as named on the command line.
    pub dirs: &'a [PathBuf],
    /// The builds, machines and launches of the runs ([`RunBuilds::check`]).
    pub builds: &'a RunBuilds,
}

/// Writes the results page `page` and its figures; returns the claims' outcomes.
pub fn write_results(input: &ResultsInput, page: &Path) -> anyhow::Result<Vec<ClaimOutcome>> {
    let fig_dir = figures_dir(page);
    std::fs::create_dir_all(&fig_dir)
        .with_context(|| format!("{}: cannot create", fig_dir.display()))?;
    let rel = fig_dir
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "results".into());
    let mut figures = Figures::png(fig_dir, &rel);
    let outcomes: Vec<ClaimOutcome> = input
        .claims
        .iter()
        .map(|c| judge_claim(c, input.merged, input.settings))
        .collect();
    let mut md = page_header(input, page);
    md.push_str(&provenance_table(input));
    md.push_str(&changed_files_section(
        input.builds,
        &std::env::current_dir()?,
    ));
    if !outcomes.is_empty() {
        md.push_str(&claims_section(input, &outcomes, &mut figures));
    }
    md.push_str(&summary_sections(input, &mut figures));
    if !figures.errors.is_empty() {
        let _ = writeln!(md, "## Plot errors\n");
        for e in &figures.errors {
            let _ = writeln!(md, "- {}", e.replace('\n', " "));
        }
    }
    crate::runner::store::write_atomic(page, md.as_bytes())?;
    Ok(outcomes)
}

/// The title, how the page was written and how to make it again, the mixed-builds mark and
/// the claims file's notes.
fn page_header(input: &ResultsInput, page: &Path) -> String {
    let mut md = String::new();
    let _ = writeln!(md, "# Results: {}\n", input.merged.sweep.name);
    let dirs: Vec<String> = input.dirs.iter().map(|d| d.display().to_string()).collect();
    let claims_arg = input
        .claims_file
        .map(|p| format!(" --claims {}", p.display()))
        .unwrap_or_default();
    let _ = writeln!(
        md,
        "Written by `moc report {}{claims_arg} --results {}`. To regenerate the runs and this \
         page from a clone: {}.\n",
        dirs.join(" --merge "),
        page.display(),
        regeneration_command(input.builds, &input.dirs[0], &claims_arg, page),
    );
    if input.builds.mixed() {
        md.push_str(&mixed_warning(input.builds));
    }
    if let Some(notes) = input.notes {
        let _ = writeln!(md, "{}\n", notes.trim());
    }
    md
}

/// "T tasks x M methods x S seeds = N runs", or with per-task method sets how many each
/// task runs.
fn run_count(sweep: &crate::rundir::plan::Expanded, seeds: usize) -> String {
    let (t, m, n) = (sweep.tasks.len(), sweep.methods.len(), sweep.runs.len());
    if t * m * seeds == n {
        return format!("{t} tasks x {m} methods x {seeds} seeds = {n} runs");
    }
    let per_task: Vec<String> = sweep
        .tasks
        .iter()
        .map(|task| {
            let methods: std::collections::BTreeSet<&str> = sweep
                .runs
                .iter()
                .filter(|r| &r.task == task)
                .map(|r| r.method.as_str())
                .collect();
            format!("`{task}` {}", methods.len())
        })
        .collect();
    format!(
        "{t} tasks, {m} methods ({} per task), {seeds} seeds: {n} runs",
        per_task.join(", ")
    )
}

/// The provenance rows: the runs' commit and machines, the report's own tree, the sweep and
/// its wall time, the reference method.
fn provenance_table(input: &ResultsInput) -> String {
    let merged = input.merged;
    let sweep = &merged.sweep;
    let runs: Vec<&RunData> = merged.runs.values().collect();
    let done = runs.iter().filter(|r| r.finished()).count();
    let failed = runs
        .iter()
        .filter(|r| r.state == Some(RunState::Failed))
        .count();
    let seeds: std::collections::BTreeSet<u64> = sweep.runs.iter().map(|r| r.seed).collect();
    let machines: Vec<String> = input
        .builds
        .machines
        .iter()
        .map(|(m, n)| format!("{} ({n} {})", m.label(), runs_word(*n)))
        .collect();
    let report_tree = std::env::current_dir()
        .map(|d| Build::of_checkout(&d))
        .ok()
        .filter(Build::has_commit)
        .map_or("not a git checkout".into(), |b| format!("`{}`", b.label()));
    let mut md = String::new();
    let _ = writeln!(md, "| | |\n|---|---|");
    let _ = writeln!(md, "| commit | {} |", commit_row(input.builds));
    let _ = writeln!(
        md,
        "| machine | {} |",
        if machines.is_empty() {
            "unknown (no run recorded one)".into()
        } else {
            machines.join("; ")
        }
    );
    let _ = writeln!(md, "| report written in | {report_tree} |");
    let _ = writeln!(
        md,
        "| sweep | `{}`: {} ({done} done, {failed} failed, {} unfinished); {}; {} |",
        sweep.name,
        run_count(sweep, seeds.len()),
        runs.len() - done - failed,
        super::budgets(sweep),
        super::evaluations(sweep),
    );
    let _ = writeln!(md, "| wall time | {} |", wall_time(&runs));
    let _ = writeln!(
        md,
        "| reference | {} |\n",
        sweep
            .reference
            .as_deref()
            .map_or("none".to_string(), |r| format!("`{r}`"))
    );
    md
}

/// The claims' table, then each claim's verdict, rule and figure.
fn claims_section(
    input: &ResultsInput,
    outcomes: &[ClaimOutcome],
    figures: &mut Figures,
) -> String {
    let mut md = String::new();
    let _ = writeln!(md, "## Claims\n");
    if input.builds.mixed() {
        md.push_str(&mixed_warning(input.builds));
    }
    let _ = writeln!(
        md,
        "Each verdict is decided by 95% stratified-bootstrap intervals only (50,000 \
         replicates): `beats` holds when every P(method > other) interval lies above 0.5 and \
         does not hold when one lies at or below 0.5; `at-least` holds when the IQM interval \
         lies at or above the level and does not hold when it lies below. Otherwise the \
         claim is inconclusive.\n"
    );
    let _ = writeln!(
        md,
        "| claim | verdict | evidence | metric | tasks |\n|---|---|---|---|---|"
    );
    for o in outcomes {
        let c = o.claim();
        let (evidence, tasks) = match o {
            ClaimOutcome::Judged(j) => (evidence_text(j), j.tasks.join(", ")),
            ClaimOutcome::NotJudged(_, why) => (why.clone(), c.tasks.join(", ")),
        };
        let _ = writeln!(
            md,
            "| {} | **{}** | {} | {} | {} |",
            c.id,
            o.label(),
            evidence.replace('|', "\\|"),
            c.metric.name(),
            if tasks.is_empty() { "all" } else { &tasks }
        );
    }
    md.push('\n');
    for o in outcomes {
        let c = o.claim();
        let _ = writeln!(md, "### Claim {}: {}\n", c.id, c.text);
        match o {
            ClaimOutcome::Judged(j) => {
                let tasks = j.tasks.join(", ");
                let _ = writeln!(
                    md,
                    "**{}** ({}): {} ({} on {tasks}).\n",
                    j.verdict.label(),
                    rule_text(j),
                    evidence_text(j),
                    c.metric.name(),
                );
                let name = format!("claim-{}", file_stem(&c.id));
                let title = format!("Claim {}: {}", c.id, j.verdict.label());
                let text = format!("{} ({} on {tasks})", c.text, c.metric.name());
                let panels = claim_panels(j, input.merged, input.settings);
                let drawn = plots::claim_figure(figures.out(&name), &title, &text, &panels);
                figures.link(&mut md, &name, &format!("claim {}", c.id), drawn);
            }
            ClaimOutcome::NotJudged(_, why) => {
                let _ = writeln!(md, "**not judged**: {why}.\n");
            }
        }
    }
    md
}

/// The summary over all tasks with the performance profiles, then each task's tables and
/// learning curves.
fn summary_sections(input: &ResultsInput, figures: &mut Figures) -> String {
    let a = input.analysis;
    let colors = |m: &str| method_color(input.merged, m);
    let mut md = String::new();
    let _ = writeln!(md, "## Summary over all tasks\n\n{}\n", tables::LEGEND);
    if input.builds.mixed() {
        md.push_str(&mixed_warning(input.builds));
    }
    md.push_str(&tables::against_reference(a));
    md.push_str(&tables::aggregate_tables(a, "###"));
    if !a.aggregate.is_empty() {
        let drawn = plots::profiles(
            figures.out("profiles"),
            a.aggregate[0].tasks.len(),
            &a.aggregate,
            &colors,
        );
        if drawn.is_ok() {
            let _ = writeln!(
                md,
                "Performance profiles (fraction of runs above each score, 95% CI):\n"
            );
        }
        figures.link(&mut md, "profiles", "performance profiles", drawn);
    }
    for t in &a.per_task {
        let _ = writeln!(md, "## Task `{}`\n", t.task);
        md.push_str(&tables::task_tables(t, a.reference.as_deref(), "###"));
        let name = format!("curves-{}", file_stem(&t.task));
        let drawn = plots::curves(figures.out(&name), &t.task, &t.curves, &colors);
        figures.link(
            &mut md,
            &name,
            &format!("learning curves of {}", t.task),
            drawn,
        );
        let stem = file_stem(&t.task);
        md.push_str(&super::coverage::section(
            input.merged,
            &t.task,
            figures,
            &stem,
        ));
        super::page::visit_sections(&mut md, figures, input.merged, &t.task);
    }
    md
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn durations_read_as_hours_minutes_seconds() {
        assert_eq!(fmt_duration(42.04), "42.0 s");
        assert_eq!(fmt_duration(750.0), "12 min 30 s");
        assert_eq!(fmt_duration(3.0 * 3600.0 + 5.0 * 60.0 + 2.0), "3 h 05 min");
        assert_eq!(fmt_duration(f64::NAN), "unknown");
    }

    #[test]
    fn figures_go_next_to_the_page() {
        assert_eq!(
            figures_dir(Path::new("docs/results.md")),
            PathBuf::from("docs/results")
        );
    }
}
