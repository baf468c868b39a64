//! The estimator crop in the HaMeR / WiLoR convention, and uncrop.
//!
//! From a detection box (centre `c`, size `w × h`): scale by `rescale_factor` (2.0 in the HaMeR and WiLoR
//! demos), widen to the aspect ratio `BBOX_SHAPE = 192:256` (`expand_to_aspect_ratio`), take the longer side
//! `s` as the side of a square around `c`, and warp it to `S × S` (256) with
//! `p = S/2 + σ·(x − cₓ)·S/s`, `q = S/2 + (y − c_y)·S/s` (HaMeR's `gen_trans_from_patch_cv`: the box centre
//! lands on `S/2`). Left hands are mirrored (`σ = −1`) so that the estimator sees a right hand; this equals
//! HaMeR's flip of the whole image followed by the crop at `W − 1 − cₓ`.
//!
//! Crop pixels use the same pixel-centre convention as the image (OpenCV's `warpAffine`). Estimators report
//! 2-D joints either in crop pixels or in the normalised crop coordinates `n = p/S − 0.5 ∈ [−0.5, 0.5]`
//! (HaMeR's and WiLoR's `pred_keypoints_2d`); both map back with [`HandCrop::crop_to_image`] /
//! [`HandCrop::normalized_to_image`], `x = cₓ + σ·nₓ·s`, `y = c_y + n_y·s`.

use image::RgbImage;
use nalgebra::{Matrix2x3, Vector2};
use serde::{Deserialize, Serialize};
use trihands_geometry::ImageSize;
use trihands_geometry::undistort::{Interpolation, RemapTable};

use crate::bbox::{BoundingBox, Chirality};
use crate::error::{HandsError, Result};

/// The estimator's crop settings.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CropConfig {
    /// Side `S` of the estimator's square input.
    pub size: u32,
    /// Box enlargement before the square is taken.
    pub rescale_factor: f64,
    /// `[w, h]` aspect ratio the scaled box is widened to (HaMeR's `BBOX_SHAPE`); `None`: the scaled box.
    pub aspect: Option<[f64; 2]>,
    /// Mirror left hands.
    pub flip_left: bool,
}

impl Default for CropConfig {
    /// 256², rescale 2.0, `BBOX_SHAPE` 192:256, left hands mirrored (HaMeR / WiLoR).
    fn default() -> Self {
        Self { size: 256, rescale_factor: 2.0, aspect: Some([192.0, 256.0]), flip_left: true }
    }
}

impl CropConfig {
    fn check(&self) -> Result<()> {
        let aspect_ok = self.aspect.is_none_or(|[w, h]| w > 0.0 && h > 0.0 && w.is_finite() && h.is_finite());
        if self.size == 0 || !(self.rescale_factor > 0.0 && self.rescale_factor.is_finite()) || !aspect_ok {
            return Err(HandsError::InvalidConfig(format!("crop config {self:?}")));
        }
        Ok(())
    }

    /// The square's side `s` for a box: `max` of the scaled box widened to [`aspect`](Self::aspect).
    pub fn square_side(&self, bbox: &BoundingBox) -> Result<f64> {
        self.check()?;
        let (w, h) = (bbox.width() * self.rescale_factor, bbox.height() * self.rescale_factor);
        let (w, h) = match self.aspect {
            Some([wt, ht]) if h / w < ht / wt => (w, (w * ht / wt).max(h)),
            Some([wt, ht]) => ((h * wt / ht).max(w), h),
            None => (w, h),
        };
        Ok(w.max(h))
    }

    /// Whether a hand is mirrored.
    pub fn flips(&self, hand: Chirality) -> bool {
        self.flip_left && hand == Chirality::Left
    }
}

/// An affine crop: the square's centre and side in image pixels, the output side and the mirroring.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct HandCrop {
    /// The square's centre in image pixels.
    pub center: Vector2<f64>,
    /// The square's side `s` in image pixels.
    pub side: f64,
    /// The crop's side `S` in pixels.
    pub size: u32,
    /// Mirrored (a left hand shown as a right one).
    pub flip: bool,
}

