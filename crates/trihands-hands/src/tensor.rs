//! A plain `f32` tensor (what crosses the runtime boundary) and image normalisation.

use image::RgbImage;
use serde::{Deserialize, Serialize};

use crate::error::{HandsError, Result};

/// A dense row-major `f32` tensor.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Tensor {
    shape: Vec<usize>,
    data: Vec<f32>,
}

impl Tensor {
    /// A tensor whose `data` holds exactly `shape.iter().product()` values.
    pub fn new(shape: Vec<usize>, data: Vec<f32>) -> Result<Self> {
        let n: usize = shape.iter().product();
        if n != data.len() {
            return Err(HandsError::InvalidTensor(format!("shape {shape:?} with {} values", data.len())));
        }
        Ok(Self { shape, data })
    }

    /// The shape.
    pub fn shape(&self) -> &[usize] {
        &self.shape
    }

    /// The values, row-major.
    pub fn data(&self) -> &[f32] {
        &self.data
    }
}

/// Per-channel `(x/255 − mean)/std` after the scaling to `[0, 1]`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Normalization {
    /// RGB means.
    pub mean: [f32; 3],
    /// RGB standard deviations.
    pub std: [f32; 3],
}

impl Normalization {
    /// ImageNet statistics, as HaMeR's and WiLoR's estimators use (`255·mean`, `255·std` on 0–255 pixels).
    pub const IMAGENET: Self = Self { mean: [0.485, 0.456, 0.406], std: [0.229, 0.224, 0.225] };
}

/// An RGB image (HWC `u8`) → `[1, 3, H, W]` `f32` (CHW), `/255`, then `normalization` if given. YOLO
/// detectors take it without normalisation, the estimators with [`Normalization::IMAGENET`].
pub fn image_to_chw(image: &RgbImage, normalization: Option<&Normalization>) -> Tensor {
    let (w, h) = (image.width() as usize, image.height() as usize);
    let plane = w * h;
    let mut data = vec![0.0f32; 3 * plane];
    let (mean, std) = normalization.map_or(([0.0; 3], [1.0; 3]), |n| (n.mean, n.std));
    for (i, px) in image.pixels().enumerate() {
        for c in 0..3 {
            data[c * plane + i] = (f32::from(px.0[c]) / 255.0 - mean[c]) / std[c];
        }
    }
    Tensor { shape: vec![1, 3, h, w], data }
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::Rgb;

    #[test]
    fn chw_layout_and_imagenet() {
        let mut img = RgbImage::new(2, 1);
        img.put_pixel(1, 0, Rgb([255, 0, 51]));
        let t = image_to_chw(&img, None);
        assert_eq!(t.shape(), &[1, 3, 1, 2]);
        assert_eq!(t.data(), &[0.0, 1.0, 0.0, 0.0, 0.0, 0.2]);
        let n = image_to_chw(&img, Some(&Normalization::IMAGENET));
        assert!((n.data()[1] - (1.0 - 0.485) / 0.229).abs() < 1e-6);
        assert!(Tensor::new(vec![2, 2], vec![0.0; 3]).is_err());
    }
}
