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

pub mod aria;
pub mod gopro;
pub mod trajectory;

use std::collections::HashMap;
use std::fs::File;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};

use nalgebra::Vector2;

use crate::camera::{AnyCamera, CameraModel, ImageSize, Pinhole};
use crate::error::{GeometryError, Result};
use crate::transform::Pose;

pub use aria::{AriaCameraCalibration, AriaOnlineCalibration};
pub use gopro::GoProCalibration;
pub use trajectory::{ClosedLoopTrajectory, TrajectorySample};

/// The kinds of file [`read_calibration_file`] understands.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum CalibrationKind {
    /// Ego-Exo4D `gopro_calibs.csv`.
    GoProCsv,
    /// MPS `online_calibration.jsonl`.
    AriaOnlineJsonl,
    /// Aria factory device calibration JSON.
    AriaDeviceJson,
    /// MPS `closed_loop_trajectory.csv`.
    TrajectoryCsv,
}

impl CalibrationKind {
    /// A short machine-readable name (`gopro_csv`, `aria_online_jsonl`, `aria_device_json`, `trajectory_csv`).
    pub fn name(self) -> &'static str {
        match self {
            Self::GoProCsv => "gopro_csv",
            Self::AriaOnlineJsonl => "aria_online_jsonl",
            Self::AriaDeviceJson => "aria_device_json",
            Self::TrajectoryCsv => "trajectory_csv",
        }
    }

    /// A human-readable description.
    pub fn description(self) -> &'static str {
        match self {
            Self::GoProCsv => "Ego-Exo4D GoPro calibration (gopro_calibs.csv)",
            Self::AriaOnlineJsonl => "Aria MPS online calibration (online_calibration.jsonl)",
            Self::AriaDeviceJson => "Aria factory device calibration (JSON)",
            Self::TrajectoryCsv => "Aria MPS closed-loop trajectory (closed_loop_trajectory.csv)",
        }
    }
}

/// The content of a calibration or trajectory file, whichever kind it is.
#[derive(Clone, Debug)]
pub enum CalibrationFile {
    /// GoPro rows.
    GoPro(Vec<GoProCalibration>),
    /// Online calibrations, one per line.
    AriaOnline(Vec<AriaOnlineCalibration>),
    /// Factory camera calibrations.
    AriaDevice(Vec<AriaCameraCalibration>),
    /// Device poses.
    Trajectory(ClosedLoopTrajectory),
}

/// A camera of a calibration file with its label and pose, whatever the file kind.
#[derive(Clone, Debug)]
pub struct NamedCamera {
    /// `cam_uid` (GoPro) or `Label` (Aria).
    pub label: String,
    /// The intrinsics.
    pub camera: AnyCamera,
    /// The extrinsics, named by [`pose_name`](Self::pose_name).
    pub pose: Pose,
    /// `world_from_camera` (GoPro) or `device_from_camera` (Aria).
    pub pose_name: &'static str,
}

impl CalibrationFile {
    /// The kind of file this came from.
    pub fn kind(&self) -> CalibrationKind {
        match self {
            Self::GoPro(_) => CalibrationKind::GoProCsv,
            Self::AriaOnline(_) => CalibrationKind::AriaOnlineJsonl,
            Self::AriaDevice(_) => CalibrationKind::AriaDeviceJson,
            Self::Trajectory(_) => CalibrationKind::TrajectoryCsv,
        }
    }

    /// The cameras of the file: every GoPro row, every factory camera, or the cameras of the **first**
    /// online calibration (MPS copies the RGB entry from the factory calibration, so it is the same in every
    /// line). A trajectory has none.
    pub fn cameras(&self) -> Vec<NamedCamera> {
        match self {
            Self::GoPro(rows) => rows
                .iter()
                .map(|g| NamedCamera {
                    label: g.cam_uid.clone(),
                    camera: AnyCamera::KannalaBrandt(g.camera.clone()),
                    pose: g.world_from_camera,
                    pose_name: "world_from_camera",
                })
                .collect(),
            Self::AriaOnline(records) => records.first().map(|r| aria_cameras(&r.cameras)).unwrap_or_default(),
            Self::AriaDevice(cams) => aria_cameras(cams),
            Self::Trajectory(_) => Vec::new(),
        }
    }
}

