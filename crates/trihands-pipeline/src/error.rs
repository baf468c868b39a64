//! Errors of the pipeline stages.

use std::path::PathBuf;

use thiserror::Error;

/// Everything that can go wrong in a pipeline stage.
#[derive(Debug, Error)]
pub enum PipelineError {
    /// A configuration value is out of range or inconsistent with the inputs.
    #[error("invalid configuration: {0}")]
    InvalidConfig(String),
    /// A stage's input holds nothing the stage can use (the message says what was looked for).
    #[error("{path}: {message}")]
    Input {
        /// The input file or folder.
        path: PathBuf,
        /// What is wrong with it.
        message: String,
    },
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A config file does not parse.
    #[error("{path}: {message}")]
    Config {
        /// The config file.
        path: PathBuf,
        /// The parser's message (with line and column).
        message: String,
    },
    /// Geometry (camera models, calibration files, undistortion).
    #[error(transparent)]
    Geometry(#[from] trihands_geometry::GeometryError),
    /// Triangulation.
    #[error(transparent)]
    Triangulation(#[from] trihands_triangulation::TriangulationError),
    /// MANO.
    #[error(transparent)]
    Mano(#[from] trihands_mano::ManoError),
    /// Datasets.
    #[error(transparent)]
    Dataset(#[from] trihands_dataset::DatasetError),
    /// The policy.
    #[error(transparent)]
    Policy(#[from] trihands_policy::PolicyError),
    /// A camera failed, stalled or ended while the loop needed it.
    #[error("camera {camera}: {message}")]
    Camera {
        /// The camera's name.
        camera: String,
        /// What happened.
        message: String,
    },
    /// The arm (kinematics).
    #[error(transparent)]
    Robot(#[from] trihands_robot::RobotError),
    /// Hand detection and estimation (pre/post-processing or a model runtime).
    #[error(transparent)]
    Hands(#[from] trihands_hands::HandsError),
    /// Detection failed on one image.
    #[error("camera {camera}, frame {frame}: {message}")]
    Detect {
        /// The camera's name.
        camera: String,
        /// The take frame.
        frame: u64,
        /// What went wrong (a model runtime's error, a camera that does not fit the frame size).
        message: String,
    },
    /// An output path the stage refuses to replace (a file trihands did not write, or one changed since).
    #[error("refusing to replace {path}: {reason}")]
    Refused {
        /// The output path.
        path: PathBuf,
        /// Why.
        reason: String,
    },
}

impl PipelineError {
    /// An I/O error on `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io { path: path.into(), source }
    }

    /// An input that holds nothing usable.
    pub fn input(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        Self::Input { path: path.into(), message: message.into() }
    }
}

/// Result of a pipeline stage.
pub type Result<T, E = PipelineError> = std::result::Result<T, E>;
