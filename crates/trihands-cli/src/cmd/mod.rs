//! One module per subcommand; each exposes `…Args` and `run`.

pub mod calib;
pub mod dataset;
pub mod demo;
pub mod detect;
pub mod eval;
pub mod experiment;
pub mod fixture;
pub mod hands;
pub mod joint_space;
pub mod mano;
pub mod plots;
pub mod policy;
pub mod robot;
pub mod robot_run;
pub mod strips;
pub mod triangulate;
pub mod undistort;
pub mod worker;
pub mod world;

use std::path::Path;

use anyhow::{Context, Result, bail};
pub use trihands_geometry::output::unsafe_output_reason;

fn check_output_file(path: &Path) -> Result<()> {
    if let Some(reason) = unsafe_output_reason(path).with_context(|| format!("inspecting {}", path.display()))? {
        bail!("refusing to write {}: {reason}", path.display());
    }
    Ok(())
}

/// Writes a file atomically: a temporary file in the same folder, then a rename over the target. A target
/// that exists and is not a regular file (a symlink, directory, device …) is refused and left as it is; the
/// temporary file is removed on every error.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomic_with(path, bytes, &|| {})
}

/// [`write_atomic`] with a hook between writing the temporary file and the rename (for tests).
fn write_atomic_with(path: &Path, bytes: &[u8], before_rename: &dyn Fn()) -> Result<()> {
    check_output_file(path)?;
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    // A NamedTempFile deletes itself when dropped, so every early return below cleans up.
    let mut tmp = tempfile::Builder::new()
        .prefix(&format!(".{}.tmp-", path.file_name().map(|n| n.to_string_lossy()).unwrap_or_default()))
        .tempfile_in(dir)
        .with_context(|| format!("temporary file in {}", dir.display()))?;
    std::io::Write::write_all(&mut tmp, bytes).with_context(|| format!("writing {}", path.display()))?;
    tmp.as_file().sync_all().with_context(|| format!("writing {}", path.display()))?;
    before_rename();
    check_output_file(path)?;
    tmp.persist(path).with_context(|| format!("renaming into {}", path.display()))?;
    Ok(())
}

/// Range-checked command-line numbers: clap value parsers whose errors say the accepted range.
pub mod limits {
    /// A value parser for integers in `lo..=hi`.
    pub fn usize_in(lo: usize, hi: usize) -> impl Fn(&str) -> Result<usize, String> + Clone + Send + Sync + 'static {
        move |s: &str| {
            let v: usize = s.trim().parse().map_err(|_| format!("{s:?} is not a whole number"))?;
            if (lo..=hi).contains(&v) { Ok(v) } else { Err(format!("{v} is out of range (allowed: {lo} to {hi})")) }
        }
    }

    /// A value parser for finite numbers in `[lo, hi]`, or `(lo, hi]` when `lo_open`.
    pub fn f64_in(
        lo: f64,
        lo_open: bool,
        hi: f64,
    ) -> impl Fn(&str) -> Result<f64, String> + Clone + Send + Sync + 'static {
        move |s: &str| {
            let v: f64 = s.trim().parse().map_err(|_| format!("{s:?} is not a number"))?;
            let above = if lo_open { v > lo } else { v >= lo };
            if v.is_finite() && above && v <= hi {
                Ok(v)
            } else {
                let open = if lo_open { "(" } else { "[" };
                Err(format!("{v} is out of range (allowed: finite values in {open}{lo}, {hi}])"))
            }
        }
    }

    /// A value parser for any finite number (rejects NaN and infinities).
    pub fn finite(s: &str) -> Result<f64, String> {
        let v: f64 = s.trim().parse().map_err(|_| format!("{s:?} is not a number"))?;
        if v.is_finite() { Ok(v) } else { Err(format!("{v} is not a finite number")) }
    }
}

#[cfg(test)]
mod tests {
    use super::limits::{f64_in, finite, usize_in};
    use super::*;

    #[test]
    fn integer_ranges_name_their_bounds() {
        let p = usize_in(1, 4096);
        assert_eq!(p("16"), Ok(16));
        assert!(p("0").unwrap_err().contains("1 to 4096"));
        assert!(p("4097").is_err());
        assert!(p("-1").unwrap_err().contains("whole number"));
        assert!(p("99999999999999999999999").is_err());
    }

    #[test]
    fn float_ranges_reject_non_finite_values() {
        let p = f64_in(0.0, true, 3600.0);
        assert_eq!(p("10"), Ok(10.0));
        for bad in ["0", "-1", "nan", "inf", "1e300"] {
            assert!(p(bad).is_err(), "{bad}");
        }
        assert_eq!(f64_in(0.0, false, 1.0)("0"), Ok(0.0));
        assert!(finite("NaN").is_err() && finite("-inf").is_err());
        assert_eq!(finite("-0.5"), Ok(-0.5));
    }

    fn leftovers(dir: &Path) -> Vec<String> {
        std::fs::read_dir(dir)
            .expect("read dir")
            .filter_map(|e| e.ok())
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| n.contains(".tmp-"))
            .collect()
    }

    #[test]
    fn write_atomic_replaces_regular_files_and_refuses_directories() {
        let dir = tempfile::tempdir().expect("tmp");
        let p = dir.path().join("a.json");
        write_atomic(&p, b"one").expect("write");
        write_atomic(&p, b"two").expect("overwrite");
        assert_eq!(std::fs::read(&p).expect("read"), b"two");
        let sub = dir.path().join("sub");
        std::fs::create_dir(&sub).expect("mkdir");
        let err = write_atomic(&sub, b"x").expect_err("a directory is refused");
        assert!(err.to_string().contains("is a directory"), "{err}");
        assert!(leftovers(dir.path()).is_empty());
    }

    #[cfg(unix)]
    #[test]
    fn write_atomic_refuses_symlinks_and_devices() {
        let dir = tempfile::tempdir().expect("tmp");
        let target = dir.path().join("precious.txt");
        std::fs::write(&target, b"keep me").expect("write");
        let link = dir.path().join("table.json");
        std::os::unix::fs::symlink(&target, &link).expect("symlink");
        let err = write_atomic(&link, b"new").expect_err("a symlink is refused");
        assert!(err.to_string().contains("symbolic link"), "{err}");
        assert!(std::fs::symlink_metadata(&link).expect("link").file_type().is_symlink());
        assert_eq!(std::fs::read(&target).expect("read"), b"keep me");
        let err = write_atomic(Path::new("/dev/null"), b"x").expect_err("a device is refused");
        assert!(err.to_string().contains("not a regular file"), "{err}");
        assert!(leftovers(dir.path()).is_empty());
    }

    #[test]
    fn write_atomic_removes_its_temporary_file_on_error() {
        let dir = tempfile::tempdir().expect("tmp");
        let out = dir.path().join("out.json");
        let err = write_atomic_with(&out, b"x", &|| std::fs::create_dir(&out).expect("mkdir"))
            .expect_err("the target turned into a directory before the rename");
        assert!(err.to_string().contains("is a directory"), "{err}");
        assert_eq!(leftovers(dir.path()), Vec::<String>::new());
    }
}
