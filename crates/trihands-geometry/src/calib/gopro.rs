//! Ego-Exo4D `trajectory/gopro_calibs.csv`: one row per exo GoPro (projectaria_tools
//! `StaticCameraCalibrationReader`, cameras.md §4.2).
//!
//! Columns (by name; order and extra columns do not matter): `cam_uid, graph_uid, tx_world_cam, ty_world_cam,
//! tz_world_cam, qx_world_cam, qy_world_cam, qz_world_cam, qw_world_cam, image_width, image_height,
//! intrinsics_type, intrinsics_0 … intrinsics_7, start_frame_idx, end_frame_idx[, quality]`.
//! * The pose is `world_from_camera` (T_world_cam, metres) in the MPS world frame of `graph_uid`.
//! * `intrinsics_type` must be `KANNALABRANDTK3` (compared case-insensitively); anything else is
//!   `UnknownModel`. `intrinsics_0..7` are fx, fy, cx, cy, k1..k4 at `image_width × image_height`.
//! * `start_frame_idx` / `end_frame_idx` of −1 mean "the whole video" and become `None`; other negative
//!   values, or an end before the start, are errors.
//! * `quality` (1 good, 0 bad, −1 unknown) is optional — projectaria_tools' own test file has no such
//!   column. Without the column it is `None`, which is *not* an explicit −1: a file that never rated its cameras
//!   says nothing against any of them, while a written 0 or −1 is the calibration's own verdict.

use std::path::Path;

use nalgebra::{Isometry3, Translation3};

use super::{Columns, Row, csv_error, open_csv};
use crate::camera::{ImageSize, KannalaBrandt};
use crate::error::{GeometryError, Result};
use crate::rotation::quat_from_xyzw;
use crate::transform::Pose;

/// The only `intrinsics_type` Ego-Exo4D writes.
pub const GOPRO_MODEL_NAME: &str = "KANNALABRANDTK3";

/// The columns every row needs.
pub const REQUIRED_COLUMNS: [&str; 22] = [
    "cam_uid",
    "graph_uid",
    "tx_world_cam",
    "ty_world_cam",
    "tz_world_cam",
    "qx_world_cam",
    "qy_world_cam",
    "qz_world_cam",
    "qw_world_cam",
    "image_width",
    "image_height",
    "intrinsics_type",
    "intrinsics_0",
    "intrinsics_1",
    "intrinsics_2",
    "intrinsics_3",
    "intrinsics_4",
    "intrinsics_5",
    "intrinsics_6",
    "intrinsics_7",
    "start_frame_idx",
    "end_frame_idx",
];

/// One exo camera of `gopro_calibs.csv`.
#[derive(Clone, Debug, PartialEq)]
pub struct GoProCalibration {
    /// Camera id (`cam01`, `gp02`, …).
    pub cam_uid: String,
    /// The MPS map the pose lives in.
    pub graph_uid: String,
    /// Camera → world (T_world_cam).
    pub world_from_camera: Pose,
    /// OpenCV fisheye intrinsics at the calibrated image size.
    pub camera: KannalaBrandt,
    /// First frame the pose holds for (`None`: from the start).
    pub start_frame: Option<i64>,
    /// Last frame the pose holds for (`None`: to the end).
    pub end_frame: Option<i64>,
    /// 1 good, 0 bad, −1 unknown; `None` when the file has no `quality` column.
    pub quality: Option<i32>,
}

impl GoProCalibration {
    /// World → camera, the extrinsics of a projection matrix.
    pub fn camera_from_world(&self) -> Pose {
        self.world_from_camera.inverse()
    }

    /// Whether the row is marked good (`quality == 1`); the Ego-Exo4D tutorials skip the others.
    pub fn is_good(&self) -> bool {
        self.quality == Some(1)
    }

    /// Whether the file rated this row anything but good (an explicit `quality` other than 1). A file without
    /// the column rates nothing, so no row of it is marked.
    pub fn is_marked_not_good(&self) -> bool {
        self.quality.is_some_and(|q| q != 1)
    }

