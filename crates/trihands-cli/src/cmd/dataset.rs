//! `trihands dataset` (placeholder until its crate lands).

/// Arguments of `trihands dataset`.
#[derive(clap::Args, Debug)]
pub struct DatasetArgs {}

/// Runs `trihands dataset`.
pub fn run(_args: &DatasetArgs) -> anyhow::Result<()> {
    anyhow::bail!("trihands dataset is not part of this build yet")
}
