//! `trihands robot` (placeholder until its crate lands).

/// Arguments of `trihands robot`.
#[derive(clap::Args, Debug)]
pub struct RobotArgs {}

/// Runs `trihands robot`.
pub fn run(_args: &RobotArgs) -> anyhow::Result<()> {
    anyhow::bail!("trihands robot is not part of this build yet")
}
