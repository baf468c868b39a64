//! The ideal pinhole (Aria "Linear"; the target of undistortion).

use nalgebra::{Matrix2x3, Matrix3, Vector2, Vector3};

use super::{CameraModel, ImageSize, is_positive, perspective_jacobian};
use crate::error::{GeometryError, Result};

/// Pinhole camera: pixel = (fx·x/z + cx, fy·y/z + cy).
#[derive(Clone, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Pinhole {
    /// Focal length along u (px).
    pub fx: f64,
    /// Focal length along v (px).
    pub fy: f64,
    /// Principal point u (px).
    pub cx: f64,
    /// Principal point v (px).
    pub cy: f64,
    /// Image size.
    pub size: ImageSize,
}

impl Pinhole {
    /// A pinhole from its intrinsics; focal lengths must be positive and everything finite.
    pub fn new(fx: f64, fy: f64, cx: f64, cy: f64, size: ImageSize) -> Result<Self> {
        if ![fx, fy, cx, cy].iter().all(|v| v.is_finite()) || fx <= 0.0 || fy <= 0.0 {
            return Err(GeometryError::InvalidCamera(format!(
                "pinhole needs finite values and f > 0, got {fx} {fy} {cx} {cy}"
            )));
        }
        Ok(Self { fx, fy, cx, cy, size })
    }

    /// A pinhole with its principal point at the image centre ((W−1)/2, (H−1)/2), like Aria's
    /// `get_linear_camera_calibration`.
    pub fn centered(fx: f64, fy: f64, size: ImageSize) -> Result<Self> {
        Self::new(fx, fy, (f64::from(size.width) - 1.0) / 2.0, (f64::from(size.height) - 1.0) / 2.0, size)
    }

    /// The calibration matrix K.
    pub fn k_matrix(&self) -> Matrix3<f64> {
        Matrix3::new(self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0)
    }

    /// Horizontal and vertical field of view (radians) spanned by the image edges.
    pub fn field_of_view(&self) -> (f64, f64) {
        let w = f64::from(self.size.width);
        let h = f64::from(self.size.height);
        (
            ((self.cx + 0.5) / self.fx).atan() + ((w - 0.5 - self.cx) / self.fx).atan(),
            ((self.cy + 0.5) / self.fy).atan() + ((h - 0.5 - self.cy) / self.fy).atan(),
        )
    }
}

impl CameraModel for Pinhole {
    fn image_size(&self) -> ImageSize {
        self.size
    }

    fn project(&self, p: &Vector3<f64>) -> Option<Vector2<f64>> {
        if !is_positive(p.z) {
            return None;
        }
        let out = Vector2::new(self.fx * p.x / p.z + self.cx, self.fy * p.y / p.z + self.cy);
        out.iter().all(|v| v.is_finite()).then_some(out)
    }

    fn project_with_jacobian(&self, p: &Vector3<f64>) -> Option<(Vector2<f64>, Matrix2x3<f64>)> {
        let pixel = self.project(p)?;
        let mut j = perspective_jacobian(p);
        j.row_mut(0).scale_mut(self.fx);
        j.row_mut(1).scale_mut(self.fy);
        Some((pixel, j))
    }

    fn unproject(&self, pixel: &Vector2<f64>) -> Option<Vector3<f64>> {
        let ray = Vector3::new((pixel.x - self.cx) / self.fx, (pixel.y - self.cy) / self.fy, 1.0);
        ray.iter().all(|v| v.is_finite()).then_some(ray)
    }

    fn max_valid_angle(&self) -> f64 {
        std::f64::consts::FRAC_PI_2
    }
}
