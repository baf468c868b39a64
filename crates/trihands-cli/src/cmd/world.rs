//! The demo's synthetic-world pipeline: demonstrations → triangulation → MANO → datasets → cotraining →
//! closed-loop evaluation. Each stage writes its files under the output folder and uses only the
//! crates' public APIs.

use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use image::RgbImage;
use indicatif::{ProgressBar, ProgressStyle};
use nalgebra::{Rotation3, Translation3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use trihands_dataset::lerobot::ImageCell;
use trihands_dataset::trainset::{BuildConfig, RobotImportConfig, build_human, import_robot};
use trihands_dataset::{ActionSpace, HumanEpisode, Normalizer, RotationRepr, TrainSet};
use trihands_geometry::extent::{self, Axis};
use trihands_geometry::undistort::{Interpolation, RemapTable};
use trihands_geometry::{CameraModel, ImageSize, Pose};
use trihands_mano::ik::initial_guess;
use trihands_mano::{IkOptions, IkSolver, IkTarget, KeypointOrder, ManoModel, tool};
use trihands_policy::batch::{ImageBatch, Observation};
use trihands_policy::data::{
    EmbodimentData, SourceConfig, TrainSetSource, WRIST_SEED, augment_images, proprio_vector, to_absolute,
};
use trihands_policy::train::StepLog;
use trihands_policy::{Embodiment, Policy, PolicyConfig, PolicyStats, TrainConfig, Trainer};
use trihands_robot::StreamConfig;
use trihands_sim::human::{HumanRigConfig, record_human_demo_masked};
use trihands_sim::motion::{MotionStyle, top_down};
use trihands_sim::robot::{
    Controller, EpisodeConfig, EpisodeOutcome, RigConfig, RobotObservation, RobotRig, ScriptedExpert, keys,
    run_episode, write_demonstrations,
};
use trihands_sim::rollout::{RolloutRecord, SuccessTable, write_rollouts};
use trihands_sim::task::{EnvSpec, Split, TaskKind, TaskWorld};
use trihands_triangulation::{Hand, TakeConfig, triangulate_take};

/// How big a run is.
#[derive(Debug, Clone, Copy, Serialize, serde::Deserialize)]
pub struct Scale {
    /// Robot demonstrations per task (train environments).
    pub robot_demos: usize,
    /// Human demonstrations per task.
    pub human_demos: usize,
    /// Optimisation steps per policy.
    pub train_steps: usize,
    /// Minibatch size per embodiment.
    pub batch: usize,
    /// Evaluation episodes per task in unseen test environments.
    pub eval_test: usize,
    /// Evaluation episodes per task in (new seeds of) the training environments.
    pub eval_train: usize,
    /// Evaluation episodes per task in the demonstrations' own environments (at most one per demonstration).
    pub eval_seen: usize,
    /// Episode length limit (30 Hz steps).
    pub max_steps: usize,
    /// Robot demonstrations per task held out for validation (checkpoint selection).
    pub val_demos: usize,
    /// Validate (and keep the best checkpoint) every this many steps.
    pub val_every: usize,
    /// Peak learning rate (both parameter groups).
    pub lr: f64,
    /// Decay of the weights' moving average that validation, checkpoint selection and evaluation use
    /// (0: none).
    pub ema_decay: f64,
}

impl Scale {
    /// The `--quick` run (CI) and the default run.
    pub fn new(quick: bool) -> Self {
        if quick {
            Self {
                robot_demos: 3,
                human_demos: 3,
                train_steps: 120,
                batch: 8,
                eval_test: 3,
                eval_train: 2,
                eval_seen: 2,
                max_steps: 150,
                val_demos: 1,
                val_every: 60,
                lr: DEMO_LR,
                ema_decay: DEMO_EMA_DECAY,
            }
        } else {
            Self {
                robot_demos: 64,
                human_demos: 16,
                train_steps: 14_000,
                batch: 16,
                eval_test: 20,
                eval_train: 20,
                eval_seen: 20,
                max_steps: 240,
                val_demos: 2,
                val_every: 250,
                lr: DEMO_LR,
                ema_decay: DEMO_EMA_DECAY,
            }
        }
    }
}

/// Seeds: every environment is drawn from its own range, so no evaluation environment is ever a
/// demonstration environment.
const ROBOT_SEED: u64 = 0;
const HUMAN_SEED: u64 = 10_000;
const EVAL_TEST_SEED: u64 = 50_000;
const EVAL_TRAIN_SEED: u64 = 90_000;
const VAL_SEED: u64 = 1_000;
const FPS: u32 = 30;
/// Chunk positions relative to the current (measured) position (see `SourceConfig::relative_positions`;
/// openpi's delta actions), so a chunk starts where the arm is; off: the paper's absolute camera-frame
/// positions. Rotations and grasps stay absolute.
const RELATIVE_POSITIONS: bool = true;
/// Refused chunks an evaluation episode survives (the arm holds one step and the policy is asked again).
const MAX_REFUSALS: usize = 10;

/// The demo's policy ([`trihands_pipeline::presets::demo_policy_config`]).
pub fn demo_policy_config() -> PolicyConfig {
    trihands_pipeline::presets::demo_policy_config()
}

fn bar(len: usize, what: &str) -> ProgressBar {
    let b = ProgressBar::new(len as u64);
    b.set_style(
        ProgressStyle::with_template(&format!("  {what} {{bar:30}} {{pos}}/{{len}} {{elapsed}}"))
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    b
}

/// Writes a PNG atomically.
pub(crate) fn save_png(image: &RgbImage, path: &Path) -> Result<()> {
    let bytes = trihands_dataset::image::encode_png(image)?;
    crate::cmd::write_atomic(path, &bytes)
}

fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    crate::cmd::write_atomic(path, serde_json::to_string_pretty(value)?.as_bytes())
}

/// Everything the stages hand on.
pub struct World {
    /// The robot rig.
    pub rig: RobotRig,
    /// Run size.
    pub scale: Scale,
    /// Robot training set.
    pub robot_set: Option<TrainSet>,
    /// Human training set.
    pub human_set: Option<TrainSet>,
    /// Trained policies by arm name.
    pub policies: Vec<TrainedPolicy>,
    /// Training seeds per arm (`trihands demo --seeds K`).
    pub seeds: usize,
    /// Robot action normaliser (to decode predictions).
    pub robot_normalizer: Option<Normalizer>,
    /// Sample chunks from zero noise (the flow's deterministic sample) instead of seeded noise.
    pub zero_noise: bool,
    /// Blend the first steps of each chunk from the measured pose (see `StreamConfig::blend_steps`).
    pub blend_steps: usize,
    /// The robot demonstrations, in LeRobot episode order.
    pub demo_episodes: Vec<DemoEpisode>,
    /// The policy configuration every arm trains.
    pub config: PolicyConfig,
    /// The arms to train: name and whether it cotrains on human data.
    pub arms: Vec<(String, bool)>,
}

impl World {
    /// A fresh world state for `scale` with the default rig.
    pub fn new(scale: Scale) -> Result<Self> {
        Self::with_rig(scale, &RigConfig::default())
    }

    /// A fresh world state for `scale` with the robot's cameras and placement from `rig`.
    pub fn with_rig(scale: Scale, rig: &RigConfig) -> Result<Self> {
        Ok(Self {
            rig: RobotRig::new(rig)?,
            scale,
            robot_set: None,
            human_set: None,
            policies: Vec::new(),
            seeds: 1,
            robot_normalizer: None,
            zero_noise: true,
            blend_steps: 0,
            demo_episodes: Vec::new(),
            config: demo_policy_config(),
            arms: ARMS.iter().map(|(n, c)| (n.to_string(), *c)).collect(),
        })
    }
}

fn robot_source() -> SourceConfig {
    SourceConfig {
        ego_key: keys::EGO.into(),
        wrist_key: Some(keys::WRIST.into()),
        gripper_key: Some(keys::GRIPPER.into()),
        relative_positions: RELATIVE_POSITIONS,
    }
}

fn build_config() -> BuildConfig {
    BuildConfig { space: ActionSpace { rotation: RotationRepr::SixD }, ..BuildConfig::default() }
}

/// Stage: the scripted robot expert in training environments, through the CAN stack, written as a
/// LeRobot v3.0 dataset, then imported as the robot training set.
pub fn robot_stage(out: &Path, w: &mut World) -> Result<String> {
    let mut episodes: Vec<DemoEpisode> = Vec::new();
    for task in TaskKind::ALL {
        for i in 0..w.scale.robot_demos {
            let spec = EnvSpec { task, split: Split::Train, seed: ROBOT_SEED + i as u64 };
            episodes.push(DemoEpisode { spec, validation: false, style_seed: None });
        }
        for i in 0..w.scale.val_demos {
            let spec = EnvSpec { task, split: Split::Train, seed: VAL_SEED + i as u64 };
            episodes.push(DemoEpisode { spec, validation: true, style_seed: None });
        }
    }
    record_robot_demos(out, w, episodes)
}

/// Records `episodes` with the scripted expert, writes them as LeRobot v3.0 under `out/robot/demos` and
/// imports them as the robot training set `out/datasets/robot`.
pub fn record_robot_demos(out: &Path, w: &mut World, episodes: Vec<DemoEpisode>) -> Result<String> {
    let dir = out.join("robot");
    // Refused before any work: folders in the way that the demo did not write.
    check_replaceable(&[&dir.join("demos"), &out.join("datasets/robot")])?;
    std::fs::create_dir_all(&dir)?;
    let pb = bar(episodes.len(), "robot demos");
    let mut outcomes = Vec::new();
    for ep in &episodes {
        let mut expert = ScriptedExpert::new(expert_style(ep.style_seed.unwrap_or(ep.spec.seed)), 30);
        let cfg = EpisodeConfig::demonstration();
        let outcome = run_episode(&w.rig, ep.spec, &mut expert, &cfg)?;
        if !outcome.success {
            bail!("the scripted expert failed {:?}: {:?}", ep.spec, outcome.reason);
        }
        outcomes.push(outcome);
        pb.inc(1);
    }
    pb.finish_and_clear();
    let frames: usize = outcomes.iter().map(|o| o.frames.len()).sum();
    let lerobot_dir = dir.join("demos");
    let mut written = None;
    replace_dir(&lerobot_dir, |p| {
        written =
            Some(write_demonstrations(&outcomes, FPS, p).map_err(|e| {
                trihands_dataset::DatasetError::InvalidInput(format!("writing the demonstrations: {e}"))
            })?);
        Ok(())
    })?;
    let ds = written.context("demonstrations not written")?;
    write_json(&dir.join(EPISODES_FILE), &episodes)?;
    if let Some(first) = outcomes.first().and_then(|o| o.frames.first()) {
        save_png(&trihands_sim::overlay::upscale_nearest(&first.observation.ego, 8)?, &dir.join("example_ego.png"))?;
        save_png(
            &trihands_sim::overlay::upscale_nearest(&first.observation.wrist, 8)?,
            &dir.join("example_wrist.png"),
        )?;
    }
    let set = import_robot(
        &ds,
        &RobotImportConfig {
            carry: vec![keys::EGO.into(), keys::WRIST.into(), keys::GRIPPER.into()],
            // Proprioception is the measured pose, as on the arm (the commanded one leads it by a step).
            state_key: Some(keys::STATE.into()),
            ..RobotImportConfig::default()
        },
        &build_config(),
    )?;
    replace_dir(&out.join("datasets/robot"), |p| set.write(p))?;
    let n = set.len();
    w.robot_set = Some(set);
    w.demo_episodes = episodes;
    Ok(format!(
        "{} expert demonstrations ({} for training and {} held out for validation, all in training-palette \
         environments), {frames} frames, all successful, executed through IK, the safety envelope and \
         the Piper CAN protocol on the simulated arm; LeRobot v3.0 at `robot/demos` ({} episodes; \
         `robot/{EPISODES_FILE}` names each one's environment and role), imported into the robot training set \
         `datasets/robot` ({n} chunks; proprioception = the measured pose).  \n\
         Example views: `robot/example_ego.png`, `robot/example_wrist.png`.\n",
        w.demo_episodes.len(),
        w.demo_episodes.iter().filter(|e| !e.validation).count(),
        w.demo_episodes.iter().filter(|e| e.validation).count(),
        ds.episodes.len(),
    ))
}

/// One recorded robot demonstration: its environment, and whether it is held out for validation.
#[derive(Debug, Clone, Copy, Serialize, serde::Deserialize)]
pub struct DemoEpisode {
    /// The environment (the expert's motion style is drawn from `style_seed` or the environment's seed,
    /// see [`expert_style`]).
    pub spec: EnvSpec,
    /// Held out from training; its chunks give the validation loss that selects the checkpoint.
    pub validation: bool,
    /// Seed of the expert's motion style (default: the environment's seed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub style_seed: Option<u64>,
}

/// The demonstrations' episode list, in LeRobot episode order.
pub const EPISODES_FILE: &str = "episodes.json";

/// The scripted expert's motion style for an environment (a mild, seeded perturbation).
pub fn expert_style(seed: u64) -> MotionStyle {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xdead);
    MotionStyle::robot_jittered(&mut rng)
}

