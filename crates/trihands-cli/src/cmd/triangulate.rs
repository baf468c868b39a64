//! `trihands triangulate` (placeholder until its crate lands).

/// Arguments of `trihands triangulate`.
#[derive(clap::Args, Debug)]
pub struct TriangulateArgs {}

/// Runs `trihands triangulate`.
pub fn run(_args: &TriangulateArgs) -> anyhow::Result<()> {
    anyhow::bail!("trihands triangulate is not part of this build yet")
}
