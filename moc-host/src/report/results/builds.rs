//! The provenance of a results page's runs: the builds that made them (refused when mixed,
//! unless asked), their machines, the files changed since their commit, and the command that
//! makes the runs and the page again from the manifest they were launched with.

use std::fmt::Write as _;
use std::path::Path;

use super::Merged;
use crate::provenance::{Build, Launch, Machine, TreeState, git};

/// The builds (commit, tree, version) that made a page's runs, their machines and launches:
/// what the page's provenance rows, its changed-files list and its regeneration command say.
#[derive(Clone, Debug, PartialEq)]
pub struct RunBuilds {
    /// Each build with the ids of the runs it worked on (`None`: runs without
    /// `provenance.json`); a run resumed by another build is under both.
    pub groups: Vec<(Option<Build>, Vec<String>)>,
    /// Each machine with the number of runs it worked on.
    pub machines: Vec<(Machine, usize)>,
    /// The distinct launches (manifest, in a repository, jobs), in run order.
    pub launches: Vec<Launch>,
}

/// How a group of runs is named in messages: its build's label, or why it has none.
fn group_label(build: &Option<Build>) -> String {
    build.as_ref().map_or_else(
        || "no provenance.json (runs made before provenance was recorded)".to_string(),
        Build::label,
    )
}

pub(super) fn runs_word(n: usize) -> &'static str {
    if n == 1 { "run" } else { "runs" }
}

impl RunBuilds {
    /// Collects the provenance of every run of `merged` that has a directory.
    pub fn collect(merged: &Merged) -> Self {
        let mut groups: Vec<(Option<Build>, Vec<String>)> = vec![];
        let mut machines: Vec<(Machine, usize)> = vec![];
        let mut launches: Vec<Launch> = vec![];
        let mut add =
            |build: Option<Build>, id: &str| match groups.iter_mut().find(|g| g.0 == build) {
                Some(g) => g.1.push(id.to_string()),
                None => groups.push((build, vec![id.to_string()])),
            };
        for (id, run) in merged.runs.iter().filter(|(_, r)| r.state.is_some()) {
            let Some(p) = &run.provenance else {
                add(None, id);
                continue;
            };
            for b in p.builds() {
                add(Some(b.clone()), id);
            }
            let mut seen: Vec<&Machine> = vec![];
            for s in &p.sessions {
                if !seen.contains(&&s.machine) {
                    seen.push(&s.machine);
                    match machines.iter_mut().find(|m| m.0 == s.machine) {
                        Some(m) => m.1 += 1,
                        None => machines.push((s.machine.clone(), 1)),
                    }
                }
                let mut launch = s.launch.clone();
                launch.argv.clear();
                if !launches.contains(&launch) {
                    launches.push(launch);
                }
            }
        }
        Self {
            groups,
            machines,
            launches,
        }
    }

    /// Whether more than one build made the runs.
    pub fn mixed(&self) -> bool {
        self.groups.len() > 1
    }

    /// [`RunBuilds::collect`], refusing runs of different builds unless `allow_mixed`: the
    /// error names every build with its number of runs and one run of it.
    pub fn check(merged: &Merged, allow_mixed: bool) -> anyhow::Result<Self> {
        let builds = Self::collect(merged);
        if builds.mixed() && !allow_mixed {
            let named: Vec<String> = builds
                .groups
                .iter()
                .map(|(b, ids)| {
                    format!(
                        "`{}` ({} {}, e.g. {})",
                        group_label(b),
                        ids.len(),
                        runs_word(ids.len()),
                        ids[0]
                    )
                })
                .collect();
            anyhow::bail!(
                "the runs were made by {} builds, which one results table would mix: {}; report \
                 each build's runs apart, or add --mixed-commits to put them on one page, marked \
                 there",
                builds.groups.len(),
                named.join(" and ")
            );
        }
        Ok(builds)
    }
}

/// The loud mark of a page whose runs come from several builds (`--mixed-commits`).
pub(super) fn mixed_warning(builds: &RunBuilds) -> String {
    let named: Vec<String> = builds
        .groups
        .iter()
        .map(|(b, ids)| {
            format!(
                "`{}` ({} {})",
                group_label(b),
                ids.len(),
                runs_word(ids.len())
            )
        })
        .collect();
    format!(
        "> **WARNING: MIXED BUILDS.** The runs on this page were made by {} different builds: \
         {}. Every table and figure below mixes them (`--mixed-commits`); numbers of different \
         builds may not be comparable.\n\n",
        builds.groups.len(),
        named.join(", ")
    )
}

