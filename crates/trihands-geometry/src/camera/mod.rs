//! Camera models: a common [`CameraModel`] trait, one file per model, and [`AnyCamera`] to pick a model
//! at run time (and to (de)serialise calibrations).
//!
//! All models map a 3-D point in the camera frame (x right, y down, z forward) to a pixel whose integer
//! coordinates are pixel centres. `project` returns `None` — never NaN — when the point is behind the
//! camera or outside the model's valid field of view (including the region past a fold of a
//! distortion polynomial); `unproject` returns the ray `(x/z, y/z, 1)` or `None` for an invalid pixel.
//! Neither checks the image bounds: use [`CameraModel::project_in_image`] for that.

mod aria;
mod brown_conrady;
mod fisheye624;
mod kannala_brandt;
mod pinhole;
mod polynomial;

pub use aria::{ARIA_RGB_1408_RESCALE, rescale_fisheye624, rotate_fisheye624_cw90, rotate_pinhole_cw90};
pub use brown_conrady::BrownConrady;
pub use fisheye624::{FISHEYE624_JSON_NAME, Fisheye624};
pub use kannala_brandt::KannalaBrandt;
pub use pinhole::Pinhole;

use nalgebra::{Matrix2x3, Vector2, Vector3};

/// Image size in pixels.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct ImageSize {
    /// Width (number of columns).
    pub width: u32,
    /// Height (number of rows).
    pub height: u32,
}

impl ImageSize {
    /// A size of `width × height`.
    pub const fn new(width: u32, height: u32) -> Self {
        Self { width, height }
    }

    /// `max(W, H)`, the scale of the paper's reprojection threshold 0.01·max(H, W).
    pub fn max_side(&self) -> u32 {
        self.width.max(self.height)
    }

    /// Whether a pixel lies in `[-0.5, W-0.5] × [-0.5, H-0.5]`.
    pub fn contains(&self, pixel: &Vector2<f64>) -> bool {
        pixel.x >= -0.5
            && pixel.y >= -0.5
            && pixel.x <= f64::from(self.width) - 0.5
            && pixel.y <= f64::from(self.height) - 0.5
    }
}

/// A central camera model.
pub trait CameraModel: Send + Sync {
    /// The calibrated image size.
    fn image_size(&self) -> ImageSize;

    /// 3-D point in the camera frame → pixel; `None` behind the camera or outside the valid field of view.
    fn project(&self, point_in_camera: &Vector3<f64>) -> Option<Vector2<f64>>;

    /// [`project`](Self::project) together with the analytic Jacobian ∂pixel/∂point (2×3).
    fn project_with_jacobian(&self, point_in_camera: &Vector3<f64>) -> Option<(Vector2<f64>, Matrix2x3<f64>)>;

    /// Pixel → ray `(x/z, y/z, 1)` in the camera frame; `None` for pixels outside the valid region or
    /// where the inverse does not converge.
    fn unproject(&self, pixel: &Vector2<f64>) -> Option<Vector3<f64>>;

    /// The largest angle from the optical axis (radians) that the model treats as valid.
    fn max_valid_angle(&self) -> f64;

    /// Pixel → undistorted normalised coordinates `(x/z, y/z)`, the input of a DLT on `[R|t]`.
    fn normalized(&self, pixel: &Vector2<f64>) -> Option<Vector2<f64>> {
        self.unproject(pixel).map(|ray| Vector2::new(ray.x, ray.y))
    }

    /// [`project`](Self::project) that also requires the pixel to lie inside the image.
    fn project_in_image(&self, point_in_camera: &Vector3<f64>) -> Option<Vector2<f64>> {
        self.project(point_in_camera).filter(|px| self.image_size().contains(px))
    }
}

/// A camera of any supported model, chosen at run time. Serialises as `{"model": "kannala_brandt", ...}`.
#[derive(Clone, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(tag = "model", rename_all = "snake_case"))]
pub enum AnyCamera {
    /// Ideal pinhole.
    Pinhole(Pinhole),
    /// OpenCV radial-tangential (k1, k2, p1, p2, k3).
    BrownConrady(BrownConrady),
    /// OpenCV fisheye / Kannala–Brandt with 4 coefficients.
    KannalaBrandt(KannalaBrandt),
    /// Project Aria FisheyeRadTanThinPrism (Fisheye624).
    Fisheye624(Fisheye624),
}

impl AnyCamera {
    /// A short name of the model (`pinhole`, `brown_conrady`, `kannala_brandt`, `fisheye624`).
    pub fn model_name(&self) -> &'static str {
        match self {
            Self::Pinhole(_) => "pinhole",
            Self::BrownConrady(_) => "brown_conrady",
            Self::KannalaBrandt(_) => "kannala_brandt",
            Self::Fisheye624(_) => "fisheye624",
        }
    }

    fn inner(&self) -> &dyn CameraModel {
        match self {
            Self::Pinhole(c) => c,
            Self::BrownConrady(c) => c,
            Self::KannalaBrandt(c) => c,
            Self::Fisheye624(c) => c,
        }
    }
}

impl CameraModel for AnyCamera {
    fn image_size(&self) -> ImageSize {
        self.inner().image_size()
    }
    fn project(&self, p: &Vector3<f64>) -> Option<Vector2<f64>> {
        self.inner().project(p)
    }
    fn project_with_jacobian(&self, p: &Vector3<f64>) -> Option<(Vector2<f64>, Matrix2x3<f64>)> {
        self.inner().project_with_jacobian(p)
    }
    fn unproject(&self, px: &Vector2<f64>) -> Option<Vector3<f64>> {
        self.inner().unproject(px)
    }
    fn max_valid_angle(&self) -> f64 {
        self.inner().max_valid_angle()
    }
}

impl From<Pinhole> for AnyCamera {
    fn from(c: Pinhole) -> Self {
        Self::Pinhole(c)
    }
}
impl From<BrownConrady> for AnyCamera {
    fn from(c: BrownConrady) -> Self {
        Self::BrownConrady(c)
    }
}
impl From<KannalaBrandt> for AnyCamera {
    fn from(c: KannalaBrandt) -> Self {
        Self::KannalaBrandt(c)
    }
}
impl From<Fisheye624> for AnyCamera {
    fn from(c: Fisheye624) -> Self {
        Self::Fisheye624(c)
    }
}

/// `x > 0`, false for NaN (validity checks must reject NaN).
pub(crate) fn is_positive(x: f64) -> bool {
    x > 0.0
}

/// `x <= limit`, false for NaN.
pub(crate) fn at_most(x: f64, limit: f64) -> bool {
    x <= limit
}

/// ∂(x/z, y/z)/∂(x, y, z).
pub(crate) fn perspective_jacobian(p: &Vector3<f64>) -> Matrix2x3<f64> {
    let iz = 1.0 / p.z;
    Matrix2x3::new(iz, 0.0, -p.x * iz * iz, 0.0, iz, -p.y * iz * iz)
}

#[cfg(test)]
pub(crate) mod test_suite;