/// Fails unless every path may be replaced by [`replace_dir`].
fn check_replaceable(paths: &[&Path]) -> Result<()> {
    for p in paths {
        trihands_dataset::integrity::inspect_dataset_target(p)
            .with_context(|| format!("{} (the demo only replaces what it wrote)", p.display()))?;
    }
    Ok(())
}

/// Replaces a dataset folder the demo wrote before. A folder that is not a dataset trihands wrote (or holds
/// anything trihands did not write) is refused and left as it is
/// ([`trihands_dataset::integrity::inspect_dataset_target`], the rule of `policy train --out`).
fn replace_dir(path: &Path, write: impl FnOnce(&Path) -> trihands_dataset::Result<()>) -> Result<()> {
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent)?;
    }
    trihands_dataset::integrity::replace_dataset(path, write)
        .with_context(|| format!("replacing {} (the demo only replaces what it wrote)", path.display()))
}

/// What the human stages measured.
#[derive(Debug, Default, Serialize)]
pub struct HumanReport {
    /// Demonstrations recorded.
    pub demos: usize,
    /// Frames recorded.
    pub frames: usize,
    /// Hand-frames triangulated.
    pub triangulated: usize,
    /// Triangulation MPJPE against ground truth (mm) per demo.
    pub mpjpe_mm: Vec<f64>,
    /// MANO fit mean keypoint error (mm) per demo.
    pub mano_error_mm: Vec<f64>,
    /// Human tool-frame position error (mm) against the scripted tool, per demo.
    pub tool_error_mm: Vec<f64>,
    /// Episodes kept (contiguous runs of fitted frames).
    pub episodes: usize,
    /// Triangulation summaries per demo (drop reasons, camera counts, reprojection errors).
    pub triangulation: Vec<trihands_triangulation::TakeSummary>,
}

/// The source pixels a bilinear remap with `table` reads from an image of `source` size, with a one-pixel
/// margin (the taps of each output pixel are the 2×2 neighbourhood of its source position).
pub fn remap_footprint(table: &RemapTable, source: ImageSize) -> Vec<bool> {
    let (w, h) = (source.width as i64, source.height as i64);
    let mut mask = vec![false; (w * h).max(0) as usize];
    for (x, y) in table.map_x().iter().zip(table.map_y()) {
        if !(x.is_finite() && y.is_finite()) {
            continue;
        }
        let (x0, y0) = (x.floor() as i64, y.floor() as i64);
        for yy in (y0 - 1).max(0)..=(y0 + 2).min(h - 1) {
            for xx in (x0 - 1).max(0)..=(x0 + 2).min(w - 1) {
                mask[(yy * w + xx) as usize] = true;
            }
        }
    }
    mask
}

/// The human rig of the demo: the defaults with 1 % outliers (the triangulation's ≥ 95 %-of-joints rule
/// drops most frames whose ego view has two bad joints, and the ego camera is required).
fn human_rig(seed: u64) -> HumanRigConfig {
    HumanRigConfig { seed, outlier_prob: 0.01, ..HumanRigConfig::default() }
}

