//! Which calibration file a path is, and reading it with the matching reader.

use std::fs::File;
use std::io::{BufRead, BufReader};
use std::path::Path;

use super::{
    AriaCameraCalibration, AriaOnlineCalibration, ClosedLoopTrajectory, GoProCalibration, aria, gopro, trajectory,
};
use crate::camera::AnyCamera;
use crate::error::{GeometryError, Result};
use crate::transform::Pose;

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
