//! The numbers of a report, computed once from the merged runs: the markdown tables,
//! `report.json`, the plots and the results page are all drawn from an [`Analysis`].
//!
//! ```text
//! score of a run      its Finals: last evaluation's fractional success, success rate and
//!                     mean episode reward; AUC = area under the fractional-success curve
//!                     from env step 0 to the last evaluation / its width
//! metric groups       metrics whose scores are equal on every run in scope are one group,
//!                     shown once and named by all of them (point maze: fractional success
//!                     = success rate = episode reward, the sparse reward is the success)
//! per task            per method: IQM and mean of its finished seeds, each with a 95%
//!                     percentile bootstrap interval; P(method > reference) with its interval
//!                     (runs of the two resampled independently); Welch's t-test of the means
//! all tasks           runs x tasks matrices of the seeds finished on every task (rliable's
//!                     layout), IQM / mean / P(method > reference) over tasks (stratified
//!                     bootstrap: runs resampled within each task), performance profiles
//! learning curves     per evaluation step present in every finished seed: IQM over seeds
//!                     with a 95% bootstrap interval
//! ```

use std::collections::BTreeSet;

use super::claims::Metric;
use super::rliable::{self, Bootstrap, Estimate, Scores};
use super::stats::{self, Welch};
use super::{Finals, Merged, RunData};

/// How the report's intervals are computed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Settings {
    /// IQM and mean (rliable's default: 50,000 replicates).
    pub points: Bootstrap,
    /// P(X > Y), performance profiles and learning curves (rliable's default: 2,000).
    pub pairs: Bootstrap,
    /// Thresholds of a performance profile.
    pub taus: usize,
}

impl Default for Settings {
    fn default() -> Self {
        Self {
            points: Bootstrap::default(),
            pairs: Bootstrap {
                reps: 2_000,
                ..Bootstrap::default()
            },
            taus: 51,
        }
    }
}

/// Metrics that score every run in scope identically, shown once (the first names it).
#[derive(Clone, Debug, PartialEq)]
pub struct MetricGroup(pub Vec<Metric>);

impl MetricGroup {
    /// The metric the group's numbers are computed from.
    pub fn lead(&self) -> Metric {
        self.0[0]
    }

    /// Every metric's name, joined by ` = `.
    pub fn title(&self) -> String {
        self.0
            .iter()
            .map(|m| m.name())
            .collect::<Vec<_>>()
            .join(" = ")
    }

    /// Every metric's key.
    pub fn keys(&self) -> Vec<&'static str> {
        self.0.iter().map(|m| m.key()).collect()
    }
}

/// Groups `keys` whose value vectors are equal (every value, in order), in the order of
/// first appearance. An empty vector matches nothing: without runs, nothing is merged.
pub fn group_identical<K: Copy>(keys: &[K], values: impl Fn(K) -> Vec<f64>) -> Vec<Vec<K>> {
    let vals: Vec<Vec<f64>> = keys.iter().map(|&k| values(k)).collect();
    let mut groups: Vec<(Vec<K>, usize)> = vec![];
    for (i, &k) in keys.iter().enumerate() {
        let same = groups
            .iter_mut()
            .find(|(_, first)| !vals[i].is_empty() && vals[*first] == vals[i]);
        match same {
            Some((g, _)) => g.push(k),
            None => groups.push((vec![k], i)),
        }
    }
    groups.into_iter().map(|(g, _)| g).collect()
}

/// The metric groups of `finals` (every metric of [`Metric::ALL`] in one group).
pub fn metric_groups(finals: &[Finals]) -> Vec<MetricGroup> {
    group_identical(&Metric::ALL, |m| finals.iter().map(|f| f.get(m)).collect())
        .into_iter()
        .map(MetricGroup)
        .collect()
}

/// One method's line of a per-task table.
#[derive(Clone, Debug, PartialEq)]
pub struct MethodRow {
    /// The method.
    pub method: String,
    /// Runs planned (seeds).
    pub planned: usize,
    /// Seeds of the finished runs, ascending.
    pub seeds: Vec<u64>,
    /// Their scores, in seed order.
    pub scores: Vec<f64>,
    /// IQM with its interval (`None` without a finished run).
    pub iqm: Option<Estimate>,
    /// Mean with its interval.
    pub mean: Option<Estimate>,
    /// P(method > reference) with its interval; `None` for the reference itself or without
    /// one, an error saying why it cannot be computed.
    pub improvement: Option<Result<Estimate, String>>,
    /// Welch's t-test of the method against the reference (`None` as for `improvement`).
    pub welch: Option<Result<Welch, String>>,
}

