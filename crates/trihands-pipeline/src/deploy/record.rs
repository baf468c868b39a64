//! Rollouts as data: every executed step of `robot run --record` as a LeRobot v3.0 dataset with the same
//! columns as the robot demonstrations (`action` and `observation.state` = camera-frame TCP + gripper opening,
//! `observation.gripper`, `observation.images.head` / `.wrist`), so a rollout can be imported as training
//! data; plus the joints (`observation.joints`, `action.joints`: 6 joints + gripper, as sent) and lerobot's
//! episode-end columns `next.done` and `next.success` (true on the last frame of a successful episode).

use std::collections::BTreeMap;
use std::path::Path;

use image::RgbImage;
use trihands_dataset::lerobot::{Column, DatasetBuilder, FeatureInfo, ImageCell, write_v30};
use trihands_geometry::Pose;
use trihands_robot::Joints;
use trihands_sim::robot::{encode_pose_gripper, keys};

use super::ArmFeedback;
use crate::act::RobotFrame;
use crate::error::{PipelineError, Result};

/// One executed step.
#[derive(Clone, Debug)]
pub struct RolloutFrame {
    /// What the policy (or the recorder) saw before the step.
    pub observation: RobotFrame,
    /// The arm's measured state at that observation.
    pub observed: ArmFeedback,
    /// The commanded TCP in the ego camera's frame (the chunk's step, after the deployment filter).
    pub action_camera_from_tcp: Pose,
    /// The joints sent (rad).
    pub action_joints: Joints,
    /// The gripper opening sent (m).
    pub action_gripper_m: f64,
}

/// One episode to write.
#[derive(Clone, Debug)]
pub struct RolloutEpisode {
    /// Task text.
    pub task: String,
    /// The workcell's (or the operator's) verdict.
    pub success: bool,
    /// Its steps.
    pub frames: Vec<RolloutFrame>,
}

fn image_feature(img: &RgbImage) -> FeatureInfo {
    FeatureInfo {
        dtype: "image".into(),
        shape: vec![img.height() as usize, img.width() as usize, 3],
        names: serde_json::json!(["height", "width", "channels"]),
        info: None,
    }
}

fn names(n: &[&str]) -> Vec<String> {
    n.iter().map(|s| s.to_string()).collect()
}

/// Writes the episodes (those with frames) to `out` (which must not exist) as LeRobot v3.0 at `fps`.
pub fn write_rollout_dataset(episodes: &[RolloutEpisode], fps: u32, out: &Path) -> Result<()> {
    let Some(sample) = episodes.iter().flat_map(|e| e.frames.first()).next() else {
        return Err(PipelineError::InvalidConfig("no recorded steps to write".into()));
    };
    if out.exists() {
        return Err(PipelineError::input(out, "exists; rollouts are written to a new folder"));
    }
    let pose = names(&["x", "y", "z", "r00", "r10", "r20", "r01", "r11", "r21", "gripper"]);
    let joints = names(&["joint_1", "joint_2", "joint_3", "joint_4", "joint_5", "joint_6", "gripper"]);
    let with_wrist = sample.observation.wrist.is_some();
    let mut features = vec![
        (keys::ACTION.to_string(), FeatureInfo::float32(&pose)),
        (keys::STATE.to_string(), FeatureInfo::float32(&pose)),
        (keys::GRIPPER.to_string(), FeatureInfo::float32(&names(&["fraction_open"]))),
        ("observation.joints".to_string(), FeatureInfo::float32(&joints)),
        ("action.joints".to_string(), FeatureInfo::float32(&joints)),
        (keys::EGO.to_string(), image_feature(&sample.observation.ego)),
    ];
    if let Some(w) = &sample.observation.wrist {
        features.push((keys::WRIST.to_string(), image_feature(w)));
    }
    let flag = || FeatureInfo { dtype: "bool".into(), shape: vec![1], names: serde_json::Value::Null, info: None };
    features.push(("next.done".into(), flag()));
    features.push(("next.success".into(), flag()));
    let mut builder = DatasetBuilder::new(fps, Some("piper"), features)?;
    for ep in episodes.iter().filter(|e| !e.frames.is_empty()) {
        let n = ep.frames.len();
        let (mut action, mut state, mut gripper, mut q_obs, mut q_act) = (vec![], vec![], vec![], vec![], vec![]);
        let (mut ego, mut wrist) = (Vec::with_capacity(n), Vec::with_capacity(n));
        for (t, f) in ep.frames.iter().enumerate() {
            if f.observation.wrist.is_some() != with_wrist {
                return Err(PipelineError::InvalidConfig(format!("frame {t} of `{}` differs in its cameras", ep.task)));
            }
            action.extend(encode_pose_gripper(&f.action_camera_from_tcp, f.action_gripper_m));
            state.extend(encode_pose_gripper(&f.observation.camera_from_tcp, f.observed.gripper_m));
            gripper.push(f.observation.gripper_fraction.unwrap_or(0.0) as f32);
            q_obs.extend(f.observed.joints.iter().map(|&x| x as f32));
            q_obs.push(f.observed.gripper_m as f32);
            q_act.extend(f.action_joints.iter().map(|&x| x as f32));
            q_act.push(f.action_gripper_m as f32);
            let png = trihands_dataset::image::encode_png;
            ego.push(ImageCell { bytes: png(&f.observation.ego)?, path: format!("ego_{t:06}.png") });
            if let Some(w) = &f.observation.wrist {
                wrist.push(ImageCell { bytes: png(w)?, path: format!("wrist_{t:06}.png") });
            }
        }
        let mut cols = BTreeMap::new();
        cols.insert(keys::ACTION.to_string(), Column::F32 { dim: 10, values: action });
        cols.insert(keys::STATE.to_string(), Column::F32 { dim: 10, values: state });
        cols.insert(keys::GRIPPER.to_string(), Column::F32 { dim: 1, values: gripper });
        cols.insert("observation.joints".into(), Column::F32 { dim: 7, values: q_obs });
        cols.insert("action.joints".into(), Column::F32 { dim: 7, values: q_act });
        cols.insert(keys::EGO.to_string(), Column::Image(ego));
        if with_wrist {
            cols.insert(keys::WRIST.to_string(), Column::Image(wrist));
        }
        let done: Vec<bool> = (0..n).map(|t| t + 1 == n).collect();
        let success: Vec<bool> = done.iter().map(|&d| d && ep.success).collect();
        cols.insert("next.done".into(), Column::Bool { dim: 1, values: done });
        cols.insert("next.success".into(), Column::Bool { dim: 1, values: success });
        builder.add_episode(&ep.task, n, cols)?;
    }
    write_v30(&builder.finish(), out, &[])?;
    Ok(())
}
