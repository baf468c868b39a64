//! `trihands mano fit <input> --model <MANO_RIGHT.npz|pkl> --out <fit>`: fits MANO to per-frame 21-keypoint
//! targets (batched LM IK, parallel over frames or warm-started frame to frame; with `--sequence`, refined by
//! one sequence fit per hand: shared β, second-difference smoothness weighted by `--smoothness`, see
//! `trihands_mano::sequence`) and writes the parameters, per-frame fit errors and the TCP poses of the human
//! tool frame. `trihands mano info --model <file>` checks
//! that a model file loads.
//!
//! Inputs:
//! * a take's `<take>.parquet` from `trihands triangulate`: both hands (`--left-model` for the left one), every
//!   row kept; output a fit parquet (`trihands_mano::take_fit`), tool poses in the ego camera frame by default;
//!   `--init estimator --take <take dir>` starts each hand-frame's IK from the single-view estimator's MANO pose
//!   in the take's `keypoints.jsonl` (`mano_init`, see `trihands_pipeline::fit_init`) instead of the rest hand;
//! * one hand's keypoints: see `trihands_mano::io` (JSON `{"order": "ego_exo4d", "frames": [[[x,y,z]|null ×21],
//!   …]}` or a 64-column CSV `frame, x0, y0, z0, …` in Ego-Exo4D order, metres); output JSON.

use std::path::{Path, PathBuf};

use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;
use trihands_mano::ik::initial_guess;
use trihands_mano::io::{read_keypoints, write_json_atomic};
use trihands_mano::take_fit::KeypointFrame;
use trihands_mano::tool::{mano_to_tcp_for, tcp_pose};
use trihands_mano::{BatchSummary, FrameFit, IkOptions, IkSolver, LoadOptions, ManoModel, PoseSpace, Side};
use trihands_mano::{SequenceOptions, SequenceSolver};
use trihands_pipeline::fit::{FitHands, FitInit, FitModels, FitStageConfig, fit_stage_with_take};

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

/// Which hands of a take are fitted.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
enum Hands {
    Both,
    Right,
    Left,
}

impl From<Hands> for FitHands {
    fn from(h: Hands) -> Self {
        match h {
            Hands::Both => FitHands::Both,
            Hands::Right => FitHands::Right,
            Hands::Left => FitHands::Left,
        }
    }
}

/// Where a take fit's IK starts.
#[derive(clap::ValueEnum, Clone, Copy, Debug)]
enum Init {
    /// The rest hand rigidly aligned to the palm (or the previous frame with --warm-start).
    Rest,
    /// The estimator's MANO pose from the take's keypoints.jsonl (`mano_init`); needs --take.
    Estimator,
}

/// Which triangulated joints of a take are fitted.
#[derive(clap::ValueEnum, Clone, Copy, Debug)]
enum FitFrame {
    /// `joints_ego`: tool poses are camera_from_tool (the ego camera).
    Ego,
    /// `joints_world`: tool poses are world_from_tool.
    World,
}

impl From<FitFrame> for KeypointFrame {
    fn from(f: FitFrame) -> Self {
        match f {
            FitFrame::Ego => KeypointFrame::EgoCamera,
            FitFrame::World => KeypointFrame::World,
        }
    }
}

