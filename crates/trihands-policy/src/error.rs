//! The crate's error type.

use std::path::PathBuf;

/// Errors of `trihands-policy`. Library code returns these instead of panicking on bad input.
#[derive(Debug, thiserror::Error)]
pub enum PolicyError {
    /// A configuration is inconsistent (e.g. a hidden size not divisible by the head count).
    #[error("invalid configuration: {0}")]
    Config(String),
    /// A batch or observation does not have the shape the configuration expects.
    #[error("shape mismatch: {0}")]
    Shape(String),
    /// Reading or writing a file failed.
    #[error("I/O error on {path}: {source}")]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// A JSON file could not be parsed or written.
    #[error("JSON error in {path}: {source}")]
    Json {
        /// The file.
        path: PathBuf,
        /// The underlying error (carries line and column).
        source: serde_json::Error,
    },
    /// Weights could not be saved or loaded.
    #[error("weights error in {path}: {message}")]
    Weights {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
    /// An output path that trihands refuses to write or replace (nothing was changed): a symlink or special
    /// file, or a folder that is not a trihands checkpoint.
    #[error("refusing to write {path}: {reason}")]
    OutputRefused {
        /// The output path.
        path: PathBuf,
        /// Why.
        reason: String,
    },
    /// A folder given as a checkpoint lacks a valid `trihands_checkpoint.json` manifest.
    #[error("{path} is not a trihands checkpoint: {reason}")]
    NotACheckpoint {
        /// The folder.
        path: PathBuf,
        /// What is missing or wrong.
        reason: String,
    },
    /// A checkpoint file whose SHA-256 differs from the one in the checkpoint's manifest.
    #[error(
        "{path}: checksum mismatch (SHA-256 {found}, the checkpoint manifest says {expected}); the file is corrupt or was changed"
    )]
    Checksum {
        /// The file.
        path: PathBuf,
        /// SHA-256 (hex) recorded in the manifest.
        expected: String,
        /// SHA-256 (hex) of the file now.
        found: String,
    },
    /// A weights file whose tensor does not have the shape the model expects (or lacks the tensor).
    #[error("{path}: tensor `{tensor}` is {found}, the model's is {expected:?}")]
    WeightShape {
        /// The weights file.
        path: PathBuf,
        /// The tensor's name in the file.
        tensor: String,
        /// The model's shape.
        expected: Vec<usize>,
        /// What the file holds (`[..]` shape, or `missing`).
        found: String,
    },
    /// A device name that this build does not know (or whose backend feature is off).
    #[error(
        "unknown or unavailable device `{0}` (known: flex, ndarray [feature ndarray], wgpu [feature wgpu], cuda[:N] [feature cuda])"
    )]
    Device(String),
    /// A training set could not be read into minibatches.
    #[error(transparent)]
    Dataset(#[from] trihands_dataset::DatasetError),
    /// A numerical problem (non-finite loss, empty batch …).
    #[error("numerical error: {0}")]
    Numerical(String),
    /// A data-parallel worker thread ([`crate::Trainer::set_data_parallel`]) panicked (the backend's message).
    #[error("data-parallel worker {device} panicked: {message}")]
    Worker {
        /// The worker's index in the device list.
        device: usize,
        /// The panic message.
        message: String,
    },
}

/// Result alias of this crate.
pub type Result<T> = std::result::Result<T, PolicyError>;

impl PolicyError {
    /// Wraps an I/O error with the path it concerns.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io { path: path.into(), source }
    }
}
