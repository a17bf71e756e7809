//! Integration tests of `moc report`'s statistics, plots, `report.json` and results page, on
//! small sweeps run by the real runner: the test kit's fake env and fake agent (seconds), and
//! PPO on the point maze with a tiny budget. Each statistic is recomputed here from the runs'
//! own `metrics.csv` files, so a report that flips a sign, merges columns that differ, starts
//! a curve late or drops steps from a heat map fails.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

fn setup() {
    moc_host::link_builtin_plugins();
}

/// Two tasks of the fake env, a reference (`plain`, gain 5), a slow controller (gain 0.3:
/// reliably worse) and a middling one, four seeds.
const FAKE: &str = r#"
name = "fake-report"
seeds = 4
budget = 2000
n_envs = 2
eval = { every = 500, episodes = 6 }
checkpoint_every = 700
tasks = ["testkit/fake-env", { type = "testkit/fake-env", success_radius = 0.3 }]
agent = { type = "testkit/fake-agent", noise = 0.2, rollout_steps = 25 }
reference = "plain"

[[methods]]
name = "plain"

[[methods]]
name = "slow"
agent = { gain = 0.3 }

[[methods]]
name = "mid"
agent = { gain = 1.2 }
"#;

/// PPO on the point maze (U and open layouts), plain and with random goals; the sparse
/// reward makes fractional success, success rate and episode reward one number.
const MAZE: &str = r#"
name = "maze-report"
seeds = 3
budget = 3072
n_envs = 2
eval = { every = 1024, episodes = 8 }
tasks = [{ type = "point-maze", layout = "open", episode_length = 40 }, { type = "point-maze", episode_length = 40 }]
agent = { type = "ppo", n_steps = 256, batch_size = 128, n_epochs = 4, learning_rate = 1e-3 }
reference = "ppo"

[[methods]]
name = "ppo"

[[methods]]
name = "random"
teacher = { type = "random" }
"#;

/// Runs `manifest` into `dir/out` and writes the report with `--json`.
fn run_sweep(dir: &Path, manifest: &str) -> PathBuf {
    setup();
    let path = dir.join("m.toml");
    std::fs::write(&path, manifest).unwrap();
    let prepared = moc_host::runner::prepare(&path.display().to_string(), manifest, dir).unwrap();
    let out = dir.join("out");
    let summary = moc_host::runner::run_sweep(
        &prepared,
        &out,
        &moc_host::runner::RunOptions {
            jobs: 2,
            shard: None,
            resume: false,
        },
    )
    .unwrap();
    assert!(summary.failed.is_empty(), "{:?}", summary.failed);
    moc_host::report::report(&moc_host::report::ReportRequest {
        dir: out.clone(),
        json: true,
        ..Default::default()
    })
    .unwrap();
    out
}

/// A run's `metrics.csv` as rows of numbers (`env_steps, reward, fractional, success, wall`).
fn rows(out: &Path, id: &str) -> Vec<Vec<f64>> {
    let text = std::fs::read_to_string(out.join("runs").join(id).join("metrics.csv")).unwrap();
    text.lines()
        .skip(1)
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect()
}

/// The last-evaluation fractional success of every seed of `(task, method)`, by seed.
fn finals(out: &Path, task: &str, method: &str, seeds: u64, column: usize) -> Vec<f64> {
    (0..seeds)
        .map(|s| {
            let id = format!(
                "{}__{method}__s{s}",
                moc_host::runner::manifest::sanitize(task)
            );
            rows(out, &id).last().unwrap()[column]
        })
        .collect()
}

/// P(X > Y) by counting pairs (ties half), the definition.
fn pairs(x: &[f64], y: &[f64]) -> f64 {
    let mut u = 0.0;
    for a in x {
        for b in y {
            u += if a > b {
                1.0
            } else if a == b {
                0.5
            } else {
                0.0
            };
        }
    }
    u / (x.len() * y.len()) as f64
}

