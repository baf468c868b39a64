//! Readers for the real calibration and trajectory files of Ego-Exo4D / Project Aria MPS
//! (layouts: `../shared/ref/cameras.md` §4.2–§4.4).
//!
//! | File | Reader | Pose it yields |
//! |---|---|---|
//! | `trajectory/gopro_calibs.csv` (exo GoPros) | [`gopro::read_gopro_calibs`] | `world_from_camera` |
//! | `online_calibration.jsonl` (MPS, one object per line) | [`aria::read_online_calibrations`] | `device_from_camera` |
//! | factory device calibration JSON (`CameraCalibrations[]`) | [`aria::read_device_calibration`] | `device_from_camera` |
//! | `closed_loop_trajectory.csv` (MPS SLAM, 1 kHz) | [`trajectory::ClosedLoopTrajectory::read`] | `world_from_device` |
//!
//! [`read_calibration_file`] detects which of the four a file is (the `trihands calib show` command).
//!
//! The readers need the `calib` feature (csv, serde_json); [`fit_to_image_size`], [`rescale_camera`] and
//! [`central_field_of_view`] are part of the core and always available.
//!
//! # Conventions and choices
//! * CSV columns are matched **by header name**, never by position; surrounding whitespace is trimmed, extra
//!   columns are ignored, and every row must have as many fields as the header.
//! * Quaternions: `qx,qy,qz,qw` in the CSV files, `[w, [x, y, z]]` in the JSON files; both are checked to be
//!   unit length within [`crate::rotation::QUATERNION_NORM_TOLERANCE`] and renormalised.
//! * Errors name the file and the 1-based line: [`GeometryError::Parse`] for syntax (a missing column is
//!   reported on line 1, the header), [`GeometryError::InRecord`] wrapping a typed cause
//!   (`UnknownModel`, `NonUnitQuaternion`, `InvalidCamera`) for a record that parses but is not valid.
//!   Non-finite numbers are rejected.
//! * In a multi-line device-calibration JSON the line of a camera entry is the line of its `"Label"` key
//!   (best effort: 0 when it cannot be located); syntax errors carry serde_json's line.

#[cfg(feature = "calib")]
pub mod aria;
#[cfg(feature = "calib")]
mod fields;
#[cfg(feature = "calib")]
mod files;
#[cfg(feature = "calib")]
pub mod gopro;
#[cfg(feature = "calib")]
pub mod trajectory;

use nalgebra::Vector2;

use crate::camera::{AnyCamera, CameraModel, ImageSize, Pinhole};
use crate::error::{GeometryError, Result};

#[cfg(feature = "calib")]
pub use aria::{AriaCameraCalibration, AriaOnlineCalibration};
#[cfg(feature = "calib")]
pub(crate) use fields::{Columns, Row, csv_error, open_csv, parse_integer};
#[cfg(feature = "calib")]
pub use files::{CalibrationFile, CalibrationKind, NamedCamera, detect_kind, read_calibration_file};
#[cfg(feature = "calib")]
pub use gopro::GoProCalibration;
#[cfg(feature = "calib")]
pub use trajectory::{ClosedLoopTrajectory, TrajectorySample};

/// The field of view (radians) across the image centre row and column: the angle between the rays of the
/// outermost *valid* pixels on either side of the centre ((W−1)/2, (H−1)/2), searched from the image
/// edge inwards (the valid circle of an Aria camera can cut off the edge midpoints). `None` along an axis
/// where no pixel on one side unprojects.
pub fn central_field_of_view(camera: &dyn CameraModel) -> (Option<f64>, Option<f64>) {
    let size = camera.image_size();
    let (w, h) = (f64::from(size.width), f64::from(size.height));
    let centre = Vector2::new((w - 1.0) / 2.0, (h - 1.0) / 2.0);
    let half_angle = |direction: Vector2<f64>, reach: f64| -> Option<f64> {
        const STEPS: usize = 512;
        (0..=STEPS).find_map(|i| {
            let pixel = centre + direction * (reach * (STEPS - i) as f64 / STEPS as f64);
            camera.unproject(&pixel).map(|ray| ray.x.hypot(ray.y).atan2(ray.z))
        })
    };
    let span = |a: Option<f64>, b: Option<f64>| Some(a? + b?);
    let (reach_x, reach_y) = (centre.x + 0.5, centre.y + 0.5);
    (
        span(half_angle(Vector2::new(-1.0, 0.0), reach_x), half_angle(Vector2::new(1.0, 0.0), reach_x)),
        span(half_angle(Vector2::new(0.0, -1.0), reach_y), half_angle(Vector2::new(0.0, 1.0), reach_y)),
    )
}

