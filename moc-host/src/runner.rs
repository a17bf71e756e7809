//! (in progress)

/// Not built yet.
pub fn cli_run(_args: &crate::cli::RunArgs) -> anyhow::Result<()> {
    anyhow::bail!("`moc runner` is not built yet")
}
