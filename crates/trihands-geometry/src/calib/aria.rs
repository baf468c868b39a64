//! Project Aria camera calibrations: MPS `online_calibration.jsonl` and the factory device calibration JSON
//! (projectaria_tools `SensorCalibrationJson`, `OnlineCalibrationsReader`; cameras.md §3.4, §4.4).
//!
//! Each camera entry has `Label`, `SerialNumber`, `Projection {Name, Params}`,
//! `T_Device_Camera {Translation [x,y,z], UnitQuaternion [w, [x,y,z]]}` and `TimeOffsetSec_Device_Camera`.
//!
//! # Models
//! | `Projection.Name` | Params | trihands model |
//! |---|---|---|
//! | `FisheyeRadTanThinPrism` | 15: f, cx, cy, k0..k5, p0, p1, s0..s3 | [`Fisheye624`] |
//! | `Fisheye62` | 11: f, cx, cy, k0..k5, p0, p1 (no thin prism) | [`Fisheye624`] with s0..s3 = 0 |
//! | `KannalaBrandtK3` | 8: fx, fy, cx, cy, k0..k3 | [`KannalaBrandt`] |
//! | `Linear` | 4: fx, fy, cx, cy | [`Pinhole`] |
//!
//! Any other name is `UnknownModel`; a wrong number of parameters is a `Parse` error. Only Fisheye624
//! carries Aria's `max_solid_angle` / `valid_radius`; a `KannalaBrandtK3` camera is bounded by its own
//! polynomial fold and 90° instead (the eye-tracking cameras' 0.75 rad limit is not kept).
//!
//! # Image size and validity
//! In this order: the line's `ImageSizes[i]` (online calibration ≥ v1.1.0), the entry's
//! `ConfigData {ImageWidth, ImageHeight, MaxSolidAngle, ValidRadius}`, the default configuration by label
//! ([`default_config`]). As in the MPS reader, `ImageSizes` replaces only the size: the RGB camera keeps the
//! default valid radius of 1415 px at 1408² (cameras.md §3.4 quirk; that circle removes nothing there).
//! With an explicit size, an unknown label gets no angle limit beyond 90° and no valid radius; without
//! one it is an error (as in projectaria_tools).
//!
//! # Legacy online format
//! Files written before June 2023 store the timestamps as strings and `CameraCalibrations` as a
//! Python-literal string; like projectaria_tools, `True`/`False`/`'` are fixed up and the string parsed.
//!
//! Missing `SerialNumber` reads as `""`, missing `TimeOffsetSec_Device_Camera` as 0.

use std::f64::consts::FRAC_PI_2;
use std::path::Path;

use nalgebra::{Isometry3, Translation3};
use serde_json::Value;

use crate::camera::{
    AnyCamera, Fisheye624, ImageSize, KannalaBrandt, Pinhole, rotate_fisheye624_cw90, rotate_pinhole_cw90,
};
use crate::error::{GeometryError, Result};
use crate::rotation::quat_from_wxyz;
use crate::transform::Pose;

/// One camera of an Aria calibration.
#[derive(Clone, Debug, PartialEq)]
pub struct AriaCameraCalibration {
    /// `camera-rgb`, `camera-slam-left`, `camera-slam-right`, `camera-et-left`, `camera-et-right`.
    pub label: String,
    /// The sensor's serial number.
    pub serial_number: String,
    /// The intrinsics at the image size of the file (see the module docs).
    pub camera: AnyCamera,
    /// Camera → device (T_Device_Camera); the device frame is `camera-slam-left`'s.
    pub device_from_camera: Pose,
    /// `TimeOffsetSec_Device_Camera` (s).
    pub time_offset_secs: f64,
}

impl AriaCameraCalibration {
    /// `world_from_camera = world_from_device · device_from_camera` (cameras.md §4.3).
    pub fn world_from_camera(&self, world_from_device: &Pose) -> Pose {
        world_from_device * self.device_from_camera
    }

    /// Aria's `rescale(new_size, scale, offset)` (see [`super::rescale_camera`]); the VRS RGB stream is
    /// `rescaled(ImageSize::new(1408, 1408), 0.5, [32.0, 32.0])` of the 2880² factory calibration.
    pub fn rescaled(&self, new_size: ImageSize, scale: f64, offset: [f64; 2]) -> Result<Self> {
        Ok(Self { camera: super::rescale_camera(&self.camera, new_size, scale, offset)?, ..self.clone() })
    }

