//! Undistortion: remap tables from any source camera into a target pinhole (optionally rotated, e.g. the
//! Aria 90° turn), applied to RGB8 images with bilinear or nearest interpolation and a constant (zero)
//! border.
//!
//! Two bilinear flavours exist on purpose:
//! * [`Interpolation::OpenCvLinear`] reproduces `cv2.remap(..., INTER_LINEAR, BORDER_CONSTANT, 0)` bit for
//!   bit: coordinates are rounded to 1/32 px, weights are the integers (32−aₓ)(32−a_y)… scaled to sum to
//!   32768, and `out = (Σ w·I + 2¹⁴) >> 15`; taps outside the image read the border value.
//! * [`Interpolation::Bilinear`] uses exact float weights and rounds to nearest.
//!
//! [`RemapTable::opencv_fisheye`] builds the map exactly as `cv2.fisheye.initUndistortRectifyMap(…, CV_32FC1)`
//! (including its incremental accumulation and its acceptance of points behind the camera), so that
//! `opencv_fisheye` + [`Interpolation::OpenCvLinear`] matches OpenCV's pipeline. [`RemapTable::build`] is
//! the trihands map: it rejects invalid directions of any model instead.
//!
//! For speed, [`RemapTable::prepare`] turns a table into [`PreparedRemap`] once (integer offsets and
//! weights per pixel); applying it is a gather of four taps per channel, parallel over rows. Both bilinear
//! kernels run eight pixels at a time with AVX2 where the CPU has it (checked at run time; the portable
//! kernels compute the same integers elsewhere).

use image::RgbImage;
use nalgebra::{Matrix3, Rotation3, Vector2, Vector3};
use rayon::prelude::*;

use crate::camera::{CameraModel, ImageSize, KannalaBrandt, Pinhole};
use crate::error::{GeometryError, Result};

#[cfg(target_arch = "x86_64")]
mod avx2;

/// Elsewhere no vector kernel exists: an `Avx2Source` is never made.
#[cfg(not(target_arch = "x86_64"))]
mod avx2 {
    pub(super) enum Avx2Source {}

    impl Avx2Source {
        pub(super) fn new(_src: &[u8], _stride: usize) -> Option<Self> {
            None
        }

        pub(super) fn opencv_row(&self, _: &[u32], _: &[u32], _: &mut [u8]) {
            match *self {}
        }

        pub(super) fn bilinear_row(&self, _: &[u32], _: &[u32], _: &mut [u8]) {
            match *self {}
        }
    }
}

/// How to sample the source image.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Interpolation {
    /// OpenCV's fixed-point INTER_LINEAR (bit-exact with `cv2.remap`).
    OpenCvLinear,
    /// Float bilinear with exact weights, rounded to nearest.
    Bilinear,
    /// Nearest neighbour (round half to even, as `cv2.remap(INTER_NEAREST)`).
    Nearest,
}

/// For every destination pixel, the source pixel to sample (`NaN` where the destination has no valid source).
#[derive(Clone, Debug, PartialEq)]
pub struct RemapTable {
    size: ImageSize,
    map_x: Vec<f32>,
    map_y: Vec<f32>,
}

impl RemapTable {
    /// A table from explicit maps (row-major, `size.width × size.height` each).
    pub fn from_maps(size: ImageSize, map_x: Vec<f32>, map_y: Vec<f32>) -> Result<Self> {
        let n = size.width as usize * size.height as usize;
        if map_x.len() != n || map_y.len() != n {
            return Err(GeometryError::ImageSize(format!(
                "maps of {} and {} entries for a {}×{} table",
                map_x.len(),
                map_y.len(),
                size.width,
                size.height
            )));
        }
        Ok(Self { size, map_x, map_y })
    }

