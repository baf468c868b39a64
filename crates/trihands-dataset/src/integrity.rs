//! Checksum manifests of the LeRobot datasets trihands writes (`meta/trihands_checksums.json`).
//!
//! [`write_v30`](crate::lerobot::write_v30) hashes every file of the dataset it builds (SHA-256, the same
//! code as policy checkpoints: [`trihands_geometry::integrity`]) and writes the manifest last, before the
//! folder is renamed into place. [`LeRobotDataset::open`](crate::lerobot::LeRobotDataset::open) verifies it
//! when it is there, before parsing anything:
//! * every listed file must exist, be a regular file and match ([`DatasetError::Checksum`] names it);
//! * a regular file under `meta/`, `data/` or `videos/` that is not listed is an error (a file added after
//!   trihands wrote the dataset could otherwise be read unchecked);
//! * a dataset without the manifest (a foreign LeRobot dataset, or one written by an older trihands) is
//!   read without verification: foreign LeRobot datasets must stay importable.
//!
//! [`TrainSet::open`](crate::trainset::TrainSet::open) requires the manifest (training sets are only ever
//! written by trihands).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use trihands_geometry::integrity::{is_sha256_hex, sha256_file};

use crate::error::{DatasetError, Result, io_err};

/// The manifest's path inside a dataset.
pub const CHECKSUMS_FILE: &str = "meta/trihands_checksums.json";
/// Its `format` field.
pub const CHECKSUMS_FORMAT: &str = "trihands-checksums";
/// Its `version` field.
pub const CHECKSUMS_VERSION: u32 = 1;
/// Most files a manifest may list (and a dataset folder may hold when hashed).
pub const MAX_FILES: usize = 1_000_000;
/// Largest manifest read.
const MAX_MANIFEST_BYTES: u64 = 256 << 20;
/// Folders nested deeper than this are refused while hashing.
const MAX_DEPTH: usize = 16;
/// Folders whose files must all be listed.
const COVERED: [&str; 3] = ["meta", "data", "videos"];

/// `meta/trihands_checksums.json`.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ChecksumManifest {
    /// [`CHECKSUMS_FORMAT`].
    pub format: String,
    /// [`CHECKSUMS_VERSION`].
    pub version: u32,
    /// Path relative to the dataset root (`/`-separated) → SHA-256 (lower-case hex).
    pub files: BTreeMap<String, String>,
}

/// What [`verify_dataset`] found.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Verification {
    /// Every file matched its manifest: the files checked, in order, and their total size in bytes.
    Verified {
        /// Relative paths checked.
        files: Vec<String>,
        /// Total bytes hashed.
        bytes: u64,
    },
    /// The dataset has no manifest (foreign LeRobot dataset, or an older trihands): nothing was checked.
    NoManifest,
}

/// Regular files under `root`, relative and `/`-separated, sorted; symlinks and special files are refused.
fn list_files(root: &Path) -> Result<Vec<String>> {
    fn walk(root: &Path, dir: &Path, depth: usize, out: &mut Vec<String>) -> Result<()> {
        if depth > MAX_DEPTH {
            return Err(DatasetError::Unverified { path: dir.into(), reason: "folders nested too deep".into() });
        }
        for entry in std::fs::read_dir(dir).map_err(io_err(dir))? {
            let entry = entry.map_err(io_err(dir))?;
            let path = entry.path();
            let t = entry.file_type().map_err(io_err(&path))?;
            if t.is_dir() {
                walk(root, &path, depth + 1, out)?;
            } else if t.is_file() {
                let rel = path.strip_prefix(root).unwrap_or(&path);
                let parts: Vec<String> =
                    rel.components().map(|c| c.as_os_str().to_string_lossy().into_owned()).collect();
                out.push(parts.join("/"));
                if out.len() > MAX_FILES {
                    return Err(DatasetError::Unverified {
                        path: root.into(),
                        reason: format!("more than {MAX_FILES} files"),
                    });
                }
            } else {
                return Err(DatasetError::Unverified {
                    path,
                    reason: "a symbolic link or special file inside a dataset".into(),
                });
            }
        }
        Ok(())
    }
    let mut out = Vec::new();
    walk(root, root, 0, &mut out)?;
    out.sort();
    Ok(out)
}

