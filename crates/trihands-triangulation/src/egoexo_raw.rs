//! A raw Ego-Exo4D take assembled from its calibration files and a 2-D detector's keypoints — the input of the
//! paper's own pipeline (it triangulates its detector's keypoints on the raw fisheye frames through the full
//! camera models, not the sparse annotations on undistorted frames that [`crate::io`] also reads).
//!
//! # The take directory
//! A directory with `egoexo_take.json` ([`RawTakeSpec`]; every path relative to the directory):
//! ```json
//! {"name": "georgiatech_cooking_01_01_2",
//!  "ego": "aria01",
//!  "gopro_calibs": "trajectory/gopro_calibs.csv",
//!  "trajectory": "trajectory/closed_loop_trajectory.csv",
//!  "aria_calibration": "trajectory/online_calibration.jsonl",
//!  "timesync": "timesync.csv", "timesync_start_idx": 1234, "timesync_end_idx": 5678,
//!  "keypoints": "keypoints.jsonl",
//!  "image_sizes": {"aria01": [1408, 1408], "cam01": [3840, 2160]},
//!  "ego_orientation": "upright"}
//! ```
//! `name`, `timesync` and `timesync_start_idx` are required (the last is the take's value in `takes.json`: no
//! default is safe, a wrong one shifts every ego pose); the others default to the values shown (`image_sizes` to
//! each calibration's own size, the Aria RGB camera to 1408²), `timesync_end_idx` to the end of the file.
//!
//! * **Exo cameras**: the rows of `gopro_calibs.csv` (cameras.md §4.2). By default (`exo_quality: "good_only"`)
//!   a row whose `quality` is written and is not 1 (0 bad, −1 unknown) is left out, as the Ego-Exo4D tutorials
//!   do; `"any"` keeps all. A file **without** a `quality` column (projectaria-tools' own test file has none)
//!   rates no camera, so every row is kept — check such a file's cameras yourself. The keypoints of a camera
//!   without a usable row are skipped. A row's pose holds for the frames in its
//!   `start_frame_idx..=end_frame_idx` (take frames); outside every row of a camera, that camera has no pose and
//!   does not take part. The KB4 intrinsics are fitted to the camera's `image_sizes` entry (a uniform scale,
//!   e.g. 4K → the 448-px downscaled videos).
//! * **Ego camera**: the `camera-rgb` entry of the Aria calibration — an MPS `online_calibration.jsonl` (the line
//!   nearest each frame's time) or a factory device calibration `.json` — rescaled from the factory 2880² to
//!   1408² when needed. The frame-aligned Aria videos are **upright** (the raw image turned 90° clockwise), so by
//!   default (`ego_orientation: "upright"`) the keypoints are taken to be on upright frames and the calibration is
//!   turned to match (`AriaCameraCalibration::rotated_cw90`); `"raw"` uses it as is.
//! * **Take timing** (Ego-Exo4D docs, "Takes" → "Take-Timing Information"): `takes.json`'s
//!   `timesync_start_idx` and `timesync_end_idx` bound the take *exclusively*: its frames are the data rows
//!   `timesync_start_idx + 1 ..= timesync_end_idx − 1` of the capture's `timesync.csv` (rows counted from 0 after the
//!   header, as pandas `iloc` does), so take frame f is row `timesync_start_idx + 1 + f` and the take has
//!   `timesync_end_idx − timesync_start_idx − 1` frames (Ego4d's own feature extraction counts them so).
//! * **Ego pose per frame**: the take frame's row of `timesync.csv`; its column `<ego>_214-1_capture_timestamp_ns` (or `timesync_column`) is the device time of the RGB frame. The
//!   `closed_loop_trajectory.csv` sample nearest that time (within `max_pose_gap_us`, default 1,000 µs: the
//!   trajectory is 1 kHz) gives `world_from_device`, and `world_from_camera = world_from_device ·
//!   device_from_camera` (cameras.md §4.3). A frame without a time or without a close sample has no ego pose:
//!   its hands are dropped as `ego_pose_missing`, not an error.
//! * **Keypoints**: a trihands `keypoints.jsonl` (see [`crate::io`]) in raw pixels of the frames the detector
//!   saw (camera names: the ego name and the `cam_uid`s).

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};

