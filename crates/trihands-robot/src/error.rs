//! The crate's error type.

use std::path::PathBuf;

use crate::camera::CameraError;
use crate::protocol::ProtocolError;
use crate::safety::SafetyViolation;

/// Everything that can go wrong in `trihands-robot`.
#[derive(Debug, thiserror::Error)]
pub enum RobotError {
    /// A URDF file could not be read or parsed.
    #[error("URDF {path}: {message}")]
    Urdf {
        /// The file (or `<embedded …>` for the built-in models).
        path: PathBuf,
        /// What urdf-rs or the chain builder reported.
        message: String,
    },
    /// The URDF parsed but does not describe the expected serial chain.
    #[error("kinematic chain: {0}")]
    Chain(String),
    /// A joint vector or pose argument was unusable (wrong length, NaN, …).
    #[error("invalid input: {0}")]
    InvalidInput(String),
    /// A firmware version string could not be parsed.
    #[error("firmware version {0:?} is not of the form S-V<major>.<minor>-<patch>")]
    Firmware(String),
    /// A CAN frame could not be encoded or decoded.
    #[error(transparent)]
    Protocol(#[from] ProtocolError),
    /// A command was refused by the safety envelope; nothing was sent.
    #[error("safety: {0}")]
    Safety(#[from] SafetyViolation),
    /// parry could not answer a collision query.
    #[error("collision query: {0}")]
    CollisionQuery(#[from] crate::collision::QueryError),
    /// A camera source failed (or a finite one ended: [`CameraError::EndOfStream`]).
    #[error("camera: {0}")]
    Camera(#[from] CameraError),
    /// The CAN bus failed.
    #[error("CAN bus: {0}")]
    Bus(String),
    /// The arm did not answer as expected within the allowed time.
    #[error("timeout: {0}")]
    Timeout(String),
    /// The arm answered a configuration command with other values than were set.
    #[error("arm configuration: {0}")]
    ConfigMismatch(String),
    /// The feedback watchdog fired (no fresh feedback); the arm was held and then disabled.
    #[error("watchdog: no feedback for {age_s:.3} s (limit {limit_s:.3} s); arm disabled")]
    Watchdog {
        /// Age of the newest feedback when the watchdog fired.
        age_s: f64,
        /// The configured disable bound.
        limit_s: f64,
    },
    /// The emergency stop was triggered; the e-stop frame was sent.
    #[error("emergency stop")]
    EmergencyStop,
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// A JSON file did not match the expected schema.
    #[error("{path}: line {line}, column {column}: {message}")]
    Json {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: usize,
        /// 1-based column.
        column: usize,
        /// What serde_json reported.
        message: String,
    },
}

/// `Result` with [`RobotError`].
pub type Result<T, E = RobotError> = std::result::Result<T, E>;
