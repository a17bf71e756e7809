//! Helpers shared by the integration tests: paths of the built binary and plugin libraries.

use std::path::PathBuf;

/// The workspace's target directory (respects `CARGO_TARGET_DIR`).
pub fn target_dir() -> PathBuf {
    if let Ok(d) = std::env::var("CARGO_TARGET_DIR") {
        return PathBuf::from(d);
    }
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join("target")
}

/// Path of a built artifact of the current profile (`debug`).
pub fn artifact(name: &str) -> PathBuf {
    target_dir().join("debug").join(name)
}

/// The `moc` binary built for these tests.
pub fn moc_bin() -> PathBuf {
    artifact("moc")
}

/// A native plugin library built in the workspace (`lib<name>.so`, `.dylib` or `.dll`).
pub fn plugin_lib(crate_name: &str) -> PathBuf {
    let stem = crate_name.replace('-', "_");
    artifact(&format!(
        "{}{stem}{}",
        std::env::consts::DLL_PREFIX,
        std::env::consts::DLL_SUFFIX
    ))
}
