//! (in progress)

/// Not built yet.
pub fn cli_report(_args: &crate::cli::ReportArgs) -> anyhow::Result<()> {
    anyhow::bail!("`moc report` is not built yet")
}
