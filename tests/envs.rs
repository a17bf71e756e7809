//! Integration tests: envs (being written).
