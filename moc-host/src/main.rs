//! The `moc` binary: a thin wrapper over `moc_host::cli`.

fn main() -> std::process::ExitCode {
    moc_host::cli::main()
}
