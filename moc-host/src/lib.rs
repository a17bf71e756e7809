//! The moc host: assembles plugins into runs. Training loop, manifest runner, reports and the
//! `moc` CLI (the `moc` curriculum is a plugin, in `moc-plugins`). Nothing imports this crate but binaries and
//! tests.

pub mod bench;
pub mod cli;
pub mod envcmd;
pub mod fsutil;
pub mod provenance;
pub mod render;
pub mod report;
pub mod rundir;
pub mod runlog;
pub mod runner;
pub mod slurm;
pub mod train;
pub mod traincmd;

/// Force-links the built-in plugin crates so their registrations exist in this binary.
pub fn link_builtin_plugins() {
    moc_plugins::link();
    moc_envs::link();
}
