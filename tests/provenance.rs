//! Provenance of runs and of the results page: each run directory records the binary's commit
//! and dirty flag, its version, the machine and the launch manifest (`provenance.json`); the
//! results page names the runs' commit, lists the files changed since it, prints a
//! regeneration command with the launch manifest, and refuses runs of different builds unless
//! `--mixed-commits`, which it then marks. The git facts are checked in temp repositories.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use moc_host::provenance::{Build, Launch, RunProvenance, Session, TreeState};
use moc_host::runner::store;

/// The test kit's fake env and agent: two methods, two seeds, a few hundred steps (seconds).
const FAKE: &str = r#"
name = "fake-provenance"
seeds = 2
budget = 400
n_envs = 1
eval = { every = 200, episodes = 2 }
tasks = ["testkit/fake-env"]
agent = { type = "testkit/fake-agent", noise = 0.2, rollout_steps = 25 }

[[methods]]
name = "plain"

[[methods]]
name = "slow"
agent = { gain = 0.3 }
"#;

/// `git ARGS` in `dir` with a fixed identity; panics on failure.
fn git(dir: &Path, args: &[&str]) -> String {
    let out = Command::new("git")
        .args(["-c", "user.name=moc", "-c", "user.email=moc@example.org"])
        .args([
            "-c",
            "init.defaultBranch=main",
            "-c",
            "commit.gpgsign=false",
        ])
        .args(args)
        .current_dir(dir)
        .output()
        .expect("git runs");
    assert!(
        out.status.success(),
        "git {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).trim().to_string()
}

/// A repository with `a.txt` committed on `main`, then a branch `work` one commit ahead,
/// checked out: `(repo, main's commit, work's commit)`.
fn repo_on_a_branch() -> (tempfile::TempDir, String, String) {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    git(dir, &["init", "-q"]);
    std::fs::write(dir.join("a.txt"), "one\n").unwrap();
    git(dir, &["add", "a.txt"]);
    git(dir, &["commit", "-q", "-m", "one"]);
    let main = git(dir, &["rev-parse", "HEAD"]);
    git(dir, &["checkout", "-q", "-b", "work"]);
    std::fs::write(dir.join("a.txt"), "two\n").unwrap();
    git(dir, &["commit", "-q", "-am", "two"]);
    let work = git(dir, &["rev-parse", "HEAD"]);
    (tmp, main, work)
}

#[test]
fn a_checkouts_commit_is_its_head_and_its_dirty_flag_follows_the_tree() {
    let (tmp, main, work) = repo_on_a_branch();
    let dir = tmp.path();
    let b = Build::of_checkout(dir);
    assert_eq!(b.commit, work, "HEAD (branch work), not main {main}");
    assert_eq!(b.tree, TreeState::Clean);
    // A detached HEAD at main's commit.
    git(dir, &["checkout", "-q", &main]);
    assert_eq!(Build::of_checkout(dir).commit, main);
    git(dir, &["checkout", "-q", "work"]);
    std::fs::write(dir.join("a.txt"), "edited\n").unwrap();
    assert_eq!(Build::of_checkout(dir).tree, TreeState::Dirty, "modified");
    git(dir, &["checkout", "-q", "a.txt"]);
    assert_eq!(Build::of_checkout(dir).tree, TreeState::Clean);
    std::fs::write(dir.join("new.rs"), "fn f() {}\n").unwrap();
    assert_eq!(Build::of_checkout(dir).tree, TreeState::Dirty, "untracked");
    // An ignored file is not part of the sources.
    std::fs::write(dir.join(".git").join("info").join("exclude"), "new.rs\n").unwrap();
    assert_eq!(Build::of_checkout(dir).tree, TreeState::Clean, "ignored");
    // Outside a repository: unknown, not an error.
    let outside = tempfile::tempdir().unwrap();
    let b = Build::of_checkout(outside.path());
    assert_eq!((b.commit.as_str(), b.tree), ("unknown", TreeState::Unknown));
}

#[test]
fn a_manifest_inside_a_repository_is_named_from_its_root() {
    let (tmp, _, _) = repo_on_a_branch();
    let manifests = tmp.path().join("docs").join("manifests");
    std::fs::create_dir_all(&manifests).unwrap();
    std::fs::write(manifests.join("m.toml"), FAKE).unwrap();
    let (name, inside) = moc_host::provenance::repository_path(&manifests.join("m.toml"));
    assert_eq!((name.as_str(), inside), ("docs/manifests/m.toml", true));
    let outside = tempfile::tempdir().unwrap();
    let path = outside.path().join("m.toml");
    std::fs::write(&path, FAKE).unwrap();
    let (name, inside) = moc_host::provenance::repository_path(&path);
    assert!(!inside);
    assert_eq!(Path::new(&name), std::fs::canonicalize(&path).unwrap());
}

/// Runs FAKE from `manifest` into `out` (one job).
fn run(manifest: &Path, out: &Path) {
    moc_host::link_builtin_plugins();
    let text = std::fs::read_to_string(manifest).unwrap();
    let base = manifest.parent().unwrap();
    let prepared = moc_host::runner::prepare(&manifest.display().to_string(), &text, base).unwrap();
    let opts = moc_host::runner::RunOptions {
        jobs: 1,
        shard: None,
        resume: false,
    };
    let summary = moc_host::runner::run_sweep(&prepared, out, &opts).unwrap();
    assert!(summary.failed.is_empty(), "{:?}", summary.failed);
}

fn run_dirs(out: &Path) -> Vec<PathBuf> {
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(out.join("runs"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    dirs.sort();
    dirs
}

fn moc_in(cwd: &Path, args: &[&std::ffi::OsStr]) -> Output {
    let bin = moc_integration_tests::moc_bin();
    assert!(
        bin.exists(),
        "{}: cargo build --workspace first",
        bin.display()
    );
    Command::new(&bin)
        .args(args)
        .current_dir(cwd)
        .output()
        .unwrap()
}

fn report(cwd: &Path, out: &Path, page: &Path, extra: &[&str]) -> Output {
    let mut args: Vec<&std::ffi::OsStr> = vec![
        "report".as_ref(),
        out.as_os_str(),
        "--results".as_ref(),
        page.as_os_str(),
    ];
    args.extend(extra.iter().map(std::ffi::OsStr::new));
    moc_in(cwd, &args)
}

/// Rewrites the commit (and tree) of every session of the run in `dir`.
fn set_commit(dir: &Path, commit: &str, tree: TreeState) {
    let mut p = store::read_provenance(dir)
        .unwrap()
        .expect("provenance.json");
    for s in &mut p.sessions {
        s.build.commit = commit.to_string();
        s.build.tree = tree;
    }
    let text = serde_json::to_string_pretty(&p).unwrap();
    std::fs::write(dir.join(store::PROVENANCE_FILE), text).unwrap();
}

#[test]
fn every_run_records_its_binary_machine_and_launch_manifest() {
    let (tmp, _, _) = repo_on_a_branch();
    let manifests = tmp.path().join("docs").join("manifests");
    std::fs::create_dir_all(&manifests).unwrap();
    std::fs::write(manifests.join("m.toml"), FAKE).unwrap();
    let out = tmp.path().join("runs").join("fake");
    run(&manifests.join("m.toml"), &out);
    let dirs = run_dirs(&out);
    assert_eq!(dirs.len(), 4);
    for dir in &dirs {
        let p: RunProvenance = store::read_provenance(dir).unwrap().expect("recorded");
        let [s] = &p.sessions[..] else {
            panic!("one session: {p:?}")
        };
        assert_eq!(s.build, Build::of_this_binary());
        assert_eq!(s.from_env_steps, 0);
        assert!(s.machine.cores >= 1 && !s.machine.hostname.is_empty());
        assert!(
            s.machine.os.contains(std::env::consts::OS),
            "{}",
            s.machine.os
        );
        assert_eq!(s.launch.manifest.as_deref(), Some("docs/manifests/m.toml"));
        assert!(s.launch.in_repository);
        assert_eq!(s.launch.jobs, Some(1));
    }

    // The page's regeneration command names the launch manifest, not the run directory's copy.
    let page = tmp.path().join("page.md");
    let o = report(tmp.path(), &out, &page, &[]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let md = std::fs::read_to_string(&page).unwrap();
    assert!(
        md.contains(
            "`target/debug/moc run docs/manifests/m.toml --out NEW_DIR --jobs 1 --no-report && \
             target/debug/moc report NEW_DIR --results "
        ),
        "{md}"
    );
    assert!(!md.contains("fake/manifest.toml"), "{md}");
    // The commit row names the runs' binary, not the report's tree (the temp repo's HEAD).
    let ours = Build::of_this_binary();
    let head = git(tmp.path(), &["rev-parse", "HEAD"]);
    assert!(
        md.contains(&format!("| commit | `{}` (moc", ours.commit)),
        "{md}"
    );
    assert!(
        md.contains(&format!("| report written in | `{head}")),
        "{md}"
    );
}

#[test]
fn runs_of_two_commits_are_refused_naming_both_unless_mixed_commits_marks_them() {
    let tmp = tempfile::tempdir().unwrap();
    let manifest = tmp.path().join("m.toml");
    std::fs::write(&manifest, FAKE).unwrap();
    let out = tmp.path().join("out");
    run(&manifest, &out);
    let dirs = run_dirs(&out);
    let (a, b) = ("a".repeat(40), "b".repeat(40));
    set_commit(&dirs[0], &a, TreeState::Clean);
    for d in &dirs[1..] {
        set_commit(d, &b, TreeState::Clean);
    }
    let page = tmp.path().join("page.md");
    let o = report(tmp.path(), &out, &page, &[]);
    assert_eq!(o.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(stderr.trim().lines().count(), 1, "{stderr}");
    assert!(stderr.contains(&format!("`{a} (moc")), "{stderr}");
    assert!(stderr.contains(&format!("`{b} (moc")), "{stderr}");
    assert!(
        stderr.contains("1 run,") && stderr.contains("3 runs,"),
        "{stderr}"
    );
    assert!(stderr.contains("--mixed-commits"), "{stderr}");
    assert!(!page.exists());

    // The same commit once clean and once dirty is two builds as well.
    for d in &dirs {
        set_commit(d, &a, TreeState::Clean);
    }
    set_commit(&dirs[3], &a, TreeState::Dirty);
    let o = report(tmp.path(), &out, &page, &[]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("+ uncommitted changes"));

    // One build: accepted, its commit on the page.
    set_commit(&dirs[3], &a, TreeState::Clean);
    let o = report(tmp.path(), &out, &page, &[]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let md = std::fs::read_to_string(&page).unwrap();
    assert!(md.contains(&format!("| commit | `{a}` (moc")), "{md}");
    assert!(!md.contains("MIXED"), "{md}");

    // Mixed, and asked for: written, and marked at the top and in the commit row.
    set_commit(&dirs[0], &b, TreeState::Clean);
    let o = report(tmp.path(), &out, &page, &["--mixed-commits"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let md = std::fs::read_to_string(&page).unwrap();
    let warning = md.find("**WARNING: MIXED BUILDS.**").expect("marked");
    assert!(
        warning < md.find("| commit |").unwrap(),
        "the mark comes first"
    );
    assert!(md.contains("| commit | **MIXED: 2 builds**"), "{md}");
    assert!(md.contains(&format!("`{a} (moc")) && md.contains(&format!("`{b} (moc")));
}

#[test]
fn the_page_lists_the_files_changed_since_the_runs_commit() {
    let (tmp, main, work) = repo_on_a_branch();
    let repo = tmp.path();
    std::fs::write(repo.join("b.txt"), "b\n").unwrap();
    git(repo, &["add", "b.txt"]);
    git(repo, &["commit", "-q", "-m", "b"]);
    std::fs::write(repo.join("b.txt"), "uncommitted\n").unwrap();
    let runs = tempfile::tempdir().unwrap();
    let manifest = runs.path().join("m.toml");
    std::fs::write(&manifest, FAKE).unwrap();
    let out = runs.path().join("out");
    run(&manifest, &out);
    for d in run_dirs(&out) {
        set_commit(&d, &work, TreeState::Clean);
    }
    let page = runs.path().join("page.md");
    let o = report(repo, &out, &page, &[]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let md = std::fs::read_to_string(&page).unwrap();
    // Since `work`: b.txt was added (and edited since); a.txt is as it was.
    assert!(
        md.contains(&format!("`git diff --name-only {work}`")),
        "{md}"
    );
    assert!(md.contains("1 file.\n\n- `b.txt`\n"), "{md}");
    assert!(!md.contains("- `a.txt`"), "{md}");
    assert!(
        md.contains("+ uncommitted changes"),
        "the report's tree is dirty: {md}"
    );

    // Since `main`, a.txt changed too.
    for d in run_dirs(&out) {
        set_commit(&d, &main, TreeState::Clean);
    }
    let o = report(repo, &out, &page, &[]);
    assert!(o.status.success());
    let md = std::fs::read_to_string(&page).unwrap();
    assert!(md.contains("2 files.\n\n- `a.txt`\n- `b.txt`\n"), "{md}");

    // A commit the checkout does not have, and a report outside any checkout, say so.
    for d in run_dirs(&out) {
        set_commit(&d, &"c".repeat(40), TreeState::Clean);
    }
    let o = report(repo, &out, &page, &[]);
    assert!(o.status.success());
    let md = std::fs::read_to_string(&page).unwrap();
    assert!(md.contains("is not in this checkout"), "{md}");
    let o = report(runs.path(), &out, &page, &[]);
    assert!(o.status.success());
    let md = std::fs::read_to_string(&page).unwrap();
    assert!(
        md.contains("cannot be listed: not in a git checkout"),
        "{md}"
    );
    assert!(
        md.contains("| report written in | not a git checkout |"),
        "{md}"
    );
}

#[test]
fn a_resumed_run_keeps_its_earlier_sessions_and_a_restart_does_not() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let launch = Launch::of_manifest(None, Some(2));
    let mut first = Session::now(0, launch.clone());
    first.build.commit = "a".repeat(40);
    store::record_session(dir, first.clone(), false).unwrap();
    let second = Session::now(300, launch.clone());
    store::record_session(dir, second.clone(), true).unwrap();
    let p = store::read_provenance(dir).unwrap().unwrap();
    assert_eq!(p.sessions, [first.clone(), second.clone()]);
    assert_eq!(
        p.builds().len(),
        2,
        "a run resumed by another build has both"
    );
    store::record_session(dir, second.clone(), false).unwrap();
    assert_eq!(
        store::read_provenance(dir).unwrap().unwrap().sessions,
        [second]
    );
    // An unreadable file is an error naming it, not a missing one.
    std::fs::write(dir.join(store::PROVENANCE_FILE), "{").unwrap();
    let e = store::read_provenance(dir).unwrap_err();
    assert!(
        format!("{e:#}").contains("provenance.json: unreadable"),
        "{e:#}"
    );
}

#[test]
fn moc_train_out_records_its_binary_machine_and_command_line() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("train");
    let o = moc_in(
        tmp.path(),
        &[
            "train",
            "--env",
            "testkit/fake-env",
            "--agent",
            "testkit/fake-agent",
            "--steps",
            "200",
            "--out",
        ]
        .map(std::ffi::OsStr::new)
        .into_iter()
        .chain([out.as_os_str()])
        .collect::<Vec<_>>(),
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let p: RunProvenance = store::read_provenance(&out).unwrap().expect("recorded");
    let [s] = &p.sessions[..] else {
        panic!("one session: {p:?}")
    };
    assert_eq!(s.build, Build::of_this_binary());
    assert_eq!(s.from_env_steps, 0);
    assert_eq!((s.launch.manifest.as_deref(), s.launch.jobs), (None, None));
    assert!(
        s.launch.argv.iter().any(|a| a == "testkit/fake-env"),
        "{:?}",
        s.launch.argv
    );
}
