//! Stamps the binary with the commit of its sources and whether their tree was dirty
//! (`MOC_BUILD_COMMIT`, `MOC_BUILD_TREE`: `clean`, `dirty` or `unknown`; read by
//! `moc_host::provenance`). Outside a git checkout, or without git, both say `unknown`.

#[allow(dead_code)]
#[path = "src/provenance/git.rs"]
mod git;

use std::path::PathBuf;

/// The workspace's paths whose change can change the binary (the crates it links, the
/// manifests and lock file); a change reruns this script so the dirty flag follows the tree.
const SOURCES: &[&str] = &[
    "Cargo.toml",
    "Cargo.lock",
    "moc-api",
    "moc-plugins",
    "envs",
    "moc-host/src",
    "moc-host/Cargo.toml",
    "moc-host/build.rs",
];

fn main() {
    let crate_dir = PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").expect("set by cargo"));
    let workspace = crate_dir.join("..");
    for source in SOURCES {
        let path = workspace.join(source);
        if path.exists() {
            println!("cargo:rerun-if-changed={}", path.display());
        }
    }
    for file in git::state_files(&crate_dir) {
        // A ref that is only in packed-refs has no file: watching a missing path reruns
        // the script every build, so watch only what exists.
        if file.exists() {
            println!("cargo:rerun-if-changed={}", file.display());
        }
    }
    let (commit, tree) = match git::head(&crate_dir) {
        Some((commit, dirty)) => (commit, if dirty { "dirty" } else { "clean" }),
        None => ("unknown".to_string(), "unknown"),
    };
    println!("cargo:rustc-env=MOC_BUILD_COMMIT={commit}");
    println!("cargo:rustc-env=MOC_BUILD_TREE={tree}");
}
