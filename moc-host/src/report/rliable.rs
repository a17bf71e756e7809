//! Aggregate statistics after Agarwal et al. 2021, "Deep RL at the edge of the statistical
//! precipice" (the `rliable` library, whose definitions these follow one to one):
//!
//! ```text
//! scores S: runs x tasks (one matrix per method; runs = seeds)
//! IQM(S)          = trim_mean(S, 0.25) over all runs and tasks    (scipy's trim_mean)
//! mean(S)         = mean over tasks of the per-task mean
//! P(X > Y)        = mean over tasks m of U_m / (n_x n_y),  U_m = #{x > y} + #{x = y} / 2
//!                   (Mann-Whitney U per task; 0.5 where both columns are equal)
//! profile(tau)    = fraction of all runs with a score > tau     (run-score distribution)
//! CI              = percentile interval of the statistic over stratified bootstrap
//!                   replicates: runs resampled with replacement within each task
//!                   (independently for X and Y in P(X > Y))
//! ```
//!
//! A percentile interval of a mean or an IQM never leaves `[min, max]` of the scores, so a
//! success rate's interval stays inside `[0, 1]` (unlike a Student-t interval on 2 seeds).
//! Every bootstrap is seeded: the same scores give the same report.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Scores of one method: `runs x tasks`, stored task-major (`columns[task][run]`); every task
/// has at least one run (tasks may have different run counts, as after a failed run).
#[derive(Clone, Debug, PartialEq)]
pub struct Scores {
    columns: Vec<Vec<f64>>,
}

impl Scores {
    /// Scores from per-task columns of per-run values; an error for no task, an empty task or
    /// a non-finite score.
    pub fn new(columns: Vec<Vec<f64>>) -> anyhow::Result<Self> {
        anyhow::ensure!(!columns.is_empty(), "scores: no task");
        for (t, c) in columns.iter().enumerate() {
            anyhow::ensure!(!c.is_empty(), "scores: task {t} has no run");
            if let Some(v) = c.iter().find(|v| !v.is_finite()) {
                anyhow::bail!("scores: task {t} has a non-finite score {v}");
            }
        }
        Ok(Self { columns })
    }

    /// Scores of a single task.
    pub fn single(runs: Vec<f64>) -> anyhow::Result<Self> {
        Self::new(vec![runs])
    }

    /// Per-task columns.
    pub fn columns(&self) -> &[Vec<f64>] {
        &self.columns
    }

    /// Number of tasks.
    pub fn tasks(&self) -> usize {
        self.columns.len()
    }

    fn all(&self) -> impl Iterator<Item = f64> + '_ {
        self.columns.iter().flatten().copied()
    }

    /// One stratified bootstrap replicate: every task's runs resampled with replacement.
    fn resample(&self, rng: &mut ChaCha8Rng) -> Scores {
        let columns = self
            .columns
            .iter()
            .map(|c| {
                (0..c.len())
                    .map(|_| c[rng.random_range(0..c.len())])
                    .collect()
            })
            .collect();
        Scores { columns }
    }
}

/// scipy's `trim_mean(x, 0.25)`: the mean of the values left after cutting `floor(n / 4)`
/// from each end of the sorted values.
pub fn trim_mean_quarter(values: &mut [f64]) -> f64 {
    values.sort_by(f64::total_cmp);
    let cut = values.len() / 4;
    let kept = &values[cut..values.len() - cut];
    kept.iter().sum::<f64>() / kept.len() as f64
}

/// The interquartile mean over all runs and tasks (`rliable.metrics.aggregate_iqm`).
pub fn iqm(s: &Scores) -> f64 {
    trim_mean_quarter(&mut s.all().collect::<Vec<_>>())
}

/// The mean over tasks of each task's mean (`rliable.metrics.aggregate_mean`).
pub fn mean(s: &Scores) -> f64 {
    let per_task = s
        .columns
        .iter()
        .map(|c| c.iter().sum::<f64>() / c.len() as f64);
    per_task.sum::<f64>() / s.tasks() as f64
}

/// Probability that a run of X scores above a run of Y, averaged over tasks
/// (`rliable.metrics.probability_of_improvement`); an error when the task counts differ.
pub fn probability_of_improvement(x: &Scores, y: &Scores) -> anyhow::Result<f64> {
    anyhow::ensure!(
        x.tasks() == y.tasks(),
        "probability of improvement: {} tasks vs {}",
        x.tasks(),
        y.tasks()
    );
    let per_task = x.columns.iter().zip(&y.columns).map(|(cx, cy)| {
        if cx == cy {
            return 0.5;
        }
        let mut u = 0.0;
        for a in cx {
            for b in cy {
                u += if a > b {
                    1.0
                } else if a == b {
                    0.5
                } else {
                    0.0
                };
            }
        }
        u / (cx.len() * cy.len()) as f64
    });
    Ok(per_task.sum::<f64>() / x.tasks() as f64)
}

