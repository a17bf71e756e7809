//! Integration tests: teachers (being written).