    /// The calibration of the image turned 90° clockwise (`rotate_camera_calib_cw90deg`: the upright view of
    /// the sideways-mounted RGB sensor): new intrinsics and `device_from_camera · Rz(−π/2)`. Supports
    /// Fisheye624 and pinhole, like projectaria_tools.
    pub fn rotated_cw90(&self) -> Result<Self> {
        let (camera, camera_from_rotated) = match &self.camera {
            AnyCamera::Fisheye624(f) => rotate_fisheye624_cw90(f).map(|(c, r)| (AnyCamera::from(c), r))?,
            AnyCamera::Pinhole(p) => rotate_pinhole_cw90(p).map(|(c, r)| (AnyCamera::from(c), r))?,
            other => {
                return Err(GeometryError::InvalidCamera(format!(
                    "the 90° turn supports fisheye624 and pinhole calibrations, not {}",
                    other.model_name()
                )));
            }
        };
        let device_from_camera =
            self.device_from_camera * Isometry3::from_parts(Translation3::identity(), camera_from_rotated.into());
        Ok(Self { camera, device_from_camera, ..self.clone() })
    }
}

/// One line of `online_calibration.jsonl`.
#[derive(Clone, Debug, PartialEq)]
pub struct AriaOnlineCalibration {
    /// Device time of the estimate (µs).
    pub tracking_timestamp_us: i64,
    /// UTC time (ns), −1 when unknown.
    pub utc_timestamp_ns: i64,
    /// The cameras, in file order.
    pub cameras: Vec<AriaCameraCalibration>,
}

impl AriaOnlineCalibration {
    /// The camera with this label.
    pub fn camera(&self, label: &str) -> Option<&AriaCameraCalibration> {
        self.cameras.iter().find(|c| c.label == label)
    }
}

/// The Aria RGB intrinsics of the MPS sample's online calibration at 1408² (projectaria_tools
/// `data/gen1/mps_sample/trajectory/online_calibration_v1_1_0.jsonl`, cameras.md §4.1), in Aria's parameter
/// order f, cx, cy, k0..k5, p0, p1, s0..s3.
pub const MPS_SAMPLE_RGB_1408_PARAMS: [f64; 15] = [
    609.099, 714.494, 705.405, 0.41535, -0.46661, 0.03941, 1.30498, -1.76827, 0.65260, 7.80e-5, 6.02e-4, -1.115e-3,
    6.17e-4, -2.339e-3, 1.661e-3,
];

/// A real Ego-Exo4D ego camera for examples, demos and tests: [`MPS_SAMPLE_RGB_1408_PARAMS`] at 1408² in raw
/// orientation, with the RGB default limits rescaled as the VRS data provider does (1.0 rad, valid radius
/// 1415 · 0.5 = 707.5 px).
pub fn mps_sample_rgb_1408() -> Result<Fisheye624> {
    Fisheye624::new(MPS_SAMPLE_RGB_1408_PARAMS, ImageSize::new(1408, 1408), 1.0, Some(707.5))
}

/// Image size and validity limits of an Aria camera.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AriaCameraConfig {
    /// Full-resolution image size.
    pub size: ImageSize,
    /// Largest valid angle from the optical axis (radians).
    pub max_solid_angle: f64,
    /// Valid circle radius (px) around the principal point, if any.
    pub valid_radius: Option<f64>,
}

/// projectaria_tools' default configuration by label (Gen1, cameras.md §3.4): `camera-rgb` 2880², 1.0 rad,
/// 1415 px; `camera-slam-*` 640×480, 1.4 rad, 330 px; `camera-et-*` 640×480, 0.75 rad, no valid radius.
pub fn default_config(label: &str) -> Option<AriaCameraConfig> {
    let config = |w, h, max_solid_angle, valid_radius| AriaCameraConfig {
        size: ImageSize::new(w, h),
        max_solid_angle,
        valid_radius,
    };
    match label {
        "camera-rgb" => Some(config(2880, 2880, 1.0, Some(1415.0))),
        "camera-slam-left" | "camera-slam-right" => Some(config(640, 480, 1.4, Some(330.0))),
        "camera-et-left" | "camera-et-right" => Some(config(640, 480, 0.75, None)),
        _ => None,
    }
}

/// Reads `online_calibration.jsonl` (one JSON object per non-blank line).
pub fn read_online_calibrations(path: &Path) -> Result<Vec<AriaOnlineCalibration>> {
    let text = read_text(path)?;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line_no = i + 1;
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        out.push(parse_online_line(path, line_no, line)?);
    }
    Ok(out)
}

