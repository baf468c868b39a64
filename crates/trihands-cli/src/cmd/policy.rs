//! `trihands policy` (placeholder until its crate lands).

/// Arguments of `trihands policy`.
#[derive(clap::Args, Debug)]
pub struct PolicyArgs {}

/// Runs `trihands policy`.
pub fn run(_args: &PolicyArgs) -> anyhow::Result<()> {
    anyhow::bail!("trihands policy is not part of this build yet")
}
