//! Stage 3: the take's tool poses + its ego video → a human training set (LeRobot v3.0): every ego frame
//! undistorted from the Aria fisheye into the pinhole whose field of view matches the robot camera, the actions
//! in the shared camera-frame TCP space, and the scale alignment (z_human = median wrist depth → z_robot) in
//! `meta/trihands.json`.
//!
//! `cargo run -p trihands-examples --example build_human_set`
//! (the bundled take in `example-out/build_human_set/`; the stage's own inputs are the fit parquet, the raw take
//! and the ego video, see `trihands_examples::build_human_set`).

use anyhow::{Context, Result, bail};
use trihands_dataset::trainset::TrainSet;
use trihands_examples::{Stage, Workspace, build_human_set, prepare};
use trihands_pipeline::human::HumanStageReport;

fn run(ws: &Workspace) -> Result<(HumanStageReport, TrainSet)> {
    let bundled = prepare(ws, Stage::BuildHuman)?;
    let tri = bundled.triangulated.context("prepare triangulates")?;
    let report = build_human_set(&ws.fit(), &bundled.layout, &tri, &ws.human_set())?;
    let a = &report.scale_alignment;
    println!(
        "{}: {} episodes, {} samples, images {:?} {}×{} (from {}×{} fisheye)",
        ws.human_set().display(),
        report.episodes,
        report.samples,
        report.images,
        a.human_pinhole.width,
        a.human_pinhole.height,
        report.source_size[0],
        report.source_size[1]
    );
    println!(
        "  scale alignment: z_human {:.3} m ({}) → z_robot {:.3} m (the depth at which the robot camera sees things the size the human sees them at z_human)",
        a.z_human_m, a.depth_source, a.z_robot_m
    );
    let set = TrainSet::open(&ws.human_set())?;
    println!(
        "  {} frames, features {:?}",
        set.len(),
        set.dataset.info.features.iter().map(|(k, _)| k).collect::<Vec<_>>()
    );
    Ok((report, set))
}

fn main() -> Result<()> {
    if std::env::args_os().len() > 1 {
        bail!("usage: build_human_set (no arguments: the bundled take)");
    }
    run(&Workspace::fresh("build_human_set")?).map(|_| ())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builds_a_human_set_from_the_bundled_take() {
        let tmp = tempfile::tempdir().unwrap();
        let (report, set) = run(&Workspace::new(tmp.path())).unwrap();
        assert!(report.episodes >= 1 && report.samples == set.len() && set.len() >= 30, "{report:?}");
        assert!(set.dataset.feature(trihands_pipeline::train::HUMAN_EGO_KEY).is_some(), "the ego images are stored");
        let a = &report.scale_alignment;
        assert!(a.z_human_m > 0.1 && a.z_human_m < 2.0 && a.z_robot_m.is_finite(), "{a:?}");
    }
}
