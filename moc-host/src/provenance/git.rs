//! What git says about a source tree, through the `git` command (std only: moc-host's build
//! script includes this file to stamp the binary with its commit). No git, or a directory
//! outside a repository, gives `None`, never an error.

use std::path::{Path, PathBuf};
use std::process::Command;

/// `git ARGS` run in `dir`: its trimmed stdout when it succeeds. `--no-optional-locks` keeps
/// `git status` from rewriting the index (which would wake the build script again).
pub fn git(dir: &Path, args: &[&str]) -> Option<String> {
    let out = Command::new("git")
        .arg("--no-optional-locks")
        .args(args)
        .current_dir(dir)
        .output()
        .ok()?;
    out.status
        .success()
        .then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
}

/// The commit checked out in the repository holding `dir` (`HEAD`, a full hash) and whether
/// the tree differs from it: a modified or staged tracked file, or an untracked file that is
/// not ignored (either can be compiled in). `None` outside a repository or without git.
pub fn head(dir: &Path) -> Option<(String, bool)> {
    let commit = git(dir, &["rev-parse", "--verify", "HEAD"])?;
    if commit.is_empty() {
        return None;
    }
    let status = git(dir, &["status", "--porcelain"])?;
    Some((commit, !status.is_empty()))
}

/// The top directory of the work tree holding `dir`.
pub fn toplevel(dir: &Path) -> Option<PathBuf> {
    git(dir, &["rev-parse", "--show-toplevel"])
        .filter(|s| !s.is_empty())
        .map(PathBuf::from)
}

/// Git's own files whose change moves `HEAD` or the index: `HEAD`, `index`, the branch's ref
/// file and `packed-refs` (in a linked work tree, HEAD and index are in its own git dir, the
/// refs in the common one).
pub fn state_files(dir: &Path) -> Vec<PathBuf> {
    let resolve = |p: String| {
        let p = PathBuf::from(p);
        if p.is_absolute() { p } else { dir.join(p) }
    };
    let mut files = vec![];
    if let Some(git_dir) = git(dir, &["rev-parse", "--git-dir"]).map(resolve) {
        files.push(git_dir.join("HEAD"));
        files.push(git_dir.join("index"));
    }
    if let Some(common) = git(dir, &["rev-parse", "--git-common-dir"]).map(resolve) {
        files.push(common.join("packed-refs"));
        if let Some(reference) = git(dir, &["symbolic-ref", "-q", "HEAD"]) {
            files.push(common.join(reference));
        }
    }
    files
}

/// The tracked files that differ between `commit` and the work tree holding `dir`
/// (`git diff --name-only COMMIT`), or why there is no list (not a checkout, or a commit
/// this repository does not have).
pub fn changed_files(dir: &Path, commit: &str) -> Result<Vec<String>, String> {
    if toplevel(dir).is_none() {
        return Err("not in a git checkout".into());
    }
    let object = format!("{commit}^{{commit}}");
    if git(dir, &["cat-file", "-e", &object]).is_none() {
        return Err(format!("commit {commit} is not in this checkout"));
    }
    let list = git(dir, &["diff", "--name-only", commit])
        .ok_or_else(|| format!("`git diff --name-only {commit}` failed"))?;
    Ok(list.lines().map(str::to_string).collect())
}
