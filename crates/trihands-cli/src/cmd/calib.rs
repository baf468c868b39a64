//! `trihands calib` (placeholder until its crate lands).

/// Arguments of `trihands calib`.
#[derive(clap::Args, Debug)]
pub struct CalibArgs {}

/// Runs `trihands calib`.
pub fn run(_args: &CalibArgs) -> anyhow::Result<()> {
    anyhow::bail!("trihands calib is not part of this build yet")
}
