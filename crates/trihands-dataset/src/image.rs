//! The image pipeline: decode → (undistort) → crop → resize to the model input → seeded augmentation.
//!
//! * Decoding: PNG/JPEG files ([`load_image`]) or the encoded bytes of LeRobot `image` columns
//!   ([`decode_image`]); always converted to RGB8.
//! * Undistortion (optional, first): trihands-geometry's [`PreparedRemap`] into the target (extent-matched)
//!   pinhole ([`ImagePipeline::with_remap`]).
//! * Geometry: a square crop (the largest centred square, or with augmentation a random square covering
//!   `crop_scale` of the short side at a random position), resized to `size × size` (default 224) with a
//!   separable triangle filter widened by the downscale ratio (anti-aliased bilinear, edge replication).
//! * Colour jitter (with augmentation): brightness, contrast and saturation factors drawn uniformly from
//!   `[1 − j, 1 + j]`, applied in that order on the output image (contrast and saturation around the
//!   Rec. 601 luma), as torchvision's `ColorJitter` without hue.
//! * Determinism: [`ImagePipeline::process`] takes a per-sample seed; the same seed gives the same crop and
//!   jitter regardless of thread or order. The paper also augments at test time, so nothing here is
//!   train-only.

use std::path::Path;

use image::{Rgb, RgbImage};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use trihands_geometry::undistort::PreparedRemap;

use crate::error::{DatasetError, Result};

/// Augmentation settings.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Augment {
    /// Random-crop side as a fraction of the short side, drawn uniformly from `[min, max]` (default 0.85–1).
    pub crop_scale: (f32, f32),
    /// Brightness jitter `j` (default 0.2).
    pub brightness: f32,
    /// Contrast jitter (default 0.2).
    pub contrast: f32,
    /// Saturation jitter (default 0.2).
    pub saturation: f32,
}

impl Default for Augment {
    fn default() -> Self {
        Self { crop_scale: (0.85, 1.0), brightness: 0.2, contrast: 0.2, saturation: 0.2 }
    }
}

/// Pipeline settings.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ImageConfig {
    /// Output side in pixels (default 224).
    pub size: u32,
    /// Augmentation, or `None` for the deterministic centre crop.
    pub augment: Option<Augment>,
}

impl Default for ImageConfig {
    fn default() -> Self {
        Self { size: 224, augment: Some(Augment::default()) }
    }
}

/// Decodes PNG or JPEG bytes to RGB8; `name` goes into the error.
pub fn decode_image(bytes: &[u8], name: &str) -> Result<RgbImage> {
    image::load_from_memory(bytes)
        .map(|i| i.to_rgb8())
        .map_err(|e| DatasetError::Image { source_name: name.into(), message: e.to_string() })
}

/// Reads a PNG or JPEG file to RGB8.
pub fn load_image(path: &Path) -> Result<RgbImage> {
    let bytes = std::fs::read(path).map_err(crate::error::io_err(path))?;
    decode_image(&bytes, &path.display().to_string())
}

/// Encodes RGB8 as PNG bytes.
pub fn encode_png(img: &RgbImage) -> Result<Vec<u8>> {
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Png)
        .map_err(|e| DatasetError::Image { source_name: "png encoder".into(), message: e.to_string() })?;
    Ok(out.into_inner())
}

/// Channel-first float tensor data `[3, H, W]` in [0, 1] (lerobot's layout for images).
pub fn chw_f32(img: &RgbImage) -> Vec<f32> {
    let (w, h) = img.dimensions();
    let plane = (w * h) as usize;
    let mut out = vec![0.0f32; 3 * plane];
    for (i, p) in img.pixels().enumerate() {
        for c in 0..3 {
            out[c * plane + i] = f32::from(p[c]) / 255.0;
        }
    }
    out
}

/// The per-sample random choices (exposed for tests and logging).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AugmentDraw {
    /// Crop rectangle `(x, y, side)` in source pixels.
    pub crop: (u32, u32, u32),
    /// Brightness factor.
    pub brightness: f32,
    /// Contrast factor.
    pub contrast: f32,
    /// Saturation factor.
    pub saturation: f32,
}

/// The image pipeline.
#[derive(Clone)]
pub struct ImagePipeline {
    config: ImageConfig,
    undistort: Option<Undistort>,
}

/// A first step that maps the raw frame into the target pinhole (undistortion).
pub type Undistort = std::sync::Arc<dyn Fn(&RgbImage) -> Result<RgbImage> + Send + Sync>;

impl std::fmt::Debug for ImagePipeline {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ImagePipeline")
            .field("config", &self.config)
            .field("undistort", &self.undistort.is_some())
            .finish()
    }
}

