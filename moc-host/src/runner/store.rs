//! Run-directory files; atomic writes come from `crate::fsutil`.

use std::path::Path;

use anyhow::Context;

/// [`crate::fsutil::write_atomic`], with the path in the error.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    crate::fsutil::write_atomic(path, bytes)
        .with_context(|| format!("{}: cannot write", path.display()))
}
