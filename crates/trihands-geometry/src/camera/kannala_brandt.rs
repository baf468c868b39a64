//! OpenCV fisheye / Kannala–Brandt with four coefficients (`cv2.fisheye`, Ego-Exo4D `KANNALABRANDTK3`,
//! Aria `KannalaBrandtK3`): θ_d = θ(1 + k₁θ² + k₂θ⁴ + k₃θ⁶ + k₄θ⁸), pixel = f·(θ_d/r)·(x/z, y/z) + c.
//!
//! Unlike OpenCV, a point behind the camera is rejected (OpenCV mirrors it), and so is any direction past
//! the first fold of θ_d(θ), past θ_d = π/2 or past 90°; the inverse never applies OpenCV's clamp to π/2
//! (cameras.md §2.2): pixels with θ_d > π/2 are invalid.

use nalgebra::{Matrix2x3, Vector2, Vector3};

use super::polynomial::{first_fold, invert_radial, radial, radial_map_with_jacobian};
use super::{CameraModel, ImageSize, at_most, is_positive, perspective_jacobian};
use crate::error::{GeometryError, Result};

/// Largest angle any central model here accepts: just short of 90°, so that x/z stays finite.
pub(crate) const MAX_ANGLE_BELOW_90: f64 = std::f64::consts::FRAC_PI_2 - 1e-6;

/// Kannala–Brandt (OpenCV fisheye) camera. `fisheye::*` ignores skew, and so does this model.
#[derive(Clone, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(try_from = "KannalaBrandtParams", into = "KannalaBrandtParams"))]
pub struct KannalaBrandt {
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
    k: [f64; 4],
    size: ImageSize,
    max_theta: f64,
}

/// The serialised parameters of [`KannalaBrandt`].
#[derive(Clone, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct KannalaBrandtParams {
    /// Focal lengths (px).
    pub fx: f64,
    /// Focal length along v (px).
    pub fy: f64,
    /// Principal point u (px).
    pub cx: f64,
    /// Principal point v (px).
    pub cy: f64,
    /// k1..k4.
    pub k: [f64; 4],
    /// Image size.
    pub size: ImageSize,
}

impl TryFrom<KannalaBrandtParams> for KannalaBrandt {
    type Error = GeometryError;
    fn try_from(p: KannalaBrandtParams) -> Result<Self> {
        Self::new(p.fx, p.fy, p.cx, p.cy, p.k, p.size)
    }
}

impl From<KannalaBrandt> for KannalaBrandtParams {
    fn from(c: KannalaBrandt) -> Self {
        Self { fx: c.fx, fy: c.fy, cx: c.cx, cy: c.cy, k: c.k, size: c.size }
    }
}

impl KannalaBrandt {
    /// A camera from OpenCV's K entries and D = (k1, k2, k3, k4). The valid field of view is bounded by the
    /// first fold of θ_d(θ) and by 90°.
    pub fn new(fx: f64, fy: f64, cx: f64, cy: f64, k: [f64; 4], size: ImageSize) -> Result<Self> {
        let all = [fx, fy, cx, cy, k[0], k[1], k[2], k[3]];
        if all.iter().any(|v| !v.is_finite()) || fx <= 0.0 || fy <= 0.0 {
            return Err(GeometryError::InvalidCamera(format!(
                "Kannala–Brandt needs finite values and f > 0, got {all:?}"
            )));
        }
        // Valid up to the first fold and up to θ_d = π/2: OpenCV clamps θ_d there and its inverse stops being
        // one (cameras.md §2.2), so neither side of that boundary is trusted.
        let fold = first_fold(&k, MAX_ANGLE_BELOW_90);
        let half_pi = std::f64::consts::FRAC_PI_2;
        let max_theta =
            if radial(&k, fold) > half_pi { invert_radial(&k, half_pi, fold).unwrap_or(fold) } else { fold };
        Ok(Self { fx, fy, cx, cy, k, size, max_theta })
    }

    /// Focal lengths `(fx, fy)`.
    pub fn focal(&self) -> (f64, f64) {
        (self.fx, self.fy)
    }

    /// Principal point `(cx, cy)`.
    pub fn principal_point(&self) -> (f64, f64) {
        (self.cx, self.cy)
    }

    /// Distortion coefficients k1..k4.
    pub fn distortion(&self) -> [f64; 4] {
        self.k
    }

    /// The same lens at another resolution: f ← s·f, c ← s·(c + 0.5) − 0.5 (pixel centres), size scaled.
    pub fn scaled(&self, scale: f64) -> Result<Self> {
        let size = ImageSize::new(
            (f64::from(self.size.width) * scale).round() as u32,
            (f64::from(self.size.height) * scale).round() as u32,
        );
        Self::new(
            self.fx * scale,
            self.fy * scale,
            scale * (self.cx + 0.5) - 0.5,
            scale * (self.cy + 0.5) - 0.5,
            self.k,
            size,
        )
    }
}

impl CameraModel for KannalaBrandt {
    fn image_size(&self) -> ImageSize {
        self.size
    }

    fn project(&self, p: &Vector3<f64>) -> Option<Vector2<f64>> {
        if !is_positive(p.z) {
            return None;
        }
        let (a, b) = (p.x / p.z, p.y / p.z);
        let r = (a * a + b * b).sqrt();
        let theta = r.atan();
        if !at_most(theta, self.max_theta) {
            return None;
        }
        let sigma = if r > 1e-8 { radial(&self.k, theta) / r } else { 1.0 };
        Some(Vector2::new(self.fx * sigma * a + self.cx, self.fy * sigma * b + self.cy))
    }

    fn project_with_jacobian(&self, p: &Vector3<f64>) -> Option<(Vector2<f64>, Matrix2x3<f64>)> {
        let pixel = self.project(p)?;
        let (_, j) = radial_map_with_jacobian(&self.k, p.x / p.z, p.y / p.z);
        let jab = perspective_jacobian(p);
        let mut out = Matrix2x3::zeros();
        for col in 0..3 {
            let (da, db) = (jab[(0, col)], jab[(1, col)]);
            out[(0, col)] = self.fx * (j[0][0] * da + j[0][1] * db);
            out[(1, col)] = self.fy * (j[1][0] * da + j[1][1] * db);
        }
        Some((pixel, out))
    }

    fn unproject(&self, pixel: &Vector2<f64>) -> Option<Vector3<f64>> {
        let px = (pixel.x - self.cx) / self.fx;
        let py = (pixel.y - self.cy) / self.fy;
        let theta_d = (px * px + py * py).sqrt();
        if !theta_d.is_finite() {
            return None;
        }
        if theta_d < 1e-12 {
            return Some(Vector3::new(px, py, 1.0));
        }
        let theta = invert_radial(&self.k, theta_d, self.max_theta)?;
        let scale = theta.tan() / theta_d;
        Some(Vector3::new(px * scale, py * scale, 1.0))
    }

    fn max_valid_angle(&self) -> f64 {
        self.max_theta
    }
}