/// Stages: human demonstrations (scripted MANO hand, moving head, exo cameras, noisy 2-D keypoints) →
/// triangulation → MANO fit → tool frames → the human training set with undistorted, extent-matched images.
pub fn human_stage(out: &Path, w: &mut World, model_path: &Path) -> Result<String> {
    check_replaceable(&[&out.join("datasets/human")])?;
    let dir = out.join("human");
    std::fs::create_dir_all(&dir)?;
    let model = ManoModel::load(model_path)?;
    // The policy sees the human's fisheye undistorted into a pinhole with the robot ego camera's field of
    // view at the policy's resolution (extent matching).
    let size = w.rig.ego.image_size();
    let matched = extent::extent_matched_pinhole(&w.rig.ego, size)?;
    // Every demo's fisheye has the same model, so one remap serves all; only the fisheye pixels it reads
    // are ray-traced (the pinhole's narrow field of view is a small central window of the fisheye).
    let render_camera = trihands_sim::human::ego_render_camera(&human_rig(0))?;
    let table = RemapTable::build(&render_camera, &matched, &Rotation3::identity());
    let remap = table.prepare(render_camera.image_size(), Interpolation::Bilinear);
    let footprint = remap_footprint(&table, render_camera.image_size());
    let mut report = HumanReport::default();
    let specs: Vec<EnvSpec> = TaskKind::ALL
        .iter()
        .flat_map(|&task| {
            (0..w.scale.human_demos).map(move |i| EnvSpec { task, split: Split::Human, seed: HUMAN_SEED + i as u64 })
        })
        .collect();
    let pb = bar(specs.len(), "human demos");
    let mut episodes = Vec::new();
    let mut example: Option<(RgbImage, RgbImage)> = None;
    for spec in &specs {
        let mut rng = ChaCha8Rng::seed_from_u64(spec.seed);
        let style = MotionStyle::human_random(&mut rng);
        let start = Pose::from_parts(
            Translation3::new(
                rng.random_range(0.18..0.24),
                rng.random_range(-0.08..0.08),
                rng.random_range(0.12..0.18),
            ),
            top_down(style.tilt_rad),
        );
        let mut world = TaskWorld::new(*spec);
        let (trajectory, scenes) = world.demonstrate(&start, &style, FPS)?;
        let demo = record_human_demo_masked(&model, &scenes, &trajectory, &human_rig(spec.seed), Some(&footprint))?;
        report.demos += 1;
        report.frames += trajectory.len();

        // Triangulation.
        let result = triangulate_take(&demo.take, &TakeConfig::default())?;
        report.triangulation.push(result.summary.clone());
        let mut err = (0.0, 0usize);
        let mut fitted_frames = Vec::new();
        let mut targets = Vec::new();
        for row in result.rows.iter().filter(|r| r.hand == Hand::Right) {
            let f = row.frame as usize;
            if let Some(truth) = demo.keypoints_world.get(f) {
                for (j, p) in row.joints_world.iter().enumerate() {
                    if let Some(p) = p {
                        err.0 += (p - truth[j]).norm();
                        err.1 += 1;
                    }
                }
            }
            if row.joints_ego.iter().all(Option::is_some) {
                fitted_frames.push(f);
                targets.push(IkTarget::from_points(&row.joints_ego, KeypointOrder::EgoExo4d));
            }
        }
        report.triangulated += targets.len();
        report.mpjpe_mm.push(if err.1 > 0 { err.0 / err.1 as f64 * 1e3 } else { f64::NAN });
        let Some(first) = targets.first() else {
            pb.inc(1);
            continue;
        };

        // MANO fit, warm-started frame to frame, then the tool frame in the ego camera.
        let options = IkOptions { fit_shape: true, ..IkOptions::default() };
        let init = initial_guess(&model, first, options.flat_hand_mean)?;
        let fits = IkSolver::new(&model, options)?.fit_sequence(&targets, &init, |_| {})?;
        let summary = trihands_mano::BatchSummary::new(&fits);
        report.mano_error_mm.push(summary.mean_error * 1e3);
        let params: Vec<_> = fits.iter().map(|f| f.params.clone()).collect();
        let camera_from_tool = tool::tcp_poses(&model, &params)?;
        let tool_err: f64 = fitted_frames
            .iter()
            .zip(&camera_from_tool)
            .map(|(&f, p)| {
                ((demo.world_from_head[f] * p).translation.vector - trajectory.world_from_tool[f].translation.vector)
                    .norm()
            })
            .sum::<f64>()
            / camera_from_tool.len().max(1) as f64;
        report.tool_error_mm.push(tool_err * 1e3);

        // Images: fisheye → extent-matched pinhole.
        // Split into contiguous runs (a dropped frame breaks the run: chunks must not jump).
        let mut run: Vec<usize> = Vec::new();
        let mut runs = Vec::new();
        for (k, &f) in fitted_frames.iter().enumerate() {
            if run.last().is_some_and(|&last| fitted_frames[last] + 1 != f) {
                runs.push(std::mem::take(&mut run));
            }
            run.push(k);
        }
        runs.push(run);
        for run in runs.into_iter().filter(|r| r.len() > 30) {
            let mut images = Vec::with_capacity(run.len());
            for &k in &run {
                let f = fitted_frames[k];
                let pinhole = remap.apply(&demo.ego_images[f])?;
                if example.is_none() {
                    // The example shows the whole fisheye, rendered in full for this one frame.
                    let mut scene = scenes[f].clone();
                    scene.bodies.extend(trihands_sim::human::hand_bodies(&demo.keypoints_world[f]));
                    let mut fisheye =
                        trihands_sim::render::render(&scene, &demo.ego_render_camera, &demo.world_from_head[f]);
                    let px = trihands_sim::human::reproject(
                        &demo.ego_render_camera,
                        &demo.world_from_head[f],
                        &demo.keypoints_world[f],
                    );
                    trihands_sim::overlay::draw_hand(&mut fisheye, &px, [255, 255, 0]);
                    example = Some((fisheye, pinhole.clone()));
                }
                images.push(ImageCell {
                    bytes: trihands_dataset::image::encode_png(&pinhole)?,
                    path: format!("ego_{f:06}.png"),
                });
            }
            episodes.push(HumanEpisode {
                task: spec.task.instruction().to_string(),
                camera_from_tool: run.iter().map(|&k| camera_from_tool[k]).collect(),
                world_from_camera: run.iter().map(|&k| demo.world_from_head[fitted_frames[k]]).collect(),
                images: Some(images),
            });
        }
        pb.inc(1);
    }
    pb.finish_and_clear();
    report.episodes = episodes.len();
    if episodes.is_empty() {
        bail!("no human episode survived triangulation and fitting");
    }
    if let Some((fisheye, pinhole)) = &example {
        save_png(fisheye, &dir.join("example_fisheye_reprojected_hand.png"))?;
        save_png(&trihands_sim::overlay::upscale_nearest(pinhole, 8)?, &dir.join("example_extent_matched.png"))?;
    }
    let set =
        build_human(&episodes, FPS, &build_config(), serde_json::json!({ "source": "trihands-sim human demos" }))?;
    replace_dir(&out.join("datasets/human"), |p| set.write(p))?;
    write_json(&dir.join("summary.json"), &report)?;
    let mean = |v: &[f64]| {
        v.iter().filter(|x| x.is_finite()).sum::<f64>() / v.iter().filter(|x| x.is_finite()).count().max(1) as f64
    };
    // The robot ego camera sits where the human's head is, at the same field of view as the
    // extent-matched human pinhole, so z_robot = z_human (checked with the formula).
    let z_h = (Vector3::new(0.3, 0.0, 0.0) - w.rig.world_from_ego.translation.vector).norm();
    let z_r = extent::extent_matched_depth(z_h, &matched, &w.rig.ego, Axis::Vertical);
    let msg = format!(
        "{} human demonstrations ({} per task) in environments of their own palette (object colours, \
         tablecloths and textures disjoint from both the robot's training and test environments, as everyday human \
         video comes from unrelated kitchens), with random speed, curvature, approach side, pauses and wrist tilt; \
         {} frames seen by the Aria-like ego fisheye on a moving head and 4 exo cameras, 2-D keypoints with 1 px \
         noise, misses, outliers, swaps and occlusions.  \n\
         Triangulation: {} right-hand frames, MPJPE {:.2} mm (mean over demos). MANO fit: mean keypoint error \
         {:.2} mm; human tool frame vs the scripted tool: {:.2} mm.  \n\
         {} contiguous episodes → human training set `datasets/human` ({} chunks, re-expressed in the current \
         head frame). Images: fisheye {}² → extent-matched pinhole {}² (fx = {:.2}); matched robot camera depth \
         {z_r:.3} m for a human depth of {z_h:.3} m.  \n\
         Example: `human/example_fisheye_reprojected_hand.png` (ground-truth hand reprojected in yellow), \
         `human/example_extent_matched.png`; numbers in `human/summary.json`.\n",
        report.demos,
        w.scale.human_demos,
        report.frames,
        report.triangulated,
        mean(&report.mpjpe_mm),
        mean(&report.mano_error_mm),
        mean(&report.tool_error_mm),
        report.episodes,
        set.len(),
        example.as_ref().map_or(0, |e| e.0.width()),
        size.width,
        matched.fx,
    );
    w.human_set = Some(set);
    Ok(msg)
}

/// The demo's optimisation settings. Both learning rates are the same: the demo's vision tower starts
/// from random weights, so SigLIP's fine-tuning rate (3e-5, for a pretrained tower) would leave it
/// nearly untrained (`policy.md` §7).
pub fn demo_train_config(scale: &Scale, cotrain: bool, seed: u64) -> TrainConfig {
    let lr = scale.lr;
    TrainConfig {
        steps: scale.train_steps,
        batch_size: scale.batch,
        lr_vision: lr,
        lr_rest: lr,
        warmup_steps: (scale.train_steps / 20).max(1),
        ema_decay: scale.ema_decay,
        cotrain,
        seed,
        ..TrainConfig::default()
    }
}

/// Peak learning rate of the demo's policies.
const DEMO_LR: f64 = 2e-3;

/// Decay of the demo's weight average (an averaging horizon of about 1,000 steps).
const DEMO_EMA_DECAY: f64 = 0.999;

/// A trained policy of one arm and seed.
pub struct TrainedPolicy {
    /// Arm name.
    pub arm: String,
    /// Training seed.
    pub seed: u64,
    /// The policy (selected weights).
    pub policy: Policy,
    /// Per-step log (empty when loaded from disk).
    pub history: Vec<StepLog>,
}

/// The first training seed; seed `k` of an arm is `FIRST_TRAIN_SEED + k`.
pub const FIRST_TRAIN_SEED: u64 = 7;

/// Checkpoint folder name of an arm's seed (`<arm>` with one seed, `<arm>-seed<s>` with several).
pub fn checkpoint_name(arm: &str, seed: u64, seeds: usize) -> String {
    if seeds <= 1 { arm.to_string() } else { format!("{arm}-seed{seed}") }
}

/// The two arms every comparison trains: name and whether it cotrains on human data.
pub const ARMS: [(&str, bool); 2] = [("cotrained", true), ("robot-only", false)];

/// What one training run produced.
pub struct TrainedArm {
    /// The policy at the selected step.
    pub policy: Policy,
    /// Per-step log.
    pub history: Vec<StepLog>,
    /// `(step, validation loss)` at every validation.
    pub validation: Vec<(usize, f64)>,
    /// The step whose weights were kept (lowest validation loss).
    pub selected_step: usize,
    /// Wall time (s).
    pub seconds: f64,
}

