//! `trihands dataset`: build human training sets, import robot datasets, compute stats, plot marginals,
//! inspect datasets.

use std::path::PathBuf;

use anyhow::Context;
use clap::{Subcommand, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};
use trihands_dataset::action::{ActionSpace, RotationRepr};
use trihands_dataset::chunk::{ChunkConfig, ChunkEnd};
use trihands_dataset::lerobot::LeRobotDataset;
use trihands_dataset::stats::{Normalizer, OutlierMode, Scaling, StatsFile};
use trihands_dataset::trainset::{
    BuildConfig, HumanEpisodesFile, RobotImportConfig, TrainSet, build_human, chunk_stats_accumulator, import_robot,
};

/// Arguments of `trihands dataset`.
#[derive(clap::Args, Debug)]
pub struct DatasetArgs {
    #[command(subcommand)]
    command: DatasetCommand,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
enum RotationArg {
    /// 6D (first two matrix columns).
    #[value(name = "6d")]
    SixD,
    /// All 9 matrix entries.
    Matrix9,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
enum EndArg {
    /// Pad with the last action plus a mask.
    Pad,
    /// Drop chunks that run past the episode end.
    Drop,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
enum OutlierArg {
    /// Clamp normalised positions to ±1.
    Clip,
    /// Flag samples outside [q01, q99] for dropping.
    Drop,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
enum ScalingArg {
    /// (x − mean) / max(q99 − mean, mean − q01).
    MeanCentred,
    /// 2 (x − q01) / (q99 − q01) − 1 (lerobot QUANTILES).
    Quantile,
}

#[derive(clap::Args, Debug, Clone)]
struct BuildOpts {
    /// Rotation representation.
    #[arg(long, value_enum, default_value = "6d")]
    rotation: RotationArg,
    /// Chunk length H.
    #[arg(long, default_value_t = 30)]
    horizon: usize,
    /// Episode-end handling.
    #[arg(long, value_enum, default_value = "pad")]
    end: EndArg,
    /// Outlier handling recorded in the stats.
    #[arg(long, value_enum, default_value = "clip")]
    outliers: OutlierArg,
    /// Scaling rule.
    #[arg(long, value_enum, default_value = "mean-centred")]
    scaling: ScalingArg,
}

impl BuildOpts {
    fn config(&self, fps: u32) -> BuildConfig {
        BuildConfig {
            space: ActionSpace {
                rotation: match self.rotation {
                    RotationArg::SixD => RotationRepr::SixD,
                    RotationArg::Matrix9 => RotationRepr::Matrix9,
                },
            },
            chunk: ChunkConfig {
                horizon: self.horizon,
                fps,
                end: match self.end {
                    EndArg::Pad => ChunkEnd::Pad,
                    EndArg::Drop => ChunkEnd::Drop,
                },
            },
            outliers: outliers(self.outliers),
            scaling: scaling(self.scaling),
        }
    }
}

fn outliers(o: OutlierArg) -> OutlierMode {
    match o {
        OutlierArg::Clip => OutlierMode::Clip,
        OutlierArg::Drop => OutlierMode::Drop,
    }
}

fn scaling(s: ScalingArg) -> Scaling {
    match s {
        ScalingArg::MeanCentred => Scaling::MeanCentred,
        ScalingArg::Quantile => Scaling::Quantile,
    }
}

#[derive(Subcommand, Debug)]
enum DatasetCommand {
    /// Build a human training set (LeRobot v3.0) from a human-episodes JSON file
    /// (`{"fps": 30, "episodes": [{"task", "camera_from_tool": [[x,y,z,qw,qx,qy,qz]…], "world_from_camera": […]}]}`).
    BuildHuman {
        /// Human-episodes JSON.
        #[arg(long)]
        input: PathBuf,
        /// Output dataset directory (must not exist).
        #[arg(long)]
        out: PathBuf,
        #[command(flatten)]
        opts: BuildOpts,
    },
    /// Import a LeRobot v2.1/v3.0 robot dataset into a robot training set (LeRobot v3.0).
    ImportRobot {
        /// Source dataset root.
        #[arg(long)]
        input: PathBuf,
        /// Output dataset directory (must not exist).
        #[arg(long)]
        out: PathBuf,
        /// Feature holding [x, y, z, 6D rotation, gripper] in the camera frame.
        #[arg(long, default_value = "action")]
        pose_key: String,
        /// Smallest commanded-gripper change counted as open/close.
        #[arg(long, default_value_t = 0.01)]
        grasp_threshold: f64,
        /// Source features to copy through (repeatable), e.g. observation.images.wrist.
        #[arg(long)]
        carry: Vec<String>,
        #[command(flatten)]
        opts: BuildOpts,
    },
    /// Recompute the chunk-action stats of a training set and write them as JSON.
    Stats {
        /// Training-set root.
        input: PathBuf,
        /// Output JSON (default: print to stdout).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Outlier handling.
        #[arg(long, value_enum, default_value = "clip")]
        outliers: OutlierArg,
        /// Scaling rule.
        #[arg(long, value_enum, default_value = "mean-centred")]
        scaling: ScalingArg,
    },
    /// Plot human vs robot translation marginals before and after normalisation (PNG + JSON data).
    PlotMarginals {
        /// Human training set.
        #[arg(long)]
        human: PathBuf,
        /// Robot training set.
        #[arg(long)]
        robot: PathBuf,
        /// Output PNG (the panel data goes next to it with extension .json).
        #[arg(long)]
        out: PathBuf,
        /// Histogram bins.
        #[arg(long, default_value_t = 60)]
        bins: usize,
    },
    /// Print a summary of a LeRobot dataset (and its trihands metadata when present).
    Inspect {
        /// Dataset root.
        input: PathBuf,
    },
}

fn progress(len: u64, what: &str) -> ProgressBar {
    if std::env::var_os("SLURM_JOB_ID").is_some() {
        return ProgressBar::hidden();
    }
    let pb = ProgressBar::new(len);
    if let Ok(style) = ProgressStyle::with_template("{msg} [{bar:40}] {pos}/{len} {elapsed}") {
        pb.set_style(style);
    }
    pb.set_message(what.to_string());
    pb
}

/// Runs `trihands dataset`.
pub fn run(args: &DatasetArgs) -> anyhow::Result<()> {
    match &args.command {
        DatasetCommand::BuildHuman { input, out, opts } => {
            let pb = progress(3, "build-human");
            let (fps, episodes) = HumanEpisodesFile::load(input)?;
            pb.inc(1);
            let cfg = opts.config(fps);
            let set = build_human(&episodes, fps, &cfg, serde_json::json!({ "input": input.display().to_string() }))?;
            pb.inc(1);
            set.write(out).with_context(|| format!("writing {}", out.display()))?;
            pb.finish_and_clear();
            println!("{}: {} episodes, {} samples", out.display(), set.dataset.episodes.len(), set.len());
        }
        DatasetCommand::ImportRobot { input, out, pose_key, grasp_threshold, carry, opts } => {
            let pb = progress(3, "import-robot");
            let src = LeRobotDataset::open(input)?;
            pb.inc(1);
            let cfg = opts.config(src.info.fps);
            let import = RobotImportConfig {
                pose_key: pose_key.clone(),
                grasp_threshold: *grasp_threshold,
                carry: carry.clone(),
            };
            let set = import_robot(&src, &import, &cfg)?;
            pb.inc(1);
            set.write(out).with_context(|| format!("writing {}", out.display()))?;
            pb.finish_and_clear();
            println!("{}: {} episodes, {} samples", out.display(), set.dataset.episodes.len(), set.len());
        }
        DatasetCommand::Stats { input, out, outliers: o, scaling: s } => {
            let set = TrainSet::open(input)?;
            let space = set.meta.config.space;
            let steps = set.chunk_steps();
            let pb = progress(steps.len() as u64 / space.dim().max(1) as u64, "stats");
            let mut acc = chunk_stats_accumulator(&space);
            for (i, step) in steps.chunks_exact(space.dim()).enumerate() {
                acc.push(step)?;
                if i % 4096 == 0 {
                    pb.set_position(i as u64);
                }
            }
            pb.finish_and_clear();
            let stats = acc.finish(&space.names())?;
            let norm = Normalizer::new(stats, &space.kinds(), outliers(*o), scaling(*s))?;
            let label = format!("{:?}", set.meta.embodiment).to_lowercase();
            let file = StatsFile::new(&label, "action", norm);
            match out {
                Some(p) => file.save(p)?,
                None => println!("{}", file.to_json()?),
            }
        }
        DatasetCommand::PlotMarginals { human, robot, out, bins } => {
            let h = TrainSet::open(human)?;
            let r = TrainSet::open(robot)?;
            let dim = h.meta.config.space.dim();
            anyhow::ensure!(dim == r.meta.config.space.dim(), "human and robot sets use different action spaces");
            let norm = |s: &TrainSet| -> anyhow::Result<Normalizer> {
                s.stats.features.get("action").cloned().context("stats file has no `action` entry")
            };
            let plot = trihands_dataset::plot::marginals(
                &h.chunk_steps(),
                &r.chunk_steps(),
                dim,
                &norm(&h)?,
                &norm(&r)?,
                *bins,
            )?;
            trihands_dataset::plot::save_png(&plot, out, 1200, 700)?;
            let json_path = out.with_extension("json");
            std::fs::write(&json_path, serde_json::to_string_pretty(&plot)?)
                .with_context(|| format!("writing {}", json_path.display()))?;
            println!("wrote {} and {}", out.display(), json_path.display());
        }
        DatasetCommand::Inspect { input } => {
            let ds = LeRobotDataset::open(input)?;
            println!(
                "{}: LeRobot {:?}, robot_type {:?}, {} fps",
                input.display(),
                ds.version,
                ds.info.robot_type,
                ds.info.fps
            );
            println!("{} episodes, {} frames, {} tasks", ds.episodes.len(), ds.frames.len(), ds.tasks.len());
            for (k, f) in &ds.info.features {
                println!("  {k}: {} {:?}", f.dtype, f.shape);
            }
            for (i, t) in ds.tasks.iter().enumerate() {
                println!("  task {i}: {t}");
            }
            if input.join("meta/trihands.json").exists() {
                let set = TrainSet::open(input)?;
                println!("trihands training set: {:?}, {:?}", set.meta.embodiment, set.meta.config);
            }
        }
    }
    Ok(())
}
