//! The rules every trihands writer applies to its output paths (see `docs/FILES.md`):
//! * a path that exists and is not a regular file is never replaced by a file write
//!   ([`unsafe_output_reason`]);
//! * a file is written atomically, through a temporary sibling and a rename ([`write_atomic`]);
//! * one process at a time writes an output: [`OutputLock`] is an advisory lock file next to the output,
//!   held with an OS file lock (`flock`), so it dies with the process that held it.

use std::fs::{File, OpenOptions};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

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

/// Writes `bytes` to `path` atomically: a temporary file in the same folder (created, with the folder, if
/// needed), synced, then renamed over `path`. A `path` that [`unsafe_output_reason`] refuses is left as it is
/// (error kind [`std::io::ErrorKind::InvalidInput`], naming the path and the reason); the temporary file is
/// removed on every error.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    static COUNTER: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let refuse = |path: &Path| -> std::io::Result<()> {
        match unsafe_output_reason(path)? {
            Some(reason) => Err(std::io::Error::new(
                std::io::ErrorKind::InvalidInput,
                format!("refusing to replace {}: {reason}", path.display()),
            )),
            None => Ok(()),
        }
    };
    refuse(path)?;
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir)?;
    let name = path.file_name().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let n = COUNTER.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let tmp = dir.join(format!(".{name}.tmp-{}-{n}", std::process::id()));
    let result = (|| {
        let mut f = OpenOptions::new().write(true).create_new(true).open(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        drop(f);
        // Checked again: the target may have been replaced by a link while the bytes were written.
        refuse(path)?;
        std::fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// An advisory lock on an output path, held until dropped.
///
/// The lock file is the hidden sibling `.<name>.<purpose>.lock` of the output; it holds the pid of the
/// holder (for the error message only). The lock itself is an OS file lock on that file, so a process that
/// is killed releases it: a lock file left behind by a `kill -9` is taken over by the next writer. The file
/// is removed when the lock is dropped (normal return, error return, or a panic unwinding through it).
#[derive(Debug)]
pub struct OutputLock {
    path: PathBuf,
    // Held open: closing it releases the OS lock.
    _file: File,
}

impl OutputLock {
    /// Takes the lock of `target` for `purpose` (a short tag, e.g. `write`), without waiting. If another
    /// process (or another handle in this process) holds it, the error is of kind
    /// [`std::io::ErrorKind::WouldBlock`] and names the output, the lock file and the holder's pid.
    pub fn acquire(target: &Path, purpose: &str) -> std::io::Result<Self> {
        let parent = target.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
        let name = target.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "output".into());
        std::fs::create_dir_all(parent)?;
        let path = parent.join(format!(".{name}.{purpose}.lock"));
        // A lock holder removes the file before releasing it; whoever locked the removed file retries.
        for _ in 0..16 {
            if let Some(reason) = unsafe_output_reason(&path)? {
                return Err(std::io::Error::other(format!("lock file {}: {reason}", path.display())));
            }
            let mut file = OpenOptions::new().read(true).write(true).create(true).truncate(false).open(&path)?;
            match file.try_lock() {
                Ok(()) => {}
                Err(std::fs::TryLockError::WouldBlock) => {
                    let mut text = String::new();
                    let _ = file.read_to_string(&mut text);
                    let holder = text.trim().parse::<u32>().map(|p| format!("pid {p}")).unwrap_or("a process".into());
                    return Err(std::io::Error::new(
                        std::io::ErrorKind::WouldBlock,
                        format!(
                            "{} is being written by another trihands process ({holder}, lock file {}); wait for \
                             it to finish or choose another output",
                            target.display(),
                            path.display()
                        ),
                    ));
                }
                Err(std::fs::TryLockError::Error(e)) => return Err(e),
            }
            if same_file(&file, &path) {
                file.set_len(0)?;
                file.write_all(format!("{}\n", std::process::id()).as_bytes())?;
                return Ok(Self { path, _file: file });
            }
        }
        Err(std::io::Error::other(format!("could not take the lock file {}", path.display())))
    }

    /// The lock file.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for OutputLock {
    fn drop(&mut self) {
        // Removed while still locked, so nobody can lock this file and believe it current.
        let _ = std::fs::remove_file(&self.path);
    }
}

#[cfg(unix)]
fn same_file(file: &File, path: &Path) -> bool {
    use std::os::unix::fs::MetadataExt;
    match (file.metadata(), std::fs::symlink_metadata(path)) {
        (Ok(a), Ok(b)) => a.dev() == b.dev() && a.ino() == b.ino(),
        _ => false,
    }
}

#[cfg(not(unix))]
fn same_file(_file: &File, path: &Path) -> bool {
    path.is_file()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn write_atomic_replaces_files_refuses_links_and_folders_and_leaves_no_temporaries() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("sub").join("a.json");
        write_atomic(&out, b"one").unwrap();
        write_atomic(&out, b"two").unwrap();
        assert_eq!(std::fs::read(&out).unwrap(), b"two");
        let folder = dir.path().join("folder");
        std::fs::create_dir(&folder).unwrap();
        let err = write_atomic(&folder, b"x").unwrap_err();
        assert_eq!(err.kind(), std::io::ErrorKind::InvalidInput);
        assert!(err.to_string().contains("directory"), "{err}");
        #[cfg(unix)]
        {
            let link = dir.path().join("link.json");
            std::os::unix::fs::symlink(&out, &link).unwrap();
            let err = write_atomic(&link, b"x").unwrap_err();
            assert!(err.to_string().contains("symbolic link"), "{err}");
            assert_eq!(std::fs::read(&out).unwrap(), b"two", "the link's target is untouched");
        }
        let names: Vec<_> = std::fs::read_dir(out.parent().unwrap()).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names, vec![std::ffi::OsString::from("a.json")], "no temporary file is left");
    }

    #[test]
    fn a_second_writer_is_refused_until_the_first_is_done() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("ckpt");
        let first = OutputLock::acquire(&out, "write").unwrap();
        let lock_file = first.path().to_path_buf();
        assert_eq!(lock_file, dir.path().join(".ckpt.write.lock"));
        // Another thread (another open file description) cannot take it.
        let err = std::thread::scope(|s| s.spawn(|| OutputLock::acquire(&out, "write").unwrap_err()).join().unwrap());
        assert_eq!(err.kind(), std::io::ErrorKind::WouldBlock);
        let msg = err.to_string();
        assert!(msg.contains(&format!("pid {}", std::process::id())) && msg.contains("ckpt"), "{msg}");
        // Another purpose is another lock.
        drop(OutputLock::acquire(&out, "run").unwrap());
        drop(first);
        assert!(!lock_file.exists(), "the lock file is removed on release");
        drop(OutputLock::acquire(&out, "write").unwrap());
    }

    #[test]
    fn many_threads_one_winner_at_a_time() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("set");
        let holders = std::sync::atomic::AtomicUsize::new(0);
        std::thread::scope(|s| {
            for _ in 0..8 {
                s.spawn(|| {
                    for _ in 0..50 {
                        if let Ok(l) = OutputLock::acquire(&out, "write") {
                            let n = holders.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
                            assert_eq!(n, 0, "two holders at once");
                            std::thread::yield_now();
                            holders.fetch_sub(1, std::sync::atomic::Ordering::SeqCst);
                            drop(l);
                        }
                    }
                });
            }
        });
    }

    #[test]
    fn a_stale_lock_file_is_taken_over() {
        // What a killed process leaves: the file, with its pid, but no OS lock.
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("out");
        std::fs::write(dir.path().join(".out.write.lock"), b"999999999\n").unwrap();
        let l = OutputLock::acquire(&out, "write").unwrap();
        assert_eq!(std::fs::read_to_string(l.path()).unwrap().trim(), std::process::id().to_string());
    }

    #[cfg(unix)]
    #[test]
    fn a_symlink_as_lock_file_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        std::os::unix::fs::symlink(dir.path().join("elsewhere"), dir.path().join(".out.write.lock")).unwrap();
        assert!(OutputLock::acquire(&dir.path().join("out"), "write").is_err());
        assert!(!dir.path().join("elsewhere").exists());
    }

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