/// The command that makes the runs again and writes this page: the manifest the runs were
/// launched with (relative to the repository's root when it was inside one), with their
/// `--jobs`; the sweep directory's copy only when no run recorded its launch.
pub fn regeneration_command(
    builds: &RunBuilds,
    first_dir: &Path,
    claims_arg: &str,
    page: &Path,
) -> String {
    let report = format!(
        "target/debug/moc report NEW_DIR{claims_arg} --results {}",
        page.display()
    );
    let Some(launch) = builds.launches.first() else {
        let copy = first_dir.join("manifest.toml");
        return format!(
            "`target/debug/moc run {} --out NEW_DIR --no-report && {report}` (no run recorded \
             the manifest it was launched with: `{}` is the sweep's manifest as it read it)",
            copy.display(),
            copy.display()
        );
    };
    let manifest = launch
        .manifest
        .as_ref()
        .map(|m| format!(" {m}"))
        .unwrap_or_default();
    let jobs = launch
        .jobs
        .map(|j| format!(" --jobs {j}"))
        .unwrap_or_default();
    let mut text =
        format!("`target/debug/moc run{manifest} --out NEW_DIR{jobs} --no-report && {report}`");
    match (&launch.manifest, launch.in_repository) {
        (None, _) => text.push_str(" (the runs ran the built-in quickstart)"),
        (Some(m), true) => {
            let _ = write!(
                text,
                ", from the repository's root (`{m}` is the manifest the runs were launched with)"
            );
        }
        (Some(m), false) => {
            let _ = write!(
                text,
                " (`{m}`, the manifest the runs were launched with, is outside any repository)"
            );
        }
    }
    if builds.launches.len() > 1 {
        let others: Vec<String> = builds.launches[1..]
            .iter()
            .map(|l| {
                let m = l.manifest.as_deref().unwrap_or("the built-in quickstart");
                let jobs = l.jobs.map(|j| format!(" --jobs {j}")).unwrap_or_default();
                format!("`{m}`{jobs}")
            })
            .collect();
        let _ = write!(
            text,
            "; other runs were launched with {}",
            others.join(", ")
        );
    }
    text
}

/// The `commit` row: the runs' build (the tree state said), or every build when mixed.
pub(super) fn commit_row(builds: &RunBuilds) -> String {
    let tree = |b: &Build| match b.tree {
        TreeState::Clean => "clean tree",
        TreeState::Dirty => "**dirty tree: the commit alone does not reproduce these runs**",
        TreeState::Unknown => "built outside a git checkout",
    };
    match &builds.groups[..] {
        [] => "no run has a directory yet".into(),
        [(Some(b), _)] => format!(
            "`{}` (moc {}; {}), the runs' binary",
            b.commit,
            b.version,
            tree(b)
        ),
        [(None, _)] => group_label(&None),
        groups => {
            let each: Vec<String> = groups
                .iter()
                .map(|(b, ids)| {
                    let state = b.as_ref().map_or("", |b| tree(b));
                    format!(
                        "`{}` {state} ({} {})",
                        group_label(b),
                        ids.len(),
                        runs_word(ids.len())
                    )
                })
                .collect();
            format!("**MIXED: {} builds**: {}", groups.len(), each.join("; "))
        }
    }
}

/// The tracked files that differ between each build's commit and the tree in `checkout`
/// (`git diff --name-only COMMIT`), or why they cannot be listed.
pub fn changed_files_section(builds: &RunBuilds, checkout: &Path) -> String {
    let mut md = String::new();
    for (build, _) in &builds.groups {
        let Some(b) = build.as_ref().filter(|b| b.has_commit()) else {
            continue;
        };
        let short: String = b.commit.chars().take(12).collect();
        let _ = write!(md, "**Files changed since the runs' commit `{short}`** ");
        match git::changed_files(checkout, &b.commit) {
            Ok(files) if files.is_empty() => {
                let _ = writeln!(
                    md,
                    "(`git diff --name-only {}` in the report's tree): none.",
                    b.commit
                );
            }
            Ok(files) => {
                let _ = writeln!(
                    md,
                    "(`git diff --name-only {}` in the report's tree): {} {}.\n",
                    b.commit,
                    files.len(),
                    if files.len() == 1 { "file" } else { "files" }
                );
                for f in &files {
                    let _ = writeln!(md, "- `{f}`");
                }
            }
            Err(why) => {
                let _ = writeln!(md, "cannot be listed: {why}.");
            }
        }
        if b.tree == TreeState::Dirty {
            let _ = write!(
                md,
                "\n(The runs' tree had uncommitted changes too, which no list shows.)\n"
            );
        }
        md.push('\n');
    }
    if md.is_empty() {
        let _ = writeln!(
            md,
            "**Files changed since the runs' commit**: unknown (no run names its commit).\n"
        );
    }
    md
}
