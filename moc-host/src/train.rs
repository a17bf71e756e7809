//! (in progress)

/// Not built yet.
pub fn cli_train(_args: &crate::cli::TrainArgs) -> anyhow::Result<()> {
    anyhow::bail!("`moc train` is not built yet")
}
