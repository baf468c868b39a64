//! Joint-space robot datasets: a LeRobot dataset whose frames hold the Piper's 6 joints and the gripper (as
//! lerobot's Piper recorders write `action` and `observation.state`: `joint_1.pos … joint_6.pos,
//! gripper.pos`) is turned into the camera-frame TCP layout the robot importer reads, by forward kinematics
//! with `trihands-robot`'s Piper model. The dataset crate sits below the robot crate (layer rules), so the
//! conversion is done here, where both are visible: it adds a derived column `<key>.tcp` = `[x, y, z, r00,
//! r10, r20, r01, r11, r21, gripper]` (f64) of `camera_from_tcp = base_from_camera⁻¹ · base_from_tcp(q)` per
//! frame; the gripper value is passed through as recorded.
//!
//! `base_from_camera` (the camera's pose in the arm's `base_link`: it maps camera-frame points into the base
//! frame) is read from a [`crate::pose_file`] file.

use serde::{Deserialize, Serialize};
use trihands_dataset::action::{ActionSpace, RotationRepr};
use trihands_dataset::lerobot::{Column, FeatureInfo, LeRobotDataset};
use trihands_geometry::Pose;
use trihands_robot::{ArmModel, Joints};

use crate::error::{PipelineError, Result};

/// Slack on the joint limits when checking recorded joints (rad): catches degrees read as radians or the
/// wrong zero convention, not the few milliradians a real arm's feedback can pass its limits by.
const LIMIT_SLACK_RAD: f64 = 0.05;

/// Joints + gripper per frame in a joint-space dataset.
pub const JOINT_VALUES: usize = 7;

/// Units of the recorded joint angles.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum JointUnits {
    /// Radians (lerobot's Piper recorders).
    #[default]
    Rad,
    /// Degrees.
    Deg,
}

impl JointUnits {
    fn to_rad(self) -> f64 {
        match self {
            JointUnits::Rad => 1.0,
            JointUnits::Deg => std::f64::consts::PI / 180.0,
        }
    }
}

/// The derived column's key for a joint feature.
pub fn tcp_key(joints_key: &str) -> String {
    format!("{joints_key}.tcp")
}

/// Camera-frame TCP poses (and the recorded gripper values) of a joint-space feature, one per frame.
pub fn tcp_from_joints(
    ds: &LeRobotDataset,
    joints_key: &str,
    model: &ArmModel,
    base_from_camera: &Pose,
    units: JointUnits,
) -> Result<Vec<(Pose, f64)>> {
    let col = ds.frames.columns.get(joints_key).ok_or_else(|| {
        PipelineError::input(&ds.root, format!("no feature {joints_key:?} (the joint-space feature, --joints-key)"))
    })?;
    let dim = match col {
        Column::F32 { dim, .. } | Column::F64 { dim, .. } => *dim,
        _ => 0,
    };
    if dim != JOINT_VALUES {
        return Err(PipelineError::input(
            &ds.root,
            format!(
                "feature {joints_key:?} has {dim} float values per frame; a joint-space Piper dataset has 7 (6 \
                 joints + gripper)"
            ),
        ));
    }
    let camera_from_base = base_from_camera.inverse();
    let limits = model.limits();
    let mut out = Vec::with_capacity(col.len());
    for row in 0..col.len() {
        let v = col
            .row_f64(row)
            .ok_or_else(|| PipelineError::input(&ds.root, format!("{joints_key}: row {row} missing")))?;
        let q: Joints = std::array::from_fn(|i| v[i] * units.to_rad());
        if !v.iter().all(|x| x.is_finite()) {
            return Err(PipelineError::input(&ds.root, format!("{joints_key} row {row} is not finite")));
        }
        if let Some(i) =
            (0..q.len()).find(|&i| q[i] < limits[i].lower - LIMIT_SLACK_RAD || q[i] > limits[i].upper + LIMIT_SLACK_RAD)
        {
            return Err(PipelineError::input(
                &ds.root,
                format!(
                    "{joints_key} row {row}: joint {} = {:.4} rad is outside the Piper's limits [{:.4}, {:.4}]; \
                     check the joint units (--joint-units) and the zero convention (--zero)",
                    i + 1,
                    q[i],
                    limits[i].lower,
                    limits[i].upper
                ),
            ));
        }
        out.push((camera_from_base * model.base_from_tcp(&q), v[6]));
    }
    Ok(out)
}

