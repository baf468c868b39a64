//! The one rule every trihands file writer applies before replacing an output path (see `docs/FILES.md`):
//! a path that exists and is not a regular file is never replaced.

use std::path::Path;

/// Why `path` must not be replaced by a file write, or `None` when it is absent or a regular file.
/// Symlinks are not followed: a symlink is refused whatever it points to.
pub fn unsafe_output_reason(path: &Path) -> std::io::Result<Option<&'static str>> {
    let meta = match std::fs::symlink_metadata(path) {
        Ok(m) => m,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(e),
    };
    let t = meta.file_type();
    Ok(if t.is_symlink() {
        Some("it is a symbolic link (trihands does not write through or replace links)")
    } else if t.is_dir() {
        Some("it is a directory")
    } else if !t.is_file() {
        Some("it is not a regular file (a device, FIFO or socket)")
    } else {
        None
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_absent_paths_and_regular_files_may_be_replaced() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("a");
        assert_eq!(unsafe_output_reason(&file).unwrap(), None);
        std::fs::write(&file, b"x").unwrap();
        assert_eq!(unsafe_output_reason(&file).unwrap(), None);
        assert!(unsafe_output_reason(dir.path()).unwrap().is_some());
        #[cfg(unix)]
        {
            let link = dir.path().join("l");
            std::os::unix::fs::symlink(&file, &link).unwrap();
            assert!(unsafe_output_reason(&link).unwrap().unwrap().contains("symbolic link"));
        }
    }
}
