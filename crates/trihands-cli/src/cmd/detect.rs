//! `trihands detect <take-dir> --detector DET.onnx --estimator EST.onnx [--out FILE] [--shard i/n]`: stages 1–2
//! (hand detector → crop → estimator → uncrop) on every frame of every camera of a trihands take, written as
//! the `keypoints.jsonl` that `trihands triangulate` reads, with scores, boxes and the estimator's MANO
//! initialisation (see `trihands_pipeline::detect`).

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use indicatif::{ProgressBar, ProgressStyle};
use trihands_hands::runtime::{HandDetector, HandEstimate, HandEstimator};
use trihands_hands::{DecodeConfig, Detection, onnx};
use trihands_pipeline::detect::{
    DetectConfig, DetectManifest, FRAMES_FOLDER, JointOrder, KEYPOINTS_FILE, TakeFrames, detect_take, records_to_jsonl,
    write_keypoints,
};
use trihands_triangulation::batch::Shard;
use trihands_triangulation::io::read_take_cameras;

use super::limits::{f64_in, usize_in};

/// The estimator's joint order.
#[derive(clap::ValueEnum, Clone, Copy, Debug)]
enum Order {
    /// OpenPose order (HaMeR, WiLoR), equal to Ego-Exo4D's: written as is.
    Openpose,
    /// "MANO + tips" (16 MANO joints, then the 5 tips), reordered to Ego-Exo4D.
    Mano,
}

/// Arguments of `trihands detect`.
#[derive(clap::Args, Debug)]
#[command(after_help = "Frames: for each camera of take.json, <frames>/<camera>.mp4 (needs the `video` \
feature) or a folder <frames>/<camera>/ of PNG/JPEG files whose names end in the frame number \
(frame_000012.png is frame 12); <frames> defaults to <take>/frame_aligned_videos. Cameras without frames are \
left out and listed.\n\nOutput: <take>/keypoints.jsonl (or --out), written atomically, with \
<stem>.detect.json next to it (format, SHA-256, models). An existing output is replaced only if trihands \
detect wrote it and it is unchanged; any other file is refused.\n\nShards: --shard i/n detects the frames f \
with f mod n = i and needs --out; the shards' files concatenated in any order are the whole run's lines, e.g.\n  \
for i in 0 1 2 3; do trihands detect take --detector d.onnx --estimator e.onnx --shard $i/4 --out \
take/kp.$i.jsonl; done\n  cat take/kp.*.jsonl > take/keypoints.jsonl")]
pub struct DetectArgs {
    /// A trihands take directory (take.json with the cameras and their calibrations).
    take: PathBuf,
    /// The hand detector (ONNX; YOLO rows [cx, cy, w, h, obj, left, right]).
    #[arg(long)]
    detector: PathBuf,
    /// The single-view hand estimator (ONNX; WiLoR / HaMeR style).
    #[arg(long)]
    estimator: PathBuf,
    /// The folder of per-camera videos or frame folders (default TAKE/frame_aligned_videos).
    #[arg(long)]
    frames: Option<PathBuf>,
    /// Output file (default TAKE/keypoints.jsonl; required with --shard).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Detect only shard i of n of the frames (frame f belongs to shard f mod n), e.g. `--shard 3/16`.
    #[arg(long)]
    shard: Option<String>,
    /// The detector's square input side (default: the model's `[1, 3, S, S]` input; 640, WiLoR's detector,
    /// where the model leaves it dynamic).
    #[arg(long, value_parser = usize_in(32, 4096))]
    detector_size: Option<usize>,
    /// The detector's rows have no objectness score: `[cx, cy, w, h, left, right]` (YOLOv8 exports).
    #[arg(long)]
    no_objectness: bool,
    /// Detections need a score above this (0 to 1).
    #[arg(long, default_value_t = 0.3, value_parser = f64_in(0.0, false, 1.0))]
    score_threshold: f64,
    /// NMS drops a box whose IoU with a kept box of its class exceeds this (0 to 1).
    #[arg(long, default_value_t = 0.7, value_parser = f64_in(0.0, false, 1.0))]
    iou_threshold: f64,
    /// The estimator's box enlargement before the square crop (HaMeR / WiLoR: 2.0).
    #[arg(long, default_value_t = 2.0, value_parser = f64_in(0.0, true, 10.0))]
    rescale: f64,
    /// The estimator's joint order.
    #[arg(long, value_enum, default_value = "openpose")]
    joint_order: Order,
    /// Frame rate of mp4 inputs (frame f is the frame at f / fps s).
    #[arg(long, default_value_t = 30, value_parser = usize_in(1, 1000))]
    fps: usize,
    /// Frames of every camera loaded and detected together (bounds memory).
    #[arg(long, default_value_t = 16, value_parser = usize_in(1, 4096))]
    batch_frames: usize,
}