/// A per-task table of one metric group.
#[derive(Clone, Debug, PartialEq)]
pub struct GroupTable {
    /// The metrics it stands for.
    pub group: MetricGroup,
    /// One row per method, in sweep order.
    pub rows: Vec<MethodRow>,
}

/// A point of a learning curve: env steps and the IQM over seeds with its interval.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CurvePoint {
    /// Env steps of training at the evaluation.
    pub env_steps: u64,
    /// IQM over seeds with its 95% interval.
    pub estimate: Estimate,
}

/// One method's learning curve.
#[derive(Clone, Debug, PartialEq)]
pub struct MethodCurve {
    /// The method.
    pub method: String,
    /// Finished seeds it is over.
    pub seeds: usize,
    /// The evaluations present in every one of them, by env steps.
    pub points: Vec<CurvePoint>,
}

/// The learning curves of a task for a group of per-evaluation metrics equal on every
/// evaluation of every run of the task.
#[derive(Clone, Debug, PartialEq)]
pub struct CurveGroup {
    /// The metrics (the first is plotted).
    pub metrics: Vec<Metric>,
    /// One curve per method with finished runs.
    pub methods: Vec<MethodCurve>,
}

impl CurveGroup {
    /// Every metric's per-evaluation name, joined by ` = `.
    pub fn title(&self) -> String {
        self.metrics
            .iter()
            .map(|m| m.curve_name())
            .collect::<Vec<_>>()
            .join(" = ")
    }
}

/// Everything about one task.
#[derive(Clone, Debug, PartialEq)]
pub struct TaskAnalysis {
    /// The task label.
    pub task: String,
    /// One table per metric group (groups over this task's finished runs).
    pub tables: Vec<GroupTable>,
    /// Learning curves per group of per-evaluation metrics.
    pub curves: Vec<CurveGroup>,
}

/// A method's numbers over all tasks.
#[derive(Clone, Debug, PartialEq)]
pub struct AggregateMethod {
    /// The method.
    pub method: String,
    /// The seeds finished on every task (the matrix's rows).
    pub seeds: Vec<u64>,
    /// Scores, runs x tasks (rliable's layout).
    pub matrix: Vec<Vec<f64>>,
    /// IQM over all runs and tasks.
    pub iqm: Estimate,
    /// Mean over tasks of the per-task mean.
    pub mean: Estimate,
    /// P(method > reference) averaged over tasks (`None` for the reference or without one).
    pub improvement: Option<Estimate>,
    /// Fraction of runs scoring above each of the group's `taus`.
    pub profile: Vec<Estimate>,
}

/// One metric group over all tasks.
#[derive(Clone, Debug, PartialEq)]
pub struct AggregateGroup {
    /// The metrics it stands for (groups over every finished run of the sweep).
    pub group: MetricGroup,
    /// The tasks it aggregates over (all of the sweep's, unless tasks plan different methods).
    pub tasks: Vec<String>,
    /// The reference, if it has a matrix.
    pub reference: Option<String>,
    /// Profile thresholds: the metric's range (or the scores' span, unbounded) in equal steps.
    pub taus: Vec<f64>,
    /// Methods with at least one seed finished on every task.
    pub methods: Vec<AggregateMethod>,
    /// Methods left out, with why.
    pub omitted: Vec<(String, String)>,
}

/// The report's numbers.
#[derive(Clone, Debug, PartialEq)]
pub struct Analysis {
    /// The sweep's reference method.
    pub reference: Option<String>,
    /// Task labels, in sweep order.
    pub tasks: Vec<String>,
    /// Per task.
    pub per_task: Vec<TaskAnalysis>,
    /// Over all tasks: the groups of bounded metrics (and, on one task, the reward's too: an
    /// unnormalised reward is not comparable across tasks).
    pub aggregate: Vec<AggregateGroup>,
}

/// The finished runs of `method` on `task`, by seed.
pub fn finished<'a>(merged: &'a Merged, task: &str, method: &str) -> Vec<&'a RunData> {
    let mut runs: Vec<&RunData> = merged
        .runs
        .values()
        .filter(|r| r.plan.task == task && r.plan.method == method && r.finished())
        .collect();
    runs.sort_by_key(|r| r.plan.seed);
    runs
}

