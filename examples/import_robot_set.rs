//! Stage 4: a robot dataset recorded in joint space (LeRobot v3.0, as lerobot's Piper recorders write it:
//! `joint_1.pos … joint_6.pos, gripper.pos`) → a robot training set in the shared action space: forward
//! kinematics of the AgileX Piper, then into the head camera's frame with the hand-eye pose `base_from_camera`.
//!
//! `cargo run -p trihands-examples --example import_robot_set -- [DATASET BASE_FROM_CAMERA.json OUT_DIR]`
//! (without arguments: the bundled dataset, in `example-out/import_robot_set/`).

use std::path::{Path, PathBuf};

use anyhow::{Result, bail};
use trihands_dataset::trainset::TrainSet;
use trihands_examples::{Stage, Workspace, import_robot_set, prepare};

fn run(dataset: &Path, base_from_camera: &Path, out: &Path) -> Result<TrainSet> {
    let report = import_robot_set(dataset, base_from_camera, out)?;
    println!(
        "{} → {}: {} episodes, {} samples at {} fps (actions: forward kinematics of `action` → `{}`)",
        dataset.display(),
        out.display(),
        report.episodes,
        report.samples,
        report.fps,
        report.pose_key
    );
    let set = TrainSet::open(out)?;
    let norm = &set.stats.features["action"];
    println!("  action normaliser (per dimension): mean {:.3?}", norm.stats.mean);
    Ok(set)
}

fn main() -> Result<()> {
    let args: Vec<PathBuf> = std::env::args_os().skip(1).map(PathBuf::from).collect();
    match args.as_slice() {
        [dataset, bfc, out] => run(dataset, bfc, out).map(|_| ()),
        [] => {
            let ws = Workspace::fresh("import_robot_set")?;
            let bundled = prepare(&ws, Stage::ImportRobot)?;
            run(&bundled.layout.robot, &bundled.layout.base_from_camera, &ws.robot_set()).map(|_| ())
        }
        _ => bail!("usage: import_robot_set [DATASET BASE_FROM_CAMERA.json OUT_DIR]"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn imports_the_bundled_joint_space_dataset() {
        let tmp = tempfile::tempdir().unwrap();
        let ws = Workspace::new(tmp.path());
        let bundled = prepare(&ws, Stage::ImportRobot).unwrap();
        let set = run(&bundled.layout.robot, &bundled.layout.base_from_camera, &ws.robot_set()).unwrap();
        assert_eq!(set.len(), bundled.layout.robot_frames);
        assert_eq!(set.dataset.episodes.len(), bundled.layout.robot_episodes);
        assert!(set.dataset.feature("observation.images.head").is_some(), "the head camera is carried");
    }
}