/// Trains one arm for `train.steps` steps, validating every `val_every` steps and at the end, and keeps
/// the weights with the lowest validation loss on the held-out robot episodes (the same rule for every
/// arm; ties keep the earlier step).
pub fn train_arm(
    config: &PolicyConfig,
    train: TrainConfig,
    mut source: TrainSetSource,
    val_batches: &[trihands_policy::batch::TrainBatch],
    val_every: usize,
    pb: &ProgressBar,
    on_step: &dyn Fn(usize),
) -> Result<TrainedArm> {
    let device = trihands_policy::device::parse_device("flex")?;
    let steps = train.steps;
    let mut trainer = Trainer::new(config.clone(), train, PolicyStats::identity(config), &device)?;
    let t = Instant::now();
    let mut validation = Vec::new();
    // The evaluated weights (the moving average when the run keeps one) of the best validation so far.
    let mut best: Option<(f64, usize, trihands_policy::model::PolicyModel)> = None;
    for s in 0..steps {
        trainer.step(&mut source)?;
        pb.inc(1);
        let done = s + 1;
        on_step(done);
        if !val_batches.is_empty() && (done % val_every.max(1) == 0 || done == steps) {
            let loss = trainer.validate(val_batches, VAL_NOISE_SEED)?;
            validation.push((done, loss));
            if best.as_ref().is_none_or(|(b, _, _)| loss < *b) {
                best = Some((loss, done, trainer.eval_model()));
            }
        }
    }
    pb.finish_and_clear();
    let seconds = t.elapsed().as_secs_f64();
    let (selected_step, model) = match best {
        Some((_, step, model)) => (step, model),
        None => (steps, trainer.eval_model()),
    };
    let mut policy = Policy::new(model, trainer.stats.clone(), &trainer.device().clone().inner());
    // The checkpoint records the robot set's decoding, so `policy act --observation` runs it too.
    policy.data = Some(trihands_policy::TrainingData {
        robot: vec![trihands_policy::TrainingSetInfo {
            samples: source.robot.len,
            dropped: source.robot.dropped,
            ..ChunkDecoder::new(&source.robot.normalizer).set
        }],
        human: source
            .human
            .as_ref()
            .map(|h| trihands_policy::TrainingSetInfo {
                path: "datasets/human".into(),
                source: SourceConfig {
                    ego_key: "observation.images.ego".into(),
                    wrist_key: None,
                    gripper_key: None,
                    relative_positions: RELATIVE_POSITIONS,
                },
                space: ActionSpace { rotation: RotationRepr::SixD },
                normalizer: h.normalizer.clone(),
                samples: h.len,
                dropped: h.dropped,
            })
            .into_iter()
            .collect(),
    });
    Ok(TrainedArm { policy, history: trainer.history.clone(), validation, selected_step, seconds })
}

/// Every arm of `arms` with `seeds` training seeds.
pub fn arm_jobs(arms: &[(String, bool)], seeds: usize) -> Vec<ArmJob> {
    (0..seeds.max(1) as u64)
        .flat_map(|k| {
            arms.iter().map(move |(name, cotrain)| ArmJob {
                name: name.to_string(),
                cotrain: *cotrain,
                seed: FIRST_TRAIN_SEED + k,
            })
        })
        .collect()
}

/// One training run of a comparison: an arm and its seed.
#[derive(Debug, Clone)]
pub struct ArmJob {
    /// Arm name (`cotrained`, `robot-only`).
    pub name: String,
    /// Whether the arm cotrains on human data.
    pub cotrain: bool,
    /// Training seed (weights, batches, noise).
    pub seed: u64,
}

/// One progress bar per job, shown together.
pub fn job_bars(scale: &Scale, jobs: &[ArmJob]) -> (indicatif::MultiProgress, Vec<ProgressBar>) {
    let multi = indicatif::MultiProgress::new();
    let bars = jobs.iter().map(|j| multi.add(bar(scale.train_steps, &format!("{} seed {}", j.name, j.seed)))).collect();
    (multi, bars)
}

/// One training run: `job`'s arm and seed on `robot` (and `human` when it cotrains); `on_step` is told
/// every completed step.
#[allow(clippy::too_many_arguments)]
pub fn train_job(
    config: &PolicyConfig,
    scale: &Scale,
    job: &ArmJob,
    robot: &EmbodimentData,
    human: &EmbodimentData,
    val_batches: &[trihands_policy::batch::TrainBatch],
    bar: &ProgressBar,
    on_step: &dyn Fn(usize),
) -> Result<TrainedArm> {
    let train = demo_train_config(scale, job.cotrain, job.seed);
    let source =
        TrainSetSource { human: job.cotrain.then(|| human.clone()), robot: robot.clone(), augment: config.augment };
    train_arm(config, train, source, val_batches, scale.val_every, bar, on_step)
}

/// Trains `jobs` on threads of this process, one per core. Every run draws only from its own seed, so
/// the results do not depend on the scheduling; but burn's autodiff serialises the threads (see
/// [`crate::cmd::worker`]), so the demo and the experiments use worker processes where they can.
pub fn train_jobs(
    config: &PolicyConfig,
    scale: &Scale,
    jobs: &[ArmJob],
    robot: &EmbodimentData,
    human: &EmbodimentData,
    val_batches: &[trihands_policy::batch::TrainBatch],
) -> Result<Vec<TrainedArm>> {
    let (_multi, bars) = job_bars(scale, jobs);
    one_per_core(jobs.len(), |i| {
        let out = train_job(config, scale, &jobs[i], robot, human, val_batches, &bars[i], &|_| {});
        bars[i].finish();
        out
    })
}

/// Runs `run(0..n)` on scoped threads, at most one per core, each taking the next index when done;
/// the results in index order.
pub fn one_per_core<T: Send>(n: usize, run: impl Fn(usize) -> Result<T> + Sync) -> Result<Vec<T>> {
    let workers = std::thread::available_parallelism().map_or(1, |c| c.get()).min(n).max(1);
    let next = std::sync::atomic::AtomicUsize::new(0);
    let results: std::sync::Mutex<Vec<Option<Result<T>>>> = std::sync::Mutex::new((0..n).map(|_| None).collect());
    std::thread::scope(|scope| {
        for _ in 0..workers {
            scope.spawn(|| {
                loop {
                    let i = next.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
                    if i >= n {
                        break;
                    }
                    let out = run(i);
                    if let Ok(mut r) = results.lock() {
                        r[i] = Some(out);
                    }
                }
            });
        }
    });
    let results = results.into_inner().map_err(|_| anyhow::anyhow!("a worker thread panicked"))?;
    results.into_iter().map(|r| r.unwrap_or_else(|| Err(anyhow::anyhow!("a job did not run")))).collect()
}

/// Noise and flow times of the validation loss (fixed, so that checkpoints compare on equal terms).
const VAL_NOISE_SEED: u64 = 77;

/// The robot training set's samples, split into training and validation by episode.
pub fn robot_splits(
    set: &TrainSet,
    episodes: &[DemoEpisode],
    config: &PolicyConfig,
) -> Result<(EmbodimentData, EmbodimentData)> {
    split_robot(&robot_data(set, config)?, set, episodes)
}

/// Every sample of the robot training set, decoded for the policy.
pub fn robot_data(set: &TrainSet, config: &PolicyConfig) -> Result<EmbodimentData> {
    Ok(EmbodimentData::from_trainset(set, Embodiment::Robot, &robot_source(), config)?)
}

/// `all` (decoded from `set`) split into training and validation samples by episode.
pub fn split_robot(
    all: &EmbodimentData,
    set: &TrainSet,
    episodes: &[DemoEpisode],
) -> Result<(EmbodimentData, EmbodimentData)> {
    if episodes.len() != set.dataset.episodes.len() {
        bail!(
            "the robot set has {} episodes but the episode list names {}: rerun the robot stage",
            set.dataset.episodes.len(),
            episodes.len()
        );
    }
    let val_rows: Vec<std::ops::Range<usize>> =
        set.dataset.episodes.iter().zip(episodes).filter(|(_, e)| e.validation).map(|(m, _)| m.from..m.to).collect();
    let is_val = |r: usize| val_rows.iter().any(|range| range.contains(&r));
    Ok((all.filter_rows(|r| !is_val(r)), all.filter_rows(is_val)))
}

/// Fixed validation minibatches: every `stride`-th sample, in batches of `batch`.
pub fn validation_batches(
    data: &EmbodimentData,
    batch: usize,
    max_batches: usize,
) -> Result<Vec<trihands_policy::batch::TrainBatch>> {
    if data.len == 0 {
        return Ok(Vec::new());
    }
    let n = (batch * max_batches).min(data.len);
    let stride = (data.len / n.max(1)).max(1);
    let indices: Vec<usize> = (0..data.len).step_by(stride).take(n).collect();
    indices.chunks(batch.max(1)).map(|c| Ok(data.batch(c)?)).collect()
}

/// Reads `out/robot/episodes.json` (which demonstration was recorded where) unless already known.
pub fn load_demo_episodes(out: &Path, w: &mut World) -> Result<()> {
    if w.demo_episodes.is_empty() {
        let path = out.join("robot").join(EPISODES_FILE);
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("reading {} (run the robot stage first)", path.display()))?;
        w.demo_episodes = serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    }
    Ok(())
}

