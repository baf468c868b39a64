//! The crate's error type.

use std::path::PathBuf;

/// Everything that can go wrong in `trihands-mano`.
#[derive(Debug, thiserror::Error)]
pub enum ManoError {
    /// The file could not be opened or read.
    #[error("cannot read {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The file name does not end in `.npz` or `.pkl` and its first bytes are neither a zip nor a pickle.
    #[error("{path}: unknown model file type (expected a .npz archive or a .pkl pickle)")]
    UnknownFormat {
        /// The file.
        path: PathBuf,
    },
    /// The `.npz` archive itself is broken (truncated, not a zip, unreadable entry).
    #[error("{path}: invalid .npz archive: {reason}")]
    Npz {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// One `.npy` entry of an archive is malformed or uses an unsupported dtype.
    #[error("{path}: entry `{entry}`: invalid .npy data: {reason}")]
    Npy {
        /// The file.
        path: PathBuf,
        /// The archive entry (e.g. `shapedirs.npy`).
        entry: String,
        /// What is wrong.
        reason: String,
    },
    /// The pickle stream is malformed, truncated or uses an opcode this data-only reader does not support.
    #[error("{path}: pickle byte {offset}: {reason}")]
    Pickle {
        /// The file.
        path: PathBuf,
        /// Byte offset of the offending opcode.
        offset: usize,
        /// What is wrong.
        reason: String,
    },
    /// A value in the model is a chumpy object (the official `MANO_*.pkl` release stores `shapedirs` that way).
    #[error(
        "{path}: key `{key}` is a chumpy object; this reader never runs pickled code, so convert the file once in \
         Python first: load it with a chumpy stub (or Python 2 + chumpy), replace every chumpy value by \
         `np.asarray(value)` (its array is the `x` entry of the pickled state) and every scipy sparse matrix by \
         `.toarray()`, then `np.savez('MANO_RIGHT.npz', **arrays)` (see smplx `tools/clean_ch.py`)"
    )]
    Chumpy {
        /// The file.
        path: PathBuf,
        /// The key whose value is a chumpy object.
        key: String,
    },
    /// A required key is missing.
    #[error("{path}: missing key `{key}`")]
    MissingKey {
        /// The file.
        path: PathBuf,
        /// The missing key.
        key: String,
    },
    /// A key has the wrong shape.
    #[error("{path}: key `{key}` has shape {found:?}, expected {expected}")]
    BadShape {
        /// The file.
        path: PathBuf,
        /// The key.
        key: String,
        /// The shape found.
        found: Vec<usize>,
        /// The shape expected, in words.
        expected: String,
    },
    /// A key has the right shape but an unusable value (wrong type, NaN, bad index, wrong tree).
    #[error("{path}: key `{key}`: {reason}")]
    BadValue {
        /// The file.
        path: PathBuf,
        /// The key.
        key: String,
        /// What is wrong.
        reason: String,
    },
    /// Parameters or inputs handed to a function are inconsistent (wrong lengths, NaN, empty sequences).
    #[error("invalid input: {0}")]
    InvalidInput(String),
    /// A keypoint file (JSON or CSV) could not be parsed.
    #[error("{path}: record {record}: {reason}")]
    KeypointFile {
        /// The file.
        path: PathBuf,
        /// 1-based record (frame) number, or 0 for the whole file.
        record: usize,
        /// What is wrong.
        reason: String,
    },
    /// Reading a triangulated take (its parquet) failed; the error names the file and row.
    #[error(transparent)]
    Take(#[from] trihands_triangulation::TriangulationError),
    /// An output path trihands refuses to replace (a file it did not write, or not a regular file); nothing
    /// was written.
    #[error("{path}: refusing to write: {reason}")]
    UnsafeOutput {
        /// The output path.
        path: PathBuf,
        /// Why.
        reason: String,
    },
    /// A sequence fit failed (options, input order, factorisation).
    #[error(transparent)]
    Sequence(#[from] crate::sequence::SequenceError),
    /// Encoding the fit as parquet failed.
    #[error("{path}: parquet: {message}")]
    Parquet {
        /// The output file.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
}

/// Shorthand for `Result<T, ManoError>`.
pub type Result<T> = std::result::Result<T, ManoError>;
