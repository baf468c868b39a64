//! `trihands dataset`: build human training sets, import robot datasets, compute stats, plot marginals,
//! inspect and verify datasets.

use std::path::PathBuf;

use anyhow::Context;
use clap::{Subcommand, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};
use trihands_dataset::action::{ActionSpace, RotationRepr};
use trihands_dataset::chunk::{ChunkConfig, ChunkEnd};
use trihands_dataset::lerobot::LeRobotDataset;
use trihands_dataset::stats::{Normalizer, OutlierMode, Scaling, Shard, StatsFile, StatsShard, merge_shards};
use trihands_dataset::trainset::{
    BuildConfig, HumanEpisodesFile, ReachGuard, RobotImportConfig, TrainSet, build_human_guarded,
    chunk_stats_accumulator, embodiment_label, shard_stats,
};
use trihands_pipeline::human::{EgoFrames, HumanBuildConfig, HumanInputs, ImageStorage, build_human_stage};
use trihands_pipeline::robot_import::{JointSpaceImport, RobotImportStageConfig, import_robot_set};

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
enum ImagesArg {
    /// PNG bytes in the data parquet.
    Png,
    /// One mp4 per episode (a LeRobot video feature).
    Video,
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
    /// Chunk length H (1 to 1000).
    #[arg(long, default_value_t = 30, value_parser = super::limits::usize_in(1, 1000))]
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
    /// (`{"fps": 30, "episodes": [{"task", "camera_from_tool": [[x,y,z,qw,qx,qy,qz]…], "world_from_camera": […]}]}`),
    /// or from a take: the MANO fit's tool poses (--poses), the raw Ego-Exo4D take directory (--take) and its
    /// ego video (--ego-video FILE.mp4 or --ego-frames DIR of frame_000000.png …), undistorted into the
    /// extent-matched pinhole with the scale alignment recorded.
    #[command(after_help = "From a take (trihands_pipeline::human): frame f of the ego video is take frame f (the \
frame-aligned, upright Aria video at any uniform scale of the take's image_sizes). Frames without a tool pose or an \
ego pose end an episode; runs shorter than min_episode_frames are dropped. z_human = the median wrist depth in the \
ego camera (the triangulated wrist with --joints TRI.parquet, else the tool origin), z_robot = \
z_human·(H_c/f_c)·(f_s/H_s); both go to meta/trihands.json (source.scale_alignment). Settings (image size, robot \
camera, interpolation, images png|video, hand, task, chunking, normalisation) come from --config FILE (TOML or JSON; \
--print-config writes every field with its default; a partial file keeps the defaults of what it omits); \
--rotation/--horizon/--end/--outliers/--scaling apply to --input only.")]
    BuildHuman {
        /// Human-episodes JSON.
        #[arg(long, required_unless_present_any = ["poses", "print_config"], conflicts_with = "poses")]
        input: Option<PathBuf>,
        /// The MANO fit parquet of `mano fit` (tool poses in the ego camera frame).
        #[arg(long, requires = "take")]
        poses: Option<PathBuf>,
        /// The raw Ego-Exo4D take directory (egoexo_take.json) the poses were fitted on.
        #[arg(long, requires = "poses")]
        take: Option<PathBuf>,
        /// The ego video (mp4; needs a build with the `video` feature).
        #[arg(long, requires = "poses", conflicts_with = "ego_frames", required_unless_present_any = ["ego_frames", "input", "print_config"])]
        ego_video: Option<PathBuf>,
        /// A folder of the ego frames, frame_000000.png, frame_000001.png, … (take frame numbers).
        #[arg(long, requires = "poses")]
        ego_frames: Option<PathBuf>,
        /// The take's triangulation parquet, for the wrist depth of the scale alignment.
        #[arg(long, requires = "poses")]
        joints: Option<PathBuf>,
        /// Store the frames as PNG image columns or as mp4 video features (overrides the config's `images`).
        #[arg(long, value_enum)]
        images: Option<ImagesArg>,
        /// Settings file for the take input (TOML or JSON, see below).
        #[arg(long, value_name = "FILE")]
        config: Option<PathBuf>,
        /// Print the take input's settings (the defaults, or --config's) as JSON and exit.
        #[arg(long)]
        print_config: bool,
        /// Output dataset directory (must not exist).
        #[arg(long, required_unless_present = "print_config")]
        out: Option<PathBuf>,
        /// Reach guard: frames whose tool lies farther than this from the head (ego camera), in metres, are
        /// reported as implausible (0.1 to 10).
        #[arg(long, default_value_t = 1.2, value_parser = super::limits::f64_in(0.1, false, 10.0))]
        max_reach_m: f64,
        /// Refuse the implausible frames: cut them out (each run of plausible frames becomes an episode).
        #[arg(long)]
        refuse_out_of_reach: bool,
        #[command(flatten)]
        opts: BuildOpts,
    },
    /// Import a LeRobot v2.1/v3.0 robot dataset into a robot training set (LeRobot v3.0): recorded as
    /// camera-frame TCP poses (--pose-key), or in joint space (--joints-key: Piper joints + gripper, turned into
    /// camera-frame TCP poses by forward kinematics with --base-from-camera).
    #[command(after_help = "Joint space: lerobot's Piper recorders write `action` and `observation.state` as \
joint_1.pos … joint_6.pos, gripper.pos (radians). `--joints-key action --joint-state-key observation.state \
--base-from-camera cam.json --zero v1-6-3` computes camera_from_tcp = base_from_camera⁻¹ · base_from_tcp(q) per \
frame. cam.json holds the camera's pose in the arm's base_link, in metres: {\"translation\": [x, y, z], \
\"rotation_xyzw\": [qx, qy, qz, qw]} or {\"matrix\": [[4×4 rows]]}. Joints outside the arm's limits (by more than \
0.05 rad) are refused with the row named: check --joint-units and --zero.")]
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
        #[arg(long, default_value_t = 0.01, value_parser = super::limits::f64_in(0.0, false, 1.0))]
        grasp_threshold: f64,
        /// Source features to copy through (repeatable), e.g. observation.images.wrist; `video` features are
        /// decoded to PNG frames (lerobot's timestamp rule, 1e-4 s tolerance).
        #[arg(long)]
        carry: Vec<String>,
        /// Feature with the measured TCP pose (same layout as --pose-key), stored as the proprioceptive
        /// state; default: the commanded pose at t.
        #[arg(long, conflicts_with = "joint_state_key")]
        state_key: Option<String>,
        /// Joint-space source: the feature with 6 Piper joints + gripper per frame (commanded; lerobot's Piper
        /// recorders' `action`). Its forward kinematics replaces --pose-key. Needs --base-from-camera and --zero.
        #[arg(long, requires_all = ["base_from_camera", "zero"])]
        joints_key: Option<String>,
        /// Joint-space measured state (6 joints + gripper, e.g. observation.state): its forward kinematics is
        /// stored as the proprioceptive state (instead of --state-key).
        #[arg(long, requires = "joints_key")]
        joint_state_key: Option<String>,
        /// JSON file with the camera's pose in the arm's base frame (see below), for --joints-key.
        #[arg(long, value_name = "FILE")]
        base_from_camera: Option<PathBuf>,
        /// Firmware joint-zero convention the joints were recorded with (`legacy` before S-V1.6-3).
        #[arg(long, value_enum)]
        zero: Option<super::robot::Zero>,
        /// Units of the recorded joint angles.
        #[arg(long, value_enum, default_value = "rad")]
        joint_units: super::joint_space::JointUnits,
        /// TCP offset along the flange z axis for the forward kinematics (m, −1 to 1).
        #[arg(long, default_value_t = trihands_robot::kinematics::DEFAULT_TCP_OFFSET_M, allow_hyphen_values = true,
              value_parser = super::limits::f64_in(-1.0, false, 1.0))]
        tcp_offset: f64,
        #[command(flatten)]
        opts: BuildOpts,
    },
    /// Recompute the chunk-action stats of a training set and write them as JSON; with `--shard i/n`, write
    /// one shard's mergeable state instead (episodes split into n contiguous parts), for `stats-merge`.
    /// In drop mode the number of samples the percentile filter drops is printed to stderr.
    Stats {
        /// Training-set root.
        input: PathBuf,
        /// Output JSON, or the shard state file with `--shard` (default: print the JSON to stdout).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Outlier handling.
        #[arg(long, value_enum, default_value = "clip")]
        outliers: OutlierArg,
        /// Scaling rule.
        #[arg(long, value_enum, default_value = "mean-centred")]
        scaling: ScalingArg,
        /// Compute only shard `i` of `n` (0-based, e.g. `0/4`) and write its state to `--out`.
        #[arg(long, value_name = "i/n")]
        shard: Option<Shard>,
    },
    /// Merge the shard states of `stats --shard i/n` (all n of them, any order) into the stats JSON a single
    /// `stats` pass gives.
    StatsMerge {
        /// Shard state files.
        #[arg(required = true)]
        states: Vec<PathBuf>,
        /// Output JSON (default: print to stdout).
        #[arg(long)]
        out: Option<PathBuf>,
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
        /// Histogram bins (1 to 10 000).
        #[arg(long, default_value_t = 60, value_parser = super::limits::usize_in(1, 10_000))]
        bins: usize,
    },
    /// Print a summary of a LeRobot dataset (and its trihands metadata when present).
    Inspect {
        /// Dataset root.
        input: PathBuf,
    },
    /// Check the checksums of a trihands training set or LeRobot dataset folder, a policy checkpoint folder
    /// or a stats shard, then read it, and print what was checked. Exit status: 0 when everything was
    /// verified; 1 on a mismatch or a file that does not read (the error names the file); 2 when there is
    /// nothing to verify (a foreign LeRobot dataset, a stats JSON: no trihands checksums), though it reads.
    Verify {
        /// Dataset or checkpoint folder, or stats shard file.
        path: PathBuf,
    },
}

