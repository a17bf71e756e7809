//! Claims and their verdicts: a claims file names, for each claim of a paper, which methods it
//! compares on which tasks and metric; the verdict is decided by confidence intervals only.
//!
//! ```text
//! "beats":    better > each of `than`   P(better > other) with its stratified bootstrap 95% CI
//!             holds          every pair's CI lies above 0.5
//!             does not hold  some pair's CI lies at or below 0.5 (the other is as good or better)
//!             inconclusive   otherwise (some CI straddles 0.5)
//! "at-least": method reaches `value`   IQM of the metric with its 95% CI
//!             holds          CI low >= value;  does not hold  CI high < value;  else inconclusive
//! ```
//!
//! The file is TOML (`moc report DIR --claims FILE`), one `[[claims]]` table each:
//! `id`, `text` (the paper's words), `kind` (`beats` or `at-least`), `method`, `than` (for
//! `beats`), `value` (for `at-least`), `tasks` (default: every task of the runs) and `metric`;
//! an optional top-level `notes` (markdown: e.g. the budgets and why) heads the results page.

use std::path::Path;

use anyhow::Context;
use serde::Deserialize;

use super::rliable::{self, Bootstrap, Estimate, Scores};

/// Which per-run number a claim compares.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Metric {
    /// Fractional success at the last evaluation.
    #[default]
    FractionalSuccess,
    /// Success rate at the last evaluation.
    SuccessRate,
    /// Normalised area under the fractional-success curve (sample efficiency).
    Auc,
    /// Mean episode reward at the last evaluation.
    Reward,
}

impl Metric {
    /// Every metric, in the order of the report's tables.
    pub const ALL: [Metric; 4] = [
        Self::FractionalSuccess,
        Self::SuccessRate,
        Self::Reward,
        Self::Auc,
    ];

    /// The column name used in tables.
    pub fn name(self) -> &'static str {
        match self {
            Self::FractionalSuccess => "final fractional success",
            Self::SuccessRate => "final success rate",
            Self::Auc => "AUC of fractional success",
            Self::Reward => "final episode reward",
        }
    }

    /// The metric's name in a claims file and in `report.json`.
    pub fn key(self) -> &'static str {
        match self {
            Self::FractionalSuccess => "fractional_success",
            Self::SuccessRate => "success_rate",
            Self::Auc => "auc",
            Self::Reward => "reward",
        }
    }

    /// The interval every score of the metric lies in, if it is bounded (the episode reward
    /// is not: its scale is the env's).
    pub fn range(self) -> Option<(f64, f64)> {
        match self {
            Self::FractionalSuccess | Self::SuccessRate | Self::Auc => Some((0.0, 1.0)),
            Self::Reward => None,
        }
    }

    /// The metric at one evaluation (`None` for the AUC, which is over the whole curve).
    pub fn of_row(self, row: &crate::train::EvalRow) -> Option<f64> {
        match self {
            Self::FractionalSuccess => Some(row.fractional_success),
            Self::SuccessRate => Some(row.success_rate),
            Self::Reward => Some(row.mean_episode_reward),
            Self::Auc => None,
        }
    }

    /// What the metric measures at one evaluation, for a learning curve's axis.
    pub fn curve_name(self) -> &'static str {
        match self {
            Self::FractionalSuccess => "fractional success",
            Self::SuccessRate => "success rate",
            Self::Reward => "mean episode reward",
            Self::Auc => "AUC of fractional success",
        }
    }
}

/// What a claim asserts.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Kind {
    /// `method` scores above every method of `than`.
    Beats,
    /// `method` reaches at least `value`.
    AtLeast,
}

/// One claim of the paper.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Claim {
    /// Short id, e.g. `"1"` or `"2a"`.
    pub id: String,
    /// The claim in the paper's words.
    pub text: String,
    /// `beats` or `at-least`.
    pub kind: Kind,
    /// The method the claim is about.
    pub method: String,
    /// The methods it must beat (`beats`).
    #[serde(default)]
    pub than: Vec<String>,
    /// The level it must reach (`at-least`).
    pub value: Option<f64>,
    /// Tasks the claim is judged on (default: all).
    #[serde(default)]
    pub tasks: Vec<String>,
    /// The metric compared.
    #[serde(default)]
    pub metric: Metric,
}

/// A claims file.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClaimsFile {
    /// Markdown for the top of the results page.
    #[serde(default)]
    pub notes: Option<String>,
    /// The claims.
    pub claims: Vec<Claim>,
}

/// Reads and checks a claims file; errors name the file and field.
pub fn read_claims(path: &Path) -> anyhow::Result<Vec<Claim>> {
    Ok(read_claims_file(path)?.claims)
}