use serde::Deserialize;
use trihands_geometry::calib::aria::{read_device_calibration, read_online_calibrations};
use trihands_geometry::calib::gopro::read_gopro_calibs;
use trihands_geometry::calib::{
    AriaCameraCalibration, AriaOnlineCalibration, ClosedLoopTrajectory, GoProCalibration, fit_to_image_size,
};
use trihands_geometry::{AnyCamera, ImageSize, Pose};

use crate::error::{Result, TriangulationError};
use crate::io::read_keypoint_lines;
use crate::take::{Take, TakeCamera, TakeFrame};

/// The file that marks a raw Ego-Exo4D take directory.
pub const RAW_TAKE_FILE: &str = "egoexo_take.json";

/// The label of the Aria RGB camera in Aria calibrations.
const RGB_LABEL: &str = "camera-rgb";

/// Which image orientation the ego keypoints are in.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EgoOrientation {
    /// The frame-aligned videos' upright view (raw turned 90° clockwise).
    #[default]
    Upright,
    /// The sensor's raw orientation (the calibration's).
    Raw,
}

/// Which `gopro_calibs.csv` rows are used.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ExoQuality {
    /// Rows with `quality == 1` (as the Ego-Exo4D tutorials do), or every row of a file without a `quality`
    /// column (it rates nothing).
    #[default]
    GoodOnly,
    /// Every row.
    Any,
}

/// `egoexo_take.json` (see the module docs).
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawTakeSpec {
    /// Take name (output file names).
    pub name: String,
    /// The ego camera's name (default `aria01`).
    #[serde(default = "default_ego")]
    pub ego: String,
    /// Exo calibrations.
    #[serde(default = "default_gopro")]
    pub gopro_calibs: PathBuf,
    /// MPS device trajectory.
    #[serde(default = "default_trajectory")]
    pub trajectory: PathBuf,
    /// Aria calibration: `online_calibration.jsonl` or a device calibration `.json`.
    #[serde(default = "default_aria")]
    pub aria_calibration: PathBuf,
    /// The capture's `timesync.csv`.
    pub timesync: PathBuf,
    /// `takes.json` → `timesync_start_idx`: the data row of `timesync.csv` just *before* take frame 0.
    pub timesync_start_idx: usize,
    /// `takes.json` → `timesync_end_idx`: the data row just *after* the take's last frame (default: none, every row
    /// to the end of the file is a take frame).
    #[serde(default)]
    pub timesync_end_idx: Option<usize>,
    /// Column with the RGB frame's device time in ns (default `<ego>_214-1_capture_timestamp_ns`).
    #[serde(default)]
    pub timesync_column: Option<String>,
    /// The detector's keypoints.
    #[serde(default = "default_keypoints")]
    pub keypoints: PathBuf,
    /// Size of the frames the keypoints were detected on, per camera.
    #[serde(default)]
    pub image_sizes: BTreeMap<String, [u32; 2]>,
    /// Orientation of the ego keypoints.
    #[serde(default)]
    pub ego_orientation: EgoOrientation,
    /// Which exo rows are used.
    #[serde(default)]
    pub exo_quality: ExoQuality,
    /// Largest gap between a frame's time and its trajectory sample (µs).
    #[serde(default = "default_gap")]
    pub max_pose_gap_us: i64,
}