    /// The trihands map from `source` into `target`: destination pixel → ray of `target` → rotated by
    /// `source_from_target` → `source.project` (NaN when that direction is invalid for the source).
    pub fn build(source: &dyn CameraModel, target: &Pinhole, source_from_target: &Rotation3<f64>) -> Self {
        let size = target.size;
        let w = size.width as usize;
        let mut map_x = vec![f32::NAN; w * size.height as usize];
        let mut map_y = vec![f32::NAN; w * size.height as usize];
        map_x.par_chunks_mut(w).zip(map_y.par_chunks_mut(w)).enumerate().for_each(|(row, (mx, my))| {
            for (col, (x, y)) in mx.iter_mut().zip(my.iter_mut()).enumerate() {
                let dst = Vector2::new(col as f64, row as f64);
                let projected = target.unproject(&dst).and_then(|ray| source.project(&(source_from_target * ray)));
                if let Some(px) = projected {
                    *x = px.x as f32;
                    *y = px.y as f32;
                }
            }
        });
        Self { size, map_x, map_y }
    }

    /// `cv2.fisheye.initUndistortRectifyMap(K, D, R, P, size, CV_32FC1)`, emulated: for each destination
    /// pixel, (P·R)⁻¹·[j, i, 1] (accumulated along the row as OpenCV does), then the forward fisheye
    /// model; w ≤ 0 gives an invalid entry.
    pub fn opencv_fisheye(
        k: &Matrix3<f64>,
        distortion: [f64; 4],
        r: &Matrix3<f64>,
        p: &Matrix3<f64>,
        size: ImageSize,
    ) -> Result<Self> {
        let ir = (p * r).try_inverse().ok_or_else(|| GeometryError::InvalidCamera("P·R is singular".to_owned()))?;
        let (fx, fy, cx, cy) = (k[(0, 0)], k[(1, 1)], k[(0, 2)], k[(1, 2)]);
        let [k1, k2, k3, k4] = distortion;
        let w = size.width as usize;
        let mut map_x = vec![f32::NAN; w * size.height as usize];
        let mut map_y = vec![f32::NAN; w * size.height as usize];
        map_x.par_chunks_mut(w).zip(map_y.par_chunks_mut(w)).enumerate().for_each(|(i, (mx, my))| {
            let fi = i as f64;
            let mut hx = fi * ir[(0, 1)] + ir[(0, 2)];
            let mut hy = fi * ir[(1, 1)] + ir[(1, 2)];
            let mut hw = fi * ir[(2, 1)] + ir[(2, 2)];
            for (ox, oy) in mx.iter_mut().zip(my.iter_mut()) {
                if hw > 0.0 {
                    let (x, y) = (hx / hw, hy / hw);
                    let radius = (x * x + y * y).sqrt();
                    let theta = radius.atan();
                    let t2 = theta * theta;
                    let t4 = t2 * t2;
                    let t6 = t4 * t2;
                    let t8 = t4 * t4;
                    let theta_d = theta * (1.0 + k1 * t2 + k2 * t4 + k3 * t6 + k4 * t8);
                    let scale = if radius == 0.0 { 1.0 } else { theta_d / radius };
                    *ox = (fx * x * scale + cx) as f32;
                    *oy = (fy * y * scale + cy) as f32;
                }
                hx += ir[(0, 0)];
                hy += ir[(1, 0)];
                hw += ir[(2, 0)];
            }
        });
        Ok(Self { size, map_x, map_y })
    }

    /// Destination size.
    pub fn size(&self) -> ImageSize {
        self.size
    }

    /// The x map (source column per destination pixel).
    pub fn map_x(&self) -> &[f32] {
        &self.map_x
    }

    /// The y map (source row per destination pixel).
    pub fn map_y(&self) -> &[f32] {
        &self.map_y
    }

    /// Precomputes integer taps and weights for a source image of `source_size`.
    pub fn prepare(&self, source_size: ImageSize, interpolation: Interpolation) -> PreparedRemap {
        PreparedRemap::new(self, source_size, interpolation)
    }

    /// Prepares and applies in one call (prefer [`prepare`](Self::prepare) once per camera for video).
    pub fn apply(&self, source: &RgbImage, interpolation: Interpolation) -> Result<RgbImage> {
        self.prepare(ImageSize::new(source.width(), source.height()), interpolation).apply(source)
    }
}

/// Offset sentinel (bilinear and nearest): no tap lies inside the source, the pixel takes the border value.
const OFFSET_BORDER: u32 = u32::MAX;
/// Offset sentinel (bilinear and nearest): some taps lie outside the source; the rim pass computes the pixel.
const OFFSET_RIM: u32 = u32::MAX - 1;

