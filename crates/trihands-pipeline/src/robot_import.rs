//! Stage: a LeRobot v2.1 / v3.0 robot dataset → a robot training set (LeRobot v3.0 with `meta/trihands.json`).
//! The source holds either camera-frame TCP poses (`pose_key`, lerobot-tiny's `action` layout) or, with
//! [`JointSpaceImport`], the Piper's joints + gripper (as lerobot's Piper recorders write them), turned into
//! camera-frame TCP poses by forward kinematics ([`crate::joint_space`]). Carried video features are decoded
//! into image columns (lerobot's timestamp rule; needs the `video` feature).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use trihands_dataset::lerobot::LeRobotDataset;
use trihands_dataset::trainset::{BuildConfig, RobotImportConfig, TrainSet, import_robot};
use trihands_geometry::Pose;
use trihands_robot::ArmModel;
use trihands_robot::kinematics::{DEFAULT_TCP_OFFSET_M, ZeroConvention};

use crate::error::{PipelineError, Result};
use crate::joint_space::{JointUnits, add_tcp_column};

/// A joint-space source: which features hold the joints, and the arm model and camera pose their forward
/// kinematics needs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointSpaceImport {
    /// Feature with 6 Piper joints + gripper per frame, commanded (lerobot's Piper recorders' `action`).
    pub joints_key: String,
    /// Feature with the measured joints + gripper (e.g. `observation.state`): its forward kinematics becomes
    /// the proprioceptive state (instead of `state_key`).
    #[serde(default)]
    pub joint_state_key: Option<String>,
    /// A [`crate::pose_file`] with the camera's pose in the arm's `base_link` (metres).
    pub base_from_camera: PathBuf,
    /// The firmware's joint-zero convention the joints were recorded with (no default: a wrong one moves the
    /// flange by up to ~10 mm).
    pub zero: ZeroConvention,
    /// Units of the recorded joint angles.
    #[serde(default)]
    pub units: JointUnits,
    /// TCP offset along the flange z axis (m).
    #[serde(default = "default_tcp_offset")]
    pub tcp_offset_m: f64,
}

fn default_tcp_offset() -> f64 {
    DEFAULT_TCP_OFFSET_M
}

/// Settings of the import-robot stage (every field has a default).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RobotImportStageConfig {
    /// Which features hold the pose, the state and the gripper, and what is copied through.
    pub import: RobotImportConfig,
    /// A joint-space source; its forward kinematics replaces `import.pose_key` (and `import.state_key` when it
    /// names a `joint_state_key`).
    pub joint_space: Option<JointSpaceImport>,
    /// Action space, chunking (its fps is set to the dataset's), normalisation.
    pub build: BuildConfig,
}

/// What [`import_robot_stage`] wrote.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RobotImportReport {
    /// Episodes of the training set.
    pub episodes: usize,
    /// Training samples (frames with a chunk).
    pub samples: usize,
    /// The dataset's frame rate.
    pub fps: u32,
    /// The feature the actions were read from (the derived `<joints_key>.tcp` for a joint-space source).
    pub pose_key: String,
}

/// Imports the robot dataset at `input` into a robot training set in memory.
pub fn import_robot_set(input: &Path, config: &RobotImportStageConfig) -> Result<(TrainSet, RobotImportReport)> {
    let mut source = LeRobotDataset::open(input)?;
    let mut import = config.import.clone();
    if let Some(js) = &config.joint_space {
        if !(js.tcp_offset_m.is_finite() && js.tcp_offset_m.abs() <= 1.0) {
            return Err(PipelineError::InvalidConfig(format!(
                "tcp_offset_m must be within ±1 m, got {}",
                js.tcp_offset_m
            )));
        }
        let base_from_camera = crate::pose_file::read_pose(&js.base_from_camera)?;
        let model = ArmModel::piper(js.zero)?.with_flange_from_tcp(Pose::translation(0.0, 0.0, js.tcp_offset_m));
        import.pose_key = add_tcp_column(&mut source, &js.joints_key, &model, &base_from_camera, js.units)?;
        if let Some(k) = &js.joint_state_key {
            import.state_key = Some(add_tcp_column(&mut source, k, &model, &base_from_camera, js.units)?);
        }
    }
    for key in &import.carry {
        if source.feature(key).is_some_and(|f| f.dtype == "video") {
            source.decode_video_column(key, trihands_dataset::video::DEFAULT_TOLERANCE_S)?;
        }
    }
    let mut build = config.build;
    build.chunk.fps = source.info.fps;
    let set = import_robot(&source, &import, &build)?;
    let report = RobotImportReport {
        episodes: set.dataset.episodes.len(),
        samples: set.len(),
        fps: source.info.fps,
        pose_key: import.pose_key,
    };
    Ok((set, report))
}

/// Imports the robot dataset at `input` and writes the training set to `out` (which must not exist).
pub fn import_robot_stage(input: &Path, config: &RobotImportStageConfig, out: &Path) -> Result<RobotImportReport> {
    let (set, report) = import_robot_set(input, config)?;
    set.write(out)?;
    Ok(report)
}