fn triple(v: &Value) -> [f64; 3] {
    serde_json::from_value(v.clone()).unwrap()
}

fn read_json(out: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap()
}

const TASKS: [&str; 2] = ["testkit/fake-env#0", "testkit/fake-env#1"];

#[test]
fn fake_sweep_statistics_match_the_runs_own_numbers() {
    let tmp = tempfile::tempdir().unwrap();
    let out = run_sweep(tmp.path(), FAKE);
    let doc = read_json(&out);
    // Fractional success is column 2 of metrics.csv.
    for task in TASKS {
        let plain = finals(&out, task, "plain", 4, 2);
        let slow = finals(&out, task, "slow", 4, 2);
        let table = &doc["per_task"][task]["fractional_success"];
        // One metric per table: on the fake env the metrics differ (a wrong merge fails).
        assert_eq!(
            table["stands_for"],
            serde_json::json!(["fractional_success"])
        );
        // The scores are the runs' last evaluations, by seed.
        let scores: Vec<f64> =
            serde_json::from_value(table["methods"]["slow"]["scores"].clone()).unwrap();
        assert_eq!(scores, slow);
        // P(slow > plain) is the pair count of slow above plain, not plain above slow.
        let p = triple(&table["methods"]["slow"]["probability_of_improvement"]);
        let expected = pairs(&slow, &plain);
        assert!((p[0] - expected).abs() < 1e-12, "{p:?} vs {expected}");
        assert!(
            expected < 0.2,
            "the slow controller is worse: {slow:?} vs {plain:?}"
        );
        assert!(p[1] <= p[0] && p[0] <= p[2]);
        assert!(table["methods"]["plain"]["probability_of_improvement"].is_null());
        // Mean and IQM points are the scores' (4 seeds: IQM = mean of the middle two).
        let mean = triple(&table["methods"]["slow"]["mean"]);
        assert!((mean[0] - slow.iter().sum::<f64>() / 4.0).abs() < 1e-12);
        let mut sorted = slow.clone();
        sorted.sort_by(f64::total_cmp);
        let iqm = triple(&table["methods"]["slow"]["iqm"]);
        assert!((iqm[0] - (sorted[1] + sorted[2]) / 2.0).abs() < 1e-12);
        // Intervals stay inside the scores' range (so inside [0, 1]) and hold the point.
        for m in ["plain", "slow", "mid"] {
            for key in ["iqm", "mean"] {
                let e = triple(&table["methods"][m][key]);
                assert!(
                    0.0 <= e[1] && e[1] <= e[0] && e[0] <= e[2] && e[2] <= 1.0,
                    "{m} {e:?}"
                );
            }
        }
        // Welch's difference is slow's mean minus plain's.
        let w = &table["methods"]["slow"]["welch"];
        let diff = w["difference"].as_f64().unwrap();
        let want = slow.iter().sum::<f64>() / 4.0 - plain.iter().sum::<f64>() / 4.0;
        assert!((diff - want).abs() < 1e-12, "{w}");
        // Every metric has its own table on the fake env.
        let keys: Vec<&String> = doc["per_task"][task].as_object().unwrap().keys().collect();
        assert_eq!(
            keys,
            ["auc", "fractional_success", "reward", "success_rate"]
        );
    }
    // Over tasks: P is the mean of the per-task pair counts; the matrices are runs x tasks.
    let agg = &doc["metrics"]["fractional_success"];
    assert_eq!(agg["reference"], "plain");
    let matrix: Vec<Vec<f64>> = serde_json::from_value(agg["methods"]["slow"].clone()).unwrap();
    assert_eq!(matrix.len(), 4);
    assert!(matrix.iter().all(|r| r.len() == 2));
    let expected = TASKS
        .iter()
        .map(|t| {
            pairs(
                &finals(&out, t, "slow", 4, 2),
                &finals(&out, t, "plain", 4, 2),
            )
        })
        .sum::<f64>()
        / 2.0;
    let p = triple(&agg["moc"]["slow"]["probability_of_improvement"]);
    assert!((p[0] - expected).abs() < 1e-12, "{p:?} vs {expected}");
    let all: Vec<f64> = matrix.iter().flatten().copied().collect();
    let mut sorted = all.clone();
    sorted.sort_by(f64::total_cmp);
    let iqm = triple(&agg["moc"]["slow"]["iqm"]);
    assert!((iqm[0] - sorted[2..6].iter().sum::<f64>() / 4.0).abs() < 1e-12);
    // The reward is not aggregated over tasks (its scale is each env's); the others are.
    let keys: Vec<&String> = doc["metrics"].as_object().unwrap().keys().collect();
    assert_eq!(keys, ["auc", "fractional_success", "success_rate"]);
    // The profile is a decreasing run fraction over the metric's range.
    let taus: Vec<f64> = serde_json::from_value(agg["taus"].clone()).unwrap();
    assert_eq!((taus[0], *taus.last().unwrap()), (0.0, 1.0));
    let prof: Vec<[f64; 3]> =
        serde_json::from_value(agg["moc"]["plain"]["profile"].clone()).unwrap();
    assert!(prof.windows(2).all(|w| w[1][0] <= w[0][0]));
    let above_half = all.iter().filter(|&&v| v > 0.5).count() as f64 / 8.0;
    assert!((prof[25][0] - above_half).abs() < 1e-12, "tau = 0.5");

    // Learning curves start at env step 0 (the untrained agent's evaluation) and are over
    // every seed at each evaluation.
    for task in TASKS {
        for s in 0..4 {
            let id = format!(
                "{}__plain__s{s}",
                moc_host::runner::manifest::sanitize(task)
            );
            let r = rows(&out, &id);
            assert_eq!(r[0][0], 0.0, "{id}: first evaluation at env step 0");
            assert_eq!(r.last().unwrap()[0], 2000.0);
        }
        let curve: Vec<[f64; 4]> = serde_json::from_value(
            doc["curves"][task]["fractional_success"]["methods"]["plain"].clone(),
        )
        .unwrap();
        let steps: Vec<f64> = curve.iter().map(|p| p[0]).collect();
        assert_eq!(steps, [0.0, 500.0, 1000.0, 1500.0, 2000.0]);
        // The bands hold their point and stay inside [0, 1]; the seeds differ, so some band
        // has a width (a band drawn from the point alone fails).
        for p in &curve {
            assert!(
                0.0 <= p[2] && p[2] <= p[1] && p[1] <= p[3] && p[3] <= 1.0,
                "{p:?}"
            );
        }
        assert!(curve.iter().any(|p| p[3] > p[2]), "{curve:?}");
        // The last point is the IQM of the final scores.
        let mut last = finals(&out, task, "plain", 4, 2);
        last.sort_by(f64::total_cmp);
        assert!((curve[4][1] - (last[1] + last[2]) / 2.0).abs() < 1e-12);
    }

    // Heat maps count every step of every copy: the grid's steps are the run's env steps
    // and every counted point is in a cell or outside (a sampled grid has ~8,000 at most
    // and here would hold every 1st step only by chance).
    for entry in std::fs::read_dir(out.join("runs")).unwrap() {
        let dir = entry.unwrap().path();
        let grid = moc_host::runlog::read_visit_grid(&dir.join("visits-grid.json"))
            .unwrap()
            .unwrap_or_else(|| panic!("{}: no visit grid", dir.display()));
        assert_eq!(grid.steps, 2000, "{}", dir.display());
        assert_eq!(grid.layers.len(), 1);
        assert_eq!(grid.layers[0].total(), 2000);
        for phase in 0..3 {
            let n: u64 = grid.layers[0].phase(phase, grid.bins).iter().sum::<u64>()
                + grid.layers[0].outside[phase];
            assert!((666..=668).contains(&n), "phase {phase}: {n}");
        }
    }

    // The markdown: one table per metric and task, the reference marked, the figures there.
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("## All tasks"), "{md}");
    assert!(
        md.contains("### `testkit/fake-env#1`: final success rate\n"),
        "{md}"
    );
    assert!(md.contains("| plain | 4/4 |"), "{md}");
    assert!(md.contains("- (reference)"), "{md}");
    assert!(md.contains("P(method > plain)"), "{md}");
    // In words: the slow controller loses to the reference (every P interval above is checked
    // below 0.2 by pair counts), on every aggregated metric.
    assert!(md.contains("## Against the reference"), "{md}");
    assert!(
        md.contains("On final fractional success over all tasks (P(method > plain)"),
        "{md}"
    );
    assert!(md.contains("- **slow loses to plain**: P = "), "{md}");
    assert!(
        !md.contains("plain loses to plain") && !md.contains("**slow beats"),
        "{md}"
    );
    for f in [
        "profiles.png",
        "profiles.svg",
        "testkit-fake-env-0-curves.png",
        "testkit-fake-env-1-curves.svg",
        "testkit-fake-env-0-plain-visits.png",
    ] {
        assert!(out.join("plots").join(f).exists(), "{f}");
    }
    // The curves drawn are the report's: in every panel each method's line, in its colour,
    // is report.json's IQM curve under one affine map of the panel (a line of another
    // statistic, method or colour, or a curve cut short fails).
    for (task, file) in [
        ("testkit/fake-env#0", "testkit-fake-env-0-curves"),
        ("testkit/fake-env#1", "testkit-fake-env-1-curves"),
    ] {
        let svg = std::fs::read_to_string(out.join("plots").join(format!("{file}.svg"))).unwrap();
        let groups = doc["curves"][task].as_object().unwrap();
        assert_curves_drawn(&svg, groups, &["plain", "slow", "mid"], file);
        let png = std::fs::read(out.join("plots").join(format!("{file}.png"))).unwrap();
        assert_eq!(&png[1..4], b"PNG", "{file}.png");
        let size = |at: usize| u32::from_be_bytes(png[at..at + 4].try_into().unwrap());
        assert_eq!(
            (size(16), size(20)),
            (640 * groups.len() as u32, 500),
            "{file}.png: one 640 x 500 panel per metric group"
        );
    }
}