/// A destination pixel near the source edge: its top-left tap and fractions.
#[derive(Clone, Copy, Debug)]
struct RimTap {
    index: usize,
    x0: i64,
    y0: i64,
    fraction: u32,
}

/// A remap table turned into integer taps for one source size and interpolation.
///
/// Layout (8 bytes per destination pixel, structure of arrays) plus a separate list of rim pixels, which read
/// the border value for taps outside the source:
/// * OpenCvLinear: the byte offset of the top-left tap and the weight bytes `[32−aₓ, aₓ, 32−a_y, a_y]`.
///   Pixels that are not interior get offset 0 and zero weights — the kernel computes 0 (the border value)
///   without a branch and the rim pass then overwrites rim pixels. Interior means all four taps inside and
///   8 readable bytes at both tap rows (the vector kernel loads 8 bytes per row).
/// * Bilinear / Nearest: the byte offset of the top-left (or nearest) tap or a sentinel, and the packed
///   fractions `(a_y << 16) | aₓ` in 1/65536 px.
#[derive(Clone, Debug)]
pub struct PreparedRemap {
    size: ImageSize,
    source_size: ImageSize,
    interpolation: Interpolation,
    offsets: Vec<u32>,
    fractions: Vec<u32>,
    rim: Vec<RimTap>,
}

/// OpenCV's INTER_LINEAR weights for fractions (aₓ, a_y) in 1/32 px, scaled to sum to 2¹⁰. OpenCV scales
/// them to 2¹⁵ and rounds with (Σ + 2¹⁴) >> 15; since 32·Σ' + 2¹⁴ = 32·(Σ' + 2⁹), (Σ' + 2⁹) >> 10 is the
/// same integer. The weights factor as (32−a_y)·[(32−aₓ)·I₀₀ + aₓ·I₀₁] + a_y·[(32−aₓ)·I₁₀ + aₓ·I₁₁], which is
/// how the kernels evaluate them (the bracketed terms fit 16 bits).
fn opencv_weight(fraction: u32) -> [u32; 4] {
    let (ax, ay) = (fraction & 31, (fraction >> 5) & 31);
    [(32 - ax) * (32 - ay), ax * (32 - ay), (32 - ax) * ay, ax * ay]
}

/// The weight bytes `[32−aₓ, aₓ, 32−a_y, a_y]` of an OpenCV fraction `(a_y << 5) | aₓ`, little-endian packed.
fn opencv_weight_bytes(fraction: u32) -> u32 {
    let (ax, ay) = (fraction & 31, (fraction >> 5) & 31);
    (32 - ax) | (ax << 8) | ((32 - ay) << 16) | (ay << 24)
}

/// One OpenCV-exact pixel from packed weight bytes (the portable kernel; the vector kernel computes the same).
#[inline]
fn opencv_pixel(top: &[u8], bottom: &[u8], weights: u32, out: &mut [u8]) {
    let [wx0, wx1, wy0, wy1] = weights.to_le_bytes().map(u32::from);
    for c in 0..3 {
        let upper = wx0 * u32::from(top[c]) + wx1 * u32::from(top[c + 3]);
        let lower = wx0 * u32::from(bottom[c]) + wx1 * u32::from(bottom[c + 3]);
        out[c] = ((wy0 * upper + wy1 * lower + 512) >> 10) as u8;
    }
}

/// The portable OpenCV-exact kernel for one destination row.
fn opencv_row_portable(src: &[u8], stride: usize, offsets: &[u32], weights: &[u32], row: &mut [u8]) {
    for ((out, &o), &w) in row.chunks_exact_mut(3).zip(offsets).zip(weights) {
        let o = o as usize;
        match src.get(o..o + 6).zip(src.get(o + stride..o + stride + 6)) {
            Some((top, bottom)) => opencv_pixel(top, bottom, w, out),
            None => out.fill(0),
        }
    }
}