impl HandCrop {
    /// The crop of a detected hand.
    pub fn from_box(bbox: &BoundingBox, hand: Chirality, config: &CropConfig) -> Result<Self> {
        let side = config.square_side(bbox)?;
        Ok(Self { center: bbox.center(), side, size: config.size, flip: config.flips(hand) })
    }

    fn sign(&self) -> f64 {
        if self.flip { -1.0 } else { 1.0 }
    }

    fn k(&self) -> f64 {
        f64::from(self.size) / self.side
    }

    /// Image pixel → crop pixel, the matrix `cv2.warpAffine` takes.
    pub fn affine(&self) -> Matrix2x3<f64> {
        let (k, s, half) = (self.k(), self.sign(), f64::from(self.size) / 2.0);
        Matrix2x3::new(s * k, 0.0, half - s * k * self.center.x, 0.0, k, half - k * self.center.y)
    }

    /// Image pixel → crop pixel.
    pub fn image_to_crop(&self, x: &Vector2<f64>) -> Vector2<f64> {
        self.affine() * x.push(1.0)
    }

    /// Crop pixel → image pixel.
    pub fn crop_to_image(&self, p: &Vector2<f64>) -> Vector2<f64> {
        self.normalized_to_image(&(p / f64::from(self.size) - Vector2::repeat(0.5)))
    }

    /// Normalised crop coordinates (`p/S − 0.5`) → image pixel.
    pub fn normalized_to_image(&self, n: &Vector2<f64>) -> Vector2<f64> {
        self.center + Vector2::new(self.sign() * n.x, n.y) * self.side
    }

    /// The `S × S` crop of `image` (OpenCV-exact bilinear, black outside the image, as HaMeR's
    /// `warpAffine(…, INTER_LINEAR, BORDER_CONSTANT)`).
    pub fn sample(&self, image: &RgbImage) -> Result<RgbImage> {
        if image.width() == 0 || image.height() == 0 {
            return Err(HandsError::InvalidImage("crop of an empty image".to_owned()));
        }
        let n = self.size as usize;
        let mut map_x = Vec::with_capacity(n * n);
        let mut map_y = Vec::with_capacity(n * n);
        for q in 0..self.size {
            for p in 0..self.size {
                let x = self.crop_to_image(&Vector2::new(f64::from(p), f64::from(q)));
                map_x.push(x.x as f32);
                map_y.push(x.y as f32);
            }
        }
        let table = RemapTable::from_maps(ImageSize::new(self.size, self.size), map_x, map_y)?;
        Ok(table.apply(image, Interpolation::OpenCvLinear)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn side_follows_hamer() {
        let cfg = CropConfig::default();
        // Tall box: 2·(10×40) → 20×80, already taller than 3:4 → side 80.
        assert_eq!(cfg.square_side(&BoundingBox::new(0.0, 0.0, 10.0, 40.0).unwrap()).unwrap(), 80.0);
        // Wide box: 2·(30×30) → 60×60 → widened to 60×80 → side 80.
        assert_eq!(cfg.square_side(&BoundingBox::new(0.0, 0.0, 30.0, 30.0).unwrap()).unwrap(), 80.0);
        let bad = CropConfig { rescale_factor: f64::NAN, ..cfg };
        assert!(bad.square_side(&BoundingBox::new(0.0, 0.0, 1.0, 1.0).unwrap()).is_err());
    }

    #[test]
    fn uncrop_inverts_crop_with_and_without_flip() {
        let bbox = BoundingBox::new(10.0, 20.0, 40.0, 35.0).unwrap();
        for hand in [Chirality::Left, Chirality::Right] {
            let crop = HandCrop::from_box(&bbox, hand, &CropConfig::default()).unwrap();
            let x = Vector2::new(13.25, 41.5);
            let back = crop.crop_to_image(&crop.image_to_crop(&x));
            assert!((back - x).norm() < 1e-12);
            assert_eq!(crop.image_to_crop(&bbox.center()), Vector2::new(128.0, 128.0));
        }
    }
}
