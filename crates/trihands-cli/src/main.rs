//! The `trihands` command-line tool.
fn main() -> anyhow::Result<()> {
    Ok(())
}
