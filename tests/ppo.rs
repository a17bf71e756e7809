//! Integration tests: ppo (being written).