fn aria_cameras(cams: &[AriaCameraCalibration]) -> Vec<NamedCamera> {
    cams.iter()
        .map(|c| NamedCamera {
            label: c.label.clone(),
            camera: c.camera.clone(),
            pose: c.device_from_camera,
            pose_name: "device_from_camera",
        })
        .collect()
}

/// Works out which kind of calibration file `path` is, from its first line (and the `.jsonl` extension):
/// a JSON object whose first line is complete and has `tracking_timestamp_us` (or any `.jsonl` file) is an
/// online calibration, other JSON a device calibration; a CSV header with `intrinsics_type` and `cam_uid`
/// is `gopro_calibs.csv`, one with `tracking_timestamp_us` and `tx_world_device` a trajectory.
pub fn detect_kind(path: &Path) -> Result<CalibrationKind> {
    let file = File::open(path).map_err(|source| GeometryError::Io { path: path.to_owned(), source })?;
    let mut first = String::new();
    BufReader::new(file).read_line(&mut first).map_err(|source| GeometryError::Io { path: path.to_owned(), source })?;
    let trimmed = first.trim_start_matches('\u{feff}').trim();
    if trimmed.starts_with('{') {
        if path.extension().is_some_and(|e| e.eq_ignore_ascii_case("jsonl")) {
            return Ok(CalibrationKind::AriaOnlineJsonl);
        }
        let online = serde_json::from_str::<serde_json::Value>(trimmed)
            .ok()
            .is_some_and(|v| v.get("tracking_timestamp_us").is_some());
        return Ok(if online { CalibrationKind::AriaOnlineJsonl } else { CalibrationKind::AriaDeviceJson });
    }
    let columns: Vec<&str> = trimmed.split(',').map(str::trim).collect();
    let has = |name: &str| columns.contains(&name);
    if has("intrinsics_type") && has("cam_uid") {
        Ok(CalibrationKind::GoProCsv)
    } else if has("tracking_timestamp_us") && has("tx_world_device") {
        Ok(CalibrationKind::TrajectoryCsv)
    } else {
        Err(GeometryError::Parse {
            path: path.to_owned(),
            line: 1,
            message: "not a recognised calibration file (expected gopro_calibs.csv, online_calibration.jsonl, \
                      an Aria device calibration JSON or closed_loop_trajectory.csv)"
                .to_owned(),
        })
    }
}

/// Detects the kind of `path` ([`detect_kind`]) and reads it with the matching reader.
pub fn read_calibration_file(path: &Path) -> Result<CalibrationFile> {
    Ok(match detect_kind(path)? {
        CalibrationKind::GoProCsv => CalibrationFile::GoPro(gopro::read_gopro_calibs(path)?),
        CalibrationKind::AriaOnlineJsonl => CalibrationFile::AriaOnline(aria::read_online_calibrations(path)?),
        CalibrationKind::AriaDeviceJson => CalibrationFile::AriaDevice(aria::read_device_calibration(path)?),
        CalibrationKind::TrajectoryCsv => CalibrationFile::Trajectory(trajectory::ClosedLoopTrajectory::read(path)?),
    })
}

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

// ---------------------------------------------------------------------------------------------------------
// Shared CSV machinery: columns by header name, typed fields with file:line errors.

/// Opens a CSV file with trimmed fields and a header row.
pub(crate) fn open_csv(path: &Path) -> Result<csv::Reader<File>> {
    let file = File::open(path).map_err(|source| GeometryError::Io { path: path.to_owned(), source })?;
    Ok(csv::ReaderBuilder::new().has_headers(true).flexible(true).trim(csv::Trim::All).from_reader(file))
}

/// A csv error as a `Parse` error at its line.
pub(crate) fn csv_error(path: &Path, error: &csv::Error) -> GeometryError {
    let line = error.position().map_or(0, |p| p.line() as usize);
    GeometryError::Parse { path: path.to_owned(), line, message: format!("unreadable CSV: {error}") }
}

