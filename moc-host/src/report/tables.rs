//! The summary tables of an [`Analysis`] as markdown (the report and the results page share
//! them).

use std::fmt::Write as _;

use super::analysis::{AggregateGroup, Analysis, GroupTable, TaskAnalysis};
use super::rliable::Estimate;

/// What the tables' columns mean, for the top of a page.
pub const LEGEND: &str = "Each number is over seeds, from each finished run's last evaluation \
(AUC: the area under its fractional-success curve from env step 0 to the last evaluation, \
divided by the width: the mean success over training). **IQM** is the interquartile mean \
(the mean of the middle 50% of runs, rliable's `aggregate_iqm`); **mean** is the mean over \
tasks of each task's mean. Intervals in brackets are 95% percentile intervals of a stratified \
bootstrap (runs resampled with replacement within each task; 50,000 replicates for IQM and \
mean, 2,000 for P and profiles; seeded), so they never leave the metric's range. \
**P(X > ref)** is the probability that a run of X scores above a run of the reference \
(ties count half), averaged over tasks; its interval resamples both methods. **Welch** is \
Welch's two-sided t-test of the mean against the reference (difference of means and p). A \
table stands for every metric named in its heading: metrics that give the same number on \
every run are shown once.";

/// `point [low, high]` with `digits` decimals.
pub fn fmt_estimate(e: &Estimate, digits: usize) -> String {
    format!(
        "{:.d$} [{:.d$}, {:.d$}]",
        e.point,
        e.low,
        e.high,
        d = digits
    )
}

/// Decimals for a metric: 3 in [0, 1], fewer for large rewards.
pub fn digits_for(bounded: bool, values: impl Iterator<Item = f64>) -> usize {
    if bounded {
        return 3;
    }
    let max = values.map(f64::abs).fold(0.0, f64::max);
    if max >= 1000.0 {
        1
    } else if max >= 10.0 {
        2
    } else {
        3
    }
}

fn escape(s: &str) -> String {
    s.replace('|', "\\|")
}

/// The tables of one task: a heading per metric group, a row per method.
pub fn task_tables(t: &TaskAnalysis, reference: Option<&str>, heading: &str) -> String {
    let mut md = String::new();
    for table in &t.tables {
        let _ = writeln!(md, "{heading} `{}`: {}\n", t.task, table.group.title());
        md.push_str(&group_table(table, reference));
        md.push('\n');
    }
    md
}

fn group_table(table: &GroupTable, reference: Option<&str>) -> String {
    let bounded = table.group.lead().range().is_some();
    let digits = digits_for(
        bounded,
        table.rows.iter().flat_map(|r| r.scores.iter().copied()),
    );
    let mut md = String::new();
    match reference {
        Some(r) => {
            let _ = writeln!(
                md,
                "| method | finished seeds | IQM [95% CI] | mean [95% CI] | P(method > {r}) [95% CI] | Welch vs {r}: difference, p |"
            );
            let _ = writeln!(md, "|---|---|---|---|---|---|");
        }
        None => {
            let _ = writeln!(
                md,
                "| method | finished seeds | IQM [95% CI] | mean [95% CI] |"
            );
            let _ = writeln!(md, "|---|---|---|---|");
        }
    }
    for row in &table.rows {
        let est = |e: &Option<Estimate>| {
            e.as_ref()
                .map_or("n/a".to_string(), |e| fmt_estimate(e, digits))
        };
        let is_ref = reference == Some(row.method.as_str());
        let name = &row.method;
        let _ = write!(
            md,
            "| {} | {}/{} | {} | {} |",
            escape(name),
            row.seeds.len(),
            row.planned,
            est(&row.iqm),
            est(&row.mean)
        );
        if reference.is_some() {
            let poi = match &row.improvement {
                None if is_ref => "- (reference)".to_string(),
                None => "-".to_string(),
                Some(Ok(e)) => fmt_estimate(e, 2),
                Some(Err(why)) => format!("n/a ({why})"),
            };
            let welch = match &row.welch {
                None => "-".to_string(),
                Some(Ok(w)) => format!("{:+.d$}, p = {:.3}", w.difference, w.p, d = digits),
                Some(Err(why)) => format!("n/a ({why})"),
            };
            let _ = write!(md, " {} | {} |", escape(&poi), escape(&welch));
        }
        md.push('\n');
    }
    md
}