impl PreparedRemap {
    fn new(table: &RemapTable, source_size: ImageSize, interpolation: Interpolation) -> Self {
        let (sw, sh) = (i64::from(source_size.width), i64::from(source_size.height));
        let source_len = sw * sh * 3;
        let opencv = interpolation == Interpolation::OpenCvLinear;
        let n = table.map_x.len();
        let mut offsets = vec![if opencv { 0 } else { OFFSET_BORDER }; n];
        let mut fractions = vec![0u32; n];
        let mut rim = Vec::new();
        for (index, (&x, &y)) in table.map_x.iter().zip(&table.map_y).enumerate() {
            let Some((x0, y0, fraction)) = quantise(x, y, interpolation) else { continue };
            let taps_right_down = i64::from(interpolation != Interpolation::Nearest);
            if x0 < -taps_right_down || y0 < -taps_right_down || x0 >= sw || y0 >= sh {
                continue;
            }
            let offset = (y0 * sw + x0) * 3;
            let interior = x0 >= 0
                && y0 >= 0
                && x0 + taps_right_down < sw
                && y0 + taps_right_down < sh
                && (!opencv || offset + 3 * sw + 8 <= source_len);
            match (interior, u32::try_from(offset).ok().filter(|o| *o < OFFSET_RIM)) {
                (true, Some(offset)) => {
                    offsets[index] = offset;
                    fractions[index] = if opencv { opencv_weight_bytes(fraction) } else { fraction };
                }
                _ => {
                    if !opencv {
                        offsets[index] = OFFSET_RIM;
                    }
                    rim.push(RimTap { index, x0, y0, fraction });
                }
            }
        }
        Self { size: table.size, source_size, interpolation, offsets, fractions, rim }
    }

    /// Destination size.
    pub fn size(&self) -> ImageSize {
        self.size
    }

    /// Applies the remap to an RGB8 image of the prepared source size.
    pub fn apply(&self, source: &RgbImage) -> Result<RgbImage> {
        let mut out = RgbImage::new(self.size.width, self.size.height);
        self.apply_into(source, &mut out)?;
        Ok(out)
    }

    /// Applies the remap into an existing destination buffer (avoids an allocation per frame).
    pub fn apply_into(&self, source: &RgbImage, destination: &mut RgbImage) -> Result<()> {
        self.apply_with(source, destination, true)
    }

    /// [`apply_into`](Self::apply_into) with the portable kernels only (no run-time CPU dispatch): the
    /// reference the vector kernel is tested and benchmarked against.
    #[doc(hidden)]
    pub fn apply_into_portable(&self, source: &RgbImage, destination: &mut RgbImage) -> Result<()> {
        self.apply_with(source, destination, false)
    }

    fn apply_with(&self, source: &RgbImage, destination: &mut RgbImage, allow_vector: bool) -> Result<()> {
        if source.width() != self.source_size.width || source.height() != self.source_size.height {
            return Err(GeometryError::ImageSize(format!(
                "remap prepared for a {}×{} source, got {}×{}",
                self.source_size.width,
                self.source_size.height,
                source.width(),
                source.height()
            )));
        }
        if destination.width() != self.size.width || destination.height() != self.size.height {
            return Err(GeometryError::ImageSize(format!(
                "remap writes {}×{}, destination is {}×{}",
                self.size.width,
                self.size.height,
                destination.width(),
                destination.height()
            )));
        }
        let src: &[u8] = source.as_raw();
        let dst: &mut [u8] = destination;
        let stride = self.source_size.width as usize * 3;
        let width = self.size.width as usize;
        let vector = if allow_vector { avx2::Avx2Source::new(src, stride) } else { None };
        let rows =
            dst.par_chunks_mut(width * 3).zip(self.offsets.par_chunks(width)).zip(self.fractions.par_chunks(width));
        match self.interpolation {
            Interpolation::OpenCvLinear => rows.for_each(|((row, offsets), weights)| match &vector {
                Some(v) => v.opencv_row(offsets, weights, row),
                None => opencv_row_portable(src, stride, offsets, weights, row),
            }),
            Interpolation::Bilinear => rows.for_each(|((row, offsets), fractions)| match &vector {
                Some(v) => v.bilinear_row(offsets, fractions, row),
                None => bilinear_row_portable(src, stride, offsets, fractions, row),
            }),
            Interpolation::Nearest => rows.for_each(|((row, offsets), _)| {
                for (out, &o) in row.chunks_exact_mut(3).zip(offsets) {
                    let o = o as usize;
                    match src.get(o..o + 3) {
                        Some(px) => out.copy_from_slice(px),
                        None => out.fill(0),
                    }
                }
            }),
        }
        self.apply_rim(src, dst);
        Ok(())
    }

