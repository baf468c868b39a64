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
use trihands_geometry::undistort::{Interpolation, PreparedRemap, RemapTable};
use trihands_geometry::{CameraModel, Pose};
use trihands_mano::ik::initial_guess;
use trihands_mano::{IkOptions, IkSolver, IkTarget, KeypointOrder, ManoModel, tool};
use trihands_policy::batch::{ImageBatch, Observation};
use trihands_policy::data::{EmbodimentData, SourceConfig, TrainSetSource, proprio_vector, to_absolute};
use trihands_policy::train::StepLog;
use trihands_policy::{Embodiment, Policy, PolicyConfig, PolicyStats, TrainConfig, Trainer};
use trihands_sim::human::{HumanRigConfig, record_human_demo};
use trihands_sim::motion::{MotionStyle, top_down};
use trihands_sim::robot::{
    Controller, EpisodeConfig, EpisodeOutcome, RigConfig, RobotObservation, RobotRig, ScriptedExpert, keys,
    run_episode, write_demonstrations,
};
use trihands_sim::rollout::{RolloutRecord, SuccessTable, write_rollouts};
use trihands_sim::task::{EnvSpec, Split, TaskKind, TaskWorld};
use trihands_triangulation::{Hand, TakeConfig, triangulate_take};

/// How big a run is.
#[derive(Debug, Clone, Copy, Serialize)]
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
    /// Episode length limit (30 Hz steps).
    pub max_steps: usize,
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
                max_steps: 150,
            }
        } else {
            Self {
                robot_demos: 16,
                human_demos: 16,
                train_steps: 2500,
                batch: 16,
                eval_test: 20,
                eval_train: 10,
                max_steps: 240,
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
const FPS: u32 = 30;
/// Chunk positions relative to the current position (see `SourceConfig::relative_positions`). Off: the
/// paper's absolute camera-frame positions. Tried on: the small policy's first-step error stayed at
/// 20–27 mm either way, so the absolute form is kept.
const RELATIVE_POSITIONS: bool = false;
/// Refused chunks an evaluation episode survives (the arm holds one step and the policy is asked again).
const MAX_REFUSALS: usize = 10;

/// The demo's policy: the tiny test configuration with 32² ego and 16² wrist images and 10-D actions
/// (xyz, 6-D rotation, grasp) for both embodiments.
pub fn demo_policy_config() -> PolicyConfig {
    let mut c = PolicyConfig::tiny();
    c.vision.image_size = 32;
    c.vision.patch_size = 8;
    c.wrist_image_size = 16;
    c.human.action_dim = 10;
    c.human.proprio_dim = 10;
    c.robot.action_dim = 10;
    c.robot.proprio_dim = 10;
    c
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
    pub policies: Vec<(String, Policy, Vec<StepLog>)>,
    /// Robot action normaliser (to decode predictions).
    pub robot_normalizer: Option<Normalizer>,
    /// Sample chunks from zero noise (the flow's deterministic sample) instead of seeded noise.
    pub zero_noise: bool,
    /// Blend the first steps of each chunk from the measured pose (see `EpisodeConfig::blend_steps`).
    pub blend_steps: usize,
}

impl World {
    /// A fresh world state for `scale`.
    pub fn new(scale: Scale) -> Result<Self> {
        Ok(Self {
            rig: RobotRig::new(&RigConfig::default())?,
            scale,
            robot_set: None,
            human_set: None,
            policies: Vec::new(),
            robot_normalizer: None,
            zero_noise: false,
            blend_steps: 0,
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
    let dir = out.join("robot");
    std::fs::create_dir_all(&dir)?;
    let specs: Vec<EnvSpec> = TaskKind::ALL
        .iter()
        .flat_map(|&task| {
            (0..w.scale.robot_demos).map(move |i| EnvSpec { task, split: Split::Train, seed: ROBOT_SEED + i as u64 })
        })
        .collect();
    let pb = bar(specs.len(), "robot demos");
    let mut outcomes = Vec::new();
    for spec in &specs {
        let mut rng = ChaCha8Rng::seed_from_u64(spec.seed ^ 0xdead);
        let mut expert = ScriptedExpert::new(MotionStyle::robot_jittered(&mut rng), 30);
        let cfg = EpisodeConfig {
            max_steps: 600,
            execute_steps: 1,
            record: true,
            stop_on_success: false,
            max_refusals: 0,
            blend_steps: 0,
        };
        let outcome = run_episode(&w.rig, *spec, &mut expert, &cfg)?;
        if !outcome.success {
            bail!("the scripted expert failed {spec:?}: {:?}", outcome.reason);
        }
        outcomes.push(outcome);
        pb.inc(1);
    }
    pb.finish_and_clear();
    let frames: usize = outcomes.iter().map(|o| o.frames.len()).sum();
    let lerobot_dir = dir.join("demos");
    if lerobot_dir.exists() {
        std::fs::remove_dir_all(&lerobot_dir)?;
    }
    let ds = write_demonstrations(&outcomes, FPS, &lerobot_dir)?;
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
            ..RobotImportConfig::default()
        },
        &build_config(),
    )?;
    replace_dir(&out.join("datasets/robot"), |p| Ok(set.write(p)?))?;
    let n = set.len();
    w.robot_set = Some(set);
    Ok(format!(
        "{} expert demonstrations ({} per task, training environments), {frames} frames, all successful, executed \
         through IK, the safety envelope and the Piper CAN protocol on the simulated arm; LeRobot v3.0 at \
         `robot/demos` ({} episodes), imported into the robot training set `datasets/robot` ({n} chunks).  \n\
         Example views: `robot/example_ego.png`, `robot/example_wrist.png`.\n",
        specs.len(),
        w.scale.robot_demos,
        ds.episodes.len(),
    ))
}

fn replace_dir(path: &Path, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    if path.exists() {
        std::fs::remove_dir_all(path).with_context(|| format!("removing {}", path.display()))?;
    }
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent)?;
    }
    write(path)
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

/// The human rig of the demo: the defaults with 1 % outliers (the triangulation's ≥ 95 %-of-joints rule
/// drops most frames whose ego view has two bad joints, and the ego camera is required).
fn human_rig(seed: u64) -> HumanRigConfig {
    HumanRigConfig { seed, outlier_prob: 0.01, ..HumanRigConfig::default() }
}

/// Stages: human demonstrations (scripted MANO hand, moving head, exo cameras, noisy 2-D keypoints) →
/// triangulation → MANO fit → tool frames → the human training set with undistorted, extent-matched images.
pub fn human_stage(out: &Path, w: &mut World, model_path: &Path) -> Result<String> {
    let dir = out.join("human");
    std::fs::create_dir_all(&dir)?;
    let model = ManoModel::load(model_path)?;
    // The policy sees the human's fisheye undistorted into a pinhole with the robot ego camera's field of
    // view at the policy's resolution (extent matching).
    let size = w.rig.ego.image_size();
    let matched = extent::extent_matched_pinhole(&w.rig.ego, size)?;
    let mut remap: Option<PreparedRemap> = None;
    let mut report = HumanReport::default();
    let specs: Vec<EnvSpec> = TaskKind::ALL
        .iter()
        .flat_map(|&task| {
            (0..w.scale.human_demos).map(move |i| EnvSpec { task, split: Split::Test, seed: HUMAN_SEED + i as u64 })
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
        let demo = record_human_demo(&model, &scenes, &trajectory, &human_rig(spec.seed))?;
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
        let remap = match &remap {
            Some(r) => r,
            None => {
                let table = RemapTable::build(&demo.ego_render_camera, &matched, &Rotation3::identity());
                remap.insert(table.prepare(demo.ego_render_camera.image_size(), Interpolation::Bilinear))
            }
        };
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
                    let mut fisheye = demo.ego_images[f].clone();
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
    replace_dir(&out.join("datasets/human"), |p| Ok(set.write(p)?))?;
    write_json(&dir.join("summary.json"), &report)?;
    let mean = |v: &[f64]| {
        v.iter().filter(|x| x.is_finite()).sum::<f64>() / v.iter().filter(|x| x.is_finite()).count().max(1) as f64
    };
    // The robot ego camera sits where the human's head is, at the same field of view as the
    // extent-matched human pinhole, so z_robot = z_human (checked with the formula).
    let z_h = (Vector3::new(0.3, 0.0, 0.0) - w.rig.world_from_ego.translation.vector).norm();
    let z_r = extent::extent_matched_depth(z_h, &matched, &w.rig.ego, Axis::Vertical);
    let msg = format!(
        "{} human demonstrations ({} per task) in environments of the test palette (everyday human video covers \
         the world; the robot data does not), with random speed, curvature, approach side, pauses and wrist tilt; \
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

/// Stage: cotraining and robot-only training of the small flow-matching policy.
pub fn train_stage(out: &Path, w: &mut World) -> Result<String> {
    let config = demo_policy_config();
    // Run on its own, the stage reads the training sets the earlier stages wrote.
    if w.robot_set.is_none() {
        w.robot_set = Some(TrainSet::open(&out.join("datasets/robot")).context("run the robot stage first")?);
    }
    if w.human_set.is_none() {
        w.human_set = Some(TrainSet::open(&out.join("datasets/human")).context("run the human stage first")?);
    }
    let robot_set = w.robot_set.as_ref().context("no robot training set")?;
    let human_set = w.human_set.as_ref().context("no human training set")?;
    let robot = EmbodimentData::from_trainset(robot_set, Embodiment::Robot, &robot_source(), &config)?;
    let human = EmbodimentData::from_trainset(
        human_set,
        Embodiment::Human,
        &SourceConfig {
            ego_key: "observation.images.ego".into(),
            wrist_key: None,
            gripper_key: None,
            relative_positions: RELATIVE_POSITIONS,
        },
        &config,
    )?;
    w.robot_normalizer = Some(robot.normalizer.clone());
    plot_marginals(out, robot_set, human_set)?;
    let device = trihands_policy::device::parse_device("flex")?;
    let mut lines = Vec::new();
    for (name, cotrain) in [("cotrained", true), ("robot-only", false)] {
        let train = TrainConfig {
            steps: w.scale.train_steps,
            batch_size: w.scale.batch,
            warmup_steps: (w.scale.train_steps / 10).max(1),
            cotrain,
            seed: 7,
            ..TrainConfig::default()
        };
        let mut source = TrainSetSource { human: cotrain.then(|| human.clone()), robot: robot.clone() };
        let mut trainer = Trainer::new(config.clone(), train, PolicyStats::identity(&config), &device)?;
        let pb = bar(w.scale.train_steps, name);
        let t = Instant::now();
        for _ in 0..w.scale.train_steps {
            trainer.step(&mut source)?;
            pb.inc(1);
        }
        pb.finish_and_clear();
        let secs = t.elapsed().as_secs_f64();
        let dir = out.join("policies").join(name);
        trainer.save_checkpoint(&dir)?;
        trainer.write_loss_csv(&dir.join("loss.csv"))?;
        let history = trainer.history.clone();
        let tail = |f: fn(&StepLog) -> Option<f64>| {
            let v: Vec<f64> = history.iter().rev().take(20).filter_map(f).collect();
            if v.is_empty() { f64::NAN } else { v.iter().sum::<f64>() / v.len() as f64 }
        };
        lines.push(format!(
            "* **{name}**: {} steps, batch {} {}, {secs:.1} s ({:.0} ms/step); final robot loss {:.4}{}; \
             checkpoint `policies/{name}`",
            w.scale.train_steps,
            w.scale.batch,
            if cotrain { "human + robot" } else { "robot" },
            secs * 1e3 / w.scale.train_steps as f64,
            tail(|l| Some(l.robot)),
            if cotrain { format!(", human loss {:.4}", tail(|l| l.human)) } else { String::new() },
        ));
        w.policies.push((name.to_string(), Policy::from_trainer(&trainer), history));
    }
    plot_losses(&w.policies, &out.join("policies/loss.png"))?;
    Ok(format!(
        "Policy: {} parameters (tiny configuration at 32² ego / 16² wrist images, Transfusion-style shared \
         attention with modality experts, separate embodiment heads, Beta(1.5, 1) flow-matching times), on {} \
         robot and {} human chunks ({} robot and {} human dropped by the 1st–99th percentile filter).  \n{}  \n\
         Curves: `policies/loss.png` (log robot loss: red cotrained, orange robot-only; blue: human loss).  \n\
         Action marginals: `datasets/marginals.png` (blue human, orange robot; top raw camera-frame xyz, bottom \
         normalised).\n",
        config.num_params(),
        robot.len,
        human.len,
        robot.dropped,
        human.dropped,
        lines.join("\n"),
    ))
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

fn plot_losses(policies: &[(String, Policy, Vec<StepLog>)], path: &Path) -> Result<()> {
    let (w, h) = (720u32, 360u32);
    let mut img = RgbImage::from_pixel(w, h, image::Rgb([255, 255, 255]));
    let colours = [[200u8, 30, 30], [240, 150, 20]];
    let mut series: Vec<(Vec<f64>, [u8; 3])> = Vec::new();
    for (i, (_, _, hist)) in policies.iter().enumerate() {
        series.push((hist.iter().map(|l| l.robot).collect(), colours[i % 2]));
        let human: Vec<f64> = hist.iter().filter_map(|l| l.human).collect();
        if !human.is_empty() {
            series.push((human, [30, 60, 200]));
        }
    }
    let vals: Vec<f64> = series.iter().flat_map(|(s, _)| s.iter().copied()).filter(|v| *v > 0.0).collect();
    if vals.is_empty() {
        return Ok(());
    }
    let lo = vals.iter().copied().fold(f64::INFINITY, f64::min).ln();
    let hi = vals.iter().copied().fold(f64::NEG_INFINITY, f64::max).ln().max(lo + 1e-6);
    for (s, colour) in &series {
        // A 10-step moving average keeps the curves readable.
        let n = s.len().max(2);
        for i in 0..s.len() {
            let win = &s[i.saturating_sub(9)..=i];
            let v = win.iter().sum::<f64>() / win.len() as f64;
            if v <= 0.0 {
                continue;
            }
            let x = (i as f64 / (n - 1) as f64 * f64::from(w - 1)) as u32;
            let y = ((1.0 - (v.ln() - lo) / (hi - lo)) * f64::from(h - 3)) as u32;
            for dy in 0..2 {
                if let Some(p) = img.get_pixel_mut_checked(x.min(w - 1), (y + dy).min(h - 1)) {
                    *p = image::Rgb(*colour);
                }
            }
        }
    }
    save_png(&img, path)
}

/// Drives the robot with a trained policy: observations → normalised proprio and images → a sampled chunk →
/// denormalised camera-frame TCP poses and ternary grasps.
pub struct PolicyController<'a> {
    policy: &'a Policy,
    normalizer: &'a Normalizer,
    space: ActionSpace,
    seed: u64,
    calls: u64,
    zero_noise: bool,
}

impl<'a> PolicyController<'a> {
    /// A controller sampling with noise seeds derived from `seed`, or from zero noise (the flow's
    /// deterministic "mode" sample) when `zero_noise`.
    pub fn new(policy: &'a Policy, normalizer: &'a Normalizer, seed: u64, zero_noise: bool) -> Self {
        Self { policy, normalizer, space: ActionSpace { rotation: RotationRepr::SixD }, seed, calls: 0, zero_noise }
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
        let state = self.space.encode(&obs.camera_from_tcp, trihands_dataset::Grasp::NoOp);
        let proprio = proprio_vector(self.normalizer, &state, Some(obs.gripper_fraction));
        let observation = Observation {
            ego: ImageBatch { data: chw(&obs.ego), batch: 1, channels: 3, size: obs.ego.width() as usize },
            wrist: Some(ImageBatch { data: chw(&obs.wrist), batch: 1, channels: 3, size: obs.wrist.width() as usize }),
            wrist_valid: vec![true],
            proprio: proprio.clone(),
            embodiment: Embodiment::Robot,
        };
        let seed = self.seed.wrapping_mul(1_000_003).wrapping_add(self.calls);
        self.calls += 1;
        let chunk = sample_chunk(self.policy, &observation, self.zero_noise, seed).map_err(|e| fail(e.to_string()))?;
        let mut steps = Vec::with_capacity(chunk.horizon);
        for raw in chunk.actions.chunks_exact(chunk.dim) {
            let mut v: Vec<f64> = raw.iter().map(|&x| f64::from(x)).collect();
            if RELATIVE_POSITIONS {
                to_absolute(&mut v, &proprio);
            }
            self.normalizer.denormalize(&mut v);
            let (pose, grasp) = self.space.decode(&v).map_err(|e| fail(e.to_string()))?;
            let grasp = match grasp {
                trihands_dataset::Grasp::Open => trihands_robot::Grasp::Open,
                trihands_dataset::Grasp::Close => trihands_robot::Grasp::Close,
                trihands_dataset::Grasp::NoOp => trihands_robot::Grasp::NoOp,
            };
            steps.push(trihands_robot::ActionStep { camera_from_tcp: pose, grasp });
        }
        Ok(Some(steps))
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
        for name in ["cotrained", "robot-only"] {
            let policy =
                Policy::load(&out.join("policies").join(name), &device).context("run the policy stage first")?;
            w.policies.push((name.to_string(), policy, Vec::new()));
        }
    }
    let normalizer = w.robot_normalizer.as_ref().context("no robot normaliser")?;
    // Open-loop accuracy on robot training samples: how far the sampled chunks are from the expert's.
    let robot_set = match &w.robot_set {
        Some(s) => s.clone(),
        None => TrainSet::open(&out.join("datasets/robot")).context("run the robot stage first")?,
    };
    let robot_data =
        EmbodimentData::from_trainset(&robot_set, Embodiment::Robot, &robot_source(), &demo_policy_config())?;
    let mut open_loop = Vec::new();
    for (name, policy, _) in &w.policies {
        let (first, all, rot) = open_loop_error(policy, &robot_data, normalizer, 64, w.zero_noise)?;
        open_loop.push(format!(
            "{name}: first step {:.1} mm / {:.3} rad, whole chunk {:.1} mm",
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
        specs.extend((0..w.scale.eval_train).map(|i| EnvSpec {
            task,
            split: Split::Train,
            seed: EVAL_TRAIN_SEED + i as u64,
        }));
    }
    let cfg = EpisodeConfig {
        max_steps: w.scale.max_steps,
        execute_steps: 15,
        record: false,
        stop_on_success: true,
        max_refusals: MAX_REFUSALS,
        blend_steps: w.blend_steps,
    };
    let mut records = Vec::new();
    let mut refusals = 0usize;
    let mut examples: Vec<(String, EpisodeOutcome)> = Vec::new();
    for (name, policy, _) in &w.policies {
        let pb = bar(specs.len(), &format!("eval {name}"));
        for (episode, spec) in specs.iter().enumerate() {
            // Identical test episodes (environment and noise seeds) for every arm.
            let mut ctrl = PolicyController::new(policy, normalizer, spec.seed, w.zero_noise);
            let outcome = run_episode(&w.rig, *spec, &mut ctrl, &cfg)?;
            records.push(RolloutRecord {
                policy: name.clone(),
                task: spec.task.name().into(),
                environment: spec.split.name().into(),
                episode: episode as u64,
                seed: spec.seed,
                success: outcome.success,
                steps: outcome.steps as u64,
                reason: if outcome.success { None } else { outcome.reason.clone() },
            });
            refusals += outcome.refusals;
            if episode == 0 {
                examples.push((name.clone(), outcome));
            }
            pb.inc(1);
        }
        pb.finish_and_clear();
    }
    let log = dir.join("rollouts.jsonl");
    write_rollouts(&log, &records)?;
    let table = SuccessTable::from_records(&records, 0.95)?;
    write_json(&dir.join("table.json"), &table)?;
    for (name, outcome) in &examples {
        if let Some((first, last)) = &outcome.first_last {
            let mut strip = RgbImage::new(first.ego.width() * 2, first.ego.height());
            image::imageops::replace(&mut strip, &first.ego, 0, 0);
            image::imageops::replace(&mut strip, &last.ego, i64::from(first.ego.width()), 0);
            save_png(&trihands_sim::overlay::upscale_nearest(&strip, 8)?, &dir.join(format!("{name}_first_last.png")))?;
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
    let kinds = kinds.iter().map(|(k, n)| format!("{n}× \"{k} …\"")).collect::<Vec<_>>().join(", ");
    Ok((
        format!(
            "{} closed-loop episodes per policy ({} unseen test and {} training environments per task; 15 of each \
             30-step chunk executed open loop through the executor on the simulated CAN arm; an episode ends at \
             success, after {} steps, or after more than {MAX_REFUSALS} refused chunks — a refused chunk sends \
             nothing, the arm holds one step and the policy is asked again). The safety envelope refused \
             {refusals} chunks in all; {safety} failed episodes end with a refusal ({kinds}). \
             Rollouts: `eval/rollouts.jsonl` (recompute the table with `trihands eval report eval/rollouts.jsonl`); \
             bars: `eval/success.png`; first/last ego frames of one episode per policy: `eval/*_first_last.png`.  \n\
             Chunk blending from the measured pose: {} steps.  \n\
             Open-loop error on 64 robot training samples ({} sampling; the executor refuses a first step \
             beyond 30 mm or one needing more than 2.5 rad/s at a joint): {}.\n",
            specs.len(),
            w.scale.eval_test,
            w.scale.eval_train,
            w.scale.max_steps,
            w.blend_steps,
            if w.zero_noise { "zero-noise" } else { "seeded-noise" },
            open_loop.join("; "),
        ),
        table,
    ))
}

fn plot_success(table: &SuccessTable, path: &Path) -> Result<()> {
    // Bars per (split, task, policy) with Clopper–Pearson whiskers; success 0…1 bottom to top.
    let (w, h) = (720u32, 300u32);
    let mut img = RgbImage::from_pixel(w, h, image::Rgb([255, 255, 255]));
    let colours = [[200u8, 30, 30], [240, 150, 20], [30, 60, 200], [40, 150, 60]];
    let mut bars = Vec::new();
    for split in &table.splits {
        for (t, _) in split.tasks.iter().enumerate() {
            for (p, row) in split.rows.iter().enumerate() {
                if let Some(Some(s)) = row.tasks.get(t) {
                    bars.push((s.rate, s.clopper_pearson.lower, s.clopper_pearson.upper, colours[p % colours.len()]));
                }
            }
            bars.push((f64::NAN, 0.0, 0.0, [0, 0, 0]));
        }
    }
    let n = bars.len().max(1) as u32;
    let bw = (w - 20) / n;
    let y_of = |v: f64| (f64::from(h - 10) - v.clamp(0.0, 1.0) * f64::from(h - 20)) as u32;
    for (i, (rate, lo, hi, colour)) in bars.iter().enumerate() {
        if !rate.is_finite() {
            continue;
        }
        let x0 = 10 + i as u32 * bw;
        for x in x0 + 2..x0 + bw.saturating_sub(2) {
            for y in y_of(*rate)..=y_of(0.0) {
                img.put_pixel(x.min(w - 1), y.min(h - 1), image::Rgb(*colour));
            }
        }
        let xc = (x0 + bw / 2).min(w - 1);
        for y in y_of(*hi)..=y_of(*lo) {
            img.put_pixel(xc, y.min(h - 1), image::Rgb([0, 0, 0]));
        }
    }
    for x in 0..w {
        img.put_pixel(x, y_of(0.0), image::Rgb([0, 0, 0]));
        img.put_pixel(x, y_of(1.0), image::Rgb([200, 200, 200]));
    }
    save_png(&img, path)
}
