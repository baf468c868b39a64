//! `trihands mano fit <keypoints.json|csv> --model <MANO_RIGHT.npz|pkl> --out <fit.json>`: fits MANO to
//! per-frame 21-keypoint targets (batched LM IK, parallel over frames or warm-started frame to frame) and
//! writes the parameters, per-frame convergence reports and the camera-frame TCP poses of the human tool
//! frame. `trihands mano info --model <file>` checks that a model file loads.
//!
//! Input format: see `trihands_mano::io` (JSON `{"order": "ego_exo4d", "frames": [[[x,y,z]|null ×21], …]}` or a
//! 64-column CSV `frame, x0, y0, z0, …` in Ego-Exo4D order, metres).

use std::path::PathBuf;

use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;
use trihands_mano::ik::initial_guess;
use trihands_mano::io::{read_keypoints, write_json_atomic};
use trihands_mano::tool::{mano_to_tcp_for, tcp_pose};
use trihands_mano::{BatchSummary, FrameFit, IkOptions, IkSolver, LoadOptions, ManoModel, PoseSpace, Side};

/// Arguments of `trihands mano`.
#[derive(clap::Args, Debug)]
pub struct ManoArgs {
    #[command(subcommand)]
    command: ManoCommand,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug)]
enum HandSide {
    Right,
    Left,
}

#[derive(clap::Subcommand, Debug)]
enum ManoCommand {
    /// Fit MANO to per-frame 21-keypoint targets.
    Fit {
        /// Keypoints (.json or .csv, metres; see `trihands_mano::io`).
        keypoints: PathBuf,
        /// MANO model file (.npz, or a chumpy-free .pkl).
        #[arg(long)]
        model: PathBuf,
        /// Output JSON.
        #[arg(long)]
        out: PathBuf,
        /// Hand side (default: from the model file name).
        #[arg(long, value_enum)]
        side: Option<HandSide>,
        /// Fit the hand pose in the first K PCA components instead of 45 axis-angle values.
        #[arg(long, value_name = "K", value_parser = super::limits::usize_in(1, 45))]
        pca: Option<usize>,
        /// Also fit the shape β.
        #[arg(long)]
        fit_shape: bool,
        /// Use the smplx mean-hand convention (hands_mean added) instead of the flat-hand one.
        #[arg(long)]
        mean_hand: bool,
        /// Warm-start every frame from the previous frame (sequential) instead of independent parallel fits.
        #[arg(long)]
        warm_start: bool,
        /// Maximum LM iterations per frame.
        #[arg(long, default_value_t = 50, value_parser = super::limits::usize_in(1, 100_000))]
        max_iterations: usize,
    },
    /// Load a model file and print what it holds.
    Info {
        /// MANO model file (.npz or .pkl).
        #[arg(long)]
        model: PathBuf,
    },
}

#[derive(serde::Serialize)]
struct FrameOut<'a> {
    frame: usize,
    #[serde(flatten)]
    fit: &'a FrameFit,
    /// camera_from_tcp: translation (m) and rotation matrix (row-major).
    tcp_translation: [f64; 3],
    tcp_rotation: [[f64; 3]; 3],
}

#[derive(serde::Serialize)]
struct FitOut<'a> {
    model: String,
    side: Side,
    options: &'a IkOptions,
    summary: BatchSummary,
    frames: Vec<FrameOut<'a>>,
}

/// Runs `trihands mano`.
pub fn run(args: &ManoArgs) -> anyhow::Result<()> {
    match &args.command {
        ManoCommand::Info { model } => {
            let m = ManoModel::load(model).with_context(|| format!("loading {}", model.display()))?;
            println!(
                "{}: {:?} hand, {} vertices, {} faces, {} PCA components",
                model.display(),
                m.side,
                m.v_template.len(),
                m.faces.len(),
                m.num_pca_components()
            );
            Ok(())
        }
        ManoCommand::Fit { keypoints, model, out, side, pca, fit_shape, mean_hand, warm_start, max_iterations } => {
            let options = LoadOptions {
                side: side.map(|s| match s {
                    HandSide::Right => Side::Right,
                    HandSide::Left => Side::Left,
                }),
                ..LoadOptions::default()
            };
            let m = ManoModel::load_with(model, options).with_context(|| format!("loading {}", model.display()))?;
            let targets = read_keypoints(keypoints).with_context(|| format!("reading {}", keypoints.display()))?;
            let opts = IkOptions {
                pose_space: pca.map_or(PoseSpace::AxisAngle, PoseSpace::Pca),
                flat_hand_mean: !mean_hand,
                fit_shape: *fit_shape,
                max_iterations: *max_iterations,
                ..IkOptions::default()
            };
            let solver = IkSolver::new(&m, opts.clone())?;
            let bar = ProgressBar::new(targets.len() as u64);
            bar.set_style(
                ProgressStyle::with_template("{msg} {bar:40} {pos}/{len} frames [{elapsed} < {eta}]")
                    .unwrap_or_else(|_| ProgressStyle::default_bar()),
            );
            bar.set_message("mano fit");
            let fits: Vec<FrameFit> = if *warm_start {
                let first = initial_guess(&m, &targets[0], opts.flat_hand_mean)?;
                solver.fit_sequence(&targets, &first, |_| bar.inc(1))?
            } else {
                targets
                    .par_iter()
                    .map(|t| {
                        let init = initial_guess(&m, t, opts.flat_hand_mean)?;
                        let fit = solver.fit_frame(t, &init);
                        bar.inc(1);
                        fit
                    })
                    .collect::<Result<_, _>>()?
            };
            bar.finish_and_clear();
            let fixed = mano_to_tcp_for(m.side);
            let mut frames = Vec::with_capacity(fits.len());
            for (i, f) in fits.iter().enumerate() {
                let tcp = tcp_pose(&m, &f.params, &fixed)?;
                let r = tcp.rotation.to_rotation_matrix().into_inner();
                frames.push(FrameOut {
                    frame: i,
                    fit: f,
                    tcp_translation: tcp.translation.vector.into(),
                    tcp_rotation: std::array::from_fn(|a| std::array::from_fn(|b| r[(a, b)])),
                });
            }
            let summary = BatchSummary::new(&fits);
            println!(
                "mano fit: {} frames, converged {:.1}%, mean keypoint error {:.3} mm (start {:.3} mm), p99 {:.3} mm, \
                 {:.1} iterations/frame → {}",
                summary.frames,
                100.0 * summary.converged_fraction,
                summary.mean_error * 1e3,
                summary.mean_initial_error * 1e3,
                summary.p99_error * 1e3,
                summary.mean_iterations,
                out.display()
            );
            let doc = FitOut { model: model.display().to_string(), side: m.side, options: &opts, summary, frames };
            write_json_atomic(out, &doc).with_context(|| format!("writing {}", out.display()))?;
            Ok(())
        }
    }
}
