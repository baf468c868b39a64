//! # trihands-geometry
//!
//! The bottom layer of trihands: rigid transforms, rotation conversions, camera models with analytic
//! Jacobians, readers for real calibration files (Ego-Exo4D / Project Aria MPS), fisheye → pinhole
//! undistortion maps, and the paper's image-space scale alignment ("extent matching").
//!
//! Conventions (see `docs/ARCHITECTURE.md` and the module docs):
//! * Transforms are named `b_from_a`: `world_from_camera * point_in_camera = point_in_world`.
//! * Pixel coordinates: integer `(u, v)` is the *centre* of a pixel; an image covers
//!   `[-0.5, W-0.5] × [-0.5, H-0.5]`.
//! * Camera frame: x along increasing u, y along increasing v, z forward.
//! * Units: metres, radians, pixels.

pub mod error;
pub mod rotation;
pub mod transform;

pub use error::GeometryError;
pub use transform::Pose;
pub mod camera;

pub use camera::{AnyCamera, BrownConrady, CameraModel, Fisheye624, ImageSize, KannalaBrandt, Pinhole};
pub mod calib;
pub mod extent;
pub mod integrity;
pub mod output;
pub mod undistort;