/// Hashes every file under `root` (the manifest itself excepted) and writes the manifest. Called by
/// [`write_v30`](crate::lerobot::write_v30) on the temporary folder, after every other file.
pub fn write_manifest(root: &Path) -> Result<ChecksumManifest> {
    let mut files = BTreeMap::new();
    for rel in list_files(root)? {
        if rel == CHECKSUMS_FILE {
            continue;
        }
        let path = root.join(&rel);
        files.insert(rel, sha256_file(&path).map_err(io_err(&path))?);
    }
    let manifest = ChecksumManifest { format: CHECKSUMS_FORMAT.into(), version: CHECKSUMS_VERSION, files };
    let bytes = serde_json::to_vec_pretty(&manifest).map_err(|e| DatasetError::InvalidInput(e.to_string()))?;
    let path = root.join(CHECKSUMS_FILE);
    std::fs::write(&path, bytes).map_err(io_err(&path))?;
    Ok(manifest)
}

fn safe_relative(rel: &str) -> bool {
    !rel.is_empty()
        && !rel.starts_with('/')
        && !rel.contains('\\')
        && rel.split('/').all(|c| !c.is_empty() && c != "." && c != "..")
}

/// Reads and checks the shape of `root`'s manifest; `None` when there is none.
pub fn read_manifest(root: &Path) -> Result<Option<ChecksumManifest>> {
    let path = root.join(CHECKSUMS_FILE);
    let meta = match std::fs::symlink_metadata(&path) {
        Ok(m) => m,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(DatasetError::Io { path, source: e }),
    };
    let bad = |reason: String| DatasetError::Unverified { path: path.clone(), reason };
    if !meta.is_file() {
        return Err(bad("not a regular file".into()));
    }
    if meta.len() > MAX_MANIFEST_BYTES {
        return Err(bad(format!("{} bytes, more than a checksum manifest can be", meta.len())));
    }
    let bytes = std::fs::read(&path).map_err(io_err(&path))?;
    let m: ChecksumManifest = serde_json::from_slice(&bytes).map_err(|e| DatasetError::Json {
        path: path.clone(),
        line: e.line(),
        message: e.to_string(),
    })?;
    if m.format != CHECKSUMS_FORMAT || m.version != CHECKSUMS_VERSION {
        return Err(bad(format!(
            "format {:?} version {}, this build reads {CHECKSUMS_FORMAT:?} version {CHECKSUMS_VERSION}",
            m.format, m.version
        )));
    }
    if m.files.len() > MAX_FILES {
        return Err(bad(format!("lists {} files, more than {MAX_FILES}", m.files.len())));
    }
    for (rel, sum) in &m.files {
        if !safe_relative(rel) || rel == CHECKSUMS_FILE {
            return Err(bad(format!("lists the path {rel:?}, which is not a file inside the dataset")));
        }
        if !is_sha256_hex(sum) {
            return Err(bad(format!("the checksum of {rel:?} is not a SHA-256")));
        }
    }
    Ok(Some(m))
}

/// Verifies `root` against its manifest (see the module docs). A dataset without a manifest gives
/// [`Verification::NoManifest`]; use [`require_verified`] where one is required.
pub fn verify_dataset(root: &Path) -> Result<Verification> {
    let Some(m) = read_manifest(root)? else {
        return Ok(Verification::NoManifest);
    };
    let present = list_files(root)?;
    for rel in &present {
        let top = rel.split('/').next().unwrap_or_default();
        if rel != CHECKSUMS_FILE && COVERED.contains(&top) && !m.files.contains_key(rel) {
            return Err(DatasetError::Unverified {
                path: root.join(rel),
                reason: format!("not listed in {CHECKSUMS_FILE}: added after trihands wrote the dataset"),
            });
        }
    }
    let mut bytes = 0;
    for (rel, expected) in &m.files {
        let path: PathBuf = root.join(rel);
        let meta = std::fs::symlink_metadata(&path).map_err(io_err(&path))?;
        if !meta.is_file() {
            return Err(DatasetError::Unverified {
                path,
                reason: "listed in the checksums but not a regular file".into(),
            });
        }
        let found = sha256_file(&path).map_err(io_err(&path))?;
        if &found != expected {
            return Err(DatasetError::Checksum { path, expected: expected.clone(), found });
        }
        bytes += meta.len();
    }
    Ok(Verification::Verified { files: m.files.keys().cloned().collect(), bytes })
}

/// [`verify_dataset`], with a missing manifest an error ([`DatasetError::Unverified`]).
pub fn require_verified(root: &Path) -> Result<Verification> {
    match verify_dataset(root)? {
        Verification::NoManifest => Err(DatasetError::Unverified {
            path: root.join(CHECKSUMS_FILE),
            reason: "missing: this training set was written by a trihands without checksums (or is not a \
                     trihands training set); build it again"
                .into(),
        }),
        v => Ok(v),
    }
}

