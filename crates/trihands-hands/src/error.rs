//! The crate's error type.

use std::path::PathBuf;

use trihands_geometry::GeometryError;

/// Everything that can go wrong in hand pre- and post-processing. Bad input is an error, never a panic.
#[derive(Debug, thiserror::Error)]
pub enum HandsError {
    /// A box that is empty, inverted, not finite or off the image.
    #[error("invalid box: {0}")]
    InvalidBox(String),
    /// An image of unusable size.
    #[error("invalid image: {0}")]
    InvalidImage(String),
    /// A model output of the wrong shape.
    #[error("invalid tensor: {0}")]
    InvalidTensor(String),
    /// A configuration value out of range.
    #[error("invalid configuration: {0}")]
    InvalidConfig(String),
    /// A pixel or direction outside the camera model's valid field of view.
    #[error("outside the camera's valid field of view: {0}")]
    OutsideFieldOfView(String),
    /// From the geometry crate (remap tables, cameras).
    #[error(transparent)]
    Geometry(#[from] GeometryError),
    /// Loading or running an ONNX model ([`crate::onnx`]).
    #[error(transparent)]
    Onnx(#[from] crate::onnx::OnnxError),
    /// Reported by a model runtime behind [`crate::runtime::TensorModel`].
    #[error("model runtime: {0}")]
    Runtime(String),
    /// Reading or writing a file.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// A bad line of a box-pair file (`box_translation::read_box_pairs`; line 0: the whole file).
    #[error("{path}, line {line}: {reason}")]
    BoxPairs {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: usize,
        /// What is wrong.
        reason: String,
    },
    /// A box translation checkpoint that cannot be read or written (header, checksum, record).
    #[error("{path}: {message}")]
    Weights {
        /// The weights or header file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// An output path trihands will not replace (not a file it wrote, a symlink, a folder).
    #[error("refusing to write {path}: {reason}")]
    OutputRefused {
        /// The output.
        path: PathBuf,
        /// Why.
        reason: String,
    },
    /// Training diverged (a non-finite loss).
    #[error("training: {0}")]
    Training(String),
}

/// `Result` with [`HandsError`].
pub type Result<T> = std::result::Result<T, HandsError>;
