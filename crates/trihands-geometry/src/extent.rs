//! Image-space scale alignment (paper: "Image-space scale alignment" and its appendix).
//!
//! An object of size S at depth z fills the fraction f·S/(z·H) of an image of height H and focal length f.
//! Making that fraction equal for the human camera c (the *undistorted pinhole* of the head-mounted fisheye)
//! and the robot/sim camera s gives the extent-matched depth
//!
//! ```text
//! z_robot = z_human · (H_c / f_c) · (f_s / H_s) = z_human · tan(FOV_c/2) / tan(FOV_s/2)
//! ```
//!
//! Both sides must use the same image axis. When the human view is turned by 90° relative to the robot's
//! (raw sideways Aria frames), the human's other axis is the one that lines up: [`Axis::other`].

use crate::camera::{ImageSize, Pinhole};
use crate::error::{GeometryError, Result};

/// An image axis.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "snake_case"))]
pub enum Axis {
    /// Along u (image width).
    Horizontal,
    /// Along v (image height).
    Vertical,
}

impl Axis {
    /// The perpendicular axis.
    pub fn other(self) -> Self {
        match self {
            Self::Horizontal => Self::Vertical,
            Self::Vertical => Self::Horizontal,
        }
    }
}

/// The extent (pixels) and focal length (pixels) of a pinhole along an axis.
pub fn extent_and_focal(camera: &Pinhole, axis: Axis) -> (f64, f64) {
    match axis {
        Axis::Horizontal => (f64::from(camera.size.width), camera.fx),
        Axis::Vertical => (f64::from(camera.size.height), camera.fy),
    }
}

/// Full field of view (radians) of a centred pinhole along an axis: 2·atan(extent / (2f)).
pub fn field_of_view(camera: &Pinhole, axis: Axis) -> f64 {
    let (extent, f) = extent_and_focal(camera, axis);
    2.0 * (extent / (2.0 * f)).atan()
}

/// A centred pinhole of `size` whose horizontal and vertical fields of view are `fov_x` and `fov_y`
/// (radians, each in (0, π)): f = (extent/2) / tan(FOV/2). With the paper's ablation numbers,
/// (1280×720, 85.7°, 59.7°) gives fx ≈ 690, fy ≈ 627.
pub fn pinhole_for_fov(size: ImageSize, fov_x: f64, fov_y: f64) -> Result<Pinhole> {
    let valid = |fov: f64| fov > 0.0 && fov < std::f64::consts::PI;
    if !valid(fov_x) || !valid(fov_y) {
        return Err(GeometryError::InvalidCamera(format!(
            "field of view must lie in (0°, 180°), got {fov_x} / {fov_y} rad"
        )));
    }
    let fx = f64::from(size.width) / 2.0 / (fov_x / 2.0).tan();
    let fy = f64::from(size.height) / 2.0 / (fov_y / 2.0).tan();
    Pinhole::centered(fx, fy, size)
}

/// A centred pinhole of `size` with square pixels whose field of view along `axis` is `fov` (radians).
pub fn pinhole_for_fov_along(size: ImageSize, fov: f64, axis: Axis) -> Result<Pinhole> {
    if !(fov > 0.0 && fov < std::f64::consts::PI) {
        return Err(GeometryError::InvalidCamera(format!("field of view must lie in (0°, 180°), got {fov} rad")));
    }
    let extent = match axis {
        Axis::Horizontal => f64::from(size.width),
        Axis::Vertical => f64::from(size.height),
    };
    let f = extent / 2.0 / (fov / 2.0).tan();
    Pinhole::centered(f, f, size)
}

/// The extent-matched pinhole for the human view: the robot camera's fields of view at the size the
/// human frames are undistorted to (the model input is resized from this image afterwards).
pub fn extent_matched_pinhole(robot: &Pinhole, size: ImageSize) -> Result<Pinhole> {
    pinhole_for_fov(size, field_of_view(robot, Axis::Horizontal), field_of_view(robot, Axis::Vertical))
}

/// z_robot = z_human·(H_c/f_c)·(f_s/H_s), with both extents taken along `axis`.
pub fn extent_matched_depth(z_human: f64, human: &Pinhole, robot: &Pinhole, axis: Axis) -> f64 {
    z_human * depth_scale(human, axis, robot, axis)
}

