//! (in progress)

/// Not built yet.
pub fn describe(_name: &str) -> anyhow::Result<()> {
    anyhow::bail!("`moc env describe` is not built yet")
}

/// Not built yet.
pub fn bench(_name: &str, _steps: u64, _seed: u64) -> anyhow::Result<()> {
    anyhow::bail!("`moc env bench` is not built yet")
}