/// Every sample of the human training set, decoded for the policy.
pub fn human_data(set: &TrainSet, config: &PolicyConfig) -> Result<EmbodimentData> {
    Ok(EmbodimentData::from_trainset(
        set,
        Embodiment::Human,
        &SourceConfig {
            ego_key: "observation.images.ego".into(),
            wrist_key: None,
            gripper_key: None,
            relative_positions: RELATIVE_POSITIONS,
        },
        config,
    )?)
}

/// Stage: cotraining and robot-only training of the small flow-matching policy.
pub fn train_stage(out: &Path, w: &mut World) -> Result<String> {
    train_stage_into(out, out, w)
}

/// [`train_stage`] reading the datasets under `data` and writing under `out`.
pub fn train_stage_into(data: &Path, out: &Path, w: &mut World) -> Result<String> {
    let config = w.config.clone();
    // Run on its own, the stage reads the training sets the earlier stages wrote.
    if w.robot_set.is_none() {
        w.robot_set = Some(TrainSet::open(&data.join("datasets/robot")).context("run the robot stage first")?);
    }
    if w.human_set.is_none() {
        w.human_set = Some(TrainSet::open(&data.join("datasets/human")).context("run the human stage first")?);
    }
    load_demo_episodes(data, w)?;
    let robot_set = w.robot_set.as_ref().context("no robot training set")?;
    let human_set = w.human_set.as_ref().context("no human training set")?;
    let (robot, robot_val) = robot_splits(robot_set, &w.demo_episodes, &config)?;
    let human = human_data(human_set, &config)?;
    let val_batches = validation_batches(&robot_val, 32, 4)?;
    w.robot_normalizer = Some(robot.normalizer.clone());
    std::fs::create_dir_all(out.join("datasets"))?;
    plot_marginals(out, robot_set, human_set)?;
    let mut lines = Vec::new();
    let jobs = arm_jobs(&w.arms, w.seeds);
    let dirs: Vec<std::path::PathBuf> =
        jobs.iter().map(|j| out.join("policies").join(checkpoint_name(&j.name, j.seed, w.seeds))).collect();
    let (trained, saved) = match crate::cmd::worker::worker_executable().filter(|_| jobs.len() > 1) {
        Some(exe) => {
            let (_multi, bars) = job_bars(&w.scale, &jobs);
            let scratch = out.join("policies");
            (crate::cmd::worker::train_in_processes(&exe, data, &scratch, w, &jobs, &dirs, &bars)?, true)
        }
        None => (train_jobs(&config, &w.scale, &jobs, &robot, &human, &val_batches)?, false),
    };
    for ((job, arm), dir) in jobs.iter().zip(trained).zip(&dirs) {
        let cotrain = job.cotrain;
        let name = checkpoint_name(&job.name, job.seed, w.seeds);
        if !saved {
            save_policy(&arm, dir)?;
        }
        let tail = |f: fn(&StepLog) -> Option<f64>| {
            let v: Vec<f64> = arm.history.iter().rev().take(20).filter_map(f).collect();
            if v.is_empty() { f64::NAN } else { v.iter().sum::<f64>() / v.len() as f64 }
        };
        let best = arm.validation.iter().find(|(s, _)| *s == arm.selected_step).map_or(f64::NAN, |v| v.1);
        lines.push(format!(
            "* **{name}**: {} steps, batch {} {}, {:.1} s ({:.0} ms/step); final robot loss {:.4}{}; lowest \
             validation loss {best:.4} at step {} (the kept weights); checkpoint `policies/{name}`",
            w.scale.train_steps,
            w.scale.batch,
            if cotrain { "human + robot" } else { "robot" },
            arm.seconds,
            arm.seconds * 1e3 / w.scale.train_steps as f64,
            tail(|l| Some(l.robot)),
            if cotrain { format!(", human loss {:.4}", tail(|l| l.human)) } else { String::new() },
            arm.selected_step,
        ));
        w.policies.push(TrainedPolicy {
            arm: job.name.clone(),
            seed: job.seed,
            policy: arm.policy,
            history: arm.history,
        });
    }
    plot_losses(&w.policies, &out.join("policies/loss.png"))?;
    Ok(format!(
        "Policy: {} parameters (tiny configuration at {}² ego / {}² wrist images, Transfusion-style shared \
         attention with modality experts, separate embodiment heads, Beta(1.5, 1) flow-matching times), on {} \
         robot and {} human chunks ({} robot and {} human dropped by the 1st–99th percentile filter); {} robot \
         validation chunks from held-out demonstrations select each arm's checkpoint.  \n{}  \n\
         Curves: `policies/loss.png` (robot and human flow loss of each arm); validation losses and the kept \
         step: `policies/<arm>/validation.csv`.  \n\
         Action marginals: `datasets/marginals.png` (blue human, orange robot; top raw camera-frame xyz, bottom \
         normalised).\n",
        config.num_params(),
        config.vision.image_size,
        config.wrist_image_size,
        robot.len,
        human.len,
        robot.dropped,
        human.dropped,
        robot_val.len,
        lines.join("\n"),
    ))
}

/// Writes a trained arm's checkpoint (config, the selected weights, statistics) with its loss and
/// validation logs.
pub fn save_policy(arm: &TrainedArm, dir: &Path) -> Result<()> {
    arm.policy.save(dir)?;
    trihands_policy::train::write_loss_csv(&arm.history, &dir.join("loss.csv"))?;
    let mut val = String::from("step,validation_loss,selected\n");
    for (step, loss) in &arm.validation {
        val.push_str(&format!("{step},{loss},{}\n", u8::from(*step == arm.selected_step)));
    }
    crate::cmd::write_atomic(&dir.join("validation.csv"), val.as_bytes())
}

fn plot_marginals(out: &Path, robot: &TrainSet, human: &TrainSet) -> Result<()> {
    let norm =
        |s: &TrainSet| s.stats.features.get(trihands_dataset::trainset::keys::ACTION).cloned().context("no stats");
    let d = robot.meta.config.space.dim();
    let plot = trihands_dataset::plot::marginals(
        &human.chunk_steps(),
        &robot.chunk_steps(),
        d,
        &norm(human)?,
        &norm(robot)?,
        40,
    )?;
    trihands_dataset::plot::save_png(&plot, &out.join("datasets/marginals.png"), 900, 500)?;
    Ok(())
}

fn plot_losses(policies: &[TrainedPolicy], path: &Path) -> Result<()> {
    use crate::cmd::plots::{Series, log_lines, smooth};
    let mut series = Vec::new();
    let several = policies.iter().any(|p| p.seed != FIRST_TRAIN_SEED);
    for (i, p) in policies.iter().enumerate() {
        let name = if several { format!("{} seed {}", p.arm, p.seed) } else { p.arm.clone() };
        let hist = &p.history;
        let robot: Vec<(f64, f64)> = hist.iter().map(|l| (l.step as f64, l.robot)).collect();
        series.push(Series { label: format!("{name}: robot loss"), points: smooth(&robot, 25), colour: i });
        let human: Vec<(f64, f64)> = hist.iter().filter_map(|l| Some((l.step as f64, l.human?))).collect();
        if !human.is_empty() {
            series.push(Series { label: format!("{name}: human loss"), points: smooth(&human, 25), colour: 2 + i });
        }
    }
    if series.is_empty() {
        return Ok(());
    }
    log_lines(
        path,
        "Flow-matching training loss (25-step moving average)",
        "optimisation step",
        "loss (log scale)",
        &series,
    )
}

/// Turns a normalised action chunk — the policy's output, or a training chunk exactly as the policy was
/// trained on it — into robot steps: relative positions made absolute with the normalised proprioception,
/// denormalised by the robot set's statistics, decoded by the action space. The policy and the replay
/// oracle share it, so the oracle proves this path.
#[derive(Clone)]
pub struct ChunkDecoder {
    set: trihands_policy::TrainingSetInfo,
}

impl ChunkDecoder {
    /// The demo's decoder for the robot set's normaliser.
    pub fn new(normalizer: &Normalizer) -> Self {
        Self {
            set: trihands_policy::TrainingSetInfo {
                path: "datasets/robot".into(),
                source: robot_source(),
                space: ActionSpace { rotation: RotationRepr::SixD },
                normalizer: normalizer.clone(),
                samples: 0,
                dropped: 0,
            },
        }
    }

    /// The normalised proprioception of an observation (measured TCP pose and gripper opening).
    pub fn proprio(&self, obs: &RobotObservation) -> Vec<f32> {
        let state = self.set.space.encode(&obs.camera_from_tcp, trihands_dataset::Grasp::NoOp);
        proprio_vector(&self.set.normalizer, &state, Some(obs.gripper_fraction))
    }

    /// Decodes `chunk` (`H·D` normalised values) given the normalised `proprio` it was predicted from, through
    /// the same path as `policy act` ([`trihands_pipeline::act::decode_chunk`]).
    pub fn decode(&self, chunk: &[f32], proprio: &[f32]) -> trihands_sim::Result<Vec<trihands_robot::ActionStep>> {
        let steps = trihands_pipeline::act::decode_chunk(&self.set, chunk, proprio)
            .map_err(|e| trihands_sim::SimError::InvalidConfig(format!("decoding a chunk: {e}")))?;
        Ok(steps.iter().map(trihands_pipeline::act::ChunkStep::to_action_step).collect())
    }
}