/// Reads a factory device calibration JSON (its `CameraCalibrations[]`; IMU and other sensors are ignored).
pub fn read_device_calibration(path: &Path) -> Result<Vec<AriaCameraCalibration>> {
    let text = read_text(path)?;
    let doc: Value = serde_json::from_str(&text).map_err(|e| GeometryError::Parse {
        path: path.to_owned(),
        line: e.line(),
        message: format!("invalid JSON: {e}"),
    })?;
    let cameras = doc.get("CameraCalibrations").and_then(Value::as_array).ok_or_else(|| GeometryError::Parse {
        path: path.to_owned(),
        line: 0,
        message: "no CameraCalibrations array".to_owned(),
    })?;
    let lines = entry_lines(&text);
    cameras
        .iter()
        .enumerate()
        .map(|(i, entry)| {
            let line = lines.get(i).copied().unwrap_or(0);
            parse_camera(entry, None).map_err(|fail| fail.into_error(path, line, &record_name(i, entry)))
        })
        .collect()
}

fn read_text(path: &Path) -> Result<String> {
    std::fs::read_to_string(path).map_err(|source| GeometryError::Io { path: path.to_owned(), source })
}

/// The 1-based line of each camera entry's `"Label"` key after the `"CameraCalibrations"` key.
fn entry_lines(text: &str) -> Vec<usize> {
    let Some(start) = text.find("\"CameraCalibrations\"") else {
        return Vec::new();
    };
    let line_of = |offset: usize| text[..offset].bytes().filter(|&b| b == b'\n').count() + 1;
    text[start..].match_indices("\"Label\"").map(|(offset, _)| line_of(start + offset)).collect()
}

fn record_name(index: usize, entry: &Value) -> String {
    match entry.get("Label").and_then(Value::as_str) {
        Some(label) => format!("CameraCalibrations[{index}] ({label})"),
        None => format!("CameraCalibrations[{index}]"),
    }
}

/// Why a record failed: a plain message (→ `Parse`) or a typed error (→ `InRecord`).
enum Fail {
    Message(String),
    Typed(GeometryError),
}

impl From<GeometryError> for Fail {
    fn from(e: GeometryError) -> Self {
        Self::Typed(e)
    }
}

impl Fail {
    fn into_error(self, path: &Path, line: usize, record: &str) -> GeometryError {
        match self {
            Self::Message(m) => GeometryError::Parse { path: path.to_owned(), line, message: format!("{record}: {m}") },
            Self::Typed(e) => {
                GeometryError::InRecord { path: path.to_owned(), line, record: record.to_owned(), error: Box::new(e) }
            }
        }
    }
}

fn msg<T>(m: impl Into<String>) -> std::result::Result<T, Fail> {
    Err(Fail::Message(m.into()))
}

fn field<'a>(obj: &'a Value, key: &str) -> std::result::Result<&'a Value, Fail> {
    match obj.get(key) {
        Some(v) => Ok(v),
        None => msg(format!("missing {key}")),
    }
}

fn number(v: &Value, what: &str) -> std::result::Result<f64, Fail> {
    match v.as_f64() {
        Some(x) if x.is_finite() => Ok(x),
        _ => msg(format!("{what}: expected a finite number, got {v}")),
    }
}

fn numbers(v: &Value, what: &str) -> std::result::Result<Vec<f64>, Fail> {
    let Some(items) = v.as_array() else {
        return msg(format!("{what}: expected an array of numbers, got {v}"));
    };
    items.iter().enumerate().map(|(i, x)| number(x, &format!("{what}[{i}]"))).collect()
}

/// An integer timestamp, also as a string (legacy format).
fn timestamp(doc: &Value, key: &str) -> std::result::Result<i64, Fail> {
    let v = field(doc, key)?;
    let parsed = match v {
        Value::Number(n) => n.as_i64().or_else(|| n.as_f64().and_then(|f| super::parse_integer(&f.to_string()))),
        Value::String(s) => super::parse_integer(s.trim()),
        _ => None,
    };
    match parsed {
        Some(t) => Ok(t),
        None => msg(format!("{key}: expected an integer, got {v}")),
    }
}

