//! `trihands undistort` (placeholder until its crate lands).

/// Arguments of `trihands undistort`.
#[derive(clap::Args, Debug)]
pub struct UndistortArgs {}

/// Runs `trihands undistort`.
pub fn run(_args: &UndistortArgs) -> anyhow::Result<()> {
    anyhow::bail!("trihands undistort is not part of this build yet")
}
