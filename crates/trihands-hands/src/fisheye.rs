//! Fisheye-aware crops: a local pinhole rectification around the hand.
//!
//! An affine crop of a fisheye image hands the estimator a bent, unevenly scaled hand near the rim. Instead,
//! a virtual pinhole camera looks along the ray of the box centre (the minimal rotation taking the camera's
//! optical axis `z` to that ray, so no roll is added), with its principal point at `(S/2, S/2)` (where the
//! affine crop puts the box centre) and a focal length `f = (S/2) / tan(ᾱ)`, `ᾱ` the mean angle between the
//! centre ray and the rays of the midpoints of the square's four sides: the square of [`CropConfig`] fills
//! the crop. The crop is sampled through the geometry crate's remap (OpenCV-exact bilinear, black where the
//! real camera has no valid pixel). Left hands are mirrored about `S/2` as in the affine crop.
//!
//! [`FisheyeCrop::crop_to_image`] maps estimator joints (crop pixels) back: unmirror, the virtual pinhole's
//! ray, rotated into the camera, projected with the real model.

use image::RgbImage;
use nalgebra::{Rotation3, Vector2, Vector3};
use serde::{Deserialize, Serialize};
use trihands_geometry::undistort::{Interpolation, RemapTable};
use trihands_geometry::{CameraModel, ImageSize, Pinhole};

use crate::bbox::{BoundingBox, Chirality};
use crate::crop::CropConfig;
use crate::error::{HandsError, Result};

/// The largest half-angle the virtual pinhole may span (radians); wider crops are refused.
pub const MAX_HALF_ANGLE: f64 = 1.4;

/// A crop through a virtual pinhole.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FisheyeCrop {
    /// The virtual `S × S` pinhole.
    pub virtual_camera: Pinhole,
    /// Rotation from the virtual camera's frame into the real camera's.
    pub camera_from_virtual: Rotation3<f64>,
    /// Mirrored (a left hand shown as a right one).
    pub flip: bool,
}

impl FisheyeCrop {
    /// The rectified crop of a detected hand in `camera`'s image.
    pub fn from_box(
        camera: &dyn CameraModel,
        bbox: &BoundingBox,
        hand: Chirality,
        config: &CropConfig,
    ) -> Result<Self> {
        let side = config.square_side(bbox)?;
        let c = bbox.center();
        let axis = camera
            .unproject(&c)
            .ok_or_else(|| HandsError::OutsideFieldOfView(format!("box centre ({}, {})", c.x, c.y)))?
            .normalize();
        let half = side / 2.0;
        let angles: Vec<f64> = [(half, 0.0), (-half, 0.0), (0.0, half), (0.0, -half)]
            .iter()
            .filter_map(|&(dx, dy)| camera.unproject(&(c + Vector2::new(dx, dy))))
            .map(|ray| ray.normalize().dot(&axis).clamp(-1.0, 1.0).acos())
            .collect();
        if angles.is_empty() {
            return Err(HandsError::OutsideFieldOfView(format!("every side of the {side} px square around {c:?}")));
        }
        let mean = angles.iter().sum::<f64>() / angles.len() as f64;
        if !(mean > 0.0 && mean < MAX_HALF_ANGLE) {
            return Err(HandsError::InvalidBox(format!("the crop would span a half-angle of {mean} rad")));
        }
        let s = f64::from(config.size);
        let f = s / 2.0 / mean.tan();
        let virtual_camera = Pinhole::new(f, f, s / 2.0, s / 2.0, ImageSize::new(config.size, config.size))?;
        let camera_from_virtual = Rotation3::rotation_between(&Vector3::z(), &axis)
            .ok_or_else(|| HandsError::OutsideFieldOfView("box centre ray points backwards".to_owned()))?;
        Ok(Self { virtual_camera, camera_from_virtual, flip: config.flips(hand) })
    }

    fn unflip(&self, p: &Vector2<f64>) -> Vector2<f64> {
        if self.flip { Vector2::new(f64::from(self.virtual_camera.size.width) - p.x, p.y) } else { *p }
    }

    /// Crop pixel → ray in the real camera's frame (not normalised).
    pub fn crop_to_ray(&self, p: &Vector2<f64>) -> Option<Vector3<f64>> {
        self.virtual_camera.unproject(&self.unflip(p)).map(|ray| self.camera_from_virtual * ray)
    }

    /// Crop pixel → real camera pixel; an error where the ray leaves the camera's valid field of view.
    pub fn crop_to_image(&self, camera: &dyn CameraModel, p: &Vector2<f64>) -> Result<Vector2<f64>> {
        self.crop_to_ray(p)
            .and_then(|ray| camera.project(&ray))
            .ok_or_else(|| HandsError::OutsideFieldOfView(format!("crop pixel ({}, {})", p.x, p.y)))
    }

    /// A point in the real camera's frame → crop pixel (`None` behind the virtual camera).
    pub fn point_to_crop(&self, point_in_camera: &Vector3<f64>) -> Option<Vector2<f64>> {
        let v = self.virtual_camera.project(&(self.camera_from_virtual.inverse() * point_in_camera))?;
        Some(self.unflip(&v))
    }

    /// The remap table of the crop: crop pixel → real camera pixel (NaN where invalid).
    pub fn remap_table(&self, camera: &dyn CameraModel) -> Result<RemapTable> {
        let size = self.virtual_camera.size;
        let n = size.width as usize * size.height as usize;
        let (mut map_x, mut map_y) = (Vec::with_capacity(n), Vec::with_capacity(n));
        for q in 0..size.height {
            for p in 0..size.width {
                let px = self.crop_to_ray(&Vector2::new(f64::from(p), f64::from(q))).and_then(|r| camera.project(&r));
                map_x.push(px.map_or(f32::NAN, |v| v.x as f32));
                map_y.push(px.map_or(f32::NAN, |v| v.y as f32));
            }
        }
        Ok(RemapTable::from_maps(size, map_x, map_y)?)
    }

    /// The `S × S` crop of `image` (taken by `camera`).
    pub fn sample(&self, camera: &dyn CameraModel, image: &RgbImage) -> Result<RgbImage> {
        if image.width() == 0 || image.height() == 0 {
            return Err(HandsError::InvalidImage("crop of an empty image".to_owned()));
        }
        Ok(self.remap_table(camera)?.apply(image, Interpolation::OpenCvLinear)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use trihands_geometry::KannalaBrandt;

    #[test]
    fn pinhole_at_the_centre_equals_the_affine_crop() {
        let size = ImageSize::new(640, 480);
        let pinhole = Pinhole::new(400.0, 400.0, 320.0, 240.0, size).unwrap();
        let bbox = BoundingBox::from_center_size(320.0, 240.0, 20.0, 30.0).unwrap();
        let cfg = CropConfig::default();
        let crop = FisheyeCrop::from_box(&pinhole, &bbox, Chirality::Right, &cfg).unwrap();
        let side = cfg.square_side(&bbox).unwrap();
        // Half-angle atan(30/400) on every side → f = 128·400/30.
        assert!((crop.virtual_camera.fx - 128.0 * 400.0 / (side / 2.0)).abs() < 1e-9);
    }

    #[test]
    fn rejects_backward_and_invalid_boxes() {
        let size = ImageSize::new(160, 120);
        let kb = KannalaBrandt::new(40.0, 40.0, 79.5, 59.5, [0.0; 4], size).unwrap();
        let huge = BoundingBox::from_center_size(79.5, 59.5, 400.0, 400.0).unwrap();
        assert!(FisheyeCrop::from_box(&kb, &huge, Chirality::Left, &CropConfig::default()).is_err());
    }
}