    /// Pixels near the source edge: taps outside the source read the border value 0 (BORDER_CONSTANT).
    fn apply_rim(&self, src: &[u8], dst: &mut [u8]) {
        let (sw, sh) = (i64::from(self.source_size.width), i64::from(self.source_size.height));
        let read = |x: i64, y: i64, c: usize| -> u64 {
            if x < 0 || y < 0 || x >= sw || y >= sh {
                return 0;
            }
            src.get(((y * sw + x) * 3) as usize + c).map_or(0, |&v| u64::from(v))
        };
        for tap in &self.rim {
            let (x0, y0) = (tap.x0, tap.y0);
            for c in 0..3 {
                let value = match self.interpolation {
                    Interpolation::Nearest => read(x0, y0, c),
                    Interpolation::OpenCvLinear => {
                        let w = opencv_weight(tap.fraction).map(u64::from);
                        let acc = w[0] * read(x0, y0, c)
                            + w[1] * read(x0 + 1, y0, c)
                            + w[2] * read(x0, y0 + 1, c)
                            + w[3] * read(x0 + 1, y0 + 1, c);
                        (acc + 512) >> 10
                    }
                    Interpolation::Bilinear => {
                        let w = bilinear_weight(tap.fraction);
                        let acc = w[0] * read(x0, y0, c)
                            + w[1] * read(x0 + 1, y0, c)
                            + w[2] * read(x0, y0 + 1, c)
                            + w[3] * read(x0 + 1, y0 + 1, c);
                        ((acc + (1 << 31)) >> 32).min(255)
                    }
                };
                if let Some(out) = dst.get_mut(tap.index * 3 + c) {
                    *out = value as u8;
                }
            }
        }
    }
}

/// The portable float-bilinear kernel for one destination row (sentinel offsets read as the border).
fn bilinear_row_portable(src: &[u8], stride: usize, offsets: &[u32], fractions: &[u32], row: &mut [u8]) {
    for ((out, &o), &f) in row.chunks_exact_mut(3).zip(offsets).zip(fractions) {
        let o = o as usize;
        let Some((top, bottom)) = src.get(o..o + 6).zip(src.get(o + stride..o + stride + 6)) else {
            out.fill(0);
            continue;
        };
        let w = bilinear_weight(f);
        for c in 0..3 {
            let acc = w[0] * u64::from(top[c])
                + w[1] * u64::from(top[c + 3])
                + w[2] * u64::from(bottom[c])
                + w[3] * u64::from(bottom[c + 3]);
            out[c] = ((acc + (1 << 31)) >> 32).min(255) as u8;
        }
    }
}

/// Float-bilinear weights from 16-bit fractions, summing to 2³².
fn bilinear_weight(fraction: u32) -> [u64; 4] {
    let (ax, ay) = (u64::from(fraction & 0xffff), u64::from(fraction >> 16));
    let s = 65536u64;
    [(s - ax) * (s - ay), ax * (s - ay), (s - ax) * ay, ax * ay]
}

/// The top-left (or nearest) tap and packed fractions of a map entry; `None` for invalid entries.
fn quantise(x: f32, y: f32, interpolation: Interpolation) -> Option<(i64, i64, u32)> {
    if !x.is_finite() || !y.is_finite() {
        return None;
    }
    let far = |v: f64| v.abs() > 1e9;
    match interpolation {
        Interpolation::OpenCvLinear => {
            // cvRound of the float product (exact: ×32), round half to even, as cv::remap converts float maps.
            let ix = f64::from(x * 32.0).round_ties_even();
            let iy = f64::from(y * 32.0).round_ties_even();
            if far(ix) || far(iy) {
                return None;
            }
            let (ix, iy) = (ix as i64, iy as i64);
            Some((ix >> 5, iy >> 5, (((iy & 31) << 5) | (ix & 31)) as u32))
        }
        Interpolation::Bilinear => {
            let (fx, fy) = (f64::from(x).floor(), f64::from(y).floor());
            if far(fx) || far(fy) {
                return None;
            }
            let ax = ((f64::from(x) - fx) * 65536.0).round().min(65535.0) as u32;
            let ay = ((f64::from(y) - fy) * 65536.0).round().min(65535.0) as u32;
            Some((fx as i64, fy as i64, (ay << 16) | ax))
        }
        Interpolation::Nearest => {
            let (rx, ry) = (f64::from(x).round_ties_even(), f64::from(y).round_ties_even());
            if far(rx) || far(ry) {
                return None;
            }
            Some((rx as i64, ry as i64, 0))
        }
    }
}

