//! `vservo sim` (placeholder until its issue lands).

/// Command-line arguments of `vservo sim`.
#[derive(Debug, clap::Args)]
pub struct Args {}

/// Runs `vservo sim`.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`vservo sim` is not built yet")
}