fn planned(merged: &Merged, task: &str, method: &str) -> usize {
    merged
        .runs
        .values()
        .filter(|r| r.plan.task == task && r.plan.method == method)
        .count()
}

/// The scores of `method` on `task` for `metric` (finished runs, by seed).
pub fn scores(merged: &Merged, task: &str, method: &str, metric: Metric) -> Vec<f64> {
    finished(merged, task, method)
        .iter()
        .filter_map(|r| r.finals())
        .map(|f| f.get(metric))
        .collect()
}

/// Computes the report's numbers.
pub fn analyse(merged: &Merged, settings: &Settings) -> Analysis {
    let sweep = &merged.sweep;
    let per_task = sweep
        .tasks
        .iter()
        .map(|t| analyse_task(merged, t, settings))
        .collect();
    let tasks = aggregated_tasks(merged);
    let all_finals: Vec<Finals> = merged
        .runs
        .values()
        .filter(|r| tasks.contains(&r.plan.task))
        .filter_map(|r| r.finals())
        .collect();
    // No tasks to aggregate: no groups (metric_groups of no runs would give vacuous ones).
    let aggregate = if tasks.is_empty() {
        vec![]
    } else {
        metric_groups(&all_finals)
            .into_iter()
            .filter(|g| g.lead().range().is_some() || tasks.len() == 1)
            .map(|g| aggregate_group(merged, g, settings, &tasks))
            .collect()
    };
    Analysis {
        reference: sweep.reference.clone(),
        tasks: sweep.tasks.clone(),
        per_task,
        aggregate,
    }
}

/// The tasks the all-tasks tables aggregate over: every task when all plan the same methods;
/// otherwise (per-task method sets) the largest set of two or more tasks that plan the same
/// methods (the first such set on a tie), or none.
fn aggregated_tasks(merged: &Merged) -> Vec<String> {
    let sweep = &merged.sweep;
    let planned_set = |t: &str| -> Vec<&String> {
        sweep
            .methods
            .iter()
            .filter(|m| planned(merged, t, m) > 0)
            .collect()
    };
    let mut groups: Vec<(Vec<&String>, Vec<String>)> = vec![];
    for t in &sweep.tasks {
        let set = planned_set(t);
        match groups.iter_mut().find(|(s, _)| *s == set) {
            Some((_, tasks)) => tasks.push(t.clone()),
            None => groups.push((set, vec![t.clone()])),
        }
    }
    if groups.len() <= 1 {
        return sweep.tasks.clone();
    }
    let largest = groups.iter().map(|(_, t)| t.len()).max().unwrap_or(0);
    groups
        .into_iter()
        .find(|(_, t)| t.len() == largest && largest >= 2)
        .map(|(_, t)| t)
        .unwrap_or_default()
}

fn analyse_task(merged: &Merged, task: &str, settings: &Settings) -> TaskAnalysis {
    let sweep = &merged.sweep;
    let task_finals: Vec<Finals> = merged
        .runs
        .values()
        .filter(|r| r.plan.task == task)
        .filter_map(|r| r.finals())
        .collect();
    let tables = metric_groups(&task_finals)
        .into_iter()
        .map(|group| {
            let metric = group.lead();
            let reference_scores = sweep
                .reference
                .as_ref()
                .map(|r| scores(merged, task, r, metric));
            let rows = sweep
                .methods
                .iter()
                .filter(|m| planned(merged, task, m) > 0)
                .map(|m| {
                    let runs = finished(merged, task, m);
                    let seeds: Vec<u64> = runs.iter().map(|r| r.plan.seed).collect();
                    let s = scores(merged, task, m, metric);
                    let single = Scores::single(s.clone()).ok();
                    let iqm = single
                        .as_ref()
                        .map(|x| settings.points.estimate(x, rliable::iqm));
                    let mean = single
                        .as_ref()
                        .map(|x| settings.points.estimate(x, rliable::mean));
                    let against = reference_scores
                        .as_ref()
                        .filter(|_| sweep.reference.as_deref() != Some(m.as_str()));
                    let improvement = against.map(|r| {
                        let (x, y) = (Scores::single(s.clone()), Scores::single(r.clone()));
                        match (x, y) {
                            (Ok(x), Ok(y)) => settings
                                .pairs
                                .probability_of_improvement(&x, &y)
                                .map_err(|e| e.to_string()),
                            (Err(_), _) => Err("no finished run".to_string()),
                            (_, Err(_)) => Err("the reference has no finished run".to_string()),
                        }
                    });
                    let welch = against.map(|r| stats::welch(&s, r).map_err(str::to_string));
                    MethodRow {
                        method: m.clone(),
                        planned: planned(merged, task, m),
                        seeds,
                        scores: s,
                        iqm,
                        mean,
                        improvement,
                        welch,
                    }
                })
                .collect();
            GroupTable { group, rows }
        })
        .collect();
    TaskAnalysis {
        task: task.to_string(),
        tables,
        curves: curves(merged, task, settings),
    }
}