/// Column indices by header name.
pub(crate) struct Columns {
    path: PathBuf,
    index: HashMap<String, usize>,
    count: usize,
}

impl Columns {
    /// Reads the header and checks that every `required` column is present (all missing ones are listed).
    pub(crate) fn from_reader(path: &Path, reader: &mut csv::Reader<File>, required: &[&str]) -> Result<Self> {
        let headers = reader.headers().map_err(|e| csv_error(path, &e))?.clone();
        let mut index = HashMap::new();
        for (i, name) in headers.iter().enumerate() {
            index.entry(name.trim_start_matches('\u{feff}').to_owned()).or_insert(i);
        }
        let missing: Vec<&str> = required.iter().copied().filter(|c| !index.contains_key(*c)).collect();
        if !missing.is_empty() {
            return Err(GeometryError::Parse {
                path: path.to_owned(),
                line: 1,
                message: format!("missing column(s) {}", missing.join(", ")),
            });
        }
        Ok(Self { path: path.to_owned(), index, count: headers.len() })
    }

    /// Whether the header has a column.
    pub(crate) fn has(&self, name: &str) -> bool {
        self.index.contains_key(name)
    }

    /// A view of one record, checked to have as many fields as the header.
    pub(crate) fn row<'a>(&'a self, record: &'a csv::StringRecord) -> Result<Row<'a>> {
        let line = record.position().map_or(0, |p| p.line() as usize);
        let row = Row { columns: self, record, line };
        if record.len() != self.count {
            return Err(row.error(format!("row has {} fields, the header has {}", record.len(), self.count)));
        }
        Ok(row)
    }
}

/// One CSV record with typed, named field access.
pub(crate) struct Row<'a> {
    columns: &'a Columns,
    record: &'a csv::StringRecord,
    line: usize,
}

impl Row<'_> {
    /// The 1-based line of the record.
    pub(crate) fn line(&self) -> usize {
        self.line
    }

    /// A `Parse` error on this row.
    pub(crate) fn error(&self, message: String) -> GeometryError {
        GeometryError::Parse { path: self.columns.path.clone(), line: self.line, message }
    }

    /// A typed error on this row, wrapped with file, line and record name.
    pub(crate) fn wrap(&self, record: String, error: GeometryError) -> GeometryError {
        GeometryError::InRecord { path: self.columns.path.clone(), line: self.line, record, error: Box::new(error) }
    }

    /// The raw text of a column (required columns were checked when the header was read).
    pub(crate) fn str(&self, name: &str) -> Result<&str> {
        self.columns
            .index
            .get(name)
            .and_then(|&i| self.record.get(i))
            .ok_or_else(|| self.error(format!("missing field {name}")))
    }

    /// A finite float.
    pub(crate) fn f64(&self, name: &str) -> Result<f64> {
        let text = self.str(name)?;
        match text.parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(v),
            _ => Err(self.error(format!("{name}: expected a finite number, got {text:?}"))),
        }
    }

    /// An integer, also accepted when written as an integral float (`"3.0"`).
    pub(crate) fn i64(&self, name: &str) -> Result<i64> {
        let text = self.str(name)?;
        parse_integer(text).ok_or_else(|| self.error(format!("{name}: expected an integer, got {text:?}")))
    }
}

/// Parses `"42"` or an integral float such as `"42.0"` / `"4.2e1"`.
pub(crate) fn parse_integer(text: &str) -> Option<i64> {
    if let Ok(v) = text.parse::<i64>() {
        return Some(v);
    }
    let f = text.parse::<f64>().ok()?;
    (f.is_finite() && f.fract() == 0.0 && f.abs() < 9.0e15).then_some(f as i64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn integers_accept_integral_floats_only() {
        assert_eq!(parse_integer("-1"), Some(-1));
        assert_eq!(parse_integer("17999.0"), Some(17999));
        assert_eq!(parse_integer("1.5"), None);
        assert_eq!(parse_integer("nan"), None);
        assert_eq!(parse_integer(""), None);
    }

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
