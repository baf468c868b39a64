//! `trihands fixture`: the synthetic world written in the layouts of real data (`trihands_sim::real_layout`):
//! one raw Ego-Exo4D human take with its ego video and one joint-space Piper dataset (LeRobot v3.0), the inputs
//! of the real-data stages `triangulate` → `mano fit` → `dataset build-human`, and `dataset import-robot
//! --joints-key`. mp4 videos when built with the `video` feature, PNG frames otherwise.

use std::path::PathBuf;

use anyhow::Context;
use trihands_sim::real_layout::{RealLayoutConfig, write_real_layout};

/// Arguments of `trihands fixture`.
#[derive(clap::Args, Debug)]
#[command(after_help = "Writes DIR/human_take (egoexo_take.json, timesync.csv, trajectory/{gopro_calibs.csv, \
closed_loop_trajectory.csv, online_calibration.jsonl}, keypoints.jsonl, frame_aligned_videos/aria01_214-1.mp4 or \
…/aria01_214-1/frame_000000.png …), DIR/robot_joints (LeRobot v3.0: action / observation.state = joint_1.pos … \
joint_6.pos, gripper.pos; observation.images.head), DIR/base_from_camera.json and DIR/real_layout.json.")]
pub struct FixtureArgs {
    /// Output directory (must not exist).
    #[arg(long)]
    pub out: PathBuf,
    /// Human take frames (30 fps).
    #[arg(long, default_value_t = 60, value_parser = super::limits::usize_in(2, 3000))]
    pub human_frames: usize,
    /// Robot demonstrations (alternating Pick and Pull).
    #[arg(long, default_value_t = 2, value_parser = super::limits::usize_in(1, 64))]
    pub robot_episodes: usize,
    /// Frames kept of each robot demonstration.
    #[arg(long, default_value_t = 90, value_parser = super::limits::usize_in(1, 3000))]
    pub robot_frames: usize,
    /// Write PNG frames instead of mp4 videos (the default without the `video` feature).
    #[arg(long)]
    pub frames: bool,
    /// Seed of the environments and the detector.
    #[arg(long, default_value_t = 7)]
    pub seed: u64,
    /// Your own MANO right-hand model instead of the bundled synthetic one.
    #[arg(long)]
    pub mano: Option<PathBuf>,
}

/// Runs `trihands fixture`.
pub fn run(args: &FixtureArgs) -> anyhow::Result<()> {
    let model = match &args.mano {
        Some(p) => trihands_mano::ManoModel::load(p)?,
        None => {
            let tmp = tempfile::Builder::new().suffix(".npz").tempfile()?;
            std::fs::write(tmp.path(), super::demo::SYNTHETIC_MANO_NPZ)?;
            trihands_mano::ManoModel::load(tmp.path())?
        }
    };
    let config = RealLayoutConfig {
        human_frames: args.human_frames,
        robot_episodes: args.robot_episodes,
        robot_frames: args.robot_frames,
        video: !args.frames && trihands_dataset::video::VIDEO_SUPPORTED,
        seed: args.seed,
        ..RealLayoutConfig::default()
    };
    let layout =
        write_real_layout(&args.out, &model, &config).with_context(|| format!("writing {}", args.out.display()))?;
    let d = |p: &std::path::Path| args.out.join(p).display().to_string();
    println!(
        "{}: human take {} ({} frames, ego {} {}), robot {} ({} episodes, {} frames), {}",
        args.out.display(),
        d(&layout.take),
        layout.human_frames,
        if layout.ego_is_mp4 { "video" } else { "frames" },
        d(&layout.ego_video),
        d(&layout.robot),
        layout.robot_episodes,
        layout.robot_frames,
        d(&layout.base_from_camera),
    );
    Ok(())
}