fn parse_online_line(path: &Path, line_no: usize, line: &str) -> Result<AriaOnlineCalibration> {
    let parse_error = |message: String| GeometryError::Parse { path: path.to_owned(), line: line_no, message };
    let doc: Value = serde_json::from_str(line).map_err(|e| parse_error(format!("invalid JSON: {e}")))?;
    if !doc.is_object() {
        return Err(parse_error("expected a JSON object".to_owned()));
    }
    let header = |fail: Fail| fail.into_error(path, line_no, "online calibration");
    let tracking_timestamp_us = timestamp(&doc, "tracking_timestamp_us").map_err(header)?;
    let utc_timestamp_ns = timestamp(&doc, "utc_timestamp_ns").map_err(header)?;
    let cameras_value = field(&doc, "CameraCalibrations").map_err(header)?;
    let legacy;
    let cameras_value = match cameras_value {
        Value::String(s) => {
            let fixed = s.replace("True", "true").replace("False", "false").replace('\'', "\"");
            legacy = serde_json::from_str::<Value>(&fixed)
                .map_err(|e| parse_error(format!("CameraCalibrations (legacy string): invalid JSON: {e}")))?;
            &legacy
        }
        other => other,
    };
    let Some(entries) = cameras_value.as_array() else {
        return Err(parse_error("CameraCalibrations: expected an array".to_owned()));
    };
    let sizes = match doc.get("ImageSizes") {
        None | Some(Value::Null) => None,
        Some(v) => Some(image_sizes(v, entries.len()).map_err(header)?),
    };
    let mut cameras = Vec::with_capacity(entries.len());
    for (i, entry) in entries.iter().enumerate() {
        let size = sizes.as_ref().and_then(|s: &Vec<ImageSize>| s.get(i).copied());
        let camera = parse_camera(entry, size).map_err(|f| f.into_error(path, line_no, &record_name(i, entry)))?;
        cameras.push(camera);
    }
    Ok(AriaOnlineCalibration { tracking_timestamp_us, utc_timestamp_ns, cameras })
}

fn image_sizes(v: &Value, count: usize) -> std::result::Result<Vec<ImageSize>, Fail> {
    let Some(items) = v.as_array() else {
        return msg(format!("ImageSizes: expected [[w, h], …], got {v}"));
    };
    if items.len() != count {
        return msg(format!("ImageSizes has {} entries for {count} cameras", items.len()));
    }
    items
        .iter()
        .enumerate()
        .map(|(i, wh)| {
            let dims = numbers(wh, &format!("ImageSizes[{i}]"))?;
            match dims.as_slice() {
                [w, h] => Ok(ImageSize::new(dimension(*w, "ImageSizes width")?, dimension(*h, "ImageSizes height")?)),
                _ => msg(format!("ImageSizes[{i}]: expected [w, h], got {wh}")),
            }
        })
        .collect()
}

fn dimension(v: f64, what: &str) -> std::result::Result<u32, Fail> {
    if v.fract() == 0.0 && v >= 1.0 && v <= f64::from(u32::MAX) {
        Ok(v as u32)
    } else {
        msg(format!("{what}: expected a positive integer, got {v}"))
    }
}

/// The configuration of one camera entry: explicit size > ConfigData > default by label.
fn camera_config(
    entry: &Value,
    label: &str,
    explicit: Option<ImageSize>,
) -> std::result::Result<AriaCameraConfig, Fail> {
    let default = default_config(label);
    let base = |size: ImageSize| AriaCameraConfig {
        size,
        max_solid_angle: default.map_or(FRAC_PI_2, |d| d.max_solid_angle),
        valid_radius: default.and_then(|d| d.valid_radius),
    };
    if let Some(size) = explicit {
        return Ok(base(size));
    }
    if let Some(config) = entry.get("ConfigData").filter(|c| !c.is_null()) {
        let width = dimension(number(field(config, "ImageWidth")?, "ConfigData.ImageWidth")?, "ConfigData.ImageWidth")?;
        let height =
            dimension(number(field(config, "ImageHeight")?, "ConfigData.ImageHeight")?, "ConfigData.ImageHeight")?;
        let mut out = base(ImageSize::new(width, height));
        if let Some(v) = config.get("MaxSolidAngle").filter(|v| !v.is_null()) {
            out.max_solid_angle = number(v, "ConfigData.MaxSolidAngle")?;
        }
        if let Some(v) = config.get("ValidRadius") {
            out.valid_radius = match v {
                Value::Null => None,
                v => Some(number(v, "ConfigData.ValidRadius")?).filter(|&r| r > 0.0),
            };
        }
        return Ok(out);
    }
    match default {
        Some(d) => Ok(d),
        None => msg(format!("unknown camera label {label:?} and no ImageSizes or ConfigData gives its image size")),
    }
}