/// Rung a of the diagnosis ladder (the action-path oracle): replays one demonstration's own training
/// chunks — read back from the stored training set, normalised exactly as the policy is trained on them —
/// through the policy's decoding and execution path, re-planning from the chunk stored at the current
/// time step. If it fails, the bug is in frames, normalisation, decoding, IK or the executor, not in
/// learning.
pub struct ReplayController<'a> {
    data: &'a EmbodimentData,
    decoder: ChunkDecoder,
    rows: std::ops::Range<usize>,
}

impl<'a> ReplayController<'a> {
    /// Replays the samples of training-set rows `rows` (one episode) of `data`.
    pub fn new(data: &'a EmbodimentData, normalizer: &'a Normalizer, rows: std::ops::Range<usize>) -> Self {
        Self { data, decoder: ChunkDecoder::new(normalizer), rows }
    }
}

impl Controller for ReplayController<'_> {
    fn reset(&mut self, _world: &TaskWorld, _rig: &RobotRig) -> trihands_sim::Result<()> {
        Ok(())
    }

    fn act(&mut self, obs: &RobotObservation) -> trihands_sim::Result<Option<Vec<trihands_robot::ActionStep>>> {
        let row = self.rows.start + obs.step;
        if row >= self.rows.end {
            return Ok(None);
        }
        // A row the percentile filter dropped replays the nearest kept row before it.
        let Some(i) = (self.rows.start..=row).rev().find_map(|r| self.data.sample_of_row(r)) else {
            return Ok(None);
        };
        let Some((chunk, _, _)) = self.data.sample(i) else { return Ok(None) };
        let proprio = self.decoder.proprio(obs);
        Ok(Some(self.decoder.decode(chunk, &proprio)?))
    }
}

/// Drives the robot with a trained policy: observations → normalised proprio and images → a sampled chunk →
/// denormalised camera-frame TCP poses and ternary grasps.
pub struct PolicyController<'a> {
    policy: &'a Policy,
    decoder: ChunkDecoder,
    seed: u64,
    calls: u64,
    zero_noise: bool,
}

impl<'a> PolicyController<'a> {
    /// A controller sampling with noise seeds derived from `seed`, or from zero noise (the flow's
    /// deterministic "mode" sample) when `zero_noise`.
    pub fn new(policy: &'a Policy, normalizer: &'a Normalizer, seed: u64, zero_noise: bool) -> Self {
        Self { policy, decoder: ChunkDecoder::new(normalizer), seed, calls: 0, zero_noise }
    }
}

/// Samples a chunk for `obs` from zero noise (the flow's deterministic sample) or from noise seeded by `seed`.
fn sample_chunk(
    policy: &Policy,
    obs: &Observation,
    zero_noise: bool,
    seed: u64,
) -> trihands_policy::Result<trihands_policy::ActionChunk> {
    if zero_noise {
        let c = policy.config();
        policy.act_with_noise(obs, &vec![0.0; obs.batch() * c.horizon * c.dims(obs.embodiment).action_dim])
    } else {
        policy.act_seeded(obs, seed)
    }
}

/// Open-loop accuracy of a policy on training samples: mean position error of the first step and of the
/// whole chunk (m) and mean rotation error of the first step (rad), after denormalisation.
pub fn open_loop_error(
    policy: &Policy,
    data: &EmbodimentData,
    normalizer: &Normalizer,
    samples: usize,
    zero_noise: bool,
) -> Result<(f64, f64, f64)> {
    let space = ActionSpace { rotation: RotationRepr::SixD };
    let step = (data.len / samples.max(1)).max(1);
    let indices: Vec<usize> = (0..data.len).step_by(step).take(samples).collect();
    let batch = data.batch(&indices)?;
    let chunk = sample_chunk(policy, &batch.obs, zero_noise, 1)?;
    let pd = policy.config().robot.proprio_dim;
    let decode = |raw: &[f32], b: usize| -> Result<Pose> {
        let mut v: Vec<f64> = raw.iter().map(|&x| f64::from(x)).collect();
        if RELATIVE_POSITIONS {
            to_absolute(&mut v, &batch.obs.proprio[b * pd..(b + 1) * pd]);
        }
        normalizer.denormalize(&mut v);
        Ok(space.decode(&v)?.0)
    };
    let (h, d) = (chunk.horizon, chunk.dim);
    let (mut first, mut all, mut rot, mut n_all) = (0.0, 0.0, 0.0, 0usize);
    for b in 0..indices.len() {
        for k in 0..h {
            let o = (b * h + k) * d;
            if batch.pad[b * h + k] == 0.0 {
                continue;
            }
            let p = decode(&chunk.actions[o..o + d], b)?;
            let t = decode(&batch.actions[o..o + d], b)?;
            let e = (p.translation.vector - t.translation.vector).norm();
            all += e;
            n_all += 1;
            if k == 0 {
                first += e;
                rot += p.rotation.angle_to(&t.rotation);
            }
        }
    }
    let n = indices.len().max(1) as f64;
    Ok((first / n, all / n_all.max(1) as f64, rot / n))
}

fn chw(img: &RgbImage) -> Vec<f32> {
    trihands_dataset::image::chw_f32(img)
}

impl Controller for PolicyController<'_> {
    fn reset(&mut self, _world: &TaskWorld, _rig: &RobotRig) -> trihands_sim::Result<()> {
        self.calls = 0;
        Ok(())
    }

    fn act(&mut self, obs: &RobotObservation) -> trihands_sim::Result<Option<Vec<trihands_robot::ActionStep>>> {
        let fail = |e: String| trihands_sim::SimError::InvalidConfig(format!("policy: {e}"));
        let proprio = self.decoder.proprio(obs);
        let observation = Observation {
            ego: ImageBatch { data: chw(&obs.ego), batch: 1, channels: 3, size: obs.ego.width() as usize },
            wrist: Some(ImageBatch { data: chw(&obs.wrist), batch: 1, channels: 3, size: obs.wrist.width() as usize }),
            wrist_valid: vec![true],
            proprio: proprio.clone(),
            embodiment: Embodiment::Robot,
        };
        let seed = self.seed.wrapping_mul(1_000_003).wrapping_add(self.calls);
        self.calls += 1;
        let mut observation = observation;
        if let Some(augment) = &self.policy.config().augment {
            // Test-time augmentation: the training pipeline and parameters, seeded per call.
            augment_images(&mut observation.ego, augment, seed).map_err(|e| fail(e.to_string()))?;
            if let Some(w) = observation.wrist.as_mut() {
                augment_images(w, augment, seed ^ WRIST_SEED).map_err(|e| fail(e.to_string()))?;
            }
        }
        let chunk = sample_chunk(self.policy, &observation, self.zero_noise, seed).map_err(|e| fail(e.to_string()))?;
        Ok(Some(self.decoder.decode(&chunk.actions, &proprio)?))
    }
}

