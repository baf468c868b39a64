//! Stage: a checkpoint and one robot observation → an action chunk in the robot's units (camera-frame TCP
//! poses in metres and ternary grasps), decoded with the normaliser of the robot training set the policy
//! was trained on. The deploy path calls [`Actor::act`] with frames from its cameras; `policy act` calls
//! [`act_on_file`] with an [`ObservationFile`].
//!
//! # The observation file
//! JSON; image paths relative to the file's folder; the pose is the measured TCP in the ego camera's frame:
//! ```json
//! {"ego_image": "ego.png", "wrist_image": "wrist.png",
//!  "camera_from_tcp": {"translation": [0.02, -0.01, 0.45], "rotation_xyzw": [1.0, 0.0, 0.0, 0.0]},
//!  "gripper_fraction": 0.8}
//! ```
//! Images must have the size the policy was trained at (the training set's image size).

use std::path::{Path, PathBuf};

use image::RgbImage;
use serde::{Deserialize, Serialize};
use trihands_dataset::Grasp;
use trihands_dataset::image::{chw_f32, load_image};
use trihands_geometry::Pose;
use trihands_policy::batch::{ImageBatch, Observation};
use trihands_policy::data::{WRIST_SEED, augment_images, proprio_vector, to_absolute};
use trihands_policy::device::parse_device;
use trihands_policy::{Embodiment, Policy, TrainingSetInfo};

use crate::error::{PipelineError, Result};
use crate::pose_file::PoseFile;

/// How a chunk is sampled.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ActConfig {
    /// The robot training set whose normaliser decodes the chunk (0: the first).
    pub robot_set: usize,
    /// Seed of the flow's noise (and of test-time augmentation).
    pub seed: u64,
    /// Sample from zero noise (the flow's deterministic sample) instead of seeded noise.
    pub zero_noise: bool,
    /// `flex` (default), `ndarray`, `wgpu`, `cuda[:N]`.
    pub device: String,
}

impl Default for ActConfig {
    fn default() -> Self {
        Self { robot_set: 0, seed: 0, zero_noise: false, device: "flex".into() }
    }
}

/// One robot observation.
#[derive(Clone, Debug)]
pub struct RobotFrame {
    /// The ego camera's image.
    pub ego: RgbImage,
    /// The wrist camera's image (when the policy has one).
    pub wrist: Option<RgbImage>,
    /// The measured TCP pose in the ego camera's frame.
    pub camera_from_tcp: Pose,
    /// The gripper's opening as a fraction of fully open, when measured.
    pub gripper_fraction: Option<f64>,
}

/// One step of a chunk in robot units.
#[derive(Clone, Debug, PartialEq)]
pub struct ChunkStep {
    /// The TCP target in the ego camera's frame.
    pub camera_from_tcp: Pose,
    /// Open, close or leave the gripper.
    pub grasp: Grasp,
}

impl ChunkStep {
    /// The step as the arm's executor takes it.
    pub fn to_action_step(&self) -> trihands_robot::ActionStep {
        let grasp = match self.grasp {
            Grasp::Open => trihands_robot::Grasp::Open,
            Grasp::Close => trihands_robot::Grasp::Close,
            Grasp::NoOp => trihands_robot::Grasp::NoOp,
        };
        trihands_robot::ActionStep { camera_from_tcp: self.camera_from_tcp, grasp }
    }
}

/// A checkpoint ready to act: the policy and the robot set's decoding.
pub struct Actor {
    policy: Policy,
    set: TrainingSetInfo,
    config: ActConfig,
    calls: u64,
}

impl Actor {
    /// Loads `checkpoint` (an inference checkpoint, or a training run folder: its `best/`).
    pub fn load(checkpoint: &Path, config: ActConfig) -> Result<Self> {
        let dir = crate::train::checkpoint_of(checkpoint);
        let device = parse_device(&config.device)?;
        let policy = Policy::load(&dir, &device)?;
        Self::new(policy, config).map_err(|e| match e {
            PipelineError::InvalidConfig(m) => PipelineError::input(&dir, m),
            other => other,
        })
    }

