//! Errors of the simulator.

use thiserror::Error;

/// Everything that can go wrong in the simulator.
#[derive(Debug, Error)]
pub enum SimError {
    /// A configuration value is out of range.
    #[error("invalid configuration: {0}")]
    InvalidConfig(String),
    /// Geometry (camera models, extent matching).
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
    /// The arm.
    #[error(transparent)]
    Robot(#[from] trihands_robot::RobotError),
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: std::path::PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A record of a file is malformed.
    #[error("{path}:{line}: {message}")]
    Parse {
        /// The file.
        path: std::path::PathBuf,
        /// 1-based line (or record) number.
        line: usize,
        /// What is wrong.
        message: String,
    },
}

/// Result with [`SimError`].
pub type Result<T, E = SimError> = std::result::Result<T, E>;