fn curves(merged: &Merged, task: &str, settings: &Settings) -> Vec<CurveGroup> {
    let runs: Vec<&RunData> = merged
        .runs
        .values()
        .filter(|r| r.plan.task == task && r.finished())
        .collect();
    let per_eval = [
        Metric::FractionalSuccess,
        Metric::SuccessRate,
        Metric::Reward,
    ];
    let groups = group_identical(&per_eval, |m| {
        runs.iter()
            .flat_map(|r| r.rows.iter().filter_map(move |row| m.of_row(row)))
            .collect()
    });
    groups
        .into_iter()
        .map(|metrics| {
            let metric = metrics[0];
            let methods = merged
                .sweep
                .methods
                .iter()
                .filter_map(|m| {
                    let seeds = finished(merged, task, m);
                    (!seeds.is_empty()).then(|| MethodCurve {
                        method: m.clone(),
                        seeds: seeds.len(),
                        points: curve(&seeds, metric, &settings.pairs),
                    })
                })
                .collect();
            CurveGroup { metrics, methods }
        })
        .collect()
}

/// IQM over seeds at every evaluation step all `seeds` have.
fn curve(seeds: &[&RunData], metric: Metric, bootstrap: &Bootstrap) -> Vec<CurvePoint> {
    let mut common: Option<BTreeSet<u64>> = None;
    for r in seeds {
        let steps: BTreeSet<u64> = r.rows.iter().map(|row| row.env_steps).collect();
        common = Some(match common {
            None => steps,
            Some(c) => c.intersection(&steps).copied().collect(),
        });
    }
    common
        .unwrap_or_default()
        .into_iter()
        .filter_map(|t| {
            let values: Vec<f64> = seeds
                .iter()
                .filter_map(|r| r.rows.iter().find(|row| row.env_steps == t))
                .filter_map(|row| metric.of_row(row))
                .collect();
            let s = Scores::single(values).ok()?;
            Some(CurvePoint {
                env_steps: t,
                estimate: bootstrap.estimate(&s, rliable::iqm),
            })
        })
        .collect()
}

fn linspace(lo: f64, hi: f64, n: usize) -> Vec<f64> {
    if n < 2 || hi <= lo {
        return vec![lo];
    }
    (0..n)
        .map(|i| lo + (hi - lo) * i as f64 / (n - 1) as f64)
        .collect()
}

/// A method's seeds and its seeds x tasks score matrix.
type ScoreMatrix = (String, Vec<u64>, Vec<Vec<f64>>);

/// Each method's score matrix over `tasks` (seeds finished on every task: rliable's matrices
/// are rectangular), and the methods left out with why; methods not planned on these tasks
/// are not part of the comparison.
fn score_matrices(
    merged: &Merged,
    metric: Metric,
    tasks: &[String],
) -> (Vec<ScoreMatrix>, Vec<(String, String)>) {
    let mut omitted = vec![];
    let mut matrices = vec![];
    for m in &merged.sweep.methods {
        if tasks.iter().any(|t| planned(merged, t, m) == 0) {
            continue;
        }
        let mut common: Option<BTreeSet<u64>> = None;
        for t in tasks {
            let seeds: BTreeSet<u64> = finished(merged, t, m).iter().map(|r| r.plan.seed).collect();
            common = Some(match common {
                None => seeds,
                Some(c) => c.intersection(&seeds).copied().collect(),
            });
        }
        let seeds: Vec<u64> = common.unwrap_or_default().into_iter().collect();
        if seeds.is_empty() {
            omitted.push((m.clone(), "no seed finished on every task".to_string()));
            continue;
        }
        let matrix: Vec<Vec<f64>> = seeds
            .iter()
            .map(|&seed| {
                tasks
                    .iter()
                    .map(|t| {
                        finished(merged, t, m)
                            .iter()
                            .find(|r| r.plan.seed == seed)
                            .and_then(|r| r.finals())
                            .map_or(f64::NAN, |f| f.get(metric))
                    })
                    .collect()
            })
            .collect();
        matrices.push((m.clone(), seeds, matrix));
    }
    (matrices, omitted)
}