/// Reads and checks a claims file with its notes; errors name the file and field.
pub fn read_claims_file(path: &Path) -> anyhow::Result<ClaimsFile> {
    let text = std::fs::read_to_string(path).with_context(|| format!("{}", path.display()))?;
    let de = toml::Deserializer::parse(&text).with_context(|| format!("{}", path.display()))?;
    let file: ClaimsFile = serde_path_to_error::deserialize(de)
        .map_err(|e| anyhow::anyhow!("{}: {}: {}", path.display(), e.path(), e.inner()))?;
    for (i, c) in file.claims.iter().enumerate() {
        let at = format!("{}: claims[{i}] (id {})", path.display(), c.id);
        match c.kind {
            Kind::Beats => anyhow::ensure!(
                !c.than.is_empty() && c.value.is_none(),
                "{at}: kind `beats` needs `than` (a list of methods) and no `value`"
            ),
            Kind::AtLeast => anyhow::ensure!(
                c.than.is_empty() && c.value.is_some_and(f64::is_finite),
                "{at}: kind `at-least` needs a finite `value` and no `than`"
            ),
        }
        if let Some(j) = file.claims[..i].iter().position(|d| d.id == c.id) {
            anyhow::bail!(
                "{at}: the id is also claims[{j}]'s (ids name the figures: make them unique)"
            );
        }
    }
    Ok(file)
}

/// The verdict of a claim.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Verdict {
    /// The intervals support the claim.
    Holds,
    /// The intervals contradict the claim.
    DoesNotHold,
    /// The intervals cannot decide.
    Inconclusive,
}

impl Verdict {
    /// As written in the results page.
    pub fn label(self) -> &'static str {
        match self {
            Self::Holds => "holds",
            Self::DoesNotHold => "does not hold",
            Self::Inconclusive => "inconclusive",
        }
    }
}

/// The evidence for one comparison of a claim.
#[derive(Clone, Debug, PartialEq)]
pub struct Evidence {
    /// The other method (`beats`), or empty (`at-least`).
    pub against: String,
    /// P(method > against) (`beats`) or the IQM of the metric (`at-least`).
    pub estimate: Estimate,
}

/// A judged claim.
#[derive(Clone, Debug, PartialEq)]
pub struct Judged {
    /// The claim.
    pub claim: Claim,
    /// The tasks it was judged on.
    pub tasks: Vec<String>,
    /// The verdict.
    pub verdict: Verdict,
    /// One entry per compared method (`beats`) or one (`at-least`).
    pub evidence: Vec<Evidence>,
}

/// Per-run scores of `(method, task, metric)`, `None` when the method did not run the task.
pub type ScoreLookup<'a> = &'a dyn Fn(&str, &str, Metric) -> Option<Vec<f64>>;

