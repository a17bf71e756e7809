//! `report.md` itself: the header, the tables against the reference and over all tasks, one
//! section per task (tables, sweep points, learning curves, coverage maps, state visits and
//! subgoals), then the runs that failed or did not finish and the Slurm tasks that left them so.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::Context;

use super::analysis::{self, Analysis, TaskAnalysis};
use super::figures::Figures;
use super::plots;
use super::{Merged, RunData, budgets, tables};
use crate::rundir::plan::sanitize;
use crate::runlog::{VisitGrid, VisitKind, VisitLine};
use crate::runner::store::RunState;

/// The colour of each method in every figure: its position in the sweep.
fn color_of(merged: &Merged) -> impl Fn(&str) -> plotters::style::RGBColor + '_ {
    |m: &str| {
        plots::method_color(
            merged
                .sweep
                .methods
                .iter()
                .position(|x| x == m)
                .unwrap_or(0),
        )
    }
}

/// Renders the report (writing the plots under `dir/plots`) and returns the markdown.
pub fn render(merged: &Merged, analysis: &Analysis, dir: &Path) -> anyhow::Result<String> {
    let sweep = &merged.sweep;
    let mut figures = Figures::svg_and_png(dir.join("plots"), "plots");
    std::fs::create_dir_all(&figures.dir)
        .with_context(|| format!("{}: cannot create", figures.dir.display()))?;
    let colors = color_of(merged);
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
        "{} runs: {} done, {} failed, {} unfinished. Budget: {}.\n",
        merged.runs.len(),
        done,
        failed_count,
        merged.runs.len() - done - failed_count,
        budgets(sweep)
    );
    let _ = writeln!(md, "{}\n", tables::LEGEND);
    let verdicts = tables::against_reference(analysis);
    if !verdicts.is_empty() {
        let _ = writeln!(md, "## Against the reference\n\n{verdicts}");
    }
    if sweep.tasks.len() > 1 {
        let _ = writeln!(md, "## All tasks\n");
        md.push_str(&tables::aggregate_tables(analysis, "###"));
    }
    if !analysis.aggregate.is_empty() {
        let r = plots::profiles(
            figures.out("profiles"),
            analysis.aggregate[0].tasks.len(),
            &analysis.aggregate,
            &colors,
        );
        let _ = writeln!(
            md,
            "### Performance profiles\n\nFraction of runs (over all tasks) scoring above each \
             threshold, with 95% bootstrap bands.\n"
        );
        figures.link(&mut md, "profiles", "performance profiles", r);
    }
    for t in &analysis.per_task {
        task_section(&mut md, &mut figures, merged, analysis, t, &colors);
        md.push_str(&super::coverage::section(
            merged,
            &t.task,
            &mut figures,
            &sanitize(&t.task),
        ));
        visit_sections(&mut md, &mut figures, merged, &t.task);
    }
    run_lists(&mut md, merged, dir)?;
    if !figures.errors.is_empty() {
        let _ = writeln!(md, "## Plot errors\n");
        for e in figures.errors {
            let _ = writeln!(md, "- {}", e.replace('\n', " "));
        }
    }
    Ok(md)
}

/// A task's tables, its sweep points and its learning curves.
fn task_section(
    md: &mut String,
    figures: &mut Figures,
    merged: &Merged,
    analysis: &Analysis,
    t: &TaskAnalysis,
    colors: &dyn Fn(&str) -> plotters::style::RGBColor,
) {
    let task = &t.task;
    let _ = writeln!(md, "## Task `{task}`\n");
    md.push_str(&tables::task_tables(
        t,
        analysis.reference.as_deref(),
        "###",
    ));
    let points: Vec<String> = merged
        .sweep
        .methods
        .iter()
        .filter_map(|m| {
            let plan = merged
                .runs
                .values()
                .find(|r| &r.plan.task == task && &r.plan.method == m)?;
            let p = &plan.plan.point;
            (!p.is_empty()).then(|| {
                let kv: Vec<String> = p.iter().map(|(k, v)| format!("{k} = {v}")).collect();
                format!("- `{m}`: {}", kv.join(", "))
            })
        })
        .collect();
    if !points.is_empty() {
        let _ = writeln!(md, "Sweep points:\n\n{}\n", points.join("\n"));
    }
    let name = format!("{}-curves", sanitize(task));
    let r = plots::curves(figures.out(&name), task, &t.curves, colors);
    let _ = writeln!(
        md,
        "### Learning curves\n\nIQM over the finished seeds at every evaluation (the first at \
         env step 0, before training), with 95% bootstrap bands.\n"
    );
    figures.link(md, &name, &format!("learning curves of {task}"), r);
}

