//! `vservo register` (placeholder until its issue lands).

/// Command-line arguments of `vservo register`.
#[derive(Debug, clap::Args)]
pub struct Args {}

/// Runs `vservo register`.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`vservo register` is not built yet")
}
