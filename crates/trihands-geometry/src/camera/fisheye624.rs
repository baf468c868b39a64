//! Project Aria's FisheyeRadTanThinPrism ("Fisheye624"), the model of the Ego-Exo4D ego camera:
//! 15 parameters `[f, cx, cy, k0..k5, p0, p1, s0..s3]`, one focal length, six radial, two tangential and
//! four thin-prism coefficients (projectaria_tools `FisheyeRadTanThinPrism.h`, cameras.md §3).
//!
//! Validity follows Aria's `CameraCalibration::project` checks — the angle from the optical axis at most
//! `max_solid_angle`, the pixel within `valid_radius` of the principal point when one is set — plus the
//! first fold of the radial polynomial. Image bounds are not checked here (see `project_in_image`).

use nalgebra::{Matrix2, Matrix2x3, Vector2, Vector3};

use super::kannala_brandt::MAX_ANGLE_BELOW_90;
use super::polynomial::{first_fold, invert_radial, radial, radial_map_with_jacobian};
use super::{CameraModel, ImageSize, at_most, is_positive, perspective_jacobian};
use crate::error::{GeometryError, Result};

/// Aria's name of this model in calibration JSON.
pub const FISHEYE624_JSON_NAME: &str = "FisheyeRadTanThinPrism";

/// Fisheye624 camera.
#[derive(Clone, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(try_from = "Fisheye624Params", into = "Fisheye624Params"))]
pub struct Fisheye624 {
    params: Fisheye624Params,
    max_theta: f64,
}

/// The serialised parameters of [`Fisheye624`].
#[derive(Clone, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Fisheye624Params {
    /// `[f, cx, cy, k0..k5, p0, p1, s0..s3]`, Aria's order.
    pub params: [f64; 15],
    /// Image size.
    pub size: ImageSize,
    /// Largest accepted angle from the optical axis (radians), Aria's `max_solid_angle`.
    pub max_solid_angle: f64,
    /// Radius (px) around the principal point outside which pixels are invalid, Aria's `valid_radius`.
    pub valid_radius: Option<f64>,
}

impl TryFrom<Fisheye624Params> for Fisheye624 {
    type Error = GeometryError;
    fn try_from(p: Fisheye624Params) -> Result<Self> {
        Self::new(p.params, p.size, p.max_solid_angle, p.valid_radius)
    }
}

impl From<Fisheye624> for Fisheye624Params {
    fn from(c: Fisheye624) -> Self {
        c.params
    }
}

impl Fisheye624 {
    /// A camera from Aria's 15 parameters, image size and validity configuration (cameras.md §3.4 lists
    /// the defaults: camera-rgb 1.0 rad / 1415 px at 2880², slam 1.4 rad / 330 px).
    pub fn new(params: [f64; 15], size: ImageSize, max_solid_angle: f64, valid_radius: Option<f64>) -> Result<Self> {
        if params.iter().any(|v| !v.is_finite()) || params[0] <= 0.0 {
            return Err(GeometryError::InvalidCamera(format!(
                "Fisheye624 needs finite parameters and f > 0, got {params:?}"
            )));
        }
        if !is_positive(max_solid_angle) || valid_radius.is_some_and(|r| !is_positive(r)) {
            return Err(GeometryError::InvalidCamera(format!(
                "Fisheye624 needs max_solid_angle > 0 and valid_radius > 0, got {max_solid_angle} {valid_radius:?}"
            )));
        }
        let k: [f64; 6] = [params[3], params[4], params[5], params[6], params[7], params[8]];
        let max_theta = first_fold(&k, max_solid_angle.min(MAX_ANGLE_BELOW_90));
        Ok(Self { params: Fisheye624Params { params, size, max_solid_angle, valid_radius }, max_theta })
    }

    /// The 15 parameters in Aria's order.
    pub fn params(&self) -> &[f64; 15] {
        &self.params.params
    }

    /// Aria's `max_solid_angle` (radians).
    pub fn max_solid_angle(&self) -> f64 {
        self.params.max_solid_angle
    }

    /// Aria's `valid_radius` (px), if set.
    pub fn valid_radius(&self) -> Option<f64> {
        self.params.valid_radius
    }

    /// Focal length f (px).
    pub fn focal(&self) -> f64 {
        self.params.params[0]
    }

    /// Principal point `(cx, cy)`.
    pub fn principal_point(&self) -> (f64, f64) {
        (self.params.params[1], self.params.params[2])
    }

    fn radial_coefficients(&self) -> [f64; 6] {
        let p = &self.params.params;
        [p[3], p[4], p[5], p[6], p[7], p[8]]
    }

