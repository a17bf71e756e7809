//! `moc report` (in progress).

/// `moc report`.
pub fn cli_report(args: &crate::cli::ReportArgs) -> anyhow::Result<()> {
    write_report(&args.dir, &args.merge)
}

/// Writes `dir/report.md` from the runs of `dir` and `merge`.
pub fn write_report(_dir: &std::path::Path, _merge: &[std::path::PathBuf]) -> anyhow::Result<()> {
    Ok(())
}
