//! One module per subcommand; each exposes `…Args` and `run`.

pub mod calib;
pub mod dataset;
pub mod demo;
pub mod eval;
pub mod experiment;
pub mod mano;
pub mod plots;
pub mod policy;
pub mod robot;
pub mod triangulate;
pub mod undistort;
pub mod world;

use std::path::Path;

use anyhow::{Context, Result};

/// Writes a file atomically: a temporary file in the same folder, then a rename over the target.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let mut tmp =
        tempfile::NamedTempFile::new_in(dir).with_context(|| format!("temporary file in {}", dir.display()))?;
    std::io::Write::write_all(&mut tmp, bytes).with_context(|| format!("writing {}", path.display()))?;
    tmp.persist(path).with_context(|| format!("renaming into {}", path.display()))?;
    Ok(())
}