/// A detector behind a box (the models are chosen at run time).
struct AnyDetector(Box<dyn HandDetector + Send>);

impl HandDetector for AnyDetector {
    fn detect(&mut self, image: &image::RgbImage) -> trihands_hands::Result<Vec<Detection>> {
        self.0.detect(image)
    }
}

/// An estimator behind a box.
struct AnyEstimator(Box<dyn HandEstimator + Send>);

impl HandEstimator for AnyEstimator {
    fn input_size(&self) -> u32 {
        self.0.input_size()
    }
    fn estimate(&mut self, crop: &image::RgbImage) -> trihands_hands::Result<HandEstimate> {
        self.0.estimate(crop)
    }
}

/// Loads the two models through ONNX Runtime (one pair per worker thread).
fn load_models(
    detector: &Path,
    estimator: &Path,
    input_size: Option<u32>,
    decode: &DecodeConfig,
) -> trihands_pipeline::Result<(AnyDetector, AnyEstimator)> {
    let mut yolo = onnx::yolo_detector(detector, *decode)?;
    if let Some(side) = input_size {
        yolo.input_size = side;
    }
    let estimator = onnx::OnnxEstimator::load(estimator, onnx::EstimatorConfig::default())?;
    Ok((AnyDetector(Box::new(yolo)), AnyEstimator(Box::new(estimator))))
}

/// Runs `trihands detect`.
pub fn run(args: &DetectArgs) -> anyhow::Result<()> {
    let shard = args.shard.as_deref().map(Shard::parse).transpose()?;
    let out = match (&args.out, shard) {
        (Some(out), _) => out.clone(),
        (None, None) => args.take.join(KEYPOINTS_FILE),
        (None, Some(_)) => bail!("--shard needs --out (one file per shard; concatenate them afterwards)"),
    };
    for (flag, path) in [("--detector", &args.detector), ("--estimator", &args.estimator)] {
        if !path.is_file() {
            bail!("{flag} {}: no such model file", path.display());
        }
    }
    let cameras = read_take_cameras(&args.take)?;
    // Refused before any work.
    trihands_pipeline::detect::check_replaceable(&out)?;
    let config = DetectConfig {
        crop: trihands_hands::CropConfig { rescale_factor: args.rescale, ..Default::default() },
        joint_order: match args.joint_order {
            Order::Openpose => JointOrder::OpenPose,
            Order::Mano => JointOrder::Mano,
        },
        batch_frames: args.batch_frames,
        fps: args.fps as u32,
    };
    let decode = DecodeConfig {
        score_threshold: args.score_threshold as f32,
        iou_threshold: args.iou_threshold as f32,
        objectness: !args.no_objectness,
        ..DecodeConfig::default()
    };
    let input_size = args.detector_size.map(|s| s as u32);
    // Load once here so that a bad model fails before any frame is read.
    drop(load_models(&args.detector, &args.estimator, input_size, &decode)?);
    let root = args.frames.clone().unwrap_or_else(|| args.take.join(FRAMES_FOLDER));
    let names: Vec<String> = cameras.cameras.iter().map(|c| c.name.clone()).collect();
    let frames = TakeFrames::locate(&root, &names, config.fps)?;
    let bar = if std::env::var_os("SLURM_JOB_ID").is_some() { ProgressBar::hidden() } else { ProgressBar::new(0) };
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} frames  {elapsed_precise}  eta {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let (records, summary) = detect_take(
        &cameras,
        &frames,
        shard,
        &config,
        || load_models(&args.detector, &args.estimator, input_size, &decode),
        &|p| {
            if let Some(total) = p.frames_total {
                bar.set_length(total);
            } else {
                bar.set_length(p.frames_done);
            }
            bar.set_position(p.frames_done);
        },
    )
    .with_context(|| format!("detecting hands in {}", args.take.display()))?;
    bar.finish_and_clear();
    let bytes = records_to_jsonl(&records)?;
    let manifest = DetectManifest {
        format: String::new(),
        sha256: String::new(),
        keypoints: String::new(),
        detector: args.detector.display().to_string(),
        estimator: args.estimator.display().to_string(),
        shard: args.shard.clone(),
        summary: summary.clone(),
    };
    write_keypoints(&out, &bytes, manifest)?;
    println!(
        "{}: {} frames, {} images, {} hands ({} with mano_init, {} crops skipped) → {}",
        cameras.name,
        summary.frames,
        summary.images,
        summary.hands,
        summary.with_mano_init,
        summary.skipped_crops,
        out.display()
    );
    if !summary.cameras_without_frames.is_empty() {
        eprintln!("cameras without frames under {}: {}", root.display(), summary.cameras_without_frames.join(", "));
    }
    Ok(())
}
