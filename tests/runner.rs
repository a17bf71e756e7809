//! Integration tests of the manifest runner and reports (`moc run`, `moc report`), on the test
//! kit's fake env and fake agent so they are fast (the range checks use the real plugins).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use moc_host::runner::{RunOptions, SweepSummary, manifest};

fn setup() {
    moc_host::link_builtin_plugins();
}

fn manifest_text(budget: u64, checkpoint_every: u64) -> String {
    format!(
        r#"
name = "fake-sweep"
seeds = [0, 1]
budget = {budget}
n_envs = 2
eval = {{ every = {eval}, episodes = 3 }}
checkpoint_every = {checkpoint_every}
tasks = ["testkit/fake-env"]
agent = {{ type = "testkit/fake-agent", noise = 0.2 }}
reference = "plain"

[[methods]]
name = "plain"

[[methods]]
name = "gain"
agent = {{ rollout_steps = 8 }}
sweep = {{ mode = "grid", params = {{ "agent.gain" = [1.0, 3.0] }} }}
"#,
        eval = budget / 8
    )
}

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

fn opts() -> RunOptions {
    RunOptions {
        jobs: 2,
        shard: None,
        resume: false,
    }
}

/// What `moc run` does: validate, run, report.
fn sweep(manifest: &Path, out: &Path, opts: RunOptions) -> anyhow::Result<SweepSummary> {
    let text = std::fs::read_to_string(manifest)?;
    let prepared = moc_host::runner::prepare(
        &manifest.display().to_string(),
        &text,
        manifest.parent().unwrap(),
    )?;
    let summary = moc_host::runner::run_sweep(&prepared, out, &opts)?;
    moc_host::report::write_report(out, &[])?;
    Ok(summary)
}

/// Every run's metrics without the wall-clock column, by run id.
fn metrics(out: &Path) -> BTreeMap<String, Vec<String>> {
    let mut m = BTreeMap::new();
    for e in std::fs::read_dir(out.join("runs")).unwrap() {
        let dir = e.unwrap().path();
        let text = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
        let rows: Vec<String> = text
            .lines()
            .map(|l| l.rsplit_once(',').unwrap().0.to_string())
            .collect();
        m.insert(
            dir.file_name().unwrap().to_string_lossy().into_owned(),
            rows,
        );
    }
    m
}

/// Every run's `visits.jsonl`, by run id.
fn visits(out: &Path) -> BTreeMap<String, String> {
    let mut m = BTreeMap::new();
    for e in std::fs::read_dir(out.join("runs")).unwrap() {
        let dir = e.unwrap().path();
        m.insert(
            dir.file_name().unwrap().to_string_lossy().into_owned(),
            std::fs::read_to_string(dir.join("visits.jsonl")).unwrap(),
        );
    }
    m
}

fn status(out: &Path, id: &str) -> String {
    std::fs::read_to_string(out.join("runs").join(id).join("status.json")).unwrap_or_default()
}

fn moc(args: &[&str]) -> std::process::Output {
    let bin = moc_integration_tests::moc_bin();
    assert!(
        bin.exists(),
        "{} missing: cargo build --workspace first",
        bin.display()
    );
    Command::new(&bin).args(args).output().unwrap()
}

#[test]
fn task_budgets_override_the_budget_of_their_task_only() {
    setup();
    let text = manifest_text(4000, 1000).replace(
        "tasks = [\"testkit/fake-env\"]",
        "tasks = [\"testkit/fake-env\", { type = \"testkit/fake-env\", success_radius = 0.3 }]\n\
         task_budgets = { \"testkit/fake-env#1\" = 2500 }",
    );
    let m = manifest::parse("m.toml", &text, Path::new(".")).unwrap();
    let again = manifest::parse("again.toml", &m.to_toml(), Path::new(".")).unwrap();
    assert_eq!(m, again, "task_budgets survive the canonical TOML");
    let budgets: BTreeMap<String, u64> = m
        .expand()
        .runs
        .iter()
        .map(|r| (r.task.clone(), r.budget))
        .collect();
    assert_eq!(
        budgets,
        BTreeMap::from([
            ("testkit/fake-env#0".to_string(), 4000),
            ("testkit/fake-env#1".to_string(), 2500)
        ])
    );
    let bad = text.replace("fake-env#1\" = 2500", "fake-env\" = 2500");
    let err = manifest::parse("m.toml", &bad, Path::new("."))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("task_budgets.\"testkit/fake-env\"")
            && err.contains("tasks: testkit/fake-env#0, testkit/fake-env#1"),
        "{err}"
    );
}

/// The first test manifest with a second, labelled task; `settings` (tables) go at the end.
fn two_task_text(settings: &str) -> String {
    let tasks = "tasks = [\"testkit/fake-env\", \
                 { type = \"testkit/fake-env\", label = \"wide\", success_radius = 0.3 }]";
    let text = manifest_text(4000, 1000).replace("tasks = [\"testkit/fake-env\"]", tasks);
    format!("{text}\n{settings}")
}

const WIDE_SETTINGS: &str = "[task_settings.wide]\nbudget = 2500\nn_envs = 1\n\
     eval = { every = 500, episodes = 2 }\ncheckpoint_every = 500\n\
     agent = { noise = 0.5 }\nmethods = [\"plain\"]\n";