fn default_ego() -> String {
    "aria01".into()
}
fn default_gopro() -> PathBuf {
    "trajectory/gopro_calibs.csv".into()
}
fn default_trajectory() -> PathBuf {
    "trajectory/closed_loop_trajectory.csv".into()
}
fn default_aria() -> PathBuf {
    "trajectory/online_calibration.jsonl".into()
}
fn default_keypoints() -> PathBuf {
    "keypoints.jsonl".into()
}
fn default_gap() -> i64 {
    1_000
}

/// Whether `dir` is a raw Ego-Exo4D take directory (has [`RAW_TAKE_FILE`]).
pub fn is_raw_take(dir: &Path) -> bool {
    dir.join(RAW_TAKE_FILE).is_file()
}

/// The Aria RGB calibration over time, already fitted to the keypoints' frame size and orientation (once per
/// entry, not per frame): one entry per online-calibration line (its device time, µs), or the single factory
/// one. Never empty.
struct AriaRgb(Vec<(i64, AriaCameraCalibration)>);

impl AriaRgb {
    fn read(path: &Path, size: ImageSize, orientation: EgoOrientation) -> Result<Self> {
        let missing = || TriangulationError::MissingCalibration { path: path.to_owned(), camera: RGB_LABEL.into() };
        let mut entries = if path.extension().is_some_and(|e| e == "jsonl") {
            let lines: Vec<AriaOnlineCalibration> = read_online_calibrations(path)?;
            let mut out = Vec::with_capacity(lines.len());
            for (i, line) in lines.iter().enumerate() {
                let cal = line.camera(RGB_LABEL).ok_or_else(|| {
                    TriangulationError::parse(path, format!("line {}", i + 1), format!("no {RGB_LABEL} entry"))
                })?;
                out.push((line.tracking_timestamp_us, cal.clone()));
            }
            out
        } else {
            read_device_calibration(path)?.into_iter().filter(|c| c.label == RGB_LABEL).map(|c| (0, c)).collect()
        };
        if entries.is_empty() {
            return Err(missing());
        }
        entries.sort_by_key(|(t, _)| *t);
        let oriented = entries
            .into_iter()
            .map(|(t, cal)| ego_calibration(&cal, size, orientation).map(|c| (t, c)))
            .collect::<Result<_>>()?;
        Ok(Self(oriented))
    }

    /// The calibration in force at device time `t_us` (the nearest entry).
    fn at(&self, t_us: i64) -> &AriaCameraCalibration {
        let i = self.0.partition_point(|(t, _)| *t < t_us);
        let before = i.checked_sub(1).and_then(|k| self.0.get(k));
        let pick = match (before, self.0.get(i)) {
            (Some(a), Some(b)) if t_us - a.0 > b.0 - t_us => b,
            (Some(a), _) => a,
            (None, Some(b)) => b,
            (None, None) => &self.0[0],
        };
        &pick.1
    }
}

/// Fits and orients the RGB calibration for the keypoints' frames.
fn ego_calibration(
    cal: &AriaCameraCalibration,
    size: ImageSize,
    orientation: EgoOrientation,
) -> Result<AriaCameraCalibration> {
    // The size is given in the keypoints' orientation; fit in the raw one, then turn.
    let raw_size = match orientation {
        EgoOrientation::Upright => ImageSize::new(size.height, size.width),
        EgoOrientation::Raw => size,
    };
    let fitted = AriaCameraCalibration { camera: fit_to_image_size(&cal.camera, raw_size)?, ..cal.clone() };
    Ok(match orientation {
        EgoOrientation::Upright => fitted.rotated_cw90()?,
        EgoOrientation::Raw => fitted,
    })
}

/// The data rows of `timesync.csv` that are the take's frames (see the module docs: both bounds exclusive).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct TakeRows {
    /// Row of take frame 0.
    first: usize,
    /// Row just past the last frame, if bounded.
    end: Option<usize>,
}