/// Fraction of all runs (every task) with a score above `tau`
/// (`rliable.metrics`' run-score distribution, the performance profile at `tau`).
pub fn run_score_fraction(s: &Scores, tau: f64) -> f64 {
    let (above, n) = s.all().fold((0usize, 0usize), |(a, n), v| {
        (a + (v > tau) as usize, n + 1)
    });
    above as f64 / n as f64
}

/// A point estimate with its percentile bootstrap interval.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Estimate {
    /// The statistic on the observed scores.
    pub point: f64,
    /// Lower end of the interval.
    pub low: f64,
    /// Upper end of the interval.
    pub high: f64,
}

/// Bootstrap settings: replicates, interval size, seed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bootstrap {
    /// Number of replicates (rliable's default for point metrics: 50,000).
    pub reps: usize,
    /// Interval size, e.g. 0.95.
    pub size: f64,
    /// Seed of the resampling.
    pub seed: u64,
}

impl Default for Bootstrap {
    fn default() -> Self {
        Self {
            reps: 50_000,
            size: 0.95,
            seed: 0,
        }
    }
}

/// numpy's default `percentile` (linear interpolation between order statistics), `q` in [0, 1].
pub fn percentile(sorted: &[f64], q: f64) -> f64 {
    let pos = q * (sorted.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

fn interval(point: f64, mut replicates: Vec<f64>, size: f64) -> Estimate {
    replicates.sort_by(f64::total_cmp);
    let alpha = 1.0 - size;
    Estimate {
        point,
        low: percentile(&replicates, alpha / 2.0),
        high: percentile(&replicates, 1.0 - alpha / 2.0),
    }
}

impl Bootstrap {
    /// `statistic` on `s` with its stratified bootstrap interval.
    pub fn estimate(&self, s: &Scores, statistic: impl Fn(&Scores) -> f64) -> Estimate {
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        let replicates = (0..self.reps)
            .map(|_| statistic(&s.resample(&mut rng)))
            .collect();
        interval(statistic(s), replicates, self.size)
    }

    /// P(X > Y) with its interval (X and Y resampled independently, each stratified by task).
    pub fn probability_of_improvement(&self, x: &Scores, y: &Scores) -> anyhow::Result<Estimate> {
        let point = probability_of_improvement(x, y)?;
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        let replicates = (0..self.reps)
            .map(|_| {
                let (rx, ry) = (x.resample(&mut rng), y.resample(&mut rng));
                probability_of_improvement(&rx, &ry).expect("same task count")
            })
            .collect();
        Ok(interval(point, replicates, self.size))
    }

    /// The performance profile at every `tau`, each with its interval.
    pub fn profile(&self, s: &Scores, taus: &[f64]) -> Vec<Estimate> {
        taus.iter()
            .map(|&tau| self.estimate(s, |r| run_score_fraction(r, tau)))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn quick(seed: u64) -> Bootstrap {
        Bootstrap {
            reps: 4000,
            size: 0.95,
            seed,
        }
    }

    #[test]
    fn iqm_is_scipys_trim_mean() {
        // scipy.stats.trim_mean([1..8], 0.25): cut 2 each side -> mean(3, 4, 5, 6) = 4.5.
        let s = Scores::single((1..=8).map(f64::from).collect()).unwrap();
        assert_eq!(iqm(&s), 4.5);
        // n = 5: cut 1 each side; an outlier does not move it (the mean would).
        let s = Scores::single(vec![0.0, 1.0, 2.0, 3.0, 100.0]).unwrap();
        assert_eq!(iqm(&s), 2.0);
        assert_eq!(mean(&s), 21.2);
        // Over tasks: flattened, as rliable's axis=None.
        let s = Scores::new(vec![vec![1.0, 2.0], vec![3.0, 4.0]]).unwrap();
        assert_eq!(iqm(&s), 2.5);
    }

    #[test]
    fn probability_of_improvement_counts_pairs_and_ties() {
        let x = Scores::single(vec![1.0, 2.0, 3.0]).unwrap();
        let y = Scores::single(vec![2.0, 2.0]).unwrap();
        // Pairs: (1,2)x2 lose, (2,2)x2 ties, (3,2)x2 win: (2 + 1) / 6.
        assert_eq!(probability_of_improvement(&x, &y).unwrap(), 0.5);
        let better = Scores::single(vec![5.0, 6.0]).unwrap();
        assert_eq!(probability_of_improvement(&better, &y).unwrap(), 1.0);
        assert_eq!(probability_of_improvement(&y, &better).unwrap(), 0.0);
        let two = Scores::new(vec![vec![1.0], vec![1.0]]).unwrap();
        assert!(probability_of_improvement(&x, &two).is_err());
    }

    #[test]
    fn intervals_stay_inside_the_scores_and_cover_the_point() {
        // Two seeds of a success rate: a t interval would leave [0, 1]; this one cannot.
        let s = Scores::single(vec![0.0, 1.0]).unwrap();
        let e = quick(1).estimate(&s, mean);
        assert!(e.low >= 0.0 && e.high <= 1.0, "{e:?}");
        assert!(e.low <= e.point && e.point <= e.high);
        assert_eq!((e.low, e.high), (0.0, 1.0));
        // A constant column has a zero-width interval.
        let c = Scores::single(vec![0.75; 5]).unwrap();
        let e = quick(2).estimate(&c, iqm);
        assert_eq!((e.low, e.point, e.high), (0.75, 0.75, 0.75));
    }

    #[test]
    fn stratified_resampling_never_mixes_tasks() {
        // Task 0 scores are all 0, task 1 all 10: a stratified replicate keeps one of each per
        // run, so its mean is always 5 (a pooled resample would vary).
        let s = Scores::new(vec![vec![0.0; 4], vec![10.0; 4]]).unwrap();
        let e = quick(3).estimate(&s, mean);
        assert_eq!((e.low, e.high), (5.0, 5.0));
    }

    #[test]
    fn bootstrap_is_seeded() {
        let s = Scores::single((0..30).map(|i| ((i * 37 % 30) as f64).sqrt()).collect()).unwrap();
        assert_eq!(quick(7).estimate(&s, iqm), quick(7).estimate(&s, iqm));
        assert_ne!(quick(7).estimate(&s, iqm), quick(8).estimate(&s, iqm));
    }

    #[test]
    fn profile_is_a_decreasing_run_fraction() {
        let s = Scores::single(vec![0.0, 0.25, 0.5, 1.0]).unwrap();
        let p = quick(0).profile(&s, &[-0.1, 0.2, 0.5, 1.0]);
        let points: Vec<f64> = p.iter().map(|e| e.point).collect();
        assert_eq!(points, vec![1.0, 0.75, 0.25, 0.0]);
    }

    #[test]
    fn numpy_percentile_interpolates() {
        let v = [1.0, 2.0, 3.0, 4.0];
        assert_eq!(percentile(&v, 0.0), 1.0);
        assert_eq!(percentile(&v, 1.0), 4.0);
        assert_eq!(percentile(&v, 0.5), 2.5);
        assert!((percentile(&v, 0.025) - 1.075).abs() < 1e-12);
    }

    /// rliable 1.2's own estimates on the same score matrices (the fixture was written by
    /// `benches/rliable/rliable_estimates.py tests/fixtures/rliable/scores.json`): point
    /// estimates agree exactly, interval ends within the bootstrap's Monte Carlo error: rliable
    /// run with seed 0 and seed 1 on these matrices differs by up to 0.0203 (P(X > Y) on 5
    /// runs is a lattice of step 0.02), so the tolerance is 0.025.
    #[test]
    fn agrees_with_rliable_on_its_fixture() {
        let scores: serde_json::Value =
            serde_json::from_str(include_str!("../../../tests/fixtures/rliable/scores.json"))
                .unwrap();
        let theirs: serde_json::Value =
            serde_json::from_str(include_str!("../../../tests/fixtures/rliable/rliable.json"))
                .unwrap();
        let matrix = |name: &str| {
            let rows: Vec<Vec<f64>> =
                serde_json::from_value(scores["methods"][name].clone()).unwrap();
            let tasks = rows[0].len();
            Scores::new(
                (0..tasks)
                    .map(|t| rows.iter().map(|r| r[t]).collect())
                    .collect(),
            )
            .unwrap()
        };
        let triple =
            |v: &serde_json::Value| -> [f64; 3] { serde_json::from_value(v.clone()).unwrap() };
        let close = |ours: Estimate, theirs: [f64; 3], what: &str| {
            assert!(
                (ours.point - theirs[0]).abs() < 1e-9,
                "{what}: {ours:?} vs {theirs:?}"
            );
            assert!(
                (ours.low - theirs[1]).abs() <= 0.025,
                "{what}: {ours:?} vs {theirs:?}"
            );
            assert!(
                (ours.high - theirs[2]).abs() <= 0.025,
                "{what}: {ours:?} vs {theirs:?}"
            );
        };
        let taus: Vec<f64> = serde_json::from_value(scores["taus"].clone()).unwrap();
        let reference = matrix("ppo");
        let points = Bootstrap {
            reps: 50_000,
            ..Bootstrap::default()
        };
        let pairs = Bootstrap {
            reps: 2_000,
            ..Bootstrap::default()
        };
        for name in ["ppo", "moc", "alp-gmm", "goal-gan"] {
            let s = matrix(name);
            let t = &theirs[name];
            close(
                points.estimate(&s, iqm),
                triple(&t["iqm"]),
                &format!("{name} iqm"),
            );
            close(
                points.estimate(&s, mean),
                triple(&t["mean"]),
                &format!("{name} mean"),
            );
            if name != "ppo" {
                let poi = pairs.probability_of_improvement(&s, &reference).unwrap();
                close(
                    poi,
                    triple(&t["probability_of_improvement"]),
                    &format!("{name} P(>ppo)"),
                );
            }
            for (i, e) in pairs.profile(&s, &taus).into_iter().enumerate() {
                close(e, triple(&t["profile"][i]), &format!("{name} profile[{i}]"));
            }
        }
    }
}