#[test]
fn task_settings_give_a_task_its_own_methods_agent_and_schedule() {
    setup();
    let m = manifest::parse("m.toml", &two_task_text(WIDE_SETTINGS), Path::new(".")).unwrap();
    let again = manifest::parse("again.toml", &m.to_toml(), Path::new(".")).unwrap();
    assert_eq!(
        m, again,
        "task settings and labels survive the canonical TOML"
    );
    let runs = m.expand().runs;
    let on = |task: &str| -> Vec<&manifest::RunPlan> {
        runs.iter().filter(|r| r.task == task).collect()
    };
    let first: Vec<(&str, usize)> = on("testkit/fake-env")
        .iter()
        .map(|r| (r.method.as_str(), r.method_index))
        .collect();
    assert_eq!(
        first,
        [
            ("plain", 0),
            ("plain", 0),
            ("gain/p0", 1),
            ("gain/p0", 1),
            ("gain/p1", 2),
            ("gain/p1", 2)
        ],
        "an unlisted task runs every method, in the manifest's order"
    );
    for r in on("testkit/fake-env") {
        assert_eq!(
            (
                r.budget,
                r.n_envs,
                r.eval_every,
                r.eval_episodes,
                r.checkpoint_every
            ),
            (4000, 2, 500, 3, 1000)
        );
        assert_eq!(r.agent["noise"], 0.2);
    }
    let wide = on("wide");
    assert_eq!(wide.len(), 2, "only `plain` (2 seeds) runs on `wide`");
    for r in wide {
        assert_eq!((r.method.as_str(), r.method_index), ("plain", 0));
        assert_eq!(
            (
                r.budget,
                r.n_envs,
                r.eval_every,
                r.eval_episodes,
                r.checkpoint_every
            ),
            (2500, 1, 500, 2, 500)
        );
        assert_eq!(
            r.agent["noise"], 0.5,
            "the task's agent merges over the manifest's"
        );
        assert_eq!(r.agent["type"], "testkit/fake-agent");
        assert_eq!(r.env["success_radius"], 0.3);
        assert!(
            r.env.get("label").is_none(),
            "the label is not an env field"
        );
    }
}

#[test]
fn bad_task_settings_are_one_line_errors_naming_the_field() {
    setup();
    let cases = [
        (
            WIDE_SETTINGS.replace("[\"plain\"]", "[\"plian\"]"),
            "task_settings.wide.methods[0]: no method `plian` (methods: plain, gain)",
        ),
        (
            WIDE_SETTINGS.replace("[\"plain\"]", "[\"gain\"]"),
            "task_settings.wide.methods: the reference method `plain` does not run on task `wide`",
        ),
        (
            WIDE_SETTINGS.replace("[task_settings.wide]", "[task_settings.narrow]"),
            "task_settings.narrow: no task `narrow` (tasks: testkit/fake-env, wide)",
        ),
        (
            WIDE_SETTINGS.replace("n_envs = 1", "n_envs = 1\nenv_threads = 2"),
            "task_settings.wide.env_threads: 2 threads for 1 env copies",
        ),
        (
            WIDE_SETTINGS.replace("budget = 2500", "budgett = 2500"),
            "task_settings.wide.budgett: unknown field `budgett`, expected one of `budget`",
        ),
        (
            WIDE_SETTINGS.replace("noise = 0.5", "noise = \"loud\""),
            "task_settings.wide.agent.noise",
        ),
        (
            WIDE_SETTINGS.replace(
                "[task_settings.wide]",
                "[task_budgets]\nwide = 900\n[task_settings.wide]",
            ),
            "also set in `task_budgets`",
        ),
    ];
    for (settings, expected) in cases {
        let err = manifest::parse("m.toml", &two_task_text(&settings), Path::new("."))
            .unwrap_err()
            .to_string();
        assert!(
            err.starts_with("m.toml: ") && err.contains(expected),
            "{expected:?} not in: {err}"
        );
        assert!(!err.contains('\n'), "{err}");
    }
    // `gain` listed nowhere once the only unlisted task lists `plain` too.
    let only_plain =
        format!("{WIDE_SETTINGS}[task_settings.\"testkit/fake-env\"]\nmethods = [\"plain\"]\n");
    let err = manifest::parse("m.toml", &two_task_text(&only_plain), Path::new("."))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("methods[1]: method `gain` runs on no task"),
        "{err}"
    );
    let twice = two_task_text("").replace("label = \"wide\"", "label = \"testkit/fake-env\"");
    let err = manifest::parse("m.toml", &twice, Path::new("."))
        .unwrap_err()
        .to_string();
    assert!(err.contains("tasks[1].label"), "{err}");
}

#[test]
fn a_sweep_with_per_task_methods_reports_each_task_with_its_own_methods() {
    setup();
    let dir = tempfile::tempdir().unwrap();
    let mpath = write(dir.path(), "m.toml", &two_task_text(WIDE_SETTINGS));
    let out = dir.path().join("out");
    let summary = sweep(&mpath, &out, opts()).unwrap();
    assert_eq!(
        (summary.done, summary.failed.len()),
        (8, 0),
        "{:?}",
        summary.failed
    );
    let wide_metrics =
        std::fs::read_to_string(out.join("runs/wide__plain__s0/metrics.csv")).unwrap();
    let steps: Vec<&str> = wide_metrics
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap())
        .collect();
    let last: u64 = steps.last().unwrap().parse().unwrap();
    assert!(
        (2500..3000).contains(&last),
        "the task's budget (2500), not 4000: {wide_metrics}"
    );
    assert!(
        steps.len() >= 6,
        "evaluated every 500 steps: {wide_metrics}"
    );
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    let wide_section = report
        .split("## Task `wide`")
        .nth(1)
        .expect("a section for `wide`");
    let wide_section = wide_section.split("\n## ").next().unwrap();
    assert!(wide_section.contains("| plain | 2/2 |"), "{wide_section}");
    assert!(
        !wide_section.contains("gain/p0 |"),
        "`gain` did not run on `wide`: {wide_section}"
    );
    let first = report
        .split("## Task `testkit/fake-env`")
        .nth(1)
        .expect("a section for the first task");
    assert!(first.split("\n## ").next().unwrap().contains("gain/p0"));
}

#[test]
fn the_all_tasks_tables_aggregate_the_tasks_that_ran_the_same_methods() {
    setup();
    let dir = tempfile::tempdir().unwrap();
    let tasks = "tasks = [\"testkit/fake-env\", { type = \"testkit/fake-env\", success_radius = 0.2 }, \
                 { type = \"testkit/fake-env\", label = \"wide\", success_radius = 0.3 }]";
    let text = manifest_text(2000, 1000).replace("tasks = [\"testkit/fake-env\"]", tasks);
    let text = format!("{text}\n[task_settings.wide]\nmethods = [\"plain\"]\n");
    let mpath = write(dir.path(), "m.toml", &text);
    let out = dir.path().join("out");
    let summary = sweep(&mpath, &out, opts()).unwrap();
    assert_eq!((summary.done, summary.failed.len()), (14, 0));
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    let heading = "### Tasks `testkit/fake-env#0`, `testkit/fake-env#1` (those that ran the same methods): final fractional success";
    assert!(report.contains(heading), "{report}");
    let table = report
        .split(heading)
        .nth(1)
        .unwrap()
        .split("\n### ")
        .next()
        .unwrap();
    assert!(table.contains("| runs (seeds x 2 tasks) |"), "{table}");
    for m in [
        "| plain | 2 x 2 |",
        "| gain/p0 | 2 x 2 |",
        "| gain/p1 | 2 x 2 |",
    ] {
        assert!(table.contains(m), "{m} not in {table}");
    }
    assert!(!report.contains("is left out"), "{report}");
}