impl TakeRows {
    fn new(path: &Path, start_idx: usize, end_idx: Option<usize>) -> Result<Self> {
        if let Some(end) = end_idx
            && end <= start_idx
        {
            return Err(TriangulationError::parse(
                path,
                "timesync_end_idx",
                format!("{end} is not after timesync_start_idx {start_idx}"),
            ));
        }
        Ok(Self { first: start_idx + 1, end: end_idx })
    }
}

/// Reads the RGB device times (ns) of the take's frames from `timesync.csv`: entry f is data row `rows.first + f`.
fn read_timesync(path: &Path, column: &str, rows: TakeRows) -> Result<Vec<Option<i64>>> {
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(true)
        .from_path(path)
        .map_err(|e| TriangulationError::parse(path, "header", e))?;
    let headers = reader.headers().map_err(|e| TriangulationError::parse(path, "header", e))?.clone();
    let col = headers.iter().position(|h| h.trim() == column).ok_or_else(|| {
        TriangulationError::parse(path, "header", format!("no column {column:?} (columns: {})", headers.len()))
    })?;
    let mut out = Vec::new();
    for (i, record) in reader.records().enumerate() {
        if rows.end.is_some_and(|end| i >= end) {
            break;
        }
        let line = i + 2;
        let record = record.map_err(|e| TriangulationError::parse(path, format!("line {line}"), e))?;
        if i < rows.first {
            continue;
        }
        let cell = record.get(col).unwrap_or("").trim();
        // Empty or NaN cells: the camera has no frame there.
        let value = if cell.is_empty() || cell.eq_ignore_ascii_case("nan") {
            None
        } else {
            let v: f64 = cell.parse().map_err(|e| {
                TriangulationError::parse(path, format!("line {line}"), format!("{column} = {cell:?}: {e}"))
            })?;
            v.is_finite().then_some(v.round() as i64)
        };
        out.push(value);
    }
    // A bounded take whose rows are not all in the file: the file is not the capture's.
    if let Some(end) = rows.end
        && out.len() != end - rows.first
    {
        return Err(TriangulationError::FrameCountMismatch {
            path: path.to_owned(),
            what: format!("data rows {}..{end} (the take's frames)", rows.first),
            expected: end - rows.first,
            found: out.len(),
        });
    }
    Ok(out)
}

/// One exo camera's rows, all with the same intrinsics.
struct ExoCamera {
    name: String,
    camera: AnyCamera,
    rows: Vec<GoProCalibration>,
}

/// The used exo cameras, and the names of those whose every row was left out (their keypoints are skipped).
fn exo_cameras(path: &Path, spec: &RawTakeSpec) -> Result<(Vec<ExoCamera>, Vec<String>)> {
    let mut by_name: BTreeMap<String, Vec<GoProCalibration>> = BTreeMap::new();
    let mut left_out = Vec::new();
    for row in read_gopro_calibs(path)? {
        if spec.exo_quality == ExoQuality::Any || !row.is_marked_not_good() {
            by_name.entry(row.cam_uid.clone()).or_default().push(row);
        } else {
            left_out.push(row.cam_uid);
        }
    }
    left_out.retain(|name| !by_name.contains_key(name));
    let mut out = Vec::with_capacity(by_name.len());
    for (name, rows) in by_name {
        if rows.iter().any(|r| r.camera != rows[0].camera) {
            return Err(TriangulationError::parse(path, &name, "rows of one camera have different intrinsics"));
        }
        let native = AnyCamera::from(rows[0].camera.clone());
        let camera = match spec.image_sizes.get(&name) {
            Some(&[w, h]) => fit_to_image_size(&native, ImageSize::new(w, h))?,
            None => native,
        };
        out.push(ExoCamera { name, camera, rows });
    }
    Ok((out, left_out))
}

