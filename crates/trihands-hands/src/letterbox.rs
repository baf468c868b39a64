//! The YOLO / ultralytics letterbox: resize keeping the aspect ratio to fit `S × S`, pad with grey 114,
//! centred (`LetterBox(new_shape=S, auto=False, scaleup=True, center=True)`).
//!
//! The resize is [`resize_linear`], OpenCV's `INTER_LINEAR` fixed-point scheme (half-pixel centres, edge
//! pixels repeated, 11-bit weights); the golden test `letterbox_matches_ultralytics` measures it against
//! OpenCV 4.10. The scale and padding are ultralytics' exactly, including Python's
//! round-half-to-even.

use image::{Rgb, RgbImage};
use nalgebra::Vector2;
use serde::{Deserialize, Serialize};
use trihands_geometry::ImageSize;

use crate::error::{HandsError, Result};

/// Ultralytics' padding value.
pub const LETTERBOX_FILL: u8 = 114;

/// Where a source image lands in the `S × S` letterboxed input.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Letterbox {
    /// The source image size.
    pub source: ImageSize,
    /// The square input side `S`.
    pub size: u32,
    /// `r = min(S/H, S/W)`; boxes map back by dividing by `r` (ultralytics' `scale_boxes`).
    pub scale: f64,
    /// The resized image size, `(round(W·r), round(H·r))` (half to even).
    pub resized: ImageSize,
    /// Columns of padding on the left.
    pub pad_left: u32,
    /// Rows of padding on top.
    pub pad_top: u32,
}

impl Letterbox {
    /// The letterbox of a `source` image into `size × size`.
    pub fn new(source: ImageSize, size: u32) -> Result<Self> {
        if source.width == 0 || source.height == 0 || size == 0 {
            return Err(HandsError::InvalidImage(format!(
                "letterbox of a {}×{} image into {size}²",
                source.width, source.height
            )));
        }
        let (w, h, s) = (f64::from(source.width), f64::from(source.height), f64::from(size));
        let scale = (s / h).min(s / w);
        let new_w = ((w * scale).round_ties_even() as u32).clamp(1, size);
        let new_h = ((h * scale).round_ties_even() as u32).clamp(1, size);
        let dw = f64::from(size - new_w) / 2.0;
        let dh = f64::from(size - new_h) / 2.0;
        // ultralytics: top = int(round(dh - 0.1)), bottom = int(round(dh + 0.1)).
        let pad_left = (dw - 0.1).round_ties_even().max(0.0) as u32;
        let pad_top = (dh - 0.1).round_ties_even().max(0.0) as u32;
        Ok(Self { source, size, scale, resized: ImageSize::new(new_w, new_h), pad_left, pad_top })
    }

    /// The letterboxed `S × S` image.
    pub fn apply(&self, image: &RgbImage) -> Result<RgbImage> {
        if (image.width(), image.height()) != (self.source.width, self.source.height) {
            return Err(HandsError::InvalidImage(format!(
                "a {}×{} image for a letterbox of {}×{}",
                image.width(),
                image.height(),
                self.source.width,
                self.source.height
            )));
        }
        let resized = resize_linear(image, self.resized)?;
        let mut out = RgbImage::from_pixel(self.size, self.size, Rgb([LETTERBOX_FILL; 3]));
        image::imageops::replace(&mut out, &resized, i64::from(self.pad_left), i64::from(self.pad_top));
        Ok(out)
    }

    /// A point of the letterboxed input in the detector's continuous coordinates (the input spans `[0, S]`,
    /// as YOLO boxes are) → a source pixel in the geometry crate's convention (`(x − pad)/r − 0.5`).
    pub fn to_source(&self, x: f64, y: f64) -> Vector2<f64> {
        Vector2::new(
            (x - f64::from(self.pad_left)) / self.scale - 0.5,
            (y - f64::from(self.pad_top)) / self.scale - 0.5,
        )
    }
}