/// The `<polyline>`s of an SVG as (stroke colour, points).
fn svg_polylines(svg: &str) -> Vec<(String, Vec<(f64, f64)>)> {
    let attr = |el: &str, name: &str| -> Option<String> {
        let start = el.find(&format!(" {name}=\""))? + name.len() + 3;
        Some(el[start..start + el[start..].find('"')?].to_string())
    };
    svg.split("<polyline")
        .skip(1)
        .filter_map(|rest| {
            let el = &rest[..rest.find("/>")?];
            let points = attr(el, "points")?
                .split_whitespace()
                .map(|xy| {
                    let (x, y) = xy.split_once(',').unwrap();
                    (x.parse().unwrap(), y.parse().unwrap())
                })
                .collect();
            Some((attr(el, "stroke")?.to_uppercase(), points))
        })
        .collect()
}

/// Least-squares `y = a + b x` and its largest residual.
fn affine_fit(xy: &[(f64, f64)]) -> (f64, f64, f64) {
    let n = xy.len() as f64;
    let (mx, my) = (
        xy.iter().map(|p| p.0).sum::<f64>() / n,
        xy.iter().map(|p| p.1).sum::<f64>() / n,
    );
    let sxx: f64 = xy.iter().map(|p| (p.0 - mx).powi(2)).sum();
    let sxy: f64 = xy.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    let b = sxy / sxx;
    let a = my - b * mx;
    let worst = xy
        .iter()
        .map(|p| (a + b * p.0 - p.1).abs())
        .fold(0.0, f64::max);
    (a, b, worst)
}

