//! Typed errors of the geometry crate.

use std::path::PathBuf;

/// Everything that can go wrong in `trihands-geometry`.
#[derive(Debug, thiserror::Error)]
pub enum GeometryError {
    /// A file could not be opened or read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A record of a calibration or trajectory file is malformed.
    #[error("{path}:{line}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// 1-based line (or record) number; 0 when the whole file is concerned.
        line: usize,
        /// What is wrong.
        message: String,
    },
    /// A quaternion that should be unit length is not.
    #[error("quaternion {quat:?} has norm {norm}, expected 1 (tolerance {tolerance})")]
    NonUnitQuaternion {
        /// The raw values in the order they were given.
        quat: [f64; 4],
        /// Their Euclidean norm.
        norm: f64,
        /// Accepted deviation from 1.
        tolerance: f64,
    },
    /// A matrix that should be a rotation is not orthonormal with determinant +1.
    #[error("matrix is not a rotation (orthonormality error {error:e})")]
    NotARotation {
        /// Frobenius norm of RᵀR − I plus |det R − 1|.
        error: f64,
    },
    /// A 6D rotation whose two columns are (nearly) parallel or zero.
    #[error("degenerate 6D rotation: the two columns are parallel or zero")]
    Degenerate6d,
    /// Camera parameters that no model accepts.
    #[error("invalid camera parameters: {0}")]
    InvalidCamera(String),
    /// A typed error found in one record of a file (a CSV row, a JSONL line, a camera entry of a JSON
    /// document): names the file, the 1-based line and the record, and keeps the underlying error
    /// (`UnknownModel`, `NonUnitQuaternion`, `InvalidCamera`, …) for matching.
    #[error("{path}:{line}: {record}: {error}")]
    InRecord {
        /// The file.
        path: PathBuf,
        /// 1-based line of the record (0 when it could not be located).
        line: usize,
        /// Which record, e.g. `cam_uid cam01` or `CameraCalibrations[2] (camera-rgb)`.
        record: String,
        /// What is wrong with it.
        error: Box<GeometryError>,
    },
    /// An unknown camera model name in a calibration file.
    #[error("unknown camera model {0:?}")]
    UnknownModel(String),
    /// Image buffers whose size does not match what an operation expects.
    #[error("image size mismatch: {0}")]
    ImageSize(String),
    /// An image could not be decoded or encoded.
    #[error("image {path}: {message}")]
    Image {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
}

/// Result alias of this crate.
pub type Result<T, E = GeometryError> = std::result::Result<T, E>;
