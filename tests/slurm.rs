//! `moc slurm`: submission, scripts, failed tasks in the report, `moc slurm status`, resume.
//!
//! Without Slurm: a fake `sbatch`/`squeue`/`scancel` on PATH records what `moc slurm` submits,
//! and the written scripts are run by hand with bash the way Slurm runs them (a task's output
//! into its log, SIGTERM to its process group for a cancel), on the test kit's fake env.
//!
//! With Slurm: `real_slurm_*` (ignored unless asked for: `.ci/run` starts a single-node cluster
//! with `tests/slurm/cluster.sh` and runs `cargo test --test slurm -- --ignored`) submits a tiny
//! point-maze manifest as a 2-shard array, compares the merged report with a local `moc run`,
//! then cancels a task of a second submission and resumes it.

use std::collections::BTreeMap;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

/// Four runs on the fake env (run k is in shard k % 2), long enough to be cancelled mid-run.
const FAKE_MANIFEST: &str = r#"
name = "fake-slurm"
seeds = [0, 1]
budget = 400000
n_envs = 2
eval = { every = 100000, episodes = 3 }
checkpoint_every = 5000
tasks = ["testkit/fake-env"]
agent = { type = "testkit/fake-agent", noise = 0.2 }
reference = "plain"

[[methods]]
name = "plain"

[[methods]]
name = "fast"
agent = { rollout_steps = 8 }

[slurm]
account = "proj"
mem_per_cpu = "1G"
"#;

fn moc_bin() -> PathBuf {
    let bin = moc_integration_tests::moc_bin();
    assert!(
        bin.exists(),
        "{} missing: cargo build --workspace first",
        bin.display()
    );
    bin
}

/// A directory of fake Slurm commands: `sbatch` prints job ids 100, 101, ... and appends its
/// arguments to `calls`, `scancel` appends `scancel ARGS`, `squeue` shows an empty queue.
/// `sbatch` fails on call number `$FAKE_SBATCH_FAIL_AT` (1-based) if set.
fn fake_slurm(dir: &Path) -> PathBuf {
    let bin = dir.join("fake-slurm");
    std::fs::create_dir_all(&bin).unwrap();
    let write = |name: &str, body: &str| {
        let p = bin.join(name);
        std::fs::write(&p, format!("#!/bin/sh\n{body}")).unwrap();
        Command::new("chmod").arg("+x").arg(&p).status().unwrap();
    };
    write(
        "sbatch",
        r#"d=$(dirname "$0")
n=$(cat "$d/count" 2>/dev/null || echo 0); n=$((n + 1)); echo $n > "$d/count"
if [ "$n" = "${FAKE_SBATCH_FAIL_AT:-}" ]; then
  echo "sbatch: error: Batch job submission failed: Job dependency problem" >&2; exit 1
fi
echo "sbatch $*" >> "$d/calls"
echo $((99 + n))
"#,
    );
    write(
        "scancel",
        "echo \"scancel $*\" >> \"$(dirname \"$0\")/calls\"\n",
    );
    write("squeue", "exit 0\n");
    bin
}

fn calls(fake: &Path) -> Vec<String> {
    std::fs::read_to_string(fake.join("calls"))
        .unwrap_or_default()
        .lines()
        .map(str::to_string)
        .collect()
}

