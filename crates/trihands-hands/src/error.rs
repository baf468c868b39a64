//! The crate's error type.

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
}

/// `Result` with [`HandsError`].
pub type Result<T> = std::result::Result<T, HandsError>;