    /// Whether the pose applies to frame `frame` of the video.
    pub fn covers_frame(&self, frame: i64) -> bool {
        self.start_frame.is_none_or(|s| frame >= s) && self.end_frame.is_none_or(|e| frame <= e)
    }
}

/// Reads every row of a `gopro_calibs.csv`.
pub fn read_gopro_calibs(path: &Path) -> Result<Vec<GoProCalibration>> {
    let mut reader = open_csv(path)?;
    let columns = Columns::from_reader(path, &mut reader, &REQUIRED_COLUMNS)?;
    let has_quality = columns.has("quality");
    let mut out = Vec::new();
    let mut record = csv::StringRecord::new();
    while reader.read_record(&mut record).map_err(|e| csv_error(path, &e))? {
        let row = columns.row(&record)?;
        out.push(parse_row(&row, has_quality)?);
    }
    Ok(out)
}

fn parse_row(row: &Row<'_>, has_quality: bool) -> Result<GoProCalibration> {
    let cam_uid = row.str("cam_uid")?.to_owned();
    if cam_uid.is_empty() {
        return Err(row.error("empty cam_uid".to_owned()));
    }
    let record = format!("cam_uid {cam_uid}");
    let graph_uid = row.str("graph_uid")?.to_owned();
    let t = [row.f64("tx_world_cam")?, row.f64("ty_world_cam")?, row.f64("tz_world_cam")?];
    let q = [row.f64("qx_world_cam")?, row.f64("qy_world_cam")?, row.f64("qz_world_cam")?, row.f64("qw_world_cam")?];
    let rotation = quat_from_xyzw(q).map_err(|e| row.wrap(record.clone(), e))?;
    let world_from_camera = Isometry3::from_parts(Translation3::new(t[0], t[1], t[2]), rotation);

    let width = dimension(row, "image_width")?;
    let height = dimension(row, "image_height")?;
    let model = row.str("intrinsics_type")?;
    if !model.eq_ignore_ascii_case(GOPRO_MODEL_NAME) {
        return Err(row.wrap(record, GeometryError::UnknownModel(model.to_owned())));
    }
    let mut intrinsics = [0.0; 8];
    for (i, v) in intrinsics.iter_mut().enumerate() {
        *v = row.f64(&format!("intrinsics_{i}"))?;
    }
    let [fx, fy, cx, cy, k1, k2, k3, k4] = intrinsics;
    let camera = KannalaBrandt::new(fx, fy, cx, cy, [k1, k2, k3, k4], ImageSize::new(width, height))
        .map_err(|e| row.wrap(record.clone(), e))?;

    let start_frame = frame_index(row, "start_frame_idx")?;
    let end_frame = frame_index(row, "end_frame_idx")?;
    if let (Some(s), Some(e)) = (start_frame, end_frame)
        && e < s
    {
        return Err(row.error(format!("end_frame_idx {e} is before start_frame_idx {s}")));
    }
    let quality = if has_quality {
        let q = row.i64("quality")?;
        Some(i32::try_from(q).map_err(|_| row.error(format!("quality {q} out of range")))?)
    } else {
        None
    };
    Ok(GoProCalibration { cam_uid, graph_uid, world_from_camera, camera, start_frame, end_frame, quality })
}

fn dimension(row: &Row<'_>, name: &str) -> Result<u32> {
    let v = row.i64(name)?;
    u32::try_from(v)
        .ok()
        .filter(|&d| d > 0)
        .ok_or_else(|| row.error(format!("{name}: expected a positive size, got {v}")))
}

fn frame_index(row: &Row<'_>, name: &str) -> Result<Option<i64>> {
    match row.i64(name)? {
        -1 => Ok(None),
        v if v >= 0 => Ok(Some(v)),
        v => Err(row.error(format!("{name}: expected −1 or a frame index ≥ 0, got {v}"))),
    }
}