fn uniform(rng: &mut ChaCha8Rng, lo: f32, hi: f32) -> f32 {
    if hi > lo { rng.random_range(lo..=hi) } else { lo }
}

impl ImagePipeline {
    /// A pipeline without undistortion.
    pub fn new(config: ImageConfig) -> Result<Self> {
        if config.size == 0 {
            return Err(DatasetError::InvalidInput("image size must be positive".into()));
        }
        if let Some(a) = config.augment {
            let (lo, hi) = a.crop_scale;
            let ok = lo > 0.0
                && lo <= hi
                && hi <= 1.0
                && [a.brightness, a.contrast, a.saturation].iter().all(|j| (0.0..1.0).contains(j));
            if !ok {
                return Err(DatasetError::InvalidInput(format!("bad augmentation settings {a:?}")));
            }
        }
        Ok(Self { config, undistort: None })
    }

    /// Adds an undistortion step (raw frame → target pinhole) before cropping and resizing.
    pub fn with_undistortion(mut self, undistort: Undistort) -> Self {
        self.undistort = Some(undistort);
        self
    }

    /// Adds trihands-geometry's undistortion (a [`PreparedRemap`] from the raw camera into the target
    /// pinhole, e.g. the extent-matched one) as the first step. The remap samples 4 taps per output pixel, so
    /// for speed choose a target pinhole close to the model input (e.g. ~256 px on the short side) rather
    /// than remapping at full resolution and resizing.
    pub fn with_remap(self, remap: PreparedRemap) -> Self {
        let remap = std::sync::Arc::new(remap);
        self.with_undistortion(std::sync::Arc::new(move |img: &RgbImage| {
            remap
                .apply(img)
                .map_err(|e| DatasetError::Image { source_name: "undistortion".into(), message: e.to_string() })
        }))
    }

    /// The settings.
    pub fn config(&self) -> &ImageConfig {
        &self.config
    }

    /// The random choices for a `width × height` source and a sample seed (`None`: no augmentation).
    pub fn draw(&self, width: u32, height: u32, seed: Option<u64>) -> AugmentDraw {
        let short = width.min(height);
        let centred = |side: u32| ((width - side) / 2, (height - side) / 2, side);
        match (self.config.augment, seed) {
            (Some(a), Some(seed)) => {
                let mut rng = ChaCha8Rng::seed_from_u64(seed);
                let scale = uniform(&mut rng, a.crop_scale.0, a.crop_scale.1);
                let side = ((short as f32 * scale).round() as u32).clamp(1, short.max(1));
                let x = rng.random_range(0..=width - side);
                let y = rng.random_range(0..=height - side);
                AugmentDraw {
                    crop: (x, y, side),
                    brightness: uniform(&mut rng, 1.0 - a.brightness, 1.0 + a.brightness),
                    contrast: uniform(&mut rng, 1.0 - a.contrast, 1.0 + a.contrast),
                    saturation: uniform(&mut rng, 1.0 - a.saturation, 1.0 + a.saturation),
                }
            }
            _ => AugmentDraw { crop: centred(short), brightness: 1.0, contrast: 1.0, saturation: 1.0 },
        }
    }

    /// Runs the pipeline on one image. `seed` selects the augmentation (ignored without augmentation;
    /// `None` gives the centre crop without jitter).
    pub fn process(&self, source: &RgbImage, seed: Option<u64>) -> Result<RgbImage> {
        let undistorted;
        let img = match &self.undistort {
            Some(undistort) => {
                undistorted = undistort(source)?;
                &undistorted
            }
            None => source,
        };
        let (w, h) = img.dimensions();
        if w == 0 || h == 0 {
            return Err(DatasetError::Image { source_name: "pipeline input".into(), message: "empty image".into() });
        }
        let d = self.draw(w, h, seed);
        let (x, y, side) = d.crop;
        let mut out = resample_square(img, x, y, side, self.config.size);
        if (d.brightness, d.contrast, d.saturation) != (1.0, 1.0, 1.0) {
            jitter(&mut out, d.brightness, d.contrast, d.saturation);
        }
        Ok(out)
    }
}

