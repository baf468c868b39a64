//! Atomic file and directory writes.
//!
//! [`write_atomic`] replaces only regular files: an output path that is a symlink, a directory, a
//! device, a FIFO or a socket is refused with [`DatasetError::UnsafeOutput`] and left as it is.

use std::io::Write;
use std::path::{Path, PathBuf};

use crate::error::{DatasetError, Result, io_err};
pub use trihands_geometry::output::unsafe_output_reason;

/// A temporary sibling path `dir/.name.tmp-<pid>-<n>` in the same directory as `path`.
pub(crate) fn temp_sibling(path: &Path) -> Result<PathBuf> {
    static COUNTER: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let name = path
        .file_name()
        .ok_or_else(|| DatasetError::InvalidInput(format!("{} has no file name", path.display())))?
        .to_string_lossy()
        .into_owned();
    let n = COUNTER.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let dir = path.parent().unwrap_or_else(|| Path::new("."));
    Ok(dir.join(format!(".{name}.tmp-{}-{n}", std::process::id())))
}

/// Refuses `path` as a file output if it exists and is not a regular file.
pub(crate) fn check_output_file(path: &Path) -> Result<()> {
    match unsafe_output_reason(path).map_err(io_err(path))? {
        Some(reason) => Err(DatasetError::UnsafeOutput { path: path.to_path_buf(), reason: reason.into() }),
        None => Ok(()),
    }
}

/// Writes `bytes` to `path` atomically: a temporary file in the same directory, synced, then renamed.
/// A `path` that exists and is not a regular file (a symlink, directory, device …) is refused; the
/// temporary file is removed on every error.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomic_with(path, bytes, &|| {})
}

/// [`write_atomic`] with a hook run between writing the temporary file and renaming it (tests use it
/// to change the target under the writer's feet).
fn write_atomic_with(path: &Path, bytes: &[u8], before_rename: &dyn Fn()) -> Result<()> {
    check_output_file(path)?;
    let tmp = temp_sibling(path)?;
    let mut created = false;
    let result = (|| {
        let mut f = std::fs::OpenOptions::new().write(true).create_new(true).open(&tmp).map_err(io_err(&tmp))?;
        created = true;
        f.write_all(bytes).map_err(io_err(&tmp))?;
        f.sync_all().map_err(io_err(&tmp))?;
        drop(f);
        before_rename();
        check_output_file(path)?;
        std::fs::rename(&tmp, path).map_err(io_err(path))
    })();
    if result.is_err() && created {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

#[cfg(test)]
mod tests {
    use super::*;

    fn leftovers(dir: &Path) -> Vec<String> {
        std::fs::read_dir(dir)
            .expect("read dir")
            .filter_map(|e| e.ok())
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| n.contains(".tmp-"))
            .collect()
    }

    #[test]
    fn replaces_a_regular_file() {
        let dir = tempfile::tempdir().expect("tmp");
        let p = dir.path().join("a.json");
        write_atomic(&p, b"one").expect("write");
        write_atomic(&p, b"two").expect("overwrite");
        assert_eq!(std::fs::read(&p).expect("read"), b"two");
        assert!(leftovers(dir.path()).is_empty());
    }

    #[cfg(unix)]
    #[test]
    fn refuses_a_symlink_and_keeps_its_target() {
        let dir = tempfile::tempdir().expect("tmp");
        let target = dir.path().join("precious.txt");
        std::fs::write(&target, b"keep me").expect("write");
        let link = dir.path().join("out.json");
        std::os::unix::fs::symlink(&target, &link).expect("symlink");
        let err = write_atomic(&link, b"new").expect_err("a symlink output is refused");
        assert!(matches!(&err, DatasetError::UnsafeOutput { path, .. } if path == &link), "{err}");
        assert!(err.to_string().contains("symbolic link"), "{err}");
        assert!(std::fs::symlink_metadata(&link).expect("link").file_type().is_symlink());
        assert_eq!(std::fs::read(&target).expect("read"), b"keep me");
        assert!(leftovers(dir.path()).is_empty());
    }

    #[cfg(unix)]
    #[test]
    fn refuses_a_dangling_symlink() {
        let dir = tempfile::tempdir().expect("tmp");
        let link = dir.path().join("out.json");
        std::os::unix::fs::symlink(dir.path().join("nowhere"), &link).expect("symlink");
        assert!(matches!(write_atomic(&link, b"x"), Err(DatasetError::UnsafeOutput { .. })));
        assert!(!dir.path().join("nowhere").exists());
    }

    #[test]
    fn refuses_a_directory() {
        let dir = tempfile::tempdir().expect("tmp");
        let sub = dir.path().join("out.json");
        std::fs::create_dir(&sub).expect("mkdir");
        std::fs::write(sub.join("inside"), b"x").expect("write");
        let err = write_atomic(&sub, b"x").expect_err("a directory output is refused");
        assert!(err.to_string().contains("directory"), "{err}");
        assert!(sub.join("inside").is_file());
        assert!(leftovers(dir.path()).is_empty());
    }

    #[cfg(unix)]
    #[test]
    fn refuses_a_special_file() {
        // /dev/null is a character device on every unix; its parent is not writable for the
        // temporary file either way, so the check must come first and name the device.
        let err = write_atomic(Path::new("/dev/null"), b"x").expect_err("a device output is refused");
        assert!(matches!(err, DatasetError::UnsafeOutput { .. }), "{err}");
        assert!(err.to_string().contains("not a regular file"), "{err}");
    }

    #[test]
    fn removes_the_temporary_file_on_error() {
        let dir = tempfile::tempdir().expect("tmp");
        // The target's parent is a file: the temporary file cannot be created.
        let blocker = dir.path().join("file");
        std::fs::write(&blocker, b"x").expect("write");
        assert!(write_atomic(&blocker.join("out.json"), b"x").is_err());
        // A directory appears at the target after the temporary file was written: refused, and the
        // temporary file is gone.
        let out = dir.path().join("out.json");
        let err = write_atomic_with(&out, b"x", &|| std::fs::create_dir(&out).expect("mkdir"))
            .expect_err("the target changed into a directory");
        assert!(matches!(err, DatasetError::UnsafeOutput { .. }), "{err}");
        assert_eq!(leftovers(dir.path()), Vec::<String>::new());
    }
}