/// The rotated-camera variant: the human view is turned 90° relative to the robot's, so the human's
/// `axis.other()` lines up with the robot's `axis`.
pub fn extent_matched_depth_rotated(z_human: f64, human: &Pinhole, robot: &Pinhole, robot_axis: Axis) -> f64 {
    z_human * depth_scale(human, robot_axis.other(), robot, robot_axis)
}

/// The factor (H_c/f_c)·(f_s/H_s) between the two cameras' depths.
pub fn depth_scale(human: &Pinhole, human_axis: Axis, robot: &Pinhole, robot_axis: Axis) -> f64 {
    let (h_c, f_c) = extent_and_focal(human, human_axis);
    let (h_s, f_s) = extent_and_focal(robot, robot_axis);
    (h_c / f_c) * (f_s / h_s)
}

/// The same factor from fields of view: tan(FOV_c/2) / tan(FOV_s/2).
pub fn depth_scale_from_fov(fov_human: f64, fov_robot: f64) -> f64 {
    (fov_human / 2.0).tan() / (fov_robot / 2.0).tan()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn deg(d: f64) -> f64 {
        d.to_radians()
    }

    #[test]
    fn reference_factors_of_cameras_md() {
        // Human 110°: robot VFOV 58° → 2.576, HFOV 87° → 1.505, 42.5° → 3.672.
        assert!((depth_scale_from_fov(deg(110.0), deg(58.0)) - 2.576).abs() < 5e-4);
        assert!((depth_scale_from_fov(deg(110.0), deg(87.0)) - 1.505).abs() < 5e-4);
        assert!((depth_scale_from_fov(deg(110.0), deg(42.5)) - 3.672).abs() < 5e-4);
    }

    #[test]
    fn paper_ablation_intrinsics() {
        // (1280, 720, 690, 627) spans 85.7° × 59.7°.
        let cam = pinhole_for_fov(
            ImageSize::new(1280, 720),
            2.0 * (640.0f64 / 690.0).atan(),
            2.0 * (360.0f64 / 627.0).atan(),
        )
        .unwrap();
        assert!((cam.fx - 690.0).abs() < 1e-9 && (cam.fy - 627.0).abs() < 1e-9);
        assert!((field_of_view(&cam, Axis::Horizontal).to_degrees() - 85.7).abs() < 0.05);
        assert!((field_of_view(&cam, Axis::Vertical).to_degrees() - 59.7).abs() < 0.05);
    }

    #[test]
    fn depth_formula_matches_fov_form_and_preserves_image_extent() {
        let human = pinhole_for_fov_along(ImageSize::new(512, 512), deg(110.0), Axis::Vertical).unwrap();
        let robot = pinhole_for_fov(ImageSize::new(640, 480), deg(87.0), deg(58.0)).unwrap();
        let z = 0.45;
        let zr = extent_matched_depth(z, &human, &robot, Axis::Vertical);
        assert!((zr / z - depth_scale_from_fov(deg(110.0), deg(58.0))).abs() < 1e-12);
        // An object of size S fills the same fraction of both images.
        let s = 0.08;
        let frac_h = human.fy * s / (z * 512.0);
        let frac_r = robot.fy * s / (zr * 480.0);
        assert!((frac_h - frac_r).abs() < 1e-12);
        // Rotated variant uses the human's width against the robot's height.
        let wide = pinhole_for_fov(ImageSize::new(800, 400), deg(100.0), deg(60.0)).unwrap();
        let rotated = extent_matched_depth_rotated(z, &wide, &robot, Axis::Vertical);
        assert!((rotated / z - depth_scale_from_fov(deg(100.0), deg(58.0))).abs() < 1e-12);
    }

    #[test]
    fn extent_matched_pinhole_copies_robot_fov() {
        let robot = Pinhole::new(616.0, 616.0, 319.5, 239.5, ImageSize::new(640, 480)).unwrap();
        let human = extent_matched_pinhole(&robot, ImageSize::new(1280, 960)).unwrap();
        assert!((field_of_view(&human, Axis::Horizontal) - field_of_view(&robot, Axis::Horizontal)).abs() < 1e-12);
        assert!((human.fx - 1232.0).abs() < 1e-9);
        assert!(pinhole_for_fov(ImageSize::new(10, 10), 0.0, 1.0).is_err());
    }
}