/// Per-output-sample taps of a triangle filter widened by the downscale ratio (area-aware, like
/// `image`'s `FilterType::Triangle` and PIL's bilinear), with edge replication; `taps` per output.
///
/// The window of `⌈2·support⌉ + 1` candidate taps always holds some zero weights at its ends; they are
/// trimmed (to the widest non-zero span over all outputs, the rest padded with zero weights at the end), which
/// changes no sum (`acc + 0·x == acc` for the non-negative sums here) and saves a quarter to a third of the work
/// near 1:1 scales.
fn filter_taps(src_len: u32, out_len: u32) -> (Vec<usize>, Vec<f32>, usize) {
    let scale = f64::from(src_len) / f64::from(out_len);
    let support = scale.max(1.0);
    let window = (2.0 * support).ceil() as usize + 1;
    let n = out_len as usize;
    let mut index = vec![0usize; n * window];
    let mut weight = vec![0.0f32; n * window];
    let mut w = vec![0.0f64; window];
    for i in 0..n {
        let centre = (i as f64 + 0.5) * scale - 0.5;
        let first = (centre - support).floor() as i64 + 1;
        let mut total = 0.0;
        for (k, wk) in w.iter_mut().enumerate() {
            let j = first + k as i64;
            *wk = (1.0 - ((j as f64 - centre) / support).abs()).max(0.0);
            total += *wk;
            index[i * window + k] = j.clamp(0, i64::from(src_len) - 1) as usize;
        }
        for (k, wk) in w.iter().enumerate() {
            weight[i * window + k] = if total > 0.0 { (wk / total) as f32 } else { 0.0 };
        }
    }
    // Non-zero span of each output, then the widest one.
    let spans: Vec<(usize, usize)> = weight
        .chunks_exact(window)
        .map(|wt| {
            let lo = wt.iter().position(|&v| v != 0.0).unwrap_or(0);
            let hi = wt.iter().rposition(|&v| v != 0.0).map_or(lo, |h| h + 1);
            (lo, hi)
        })
        .collect();
    let taps = spans.iter().map(|(lo, hi)| hi - lo).max().unwrap_or(0).max(1);
    let mut tight_index = vec![0usize; n * taps];
    let mut tight_weight = vec![0.0f32; n * taps];
    for (i, &(lo, hi)) in spans.iter().enumerate() {
        for k in lo..hi {
            tight_index[i * taps + k - lo] = index[i * window + k];
            tight_weight[i * taps + k - lo] = weight[i * window + k];
        }
        // Padding taps repeat the last index with weight 0.
        for k in hi - lo..taps {
            tight_index[i * taps + k] = index[i * window + hi.max(1) - 1];
        }
    }
    (tight_index, tight_weight, taps)
}

/// `v.round() as u8` for `v` in `[0, 255]`, bit for bit (round half away from zero), without the libm
/// `roundf` call that baseline x86-64 code makes for `f32::round`: the truncation is exact and so is
/// `v − trunc(v)`.
#[inline]
fn round_u8(v: f32) -> u8 {
    let t = v as u8;
    if v - f32::from(t) >= 0.5 { t + 1 } else { t }
}

/// Resamples the square `side × side` at `(x0, y0)` of `img` to `out × out` (separable triangle filter).
fn resample_square(img: &RgbImage, x0: u32, y0: u32, side: u32, out: u32) -> RgbImage {
    let (w, _) = img.dimensions();
    let raw = img.as_raw();
    let (hi, hw, ht) = filter_taps(side, out);
    let (vi, vw, vt) = filter_taps(side, out);
    let (side_u, out_u) = (side as usize, out as usize);
    // Horizontal pass over the rows the vertical pass needs (all of the crop). Each row is converted to f32
    // once (exact), rather than once per tap.
    let mut tmp = vec![0.0f32; side_u * out_u * 3];
    let mut row = vec![0.0f32; side_u * 3];
    for r in 0..side_u {
        let start = ((y0 as usize + r) * w as usize + x0 as usize) * 3;
        for (f, &b) in row.iter_mut().zip(&raw[start..start + side_u * 3]) {
            *f = f32::from(b);
        }
        let dst = &mut tmp[r * out_u * 3..(r + 1) * out_u * 3];
        for (x, out_px) in dst.chunks_exact_mut(3).enumerate() {
            let mut acc = [0.0f32; 3];
            for (&j, &wt) in hi[x * ht..(x + 1) * ht].iter().zip(&hw[x * ht..(x + 1) * ht]) {
                let px = &row[j * 3..j * 3 + 3];
                acc[0] += wt * px[0];
                acc[1] += wt * px[1];
                acc[2] += wt * px[2];
            }
            out_px.copy_from_slice(&acc);
        }
    }
    let mut outbuf = vec![0u8; out_u * out_u * 3];
    let mut acc = vec![0.0f32; out_u * 3];
    for y in 0..out_u {
        acc.fill(0.0);
        for k in 0..vt {
            let (j, wt) = (vi[y * vt + k], vw[y * vt + k]);
            let src = &tmp[j * out_u * 3..(j + 1) * out_u * 3];
            for (a, s) in acc.iter_mut().zip(src) {
                *a += wt * s;
            }
        }
        for (o, a) in outbuf[y * out_u * 3..(y + 1) * out_u * 3].iter_mut().zip(&acc) {
            *o = round_u8(a.clamp(0.0, 255.0));
        }
    }
    RgbImage::from_raw(out, out, outbuf).unwrap_or_else(|| RgbImage::new(out, out))
}

