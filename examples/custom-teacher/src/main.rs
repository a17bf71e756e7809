//! `custom-moc`: the `moc` command line with this crate's plugins added.
//!
//! `main_with` names `custom_teacher::link`, so the linker keeps this crate (and with it the
//! registrations of `custom/lp-bandit` and `custom/double-integrator`).

fn main() -> std::process::ExitCode {
    moc_host::cli::main_with(&[custom_teacher::link])
}