/// Stage: closed-loop evaluation of every policy in unseen test environments and new training
/// environments; rollouts in JSONL, the paper's table.
pub fn eval_stage(out: &Path, w: &mut World) -> Result<(String, SuccessTable)> {
    let dir = out.join("eval");
    std::fs::create_dir_all(&dir)?;
    // Run on its own, the stage reads the checkpoints and the robot set's normaliser from disk.
    if w.robot_normalizer.is_none() {
        let stats = trihands_dataset::StatsFile::load(&out.join("datasets/robot/meta/trihands_stats.json"))
            .context("run the robot stage first")?;
        w.robot_normalizer = stats.features.get(trihands_dataset::trainset::keys::ACTION).cloned();
    }
    if w.policies.is_empty() {
        let device = trihands_policy::device::parse_device("flex")?;
        for job in arm_jobs(&w.arms, w.seeds) {
            let dir = out.join("policies").join(checkpoint_name(&job.name, job.seed, w.seeds));
            let policy = Policy::load(&dir, &device)
                .with_context(|| format!("loading {} (run the policy stage first)", dir.display()))?;
            w.policies.push(TrainedPolicy { arm: job.name, seed: job.seed, policy, history: Vec::new() });
        }
    }
    load_demo_episodes(out, w)?;
    let normalizer = w.robot_normalizer.as_ref().context("no robot normaliser")?;
    // Open-loop accuracy on robot training samples: how far the sampled chunks are from the expert's.
    let robot_set = match &w.robot_set {
        Some(s) => s.clone(),
        None => TrainSet::open(&out.join("datasets/robot")).context("run the robot stage first")?,
    };
    // Decoded once: the oracle replays every episode, the open-loop error uses the training ones.
    let all = robot_data(&robot_set, &w.config)?;
    let (robot_data, _) = split_robot(&all, &robot_set, &w.demo_episodes)?;
    let stream = StreamConfig { blend_steps: w.blend_steps, ..StreamConfig::default() };
    let oracle = replay_oracle(w, &robot_set, &all, normalizer, &stream)?;
    let mut open_loop = Vec::new();
    for p in &w.policies {
        let (first, all, rot) = open_loop_error(&p.policy, &robot_data, normalizer, 64, w.zero_noise)?;
        open_loop.push(format!(
            "{} (seed {}): first step {:.1} mm / {:.3} rad, whole chunk {:.1} mm",
            p.arm,
            p.seed,
            first * 1e3,
            rot,
            all * 1e3
        ));
    }
    let mut specs = Vec::new();
    for task in TaskKind::ALL {
        specs.extend((0..w.scale.eval_test).map(|i| EnvSpec {
            task,
            split: Split::Test,
            seed: EVAL_TEST_SEED + i as u64,
        }));
        specs.extend(seen_specs(&w.demo_episodes, task, w.scale.eval_seen));
        specs.extend((0..w.scale.eval_train).map(|i| EnvSpec {
            task,
            split: Split::Train,
            seed: EVAL_TRAIN_SEED + i as u64,
        }));
    }
    let cfg = eval_episode_config(w);
    let jobs: Vec<EvalJob> = w
        .policies
        .iter()
        .map(|p| EvalJob { arm: p.arm.clone(), train_seed: (w.seeds > 1).then_some(p.seed), policy: &p.policy })
        .collect();
    let seeds: Vec<u64> = specs.iter().map(|s| s.seed).collect();
    let results = evaluate(&w.rig, normalizer, &jobs, &specs, &seeds, &cfg, w.zero_noise)?;
    let refusals: usize = results.iter().map(|(_, o)| o.refusals).sum();
    let records: Vec<RolloutRecord> = results.into_iter().map(|(r, _)| r).collect();
    let log = dir.join("rollouts.jsonl");
    write_rollouts(&log, &records)?;
    let table = SuccessTable::from_records(&records, 0.95)?;
    write_json(&dir.join("table.json"), &table)?;
    // One successful and one failed episode per arm (first seed) and task, replayed with the same seeds
    // and drawn with the chunks the policy predicted.
    for job in jobs.iter().filter(|j| j.train_seed.is_none_or(|s| s == FIRST_TRAIN_SEED)) {
        for task in TaskKind::ALL {
            for success in [true, false] {
                let Some(r) = records.iter().find(|r| {
                    r.policy == job.arm
                        && r.train_seed == job.train_seed
                        && r.task == task.name()
                        && r.success == success
                }) else {
                    continue;
                };
                let e = r.episode as usize;
                let mut ctrl = PolicyController::new(job.policy, normalizer, seeds[e], w.zero_noise);
                let (img, _) = crate::cmd::strips::record_strip(&w.rig, specs[e], &mut ctrl, &cfg)?;
                let name = format!("{}_{}_{}.png", job.arm, task.name(), if success { "success" } else { "failure" });
                save_png(&img, &dir.join(name))?;
            }
        }
    }
    plot_success(&table, &dir.join("success.png"))?;
    let safety = records.iter().filter(|r| r.reason.is_some()).count();
    // Why episodes ended early, by kind ("TCP jumps", "joint 1 needs", …), so a failure mode is visible.
    let mut kinds: std::collections::BTreeMap<String, usize> = std::collections::BTreeMap::new();
    for r in records.iter().filter_map(|r| r.reason.as_deref()) {
        let tail = r.split_once(": ").map_or(r, |(_, t)| t);
        let tail = tail.split_once(": ").map_or(tail, |(_, t)| t);
        let kind: String = tail.split_whitespace().take(2).collect::<Vec<_>>().join(" ");
        *kinds.entry(kind).or_default() += 1;
    }
    let kinds = if kinds.is_empty() {
        String::new()
    } else {
        format!(" ({})", kinds.iter().map(|(k, n)| format!("{n}× \"{k} …\"")).collect::<Vec<_>>().join(", "))
    };
    Ok((
        format!(
            "{} closed-loop episodes per policy (per task: {} unseen test environments, {} new layouts of the \
             training palette and {} of the demonstrations' own environments, `seen`; {} of each \
             {}-step chunk executed open loop through the executor on the simulated CAN arm; an episode ends at \
             success, after {} steps, or after more than {MAX_REFUSALS} refused chunks — a refused chunk sends \
             nothing, the arm holds one step and the policy is asked again). The safety envelope refused \
             {refusals} chunks in all; {safety} failed episodes end with a refusal{kinds}. \
             Rollouts: `eval/rollouts.jsonl` (recompute the table with `trihands eval report eval/rollouts.jsonl`); \
             bars: `eval/success.png`; one successful and one failed episode per policy and task: \
             `eval/<arm>_<task>_{{success,failure}}.png` (first, middle and last policy call: the ego frame, the \
             measured TCP as a white dot, the predicted chunk from green to red, its executed steps thick).  \n\
             Chunks are streamed from the last command (blending {} steps, then at most {:.0} mm and {:.2} rad \
             per step towards the prediction; the envelope checks what is sent).  \n\
             Action-path oracle (the demonstrations' own training chunks replayed through this path, rung a): \
             {}/{} demonstrations completed.  \n\
             Open-loop error on 64 robot training samples ({} sampling; the executor refuses a first step \
             beyond 30 mm or one needing more than 2.5 rad/s at a joint): {}.  \n\
             Failures: {}.\n",
            specs.len(),
            w.scale.eval_test,
            w.scale.eval_train,
            seen_specs(&w.demo_episodes, TaskKind::Pick, w.scale.eval_seen).len(),
            cfg.execute_steps,
            w.config.horizon,
            w.scale.max_steps,
            w.blend_steps,
            stream.max_step_m * 1e3,
            stream.max_step_rad,
            oracle.0,
            oracle.1,
            if w.zero_noise { "zero-noise" } else { "seeded-noise" },
            open_loop.join("; "),
            grasp_summary(&records),
        ),
        table,
    ))
}

/// The rollout logs' name of an environment: `seen` for the layouts the robot demonstrations were
/// recorded in (training palette, seeds below the validation range), else the split's name.
pub fn environment_name(spec: &EnvSpec) -> &'static str {
    if spec.split == Split::Train && spec.seed < VAL_SEED { "seen" } else { spec.split.name() }
}

/// The first `n` training (not validation) demonstration environments of `task`, for the convergence
/// check on the layouts the policy was trained on.
pub fn seen_specs(episodes: &[DemoEpisode], task: TaskKind, n: usize) -> Vec<EnvSpec> {
    let mut specs: Vec<EnvSpec> = Vec::new();
    for e in episodes.iter().filter(|e| !e.validation && e.spec.task == task) {
        if specs.len() < n && !specs.contains(&e.spec) {
            specs.push(e.spec);
        }
    }
    specs
}

/// Where failed episodes went wrong, per arm, task and split: how many never closed the gripper, and how
/// far the others were from the grasp point when they first closed (the capture radius is
/// [`trihands_sim::task::CAPTURE_RADIUS_M`]).
pub fn grasp_summary(records: &[RolloutRecord]) -> String {
    let mut groups: std::collections::BTreeMap<(String, String, String), Vec<&RolloutRecord>> =
        std::collections::BTreeMap::new();
    for r in records.iter().filter(|r| !r.success) {
        groups.entry((r.policy.clone(), r.task.clone(), r.environment.clone())).or_default().push(r);
    }
    let mut lines = Vec::new();
    for ((arm, task, env), failed) in &groups {
        let mut misses: Vec<f64> = failed
            .iter()
            .filter_map(|r| r.grasp_offset_m)
            .map(|o| (o[0] * o[0] + o[1] * o[1] + o[2] * o[2]).sqrt() * 1e3)
            .collect();
        misses.sort_by(f64::total_cmp);
        let never = failed.len() - misses.len();
        lines.push(match misses.get(misses.len() / 2) {
            None => format!("{arm} {task} {env}: {} failed, none closed the gripper", failed.len()),
            Some(m) => format!(
                "{arm} {task} {env}: {} failed, {never} never closed the gripper, the others first closed a \
                 median {m:.0} mm from the grasp point",
                failed.len()
            ),
        });
    }
    if lines.is_empty() { "no failed episodes".into() } else { lines.join("; ") }
}

/// How evaluation episodes run: the policy configuration's `execute` steps of each chunk open loop, streamed
/// from the last command, ending at success, the step limit or too many refusals.
pub fn eval_episode_config(w: &World) -> EpisodeConfig {
    EpisodeConfig {
        max_steps: w.scale.max_steps,
        execute_steps: w.config.execute,
        record: false,
        stop_on_success: true,
        max_refusals: MAX_REFUSALS,
        stream: Some(StreamConfig { blend_steps: w.blend_steps, ..StreamConfig::default() }),
    }
}

/// One policy to evaluate: its arm, its training seed (when an arm has several) and the policy.
pub struct EvalJob<'a> {
    /// Arm name (the rollout records' `policy`).
    pub arm: String,
    /// Training seed, when the arm was trained with several.
    pub train_seed: Option<u64>,
    /// The policy.
    pub policy: &'a Policy,
}

