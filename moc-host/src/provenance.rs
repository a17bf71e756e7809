//! Where a run's numbers come from: the commit of the binary's sources and whether their tree
//! was dirty (stamped at build time by `moc-host/build.rs`), the binary's version, the machine
//! (hostname, CPU model, cores, OS) and how the run was launched (the manifest, as a path
//! relative to its repository's root when it is inside one). Each run directory keeps one
//! [`Session`] per start or resume in `provenance.json` ([`crate::runner::store`] writes it),
//! so a run continued by another binary says so. The results page groups runs by [`Build`]
//! and refuses to mix builds unless asked.

pub mod git;

use std::path::Path;

use serde::{Deserialize, Serialize};

/// Whether the source tree a binary was built from matched its commit.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TreeState {
    /// The tracked files were the commit's, with no untracked file beside them.
    Clean,
    /// Some file differed from the commit (modified, staged or untracked).
    Dirty,
    /// Not built in a git checkout (or without git).
    Unknown,
}

impl TreeState {
    /// `clean`, `dirty` or `unknown`, as the build script writes it; anything else is
    /// `unknown`.
    pub fn parse(s: &str) -> Self {
        match s {
            "clean" => Self::Clean,
            "dirty" => Self::Dirty,
            _ => Self::Unknown,
        }
    }
}

/// The binary that made (part of) a run.
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Build {
    /// The full commit hash of the sources, or `unknown`.
    pub commit: String,
    /// Whether their tree was dirty.
    pub tree: TreeState,
    /// The binary's version (`moc-host`'s package version).
    pub version: String,
}

impl Build {
    /// This binary, as its build script stamped it.
    pub fn of_this_binary() -> Self {
        Self {
            commit: env!("MOC_BUILD_COMMIT").to_string(),
            tree: TreeState::parse(env!("MOC_BUILD_TREE")),
            version: env!("CARGO_PKG_VERSION").to_string(),
        }
    }

    /// The commit from a git checkout: `HEAD` and the dirty flag of the tree holding `dir`,
    /// `unknown` outside one (what the build script does for the binary).
    pub fn of_checkout(dir: &Path) -> Self {
        let (commit, tree) = match git::head(dir) {
            Some((c, dirty)) => (
                c,
                if dirty {
                    TreeState::Dirty
                } else {
                    TreeState::Clean
                },
            ),
            None => ("unknown".to_string(), TreeState::Unknown),
        };
        Self {
            commit,
            tree,
            version: env!("CARGO_PKG_VERSION").to_string(),
        }
    }

    /// Whether the commit is known.
    pub fn has_commit(&self) -> bool {
        self.commit != "unknown"
    }

    /// `COMMIT`, `COMMIT + uncommitted changes` or `unknown commit`, with the version.
    pub fn label(&self) -> String {
        let commit = match self.tree {
            _ if !self.has_commit() => "unknown commit".to_string(),
            TreeState::Dirty => format!("{} + uncommitted changes", self.commit),
            _ => self.commit.clone(),
        };
        format!("{commit} (moc {})", self.version)
    }
}

/// The machine a run ran on.
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Machine {
    /// Its hostname (`unknown` when the OS does not say).
    pub hostname: String,
    /// The CPU model (`/proc/cpuinfo`'s model name), or `unknown`.
    pub cpu: String,
    /// Cores available to the process.
    pub cores: usize,
    /// The OS: distribution and kernel where known, then OS and architecture.
    pub os: String,
}

fn first_line(path: &str) -> Option<String> {
    let text = std::fs::read_to_string(path).ok()?;
    let line = text.lines().next()?.trim().to_string();
    (!line.is_empty()).then_some(line)
}

impl Machine {
    /// Asks the OS.
    pub fn detect() -> Self {
        let hostname = first_line("/proc/sys/kernel/hostname")
            .or_else(|| first_line("/etc/hostname"))
            .or_else(|| std::env::var("HOSTNAME").ok().filter(|h| !h.is_empty()))
            .or_else(|| std::env::var("COMPUTERNAME").ok().filter(|h| !h.is_empty()))
            .unwrap_or_else(|| "unknown".into());
        let cpu = std::fs::read_to_string("/proc/cpuinfo")
            .ok()
            .and_then(|t| {
                t.lines()
                    .find(|l| l.starts_with("model name"))
                    .and_then(|l| l.split_once(':'))
                    .map(|(_, v)| v.trim().to_string())
            })
            .unwrap_or_else(|| "unknown".into());
        let cores = std::thread::available_parallelism().map_or(0, |n| n.get());
        let distribution = std::fs::read_to_string("/etc/os-release")
            .ok()
            .and_then(|t| {
                t.lines()
                    .find_map(|l| l.strip_prefix("PRETTY_NAME="))
                    .map(|v| v.trim_matches('"').to_string())
            });
        let kernel = first_line("/proc/sys/kernel/osrelease");
        let mut os = String::new();
        for part in [distribution, kernel.map(|k| format!("kernel {k}"))]
            .into_iter()
            .flatten()
        {
            os.push_str(&part);
            os.push_str(", ");
        }
        os.push_str(&format!(
            "{} {}",
            std::env::consts::OS,
            std::env::consts::ARCH
        ));
        Self {
            hostname,
            cpu,
            cores,
            os,
        }
    }