#[test]
fn tasks_that_share_no_method_set_are_not_aggregated() {
    setup();
    let dir = tempfile::tempdir().unwrap();
    let tasks = "tasks = [\"testkit/fake-env\", { type = \"testkit/fake-env\", label = \"wide\", success_radius = 0.3 }]";
    let text = manifest_text(2000, 1000).replace("tasks = [\"testkit/fake-env\"]", tasks);
    let text = format!("{text}\n[task_settings.wide]\nmethods = [\"plain\"]\n");
    let mpath = write(dir.path(), "m.toml", &text);
    let out = dir.path().join("out");
    let summary = sweep(&mpath, &out, opts()).unwrap();
    assert_eq!((summary.done, summary.failed.len()), (8, 0));
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(
        report.contains("No two tasks ran the same methods, so nothing is aggregated"),
        "{report}"
    );
    assert!(
        !report.contains("(those that ran the same methods)"),
        "{report}"
    );
    assert!(!report.contains("x 0 tasks"), "{report}");
    // Each task keeps its own tables.
    assert!(report.contains("## Task `wide`"), "{report}");
}

#[test]
fn env_threads_reach_every_run_and_are_checked_against_n_envs() {
    setup();
    let plain = manifest::parse("m.toml", &manifest_text(4000, 1000), Path::new(".")).unwrap();
    assert_eq!(plain.env_threads, 1);
    let json = serde_json::to_string(&plain.expand()).unwrap();
    assert!(
        !json.contains("env_threads"),
        "one thread stays out of sweep.json (older sweeps resume unchanged)"
    );
    let text = manifest_text(4000, 1000).replace("n_envs = 2", "n_envs = 2\nenv_threads = 2");
    let m = manifest::parse("m.toml", &text, Path::new(".")).unwrap();
    let again = manifest::parse("again.toml", &m.to_toml(), Path::new(".")).unwrap();
    assert_eq!(m, again, "env_threads survives the canonical TOML");
    let runs = m.expand().runs;
    assert!(!runs.is_empty());
    for r in &runs {
        assert_eq!(
            (r.env_threads, r.run_spec().env_threads),
            (2, 2),
            "{}",
            r.id
        );
    }
    for (bad, want) in [
        (
            "env_threads = 3",
            "3 threads for 2 env copies: expected 1..=2",
        ),
        ("env_threads = 0", "positive"),
    ] {
        let text = manifest_text(4000, 1000).replace("n_envs = 2", &format!("n_envs = 2\n{bad}"));
        let err = manifest::parse("m.toml", &text, Path::new("."))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("env_threads") && err.contains(want),
            "{bad}: {err}"
        );
    }
}

#[test]
fn manifest_round_trips() {
    setup();
    let text = manifest_text(4000, 1000)
        + r#"
[[methods]]
name = "searched"
sweep = { mode = "random", samples = 3, seed = 7, params = { "agent.noise" = { low = 0.01, high = 1.0, log = true }, "agent.rollout_steps" = [4, 8] } }
"#;
    let m = manifest::parse("m.toml", &text, Path::new(".")).unwrap();
    assert_eq!(m.seeds, vec![0, 1]);
    assert_eq!(m.methods.len(), 3);
    let again = manifest::parse("again.toml", &m.to_toml(), Path::new(".")).unwrap();
    assert_eq!(m, again);
    let e = m.expand();
    // tasks x (1 + 2 grid + 3 random) x seeds
    assert_eq!(e.runs.len(), 12);
    assert_eq!(
        e.methods,
        [
            "plain",
            "gain/p0",
            "gain/p1",
            "searched/p0",
            "searched/p1",
            "searched/p2"
        ]
    );
    assert_eq!(e.runs[2].agent["gain"], 1.0);
    assert_eq!(e.runs[2].agent["rollout_steps"], 8);
    assert_eq!(e.runs[2].agent["noise"], 0.2);
    assert_eq!(e.runs[2].id, "testkit-fake-env__gain-p0__s0");
    assert_eq!(e.runs[2].run_spec().run_id, e.runs[2].id);
    // Random draws are seeded: the same every time.
    assert_eq!(m.expand(), again.expand());
}

/// A manifest whose methods use the real plugins on the fake env.
fn real_plugins_manifest() -> String {
    r#"
name = "real"
seeds = 1
budget = 1000
tasks = ["testkit/fake-env"]
agent = { type = "ppo", n_steps = 64, batch_size = 32 }

[[methods]]
name = "ppo"

[[methods]]
name = "alp"
teacher = { type = "alp-gmm", fit_rate = 50 }

[[methods]]
name = "moc"
curriculum = { type = "moc", modules = [{ type = "subgoal" }, { type = "abstract-memory" }], objective = { type = "bellman" } }
"#
    .to_string()
}