    /// Wraps a loaded policy; it must carry its training data (checkpoints written by the train stage do).
    pub fn new(policy: Policy, config: ActConfig) -> Result<Self> {
        let data = policy.data.as_ref().ok_or_else(|| {
            PipelineError::InvalidConfig(
                "the checkpoint records no training sets (it was not trained from training sets), so its chunks \
                 cannot be decoded into robot units"
                    .into(),
            )
        })?;
        let set = data.set(Embodiment::Robot, config.robot_set)?.clone();
        if set.space.dim() != policy.config().dims(Embodiment::Robot).action_dim {
            return Err(PipelineError::InvalidConfig(format!(
                "the robot set's actions are {}-D but the policy's are {}-D",
                set.space.dim(),
                policy.config().dims(Embodiment::Robot).action_dim
            )));
        }
        Ok(Self { policy, set, config, calls: 0 })
    }

    /// The policy.
    pub fn policy(&self) -> &Policy {
        &self.policy
    }

    /// Steps of each chunk to execute before the next call (the policy configuration's `execute`).
    pub fn execute(&self) -> usize {
        self.policy.config().execute
    }

    /// Samples a chunk for `frame` and decodes it into robot units.
    pub fn act(&mut self, frame: &RobotFrame) -> Result<Vec<ChunkStep>> {
        let config = self.policy.config();
        let size = config.vision.image_size;
        let ego = image_batch(&frame.ego, size, "ego")?;
        let wrist = match (&frame.wrist, &self.set.source.wrist_key) {
            (Some(img), Some(_)) => Some(image_batch(img, config.wrist_image_size, "wrist")?),
            (None, Some(key)) => {
                return Err(PipelineError::InvalidConfig(format!(
                    "the policy was trained with a wrist camera ({key}); the observation has no wrist image"
                )));
            }
            (_, None) => None,
        };
        let state = self.set.space.encode(&frame.camera_from_tcp, Grasp::NoOp);
        let fraction = self.set.source.gripper_key.as_ref().and(frame.gripper_fraction);
        let proprio = proprio_vector(&self.set.normalizer, &state, fraction);
        let mut obs = Observation {
            // As the trainer's batches: one flag per sample with a wrist camera, none without.
            wrist_valid: if wrist.is_some() { vec![true] } else { Vec::new() },
            ego,
            wrist,
            proprio: proprio.clone(),
            embodiment: Embodiment::Robot,
        };
        let seed = self.config.seed.wrapping_mul(1_000_003).wrapping_add(self.calls);
        self.calls += 1;
        if let Some(augment) = &config.augment {
            // Test-time augmentation: the training pipeline and parameters, seeded per call.
            augment_images(&mut obs.ego, augment, seed)?;
            if let Some(w) = obs.wrist.as_mut() {
                augment_images(w, augment, seed ^ WRIST_SEED)?;
            }
        }
        let chunk = if self.config.zero_noise {
            let n = config.horizon * config.dims(Embodiment::Robot).action_dim;
            self.policy.act_with_noise(&obs, &vec![0.0; n])?
        } else {
            self.policy.act_seeded(&obs, seed)?
        };
        decode_chunk(&self.set, &chunk.actions, &proprio)
    }
}

/// Decodes a normalised chunk (`H·D` values) predicted from the normalised `proprio` into robot units.
pub fn decode_chunk(set: &TrainingSetInfo, chunk: &[f32], proprio: &[f32]) -> Result<Vec<ChunkStep>> {
    let d = set.space.dim();
    chunk
        .chunks_exact(d)
        .map(|raw| {
            let mut v: Vec<f64> = raw.iter().map(|&x| f64::from(x)).collect();
            if set.source.relative_positions {
                to_absolute(&mut v, proprio);
            }
            set.normalizer.denormalize(&mut v);
            let (camera_from_tcp, grasp) = set.space.decode(&v)?;
            Ok(ChunkStep { camera_from_tcp, grasp })
        })
        .collect()
}