/// Adds the derived TCP column of `joints_key` ([`tcp_key`]) to the dataset in memory; returns its key.
pub fn add_tcp_column(
    ds: &mut LeRobotDataset,
    joints_key: &str,
    model: &ArmModel,
    base_from_camera: &Pose,
    units: JointUnits,
) -> Result<String> {
    let poses = tcp_from_joints(ds, joints_key, model, base_from_camera, units)?;
    let space = ActionSpace { rotation: RotationRepr::SixD };
    let mut values = Vec::with_capacity(poses.len() * 10);
    for (pose, gripper) in &poses {
        let mut v = space.encode(pose, trihands_dataset::Grasp::NoOp);
        if let Some(last) = v.last_mut() {
            *last = *gripper;
        }
        values.extend(v);
    }
    let key = tcp_key(joints_key);
    ds.frames.columns.insert(key.clone(), Column::F64 { dim: 10, values });
    let names = ["x", "y", "z", "r00", "r10", "r20", "r01", "r11", "r21", "gripper"];
    let feature = FeatureInfo { dtype: "float64".into(), shape: vec![10], names: serde_json::json!(names), info: None };
    ds.info.features.retain(|(k, _)| *k != key);
    ds.info.features.push((key.clone(), feature));
    Ok(key)
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use trihands_dataset::lerobot::{DatasetBuilder, write_v30};
    use trihands_geometry::rotation::rotation_from_6d;
    use trihands_sim::motion::MotionStyle;
    use trihands_sim::robot::{EpisodeConfig, RigConfig, RobotRig, ScriptedExpert, run_episode};
    use trihands_sim::task::{EnvSpec, Split, TaskKind};

    use std::path::Path;

    use super::*;

    /// One recorded scripted-expert episode.
    fn sim_episode() -> (RobotRig, trihands_sim::robot::EpisodeOutcome) {
        let rig = RobotRig::new(&RigConfig::default()).unwrap();
        let spec = EnvSpec { task: TaskKind::ALL[0], split: Split::Train, seed: 3 };
        let mut expert = ScriptedExpert::new(MotionStyle::robot_expert(), 30);
        let config = EpisodeConfig::demonstration();
        let outcome = run_episode(&rig, spec, &mut expert, &config).unwrap();
        assert!(outcome.frames.len() > 30, "{} frames", outcome.frames.len());
        (rig, outcome)
    }

    /// A joint-space LeRobot v3.0 dataset of the episode, as lerobot's Piper recorders lay it out.
    fn write_joint_dataset(out: &Path, outcome: &trihands_sim::robot::EpisodeOutcome, f32_joints: bool) {
        let names: Vec<String> =
            (1..=6).map(|i| format!("joint_{i}.pos")).chain(std::iter::once("gripper.pos".into())).collect();
        let dtype = if f32_joints { "float32" } else { "float64" };
        let feature = FeatureInfo { dtype: dtype.into(), shape: vec![7], names: serde_json::json!(names), info: None };
        let features = vec![("action".to_string(), feature.clone()), ("observation.state".to_string(), feature)];
        let mut builder = DatasetBuilder::new(30, Some("piper"), features).unwrap();
        let row = |q: &Joints, g: f64| q.iter().copied().chain(std::iter::once(g)).collect::<Vec<f64>>();
        let action: Vec<f64> = outcome.frames.iter().flat_map(|f| row(&f.action_joints, f.action_gripper_m)).collect();
        let state: Vec<f64> =
            outcome.frames.iter().flat_map(|f| row(&f.observation.joints, f.observation.gripper_m)).collect();
        let column = |values: Vec<f64>| {
            if f32_joints {
                Column::F32 { dim: 7, values: values.into_iter().map(|v| v as f32).collect() }
            } else {
                Column::F64 { dim: 7, values }
            }
        };
        let cols =
            BTreeMap::from([("action".to_string(), column(action)), ("observation.state".to_string(), column(state))]);
        builder.add_episode("pick", outcome.frames.len(), cols).unwrap();
        write_v30(&builder.finish(), out, &[]).unwrap();
    }

    fn decoded(ds: &LeRobotDataset, key: &str, row: usize) -> Pose {
        let v = ds.frames.columns[key].row_f64(row).unwrap();
        let r = rotation_from_6d(&[v[3], v[4], v[5], v[6], v[7], v[8]]).unwrap();
        trihands_geometry::transform::pose_from_parts(&r, &nalgebra::Vector3::new(v[0], v[1], v[2]))
    }

    /// The acceptance check: forward kinematics of the recorded joints gives the simulator's recorded TCP
    /// (to 1e-9 m and 1e-9 rad) through a dataset on disk, a `base_from_camera` file and the derived column.
    #[test]
    fn fk_of_recorded_joints_is_the_simulators_recorded_tcp() {
        let (rig, outcome) = sim_episode();
        let dir = tempfile::tempdir().unwrap();
        let src = dir.path().join("joints");
        write_joint_dataset(&src, &outcome, false);
        let t = rig.world_from_ego.translation.vector;
        let q = rig.world_from_ego.rotation.coords;
        let bfc = dir.path().join("base_from_camera.json");
        std::fs::write(
            &bfc,
            serde_json::json!({"translation": [t.x, t.y, t.z], "rotation_xyzw": [q.x, q.y, q.z, q.w]}).to_string(),
        )
        .unwrap();
        let base_from_camera = crate::pose_file::read_pose(&bfc).unwrap();
        let mut ds = LeRobotDataset::open(&src).unwrap();
        let key = add_tcp_column(&mut ds, "observation.state", &rig.model, &base_from_camera, JointUnits::Rad).unwrap();
        let (mut worst_m, mut worst_rad) = (0.0f64, 0.0f64);
        for (row, frame) in outcome.frames.iter().enumerate() {
            let fk = decoded(&ds, &key, row);
            let rec = frame.observation.camera_from_tcp;
            worst_m = worst_m.max((fk.translation.vector - rec.translation.vector).norm());
            worst_rad = worst_rad.max(fk.rotation.angle_to(&rec.rotation));
            assert_eq!(ds.frames.columns[&key].row_f64(row).unwrap()[9], frame.observation.gripper_m);
        }
        eprintln!("FK vs recorded TCP over {} frames: {worst_m:.3e} m, {worst_rad:.3e} rad", outcome.frames.len());
        assert!(worst_m < 1e-9 && worst_rad < 1e-9, "{worst_m:e} m, {worst_rad:e} rad");

        // The matrix form of the same pose gives the same poses.
        let m = rig.world_from_ego.to_homogeneous();
        let rows: Vec<Vec<f64>> = (0..4).map(|i| (0..4).map(|j| m[(i, j)]).collect()).collect();
        std::fs::write(&bfc, serde_json::json!({ "matrix": rows }).to_string()).unwrap();
        let from_matrix = crate::pose_file::read_pose(&bfc).unwrap();
        let a = tcp_from_joints(&ds, "observation.state", &rig.model, &from_matrix, JointUnits::Rad).unwrap();
        let err = (a[5].0.translation.vector - outcome.frames[5].observation.camera_from_tcp.translation.vector).norm();
        assert!(err < 1e-9, "{err:e}");

        // The commanded joints reach the commanded TCP up to the IK's residual.
        let actions = tcp_from_joints(&ds, "action", &rig.model, &base_from_camera, JointUnits::Rad).unwrap();
        let worst_action = outcome
            .frames
            .iter()
            .zip(&actions)
            .map(|(f, (p, _))| (p.translation.vector - f.action_camera_from_tcp.translation.vector).norm())
            .fold(0.0, f64::max);
        eprintln!("FK of commanded joints vs commanded TCP: {worst_action:.3e} m");
        assert!(worst_action < 1e-4, "{worst_action:e} m");
    }

    #[test]
    fn float32_joints_as_recorders_write_them_and_bad_inputs() {
        let (rig, outcome) = sim_episode();
        let dir = tempfile::tempdir().unwrap();
        let src = dir.path().join("joints32");
        write_joint_dataset(&src, &outcome, true);
        let ds = LeRobotDataset::open(&src).unwrap();
        let poses =
            tcp_from_joints(&ds, "observation.state", &rig.model, &rig.world_from_ego, JointUnits::Rad).unwrap();
        let worst = outcome
            .frames
            .iter()
            .zip(&poses)
            .map(|(f, (p, _))| (p.translation.vector - f.observation.camera_from_tcp.translation.vector).norm())
            .fold(0.0, f64::max);
        eprintln!("FK of float32 joints vs recorded TCP: {worst:.3e} m");
        // float32 rounding of the angles (≈ 1e-7 rad) moves the TCP by well under a micrometre.
        assert!(worst > 0.0 && worst < 1e-6, "{worst:e} m");
        // A recording in degrees read as radians leaves the joint limits: refused, naming the flags to check;
        // read as degrees it gives the same poses.
        let mut deg = ds.clone();
        if let Some(Column::F32 { values, .. }) = deg.frames.columns.get_mut("observation.state") {
            for (i, v) in values.iter_mut().enumerate() {
                if i % 7 < 6 {
                    *v = v.to_degrees();
                }
            }
        }
        let err = tcp_from_joints(&deg, "observation.state", &rig.model, &rig.world_from_ego, JointUnits::Rad);
        let err = err.unwrap_err().to_string();
        assert!(err.contains("--joint-units") && err.contains("row"), "{err}");
        let as_deg =
            tcp_from_joints(&deg, "observation.state", &rig.model, &rig.world_from_ego, JointUnits::Deg).unwrap();
        assert!((as_deg[9].0.translation.vector - poses[9].0.translation.vector).norm() < 1e-5);
        let err = tcp_from_joints(&ds, "missing", &rig.model, &rig.world_from_ego, JointUnits::Rad);
        assert!(err.unwrap_err().to_string().contains("missing"));
        // A rotation that is not unit length, and a file with both forms.
        let bfc = dir.path().join("bfc.json");
        let read = crate::pose_file::read_pose;
        std::fs::write(&bfc, r#"{"translation": [0, 0, 0], "rotation_xyzw": [0, 0, 0, 2]}"#).unwrap();
        assert!(read(&bfc).unwrap_err().to_string().contains("unit quaternion"));
        std::fs::write(&bfc, r#"{"translation": [0, 0, 0], "rotation_xyzw": [0, 0, 0, 1], "matrix": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}"#).unwrap();
        assert!(read(&bfc).is_err());
        std::fs::write(&bfc, r#"{"matrix": [[2,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}"#).unwrap();
        assert!(read(&bfc).unwrap_err().to_string().contains("not a rotation"));
    }
}
