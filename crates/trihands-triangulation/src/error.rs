//! Typed errors of the triangulation crate. Every file error names the file and, where it makes sense,
//! the record (1-based line of a JSON-lines file, frame number or camera name of a JSON file).

use std::path::PathBuf;

/// Everything that can go wrong in `trihands-triangulation`.
#[derive(Debug, thiserror::Error)]
pub enum TriangulationError {
    /// A file could not be opened, read, written or renamed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A file (or one record of it) is not valid JSON of the expected shape.
    #[error("{path}: record {record}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// The record: a 1-based line number, a frame number or a key path.
        record: String,
        /// What is wrong.
        message: String,
    },
    /// Observations name a camera that the calibration does not have.
    #[error("{path}: record {record}: unknown camera {camera:?}")]
    UnknownCamera {
        /// The file.
        path: PathBuf,
        /// The record.
        record: String,
        /// The camera name.
        camera: String,
    },
    /// The calibration lacks a camera the take needs (the ego camera, or one that observations use).
    #[error("{path}: calibration has no camera {camera:?}")]
    MissingCalibration {
        /// The calibration file.
        path: PathBuf,
        /// The camera name.
        camera: String,
    },
    /// Two inputs of one take disagree on the number of frames.
    #[error("{path}: {what}: expected {expected} frames, found {found}")]
    FrameCountMismatch {
        /// The file.
        path: PathBuf,
        /// Which inputs disagree.
        what: String,
        /// Frames in the reference input.
        expected: usize,
        /// Frames in this input.
        found: usize,
    },
    /// A configuration value is out of range.
    #[error("invalid configuration: {0}")]
    InvalidConfig(String),
    /// An input that is structurally invalid (e.g. a rig without the ego camera).
    #[error("invalid input: {0}")]
    InvalidInput(String),
    /// Writing parquet failed.
    #[error("{path}: parquet: {message}")]
    Parquet {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
    /// An output path that trihands refuses to replace: a symlink, a directory, a device or another
    /// non-regular file (nothing was written).
    #[error("{path}: refusing to write: {reason}")]
    UnsafeOutput {
        /// The output path.
        path: PathBuf,
        /// Why (what the path is).
        reason: String,
    },
    /// Two inputs of one run would write the same output files.
    #[error(
        "inputs {first_index} ({}) and {second_index} ({}) share the output name {name:?}; rename one of them",
        .first.display(),
        .second.display()
    )]
    DuplicateTakeName {
        /// The shared output name.
        name: String,
        /// 1-based position of the first input in the list (the manifest's take entries).
        first_index: usize,
        /// The first input.
        first: PathBuf,
        /// 1-based position of the second input.
        second_index: usize,
        /// The second input.
        second: PathBuf,
    },
    /// A camera or pose error from `trihands-geometry`.
    #[error(transparent)]
    Geometry(#[from] trihands_geometry::GeometryError),
}

/// Result alias of this crate.
pub type Result<T, E = TriangulationError> = std::result::Result<T, E>;

impl TriangulationError {
    /// An [`Io`](Self::Io) error for `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io { path: path.into(), source }
    }

    /// A [`Parse`](Self::Parse) error for `path` at `record`.
    pub fn parse(path: impl Into<PathBuf>, record: impl ToString, message: impl ToString) -> Self {
        Self::Parse { path: path.into(), record: record.to_string(), message: message.to_string() }
    }
}