/// Reads a raw Ego-Exo4D take directory (see the module docs).
pub fn read_raw_take(dir: &Path) -> Result<Take> {
    let spec_path = dir.join(RAW_TAKE_FILE);
    let text = fs::read_to_string(&spec_path).map_err(|e| TriangulationError::io(&spec_path, e))?;
    let spec: RawTakeSpec = serde_json::from_str(&text)
        .map_err(|e| TriangulationError::parse(&spec_path, format!("line {}", e.line()), e))?;
    if spec.max_pose_gap_us < 0 {
        return Err(TriangulationError::parse(&spec_path, "max_pose_gap_us", "must be ≥ 0"));
    }
    let at = |p: &Path| dir.join(p);

    let (exo, left_out) = exo_cameras(&at(&spec.gopro_calibs), &spec)?;
    if exo.iter().any(|e| e.name == spec.ego) {
        return Err(TriangulationError::parse(
            at(&spec.gopro_calibs),
            &spec.ego,
            "an exo camera has the ego camera's name",
        ));
    }
    let trajectory = ClosedLoopTrajectory::read(&at(&spec.trajectory))?;
    let column = spec.timesync_column.clone().unwrap_or_else(|| format!("{}_214-1_capture_timestamp_ns", spec.ego));
    let rows = TakeRows::new(&spec_path, spec.timesync_start_idx, spec.timesync_end_idx)?;
    let times_ns = read_timesync(&at(&spec.timesync), &column, rows)?;

    let ego_size = match spec.image_sizes.get(&spec.ego) {
        Some(&[w, h]) => ImageSize::new(w, h),
        None => ImageSize::new(1408, 1408),
    };
    let aria = AriaRgb::read(&at(&spec.aria_calibration), ego_size, spec.ego_orientation)?;
    // The RGB intrinsics are the factory ones in every online line, so the model of the first frame's line is
    // the take's; its device_from_camera is looked up per frame.
    let first_time_us = times_ns.iter().flatten().next().map_or(0, |t| t.div_euclid(1000));
    let ego_model = aria.at(first_time_us).camera.clone();

    let mut cameras = vec![TakeCamera { name: spec.ego.clone(), camera: ego_model, world_from_camera: None }];
    for e in &exo {
        // A camera with one row that covers every frame has a static pose; otherwise poses are per frame.
        let static_pose = match e.rows.as_slice() {
            [r] if r.start_frame.is_none() && r.end_frame.is_none() => Some(r.world_from_camera),
            _ => None,
        };
        cameras.push(TakeCamera { name: e.name.clone(), camera: e.camera.clone(), world_from_camera: static_pose });
    }
    let n = cameras.len();
    let index_of = |name: &str| cameras.iter().position(|c| c.name == name);
    let kp_path = at(&spec.keypoints);
    let keypoints = read_keypoint_lines(&kp_path, &index_of, n, &left_out)?;
    if let Some((&last, _)) = keypoints.last_key_value()
        && last as usize >= times_ns.len()
    {
        return Err(TriangulationError::FrameCountMismatch {
            path: at(&spec.timesync),
            what: format!("take rows from {} vs the last keypoint frame {last} of {}", rows.first, kp_path.display()),
            expected: last as usize + 1,
            found: times_ns.len(),
        });
    }

    let mut frames = Vec::with_capacity(keypoints.len());
    for (frame, hands) in keypoints {
        let mut poses: Vec<Option<Pose>> = vec![None; n];
        let time_us = times_ns.get(frame as usize).copied().flatten().map(|t| t.div_euclid(1000));
        if let Some(t) = time_us
            && let Some(sample) = trajectory.nearest_within(t, spec.max_pose_gap_us)
        {
            poses[0] = Some(aria.at(t).world_from_camera(&sample.world_from_device));
        }
        for (k, e) in exo.iter().enumerate() {
            if cameras[k + 1].world_from_camera.is_none() {
                poses[k + 1] = e.rows.iter().find(|r| r.covers_frame(frame as i64)).map(|r| r.world_from_camera);
            }
        }
        frames.push(TakeFrame { frame, world_from_camera: poses, hands });
    }
    Ok(Take { name: spec.name, cameras, ego: 0, frames })
}
