//! `vservo bench` (placeholder until its issue lands).

/// Command-line arguments of `vservo bench`.
#[derive(Debug, clap::Args)]
pub struct Args {}

/// Runs `vservo bench`.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`vservo bench` is not built yet")
}