#[test]
fn bad_inputs_name_file_field_and_choices_and_write_nothing() {
    setup();
    let tmp = tempfile::tempdir().unwrap();
    let good = manifest_text(4000, 1000);
    let real = real_plugins_manifest();
    let cases: Vec<(&str, String, Vec<&str>)> = vec![
        (
            "unknown plugin name",
            good.replace("type = \"testkit/fake-agent\"", "type = \"no-such-agent\""),
            vec!["agent.type", "no-such-agent", "testkit/fake-agent"],
        ),
        (
            "wrong field type",
            good.replace("noise = 0.2", "noise = \"loud\""),
            vec!["agent.noise", "invalid type"],
        ),
        (
            "wrong field type in a method",
            good.replace("rollout_steps = 8", "rollout_steps = \"eight\""),
            vec!["methods[1].agent.rollout_steps", "sweep point p0"],
        ),
        (
            "unknown plugin field",
            good.replace("rollout_steps = 8", "rollout_stepz = 8"),
            vec!["methods[1].agent.rollout_stepz", "rollout_steps"],
        ),
        (
            "unknown manifest field",
            good.replace("n_envs = 2", "n_env = 2"),
            vec!["n_env", "unknown field", "n_envs"],
        ),
        (
            "unknown field in a method",
            good.replace("name = \"plain\"", "name = \"plain\"\nteachr = \"random\""),
            vec!["methods[0]", "teachr", "teacher"],
        ),
        (
            "unknown sweep mode",
            good.replace("mode = \"grid\"", "mode = \"grd\""),
            vec!["methods[1].sweep.mode", "grd", "grid", "random"],
        ),
        (
            "zero budget",
            good.replace("budget = 4000", "budget = 0"),
            vec!["budget", "positive"],
        ),
        (
            "negative budget",
            good.replace("budget = 4000", "budget = -5"),
            vec!["budget", "-5"],
        ),
        (
            "zero eval episodes",
            good.replace("episodes = 3", "episodes = 0"),
            vec!["eval.episodes", "positive"],
        ),
        (
            "duplicate seed",
            good.replace("seeds = [0, 1]", "seeds = [0, 1, 0]"),
            vec!["seeds[2]", "twice"],
        ),
        (
            "missing native library",
            good.replace("n_envs = 2", "n_envs = 2\nplugins = [\"libnope.so\"]"),
            vec!["plugins[0]", "libnope.so", "does not exist"],
        ),
        (
            "unknown task",
            good.replace(
                "tasks = [\"testkit/fake-env\"]",
                "tasks = [\"no-such-env\"]",
            ),
            vec!["tasks[0].type", "no-such-env", "testkit/fake-env"],
        ),
        (
            "env that cannot be built",
            good.replace(
                "tasks = [\"testkit/fake-env\"]",
                "tasks = [{ type = \"testkit/fake-env\", dim = 0 }]",
            ),
            vec!["tasks[0]", "dim"],
        ),
        (
            "unknown reference",
            good.replace("reference = \"plain\"", "reference = \"gain\""),
            vec!["reference", "gain/p0"],
        ),
        (
            "sweep of a missing table",
            good.replace("\"agent.gain\"", "\"teacher.fit_rate\""),
            vec!["methods[1].sweep", "teacher"],
        ),
        (
            "agent with rollouts of 0 steps",
            good.replace("rollout_steps = 8", "rollout_steps = 0"),
            vec!["methods[1].agent", "0 steps"],
        ),
        // Values inside plugin tables: checked when the plugin is built against the task.
        (
            "ppo batch_size = 0",
            real.replace("batch_size = 32", "batch_size = 0"),
            vec!["agent", "batch_size", "task `testkit/fake-env`"],
        ),
        (
            "ppo gamma = 2.0",
            real.replace("batch_size = 32", "batch_size = 32, gamma = 2.0"),
            vec!["agent", "gamma", "[0, 1]"],
        ),
        (
            "ppo negative learning rate",
            real.replace("batch_size = 32", "batch_size = 32, learning_rate = -1e-3"),
            vec!["agent", "learning_rate"],
        ),
        (
            "ppo negative learning rate in a method",
            real.replace(
                "name = \"alp\"",
                "name = \"alp\"\nagent = { learning_rate = -1e-3 }",
            ),
            vec!["methods[1].agent", "learning_rate"],
        ),
        (
            "alp-gmm fit_rate = 0",
            real.replace("fit_rate = 50", "fit_rate = 0"),
            vec!["methods[1].teacher", "fit_rate"],
        ),
        (
            "alp-gmm EM tolerance of 0",
            real.replace("fit_rate = 50", "fit_rate = 50, em = { tol = 0.0 }"),
            vec!["methods[1].teacher", "em.tol"],
        ),
        (
            "goal-gan negative learning rate",
            real.replace(
                "teacher = { type = \"alp-gmm\", fit_rate = 50 }",
                "teacher = { type = \"goal-gan\", gan = { learning_rate = -1.0 } }",
            ),
            vec!["methods[1].teacher", "gan.learning_rate"],
        ),
        (
            "typo in a MOC module type",
            real.replace("type = \"subgoal\"", "type = \"subgaol\""),
            vec![
                "methods[2].curriculum",
                "subgaol",
                "subgoal",
                "abstract-memory",
            ],
        ),
        (
            "typo in a MOC objective type",
            real.replace("type = \"bellman\"", "type = \"belman\""),
            vec!["methods[2].curriculum", "belman", "bellman", "ppo-loss"],
        ),
        (
            "unknown field of a MOC module",
            real.replace("type = \"subgoal\"", "type = \"subgoal\", hiden = 3"),
            vec!["methods[2].curriculum", "hiden"],
        ),
        (
            "MOC outer batch of 0",
            real.replace(
                "objective = { type = \"bellman\" }",
                "objective = { type = \"bellman\" }, outer_batch = 0",
            ),
            vec!["methods[2].curriculum", "outer_batch"],
        ),
    ];
    for (what, text, needles) in cases {
        let path = write(tmp.path(), "bad.toml", &text);
        let out = tmp.path().join("out");
        let err = sweep(&path, &out, opts()).expect_err(what);
        let msg = format!("{err:#}");
        assert!(!msg.contains('\n'), "{what}: not one line: {msg}");
        assert!(msg.contains("bad.toml"), "{what}: no file in {msg}");
        for n in needles {
            assert!(msg.contains(n), "{what}: `{n}` missing in: {msg}");
        }
        assert!(!out.exists(), "{what}: wrote {}", out.display());
    }
    // The same manifest without the mistakes is valid.
    let path = write(tmp.path(), "real.toml", &real);
    let text = std::fs::read_to_string(&path).unwrap();
    moc_host::runner::prepare("real.toml", &text, tmp.path()).unwrap();
    // Through the binary: one line and exit code 2.
    let path = write(
        tmp.path(),
        "bad.toml",
        &real.replace("fit_rate = 50", "fit_rate = 0"),
    );
    let out = tmp.path().join("out");
    let o = moc(&[
        "run",
        path.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(stderr.trim().lines().count(), 1, "{stderr}");
    assert!(stderr.contains("methods[1].teacher"), "{stderr}");
    assert!(!out.exists());
}

#[test]
fn same_manifest_twice_gives_identical_metrics_and_report_and_resume_is_explicit() {
    setup();
    let tmp = tempfile::tempdir().unwrap();
    let path = write(tmp.path(), "m.toml", &manifest_text(4000, 1000));
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    sweep(&path, &a, opts()).unwrap();
    sweep(&path, &b, RunOptions { jobs: 1, ..opts() }).unwrap();
    let ma = metrics(&a);
    assert_eq!(ma.len(), 6);
    // Header, the step-0 evaluation, then one every 500 env steps to 4000.
    assert!(
        ma.values()
            .all(|rows| rows.len() == 10 && rows[1].starts_with("0,")),
        "{ma:?}"
    );
    assert_eq!(ma, metrics(&b));
    let report = std::fs::read_to_string(a.join("report.md")).unwrap();
    assert_eq!(
        report,
        std::fs::read_to_string(b.join("report.md")).unwrap()
    );
    assert!(report.contains("| plain | 2/2 |"), "{report}");
    assert!(
        report.contains("| Welch vs plain: difference, p |"),
        "{report}"
    );
    for f in [
        "testkit-fake-env-curves.svg",
        "testkit-fake-env-curves.png",
        "testkit-fake-env-plain-visits.png",
    ] {
        assert!(a.join("plots").join(f).exists(), "{f}");
    }
    // Visit samples come from every step (the heat maps) and from episode ends.
    let v = &visits(&a)["testkit-fake-env__plain__s0"];
    let steps = v
        .lines()
        .filter(|l| l.contains("\"kind\":\"step\""))
        .count();
    let episodes = v
        .lines()
        .filter(|l| l.contains("\"kind\":\"episode\""))
        .count();
    assert!(steps > 2 * episodes && episodes > 0, "{steps} {episodes}");
    // Running again into a directory with these runs needs --resume; nothing is touched.
    let before = std::fs::read_to_string(a.join("sweep.json")).unwrap();
    let err = sweep(&path, &a, opts()).unwrap_err();
    assert!(format!("{err:#}").contains("--resume"), "{err:#}");
    assert_eq!(
        before,
        std::fs::read_to_string(a.join("sweep.json")).unwrap()
    );
    // With --resume finished runs are skipped and nothing changes.
    let s = sweep(
        &path,
        &a,
        RunOptions {
            resume: true,
            ..opts()
        },
    )
    .unwrap();
    assert_eq!((s.done, s.skipped, s.failed.len()), (0, 6, 0));
    assert_eq!(ma, metrics(&a));
    // --resume into a new directory just starts.
    let c = tmp.path().join("c");
    let s = sweep(
        &path,
        &c,
        RunOptions {
            resume: true,
            ..opts()
        },
    )
    .unwrap();
    assert_eq!(s.done, 6);
    assert_eq!(ma, metrics(&c));
    // A directory of another sweep is refused with or without --resume.
    let other = write(
        tmp.path(),
        "o.toml",
        &manifest_text(4000, 1000).replace("noise = 0.2", "noise = 0.3"),
    );
    for resume in [false, true] {
        let err = sweep(&other, &a, RunOptions { resume, ..opts() }).unwrap_err();
        assert!(format!("{err:#}").contains("different sweep"), "{err:#}");
    }
}

#[test]
fn checkpoints_do_not_change_a_run() {
    setup();
    let tmp = tempfile::tempdir().unwrap();
    // Checkpoints at every update boundary of 500 steps, and none (period beyond the budget).
    // The old trainer truncated every running episode at a boundary: the episode ends (and
    // so the visit lines of episode ends) then differed.
    let (often, never) = (tmp.path().join("often"), tmp.path().join("never"));
    let p = write(tmp.path(), "often.toml", &manifest_text(4000, 100));
    sweep(&p, &often, opts()).unwrap();
    let p = write(tmp.path(), "never.toml", &manifest_text(4000, 100_000));
    sweep(&p, &never, opts()).unwrap();
    assert_eq!(metrics(&often), metrics(&never));
    assert_eq!(visits(&often), visits(&never));
    assert!(
        often
            .join("runs/testkit-fake-env__plain__s0/checkpoint.json")
            .exists()
    );
    assert!(
        !never
            .join("runs/testkit-fake-env__plain__s0/checkpoint.json")
            .exists()
    );
}

#[test]
fn two_shards_merged_give_the_report_of_one_unsharded_run() {
    setup();
    let tmp = tempfile::tempdir().unwrap();
    let path = write(tmp.path(), "m.toml", &manifest_text(2000, 500));
    let (s0, s1, all) = (
        tmp.path().join("s0"),
        tmp.path().join("s1"),
        tmp.path().join("all"),
    );
    for (dir, shard) in [(&s0, (0, 2)), (&s1, (1, 2))] {
        sweep(
            &path,
            dir,
            RunOptions {
                shard: Some(shard),
                ..opts()
            },
        )
        .unwrap();
    }
    assert_eq!(metrics(&s0).len(), 3);
    assert_eq!(metrics(&s1).len(), 3);
    sweep(&path, &all, opts()).unwrap();
    moc_host::report::write_report(&s0, std::slice::from_ref(&s1)).unwrap();
    let merged = std::fs::read_to_string(s0.join("report.md")).unwrap();
    let single = std::fs::read_to_string(all.join("report.md")).unwrap();
    assert_eq!(merged, single);
    assert!(merged.contains("6 runs: 6 done"), "{merged}");
    // Both shards into one directory: each shard's runs are new there, no --resume needed.
    let shared = tmp.path().join("shared");
    for shard in [(0, 2), (1, 2)] {
        sweep(
            &path,
            &shared,
            RunOptions {
                shard: Some(shard),
                ..opts()
            },
        )
        .unwrap();
    }
    assert_eq!(
        std::fs::read_to_string(shared.join("report.md")).unwrap(),
        single
    );
    assert!(moc_host::runner::parse_shard("2/2").is_err());
    // A directory of another sweep (same name and run count, another agent field) is not
    // merged.
    let other_path = write(
        tmp.path(),
        "other.toml",
        &manifest_text(2000, 500).replace("noise = 0.2", "noise = 0.25"),
    );
    let other = tmp.path().join("other");
    sweep(&other_path, &other, opts()).unwrap();
    let err = moc_host::report::write_report(&s0, std::slice::from_ref(&other)).unwrap_err();
    assert!(format!("{err:#}").contains("identical sweep"), "{err:#}");
    let o = moc(&[
        "report",
        s0.to_str().unwrap(),
        "--merge",
        other.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2));
}

#[test]
fn failed_runs_are_reported_the_others_complete_and_the_exit_status_says_so() {
    setup();
    let tmp = tempfile::tempdir().unwrap();
    let text = manifest_text(2000, 500).replace(
        "tasks = [\"testkit/fake-env\"]",
        "tasks = [{ type = \"testkit/fake-env\", panic_at_step = 300 }, \"testkit/fake-env\"]",
    );
    let path = write(tmp.path(), "m.toml", &text);
    let out = tmp.path().join("out");
    let s = sweep(&path, &out, opts()).unwrap();
    assert_eq!((s.done, s.failed.len()), (6, 6));
    for seed in 0..2 {
        let failed = status(&out, &format!("testkit-fake-env-0__plain__s{seed}"));
        assert!(
            failed.contains("failed") && failed.contains("panic_at_step"),
            "{failed}"
        );
        let ok = status(&out, &format!("testkit-fake-env-1__plain__s{seed}"));
        assert!(ok.contains("done"), "{ok}");
    }
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(report.contains("12 runs: 6 done, 6 failed"), "{report}");
    assert!(report.contains("## Failed runs"), "{report}");
    assert!(
        report.contains("testkit-fake-env-0__gain-p1__s1 |"),
        "{report}"
    );
    // The binary exits with 1 (not 0) and still writes the report listing them.
    let out2 = tmp.path().join("out2");
    let o = moc(&[
        "run",
        path.to_str().unwrap(),
        "--out",
        out2.to_str().unwrap(),
        "--jobs",
        "2",
    ]);
    assert_eq!(
        o.status.code(),
        Some(1),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(stderr.contains("6 run(s) failed"), "{stderr}");
    let report2 = std::fs::read_to_string(out2.join("report.md")).unwrap();
    assert_eq!(report, report2);
    // Without --resume, a second run into it exits 2; with it, the failed runs are retried
    // (and fail again) and the exit status stays 1.
    let args = [
        "run",
        path.to_str().unwrap(),
        "--out",
        out2.to_str().unwrap(),
    ];
    assert_eq!(moc(&args).status.code(), Some(2));
    let mut with_resume = args.to_vec();
    with_resume.push("--resume");
    assert_eq!(moc(&with_resume).status.code(), Some(1));
}

#[test]
fn lost_or_broken_files_are_errors_and_short_runs_unfinished() {
    setup();
    let tmp = tempfile::tempdir().unwrap();
    let path = write(tmp.path(), "m.toml", &manifest_text(2000, 500));
    let out = tmp.path().join("out");
    sweep(&path, &out, opts()).unwrap();
    let run = out.join("runs/testkit-fake-env__plain__s0");
    let before = metrics(&out);

    // A checkpoint that exists but cannot be read fails the run: no restart from zero.
    std::fs::write(run.join("checkpoint.json"), "{ not json").unwrap();
    moc_host::runner::store::write_status(&run, moc_host::runner::store::RunState::Running, None)
        .unwrap();
    let s = sweep(
        &path,
        &out,
        RunOptions {
            resume: true,
            ..opts()
        },
    )
    .unwrap();
    assert_eq!(s.failed.len(), 1, "{s:?}");
    assert!(s.failed[0].1.contains("unreadable checkpoint"), "{s:?}");
    assert_eq!(before, metrics(&out), "the run's metrics were kept");

    // A run marked done whose last evaluation is short of the budget is unfinished.
    moc_host::runner::store::write_status(&run, moc_host::runner::store::RunState::Done, None)
        .unwrap();
    let csv = std::fs::read_to_string(run.join("metrics.csv")).unwrap();
    let cut: Vec<&str> = csv.lines().collect();
    std::fs::write(
        run.join("metrics.csv"),
        cut[..cut.len() - 2].join("\n") + "\n",
    )
    .unwrap();
    moc_host::report::write_report(&out, &[]).unwrap();
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(
        report.contains("6 runs: 5 done, 0 failed, 1 unfinished"),
        "{report}"
    );
    assert!(report.contains("| plain | 1/2 |"), "{report}");
    assert!(
        report.contains("testkit-fake-env__plain__s0 (marked done, but its last evaluation is at 1504 of 2000 env steps)"),
        "{report}"
    );

    // A malformed metrics line is an error of `moc report` naming the file and the line.
    let mut lines: Vec<String> = csv.lines().map(str::to_string).collect();
    lines[1] = lines[1].replacen(',', ",not-a-number", 1);
    std::fs::write(run.join("metrics.csv"), lines.join("\n") + "\n").unwrap();
    let err = format!(
        "{:#}",
        moc_host::report::write_report(&out, &[]).unwrap_err()
    );
    assert!(
        err.contains("metrics.csv") && err.contains("line 2"),
        "{err}"
    );
    std::fs::write(run.join("metrics.csv"), &csv).unwrap();
    // So is a malformed visits line.
    let v = run.join("visits.jsonl");
    let text = std::fs::read_to_string(&v).unwrap();
    std::fs::write(&v, format!("{text}{{\"t\":\n")).unwrap();
    let err = format!(
        "{:#}",
        moc_host::report::write_report(&out, &[]).unwrap_err()
    );
    assert!(
        err.contains("visits.jsonl") && err.contains("line"),
        "{err}"
    );
}

/// A reader of TensorBoard event files written independently of the writer: TFRecord framing
/// with masked CRC-32C checks (as TensorBoard's loader checks them) and the protobuf schema of
/// `tensorflow/core/util/event.proto` (only the fields a scalar needs).
mod tensorboard {
    use prost::Message;

    #[derive(Clone, PartialEq, Message)]
    pub struct Event {
        #[prost(double, tag = "1")]
        pub wall_time: f64,
        #[prost(int64, tag = "2")]
        pub step: i64,
        #[prost(string, optional, tag = "3")]
        pub file_version: Option<String>,
        #[prost(message, optional, tag = "5")]
        pub summary: Option<Summary>,
    }

    #[derive(Clone, PartialEq, Message)]
    pub struct Summary {
        #[prost(message, repeated, tag = "1")]
        pub value: Vec<Value>,
    }

    #[derive(Clone, PartialEq, Message)]
    pub struct Value {
        #[prost(string, tag = "1")]
        pub tag: String,
        #[prost(float, optional, tag = "2")]
        pub simple_value: Option<f32>,
    }

    /// One scalar of an event file.
    #[derive(Debug)]
    pub struct Scalar {
        pub step: i64,
        pub tag: String,
        pub value: f32,
    }

    fn masked_crc32c(data: &[u8]) -> u32 {
        let mut crc = !0u32;
        for &b in data {
            crc ^= b as u32;
            for _ in 0..8 {
                crc = if crc & 1 == 1 {
                    (crc >> 1) ^ 0x82F6_3B78
                } else {
                    crc >> 1
                };
            }
        }
        let crc = !crc;
        crc.rotate_right(15).wrapping_add(0xa282_ead8)
    }

    /// Every scalar of the file, checking the framing, both CRCs of every record, and that
    /// the first event is the file version.
    pub fn read_scalars(path: &std::path::Path) -> Result<Vec<Scalar>, String> {
        let bytes = std::fs::read(path).map_err(|e| e.to_string())?;
        let (mut at, mut out, mut first) = (0usize, vec![], true);
        let u32_at = |i: usize| u32::from_le_bytes(bytes[i..i + 4].try_into().unwrap());
        while at < bytes.len() {
            if bytes.len() - at < 12 {
                return Err(format!("truncated record header at byte {at}"));
            }
            let len = u64::from_le_bytes(bytes[at..at + 8].try_into().unwrap()) as usize;
            if u32_at(at + 8) != masked_crc32c(&bytes[at..at + 8]) {
                return Err(format!("bad length CRC at byte {at}"));
            }
            let data = at + 12;
            if bytes.len() < data + len + 4 {
                return Err(format!("truncated record at byte {at}"));
            }
            if u32_at(data + len) != masked_crc32c(&bytes[data..data + len]) {
                return Err(format!("bad data CRC at byte {at}"));
            }
            let event = Event::decode(&bytes[data..data + len]).map_err(|e| e.to_string())?;
            if first && event.file_version.as_deref() != Some("brain.Event:2") {
                return Err("the first event is not the file version".into());
            }
            first = false;
            for v in event.summary.map(|s| s.value).unwrap_or_default() {
                out.push(Scalar {
                    step: event.step,
                    tag: v.tag,
                    value: v.simple_value.ok_or("a value without simple_value")?,
                });
            }
            at = data + len + 4;
        }
        Ok(out)
    }
}

#[test]
fn tensorboard_events_hold_training_curriculum_and_evaluation_scalars() {
    setup();
    let tmp = tempfile::tempdir().unwrap();
    let text = r#"
name = "tb"
seeds = [0]
budget = 2000
n_envs = 2
eval = { every = 500, episodes = 2 }
tasks = ["testkit/fake-env"]
agent = { type = "testkit/fake-agent" }

[[methods]]
name = "moc"
curriculum = { type = "moc", outer_batch = 16 }
"#;
    let path = write(tmp.path(), "m.toml", text);
    let out = tmp.path().join("out");
    sweep(&path, &out, opts()).unwrap();
    let run = out.join("runs/testkit-fake-env__moc__s0");
    let events = tensorboard::read_scalars(&run.join(moc_host::runlog::EVENTS_FILE)).unwrap();
    let of = |tag: &str| -> Vec<(i64, f32)> {
        events
            .iter()
            .filter(|e| e.tag == tag)
            .map(|e| (e.step, e.value))
            .collect()
    };
    // One evaluation scalar per metrics.csv row, at the same env steps and values.
    let rows = moc_host::runlog::read_metrics(&run.join("metrics.csv")).unwrap();
    let eval = of("eval/fractional_success");
    assert_eq!(eval.len(), rows.len());
    let steps: Vec<u64> = rows.iter().map(|r| r.env_steps).collect();
    assert_eq!(steps.len(), 5, "{steps:?}");
    assert_eq!(steps[0], 0, "the step-0 evaluation is logged too");
    for ((step, v), row) in eval.iter().zip(&rows) {
        assert_eq!(*step as u64, row.env_steps);
        assert_eq!(*v, row.fractional_success as f32);
    }
    // The agent's stats and the trainer's rollout stats, once per update (2 copies x 16
    // steps), and the curriculum's (MOC's outer loss) under their own names.
    let updates = of("train/updates");
    assert_eq!(updates.len(), 2000usize.div_ceil(32), "{updates:?}");
    assert_eq!(updates[0], (32, 1.0));
    assert_eq!(updates[3], (128, 4.0));
    assert_eq!(of("rollout/env_steps_per_second").len(), updates.len());
    assert!(!of("rollout/episode_reward").is_empty());
    let outer = of("curriculum/moc/outer_loss");
    assert!(
        !outer.is_empty() && outer.iter().all(|(_, v)| v.is_finite()),
        "{outer:?}"
    );
}

#[test]
fn a_sweep_killed_half_way_resumes_to_the_metrics_of_an_uninterrupted_one() {
    setup();
    let bin = moc_integration_tests::moc_bin();
    assert!(
        bin.exists(),
        "{} missing: cargo build --workspace first",
        bin.display()
    );
    let tmp = tempfile::tempdir().unwrap();
    let path = write(tmp.path(), "m.toml", &manifest_text(400_000, 20_000));
    let (killed, whole) = (tmp.path().join("killed"), tmp.path().join("whole"));
    let args = |out: &Path| {
        vec![
            "run".to_string(),
            path.display().to_string(),
            "--out".into(),
            out.display().to_string(),
            "--jobs".into(),
            "2".into(),
        ]
    };
    let mut child = Command::new(&bin).args(args(&killed)).spawn().unwrap();
    let start = Instant::now();
    let first = killed
        .join("runs")
        .join("testkit-fake-env__plain__s0")
        .join("checkpoint.json");
    while !first.exists() {
        assert!(
            start.elapsed() < Duration::from_secs(120),
            "no checkpoint appeared"
        );
        assert!(
            child.try_wait().unwrap().is_none(),
            "finished before the first checkpoint"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    let statuses: Vec<String> = metrics(&killed)
        .keys()
        .map(|id| status(&killed, id))
        .collect();
    assert!(
        statuses.iter().any(|s| !s.contains("done")),
        "every run finished before the kill: {statuses:?}"
    );
    // Without --resume the started runs are refused (exit 2); with it they continue (and a
    // second --resume is a no-op).
    let st = Command::new(&bin).args(args(&killed)).output().unwrap();
    assert_eq!(st.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&st.stderr).contains("--resume"));
    for _ in 0..2 {
        let st = Command::new(&bin)
            .args(args(&killed))
            .arg("--resume")
            .status()
            .unwrap();
        assert!(st.success());
    }
    let st = Command::new(&bin).args(args(&whole)).status().unwrap();
    assert!(st.success());
    let (mk, mw) = (metrics(&killed), metrics(&whole));
    assert_eq!(mk.len(), 6);
    assert!(
        mw.values()
            .all(|rows| rows.len() == 10 && rows[1].starts_with("0,")),
        "{mw:?}"
    );
    assert_eq!(mk, mw);
    assert_eq!(visits(&killed), visits(&whole));
    assert_eq!(
        std::fs::read_to_string(killed.join("report.md")).unwrap(),
        std::fs::read_to_string(whole.join("report.md")).unwrap()
    );
}

#[test]
fn every_run_of_a_sweep_saves_moc_to_its_own_file() {
    setup();
    let tmp = tempfile::tempdir().unwrap();
    let pre = tmp.path().join("pre");
    let text = format!(
        r#"
name = "save"
seeds = [0, 1]
budget = 128
n_envs = 2
tasks = ["testkit/fake-env"]
agent = {{ type = "testkit/fake-agent" }}

[[methods]]
name = "moc"
curriculum = {{ type = "moc", outer_batch = 16, save_to = "{}/hyper.json" }}
"#,
        pre.display()
    );
    let path = write(tmp.path(), "m.toml", &text);
    let s = sweep(&path, &tmp.path().join("out"), opts()).unwrap();
    assert_eq!(s.done, 2, "{s:?}");
    let mut files: Vec<String> = std::fs::read_dir(&pre)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    files.sort();
    // Before, both seeds wrote (and raced on) one hyper.json.
    assert_eq!(
        files,
        [
            "hyper.testkit-fake-env__moc__s0.json",
            "hyper.testkit-fake-env__moc__s1.json"
        ]
    );
    let a = std::fs::read_to_string(pre.join(&files[0])).unwrap();
    let b = std::fs::read_to_string(pre.join(&files[1])).unwrap();
    assert_ne!(a, b, "each seed's own Hyper-RNN");
}

#[test]
fn every_shipped_manifest_validates() {
    setup();
    moc_host::runner::prepare(
        moc_host::runner::QUICKSTART_FILE,
        moc_host::runner::QUICKSTART,
        Path::new("."),
    )
    .unwrap_or_else(|e| panic!("{e}"));
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/manifests");
    let mut n = 0;
    for e in std::fs::read_dir(&dir).unwrap() {
        let path = e.unwrap().path();
        if path.extension().is_some_and(|x| x == "toml") {
            let text = std::fs::read_to_string(&path).unwrap();
            let file = path.display().to_string();
            // The claims file is not a sweep manifest; stage 2 of the memory pre-training
            // needs the file stage 1 writes (tests/moc.rs validates it after running stage 1).
            if text.contains("[[claims]]") || text.contains("pretrained =") {
                continue;
            }
            moc_host::runner::prepare(&file, &text, &dir).unwrap_or_else(|e| panic!("{e}"));
            n += 1;
        }
    }
    assert!(n >= 2, "{n} manifests");
}

/// What a new user runs first, through the binary: `moc run` with no manifest runs the
/// built-in quickstart (five methods x three seeds on point-maze) and writes its report.
/// Catches a quickstart that is not run when the manifest is omitted, runs that fail or are
/// left unfinished, a sweep of another size, and a report without its verdicts against the
/// reference (one line per method: beats / loses to / is not distinguishable from `ppo`).
/// 750k env steps: 3 minutes at load 14 on 2 cores, so not in the default run; `.ci/run`
/// runs it with `--ignored`.
#[test]
#[ignore = "the whole quickstart (minutes); .ci/run runs it: cargo test --workspace --test runner -- --ignored"]
fn moc_run_with_no_manifest_runs_the_quickstart_and_reports_verdicts() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("quickstart");
    let o = moc(&["run", "--out", out.to_str().unwrap()]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stderr}");
    let mut ids: Vec<String> = std::fs::read_dir(out.join("runs"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    ids.sort();
    let methods = ["alp-gmm", "goal-gan", "moc", "ppo", "random"];
    let want: Vec<String> = methods
        .iter()
        .flat_map(|m| (0..3).map(move |s| format!("point-maze__{m}__s{s}")))
        .collect();
    assert_eq!(ids, want, "the quickstart's 15 runs");
    for id in &ids {
        let s = status(&out, id);
        assert!(s.contains("\"done\""), "{id}: {s}");
    }
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(report.contains("15 runs: 15 done"), "{report}");
    assert!(report.contains("## Against the reference"), "{report}");
    for m in methods.iter().filter(|m| **m != "ppo") {
        let verdicts = [
            format!("**{m} beats ppo**: P = "),
            format!("**{m} loses to ppo**: P = "),
            format!("- {m} is not distinguishable from ppo: P = "),
        ];
        let lines = report
            .lines()
            .filter(|l| verdicts.iter().any(|v| l.contains(v.as_str())))
            .count();
        assert!(lines >= 1, "no verdict line for {m}: {report}");
    }
}