/// Every metric group of `groups` (report.json's curves of one task) is one panel of `svg`:
/// for each method a polyline in `method_color(index)` with one vertex per curve point, x
/// increasing with env steps and y decreasing with the IQM, one affine map per panel for all
/// methods, to a pixel.
fn assert_curves_drawn(
    svg: &str,
    groups: &serde_json::Map<String, Value>,
    methods: &[&str],
    file: &str,
) {
    let lines = svg_polylines(svg);
    let colour = |i: usize| {
        let c = moc_host::report::plots::method_color(i);
        format!("#{:02X}{:02X}{:02X}", c.0, c.1, c.2)
    };
    let mut panels_used = vec![];
    for (key, group) in groups {
        let curves: Vec<Vec<[f64; 4]>> = methods
            .iter()
            .map(|m| serde_json::from_value(group["methods"][*m].clone()).unwrap())
            .collect();
        let n = curves[0].len();
        assert!(n >= 2, "{file} {key}: {n} points");
        // Candidate lines of each method: its colour, one vertex per point.
        let candidates: Vec<Vec<usize>> = (0..methods.len())
            .map(|i| {
                (0..lines.len())
                    .filter(|&l| lines[l].0 == colour(i) && lines[l].1.len() == curves[i].len())
                    .collect()
            })
            .collect();
        // The panel is the k-th candidate of every method (panels are drawn in one order).
        let panel = (0..candidates[0].len()).find(|&k| {
            let (mut xs, mut ys) = (vec![], vec![]);
            for (i, c) in curves.iter().enumerate() {
                let Some(&l) = candidates[i].get(k) else {
                    return false;
                };
                for (p, (x, y)) in c.iter().zip(&lines[l].1) {
                    xs.push((p[0], *x));
                    ys.push((p[1], *y));
                }
            }
            let (_, bx, wx) = affine_fit(&xs);
            let (_, by, wy) = affine_fit(&ys);
            bx > 0.0 && wx <= 1.0 && by < 0.0 && wy <= 1.0
        });
        let k = panel.unwrap_or_else(|| {
            panic!("{file}: no panel draws report.json's {key} curves {curves:?}")
        });
        assert!(!panels_used.contains(&k), "{file}: {key} shares a panel");
        panels_used.push(k);
    }
}