    /// Tangential + thin-prism distortion of the radially distorted point, with its 2×2 Jacobian.
    fn distort(&self, xr: f64, yr: f64) -> (Vector2<f64>, Matrix2<f64>) {
        let p = &self.params.params;
        let (p0, p1) = (p[9], p[10]);
        let (s0, s1, s2, s3) = (p[11], p[12], p[13], p[14]);
        let rho2 = xr * xr + yr * yr;
        let dot = 2.0 * (p0 * xr + p1 * yr);
        let u = xr + dot * xr + rho2 * p0 + s0 * rho2 + s1 * rho2 * rho2;
        let v = yr + dot * yr + rho2 * p1 + s2 * rho2 + s3 * rho2 * rho2;
        let su = s0 + 2.0 * s1 * rho2;
        let sv = s2 + 2.0 * s3 * rho2;
        let cross = 2.0 * (xr * p1 + yr * p0);
        let j = Matrix2::new(
            1.0 + 6.0 * xr * p0 + 2.0 * yr * p1 + 2.0 * xr * su,
            cross + 2.0 * yr * su,
            cross + 2.0 * xr * sv,
            1.0 + 6.0 * yr * p1 + 2.0 * xr * p0 + 2.0 * yr * sv,
        );
        (Vector2::new(u, v), j)
    }

    fn within_valid_radius(&self, pixel: &Vector2<f64>) -> bool {
        let (cx, cy) = self.principal_point();
        let (dx, dy) = (pixel.x - cx, pixel.y - cy);
        self.params.valid_radius.is_none_or(|r| dx * dx + dy * dy <= r * r)
    }

    fn project_unchecked_radius(&self, p: &Vector3<f64>) -> Option<(Vector2<f64>, Matrix2x3<f64>)> {
        // max_theta < 90°, so only z > 0 can be valid, and there the angle is atan(|(x, y)|/z).
        if !is_positive(p.z) || !at_most((p.x * p.x + p.y * p.y).sqrt().atan2(p.z), self.max_theta) {
            return None;
        }
        let k = self.radial_coefficients();
        let ((xr, yr), jr) = radial_map_with_jacobian(&k, p.x / p.z, p.y / p.z);
        let (d, jd) = self.distort(xr, yr);
        let f = self.focal();
        let (cx, cy) = self.principal_point();
        let pixel = Vector2::new(f * d.x + cx, f * d.y + cy);
        let jr = Matrix2::new(jr[0][0], jr[0][1], jr[1][0], jr[1][1]);
        let j = (jd * jr) * perspective_jacobian(p) * f;
        Some((pixel, j))
    }
}

impl CameraModel for Fisheye624 {
    fn image_size(&self) -> ImageSize {
        self.params.size
    }

    fn project(&self, p: &Vector3<f64>) -> Option<Vector2<f64>> {
        // The same arithmetic as `project_with_jacobian`, without the Jacobian (undistortion maps project
        // millions of points).
        // max_theta < 90°, so only z > 0 can be valid, and there the angle is atan(|(x, y)|/z).
        if !is_positive(p.z) {
            return None;
        }
        let (a, b) = (p.x / p.z, p.y / p.z);
        let r = (a * a + b * b).sqrt();
        let theta = r.atan();
        if !at_most(theta, self.max_theta) {
            return None;
        }
        let sigma = if r * r < 1e-16 { 1.0 } else { radial(&self.radial_coefficients(), theta) / r };
        let (xr, yr) = (sigma * a, sigma * b);
        let pp = &self.params.params;
        let (p0, p1, s0, s1, s2, s3) = (pp[9], pp[10], pp[11], pp[12], pp[13], pp[14]);
        let rho2 = xr * xr + yr * yr;
        let dot = 2.0 * (p0 * xr + p1 * yr);
        let u = xr + dot * xr + rho2 * p0 + s0 * rho2 + s1 * rho2 * rho2;
        let v = yr + dot * yr + rho2 * p1 + s2 * rho2 + s3 * rho2 * rho2;
        let pixel = Vector2::new(pp[0] * u + pp[1], pp[0] * v + pp[2]);
        self.within_valid_radius(&pixel).then_some(pixel)
    }

    fn project_with_jacobian(&self, p: &Vector3<f64>) -> Option<(Vector2<f64>, Matrix2x3<f64>)> {
        self.project_unchecked_radius(p).filter(|(px, _)| self.within_valid_radius(px))
    }

    fn unproject(&self, pixel: &Vector2<f64>) -> Option<Vector3<f64>> {
        if !pixel.iter().all(|v| v.is_finite()) || !self.within_valid_radius(pixel) {
            return None;
        }
        let f = self.focal();
        let (cx, cy) = self.principal_point();
        let target = Vector2::new((pixel.x - cx) / f, (pixel.y - cy) / f);
        // 2-D Newton for the radially distorted point, started at the distorted one (as Aria does).
        let mut xr = target;
        let mut converged = false;
        for _ in 0..50 {
            let (d, j) = self.distort(xr.x, xr.y);
            let step = j.try_inverse()? * (target - d);
            xr += step;
            if !xr.iter().all(|v| v.is_finite()) {
                return None;
            }
            if step.norm_squared() < 1e-30 {
                converged = true;
                break;
            }
        }
        if !converged {
            let (d, _) = self.distort(xr.x, xr.y);
            if (d - target).norm() > 1e-10 {
                return None;
            }
        }
        let radius = xr.norm();
        if radius < 1e-300 {
            return Some(Vector3::new(0.0, 0.0, 1.0));
        }
        let theta = invert_radial(&self.radial_coefficients(), radius, self.max_theta)?;
        let scale = theta.tan() / radius;
        Some(Vector3::new(xr.x * scale, xr.y * scale, 1.0))
    }

    fn max_valid_angle(&self) -> f64 {
        self.max_theta
    }
}