/// What `dataset verify` concluded when it did not fail.
#[derive(Debug, PartialEq, Eq)]
enum Verified {
    /// Every checksum matched.
    All,
    /// It reads, but carries no trihands checksums.
    NothingToVerify,
}

fn verify(path: &std::path::Path) -> anyhow::Result<Verified> {
    use trihands_dataset::integrity::{Verification, verify_dataset};
    use trihands_policy::train::{CHECKPOINT_FILES, MANIFEST_FILE, verify_checkpoint};
    let meta = std::fs::symlink_metadata(path).with_context(|| format!("{}", path.display()))?;
    if meta.is_dir() && path.join(MANIFEST_FILE).exists() {
        let m = verify_checkpoint(path, &CHECKPOINT_FILES)?;
        println!("{}: trihands checkpoint, step {}", path.display(), m.step);
        for f in CHECKPOINT_FILES {
            println!("  ok  {f}  sha256 {}", m.files.get(f).map(String::as_str).unwrap_or_default());
        }
        println!("verified: {} files", CHECKPOINT_FILES.len());
        return Ok(Verified::All);
    }
    if meta.is_dir() && path.join("meta/info.json").exists() {
        let v = verify_dataset(path)?;
        if let Verification::Verified { files, bytes } = &v {
            println!("{}: {} files, {bytes} bytes", path.display(), files.len());
            for f in files {
                println!("  ok  {f}");
            }
        }
        if path.join("meta/trihands.json").exists() {
            let set = TrainSet::open(path)?;
            println!(
                "trihands training set ({}): {} episodes, {} samples, stats read",
                embodiment_label(set.meta.embodiment),
                set.dataset.episodes.len(),
                set.len()
            );
        } else {
            let ds = LeRobotDataset::open(path)?;
            println!("LeRobot {:?} dataset: {} episodes, {} frames", ds.version, ds.episodes.len(), ds.frames.len());
        }
        return Ok(match v {
            Verification::Verified { files, .. } => {
                println!("verified: {} files", files.len());
                Verified::All
            }
            Verification::NoManifest => {
                println!(
                    "not verified: no {} (a foreign LeRobot dataset, or one written by an older trihands); it reads",
                    trihands_dataset::integrity::CHECKSUMS_FILE
                );
                Verified::NothingToVerify
            }
        });
    }
    if meta.is_file() {
        let mut head = [0u8; 32];
        let n = std::io::Read::read(&mut std::fs::File::open(path)?, &mut head)?;
        if head[..n].starts_with(b"trihands-stats-shard/") {
            let shard = StatsShard::load(path)?;
            println!(
                "{}: stats shard {} of {:?} ({}), {} samples, {} chunk steps; checksum ok",
                path.display(),
                shard.header.shard,
                shard.header.feature,
                shard.header.source,
                shard.header.samples,
                shard.accumulator.count()
            );
            println!("verified: 1 file");
            return Ok(Verified::All);
        }
        if head[..n].trim_ascii_start().starts_with(b"{") {
            let file = StatsFile::load(path)?;
            println!("{}: stats file ({}, {} features); it reads", path.display(), file.source, file.features.len());
            println!(
                "not verified: a stats JSON carries no checksum of its own (inside a training set or a checkpoint \
                 it is covered by theirs)"
            );
            return Ok(Verified::NothingToVerify);
        }
    }
    anyhow::bail!(
        "{}: not a trihands training set, LeRobot dataset, checkpoint or stats shard (nothing was verified)",
        path.display()
    )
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

/// The chunk-action stats of a training set in one streaming pass over its samples.
fn single_pass_stats(set: &TrainSet, mode: OutlierMode, scale: Scaling) -> anyhow::Result<StatsFile> {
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
    let norm = Normalizer::new(stats, &space.kinds(), mode, scale)?;
    Ok(StatsFile::new(embodiment_label(set.meta.embodiment), "action", norm))
}

/// Loads shard state files and merges them.
fn merge_state_files(paths: &[PathBuf]) -> anyhow::Result<StatsFile> {
    let shards = paths.iter().map(|p| StatsShard::load(p)).collect::<Result<Vec<_>, _>>()?;
    let samples: u64 = shards.iter().map(|s| s.header.samples).sum();
    let file = merge_shards(&shards)?;
    let steps: u64 = file.features.values().map(|n| n.stats.count).sum();
    eprintln!("merged {} shards: {samples} samples, {steps} chunk steps", shards.len());
    Ok(file)
}

fn write_stats(file: &StatsFile, out: Option<&std::path::Path>) -> anyhow::Result<()> {
    match out {
        Some(p) => file.save(p).with_context(|| format!("writing {}", p.display()))?,
        None => println!("{}", file.to_json()?),
    }
    Ok(())
}

/// Runs `trihands dataset`.
pub fn run(args: &DatasetArgs) -> anyhow::Result<()> {
    match &args.command {
        DatasetCommand::BuildHuman {
            input,
            poses,
            take,
            ego_video,
            ego_frames,
            joints,
            images,
            config,
            print_config,
            out,
            max_reach_m,
            refuse_out_of_reach,
            opts,
        } => {
            if *print_config || poses.is_some() {
                let mut cfg = match config {
                    Some(p) => HumanBuildConfig::load(p)?,
                    None => HumanBuildConfig::default(),
                };
                if let Some(images) = images {
                    cfg.images = match images {
                        ImagesArg::Png => ImageStorage::Png,
                        ImagesArg::Video => ImageStorage::Video,
                    };
                }
                if *print_config {
                    println!("{}", serde_json::to_string_pretty(&cfg)?);
                    return Ok(());
                }
                let (Some(poses), Some(take), Some(out)) = (poses, take, out) else {
                    anyhow::bail!("--poses needs --take and --out");
                };
                let ego = match (ego_video, ego_frames) {
                    (Some(v), _) => EgoFrames::Video(v.clone()),
                    (None, Some(d)) => EgoFrames::Folder(d.clone()),
                    (None, None) => anyhow::bail!("--poses needs --ego-video FILE or --ego-frames DIR"),
                };
                let inputs = HumanInputs { poses: poses.clone(), take: take.clone(), ego, joints: joints.clone() };
                let pb = progress(0, "build-human frames");
                let report = build_human_stage(&inputs, &cfg, out, &mut |p| {
                    pb.set_length(p.total as u64);
                    pb.set_position(p.done as u64);
                })
                .with_context(|| format!("building {}", out.display()))?;
                pb.finish_and_clear();
                let a = &report.scale_alignment;
                println!(
                    "{}: {} episodes, {} samples ({} of {} usable frames; {} short runs dropped); images {:?} \
                     {}×{} from {}×{}; z_human {:.3} m ({}, {} frames) → z_robot {:.3} m (×{:.4})",
                    out.display(),
                    report.episodes,
                    report.samples,
                    report.episode_frames,
                    report.usable_frames,
                    report.dropped_runs,
                    report.images,
                    a.human_pinhole.width,
                    a.human_pinhole.height,
                    report.source_size[0],
                    report.source_size[1],
                    a.z_human_m,
                    a.depth_source,
                    a.depth_frames,
                    a.z_robot_m,
                    a.depth_scale,
                );
                return Ok(());
            }
            let (Some(input), Some(out)) = (input, out) else {
                anyhow::bail!("build-human needs --input FILE or --poses FILE, and --out DIR");
            };
            let pb = progress(3, "build-human");
            let (fps, episodes) = HumanEpisodesFile::load(input)?;
            pb.inc(1);
            let cfg = opts.config(fps);
            let guard = ReachGuard { max_reach_m: *max_reach_m, refuse: *refuse_out_of_reach };
            let source = serde_json::json!({ "input": input.display().to_string() });
            let (set, report) = build_human_guarded(&episodes, fps, &cfg, source, &guard)?;
            pb.inc(1);
            if report.implausible_frames > 0 {
                eprintln!(
                    "reach guard: {} of {} frames ({} episodes) have the tool more than {} m from the head (farthest {:.2} m){}",
                    report.implausible_frames,
                    report.frames,
                    report.episodes_affected,
                    report.max_reach_m,
                    report.max_distance_m,
                    if report.refused { "; refused" } else { "; kept (--refuse-out-of-reach leaves them out)" }
                );
            }
            set.write(out).with_context(|| format!("writing {}", out.display()))?;
            pb.finish_and_clear();
            println!("{}: {} episodes, {} samples", out.display(), set.dataset.episodes.len(), set.len());
        }
        DatasetCommand::ImportRobot {
            input,
            out,
            pose_key,
            grasp_threshold,
            carry,
            state_key,
            joints_key,
            joint_state_key,
            base_from_camera,
            zero,
            joint_units,
            tcp_offset,
            opts,
        } => {
            let joint_space = match (joints_key, base_from_camera, zero) {
                (Some(joints_key), Some(bfc), Some(zero)) => Some(JointSpaceImport {
                    joints_key: joints_key.clone(),
                    joint_state_key: joint_state_key.clone(),
                    base_from_camera: bfc.clone(),
                    zero: (*zero).into(),
                    units: (*joint_units).into(),
                    tcp_offset_m: *tcp_offset,
                }),
                _ => None,
            };
            let config = RobotImportStageConfig {
                import: RobotImportConfig {
                    pose_key: pose_key.clone(),
                    grasp_threshold: *grasp_threshold,
                    carry: carry.clone(),
                    state_key: state_key.clone(),
                },
                joint_space,
                // The stage sets the chunk fps to the dataset's.
                build: opts.config(0),
            };
            let pb = progress(2, "import-robot");
            let (set, report) =
                import_robot_set(input, &config).with_context(|| format!("importing {}", input.display()))?;
            pb.inc(1);
            set.write(out).with_context(|| format!("writing {}", out.display()))?;
            pb.finish_and_clear();
            println!(
                "{}: {} episodes, {} samples (actions from `{}`)",
                out.display(),
                report.episodes,
                report.samples,
                report.pose_key
            );
        }
        DatasetCommand::Stats { input, out, outliers: o, scaling: s, shard } => {
            let set = TrainSet::open(input)?;
            if let Some(shard) = shard {
                let out = out.as_ref().context("`stats --shard` writes a binary state: give --out")?;
                let state = shard_stats(&set, *shard, outliers(*o), scaling(*s))?;
                state.save(out).with_context(|| format!("writing {}", out.display()))?;
                eprintln!(
                    "shard {shard}: {} samples, {} chunk steps -> {}",
                    state.header.samples,
                    state.accumulator.count(),
                    out.display()
                );
                return Ok(());
            }
            let file = single_pass_stats(&set, outliers(*o), scaling(*s))?;
            let norm = file.features.get("action").context("stats without an `action` entry")?;
            let filter = set.sample_filter_with(norm)?;
            eprintln!("{}", filter.summary());
            write_stats(&file, out.as_deref())?;
        }
        DatasetCommand::StatsMerge { states, out } => {
            let file = merge_state_files(states)?;
            write_stats(&file, out.as_deref())?;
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
        DatasetCommand::Verify { path } => match verify(path) {
            Ok(Verified::All) => {}
            Ok(Verified::NothingToVerify) => std::process::exit(2),
            Err(e) => {
                println!("FAILED: {e:#}");
                return Err(e);
            }
        },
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
                println!("percentile filter {}", set.sample_filter()?.summary());
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use clap::Parser;
    use trihands_dataset::HumanEpisode;
    use trihands_dataset::trainset::build_human;
    use trihands_geometry::Pose;

    use super::*;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        args: DatasetArgs,
    }

    fn cli(args: &[&str]) -> Result<DatasetArgs, clap::Error> {
        Cli::try_parse_from(std::iter::once("dataset").chain(args.iter().copied())).map(|c| c.args)
    }

    fn human_set(dir: &std::path::Path) -> PathBuf {
        let episodes: Vec<HumanEpisode> = (0..5)
            .map(|e| {
                let n = 35 + 7 * e;
                HumanEpisode {
                    task: "stir".into(),
                    camera_from_tool: (0..n)
                        .map(|t| {
                            let s = t as f64 / 30.0 + e as f64;
                            Pose::translation(0.3 + 0.1 * s.sin(), 0.05 * s.cos(), 0.4 + 0.01 * s)
                        })
                        .collect(),
                    world_from_camera: vec![Pose::identity(); n],
                    images: None,
                }
            })
            .collect();
        let set = build_human(&episodes, 30, &BuildConfig::default(), serde_json::Value::Null).unwrap();
        let root = dir.join("human");
        set.write(&root).unwrap();
        root
    }

    #[test]
    fn sharded_stats_merge_to_the_single_pass_file() {
        let dir = tempfile::tempdir().unwrap();
        let root = human_set(dir.path());
        let root_s = root.to_str().unwrap();
        let single = dir.path().join("single.json");
        run(&cli(&["stats", root_s, "--outliers", "drop", "--out", single.to_str().unwrap()]).unwrap()).unwrap();
        // 7 shards over 5 episodes: two shards are empty, which must not matter.
        for n in [1usize, 2, 7] {
            let mut states = Vec::new();
            for i in (0..n).rev() {
                let p = dir.path().join(format!("s{i}of{n}.state"));
                let shard = format!("{i}/{n}");
                let args = ["stats", root_s, "--outliers", "drop", "--shard", &shard, "--out", p.to_str().unwrap()];
                run(&cli(&args).unwrap()).unwrap();
                states.push(p.to_str().unwrap().to_string());
            }
            let merged = dir.path().join(format!("merged{n}.json"));
            let mut args = vec!["stats-merge", "--out", merged.to_str().unwrap()];
            args.extend(states.iter().map(String::as_str));
            run(&cli(&args).unwrap()).unwrap();
            assert_eq!(std::fs::read(&merged).unwrap(), std::fs::read(&single).unwrap(), "{n} shards");
            // Missing shard: a clear error naming it.
            if n > 1 {
                let err = run(&cli(&["stats-merge", &states[0]]).unwrap()).unwrap_err().to_string();
                assert!(err.contains("missing"), "{err}");
            }
        }
        let file = StatsFile::load(&single).unwrap();
        assert_eq!(file.features["action"].mode, OutlierMode::Drop);
        // The set's own (build-time, clip) stats equal a recomputation in clip mode.
        let set = TrainSet::open(&root).unwrap();
        let clip = single_pass_stats(&set, OutlierMode::Clip, Scaling::MeanCentred).unwrap();
        assert_eq!(clip.to_json().unwrap(), set.stats.to_json().unwrap());
    }

    #[test]
    fn shard_argument_errors_are_clear() {
        for (bad, why) in [("3/3", "below 3"), ("1", "no `/`"), ("a/2", "index"), ("0/0", "at least 1")] {
            let err = cli(&["stats", "x", "--shard", bad, "--out", "y"]).err().unwrap().to_string();
            assert!(err.contains(why) && err.contains(bad), "{bad}: {err}");
        }
        let dir = tempfile::tempdir().unwrap();
        let root = human_set(dir.path());
        let err = run(&cli(&["stats", root.to_str().unwrap(), "--shard", "0/2"]).unwrap()).unwrap_err();
        assert!(err.to_string().contains("--out"), "{err}");
        let junk = dir.path().join("junk.state");
        std::fs::write(&junk, b"not a state").unwrap();
        let err = run(&cli(&["stats-merge", junk.to_str().unwrap()]).unwrap()).unwrap_err();
        assert!(err.to_string().contains("not a `trihands-stats-shard/2`"), "{err}");
    }
}