/// The same camera for images of `image_size` (e.g. frames decoded at a lower resolution than the
/// calibration). Equal sizes return a copy. An Aria Fisheye624 calibrated at 2880² and images of 1408² or
/// 704² get the VRS data provider's rescale (scale 0.5 / 0.25 after removing a (32, 32) offset,
/// cameras.md §3.4). Any other change must be a uniform scale s = W'/W with H' = round(s·H): pinhole,
/// Kannala–Brandt and Fisheye624 are rescaled with f ← s·f, c ← s·(c + 0.5) − 0.5. Anything else is an
/// `ImageSize` error.
pub fn fit_to_image_size(camera: &AnyCamera, image_size: ImageSize) -> Result<AnyCamera> {
    let size = camera.image_size();
    if size == image_size {
        return Ok(camera.clone());
    }
    if let AnyCamera::Fisheye624(c) = camera
        && size == ImageSize::new(2880, 2880)
    {
        let aria = match (image_size.width, image_size.height) {
            (1408, 1408) => Some(0.5),
            (704, 704) => Some(0.25),
            _ => None,
        };
        if let Some(scale) = aria {
            return crate::camera::rescale_fisheye624(c, image_size, scale, [32.0, 32.0]).map(AnyCamera::from);
        }
    }
    let scale = f64::from(image_size.width) / f64::from(size.width);
    let expected_height = (f64::from(size.height) * scale).round();
    if size.width == 0 || (expected_height - f64::from(image_size.height)).abs() > 0.5 {
        return Err(GeometryError::ImageSize(format!(
            "the calibration is for {}×{} images, got {}×{} (not a uniform scale)",
            size.width, size.height, image_size.width, image_size.height
        )));
    }
    rescale_camera(camera, image_size, scale, [0.0, 0.0])
}

/// Aria's `CameraCalibration.rescale(new_size, scale, offset)` for any model: c ← c − offset, then
/// f ← s·f and c ← s·(c + 0.5) − 0.5 (pixel centres); distortion unchanged; a Fisheye624 valid radius is
/// scaled too. Brown–Conrady is not supported (`ImageSize` error).
pub fn rescale_camera(camera: &AnyCamera, new_size: ImageSize, scale: f64, offset: [f64; 2]) -> Result<AnyCamera> {
    let shift = |c: f64, o: f64| scale * (c - o + 0.5) - 0.5;
    match camera {
        AnyCamera::Pinhole(p) => {
            Pinhole::new(p.fx * scale, p.fy * scale, shift(p.cx, offset[0]), shift(p.cy, offset[1]), new_size)
                .map(AnyCamera::from)
        }
        AnyCamera::KannalaBrandt(k) => {
            let (fx, fy) = k.focal();
            let (cx, cy) = k.principal_point();
            let (cx, cy) = (shift(cx, offset[0]), shift(cy, offset[1]));
            crate::camera::KannalaBrandt::new(fx * scale, fy * scale, cx, cy, k.distortion(), new_size)
                .map(AnyCamera::from)
        }
        AnyCamera::Fisheye624(f) => crate::camera::rescale_fisheye624(f, new_size, scale, offset).map(AnyCamera::from),
        AnyCamera::BrownConrady(_) => {
            let size = camera.image_size();
            Err(GeometryError::ImageSize(format!(
                "rescaling a Brown–Conrady calibration ({}×{} → {}×{}) is not supported",
                size.width, size.height, new_size.width, new_size.height
            )))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn central_fov_of_a_pinhole_matches_its_edges() {
        let p = Pinhole::centered(500.0, 500.0, ImageSize::new(1000, 600)).unwrap();
        let (h, v) = central_field_of_view(&p);
        let (eh, ev) = p.field_of_view();
        assert!((h.unwrap() - eh).abs() < 1e-12 && (v.unwrap() - ev).abs() < 1e-12);
    }

    #[test]
    fn fit_to_image_size_scales_uniformly_and_rejects_other_shapes() {
        let p = AnyCamera::Pinhole(Pinhole::centered(500.0, 500.0, ImageSize::new(1000, 600)).unwrap());
        let AnyCamera::Pinhole(half) = fit_to_image_size(&p, ImageSize::new(500, 300)).unwrap() else {
            panic!("model changed")
        };
        assert!((half.fx - 250.0).abs() < 1e-12 && (half.cx - 249.5).abs() < 1e-12 && (half.cy - 149.5).abs() < 1e-12);
        assert!(matches!(fit_to_image_size(&p, ImageSize::new(500, 500)), Err(GeometryError::ImageSize(_))));
        assert_eq!(fit_to_image_size(&p, ImageSize::new(1000, 600)).unwrap(), p);
    }
}