/// Judges `claim` with per-run scores from `scores(method, task, metric)` (`None` when the
/// method did not run that task). An error names a method or task without runs.
pub fn judge(
    claim: &Claim,
    all_tasks: &[String],
    scores: ScoreLookup,
    bootstrap: &Bootstrap,
) -> anyhow::Result<Judged> {
    let tasks = if claim.tasks.is_empty() {
        all_tasks.to_vec()
    } else {
        claim.tasks.clone()
    };
    let matrix = |method: &str| -> anyhow::Result<Scores> {
        let columns = tasks
            .iter()
            .map(|t| {
                scores(method, t, claim.metric)
                    .filter(|v| !v.is_empty())
                    .ok_or_else(|| {
                        anyhow::anyhow!(
                            "claim {}: method `{method}` has no finished run on task `{t}`",
                            claim.id
                        )
                    })
            })
            .collect::<anyhow::Result<Vec<_>>>()?;
        Scores::new(columns).with_context(|| format!("claim {}", claim.id))
    };
    let subject = matrix(&claim.method)?;
    let (verdict, evidence) = match claim.kind {
        Kind::Beats => {
            let mut evidence = vec![];
            for other in &claim.than {
                let estimate = bootstrap.probability_of_improvement(&subject, &matrix(other)?)?;
                evidence.push(Evidence {
                    against: other.clone(),
                    estimate,
                });
            }
            let verdict = if evidence.iter().all(|e| e.estimate.low > 0.5) {
                Verdict::Holds
            } else if evidence.iter().any(|e| e.estimate.high <= 0.5) {
                Verdict::DoesNotHold
            } else {
                Verdict::Inconclusive
            };
            (verdict, evidence)
        }
        Kind::AtLeast => {
            let level = claim.value.expect("checked when read");
            let estimate = bootstrap.estimate(&subject, rliable::iqm);
            let verdict = if estimate.low >= level {
                Verdict::Holds
            } else if estimate.high < level {
                Verdict::DoesNotHold
            } else {
                Verdict::Inconclusive
            };
            (
                verdict,
                vec![Evidence {
                    against: String::new(),
                    estimate,
                }],
            )
        }
    };
    Ok(Judged {
        claim: claim.clone(),
        tasks,
        verdict,
        evidence,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn claim(kind: Kind, than: &[&str], value: Option<f64>) -> Claim {
        Claim {
            id: "t".into(),
            text: "test".into(),
            kind,
            method: "a".into(),
            than: than.iter().map(|s| s.to_string()).collect(),
            value,
            tasks: vec![],
            metric: Metric::FractionalSuccess,
        }
    }

    fn judged(c: &Claim, a: Vec<f64>, b: Vec<f64>) -> Judged {
        let tasks = vec!["x".to_string()];
        let lookup = move |m: &str, _: &str, _: Metric| match m {
            "a" => Some(a.clone()),
            "b" => Some(b.clone()),
            _ => None,
        };
        let bs = Bootstrap {
            reps: 2000,
            ..Bootstrap::default()
        };
        judge(c, &tasks, &lookup, &bs).unwrap()
    }

    #[test]
    fn beats_holds_only_when_the_interval_clears_one_half() {
        let c = claim(Kind::Beats, &["b"], None);
        let clear = judged(
            &c,
            vec![0.8, 0.9, 0.85, 0.95, 0.9],
            vec![0.1, 0.2, 0.15, 0.1, 0.3],
        );
        assert_eq!(clear.verdict, Verdict::Holds);
        assert_eq!(clear.evidence[0].estimate.point, 1.0);
        // Reversed: the subject is reliably worse.
        let worse = judged(
            &c,
            vec![0.1, 0.2, 0.15, 0.1, 0.3],
            vec![0.8, 0.9, 0.85, 0.95, 0.9],
        );
        assert_eq!(worse.verdict, Verdict::DoesNotHold);
        // Overlapping seeds: the interval straddles 0.5.
        let mixed = judged(
            &c,
            vec![0.2, 0.8, 0.5, 0.6, 0.3],
            vec![0.4, 0.5, 0.7, 0.2, 0.6],
        );
        assert_eq!(mixed.verdict, Verdict::Inconclusive);
        // Identical scores: not better, so the claim does not hold.
        let tie = judged(&c, vec![1.0; 5], vec![1.0; 5]);
        assert_eq!(tie.verdict, Verdict::DoesNotHold);
    }

    #[test]
    fn at_least_uses_the_iqm_interval() {
        let c = claim(Kind::AtLeast, &[], Some(0.9));
        assert_eq!(judged(&c, vec![1.0; 5], vec![]).verdict, Verdict::Holds);
        assert_eq!(
            judged(&c, vec![0.1, 0.2, 0.3, 0.2, 0.1], vec![]).verdict,
            Verdict::DoesNotHold
        );
        assert_eq!(
            judged(&c, vec![0.7, 1.0, 0.95, 0.85, 1.0], vec![]).verdict,
            Verdict::Inconclusive
        );
    }

    #[test]
    fn metric_keys_are_the_claims_file_names() {
        for m in Metric::ALL {
            let parsed: Metric =
                serde_json::from_value(serde_json::Value::String(m.key().into())).unwrap();
            assert_eq!(parsed, m);
        }
    }

    #[test]
    fn missing_runs_and_bad_files_are_errors() {
        let c = claim(Kind::Beats, &["nobody"], None);
        let lookup = |m: &str, _: &str, _: Metric| (m == "a").then(|| vec![1.0]);
        let err = judge(&c, &["x".into()], &lookup, &Bootstrap::default())
            .unwrap_err()
            .to_string();
        assert!(err.contains("`nobody`") && err.contains("`x`"), "{err}");

        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("claims.toml");
        std::fs::write(
            &p,
            "[[claims]]\nid = \"1\"\ntext = \"t\"\nkind = \"beats\"\nmethod = \"a\"\n",
        )
        .unwrap();
        let err = read_claims(&p).unwrap_err().to_string();
        assert!(err.contains("claims[0]") && err.contains("`than`"), "{err}");
        std::fs::write(
            &p,
            "[[claims]]\nid = \"1\"\ntext = \"t\"\nkind = \"beat\"\nmethod = \"a\"\n",
        )
        .unwrap();
        let err = read_claims(&p).unwrap_err().to_string();
        assert!(
            err.contains("claims[0].kind") && err.contains("at-least"),
            "{err}"
        );
    }
}
