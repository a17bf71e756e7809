//! `moc run MANIFEST --tasks A,B --methods X,Y`: a part of a sweep runs alone into the sweep's
//! output layout, so parts run separately and a later report sees their union. On the test
//! kit's fake env and agent (seconds).

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::Command;

use moc_host::runner::{RunRequest, Selection};

const TASK_0: &str = "testkit/fake-env#0";
const TASK_1: &str = "testkit/fake-env#1";

/// Two tasks x (a plain method, a method swept over two points) x two seeds: 12 runs.
const MANIFEST: &str = r#"
name = "parts"
seeds = [0, 1]
budget = 800
n_envs = 2
eval = { every = 200, episodes = 3 }
tasks = ["testkit/fake-env", { type = "testkit/fake-env", success_radius = 0.3 }]
agent = { type = "testkit/fake-agent", noise = 0.2 }
reference = "plain"

[[methods]]
name = "plain"

[[methods]]
name = "gain"
agent = { rollout_steps = 8 }
sweep = { mode = "grid", params = { "agent.gain" = [1.0, 3.0] } }
"#;

fn manifest_file(dir: &Path) -> PathBuf {
    moc_host::link_builtin_plugins();
    let path = dir.join("m.toml");
    std::fs::write(&path, MANIFEST).unwrap();
    path
}

fn names(list: &[&str]) -> Option<Vec<String>> {
    Some(list.iter().map(|s| s.to_string()).collect())
}

/// `moc run` with the report, as the CLI and moc-py call it.
fn run_part(manifest: &Path, out: &Path, selection: Selection) -> moc_host::runner::RunResult {
    let request = RunRequest {
        manifest: Some(manifest.to_path_buf()),
        out: Some(out.to_path_buf()),
        jobs: Some(2),
        selection,
        ..RunRequest::default()
    };
    let (result, report) = moc_host::cli::run_then_report(&request, false).unwrap();
    assert!(
        result.summary.failed.is_empty(),
        "{:?}",
        result.summary.failed
    );
    assert_eq!(report, Some(out.join("report.md")));
    result
}

/// The run directories of `out` that finished (`status.json` says done).
fn finished_runs(out: &Path) -> BTreeSet<String> {
    std::fs::read_dir(out.join("runs"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| {
            std::fs::read_to_string(p.join("status.json")).is_ok_and(|s| s.contains("done"))
        })
        .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
        .collect()
}

#[test]
fn a_part_of_a_sweep_runs_exactly_its_cells() {
    let tmp = tempfile::tempdir().unwrap();
    let manifest = manifest_file(tmp.path());
    let out = tmp.path().join("out");
    let selection = Selection {
        tasks: names(&[TASK_1]),
        methods: names(&["gain"]),
    };
    let result = run_part(&manifest, &out, selection);
    // A swept method by its manifest name: both points, on the one task, both seeds.
    let want: BTreeSet<String> = ["p0", "p1"]
        .iter()
        .flat_map(|p| (0..2).map(move |s| format!("testkit-fake-env-1__gain-{p}__s{s}")))
        .collect();
    assert_eq!(finished_runs(&out), want);
    assert_eq!(result.summary.done, 4);
    // The output layout is the whole sweep's: sweep.json lists all 12 runs.
    let sweep: moc_host::runner::manifest::Expanded =
        serde_json::from_str(&std::fs::read_to_string(out.join("sweep.json")).unwrap()).unwrap();
    assert_eq!(sweep.runs.len(), 12);

    // One sweep point by its expanded name, the other task.
    let out2 = tmp.path().join("out2");
    let one_point = Selection {
        tasks: names(&[TASK_0]),
        methods: names(&["gain/p1", "plain"]),
    };
    run_part(&manifest, &out2, one_point);
    let want: BTreeSet<String> = ["gain-p1", "plain"]
        .iter()
        .flat_map(|m| (0..2).map(move |s| format!("testkit-fake-env-0__{m}__s{s}")))
        .collect();
    assert_eq!(finished_runs(&out2), want);
}

#[test]
fn unknown_names_are_one_line_errors_naming_the_flag_and_the_valid_names() {
    let tmp = tempfile::tempdir().unwrap();
    let manifest = manifest_file(tmp.path());
    let bin = moc_integration_tests::moc_bin();
    assert!(
        bin.exists(),
        "{}: cargo build --workspace first",
        bin.display()
    );
    let out = tmp.path().join("out");
    let run = |flag: &str, value: &str| {
        let o = Command::new(&bin)
            .args(["run", manifest.to_str().unwrap(), "--out"])
            .arg(&out)
            .args([flag, value])
            .output()
            .unwrap();
        (
            o.status.code(),
            String::from_utf8_lossy(&o.stderr).into_owned(),
        )
    };
    let (code, err) = run("--tasks", &format!("{TASK_0},reaching"));
    assert_eq!(code, Some(2), "{err}");
    assert_eq!(
        err,
        format!(
            "moc: error: --tasks: no task `reaching` in sweep `parts` (valid: {TASK_0}, {TASK_1})\n"
        )
    );
    let (code, err) = run("--methods", "plain,gain/p7");
    assert_eq!(code, Some(2), "{err}");
    assert_eq!(
        err,
        "moc: error: --methods: no method `gain/p7` in sweep `parts` (valid: plain, gain)\n"
    );
    let (code, err) = run("--methods", "plain,");
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("--methods \"plain,\": expected comma-separated names"),
        "{err}"
    );
    assert!(!out.exists(), "a refused selection writes nothing");
}

/// The report of two parts run one after the other into one directory is the report of the
/// whole sweep run at once: the same tables, the same numbers.
#[test]
fn two_parts_report_as_the_whole_sweep() {
    let tmp = tempfile::tempdir().unwrap();
    let manifest = manifest_file(tmp.path());
    let whole = tmp.path().join("whole");
    run_part(&manifest, &whole, Selection::default());
    let parts = tmp.path().join("parts");
    let first = run_part(
        &manifest,
        &parts,
        Selection {
            tasks: None,
            methods: names(&["gain"]),
        },
    );
    assert_eq!(first.summary.done, 8);
    let second = run_part(
        &manifest,
        &parts,
        Selection {
            tasks: names(&[TASK_0, TASK_1]),
            methods: names(&["plain"]),
        },
    );
    assert_eq!(second.summary.done, 4);
    assert_eq!(finished_runs(&parts), finished_runs(&whole));
    let report = |dir: &Path| {
        moc_host::report::report(&moc_host::report::ReportRequest {
            dir: dir.to_path_buf(),
            json: true,
            ..Default::default()
        })
        .unwrap();
        let md = std::fs::read_to_string(dir.join("report.md")).unwrap();
        let json: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("report.json")).unwrap())
                .unwrap();
        (md, json)
    };
    let (whole_md, whole_json) = report(&whole);
    let (parts_md, parts_json) = report(&parts);
    assert!(
        !whole_md.contains("Unfinished runs"),
        "the whole sweep finished:\n{whole_md}"
    );
    assert_eq!(parts_json, whole_json, "the same estimates");
    assert_eq!(parts_md, whole_md, "the same report");
}