/// Runs `moc ARGS` with the fake Slurm commands first on PATH.
fn moc(fake: &Path, args: &[&str]) -> Output {
    let path = format!(
        "{}:{}",
        fake.display(),
        std::env::var("PATH").unwrap_or_default()
    );
    Command::new(moc_bin())
        .args(args)
        .env("PATH", path)
        .output()
        .unwrap()
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

/// Every run's metrics without the wall-clock column, by run id.
fn metrics(out: &Path) -> BTreeMap<String, Vec<String>> {
    let mut m = BTreeMap::new();
    for e in std::fs::read_dir(out.join("runs")).unwrap() {
        let dir = e.unwrap().path();
        let Ok(text) = std::fs::read_to_string(dir.join("metrics.csv")) else {
            continue;
        };
        let rows = text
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

fn read(p: &Path) -> String {
    std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

/// Runs array task `task` of `DIR/slurm/array.sbatch` as Slurm would: bash, with
/// `SLURM_ARRAY_TASK_ID` set and its output into its log, in its own process group.
fn spawn_task(out: &Path, job: &str, task: usize) -> Child {
    let log = out
        .join("slurm")
        .join("logs")
        .join(format!("array-{job}_{task}.log"));
    let file = std::fs::File::create(&log).unwrap();
    Command::new("bash")
        .arg(out.join("slurm").join("array.sbatch"))
        .env("SLURM_ARRAY_TASK_ID", task.to_string())
        .env_remove("SLURM_CPUS_PER_TASK")
        .stdout(file.try_clone().unwrap())
        .stderr(file)
        .process_group(0)
        .spawn()
        .unwrap()
}

fn wait_for(what: &str, limit: Duration, mut done: impl FnMut() -> bool) {
    let start = Instant::now();
    while !done() {
        assert!(start.elapsed() < limit, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(10));
    }
}

#[test]
fn invalid_input_is_the_same_one_line_error_as_moc_run_and_submits_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let fake = fake_slurm(tmp.path());
    let m = tmp.path().join("m.toml");
    let out = tmp.path().join("out");
    let out_s = out.display().to_string();
    let cases: Vec<(&str, String, Vec<&str>, Vec<&str>)> = vec![
        (
            "a manifest field",
            FAKE_MANIFEST.replace("budget = 400000", "budget = 0"),
            vec![],
            vec!["m.toml: budget: must be a positive integer, got 0"],
        ),
        (
            "an unknown [slurm] key",
            FAKE_MANIFEST.replace("account =", "acount ="),
            vec![],
            vec!["m.toml: slurm.acount: unknown sbatch option `acount` (did you mean `account`?"],
        ),
        (
            "a [slurm] key moc sets",
            FAKE_MANIFEST.replace("account = \"proj\"", "array = \"0-9\""),
            vec![],
            vec!["m.toml: slurm.array:", "--shards"],
        ),
        (
            "a bad time limit",
            FAKE_MANIFEST.into(),
            vec!["--time", "2h"],
            vec!["--time: time limit \"2h\": expected MINUTES"],
        ),
        (
            "zero shards",
            FAKE_MANIFEST.into(),
            vec!["--shards", "0"],
            vec!["--shards 0: the sweep has 4 run(s)"],
        ),
        (
            "more shards than runs",
            FAKE_MANIFEST.into(),
            vec!["--shards", "5"],
            vec!["--shards 5: the sweep has 4 run(s)"],
        ),
        (
            "a bad partition",
            FAKE_MANIFEST.into(),
            vec!["--partition", "a;b"],
            vec!["--partition: partition \"a;b\""],
        ),
        (
            "zero cpus",
            FAKE_MANIFEST.into(),
            vec!["--cpus-per-task", "0"],
            vec!["--cpus-per-task 0"],
        ),
    ];
    for (what, manifest, extra, expected) in cases {
        std::fs::write(&m, &manifest).unwrap();
        let mut args = vec!["slurm", m.to_str().unwrap(), "--out", &out_s];
        args.extend(extra.iter().copied());
        let o = moc(&fake, &args);
        let err = text(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{what}: {err}");
        assert_eq!(err.lines().count(), 1, "{what}: {err}");
        assert!(err.starts_with("moc: error: "), "{what}: {err}");
        for e in expected {
            assert!(err.contains(e), "{what}: expected {e:?} in {err}");
        }
        assert!(!out.exists(), "{what}: {} was written", out.display());
        assert!(
            calls(&fake).is_empty(),
            "{what}: submitted {:?}",
            calls(&fake)
        );
        if extra.is_empty() {
            // The manifest's errors are `moc run`'s, word for word.
            let run = moc(&fake, &["run", m.to_str().unwrap(), "--out", &out_s]);
            assert_eq!(text(&run.stderr), err, "{what}");
            assert!(!out.exists(), "{what}: moc run wrote {}", out.display());
        }
    }
    // An output directory #SBATCH --output cannot hold.
    std::fs::write(&m, FAKE_MANIFEST).unwrap();
    let spaced = tmp.path().join("with space");
    let o = moc(
        &fake,
        &[
            "slurm",
            m.to_str().unwrap(),
            "--out",
            spaced.to_str().unwrap(),
        ],
    );
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o.stderr).contains("#SBATCH lines cannot hold this path"));
    assert!(!spaced.exists() && calls(&fake).is_empty());
}

#[test]
fn the_slurm_table_round_trips_and_is_not_part_of_the_sweep() {
    moc_host::link_builtin_plugins();
    use moc_host::runner::manifest::parse;
    let base = Path::new(".");
    let m = parse("m.toml", FAKE_MANIFEST, base).unwrap();
    let lines: Vec<String> = m.slurm.iter().map(|d| d.line()).collect();
    assert_eq!(
        lines,
        ["#SBATCH --account=proj", "#SBATCH --mem-per-cpu=1G"]
    );
    let canonical = m.to_toml();
    assert_eq!(parse("again.toml", &canonical, base).unwrap(), m);
    // Site settings may change between a submission and its --resume: same sweep.json.
    let other = FAKE_MANIFEST.replace("account = \"proj\"", "qos = \"long\"\nexclusive = true");
    let without = FAKE_MANIFEST.split("[slurm]").next().unwrap();
    let (a, b) = (
        parse("a", &other, base).unwrap(),
        parse("b", without, base).unwrap(),
    );
    assert_eq!(a.slurm.len(), 3);
    assert!(b.slurm.is_empty());
    assert_eq!(a.expand(), m.expand());
    assert_eq!(b.expand(), m.expand());
}

#[test]
fn dry_run_prints_both_scripts_and_writes_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let fake = fake_slurm(tmp.path());
    let m = tmp.path().join("m.toml");
    std::fs::write(&m, FAKE_MANIFEST).unwrap();
    let out = tmp.path().join("out");
    let o = moc(
        &fake,
        &[
            "slurm",
            m.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--shards",
            "3",
            "--time",
            "1:00:00",
            "--partition",
            "short",
            "--dry-run",
        ],
    );
    assert!(o.status.success(), "{}", text(&o.stderr));
    let s = text(&o.stdout);
    let array = format!("# {}\n", out.join("slurm/array.sbatch").display());
    let report = format!("# {}\n", out.join("slurm/report.sbatch").display());
    assert!(s.starts_with(&array), "{s}");
    assert!(s.contains(&report), "{s}");
    for line in [
        "#SBATCH --array=0-2",
        "#SBATCH --time=1:00:00",
        "#SBATCH --partition=short",
        "#SBATCH --account=proj",
        "#SBATCH --mem-per-cpu=1G",
        "--shard \"$SLURM_ARRAY_TASK_ID/3\"",
        &format!("report {}", out.display()),
    ] {
        assert!(s.contains(line), "missing {line:?} in\n{s}");
    }
    assert!(!out.exists());
    assert!(calls(&fake).is_empty());
}

#[test]
fn submission_cancelled_task_report_status_and_resume_with_the_scripts_run_by_hand() {
    let tmp = tempfile::tempdir().unwrap();
    let fake = fake_slurm(tmp.path());
    let m = tmp.path().join("m.toml");
    std::fs::write(&m, FAKE_MANIFEST).unwrap();
    let (out, local) = (tmp.path().join("out"), tmp.path().join("local"));
    let submit = |extra: &[&str]| {
        let mut args = vec!["slurm", m.to_str().unwrap(), "--out", out.to_str().unwrap()];
        args.extend(["--shards", "2"]);
        args.extend(extra);
        moc(&fake, &args)
    };

    // Submission: the array, then the report depending on it; both ids printed and recorded.
    let o = submit(&[]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert_eq!(text(&o.stdout), "array job 100\nreport job 101\n");
    let array_path = out.join("slurm/array.sbatch");
    let report_path = out.join("slurm/report.sbatch");
    assert_eq!(
        calls(&fake),
        [
            format!("sbatch --parsable {}", array_path.display()),
            format!(
                "sbatch --parsable --dependency=afterany:100 {}",
                report_path.display()
            ),
        ]
    );
    let array = read(&array_path);
    assert!(array.contains("#SBATCH --array=0-1\n"), "{array}");
    assert!(array.contains("#SBATCH --account=proj\n"), "{array}");
    let subs = read(&out.join("slurm/submissions.json"));
    assert!(subs.contains("\"array_job\": \"100\"") && subs.contains("\"report_job\": \"101\""));
    // The sweep is there before any task starts: status works at once.
    let st = text(&moc(&fake, &["slurm", "status", out.to_str().unwrap()]).stdout);
    assert!(
        st.contains("0 done, 0 running, 0 waiting, 0 failed, 0 interrupted, 4 not started"),
        "{st}"
    );
    // A second submission without --resume is refused.
    let again = submit(&[]);
    assert_eq!(again.status.code(), Some(2));
    assert!(
        text(&again.stderr).contains("add --resume"),
        "{}",
        text(&again.stderr)
    );
    assert_eq!(calls(&fake).len(), 2);

    // Task 0 runs through; task 1 (runs 1 and 3) gets SIGTERM (what scancel sends) once its
    // second run has a checkpoint.
    let mut t0 = spawn_task(&out, "100", 0);
    let mut t1 = spawn_task(&out, "100", 1);
    let second = out.join("runs/testkit-fake-env__fast__s1");
    wait_for("run 3's first checkpoint", Duration::from_secs(300), || {
        second.join("checkpoint.json").exists()
    });
    Command::new("kill")
        .args(["-TERM", "--", &format!("-{}", t1.id())])
        .status()
        .unwrap();
    assert!(!t1.wait().unwrap().success());
    assert!(t0.wait().unwrap().success());
    let status_of = |id: &str| read(&out.join("runs").join(id).join("status.json"));
    assert!(status_of("testkit-fake-env__plain__s1").contains("done"));
    assert!(
        status_of("testkit-fake-env__fast__s1").contains("running"),
        "run 3 finished before the kill: the test's budget is too small for this machine"
    );
    let log1 = read(&out.join("slurm/logs/array-100_1.log"));
    assert!(log1.contains("moc-slurm: SIGTERM"), "{log1}");

    // The report job: the cancelled task, its unfinished run and how it ended.
    let o = Command::new("bash").arg(&report_path).output().unwrap();
    assert!(o.status.success(), "{}", text(&o.stderr));
    let report = read(&out.join("report.md"));
    assert!(
        report.contains("## Slurm array tasks with unfinished runs"),
        "{report}"
    );
    assert!(
        report.contains(
            "| 100_1 | testkit-fake-env__fast__s1 (running) | terminated by SIGTERM | slurm/logs/array-100_1.log |"
        ),
        "{report}"
    );
    let st = text(&moc(&fake, &["slurm", "status", out.to_str().unwrap()]).stdout);
    assert!(
        st.contains("3 done, 0 running, 0 waiting, 0 failed, 1 interrupted, 0 not started"),
        "{st}"
    );
    assert!(
        st.contains("interrupted  testkit-fake-env__fast__s1 (array task 100_1): task ended, terminated by SIGTERM"),
        "{st}"
    );

    // --resume submits only shard 1; it continues run 3 from its checkpoint.
    let o = submit(&["--resume"]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert_eq!(text(&o.stdout), "array job 102\nreport job 103\n");
    assert!(read(&array_path).contains("#SBATCH --array=1\n"));
    let mut t1 = spawn_task(&out, "102", 1);
    assert!(t1.wait().unwrap().success());
    let log = read(&out.join("slurm/logs/array-102_1.log"));
    assert!(log.contains("moc: 1 run(s) done, 1 skipped"), "{log}");
    assert!(
        log.contains("moc: testkit-fake-env__fast__s1: continuing from its checkpoint at"),
        "{log}"
    );
    assert!(log.ends_with("moc-slurm: exit status 0\n"), "{log}");
    assert!(
        Command::new("bash")
            .arg(&report_path)
            .status()
            .unwrap()
            .success()
    );

    // The same report and metrics as one local run of the manifest.
    let o = Command::new(moc_bin())
        .args([
            "run",
            m.to_str().unwrap(),
            "--out",
            local.to_str().unwrap(),
            "--jobs",
            "2",
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert_eq!(metrics(&out), metrics(&local));
    assert_eq!(metrics(&out).len(), 4);
    assert_eq!(read(&out.join("report.md")), read(&local.join("report.md")));
    // Nothing left: --resume submits nothing.
    let o = submit(&["--resume"]);
    assert!(o.status.success());
    assert!(
        text(&o.stderr).contains("all 4 runs"),
        "{}",
        text(&o.stderr)
    );
    assert_eq!(calls(&fake).len(), 4);
}

#[test]
fn a_report_job_that_cannot_be_submitted_takes_the_array_with_it() {
    let tmp = tempfile::tempdir().unwrap();
    let fake = fake_slurm(tmp.path());
    let m = tmp.path().join("m.toml");
    std::fs::write(&m, FAKE_MANIFEST).unwrap();
    let out = tmp.path().join("out");
    let path = format!(
        "{}:{}",
        fake.display(),
        std::env::var("PATH").unwrap_or_default()
    );
    let o = Command::new(moc_bin())
        .args(["slurm", m.to_str().unwrap(), "--out", out.to_str().unwrap()])
        .env("PATH", path)
        .env("FAKE_SBATCH_FAIL_AT", "2")
        .output()
        .unwrap();
    let err = text(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("the report job was not submitted (array job 100 cancelled)"),
        "{err}"
    );
    assert!(err.contains("Job dependency problem"), "{err}");
    assert_eq!(calls(&fake).last().unwrap(), "scancel 100");
    // Not recorded: the directory is as before a submission (no --resume needed).
    assert!(!out.join("slurm/submissions.json").exists());
    let o = moc(
        &fake,
        &["slurm", m.to_str().unwrap(), "--out", out.to_str().unwrap()],
    );
    assert!(o.status.success(), "{}", text(&o.stderr));
}

/// Slurm's commands, with the cluster's `SLURM_CONF` from the environment.
fn slurm(program: &str, args: &[&str]) -> Output {
    Command::new(program)
        .args(args)
        .stdin(Stdio::null())
        .output()
        .unwrap_or_else(|e| {
            panic!("{program}: {e} (is Slurm installed? tests/slurm/cluster.sh start)")
        })
}

fn job_ids(stdout: &str) -> (String, String) {
    let id = |label: &str| {
        stdout
            .lines()
            .find_map(|l| l.strip_prefix(label))
            .unwrap_or_else(|| panic!("no `{label}` in {stdout:?}"))
            .to_string()
    };
    (id("array job "), id("report job "))
}

/// Waits until none of `jobs` is in the queue any more.
fn wait_for_jobs(jobs: &[&str]) {
    let list = jobs.join(",");
    wait_for(&format!("jobs {list}"), Duration::from_secs(600), || {
        let o = slurm(
            "squeue",
            &["--noheader", "--array", "--format=%i", "--jobs", &list],
        );
        // A job that left the queue long ago is an "invalid job id": gone as well.
        !o.status.success() || text(&o.stdout).trim().is_empty()
    });
}

#[test]
#[ignore = "needs a running Slurm cluster: `tests/slurm/cluster.sh start`, then \
            `SLURM_CONF=/tmp/moc-slurm/slurm.conf cargo test --workspace --test slurm -- --ignored` \
            (.ci/run does both)"]
fn real_slurm_two_shards_match_a_local_run_and_resume_after_scancel() {
    let sinfo = slurm("sinfo", &["--noheader", "--format=%t"]);
    assert!(
        sinfo.status.success(),
        "sinfo failed: {} (start the cluster: tests/slurm/cluster.sh start)",
        text(&sinfo.stderr)
    );
    let tmp = tempfile::tempdir().unwrap();
    let manifest = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("slurm/point-maze-tiny.toml");
    let m = manifest.to_str().unwrap();
    let dir = |name: &str| tmp.path().join(name).to_str().unwrap().to_string();
    let (local, first, second) = (dir("local"), dir("first"), dir("second"));
    let moc = |args: &[&str]| -> Output {
        let o = Command::new(moc_bin()).args(args).output().unwrap();
        assert!(o.status.success(), "moc {args:?}: {}", text(&o.stderr));
        o
    };
    let started = Instant::now();
    let o = moc(&["run", m, "--out", &local, "--jobs", "2"]);
    assert!(
        text(&o.stderr).contains("4 run(s) done"),
        "{}",
        text(&o.stderr)
    );
    let local_report = read(&Path::new(&local).join("report.md"));

    // A 2-shard array and its report job.
    let (array, report) = job_ids(&text(
        &moc(&["slurm", m, "--out", &first, "--shards", "2"]).stdout,
    ));
    wait_for_jobs(&[&array, &report]);
    let first = Path::new(&first);
    assert_eq!(metrics(first), metrics(Path::new(&local)));
    assert_eq!(read(&first.join("report.md")), local_report);
    for t in 0..2 {
        let log = read(&first.join(format!("slurm/logs/array-{array}_{t}.log")));
        assert!(log.contains("moc: 2 run(s) done, 0 skipped"), "{log}");
    }
    let st = text(&moc(&["slurm", "status", first.to_str().unwrap()]).stdout);
    assert!(st.contains("4 done, 0 running"), "{st}");
    eprintln!(
        "slurm test: first submission done after {:?}",
        started.elapsed()
    );

    // A second submission; task 1 (runs 1 and 3) is cancelled once run 3 has a checkpoint.
    let (array, report) = job_ids(&text(
        &moc(&["slurm", m, "--out", &second, "--shards", "2"]).stdout,
    ));
    let second = Path::new(&second);
    let run3 = second.join("runs/point-maze__random__s1");
    wait_for("run 3's first checkpoint", Duration::from_secs(300), || {
        run3.join("checkpoint.json").exists()
    });
    let o = slurm("scancel", &[&format!("{array}_1")]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    wait_for_jobs(&[&array, &report]);
    assert!(
        read(&run3.join("status.json")).contains("running"),
        "run 3 finished before scancel took effect: raise the manifest's budget"
    );
    let cancelled = read(&second.join("report.md"));
    assert!(
        cancelled.contains("## Slurm array tasks with unfinished runs"),
        "{cancelled}"
    );
    let row = format!("| {array}_1 | point-maze__random__s1 (running) | terminated by SIGTERM: ");
    assert!(cancelled.contains(&row), "{cancelled}");
    assert!(cancelled.contains("CANCELLED"), "{cancelled}");
    let st = text(&moc(&["slurm", "status", second.to_str().unwrap()]).stdout);
    assert!(
        st.contains("3 done, 0 running, 0 waiting, 0 failed, 1 interrupted"),
        "{st}"
    );

    // --resume: only shard 1 again, continuing run 3 from its checkpoint.
    let out = second.to_str().unwrap();
    let (array, report) = job_ids(&text(
        &moc(&["slurm", m, "--out", out, "--shards", "2", "--resume"]).stdout,
    ));
    assert!(read(&second.join("slurm/array.sbatch")).contains("#SBATCH --array=1\n"));
    wait_for_jobs(&[&array, &report]);
    let log = read(&second.join(format!("slurm/logs/array-{array}_1.log")));
    assert!(log.contains("moc: 1 run(s) done, 1 skipped"), "{log}");
    assert!(
        log.contains("point-maze__random__s1: continuing from its checkpoint at"),
        "{log}"
    );
    assert_eq!(metrics(second), metrics(Path::new(&local)));
    assert_eq!(read(&second.join("report.md")), local_report);
    let st = text(&moc(&["slurm", "status", out]).stdout);
    assert!(st.contains("4 done, 0 running"), "{st}");
    eprintln!("slurm test: done after {:?}", started.elapsed());
}