/// `cv2.fisheye.estimateNewCameraMatrixForUndistortRectify(K, D, size, R=I, balance, new_size, fov_scale)`:
/// the pinhole that keeps a `balance` ∈ [0, 1] between the tightest (1: no black border) and widest (0)
/// focal length fitting the undistorted edge midpoints.
pub fn estimate_new_camera_matrix(
    camera: &KannalaBrandt,
    balance: f64,
    new_size: Option<ImageSize>,
    fov_scale: f64,
) -> Result<Pinhole> {
    let size = camera.image_size();
    let (w, h) = (size.width, size.height);
    let balance = balance.clamp(0.0, 1.0);
    // OpenCV uses integer halves for the edge midpoints.
    let mids = [(w / 2, 0), (w, h / 2), (w / 2, h), (0, h / 2)];
    let mut points = Vec::with_capacity(4);
    for (u, v) in mids {
        let ray = camera.unproject(&Vector2::new(f64::from(u), f64::from(v))).ok_or_else(|| {
            GeometryError::InvalidCamera(format!(
                "edge midpoint ({u}, {v}) lies outside the model's valid field of view"
            ))
        })?;
        points.push(Vector2::new(ray.x, ray.y));
    }
    let (fx, fy) = camera.focal();
    let aspect = fx / fy;
    let mut centre = points.iter().sum::<Vector2<f64>>() / 4.0;
    // Work with square pixels: scale every y (centre and points) by fx/fy.
    centre.y *= aspect;
    for p in &mut points {
        p.y *= aspect;
    }
    let (mut minx, mut maxx, mut miny, mut maxy) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for p in &points {
        minx = minx.min(p.x);
        maxx = maxx.max(p.x);
        miny = miny.min(p.y);
        maxy = maxy.max(p.y);
    }
    let (wf, hf) = (f64::from(w), f64::from(h));
    let f1 = wf * 0.5 / (centre.x - minx);
    let f2 = wf * 0.5 / (maxx - centre.x);
    let f3 = hf * 0.5 * aspect / (centre.y - miny);
    let f4 = hf * 0.5 * aspect / (maxy - centre.y);
    let fmin = f1.min(f2.min(f3.min(f4)));
    let fmax = f1.max(f2.max(f3.max(f4)));
    let mut f = balance * fmin + (1.0 - balance) * fmax;
    if fov_scale > 0.0 {
        f /= fov_scale;
    }
    let mut new_f = [f, f];
    let mut new_c = [-centre.x * f + wf * 0.5, -centre.y * f + hf * aspect * 0.5];
    new_f[1] /= aspect;
    new_c[1] /= aspect;
    let out_size = new_size.unwrap_or(size);
    let rx = f64::from(out_size.width) / wf;
    let ry = f64::from(out_size.height) / hf;
    Pinhole::new(new_f[0] * rx, new_f[1] * ry, new_c[0] * rx, new_c[1] * ry, out_size)
}