    /// `host: 2 cores (CPU), OS`.
    pub fn label(&self) -> String {
        format!(
            "{}: {} cores ({}), {}",
            self.hostname, self.cores, self.cpu, self.os
        )
    }
}

/// How a run was launched.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Launch {
    /// The manifest `moc run` read: relative to its repository's root when inside one
    /// (`docs/manifests/acl-bench.toml`), else absolute; `None` for the built-in quickstart
    /// and for `moc train`.
    pub manifest: Option<String>,
    /// Whether [`Launch::manifest`] is relative to a repository's root.
    #[serde(default)]
    pub in_repository: bool,
    /// Parallel runs (`--jobs`), for `moc run`.
    pub jobs: Option<usize>,
    /// The process's command line.
    pub argv: Vec<String>,
}

impl Launch {
    /// The launch of `moc run` with `manifest` (`None`: the built-in quickstart).
    pub fn of_manifest(manifest: Option<&Path>, jobs: Option<usize>) -> Self {
        let (manifest, in_repository) = match manifest {
            None => (None, false),
            Some(p) => {
                let (name, inside) = repository_path(p);
                (Some(name), inside)
            }
        };
        Self {
            manifest,
            in_repository,
            jobs,
            argv: std::env::args().collect(),
        }
    }
}

/// `path` relative to the root of the repository holding it, when it is inside one (and
/// `true`); else its absolute form (and `false`).
pub fn repository_path(path: &Path) -> (String, bool) {
    let absolute = std::fs::canonicalize(path)
        .or_else(|_| std::path::absolute(path))
        .unwrap_or_else(|_| path.to_path_buf());
    let parent = absolute.parent().unwrap_or(Path::new("/"));
    let root = git::toplevel(parent).and_then(|r| std::fs::canonicalize(r).ok());
    match root.and_then(|r| absolute.strip_prefix(&r).ok().map(Path::to_path_buf)) {
        Some(rel) => (rel.to_string_lossy().into_owned(), true),
        None => (absolute.to_string_lossy().into_owned(), false),
    }
}

/// One start (or resume) of a run.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Session {
    /// The env steps the session started from (0, or the checkpoint it resumed).
    pub from_env_steps: u64,
    /// When it started (seconds since the Unix epoch).
    pub started_unix: u64,
    /// The binary.
    pub build: Build,
    /// The machine.
    pub machine: Machine,
    /// The launch.
    pub launch: Launch,
}

impl Session {
    /// A session of this binary on this machine, starting now at `from_env_steps`.
    pub fn now(from_env_steps: u64, launch: Launch) -> Self {
        let started_unix = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_secs());
        Self {
            from_env_steps,
            started_unix,
            build: Build::of_this_binary(),
            machine: Machine::detect(),
            launch,
        }
    }
}

/// A run's `provenance.json`: its sessions, oldest first.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunProvenance {
    /// One per start or resume.
    pub sessions: Vec<Session>,
}

impl RunProvenance {
    /// The distinct builds of the run's sessions, in order of first use.
    pub fn builds(&self) -> Vec<&Build> {
        let mut out: Vec<&Build> = vec![];
        for s in &self.sessions {
            if !out.contains(&&s.build) {
                out.push(&s.build);
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tree_states_read_back_what_the_build_script_writes() {
        assert_eq!(TreeState::parse("clean"), TreeState::Clean);
        assert_eq!(TreeState::parse("dirty"), TreeState::Dirty);
        assert_eq!(TreeState::parse("unknown"), TreeState::Unknown);
        assert_eq!(TreeState::parse(""), TreeState::Unknown);
    }

    #[test]
    fn this_binary_names_a_full_commit_or_unknown() {
        let b = Build::of_this_binary();
        assert_eq!(b.version, env!("CARGO_PKG_VERSION"));
        if b.has_commit() {
            assert_eq!(b.commit.len(), 40, "{}", b.commit);
            assert!(b.commit.chars().all(|c| c.is_ascii_hexdigit()));
            assert_ne!(b.tree, TreeState::Unknown);
        } else {
            assert_eq!(b.tree, TreeState::Unknown);
        }
    }

    #[test]
    fn labels_say_dirty_and_unknown() {
        let mut b = Build {
            commit: "ab".repeat(20),
            tree: TreeState::Clean,
            version: "0.1.0".into(),
        };
        assert_eq!(b.label(), format!("{} (moc 0.1.0)", "ab".repeat(20)));
        b.tree = TreeState::Dirty;
        assert!(b.label().contains("+ uncommitted changes"));
        b.commit = "unknown".into();
        assert_eq!(b.label(), "unknown commit (moc 0.1.0)");
    }
}