/// The files [`write_v30`](crate::lerobot::write_v30) writes besides the manifest and the extras of a
/// training set: what a dataset written by a trihands without checksums holds.
const PRE_CHECKSUM_FILES: [&str; 7] = [
    "data/chunk-000/file-000.parquet",
    "meta/episodes/chunk-000/file-000.parquet",
    "meta/tasks.parquet",
    "meta/info.json",
    "meta/stats.json",
    "meta/trihands.json",
    "meta/trihands_stats.json",
];

/// What an output folder for a dataset holds now (see [`inspect_dataset_target`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DatasetTarget {
    /// Nothing.
    Absent,
    /// An empty folder.
    EmptyDir,
    /// A dataset trihands wrote, with no other file in it.
    Dataset,
}

/// Inspects `dir` as a dataset output that may be replaced. Accepted: an absent path, an empty folder, and a
/// dataset trihands wrote that holds nothing else: every file is listed in its `meta/trihands_checksums.json`,
/// or (a trihands without checksums) it is a training set (`meta/trihands.json`) and every file is one that
/// trihands writes into a training set. Anything else — a file, a symlink, a foreign dataset, a trihands dataset with
/// a file added — is refused with [`DatasetError::UnsafeOutput`] naming the reason. Checksums are not
/// verified here (a damaged trihands dataset may be replaced).
pub fn inspect_dataset_target(dir: &Path) -> Result<DatasetTarget> {
    let refuse = |reason: String| DatasetError::UnsafeOutput { path: dir.into(), reason };
    let meta = match std::fs::symlink_metadata(dir) {
        Ok(m) => m,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(DatasetTarget::Absent),
        Err(e) => return Err(DatasetError::Io { path: dir.into(), source: e }),
    };
    if meta.file_type().is_symlink() {
        return Err(refuse("it is a symbolic link; nothing was changed".into()));
    }
    if !meta.is_dir() {
        return Err(refuse("it is not a folder; nothing was changed".into()));
    }
    let files = list_files(dir).map_err(|e| refuse(format!("{e}; nothing was changed")))?;
    if files.is_empty() && std::fs::read_dir(dir).map_err(io_err(dir))?.next().is_none() {
        return Ok(DatasetTarget::EmptyDir);
    }
    let listed: Vec<String> = match read_manifest(dir) {
        Ok(Some(m)) => m.files.into_keys().collect(),
        Ok(None) => {
            // A plain LeRobot v3.0 dataset has the same file names: only a training set (`meta/trihands.json`)
            // is recognisably trihands' without the manifest.
            if !files.iter().any(|f| f == "meta/trihands.json") {
                return Err(refuse(format!(
                    "it exists and is not a dataset trihands wrote (no {CHECKSUMS_FILE}); nothing was changed"
                )));
            }
            PRE_CHECKSUM_FILES.iter().map(|s| s.to_string()).collect()
        }
        Err(e) => return Err(refuse(format!("its checksum manifest does not read ({e}); nothing was changed"))),
    };
    if let Some(foreign) = files.iter().find(|f| *f != CHECKSUMS_FILE && !listed.contains(f)) {
        return Err(refuse(format!(
            "it holds {foreign:?}, which trihands did not write there (not a trihands dataset, or one with a file \
             added); nothing was changed"
        )));
    }
    Ok(DatasetTarget::Dataset)
}

/// Replaces the dataset at `dir` with what `write` writes there (`write` gets an absent path, as
/// [`write_v30`](crate::lerobot::write_v30) requires). `dir` must pass [`inspect_dataset_target`]. An
/// existing dataset is first renamed to a hidden `.<name>.old-…` sibling and deleted only once the new one
/// is in place; if `write` fails, it is renamed back.
pub fn replace_dataset(dir: &Path, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    let _lock = trihands_geometry::output::OutputLock::acquire(dir, "replace").map_err(io_err(dir))?;
    match inspect_dataset_target(dir)? {
        DatasetTarget::Absent => write(dir),
        DatasetTarget::EmptyDir => {
            std::fs::remove_dir(dir).map_err(io_err(dir))?;
            write(dir)
        }
        DatasetTarget::Dataset => {
            let name = dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "dataset".into());
            let parent = dir.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
            let old = parent.join(format!(".{name}.old-{}", std::process::id()));
            if old.exists() {
                std::fs::remove_dir_all(&old).map_err(io_err(&old))?;
            }
            std::fs::rename(dir, &old).map_err(io_err(dir))?;
            match write(dir) {
                Ok(()) => std::fs::remove_dir_all(&old).map_err(io_err(&old)),
                Err(e) => {
                    if !dir.exists() {
                        let _ = std::fs::rename(&old, dir);
                    }
                    Err(e)
                }
            }
        }
    }
}
