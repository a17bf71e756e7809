//! Atomic file writes: results and checkpoints are never half-written. The one writer lives
//! in `moc_api::fsutil` so that plugins (e.g. MOC's `save_to`) use it too.

pub use moc_api::fsutil::write_atomic;