#[test]
fn point_maze_shows_its_identical_columns_once_and_its_curves_from_zero() {
    let tmp = tempfile::tempdir().unwrap();
    let out = run_sweep(tmp.path(), MAZE);
    let doc = read_json(&out);
    let tasks = ["point-maze#0", "point-maze#1"];
    for task in tasks {
        // Sparse reward: reward = fractional success = success, at every run's last
        // evaluation, so one table stands for the three; the AUC differs and keeps its own.
        let keys: Vec<&String> = doc["per_task"][task].as_object().unwrap().keys().collect();
        assert_eq!(keys, ["auc", "fractional_success"], "{task}");
        assert_eq!(
            doc["per_task"][task]["fractional_success"]["stands_for"],
            serde_json::json!(["fractional_success", "success_rate", "reward"])
        );
        let curves: Vec<&String> = doc["curves"][task].as_object().unwrap().keys().collect();
        assert_eq!(curves, ["fractional_success"]);
        for m in ["ppo", "random"] {
            let curve = doc["curves"][task]["fractional_success"]["methods"][m]
                .as_array()
                .unwrap();
            assert_eq!(
                curve[0][0], 0.0,
                "{task} {m}: the curve starts at env step 0"
            );
            assert_eq!(curve.last().unwrap()[0], 3072.0);
        }
    }
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    let heading = "### `point-maze#0`: final fractional success = final success rate = final episode reward\n";
    assert_eq!(md.matches(heading).count(), 1, "{md}");
    assert!(
        !md.contains("### `point-maze#0`: final success rate"),
        "{md}"
    );
    // Over both tasks the three are still one number (sparse reward on both).
    assert_eq!(
        doc["metrics"]["fractional_success"]["stands_for"],
        serde_json::json!(["fractional_success", "success_rate", "reward"])
    );
    // Heat maps: every step of every copy on the maze's grid.
    for entry in std::fs::read_dir(out.join("runs")).unwrap() {
        let dir = entry.unwrap().path();
        let grid = moc_host::runlog::read_visit_grid(&dir.join("visits-grid.json"))
            .unwrap()
            .unwrap();
        assert_eq!(grid.steps, 3072);
        assert_eq!(grid.layers[0].total(), 3072);
        assert_eq!(
            grid.layers[0].outside,
            [0, 0, 0],
            "the agent stays in the maze"
        );
    }
    assert!(out.join("plots/point-maze-0-ppo-visits.png").exists());
    assert!(out.join("plots/point-maze-1-random-subgoals.png").exists());
    // Coverage maps: the goals of every seed's last evaluation (3 seeds x 8 episodes), with
    // the solved ones counted from the runs' own eval-episodes.jsonl.
    assert!(md.contains("### Coverage"), "{md}");
    for (t, task) in tasks.iter().enumerate() {
        for m in ["ppo", "random"] {
            let solved: usize = (0..3)
                .map(|seed| {
                    let id = format!(
                        "{}__{m}__s{seed}",
                        moc_host::runner::manifest::sanitize(task)
                    );
                    let eps = moc_host::runlog::read_eval_episodes(
                        &out.join("runs").join(&id).join("eval-episodes.jsonl"),
                    )
                    .unwrap();
                    assert_eq!(eps.len(), 4 * 8, "{id}: evaluations at 0, 1024, 2048, 3072");
                    eps.iter()
                        .filter(|e| e.env_steps == 3072 && e.success)
                        .count()
                })
                .sum();
            let svg =
                std::fs::read_to_string(out.join(format!("plots/point-maze-{t}-{m}-coverage.svg")))
                    .unwrap();
            let want = format!("24 goals of 3 runs, {solved} solved");
            assert!(svg.contains(&want), "{task} {m}: no `{want}` in the title");
        }
    }
    // The results page carries the same maps, as PNGs next to it.
    let page = tmp.path().join("page.md");
    let o = moc(&[
        "report".as_ref(),
        out.as_os_str(),
        "--results".as_ref(),
        page.as_os_str(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let results = std::fs::read_to_string(&page).unwrap();
    assert_eq!(results.matches("### Coverage").count(), 2, "{results}");
    for t in 0..2 {
        for m in ["ppo", "random"] {
            let f = format!("point-maze-{t}-{m}-coverage.png");
            assert!(tmp.path().join("page").join(&f).exists(), "{f}");
            assert!(
                results.contains(&format!("(page/{f})")),
                "{f} linked: {results}"
            );
        }
    }
    // ... and the state-visitation heat maps of every method, and the planned subgoals of the
    // teacher that plans them.
    assert_eq!(
        results.matches("### State visitation").count(),
        2,
        "{results}"
    );
    for t in 0..2 {
        for m in ["ppo", "random"] {
            let f = format!("point-maze-{t}-{m}-visits.png");
            assert!(tmp.path().join("page").join(&f).exists(), "{f}");
            assert!(results.contains(&format!("(page/{f})")), "{f} linked");
        }
    }
    assert!(
        results.contains("(page/point-maze-1-random-subgoals.png)"),
        "{results}"
    );
    compare_with_rliable(&out.join("report.json"));
}

/// The Python that runs rliable: `MOC_RLIABLE_PYTHON`, else the test venv that
/// `moc-py/test.sh --setup` makes (`$MOC_PY_VENV`, default the workspace's `.venv`) with
/// benches/rliable/requirements.txt. A Python without rliable fails the test: the comparison
/// is this test's point, so it never skips.
fn rliable_python() -> PathBuf {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let py = match std::env::var_os("MOC_RLIABLE_PYTHON") {
        Some(py) => PathBuf::from(py),
        None => std::env::var_os("MOC_PY_VENV")
            .map_or_else(|| root.join(".venv"), |v| root.join(v))
            .join("bin/python"),
    };
    let probe = Command::new(&py)
        .args(["-c", "import rliable, numpy"])
        .output();
    let ok = probe.as_ref().is_ok_and(|o| o.status.success());
    assert!(
        ok,
        "no rliable in {} ({}): run `moc-py/test.sh --setup` (installs \
         benches/rliable/requirements.txt into .venv) or set MOC_RLIABLE_PYTHON",
        py.display(),
        probe.map_or_else(
            |e| e.to_string(),
            |o| String::from_utf8_lossy(&o.stderr)
                .lines()
                .last()
                .unwrap_or("")
                .to_string()
        )
    );
    py
}

/// Runs `benches/rliable/rliable_estimates.py REPORT --compare --reps 5000`: rliable's own
/// estimates on the report's score matrices must agree with moc's (points exactly, interval
/// ends within the bootstrap's Monte Carlo error). rliable bootstraps in Python: 5,000 IQM and
/// mean replicates instead of its default 50,000 keep this under a minute, and widen the
/// allowed Monte Carlo band by sqrt(10).
fn compare_with_rliable(report: &Path) {
    let py = rliable_python();
    let script =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../benches/rliable/rliable_estimates.py");
    let o = Command::new(&py)
        .arg(&script)
        .arg(report)
        .args(["--compare", "--reps", "5000"])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    eprintln!("rliable comparison: {}", stderr.trim());
    assert!(o.status.success(), "rliable disagrees with moc:\n{stderr}");
    assert!(stderr.contains("agree: 0 differences"), "{stderr}");
}

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

fn moc(args: &[&std::ffi::OsStr]) -> std::process::Output {
    let bin = moc_integration_tests::moc_bin();
    assert!(
        bin.exists(),
        "{} missing: cargo build --workspace first",
        bin.display()
    );
    Command::new(&bin).args(args).output().unwrap()
}

#[test]
fn the_results_page_judges_each_claim_with_its_numbers_and_figure() {
    let tmp = tempfile::tempdir().unwrap();
    let out = run_sweep(tmp.path(), FAKE);
    let claims = write(
        tmp.path(),
        "claims.toml",
        r#"
notes = "Budgets: 2,000 env steps, chosen before the run."

[[claims]]
id = "1"
text = "The fast controller beats the slow one"
kind = "beats"
method = "plain"
than = ["slow"]

[[claims]]
id = "2"
text = "The slow controller beats the fast one"
kind = "beats"
method = "slow"
than = ["plain"]
metric = "auc"

[[claims]]
id = "3"
text = "The fast controller reaches some fractional success"
kind = "at-least"
method = "plain"
value = 0.05
tasks = ["testkit/fake-env"]

[[claims]]
id = "4"
text = "A method the sweep does not have"
kind = "beats"
method = "goal-gan"
than = ["plain"]
"#,
    );
    let page = tmp.path().join("docs").join("results.md");
    let o = moc(&[
        "report".as_ref(),
        out.as_os_str(),
        "--claims".as_ref(),
        claims.as_os_str(),
        "--results".as_ref(),
        page.as_os_str(),
    ]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stderr}");
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert_eq!(
        stdout.lines().collect::<Vec<_>>(),
        [
            "claim 1: holds",
            "claim 2: does not hold",
            "claim 3: holds",
            "claim 4: not judged"
        ]
    );
    let md = std::fs::read_to_string(&page).unwrap();
    assert!(md.contains("Budgets: 2,000 env steps"), "{md}");
    assert!(
        md.contains("| 1 | **holds** | P(plain > slow) = 1.000 ["),
        "{md}"
    );
    assert!(
        md.contains("| 2 | **does not hold** | P(slow > plain) = 0.000 ["),
        "{md}"
    );
    assert!(md.contains("method `goal-gan` is not in the sweep"), "{md}");
    assert!(md.contains("IQM of final fractional success = "), "{md}");
    // Provenance: the commit (or unknown), the machine's cores, the sweep's wall time.
    assert!(md.contains("| commit | `"), "{md}");
    assert!(md.contains(" cores"), "{md}");
    assert!(md.contains("summed over 24 runs"), "{md}");
    assert!(md.contains("span "), "{md}");
    // A figure per judged claim, the profiles and the curves, as PNGs next to the page.
    let figs = tmp.path().join("docs").join("results");
    for f in [
        "claim-1.png",
        "claim-2.png",
        "claim-3.png",
        "profiles.png",
        "curves-testkit-fake-env-0.png",
        "curves-testkit-fake-env-1.png",
    ] {
        assert!(figs.join(f).exists(), "{f}");
        assert!(md.contains(&format!("(results/{f})")), "{f} linked");
    }
    assert!(!figs.join("claim-4.png").exists());
    // The summary tables are on the page too.
    assert!(
        md.contains("### All tasks: final fractional success"),
        "{md}"
    );

    // --claims needs --results; a bad claims file is one line naming it, and writes nothing.
    let o = moc(&[
        "report".as_ref(),
        out.as_os_str(),
        "--claims".as_ref(),
        claims.as_os_str(),
    ]);
    assert_eq!(o.status.code(), Some(2));
    let bad = write(tmp.path(), "bad.toml", "[[claims]]\nid = \"1\"\n");
    let page2 = tmp.path().join("other.md");
    let before = std::fs::metadata(out.join("report.md"))
        .unwrap()
        .modified()
        .unwrap();
    let o = moc(&[
        "report".as_ref(),
        out.as_os_str(),
        "--claims".as_ref(),
        bad.as_os_str(),
        "--results".as_ref(),
        page2.as_os_str(),
    ]);
    assert_eq!(o.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(stderr.trim().lines().count(), 1, "{stderr}");
    assert!(stderr.contains("bad.toml"), "{stderr}");
    assert!(!page2.exists());
    assert_eq!(
        std::fs::metadata(out.join("report.md"))
            .unwrap()
            .modified()
            .unwrap(),
        before
    );
}

#[test]
fn the_report_is_deterministic_and_json_is_written_only_when_asked() {
    let tmp = tempfile::tempdir().unwrap();
    let out = run_sweep(tmp.path(), FAKE);
    let first = std::fs::read_to_string(out.join("report.md")).unwrap();
    let json = std::fs::read_to_string(out.join("report.json")).unwrap();
    std::fs::remove_file(out.join("report.json")).unwrap();
    moc_host::report::write_report(&out, &[]).unwrap();
    assert_eq!(
        std::fs::read_to_string(out.join("report.md")).unwrap(),
        first
    );
    assert!(!out.join("report.json").exists());
    let o = moc(&["report".as_ref(), out.as_os_str(), "--json".as_ref()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(
        std::fs::read_to_string(out.join("report.json")).unwrap(),
        json
    );
    let _: BTreeMap<String, Value> = serde_json::from_str(&json).unwrap();
}

#[test]
fn the_report_states_each_tasks_budget_when_task_budgets_differ() {
    setup();
    let parse = |text: &str| {
        moc_host::runner::manifest::parse("m.toml", text, Path::new("."))
            .unwrap()
            .expand()
    };
    assert_eq!(
        moc_host::report::budgets(&parse(FAKE)),
        "2000 env steps per run"
    );
    let text = FAKE.replace(
        "budget = 2000\n",
        "budget = 2000\ntask_budgets = { \"testkit/fake-env#1\" = 900 }\n",
    );
    assert_eq!(
        moc_host::report::budgets(&parse(&text)),
        "env steps per run by task: `testkit/fake-env#0` 2000, `testkit/fake-env#1` 900"
    );
}