/// A task's state-visitation heat maps and generated subgoals, per method (envs with a
/// layout only: the maze's agent, TriFinger's fingertips and block). Both pages draw them.
pub(super) fn visit_sections(md: &mut String, figures: &mut Figures, merged: &Merged, task: &str) {
    let layout = merged
        .runs
        .values()
        .filter(|r| r.plan.task == task)
        .find_map(|r| r.env.as_ref().and_then(|e| e.layout.clone()));
    let Some(layout) = layout else { return };
    let stem = sanitize(task);
    let mut heat = String::new();
    let mut goals = String::new();
    let mut no_grid = vec![];
    for m in &merged.sweep.methods {
        let runs = analysis::finished(merged, task, m);
        let mstem = sanitize(m);
        let mut sum: Option<VisitGrid> = None;
        for r in &runs {
            match (&mut sum, &r.grid) {
                (_, None) => no_grid.push(r.plan.id.clone()),
                (None, Some(g)) => sum = Some(g.clone()),
                (Some(s), Some(g)) => {
                    if let Err(e) = s.merge(g) {
                        figures.errors.push(format!("{}: {e:#}", r.plan.id));
                    }
                }
            }
        }
        if let Some(grid) = sum {
            let name = format!("{stem}-{mstem}-visits");
            let from = if grid.from_env_steps > 0 {
                format!(", from env step {} on", grid.from_env_steps)
            } else {
                String::new()
            };
            let title = format!(
                "{task}: {m}: positions at every training step ({} runs, {} steps{from})",
                runs.len(),
                grid.steps
            );
            let r = plots::heatmap(figures.out(&name), &title, &layout, &grid);
            figures.link(&mut heat, &name, &format!("state visits of {m}"), r);
        }
        let episodes: Vec<&VisitLine> = runs
            .iter()
            .flat_map(|r| r.visits.iter())
            .filter(|v| v.kind == VisitKind::Episode)
            .collect();
        if episodes
            .iter()
            .any(|v| v.goal.as_ref().is_some_and(|g| g.len() >= 2))
        {
            let name = format!("{stem}-{mstem}-subgoals");
            let title = format!("{task}: {m}: goals of sampled training episodes");
            let r = plots::subgoals(figures.out(&name), &title, &layout, &episodes);
            figures.link(&mut goals, &name, &format!("subgoals of {m}"), r);
        }
    }
    if !heat.is_empty() || !no_grid.is_empty() {
        let _ = writeln!(
            md,
            "### State visitation\n\nTop-down positions of the agent (or fingertips and \
             blocks) at every training step of every env copy, summed over the finished \
             seeds: the first vs the last third of the budget, each cell's share of that \
             third's steps on one log colour scale.\n\n{heat}"
        );
        if !no_grid.is_empty() {
            let _ = writeln!(
                md,
                "Runs without a visit grid (written before runs counted every step): {}.\n",
                no_grid.join(", ")
            );
        }
    }
    if !goals.is_empty() {
        let _ = writeln!(
            md,
            "### Generated subgoals over training\n\nThe planned goal of sampled training \
             episodes, coloured by env steps.\n\n{goals}"
        );
    }
}

/// The failed runs, the unfinished ones, and the Slurm array tasks that left runs unfinished
/// (a `moc slurm` sweep: which task, how it ended).
fn run_lists(md: &mut String, merged: &Merged, dir: &Path) -> anyhow::Result<()> {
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
    let tasks = crate::rundir::submissions::task_problems(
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
    Ok(())
}