fn aggregate_group(
    merged: &Merged,
    group: MetricGroup,
    settings: &Settings,
    tasks: &[String],
) -> AggregateGroup {
    let metric = group.lead();
    let (matrices, mut omitted) = score_matrices(merged, metric, tasks);
    let to_scores = |matrix: &[Vec<f64>]| {
        let tasks = matrix.first().map_or(0, Vec::len);
        Scores::new(
            (0..tasks)
                .map(|t| matrix.iter().map(|row| row[t]).collect())
                .collect(),
        )
    };
    let taus = match metric.range() {
        Some((lo, hi)) => linspace(lo, hi, settings.taus),
        None => {
            let all = matrices.iter().flat_map(|(_, _, m)| m.iter().flatten());
            let (lo, hi) = all.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
                (a.min(v), b.max(v))
            });
            if lo.is_finite() {
                linspace(lo, hi, settings.taus)
            } else {
                vec![]
            }
        }
    };
    let reference = merged
        .sweep
        .reference
        .as_ref()
        .and_then(|r| matrices.iter().find(|(m, _, _)| m == r))
        .and_then(|(m, _, matrix)| Some((m.clone(), to_scores(matrix).ok()?)));
    let mut methods = vec![];
    for (m, seeds, matrix) in matrices {
        let s = match to_scores(&matrix) {
            Ok(s) => s,
            Err(e) => {
                omitted.push((m, format!("{e:#}")));
                continue;
            }
        };
        let improvement = reference
            .as_ref()
            .filter(|(r, _)| *r != m)
            .and_then(|(_, y)| settings.pairs.probability_of_improvement(&s, y).ok());
        methods.push(AggregateMethod {
            iqm: settings.points.estimate(&s, rliable::iqm),
            mean: settings.points.estimate(&s, rliable::mean),
            improvement,
            profile: settings.pairs.profile(&s, &taus),
            method: m,
            seeds,
            matrix,
        });
    }
    AggregateGroup {
        group,
        tasks: tasks.to_vec(),
        reference: reference.map(|(r, _)| r),
        taus,
        methods,
        omitted,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identical_columns_merge_and_a_single_difference_keeps_them_apart() {
        let keys = [0usize, 1, 2, 3];
        let cols = [
            vec![1.0, 0.0, 1.0],
            vec![1.0, 0.0, 1.0],
            vec![1.0, 0.0, 0.5],
            vec![1.0, 0.0, 1.0],
        ];
        assert_eq!(
            group_identical(&keys, |k| cols[k].clone()),
            vec![vec![0, 1, 3], vec![2]]
        );
        // Equal on every run but the last: not merged.
        let cols = [vec![0.5, 0.25, 1.0], vec![0.5, 0.25, 0.9]];
        assert_eq!(
            group_identical(&[0usize, 1], |k| cols[k].clone()),
            vec![vec![0], vec![1]]
        );
        // Without runs nothing is known to be equal.
        assert_eq!(
            group_identical(&[0usize, 1], |_| vec![]),
            vec![vec![0], vec![1]]
        );
    }

    #[test]
    fn metric_groups_name_every_metric_they_stand_for() {
        let f = |x: f64, auc: f64| Finals {
            fractional_success: x,
            success_rate: x,
            reward: x,
            auc,
        };
        let groups = metric_groups(&[f(1.0, 0.4), f(0.0, 0.1)]);
        assert_eq!(groups.len(), 2);
        assert_eq!(
            groups[0].title(),
            "final fractional success = final success rate = final episode reward"
        );
        assert_eq!(groups[1].0, vec![Metric::Auc]);
        let mut g = f(1.0, 0.4);
        g.reward = 3.0;
        let groups = metric_groups(&[f(1.0, 0.4), g]);
        assert_eq!(groups.len(), 3);
        assert_eq!(groups[1].0, vec![Metric::Reward]);
    }
}