/// One axis of `cv2.resize(INTER_LINEAR)`: per destination index, the left source tap and the 11-bit
/// weights `[2048·(1−a), 2048·a]` of `fx = (j + 0.5)·W/W' − 0.5` (computed in `f32` as OpenCV does; taps
/// outside the image are clamped to the edge pixel with weight 2048).
fn resize_axis(dst: u32, src: u32) -> Vec<(usize, [i32; 2])> {
    let scale = f64::from(src) / f64::from(dst);
    (0..dst)
        .map(|j| {
            let fx = ((f64::from(j) + 0.5) * scale - 0.5) as f32;
            let sx = fx.floor();
            let (sx, a) = if sx < 0.0 {
                (0, 0.0)
            } else if sx as u32 >= src - 1 {
                (src as usize - 1, 0.0)
            } else {
                (sx as usize, fx - sx)
            };
            let w1 = (a * 2048.0).round() as i32;
            (sx, [((1.0 - a) * 2048.0).round() as i32, w1])
        })
        .collect()
}

/// `cv2.resize(image, size, interpolation=INTER_LINEAR)` for RGB8: OpenCV's separable fixed-point scheme
/// (11-bit weights per axis, the vertical pass as its SIMD kernel rounds:
/// `((r₀ >> 4)·b₀ >> 16) + ((r₁ >> 4)·b₁ >> 16) + 2 >> 2`). The geometry crate's remap, with 5-bit
/// fractions, differs from it by up to 4 grey levels on sharp edges when upscaling, hence this function.
pub fn resize_linear(image: &RgbImage, size: ImageSize) -> Result<RgbImage> {
    let (sw, sh) = (image.width(), image.height());
    if sw == 0 || sh == 0 || size.width == 0 || size.height == 0 {
        return Err(HandsError::InvalidImage(format!("resize of {sw}×{sh} into {}×{}", size.width, size.height)));
    }
    let (xs, ys) = (resize_axis(size.width, sw), resize_axis(size.height, sh));
    let src = image.as_raw();
    let stride = sw as usize * 3;
    // Horizontal pass of one source row: Σ weight·pixel, in units of 2048.
    let horizontal = |row: usize| -> Vec<i32> {
        let line = &src[row * stride..(row + 1) * stride];
        let mut out = Vec::with_capacity(xs.len() * 3);
        for &(sx, [a0, a1]) in &xs {
            let right = (sx + 1).min(sw as usize - 1);
            for c in 0..3 {
                out.push(i32::from(line[sx * 3 + c]) * a0 + i32::from(line[right * 3 + c]) * a1);
            }
        }
        out
    };
    let rows: Vec<Vec<i32>> = (0..sh as usize).map(horizontal).collect();
    let mut out = Vec::with_capacity(xs.len() * ys.len() * 3);
    for &(sy, [b0, b1]) in &ys {
        let (r0, r1) = (&rows[sy], &rows[(sy + 1).min(sh as usize - 1)]);
        for (&v0, &v1) in r0.iter().zip(r1) {
            let v = (((v0 >> 4) * b0) >> 16) + (((v1 >> 4) * b1) >> 16);
            out.push(((v + 2) >> 2).clamp(0, 255) as u8);
        }
    }
    RgbImage::from_raw(size.width, size.height, out)
        .ok_or_else(|| HandsError::InvalidImage("resize buffer of the wrong length".to_owned()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn padding_of_a_wide_image() {
        let lb = Letterbox::new(ImageSize::new(64, 48), 96).unwrap();
        assert_eq!(lb.scale, 1.5);
        assert_eq!(lb.resized, ImageSize::new(96, 72));
        assert_eq!((lb.pad_left, lb.pad_top), (0, 12));
        let out = lb.apply(&RgbImage::from_pixel(64, 48, Rgb([10, 20, 30]))).unwrap();
        assert_eq!(out.get_pixel(50, 5), &Rgb([114; 3]));
        assert_eq!(out.get_pixel(50, 50), &Rgb([10, 20, 30]));
        // The source's centre pixel maps back to itself.
        let c = lb.to_source(48.0, 48.0);
        assert!((c.x - 31.5).abs() < 1e-12 && (c.y - 23.5).abs() < 1e-12);
    }

    #[test]
    fn bad_sizes_are_errors() {
        assert!(Letterbox::new(ImageSize::new(0, 48), 96).is_err());
        let lb = Letterbox::new(ImageSize::new(64, 48), 96).unwrap();
        assert!(lb.apply(&RgbImage::new(48, 64)).is_err());
    }
}