/// The tables over all tasks (one per aggregated metric group).
pub fn aggregate_tables(a: &Analysis, heading: &str) -> String {
    let mut md = String::new();
    if a.aggregate.is_empty() && a.tasks.len() > 1 {
        let _ = writeln!(
            md,
            "No two tasks ran the same methods, so nothing is aggregated over tasks: each \
             task's section below has its own tables.\n"
        );
        return md;
    }
    for g in &a.aggregate {
        let over = match tasks_named(a, g) {
            None => "All tasks".to_string(),
            Some(each) => format!("Tasks {each} (those that ran the same methods)"),
        };
        let _ = writeln!(md, "{heading} {over}: {}\n", g.group.title());
        md.push_str(&aggregate_table(g, g.tasks.len()));
        md.push('\n');
    }
    let reward_aggregated = a
        .aggregate
        .iter()
        .any(|g| g.group.0.contains(&super::claims::Metric::Reward));
    if a.tasks.len() > 1 && !reward_aggregated {
        let _ = writeln!(
            md,
            "The episode reward is not aggregated over tasks: its scale is each env's own.\n"
        );
    }
    md
}

/// The tasks of an aggregate as "`a`, `b`", or `None` when it is over all of the sweep's.
fn tasks_named(a: &Analysis, g: &AggregateGroup) -> Option<String> {
    (g.tasks.len() != a.tasks.len()).then(|| {
        let each: Vec<String> = g.tasks.iter().map(|t| format!("`{t}`")).collect();
        each.join(", ")
    })
}

/// In words, each method against the reference over all tasks, decided by the interval of
/// P(method > reference): it wins when the interval lies above 0.5, loses when it lies below,
/// and no difference is shown otherwise. One paragraph per aggregated metric group; empty
/// without a reference.
pub fn against_reference(a: &Analysis) -> String {
    let mut md = String::new();
    for g in &a.aggregate {
        let Some(reference) = g.reference.as_deref() else {
            continue;
        };
        let Some(ref_row) = g.methods.iter().find(|m| m.method == reference) else {
            continue;
        };
        let bounded = g.group.lead().range().is_some();
        let digits = digits_for(
            bounded,
            g.methods
                .iter()
                .flat_map(|m| m.matrix.iter().flatten().copied()),
        );
        let over = tasks_named(a, g).map_or("all tasks".to_string(), |t| format!("tasks {t}"));
        let _ = writeln!(
            md,
            "On {} over {over} (P(method > {reference}) with its 95% CI; IQM against \
             {reference}'s {}):\n",
            g.group.title(),
            fmt_estimate(&ref_row.iqm, digits)
        );
        for m in &g.methods {
            let Some(p) = &m.improvement else {
                continue;
            };
            let verdict = if p.low > 0.5 {
                format!("**{} beats {reference}**", m.method)
            } else if p.high < 0.5 {
                format!("**{} loses to {reference}**", m.method)
            } else {
                format!("{} is not distinguishable from {reference}", m.method)
            };
            let _ = writeln!(
                md,
                "- {verdict}: P = {}, IQM {}",
                fmt_estimate(p, 2),
                fmt_estimate(&m.iqm, digits)
            );
        }
        md.push('\n');
    }
    md
}

fn aggregate_table(g: &AggregateGroup, tasks: usize) -> String {
    let bounded = g.group.lead().range().is_some();
    let digits = digits_for(
        bounded,
        g.methods
            .iter()
            .flat_map(|m| m.matrix.iter().flatten().copied()),
    );
    let mut md = String::new();
    let poi = g
        .reference
        .as_ref()
        .map(|r| format!(" P(method > {r}) [95% CI] |"))
        .unwrap_or_default();
    let _ = writeln!(
        md,
        "| method | runs (seeds x {tasks} tasks) | IQM [95% CI] | mean [95% CI] |{poi}"
    );
    let _ = writeln!(
        md,
        "|---|---|---|---|{}",
        if g.reference.is_some() { "---|" } else { "" }
    );
    for m in &g.methods {
        let _ = write!(
            md,
            "| {} | {} x {tasks} | {} | {} |",
            escape(&m.method),
            m.seeds.len(),
            fmt_estimate(&m.iqm, digits),
            fmt_estimate(&m.mean, digits)
        );
        if g.reference.is_some() {
            let cell = m
                .improvement
                .as_ref()
                .map_or("- (reference)".to_string(), |e| fmt_estimate(e, 2));
            let _ = write!(md, " {cell} |");
        }
        md.push('\n');
    }
    for (m, why) in &g.omitted {
        let _ = writeln!(md, "\n`{m}` is left out: {why}.");
    }
    md
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn estimates_print_point_and_interval() {
        let e = Estimate {
            point: 0.5,
            low: 0.25,
            high: 0.875,
        };
        assert_eq!(fmt_estimate(&e, 3), "0.500 [0.250, 0.875]");
        assert_eq!(digits_for(false, [-1500.0, 2.0].into_iter()), 1);
        assert_eq!(digits_for(false, [-15.0].into_iter()), 2);
        assert_eq!(digits_for(true, [-1500.0].into_iter()), 3);
    }
}
