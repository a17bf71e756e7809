//! An out-of-tree moc plugin crate, written as a user would: a teacher and an environment
//! registered with `moc_api::register_plugin!`, tested alone with `moc_api::testkit`, and a
//! binary (`custom-moc`, `src/main.rs`) that is `moc` with these plugins added.
//!
//! - [`lp_bandit`]: `custom/lp-bandit`, a learning-progress bandit over a discretised task box.
//! - [`double_integrator`]: `custom/double-integrator`, a 1-D point mass to stop on a goal.

pub mod double_integrator;
pub mod lp_bandit;

/// Names this crate in a binary or test, so the linker keeps its registrations
/// (`moc_host::cli::main_with(&[custom_teacher::link])`).
pub fn link() {}
