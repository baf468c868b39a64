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