fn image_batch(img: &RgbImage, size: usize, which: &str) -> Result<ImageBatch> {
    if img.width() as usize != size || img.height() as usize != size {
        return Err(PipelineError::InvalidConfig(format!(
            "the {which} image is {}×{}; the policy was trained on {size}² images",
            img.width(),
            img.height()
        )));
    }
    // 0–1 floats, CHW, as `EmbodimentData::batch` feeds the trainer.
    Ok(ImageBatch { data: chw_f32(img), batch: 1, channels: 3, size })
}

/// An observation file (see the module docs).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObservationFile {
    /// Ego image (relative to the file's folder).
    pub ego_image: PathBuf,
    /// Wrist image (relative to the file's folder).
    #[serde(default)]
    pub wrist_image: Option<PathBuf>,
    /// The measured TCP pose in the ego camera's frame.
    pub camera_from_tcp: PoseFile,
    /// The gripper's opening as a fraction of fully open.
    #[serde(default)]
    pub gripper_fraction: Option<f64>,
}

impl ObservationFile {
    /// Reads the file and its images.
    pub fn load(path: &Path) -> Result<RobotFrame> {
        let text = std::fs::read_to_string(path).map_err(|e| PipelineError::io(path, e))?;
        let file: Self = serde_json::from_str(&text)
            .map_err(|e| PipelineError::Config { path: path.into(), message: e.to_string() })?;
        let dir = path.parent().unwrap_or(Path::new("."));
        let ego = load_image(&dir.join(&file.ego_image))?;
        let wrist = file.wrist_image.as_ref().map(|w| load_image(&dir.join(w))).transpose()?;
        let camera_from_tcp = file.camera_from_tcp.pose().map_err(|m| PipelineError::input(path, m))?;
        if let Some(f) = file.gripper_fraction
            && !(0.0..=1.0).contains(&f)
        {
            return Err(PipelineError::input(path, format!("gripper_fraction {f} is outside 0 to 1")));
        }
        Ok(RobotFrame { ego, wrist, camera_from_tcp, gripper_fraction: file.gripper_fraction })
    }
}

/// One step as `policy act` writes it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ChunkStepFile {
    /// The TCP target in the ego camera's frame.
    pub camera_from_tcp: PoseFile,
    /// `open`, `close` or `noop`.
    pub grasp: String,
    /// Whether the step runs before the next policy call.
    pub executed: bool,
}

/// `policy act`'s output.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ChunkFile {
    /// The checkpoint folder that acted.
    pub checkpoint: String,
    /// The robot set whose normaliser decoded it.
    pub robot_set: String,
    /// Steps of the chunk, in order.
    pub steps: Vec<ChunkStepFile>,
}

/// Loads `checkpoint`, reads `observation` and returns the chunk as `policy act` writes it.
pub fn act_on_file(checkpoint: &Path, observation: &Path, config: &ActConfig) -> Result<ChunkFile> {
    let frame = ObservationFile::load(observation)?;
    let mut actor = Actor::load(checkpoint, config.clone())?;
    let steps = actor.act(&frame).map_err(|e| match e {
        PipelineError::InvalidConfig(m) => PipelineError::input(observation, m),
        other => other,
    })?;
    let execute = actor.execute();
    Ok(ChunkFile {
        checkpoint: crate::train::checkpoint_of(checkpoint).display().to_string(),
        robot_set: actor.set.path.clone(),
        steps: steps
            .iter()
            .enumerate()
            .map(|(k, s)| ChunkStepFile {
                camera_from_tcp: PoseFile::from_pose(&s.camera_from_tcp),
                grasp: grasp_name(s.grasp).into(),
                executed: k < execute,
            })
            .collect(),
    })
}

/// The name of a grasp command in files.
pub fn grasp_name(g: Grasp) -> &'static str {
    match g {
        Grasp::Open => "open",
        Grasp::Close => "close",
        Grasp::NoOp => "noop",
    }
}
