//! A downstream user of trihands-geometry's core: where a head-mounted fisheye camera sees a point in the
//! world, and how far away the same object must be for a robot's pinhole to see it at the same size.

use nalgebra::Point3;
use trihands_geometry::extent::{Axis, extent_matched_depth};
use trihands_geometry::{CameraModel, Fisheye624, GeometryError, ImageSize, Pinhole, Pose};

/// Pixel of `point_in_world` in a camera at `world_from_camera`, `None` outside its valid field of view.
pub fn pixel_of(camera: &dyn CameraModel, world_from_camera: &Pose, point_in_world: &Point3<f64>) -> Option<[f64; 2]> {
    let point_in_camera = world_from_camera.inverse() * point_in_world;
    camera.project_in_image(&point_in_camera.coords).map(|px| [px.x, px.y])
}

/// A 640×480 Fisheye624 with mild radial distortion (Aria SLAM-camera-like limits).
pub fn slam_like_fisheye() -> Result<Fisheye624, GeometryError> {
    let mut params = [0.0; 15];
    params[..4].copy_from_slice(&[240.0, 319.5, 239.5, -0.02]);
    Fisheye624::new(params, ImageSize::new(640, 480), 1.4, Some(330.0))
}

/// The robot-camera depth at which an object seen `z_human` metres away by `human` has the same vertical
/// extent in `robot`'s image.
pub fn matched_depth(z_human: f64, human: &Pinhole, robot: &Pinhole) -> f64 {
    extent_matched_depth(z_human, human, robot, Axis::Vertical)
}