/// The rotation that turns a target camera: `source_from_target` for [`RemapTable::build`] when the
/// target is the upright view of a sideways-mounted source (the Aria RGB turn).
pub fn upright_rotation() -> Rotation3<f64> {
    Rotation3::from_axis_angle(&Vector3::z_axis(), -std::f64::consts::FRAC_PI_2)
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::Rgb;

    fn checker(w: u32, h: u32) -> RgbImage {
        RgbImage::from_fn(w, h, |x, y| {
            Rgb([(x * 7 % 256) as u8, (y * 13 % 256) as u8, (((x / 8 + y / 8) % 2) * 255) as u8])
        })
    }

    #[test]
    fn identity_map_reproduces_the_image() {
        let src = checker(40, 30);
        let size = ImageSize::new(40, 30);
        let (mx, my): (Vec<f32>, Vec<f32>) = (0..30).flat_map(|y| (0..40).map(move |x| (x as f32, y as f32))).unzip();
        let table = RemapTable::from_maps(size, mx, my).unwrap();
        for interp in [Interpolation::OpenCvLinear, Interpolation::Bilinear, Interpolation::Nearest] {
            assert_eq!(table.apply(&src, interp).unwrap(), src, "{interp:?}");
        }
    }

    #[test]
    fn half_pixel_shift_averages_and_border_blends_to_zero() {
        let src = RgbImage::from_pixel(4, 1, Rgb([100, 200, 50]));
        let size = ImageSize::new(2, 1);
        let table = RemapTable::from_maps(size, vec![0.5, 3.5], vec![0.0, 0.0]).unwrap();
        let out = table.apply(&src, Interpolation::OpenCvLinear).unwrap();
        assert_eq!(out.get_pixel(0, 0), &Rgb([100, 200, 50]));
        // At x = 3.5 the right tap is outside: half the value.
        assert_eq!(out.get_pixel(1, 0), &Rgb([50, 100, 25]));
    }

    #[test]
    fn invalid_entries_and_size_mismatch() {
        let size = ImageSize::new(2, 1);
        let table = RemapTable::from_maps(size, vec![f32::NAN, 1e20], vec![0.0, 0.0]).unwrap();
        let src = checker(4, 4);
        assert_eq!(table.apply(&src, Interpolation::Bilinear).unwrap().as_raw(), &vec![0; 6]);
        assert!(RemapTable::from_maps(size, vec![0.0], vec![0.0]).is_err());
        let prepared = table.prepare(ImageSize::new(5, 5), Interpolation::Nearest);
        assert!(prepared.apply(&src).is_err());
    }

    /// cv2.remap INTER_LINEAR for one pixel, straight from its definition (weights scaled to 2¹⁵).
    fn opencv_reference(src: &RgbImage, x: f32, y: f32) -> [u8; 3] {
        let (ix, iy) = ((x * 32.0).round_ties_even() as i64, (y * 32.0).round_ties_even() as i64);
        let (x0, y0, ax, ay) = (ix >> 5, iy >> 5, (ix & 31) as f64 / 32.0, (iy & 31) as f64 / 32.0);
        let tap = |x: i64, y: i64, c: usize| -> i64 {
            if x < 0 || y < 0 || x >= i64::from(src.width()) || y >= i64::from(src.height()) {
                0
            } else {
                i64::from(src.get_pixel(x as u32, y as u32)[c])
            }
        };
        let w = |v: f64| (v * 32768.0).round() as i64;
        std::array::from_fn(|c| {
            let acc = w((1.0 - ax) * (1.0 - ay)) * tap(x0, y0, c)
                + w(ax * (1.0 - ay)) * tap(x0 + 1, y0, c)
                + w((1.0 - ax) * ay) * tap(x0, y0 + 1, c)
                + w(ax * ay) * tap(x0 + 1, y0 + 1, c);
            ((acc + (1 << 14)) >> 15) as u8
        })
    }

    /// Bilinear interpolation in f64 with a zero border.
    fn float_reference(src: &RgbImage, x: f32, y: f32) -> [f64; 3] {
        let (x, y) = (f64::from(x), f64::from(y));
        let (x0, y0) = (x.floor(), y.floor());
        let (ax, ay) = (x - x0, y - y0);
        let tap = |x: f64, y: f64, c: usize| -> f64 {
            if x < 0.0 || y < 0.0 || x >= f64::from(src.width()) || y >= f64::from(src.height()) {
                0.0
            } else {
                f64::from(src.get_pixel(x as u32, y as u32)[c])
            }
        };
        std::array::from_fn(|c| {
            (1.0 - ay) * ((1.0 - ax) * tap(x0, y0, c) + ax * tap(x0 + 1.0, y0, c))
                + ay * ((1.0 - ax) * tap(x0, y0 + 1.0, c) + ax * tap(x0 + 1.0, y0 + 1.0, c))
        })
    }

    #[test]
    fn vector_and_portable_kernels_match_the_definition_everywhere() {
        // Random maps over and beyond a small noisy source (rim, border, invalid entries, the bottom-right
        // corner where 8-byte reads would overrun), destination widths that leave a tail after 8-pixel steps.
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        // The last case keeps all but 1 % of the taps inside, so that most 8-pixel steps run vectorised.
        let cases =
            [(37, 23, 29, 11, 10), (16, 16, 64, 9, 10), (3, 2, 13, 5, 10), (1, 1, 9, 2, 10), (200, 150, 101, 7, 10)];
        for (sw, sh, dw, dh, edge_rate) in cases.into_iter().chain([(300, 200, 203, 40, 1000)]) {
            let src = RgbImage::from_fn(sw, sh, |_, _| Rgb([next() as u8, next() as u8, next() as u8]));
            let n = (dw * dh) as usize;
            let coordinate = |r: u64, extent: u32| -> f32 {
                match r % edge_rate {
                    0 => f32::NAN,
                    1 => (r >> 8) as f32 % 3.0 - 1.5,
                    2 => extent as f32 - 1.5 + (r >> 8) as f32 % 2.0,
                    _ => ((r >> 8) % (u64::from(extent) * 1000 + 2000)) as f32 / 1000.0 - 1.0,
                }
            };
            let map_x: Vec<f32> = (0..n).map(|_| coordinate(next(), sw)).collect();
            let map_y: Vec<f32> = (0..n).map(|_| coordinate(next(), sh)).collect();
            let table = RemapTable::from_maps(ImageSize::new(dw, dh), map_x.clone(), map_y.clone()).unwrap();
            let run = |interpolation| {
                let prepared = table.prepare(ImageSize::new(sw, sh), interpolation);
                let fast = prepared.apply(&src).unwrap();
                let mut portable = RgbImage::new(dw, dh);
                prepared.apply_into_portable(&src, &mut portable).unwrap();
                assert_eq!(fast, portable, "{interpolation:?} {sw}×{sh} → {dw}×{dh}");
                fast
            };
            let (opencv, bilinear) = (run(Interpolation::OpenCvLinear), run(Interpolation::Bilinear));
            for (i, (x, y)) in map_x.iter().zip(&map_y).enumerate() {
                let valid = x.is_finite() && y.is_finite();
                let at = |image: &RgbImage| image.get_pixel(i as u32 % dw, i as u32 / dw).0;
                let expected = if valid { opencv_reference(&src, *x, *y) } else { [0; 3] };
                assert_eq!(at(&opencv), expected, "{sw}×{sh} pixel {i} at ({x}, {y})");
                // Float bilinear: within one level of the exact float blend (fractions are quantised to 2⁻¹⁶).
                let expected = if valid { float_reference(&src, *x, *y) } else { [0.0; 3] };
                for (got, want) in at(&bilinear).iter().zip(expected) {
                    assert!((f64::from(*got) - want).abs() <= 0.51, "{sw}×{sh} pixel {i}: {got} vs {want}");
                }
            }
        }
    }

    #[test]
    fn trihands_and_opencv_maps_agree_inside_the_field_of_view() {
        let kb =
            KannalaBrandt::new(300.0, 301.0, 319.5, 239.5, [0.02, -0.01, 0.003, -0.0005], ImageSize::new(640, 480))
                .unwrap();
        let target = Pinhole::centered(200.0, 200.0, ImageSize::new(320, 240)).unwrap();
        let ours = RemapTable::build(&kb, &target, &Rotation3::identity());
        let ocv = RemapTable::opencv_fisheye(
            &Matrix3::new(300.0, 0.0, 319.5, 0.0, 301.0, 239.5, 0.0, 0.0, 1.0),
            kb.distortion(),
            &Matrix3::identity(),
            &target.k_matrix(),
            target.size,
        )
        .unwrap();
        let max = ours.map_x().iter().zip(ocv.map_x()).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        assert!(max < 1e-3, "{max}");
    }
}
