//! (in progress)

/// Not built yet.
pub fn cli_bench(_args: &crate::cli::BenchArgs) -> anyhow::Result<()> {
    anyhow::bail!("`moc bench` is not built yet")
}