/// Runs every job on every environment of `specs`, episodes spread over the cores. Episode `i` of every
/// job uses environment `specs[i]` and samples with noise seeds drawn from `noise_seeds[i]` (unless
/// `zero_noise`): paired episodes across arms and seeds.
pub fn evaluate(
    rig: &RobotRig,
    normalizer: &Normalizer,
    jobs: &[EvalJob<'_>],
    specs: &[EnvSpec],
    noise_seeds: &[u64],
    cfg: &EpisodeConfig,
    zero_noise: bool,
) -> Result<Vec<(RolloutRecord, EpisodeOutcome)>> {
    if noise_seeds.len() != specs.len() {
        bail!("{} noise seeds for {} environments", noise_seeds.len(), specs.len());
    }
    use rayon::prelude::*;
    let pb = bar(jobs.len() * specs.len(), "closed-loop episodes");
    let pairs: Vec<(usize, usize)> = (0..jobs.len()).flat_map(|j| (0..specs.len()).map(move |e| (j, e))).collect();
    let out: Result<Vec<_>> = pairs
        .par_iter()
        .map(|&(j, e)| {
            let (job, spec) = (&jobs[j], specs[e]);
            let mut ctrl = PolicyController::new(job.policy, normalizer, noise_seeds[e], zero_noise);
            let outcome = run_episode(rig, spec, &mut ctrl, cfg)?;
            pb.inc(1);
            let record = RolloutRecord {
                policy: job.arm.clone(),
                task: spec.task.name().into(),
                environment: environment_name(&spec).into(),
                episode: e as u64,
                seed: spec.seed,
                success: outcome.success,
                steps: outcome.steps as u64,
                reason: if outcome.success { None } else { outcome.reason.clone() },
                train_seed: job.train_seed,
                grasp_offset_m: outcome.grasp_offset_m,
            };
            Ok((record, outcome))
        })
        .collect();
    pb.finish_and_clear();
    out
}

/// Rung a: replays every demonstration's training chunks in its own environment through the evaluation
/// path; returns `(successes, episodes)`.
pub fn replay_oracle(
    w: &World,
    set: &TrainSet,
    all: &EmbodimentData,
    normalizer: &Normalizer,
    stream: &StreamConfig,
) -> Result<(usize, usize)> {
    let pb = bar(w.demo_episodes.len(), "replay oracle");
    let mut successes = 0;
    for (meta, ep) in set.dataset.episodes.iter().zip(&w.demo_episodes) {
        let cfg = EpisodeConfig {
            max_steps: meta.length + 60,
            execute_steps: w.config.execute,
            record: false,
            stop_on_success: true,
            max_refusals: MAX_REFUSALS,
            stream: Some(*stream),
        };
        let mut ctrl = ReplayController::new(all, normalizer, meta.from..meta.to);
        let outcome = run_episode(&w.rig, ep.spec, &mut ctrl, &cfg)?;
        successes += usize::from(outcome.success);
        pb.inc(1);
    }
    pb.finish_and_clear();
    Ok((successes, w.demo_episodes.len()))
}

fn plot_success(table: &SuccessTable, path: &Path) -> Result<()> {
    crate::cmd::plots::success_bars(path, table)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The demo ray-traces only the fisheye pixels its undistortion reads: the pinhole images from an image
    /// that is black outside that footprint are bit-identical to those from the whole image.
    #[test]
    fn the_undistortion_reads_only_the_rendered_footprint() {
        let w = World::new(Scale::new(true)).unwrap();
        let camera = trihands_sim::human::ego_render_camera(&human_rig(0)).unwrap();
        let matched = extent::extent_matched_pinhole(&w.rig.ego, w.rig.ego.image_size()).unwrap();
        let table = RemapTable::build(&camera, &matched, &Rotation3::identity());
        let size = camera.image_size();
        let remap = table.prepare(size, Interpolation::Bilinear);
        let footprint = remap_footprint(&table, size);
        let share = footprint.iter().filter(|m| **m).count() as f64 / footprint.len() as f64;
        assert!(share > 0.0 && share < 0.25, "the footprint is {:.0}% of the fisheye", share * 100.0);
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let full = RgbImage::from_fn(size.width, size.height, |_, _| image::Rgb(rng.random::<[u8; 3]>()));
        let mut masked = full.clone();
        for (pixel, keep) in masked.pixels_mut().zip(&footprint) {
            if !keep {
                pixel.0 = [0, 0, 0];
            }
        }
        assert_eq!(remap.apply(&full).unwrap(), remap.apply(&masked).unwrap());
    }

    /// The demo's stages replace their dataset folders only when trihands wrote them (issue 19): a user's
    /// folder in the way is refused before any work, and left as it was.
    #[test]
    fn the_demo_replaces_only_the_folders_it_wrote() {
        let dir = tempfile::tempdir().unwrap();
        let robot = dir.path().join("datasets/robot");
        std::fs::create_dir_all(&robot).unwrap();
        std::fs::write(robot.join("thesis.tex"), b"mine").unwrap();
        let mut w = World::new(Scale { robot_demos: 1, val_demos: 0, ..Scale::new(true) }).unwrap();
        let err = format!("{:#}", robot_stage(dir.path(), &mut w).unwrap_err());
        assert!(err.contains("only replaces what it wrote") && err.contains("not a dataset trihands wrote"), "{err}");
        assert_eq!(std::fs::read(robot.join("thesis.tex")).unwrap(), b"mine");
        assert!(!dir.path().join("robot/demos").exists(), "refused before recording");
        let human = dir.path().join("datasets/human");
        std::fs::create_dir_all(&human).unwrap();
        std::fs::write(human.join("notes.md"), b"mine").unwrap();
        let err = format!("{:#}", human_stage(dir.path(), &mut w, Path::new("no-model.npz")).unwrap_err());
        assert!(err.contains("only replaces what it wrote"), "{err}");
        assert!(human.join("notes.md").exists());
        // A training set trihands wrote is replaced (twice over, nothing left behind).
        let src = trihands_dataset::LeRobotDataset::open(Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../fixtures/dataset/lerobot-tiny"
        )))
        .unwrap();
        let set = import_robot(&src, &RobotImportConfig::default(), &build_config()).unwrap();
        std::fs::remove_dir_all(&robot).unwrap();
        for _ in 0..2 {
            replace_dir(&robot, |p| set.write(p)).unwrap();
        }
        TrainSet::open(&robot).unwrap();
        let names: Vec<String> = std::fs::read_dir(dir.path().join("datasets"))
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert!(names.iter().all(|n| !n.starts_with('.')), "{names:?}");
    }

    /// Rung a of the diagnosis ladder: the demonstrations' own training chunks, read back from the stored
    /// training set and replayed through the policy's decoding and execution path, complete ≥ 95 % of the
    /// demonstrations.
    #[test]
    fn replay_oracle_completes_the_demonstrations() {
        let dir = tempfile::tempdir().unwrap();
        let scale = Scale { robot_demos: 3, val_demos: 1, ..Scale::new(true) };
        let mut w = World::new(scale).unwrap();
        robot_stage(dir.path(), &mut w).unwrap();
        // Read back from disk, as the evaluation stage does.
        let set = TrainSet::open(&dir.path().join("datasets/robot")).unwrap();
        let normalizer = set.stats.features.get(trihands_dataset::trainset::keys::ACTION).unwrap().clone();
        let stream = StreamConfig::default();
        let all = robot_data(&set, &demo_policy_config()).unwrap();
        let (ok, n) = replay_oracle(&w, &set, &all, &normalizer, &stream).unwrap();
        println!("replay oracle: {ok}/{n} demonstrations");
        assert_eq!(n, 8);
        assert!(ok * 100 >= 95 * n, "replay oracle completed {ok}/{n}");
    }

    #[test]
    fn seen_environments_are_the_training_demonstrations() {
        let ep = |task, seed, validation| DemoEpisode {
            spec: EnvSpec { task, split: Split::Train, seed },
            validation,
            style_seed: None,
        };
        let episodes = vec![
            ep(TaskKind::Pick, 0, false),
            ep(TaskKind::Pick, 1, false),
            ep(TaskKind::Pull, 0, false),
            ep(TaskKind::Pick, VAL_SEED, true),
        ];
        let seen = seen_specs(&episodes, TaskKind::Pick, 10);
        assert_eq!(seen.iter().map(|s| s.seed).collect::<Vec<_>>(), [0, 1]);
        assert_eq!(seen_specs(&episodes, TaskKind::Pick, 1).len(), 1);
        assert_eq!(environment_name(&seen[0]), "seen");
        assert_eq!(
            environment_name(&EnvSpec { task: TaskKind::Pick, split: Split::Train, seed: EVAL_TRAIN_SEED }),
            "train"
        );
        assert_eq!(environment_name(&EnvSpec { task: TaskKind::Pick, split: Split::Test, seed: 0 }), "test");
    }

    #[test]
    fn grasp_summary_counts_misses_and_open_grippers() {
        let rec = |success, offset: Option<[f64; 3]>| RolloutRecord {
            policy: "robot-only".into(),
            task: "pick".into(),
            environment: "train".into(),
            episode: 0,
            seed: 0,
            success,
            steps: 10,
            reason: None,
            train_seed: None,
            grasp_offset_m: offset,
        };
        let text = grasp_summary(&[
            rec(true, Some([0.0, 0.0, 0.0])),
            rec(false, None),
            rec(false, Some([0.03, 0.04, 0.0])),
            rec(false, Some([0.06, 0.08, 0.0])),
        ]);
        assert!(text.contains("3 failed, 1 never closed"), "{text}");
        assert!(text.contains("median 100 mm"), "{text}");
        assert_eq!(grasp_summary(&[rec(true, None)]), "no failed episodes");
    }
}
