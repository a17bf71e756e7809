//! Integration tests: runner (being written).
