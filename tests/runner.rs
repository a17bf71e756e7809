//! Integration tests of the manifest runner and reports (`moc run`, `moc report`), on the test
//! kit's fake env and fake agent so they are fast.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use moc_host::cli::{ReportArgs, RunArgs};
use moc_host::runner::manifest;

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

fn run_args(manifest: &Path, out: &Path) -> RunArgs {
    RunArgs {
        manifest: Some(manifest.to_path_buf()),
        out: Some(out.to_path_buf()),
        jobs: Some(2),
        shard: None,
        resume: false,
        no_report: false,
    }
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

fn status(out: &Path, id: &str) -> String {
    std::fs::read_to_string(out.join("runs").join(id).join("status.json")).unwrap_or_default()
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
    // Random draws are seeded: the same every time.
    assert_eq!(m.expand(), again.expand());
}

#[test]
fn bad_inputs_name_file_field_and_choices_and_write_nothing() {
    setup();
    let tmp = tempfile::tempdir().unwrap();
    let good = manifest_text(4000, 1000);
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
            vec!["methods[1]", "rollout_steps"],
        ),
        (
            "unknown plugin field",
            good.replace("rollout_steps = 8", "rollout_stepz = 8"),
            vec!["methods[1]", "agent.rollout_stepz", "rollout_steps"],
        ),
        (
            "unknown manifest field",
            good.replace("n_envs = 2", "n_env = 2"),
            vec!["n_env", "unknown field", "n_envs"],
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
            "unknown reference",
            good.replace("reference = \"plain\"", "reference = \"gain\""),
            vec!["reference", "gain/p0"],
        ),
        (
            "sweep of a missing table",
            good.replace("\"agent.gain\"", "\"teacher.fit_rate\""),
            vec!["methods[1].sweep", "teacher"],
        ),
    ];
    for (what, text, needles) in cases {
        let path = write(tmp.path(), "bad.toml", &text);
        let out = tmp.path().join("out");
        let err = moc_host::runner::cli_run(&run_args(&path, &out)).expect_err(what);
        let msg = format!("{err:#}");
        assert!(!msg.contains('\n'), "{what}: not one line: {msg}");
        assert!(msg.contains("bad.toml"), "{what}: no file in {msg}");
        for n in needles {
            assert!(msg.contains(n), "{what}: `{n}` missing in: {msg}");
        }
        assert!(!out.exists(), "{what}: wrote {}", out.display());
    }
    // Through the binary: one line and exit code 2.
    let bin = moc_integration_tests::moc_bin();
    if bin.exists() {
        let path = write(
            tmp.path(),
            "bad.toml",
            &good.replace("budget = 4000", "budget = 0"),
        );
        let out = tmp.path().join("out");
        let o = Command::new(&bin)
            .args([
                "run",
                path.to_str().unwrap(),
                "--out",
                out.to_str().unwrap(),
            ])
            .output()
            .unwrap();
        assert_eq!(o.status.code(), Some(2));
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert_eq!(stderr.trim().lines().count(), 1, "{stderr}");
        assert!(stderr.contains("budget"), "{stderr}");
        assert!(!out.exists());
    }
}

#[test]
fn same_manifest_twice_gives_identical_metrics_and_report() {
    setup();
    let tmp = tempfile::tempdir().unwrap();
    let path = write(tmp.path(), "m.toml", &manifest_text(4000, 1000));
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    moc_host::runner::cli_run(&run_args(&path, &a)).unwrap();
    moc_host::runner::cli_run(&RunArgs {
        jobs: Some(1),
        ..run_args(&path, &b)
    })
    .unwrap();
    let ma = metrics(&a);
    assert_eq!(ma.len(), 6);
    assert!(ma.values().all(|rows| rows.len() == 9), "{ma:?}");
    assert_eq!(ma, metrics(&b));
    let report = std::fs::read_to_string(a.join("report.md")).unwrap();
    assert_eq!(
        report,
        std::fs::read_to_string(b.join("report.md")).unwrap()
    );
    assert!(report.contains("| plain | 2/2 |"), "{report}");
    assert!(report.contains("Welch t-test against `plain`"), "{report}");
    for f in [
        "testkit-fake-env-curves.svg",
        "testkit-fake-env-curves.png",
        "testkit-fake-env-plain-visits.png",
    ] {
        assert!(a.join("plots").join(f).exists(), "{f}");
    }
    // Re-running into a finished directory skips everything and changes nothing.
    moc_host::runner::cli_run(&run_args(&path, &a)).unwrap();
    assert_eq!(ma, metrics(&a));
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
    for (dir, shard) in [(&s0, "0/2"), (&s1, "1/2")] {
        moc_host::runner::cli_run(&RunArgs {
            shard: Some(shard.into()),
            ..run_args(&path, dir)
        })
        .unwrap();
    }
    assert_eq!(metrics(&s0).len(), 3);
    assert_eq!(metrics(&s1).len(), 3);
    moc_host::runner::cli_run(&run_args(&path, &all)).unwrap();
    moc_host::report::cli_report(&ReportArgs {
        dir: s0.clone(),
        merge: vec![s1.clone()],
    })
    .unwrap();
    let merged = std::fs::read_to_string(s0.join("report.md")).unwrap();
    let single = std::fs::read_to_string(all.join("report.md")).unwrap();
    assert_eq!(merged, single);
    assert!(merged.contains("6 runs: 6 done"), "{merged}");
    let err = moc_host::runner::cli_run(&RunArgs {
        shard: Some("2/2".into()),
        ..run_args(&path, &s0)
    })
    .unwrap_err();
    assert!(err.to_string().contains("--shard"), "{err}");
}

#[test]
fn a_panicking_run_is_reported_failed_and_the_others_complete() {
    setup();
    let tmp = tempfile::tempdir().unwrap();
    let text = manifest_text(2000, 500).replace(
        "tasks = [\"testkit/fake-env\"]",
        "tasks = [{ type = \"testkit/fake-env\", panic_at_step = 300 }, \"testkit/fake-env\"]",
    );
    let path = write(tmp.path(), "m.toml", &text);
    let out = tmp.path().join("out");
    moc_host::runner::cli_run(&run_args(&path, &out)).unwrap();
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
    // Re-run into the same directory (and once more with --resume, a no-op then).
    let st = Command::new(&bin).args(args(&killed)).status().unwrap();
    assert!(st.success());
    let st = Command::new(&bin)
        .args(args(&killed))
        .arg("--resume")
        .status()
        .unwrap();
    assert!(st.success());
    let st = Command::new(&bin).args(args(&whole)).status().unwrap();
    assert!(st.success());
    let (mk, mw) = (metrics(&killed), metrics(&whole));
    assert_eq!(mk.len(), 6);
    assert!(mw.values().all(|rows| rows.len() == 9), "{mw:?}");
    assert_eq!(mk, mw);
}