#[derive(clap::Subcommand, Debug)]
// Parsed once per process; boxing the fit arguments would only obscure clap's derive.
#[allow(clippy::large_enum_variant)]
enum ManoCommand {
    /// Fit MANO to per-frame 21-keypoint targets: a triangulated take (.parquet, both hands) or one hand's
    /// keypoints (.json or .csv).
    #[command(
        after_help = "A take parquet (from `trihands triangulate`) gives a fit parquet with one row per input row: rows the triangulation dropped, rows of a hand without a model (see --hands) and rows with fewer than --min-joints joints are kept with valid = false and a status saying why. An existing --out file is replaced only when it is a MANO fit trihands wrote; the write is atomic. For a take, the settings (trihands_pipeline::fit::FitStageConfig: hands, frame, min_joints, warm_start, ik, sequence) come from --config FILE (TOML or JSON; --print-config writes every field with its default), and the flags given override it. --init estimator (config: init = \"estimator\") starts the IK from the estimator's MANO pose in --take's keypoints.jsonl (mano_init) where there is one, the rest pose elsewhere; the counts are printed."
    )]
    Fit {
        /// Input: `<take>.parquet` from `trihands triangulate`, or keypoints (.json or .csv, metres; see
        /// `trihands_mano::io`).
        #[arg(required_unless_present = "print_config")]
        keypoints: Option<PathBuf>,
        /// MANO model file (.npz, or a chumpy-free .pkl). For a take: the right hand's model.
        #[arg(long, required_unless_present = "print_config")]
        model: Option<PathBuf>,
        /// Output: a .parquet for a take, JSON for a keypoint file.
        #[arg(long, required_unless_present = "print_config")]
        out: Option<PathBuf>,
        /// Take only: the stage's settings file (TOML or JSON); flags override it.
        #[arg(long, value_name = "FILE")]
        config: Option<PathBuf>,
        /// Print a take fit's settings (the defaults, or --config's, with the flags applied) and exit; `toml`
        /// or `json` (default).
        #[arg(long, value_name = "FORMAT", num_args = 0..=1, default_missing_value = "json")]
        print_config: Option<String>,
        /// Take only: the left hand's MANO model (e.g. MANO_LEFT.npz), loaded as a left model.
        #[arg(long, value_name = "FILE")]
        left_model: Option<PathBuf>,
        /// Take only: which hands are fitted (default both); the other hand's rows stay in the output, marked
        /// not fitted.
        #[arg(long, value_enum)]
        hands: Option<Hands>,
        /// Take only: fit the ego-camera joints (tool poses camera_from_tool; the default) or the world joints.
        #[arg(long, value_enum)]
        frame: Option<FitFrame>,
        /// Take only: where each hand-frame's IK starts (default rest); `estimator` reads `mano_init` from
        /// --take's keypoints.jsonl (the ego camera's line, else the most confident other camera's, rotated
        /// into the fit's frame) and falls back to the rest start where there is none.
        #[arg(long, value_enum)]
        init: Option<Init>,
        /// Take only: the trihands take directory the parquet was triangulated from (take.json, poses.jsonl,
        /// keypoints.jsonl), read by --init estimator.
        #[arg(long, value_name = "DIR")]
        take: Option<PathBuf>,
        /// Take only: fewest joints present for a hand-frame to be fitted (3 to 21; default 6).
        #[arg(long, value_parser = super::limits::usize_in(3, 21))]
        min_joints: Option<usize>,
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
        /// Maximum LM iterations per frame (default 50).
        #[arg(long, value_parser = super::limits::usize_in(1, 100_000))]
        max_iterations: Option<usize>,
        /// Refine the per-frame fits by one sequence fit per hand: one shape β for the take, per-frame pose and
        /// translation, a temporal-smoothness term on second differences (split into runs at missing frames).
        #[arg(long)]
        sequence: bool,
        /// With --sequence: weight of the smoothness term (0 = none; larger = smoother; default
        /// trihands_mano::sequence::DEFAULT_SMOOTHNESS_WEIGHT).
        #[arg(long, value_name = "W", requires = "sequence", value_parser = super::limits::f64_in(0.0, false, 1e12))]
        smoothness: Option<f64>,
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
        ManoCommand::Fit {
            keypoints,
            model,
            out,
            config,
            print_config,
            left_model,
            hands,
            frame,
            init,
            take,
            min_joints,
            side,
            pca,
            fit_shape,
            mean_hand,
            warm_start,
            max_iterations,
            sequence,
            smoothness,
        } => {
            let mut cfg = match config {
                Some(p) => trihands_pipeline::config::load::<FitStageConfig>(p)?,
                None => FitStageConfig::default(),
            };
            // The flags given override the config file.
            if let Some(h) = hands {
                cfg.hands = (*h).into();
            }
            if let Some(f) = frame {
                cfg.frame = (*f).into();
            }
            if let Some(m) = min_joints {
                cfg.min_joints = *m;
            }
            if let Some(i) = init {
                cfg.init = match i {
                    Init::Rest => FitInit::Rest,
                    Init::Estimator => FitInit::Estimator,
                };
            }
            if let Some(k) = pca {
                cfg.ik.pose_space = PoseSpace::Pca(*k);
            }
            cfg.ik.fit_shape |= *fit_shape;
            cfg.ik.flat_hand_mean &= !*mean_hand;
            cfg.warm_start |= *warm_start;
            if let Some(n) = max_iterations {
                cfg.ik.max_iterations = *n;
            }
            if *sequence && cfg.sequence.is_none() {
                cfg.sequence = Some(SequenceOptions::default());
            }
            if let (Some(w), Some(seq)) = (smoothness, cfg.sequence.as_mut()) {
                seq.smoothness_weight = *w;
            }
            if let Some(format) = print_config {
                let format = trihands_pipeline::config::ConfigFormat::named(format)?;
                print!("{}", trihands_pipeline::config::render(&cfg, format)?);
                return Ok(());
            }
            let (Some(keypoints), Some(model), Some(out)) = (keypoints, model, out) else {
                anyhow::bail!("mano fit needs the input, --model and --out");
            };
            if keypoints.extension().is_some_and(|e| e.eq_ignore_ascii_case("parquet")) {
                anyhow::ensure!(side.is_none(), "--side is for keypoint files; a take's --model is the right hand's");
                let models = FitModels { right: model.clone(), left: left_model.clone() };
                return fit_take_file(keypoints, &models, &cfg, take.as_deref(), out);
            }
            anyhow::ensure!(
                left_model.is_none() && hands.is_none() && config.is_none() && init.is_none() && take.is_none(),
                "--left-model, --hands, --init, --take and --config are for a take parquet; {} is a keypoint file \
                 of one hand",
                keypoints.display()
            );
            let (opts, sequence_opts, warm_start) = (cfg.ik, cfg.sequence, cfg.warm_start);
            let options = LoadOptions {
                side: side.map(|s| match s {
                    HandSide::Right => Side::Right,
                    HandSide::Left => Side::Left,
                }),
                ..LoadOptions::default()
            };
            let m = ManoModel::load_with(model, options).with_context(|| format!("loading {}", model.display()))?;
            let targets = read_keypoints(keypoints).with_context(|| format!("reading {}", keypoints.display()))?;
            let solver = IkSolver::new(&m, opts.clone())?;
            let bar = ProgressBar::new(targets.len() as u64);
            bar.set_style(
                ProgressStyle::with_template("{msg} {bar:40} {pos}/{len} frames [{elapsed} < {eta}]")
                    .unwrap_or_else(|_| ProgressStyle::default_bar()),
            );
            bar.set_message("mano fit");
            let fits: Vec<FrameFit> = if warm_start {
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
            let fits = match sequence_opts {
                Some(seq) => {
                    let init: Vec<_> = fits.iter().map(|f| f.params.clone()).collect();
                    let frames: Vec<u64> = (0..fits.len() as u64).collect();
                    let fit = SequenceSolver::new(&m, &opts, seq)?.fit(&frames, &targets, &init)?;
                    println!(
                        "mano fit --sequence: {} iterations, {:?}, cost {:.3e} → {:.3e}",
                        fit.report.iterations, fit.report.status, fit.report.initial_cost, fit.report.cost
                    );
                    fit.frames
                }
                None => fits,
            };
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

/// `mano fit` of a take parquet: both hands (as selected), every row kept, a fit parquet out.
fn fit_take_file(
    input: &Path,
    models: &FitModels,
    cfg: &FitStageConfig,
    take: Option<&Path>,
    out: &Path,
) -> anyhow::Result<()> {
    let report = fit_stage_with_take(input, models, cfg, take, out).with_context(|| {
        let hint = if models.left.is_none() && cfg.hands == FitHands::Both {
            " (for left-hand frames pass --left-model <MANO_LEFT file>, or --hands right to keep them unfitted)"
        } else {
            ""
        };
        format!("fitting {}{hint}", input.display())
    })?;
    for (k, hand) in report.hands.iter().enumerate() {
        println!(
            "{} {}: {}/{} hand-frames fitted, mean keypoint error {:.3} mm, converged {:.1} %, {:.1} iterations/frame",
            report.take,
            hand.hand.name(),
            hand.fitted,
            hand.rows,
            hand.mean_error_m * 1e3,
            100.0 * hand.converged_fraction,
            hand.mean_iterations
        );
        if let Some(sources) = &report.init_sources {
            let s = &sources[k];
            println!(
                "  starts: {} from the estimator ({} ego camera, {} other camera), {} rest ({} without mano_init, \
                 {} without a camera pose), {} warm",
                hand.estimator_starts,
                s.ego_camera,
                s.other_camera,
                hand.rest_starts,
                s.missing,
                s.no_camera_pose,
                hand.previous_starts
            );
        }
    }
    println!("{} rows ({} frame) → {}", report.rows, report.frame.name(), out.display());
    Ok(())
}
