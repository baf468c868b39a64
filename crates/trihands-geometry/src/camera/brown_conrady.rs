//! OpenCV's radial-tangential model (k1, k2, p1, p2, k3), as used for RealSense colour streams.
//!
//! The valid region is the disc of normalised radius up to the first fold of r·(1 + k1r² + k2r⁴ + k3r⁶)
//! (capped at `max_angle`); outside it the polynomial is not invertible and projections are rejected.

use nalgebra::{Matrix2, Matrix2x3, Vector2, Vector3};

use super::{CameraModel, ImageSize, at_most, is_positive, perspective_jacobian};
use crate::error::{GeometryError, Result};

/// Brown–Conrady camera.
#[derive(Clone, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(try_from = "BrownConradyParams", into = "BrownConradyParams"))]
pub struct BrownConrady {
    params: BrownConradyParams,
    max_radius: f64,
}

/// The serialised parameters of [`BrownConrady`].
#[derive(Clone, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct BrownConradyParams {
    /// Focal length along u (px).
    pub fx: f64,
    /// Focal length along v (px).
    pub fy: f64,
    /// Principal point u (px).
    pub cx: f64,
    /// Principal point v (px).
    pub cy: f64,
    /// OpenCV order: k1, k2, p1, p2, k3.
    pub distortion: [f64; 5],
    /// Image size.
    pub size: ImageSize,
    /// Largest accepted angle from the optical axis (radians); 80° when absent.
    #[cfg_attr(feature = "serde", serde(default = "default_max_angle"))]
    pub max_angle: f64,
}

fn default_max_angle() -> f64 {
    80f64.to_radians()
}

impl TryFrom<BrownConradyParams> for BrownConrady {
    type Error = GeometryError;
    fn try_from(p: BrownConradyParams) -> Result<Self> {
        Self::with_max_angle(p.fx, p.fy, p.cx, p.cy, p.distortion, p.size, p.max_angle)
    }
}

impl From<BrownConrady> for BrownConradyParams {
    fn from(c: BrownConrady) -> Self {
        c.params
    }
}

impl BrownConrady {
    /// A camera from OpenCV's K and D = (k1, k2, p1, p2, k3), valid up to 80° off axis or the fold.
    pub fn new(fx: f64, fy: f64, cx: f64, cy: f64, distortion: [f64; 5], size: ImageSize) -> Result<Self> {
        Self::with_max_angle(fx, fy, cx, cy, distortion, size, default_max_angle())
    }

    /// As [`new`](Self::new) with an explicit angular limit.
    pub fn with_max_angle(
        fx: f64,
        fy: f64,
        cx: f64,
        cy: f64,
        distortion: [f64; 5],
        size: ImageSize,
        max_angle: f64,
    ) -> Result<Self> {
        let finite = [fx, fy, cx, cy, max_angle].iter().chain(distortion.iter()).all(|v| v.is_finite());
        if !finite || fx <= 0.0 || fy <= 0.0 || !(max_angle > 0.0 && max_angle < std::f64::consts::FRAC_PI_2) {
            return Err(GeometryError::InvalidCamera(format!(
                "Brown–Conrady needs finite values, f > 0 and 0 < max_angle < 90°, got {fx} {fy} {cx} {cy} {distortion:?} {max_angle}"
            )));
        }
        let [k1, k2, _, _, k3] = distortion;
        // d(r) = r(1 + k1r² + k2r⁴ + k3r⁶) has the same odd form as the fisheye polynomials.
        let max_radius = super::polynomial::first_fold(&[k1, k2, k3], max_angle.tan());
        Ok(Self { params: BrownConradyParams { fx, fy, cx, cy, distortion, size, max_angle }, max_radius })
    }

    /// The parameters.
    pub fn params(&self) -> &BrownConradyParams {
        &self.params
    }

    fn distort(&self, x: f64, y: f64) -> (Vector2<f64>, Matrix2<f64>) {
        let [k1, k2, p1, p2, k3] = self.params.distortion;
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        let dradial = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2); // ∂radial/∂(r²)
        let xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
        let yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
        let j = Matrix2::new(
            radial + 2.0 * x * x * dradial + 2.0 * p1 * y + 6.0 * p2 * x,
            2.0 * x * y * dradial + 2.0 * p1 * x + 2.0 * p2 * y,
            2.0 * x * y * dradial + 2.0 * p1 * x + 2.0 * p2 * y,
            radial + 2.0 * y * y * dradial + 6.0 * p1 * y + 2.0 * p2 * x,
        );
        (Vector2::new(xd, yd), j)
    }
}

impl CameraModel for BrownConrady {
    fn image_size(&self) -> ImageSize {
        self.params.size
    }

    fn project(&self, p: &Vector3<f64>) -> Option<Vector2<f64>> {
        self.project_with_jacobian(p).map(|(px, _)| px)
    }

    fn project_with_jacobian(&self, p: &Vector3<f64>) -> Option<(Vector2<f64>, Matrix2x3<f64>)> {
        if !is_positive(p.z) {
            return None;
        }
        let (x, y) = (p.x / p.z, p.y / p.z);
        if !at_most((x * x + y * y).sqrt(), self.max_radius) {
            return None;
        }
        let (d, jd) = self.distort(x, y);
        let f = Matrix2::new(self.params.fx, 0.0, 0.0, self.params.fy);
        let pixel = Vector2::new(self.params.fx * d.x + self.params.cx, self.params.fy * d.y + self.params.cy);
        Some((pixel, f * jd * perspective_jacobian(p)))
    }

    fn unproject(&self, pixel: &Vector2<f64>) -> Option<Vector3<f64>> {
        let target =
            Vector2::new((pixel.x - self.params.cx) / self.params.fx, (pixel.y - self.params.cy) / self.params.fy);
        if !target.iter().all(|v| v.is_finite()) {
            return None;
        }
        // Start from the inverse of the radial part alone, then let Newton absorb the tangential terms.
        let [k1, k2, _, _, k3] = self.params.distortion;
        let target_radius = target.norm();
        let mut x = if target_radius > 1e-12 {
            let r0 = super::polynomial::invert_radial(&[k1, k2, k3], target_radius, self.max_radius)
                .unwrap_or(self.max_radius);
            target * (r0 / target_radius)
        } else {
            target
        };
        for _ in 0..50 {
            let (d, j) = self.distort(x.x, x.y);
            let step = j.try_inverse()? * (target - d);
            x += step;
            if !x.iter().all(|v| v.is_finite()) || x.norm() > 2.0 * self.max_radius + 1.0 {
                return None;
            }
            if step.norm_squared() < 1e-30 {
                break;
            }
        }
        let (d, _) = self.distort(x.x, x.y);
        if (d - target).norm() > 1e-10 || !at_most(x.norm(), self.max_radius) {
            return None;
        }
        Some(Vector3::new(x.x, x.y, 1.0))
    }

    fn max_valid_angle(&self) -> f64 {
        self.max_radius.atan()
    }
}