fn parse_camera(entry: &Value, explicit_size: Option<ImageSize>) -> std::result::Result<AriaCameraCalibration, Fail> {
    if !entry.is_object() {
        return msg("expected a camera object");
    }
    let Some(label) = field(entry, "Label")?.as_str() else {
        return msg("Label: expected a string");
    };
    let serial_number = entry.get("SerialNumber").and_then(Value::as_str).unwrap_or_default().to_owned();
    let projection = field(entry, "Projection")?;
    let Some(name) = field(projection, "Name")?.as_str() else {
        return msg("Projection.Name: expected a string");
    };
    let params = numbers(field(projection, "Params")?, "Projection.Params")?;
    let config = camera_config(entry, label, explicit_size)?;
    let camera = camera_model(name, &params, &config)?;

    let pose = field(entry, "T_Device_Camera")?;
    let translation = numbers(field(pose, "Translation")?, "T_Device_Camera.Translation")?;
    let [tx, ty, tz] = translation.as_slice() else {
        return msg(format!("T_Device_Camera.Translation: expected 3 numbers, got {}", translation.len()));
    };
    let quaternion = field(pose, "UnitQuaternion")?;
    let (w, xyz) = match quaternion.as_array().map(Vec::as_slice) {
        Some([w, xyz]) => {
            (number(w, "T_Device_Camera.UnitQuaternion[0]")?, numbers(xyz, "T_Device_Camera.UnitQuaternion[1]")?)
        }
        _ => return msg(format!("T_Device_Camera.UnitQuaternion: expected [w, [x, y, z]], got {quaternion}")),
    };
    let [x, y, z] = xyz.as_slice() else {
        return msg("T_Device_Camera.UnitQuaternion: expected [w, [x, y, z]]");
    };
    let rotation = quat_from_wxyz([w, *x, *y, *z])?;
    let device_from_camera = Isometry3::from_parts(Translation3::new(*tx, *ty, *tz), rotation);
    let time_offset_secs = match entry.get("TimeOffsetSec_Device_Camera") {
        None | Some(Value::Null) => 0.0,
        Some(v) => number(v, "TimeOffsetSec_Device_Camera")?,
    };
    Ok(AriaCameraCalibration { label: label.to_owned(), serial_number, camera, device_from_camera, time_offset_secs })
}

fn camera_model(name: &str, params: &[f64], config: &AriaCameraConfig) -> std::result::Result<AnyCamera, Fail> {
    let expect = |n: usize| -> std::result::Result<(), Fail> {
        if params.len() == n { Ok(()) } else { msg(format!("{name} needs {n} parameters, got {}", params.len())) }
    };
    let fisheye = |p: [f64; 15]| -> std::result::Result<AnyCamera, Fail> {
        Ok(Fisheye624::new(p, config.size, config.max_solid_angle, config.valid_radius)?.into())
    };
    match name {
        "FisheyeRadTanThinPrism" => {
            expect(15)?;
            let mut p = [0.0; 15];
            p.copy_from_slice(params);
            fisheye(p)
        }
        "Fisheye62" => {
            expect(11)?;
            let mut p = [0.0; 15];
            p[..11].copy_from_slice(params);
            fisheye(p)
        }
        "KannalaBrandtK3" => {
            expect(8)?;
            let k = [params[4], params[5], params[6], params[7]];
            Ok(KannalaBrandt::new(params[0], params[1], params[2], params[3], k, config.size)?.into())
        }
        "Linear" => {
            expect(4)?;
            Ok(Pinhole::new(params[0], params[1], params[2], params[3], config.size)?.into())
        }
        other => Err(Fail::Typed(GeometryError::UnknownModel(other.to_owned()))),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn entry_lines_skip_labels_before_the_camera_array() {
        let text = "{\n \"Imu\": [{\"Label\": \"imu\"}],\n \"CameraCalibrations\": [\n  {\"Label\": \"a\"},\n\n  {\"Label\": \"b\"}\n ]\n}";
        assert_eq!(entry_lines(text), vec![4, 6]);
        assert!(entry_lines("{}").is_empty());
    }

    #[test]
    fn default_configs_follow_projectaria_tools() {
        let rgb = default_config("camera-rgb").unwrap();
        assert_eq!(rgb.size, ImageSize::new(2880, 2880));
        assert_eq!(rgb.valid_radius, Some(1415.0));
        assert_eq!(default_config("camera-et-right").unwrap().valid_radius, None);
        assert_eq!(default_config("camera-slam-left").unwrap().max_solid_angle, 1.4);
        assert!(default_config("camera-depth").is_none());
    }
}
