//! `trihands mano` (placeholder until its crate lands).

/// Arguments of `trihands mano`.
#[derive(clap::Args, Debug)]
pub struct ManoArgs {}

/// Runs `trihands mano`.
pub fn run(_args: &ManoArgs) -> anyhow::Result<()> {
    anyhow::bail!("trihands mano is not part of this build yet")
}