fn luma(p: &Rgb<u8>) -> f32 {
    0.299 * f32::from(p[0]) + 0.587 * f32::from(p[1]) + 0.114 * f32::from(p[2])
}

fn jitter(img: &mut RgbImage, brightness: f32, contrast: f32, saturation: f32) {
    let n = (img.width() * img.height()).max(1) as f32;
    // Mean luma after brightness (brightness scales luma linearly).
    let mean = img.pixels().map(luma).sum::<f32>() / n * brightness;
    for p in img.pixels_mut() {
        let mut c = [0.0f32; 3];
        for k in 0..3 {
            let b = (f32::from(p[k]) * brightness).clamp(0.0, 255.0);
            c[k] = ((b - mean) * contrast + mean).clamp(0.0, 255.0);
        }
        let g = 0.299 * c[0] + 0.587 * c[1] + 0.114 * c[2];
        for k in 0..3 {
            p[k] = round_u8(((c[k] - g) * saturation + g).clamp(0.0, 255.0));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gradient(w: u32, h: u32) -> RgbImage {
        RgbImage::from_fn(w, h, |x, y| Rgb([(x * 255 / w.max(1)) as u8, (y * 255 / h.max(1)) as u8, 128]))
    }

    #[test]
    fn centre_crop_and_resize() {
        let p = ImagePipeline::new(ImageConfig { size: 32, augment: None }).unwrap();
        let out = p.process(&gradient(128, 64), Some(3)).unwrap();
        assert_eq!(out.dimensions(), (32, 32));
        assert_eq!(p.draw(128, 64, Some(3)).crop, (32, 0, 64));
        // Centre crop keeps the middle: the red channel spans ~64..191 of the source gradient.
        let r0 = out.get_pixel(0, 16)[0];
        let r1 = out.get_pixel(31, 16)[0];
        assert!((60..80).contains(&r0) && (175..195).contains(&r1), "{r0} {r1}");
    }

    #[test]
    fn augmentation_is_seeded() {
        let p = ImagePipeline::new(ImageConfig { size: 48, augment: Some(Augment::default()) }).unwrap();
        let img = gradient(100, 80);
        let a = p.process(&img, Some(11)).unwrap();
        assert_eq!(a, p.process(&img, Some(11)).unwrap());
        assert_ne!(a, p.process(&img, Some(12)).unwrap());
        let d = p.draw(100, 80, Some(11));
        assert!(d.crop.2 >= 68 && d.crop.2 <= 80 && d.crop.0 + d.crop.2 <= 100 && d.crop.1 + d.crop.2 <= 80);
        assert!((0.8..=1.2).contains(&d.brightness));
        assert!(ImagePipeline::new(ImageConfig { size: 0, augment: None }).is_err());
        let bad = Augment { crop_scale: (0.0, 1.0), ..Augment::default() };
        assert!(ImagePipeline::new(ImageConfig { size: 8, augment: Some(bad) }).is_err());
    }

    #[test]
    fn undistortion_step_runs_first() {
        use trihands_geometry::camera::{ImageSize, Pinhole};
        use trihands_geometry::undistort::{Interpolation, RemapTable};
        let src = gradient(120, 90);
        // Pinhole → same pinhole is the identity map; a half-size target with half the focal length is a
        // 2× downscale of the same view.
        let same = Pinhole::centered(100.0, 100.0, ImageSize::new(120, 90)).unwrap();
        let half = Pinhole::centered(50.0, 50.0, ImageSize::new(60, 45)).unwrap();
        let id = RemapTable::build(&same, &same, &nalgebra::Rotation3::identity())
            .prepare(ImageSize::new(120, 90), Interpolation::Bilinear);
        let down = RemapTable::build(&same, &half, &nalgebra::Rotation3::identity())
            .prepare(ImageSize::new(120, 90), Interpolation::Bilinear);
        let cfg = ImageConfig { size: 45, augment: None };
        let plain = ImagePipeline::new(cfg).unwrap();
        let with_id = ImagePipeline::new(cfg).unwrap().with_remap(id);
        assert_eq!(with_id.process(&src, None).unwrap(), plain.process(&src, None).unwrap());
        let with_down = ImagePipeline::new(cfg).unwrap().with_remap(down);
        let out = with_down.process(&src, None).unwrap();
        assert_eq!(out.dimensions(), (45, 45));
        // Wrong source size is a typed error, not a panic.
        assert!(matches!(with_down.process(&gradient(10, 10), None), Err(DatasetError::Image { .. })));
    }

    #[test]
    fn resampler_matches_image_triangle_filter() {
        let img =
            RgbImage::from_fn(300, 200, |x, y| Rgb([((x * 7) ^ y) as u8, (x + 3 * y) as u8, ((x * y) % 251) as u8]));
        for (x0, y0, side, out) in [(0, 0, 200, 64), (50, 0, 200, 200), (10, 20, 150, 224), (100, 0, 200, 100)] {
            let ours = resample_square(&img, x0, y0, side, out);
            let crop = image::imageops::crop_imm(&img, x0, y0, side, side).to_image();
            let theirs = image::imageops::resize(&crop, out, out, image::imageops::FilterType::Triangle);
            let diff: f64 =
                ours.as_raw().iter().zip(theirs.as_raw()).map(|(a, b)| f64::from(a.abs_diff(*b))).sum::<f64>()
                    / ours.as_raw().len() as f64;
            assert!(diff < 1.5, "mean abs diff {diff} for {side} -> {out}");
        }
        let flat = RgbImage::from_pixel(50, 50, Rgb([10, 200, 77]));
        assert!(resample_square(&flat, 0, 0, 50, 17).pixels().all(|p| p.0 == [10, 200, 77]));
    }

    #[test]
    fn trimmed_taps_keep_every_non_zero_weight_in_order() {
        // The untrimmed window, as the filter was first written.
        fn window_taps(src_len: u32, out_len: u32) -> Vec<Vec<(usize, f32)>> {
            let scale = f64::from(src_len) / f64::from(out_len);
            let support = scale.max(1.0);
            let taps = (2.0 * support).ceil() as usize + 1;
            (0..out_len as usize)
                .map(|i| {
                    let centre = (i as f64 + 0.5) * scale - 0.5;
                    let first = (centre - support).floor() as i64 + 1;
                    let w: Vec<f64> = (0..taps)
                        .map(|k| (1.0 - (((first + k as i64) as f64 - centre) / support).abs()).max(0.0))
                        .collect();
                    let total: f64 = w.iter().sum();
                    (0..taps)
                        .map(|k| {
                            let j = (first + k as i64).clamp(0, i64::from(src_len) - 1) as usize;
                            (j, if total > 0.0 { (w[k] / total) as f32 } else { 0.0 })
                        })
                        .filter(|(_, wt)| *wt != 0.0)
                        .collect()
                })
                .collect()
        }
        for (src, out) in [(252, 224), (214, 224), (1408, 224), (1200, 224), (7, 3), (3, 7), (224, 224), (1, 5)] {
            let (index, weight, taps) = filter_taps(src, out);
            for (i, want) in window_taps(src, out).iter().enumerate() {
                let got: Vec<(usize, f32)> =
                    (0..taps).map(|k| (index[i * taps + k], weight[i * taps + k])).filter(|p| p.1 != 0.0).collect();
                assert_eq!(&got, want, "{src} -> {out}, output {i}");
                assert!(index[i * taps..(i + 1) * taps].iter().all(|&j| j < src as usize));
            }
        }
    }

    #[test]
    fn round_u8_is_round_half_away() {
        for v in [0.0f32, 0.49999997, 0.5, 0.50000006, 1.5, 2.5, 127.49999, 127.5, 254.49998, 254.5, 255.0] {
            assert_eq!(round_u8(v), v.round() as u8, "{v}");
        }
        let (lo, hi) = (0.0f32.to_bits(), 255.0f32.to_bits());
        for bits in (lo..=hi).step_by(4099) {
            let v = f32::from_bits(bits);
            assert_eq!(round_u8(v), v.round() as u8, "{v}");
        }
    }

    #[test]
    fn png_round_trip_and_chw() {
        let img = gradient(7, 5);
        let png = encode_png(&img).unwrap();
        assert_eq!(decode_image(&png, "x").unwrap(), img);
        assert!(matches!(decode_image(b"not an image", "row 3"), Err(DatasetError::Image { .. })));
        let t = chw_f32(&img);
        assert_eq!(t.len(), 3 * 35);
        assert!((t[35 * 2] - 128.0 / 255.0).abs() < 1e-7);
    }
}
