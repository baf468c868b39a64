//! Stage: human and robot training sets → a policy checkpoint.
//!
//! # The run folder
//! `out/` holds one training run:
//! * `trihands_run.json` — [`RunFile`]: the resolved [`TrainStageConfig`] and the best validation so far;
//! * `last/` — the trainer's checkpoint (weights, optimiser, moving average, the step), which `--resume`
//!   continues; written every `checkpoint_every` steps and at the end;
//! * `best/` — the inference checkpoint with the lowest validation loss on the held-out robot episodes (the
//!   same rule for every arm; ties keep the earlier step), or the final weights without validation; this is
//!   what `policy act` and deployment load;
//! * `loss.csv` and `validation.csv` (and the CLI's `loss.png`).
//!
//! Both checkpoints carry [`trihands_policy::TrainingData`]: every set's columns and normaliser, so a chunk is
//! decoded into robot units without the training sets.
//!
//! Several sets per embodiment are drawn from as one pool (each sample equally likely), each normalised by
//! its own statistics (the paper's per-dataset normalisation); a chunk is decoded with the normaliser of the
//! robot set the caller names.

use std::path::{Path, PathBuf};

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use trihands_dataset::TrainSet;
use trihands_dataset::image::Augment;
use trihands_geometry::output::OutputLock;
use trihands_policy::batch::{ImageBatch, TrainBatch};
use trihands_policy::data::{EmbodimentData, SourceConfig, augment_batch};
use trihands_policy::device::parse_device;
use trihands_policy::stream::{LoaderOptions, StreamData, StreamingSource};
use trihands_policy::train::{CheckpointTarget, StepLog, inspect_checkpoint_target};
use trihands_policy::{
    DataSource, Embodiment, Policy, PolicyConfig, PolicyStats, TrainConfig, Trainer, TrainingData, TrainingSetInfo,
};

use crate::error::{PipelineError, Result};
use crate::presets::{PolicyPreset, VariantName};

/// The run folder's description file.
pub const RUN_FILE: &str = "trihands_run.json";
/// The `format` of [`RUN_FILE`].
pub const RUN_FORMAT: &str = "trihands-train-run";
/// The trainer's (resumable) checkpoint inside the run folder.
pub const LAST_DIR: &str = "last";
/// The selected inference checkpoint inside the run folder.
pub const BEST_DIR: &str = "best";
/// Everything the stage (and the CLI's `loss.png`) writes into a run folder.
const RUN_ENTRIES: [&str; 6] = [RUN_FILE, LAST_DIR, BEST_DIR, "loss.csv", "validation.csv", "loss.png"];

/// The image column `build-human` writes.
pub const HUMAN_EGO_KEY: &str = "observation.images.ego";

/// Noise and flow times of the validation loss (fixed, so that checkpoints compare on equal terms).
const VAL_NOISE_SEED: u64 = 77;

/// Which robot episodes are held out to select the checkpoint.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ValidationConfig {
    /// Hold out every n-th episode of each robot set (episodes n−1, 2n−1, …); 0 holds out none, and the final
    /// weights are kept.
    pub every_nth_episode: usize,
    /// Validate every this many steps (and at the end).
    pub every_steps: usize,
    /// Samples per validation minibatch.
    pub batch: usize,
    /// Validation minibatches (spread evenly over the held-out samples).
    pub max_batches: usize,
}

impl Default for ValidationConfig {
    fn default() -> Self {
        Self { every_nth_episode: 8, every_steps: 500, batch: 32, max_batches: 4 }
    }
}

/// How training sets reach the trainer.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LoaderConfig {
    /// Read images on demand by worker threads into a bounded prefetch queue ([`trihands_policy::stream`]):
    /// memory bounded whatever the sets' size. Off: every image is decoded into memory once (fastest for
    /// sets that fit). Streaming takes one training set per embodiment.
    pub streaming: bool,
    /// Worker threads that read and decode images, when streaming.
    pub workers: usize,
    /// Steps prepared ahead of the trainer, when streaming.
    pub prefetch_steps: usize,
}

impl Default for LoaderConfig {
    fn default() -> Self {
        let o = LoaderOptions::default();
        Self { streaming: false, workers: o.workers, prefetch_steps: o.prefetch_steps }
    }
}

/// The train stage's config (a config file; every field has a default).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainStageConfig {
    /// Robot training sets (at least one).
    pub robot: Vec<PathBuf>,
    /// Human training sets (needed when `train.cotrain`).
    pub human: Vec<PathBuf>,
    /// The policy architecture by name.
    pub preset: PolicyPreset,
    /// A full policy configuration instead of the preset (as written in a checkpoint's `config.json`).
    pub custom_policy: Option<PolicyConfig>,
    /// How the embodiments share the network.
    pub variant: VariantName,
    /// Optimisation (`cotrain: false` is the robot-only arm).
    pub train: TrainConfig,
    /// Columns of the robot sets.
    pub robot_source: SourceConfig,
    /// Columns of the human sets.
    pub human_source: SourceConfig,
    /// Checkpoint selection.
    pub validation: ValidationConfig,
    /// In memory or streamed from disk.
    pub loader: LoaderConfig,
    /// Write `last/` every this many steps (0: only at the end).
    pub checkpoint_every: usize,
    /// `flex` (default), `ndarray`, `wgpu`, `cuda[:N]`.
    pub device: String,
    /// Data-parallel training over these devices (e.g. `["cuda:0", "cuda:1"]`): every step's human and robot
    /// minibatches are split into equal shares, one per device, and the gradients are reduced onto `device`
    /// ([`Trainer::set_data_parallel`]); `train.batch_size` must be a multiple of their number. Empty (the
    /// default): one device.
    pub data_parallel: Vec<String>,
}

impl Default for TrainStageConfig {
    fn default() -> Self {
        Self {
            robot: Vec::new(),
            human: Vec::new(),
            preset: PolicyPreset::default(),
            custom_policy: None,
            variant: VariantName::default(),
            train: TrainConfig {
                steps: 10_000,
                lr_vision: 2e-3,
                lr_rest: 2e-3,
                warmup_steps: 500,
                ema_decay: 0.999,
                ..TrainConfig::default()
            },
            // The ego camera only: every robot set has one. A wrist camera and the gripper opening are named
            // where a set has them (the demo's: `observation.images.wrist`, `observation.gripper`).
            robot_source: SourceConfig {
                ego_key: "observation.images.head".into(),
                wrist_key: None,
                gripper_key: None,
                relative_positions: true,
            },
            human_source: SourceConfig {
                ego_key: HUMAN_EGO_KEY.into(),
                wrist_key: None,
                gripper_key: None,
                relative_positions: true,
            },
            validation: ValidationConfig::default(),
            loader: LoaderConfig::default(),
            checkpoint_every: 1000,
            device: "flex".into(),
            data_parallel: Vec::new(),
        }
    }
}

impl TrainStageConfig {
    /// The policy configuration the run trains.
    pub fn policy_config(&self) -> PolicyConfig {
        let base = self.custom_policy.clone().unwrap_or_else(|| self.preset.config());
        base.with_variant(self.variant.variant())
    }

    /// Refuses settings that cannot train, before anything is read.
    pub fn validate(&self) -> Result<()> {
        if self.robot.is_empty() {
            return Err(PipelineError::InvalidConfig("no robot training set (`robot`)".into()));
        }
        if self.train.cotrain && self.human.is_empty() {
            return Err(PipelineError::InvalidConfig(
                "cotraining needs at least one human training set (`human`), or set `train.cotrain = false`".into(),
            ));
        }
        if self.validation.every_nth_episode == 1 {
            return Err(PipelineError::InvalidConfig(
                "validation.every_nth_episode = 1 would hold out every robot episode".into(),
            ));
        }
        if self.loader.streaming && (self.robot.len() != 1 || (self.train.cotrain && self.human.len() != 1)) {
            return Err(PipelineError::InvalidConfig(
                "the streaming loader takes one training set per embodiment; merge the sets or load them in memory \
                 (loader.streaming = false)"
                    .into(),
            ));
        }
        if self.validation.batch == 0 || self.validation.max_batches == 0 {
            return Err(PipelineError::InvalidConfig("validation.batch and validation.max_batches must be ≥ 1".into()));
        }
        let shares = self.data_parallel.len();
        if shares > 0 && !self.train.batch_size.is_multiple_of(shares) {
            return Err(PipelineError::InvalidConfig(format!(
                "train.batch_size {} is not a multiple of the {shares} data-parallel devices",
                self.train.batch_size
            )));
        }
        self.train.validate()?;
        Ok(())
    }
}

/// [`RUN_FILE`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunFile {
    /// [`RUN_FORMAT`].
    pub format: String,
    /// The resolved config.
    pub config: TrainStageConfig,
    /// `(step, validation loss)` of the weights in `best/`.
    pub best: Option<(usize, f64)>,
}

/// How to treat an existing run folder.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Existing {
    /// Refuse an `out` that already holds a run.
    #[default]
    Refuse,
    /// Replace a previous run at `out` (only a folder this stage wrote).
    Replace,
    /// Continue the run at `out` from `last/`, with its own saved config.
    Resume,
}

/// One step's news for a progress display.
#[derive(Clone, Debug)]
pub struct TrainProgress<'a> {
    /// Steps done.
    pub step: usize,
    /// Steps in all.
    pub total: usize,
    /// This step's log.
    pub log: &'a StepLog,
    /// The validation loss, at the steps that validate.
    pub validation: Option<f64>,
}

/// What a run produced.
#[derive(Clone, Debug)]
pub struct TrainReport {
    /// The run folder.
    pub out: PathBuf,
    /// Robot and human training samples.
    pub samples: (usize, usize),
    /// Held-out robot samples.
    pub validation_samples: usize,
    /// The step whose weights `best/` holds, and its validation loss (NaN without validation).
    pub best: (usize, f64),
    /// Per-step log of the whole run (resumed runs included).
    pub history: Vec<StepLog>,
}

/// Samples of several training sets of each embodiment, drawn as one pool.
pub struct MultiSetSource {
    /// Robot sets.
    pub robot: Vec<EmbodimentData>,
    /// Human sets (empty for robot-only runs).
    pub human: Vec<EmbodimentData>,
    /// Image augmentation of every drawn minibatch (the policy's).
    pub augment: Option<Augment>,
}

impl DataSource for MultiSetSource {
    fn sample(
        &mut self,
        embodiment: Embodiment,
        batch: usize,
        rng: &mut ChaCha8Rng,
    ) -> trihands_policy::Result<TrainBatch> {
        let sets = match embodiment {
            Embodiment::Robot => &self.robot,
            Embodiment::Human => &self.human,
        };
        let total: usize = sets.iter().map(|s| s.len).sum();
        if total == 0 {
            return Err(trihands_policy::PolicyError::Config(format!("no {} samples to draw", embodiment.name())));
        }
        let mut picks: Vec<Vec<usize>> = vec![Vec::new(); sets.len()];
        for _ in 0..batch {
            let mut i = rng.random_range(0..total);
            for (k, s) in sets.iter().enumerate() {
                if i < s.len {
                    picks[k].push(i);
                    break;
                }
                i -= s.len;
            }
        }
        let parts = sets
            .iter()
            .zip(&picks)
            .filter(|(_, p)| !p.is_empty())
            .map(|(s, p)| s.batch(p))
            .collect::<trihands_policy::Result<Vec<_>>>()?;
        let mut out = concat_batches(parts)?;
        if let Some(augment) = &self.augment {
            augment_batch(&mut out, augment, rng.random())?;
        }
        Ok(out)
    }
}

/// Minibatches of one embodiment joined in order.
pub fn concat_batches(parts: Vec<TrainBatch>) -> trihands_policy::Result<TrainBatch> {
    let mut parts = parts.into_iter();
    let mut out = parts.next().ok_or_else(|| trihands_policy::PolicyError::Shape("no minibatch to join".into()))?;
    for p in parts {
        let shape = |b: &TrainBatch| {
            (b.obs.embodiment, b.obs.ego.channels, b.obs.ego.size, b.obs.wrist.as_ref().map(|w| (w.channels, w.size)))
        };
        if shape(&p) != shape(&out) {
            return Err(trihands_policy::PolicyError::Shape(
                "training sets of one embodiment disagree on image sizes or cameras".into(),
            ));
        }
        append_images(&mut out.obs.ego, p.obs.ego);
        if let (Some(w), Some(pw)) = (out.obs.wrist.as_mut(), p.obs.wrist) {
            append_images(w, pw);
        }
        out.obs.wrist_valid.extend(p.obs.wrist_valid);
        out.obs.proprio.extend(p.obs.proprio);
        out.actions.extend(p.actions);
        out.pad.extend(p.pad);
    }
    Ok(out)
}

fn append_images(a: &mut ImageBatch, b: ImageBatch) {
    a.data.extend(b.data);
    a.batch += b.batch;
}

/// One training set, opened and split into training and held-out samples.
struct LoadedSet<D> {
    train: D,
    validation: Option<D>,
    info: TrainingSetInfo,
}

/// What the two loaders' data have in common.
trait SetData: Sized {
    fn len(&self) -> usize;
    fn keep_rows(&self, keep: &dyn Fn(usize) -> bool) -> Self;
    fn normalizer(&self) -> &trihands_dataset::Normalizer;
    fn dropped(&self) -> usize;
    fn batch(&self, indices: &[usize]) -> trihands_policy::Result<TrainBatch>;
}

impl SetData for EmbodimentData {
    fn len(&self) -> usize {
        self.len
    }
    fn keep_rows(&self, keep: &dyn Fn(usize) -> bool) -> Self {
        self.filter_rows(keep)
    }
    fn normalizer(&self) -> &trihands_dataset::Normalizer {
        &self.normalizer
    }
    fn dropped(&self) -> usize {
        self.dropped
    }
    fn batch(&self, indices: &[usize]) -> trihands_policy::Result<TrainBatch> {
        EmbodimentData::batch(self, indices)
    }
}

impl SetData for StreamData {
    fn len(&self) -> usize {
        StreamData::len(self)
    }
    fn keep_rows(&self, keep: &dyn Fn(usize) -> bool) -> Self {
        self.filter_rows(keep)
    }
    fn normalizer(&self) -> &trihands_dataset::Normalizer {
        &self.normalizer
    }
    fn dropped(&self) -> usize {
        self.dropped
    }
    fn batch(&self, indices: &[usize]) -> trihands_policy::Result<TrainBatch> {
        StreamData::batch(self, indices)
    }
}

/// Splits `all` (of the set at `path`) into training and held-out samples: robot episodes n−1, 2n−1, … of
/// `episodes` are held out.
fn split_set<D: SetData>(
    path: &Path,
    all: D,
    episodes: &[trihands_dataset::lerobot::EpisodeMeta],
    embodiment: Embodiment,
    source: &SourceConfig,
    space: trihands_dataset::ActionSpace,
    every_nth_episode: usize,
) -> Result<LoadedSet<D>> {
    let held_out: Vec<std::ops::Range<usize>> = if embodiment == Embodiment::Robot && every_nth_episode > 1 {
        episodes
            .iter()
            .enumerate()
            .filter(|(i, _)| i % every_nth_episode == every_nth_episode - 1)
            .map(|(_, e)| e.from..e.to)
            .collect()
    } else {
        Vec::new()
    };
    let is_held_out = |r: usize| held_out.iter().any(|range| range.contains(&r));
    let (train, validation) = if held_out.is_empty() {
        (all, None)
    } else {
        (all.keep_rows(&|r| !is_held_out(r)), Some(all.keep_rows(&is_held_out)))
    };
    if train.len() == 0 {
        return Err(PipelineError::input(path, "no training samples are left after the validation hold-out"));
    }
    let info = TrainingSetInfo {
        path: path.display().to_string(),
        source: source.clone(),
        space,
        normalizer: train.normalizer().clone(),
        samples: train.len(),
        dropped: train.dropped(),
    };
    Ok(LoadedSet { train, validation, info })
}

fn load_in_memory(
    path: &Path,
    embodiment: Embodiment,
    source: &SourceConfig,
    config: &PolicyConfig,
    every_nth_episode: usize,
) -> Result<LoadedSet<EmbodimentData>> {
    let mut set = TrainSet::open(path)?;
    // Images stored as video features (`build-human --images video`) are decoded once here (lerobot's
    // timestamp rule; needs the `video` feature).
    for key in std::iter::once(&source.ego_key).chain(source.wrist_key.iter()) {
        if set.dataset.feature(key).is_some_and(|f| f.dtype == "video") {
            set.dataset.decode_video_column(key, trihands_dataset::video::DEFAULT_TOLERANCE_S)?;
        }
    }
    let all = EmbodimentData::from_trainset(&set, embodiment, source, config)
        .map_err(|e| PipelineError::input(path, e.to_string()))?;
    split_set(path, all, &set.dataset.episodes, embodiment, source, set.meta.config.space, every_nth_episode)
}

fn load_streaming(
    path: &Path,
    embodiment: Embodiment,
    source: &SourceConfig,
    config: &PolicyConfig,
    every_nth_episode: usize,
) -> Result<LoadedSet<StreamData>> {
    let all =
        StreamData::open(path, embodiment, source, config).map_err(|e| PipelineError::input(path, e.to_string()))?;
    let (episodes, space) = (all.set().set.dataset.episodes.clone(), all.set().set.meta.config.space);
    split_set(path, all, &episodes, embodiment, source, space, every_nth_episode)
}

/// The trainer's source, its validation batches and what it was built from.
struct Prepared {
    source: Box<dyn DataSource>,
    validation: Vec<TrainBatch>,
    data: TrainingData,
    samples: (usize, usize),
    validation_samples: usize,
}

fn prepared<D: SetData>(
    robot: &[LoadedSet<D>],
    human: &[LoadedSet<D>],
    v: &ValidationConfig,
    source: Box<dyn DataSource>,
) -> Result<Prepared> {
    Ok(Prepared {
        source,
        validation: validation_batches(robot, v)?,
        data: TrainingData {
            robot: robot.iter().map(|s| s.info.clone()).collect(),
            human: human.iter().map(|s| s.info.clone()).collect(),
        },
        samples: (robot.iter().map(|s| s.train.len()).sum(), human.iter().map(|s| s.train.len()).sum()),
        validation_samples: robot.iter().filter_map(|s| s.validation.as_ref()).map(|d| d.len()).sum(),
    })
}

/// Opens every set of `config` with its loader.
fn prepare(config: &TrainStageConfig, policy: &PolicyConfig) -> Result<Prepared> {
    let every = config.validation.every_nth_episode;
    let humans = if config.train.cotrain { config.human.as_slice() } else { &[] };
    if config.loader.streaming {
        let robot = load_streaming(&config.robot[0], Embodiment::Robot, &config.robot_source, policy, every)?;
        let human = humans
            .first()
            .map(|p| load_streaming(p, Embodiment::Human, &config.human_source, policy, 0))
            .transpose()?;
        let options = LoaderOptions { workers: config.loader.workers, prefetch_steps: config.loader.prefetch_steps };
        let source = StreamingSource::new(
            human.as_ref().map(|h| h.train.clone()),
            robot.train.clone(),
            policy.augment,
            options,
        )?;
        prepared(std::slice::from_ref(&robot), human.as_slice(), &config.validation, Box::new(source))
    } else {
        let robot = config
            .robot
            .iter()
            .map(|p| load_in_memory(p, Embodiment::Robot, &config.robot_source, policy, every))
            .collect::<Result<Vec<_>>>()?;
        let human = humans
            .iter()
            .map(|p| load_in_memory(p, Embodiment::Human, &config.human_source, policy, 0))
            .collect::<Result<Vec<_>>>()?;
        let source = MultiSetSource {
            robot: robot.iter().map(|s| s.train.clone()).collect(),
            human: human.iter().map(|s| s.train.clone()).collect(),
            augment: policy.augment,
        };
        prepared(&robot, &human, &config.validation, Box::new(source))
    }
}

/// Fixed validation minibatches: every `stride`-th sample of each held-out set, in batches of `batch`.
fn validation_batches<D: SetData>(
    sets: &[LoadedSet<D>],
    v: &ValidationConfig,
) -> trihands_policy::Result<Vec<TrainBatch>> {
    let held: Vec<&D> = sets.iter().filter_map(|s| s.validation.as_ref()).collect();
    let total: usize = held.iter().map(|d| d.len()).sum();
    if total == 0 {
        return Ok(Vec::new());
    }
    let n = (v.batch * v.max_batches).min(total);
    let mut batches = Vec::new();
    for d in held {
        let len = d.len();
        let share = (n * len).div_ceil(total).max(1).min(len);
        let stride = (len / share).max(1);
        let indices: Vec<usize> = (0..len).step_by(stride).take(share).collect();
        for c in indices.chunks(v.batch) {
            batches.push(d.batch(c)?);
        }
    }
    Ok(batches)
}

/// Refuses `out` unless it is absent, empty, or (for `Replace`/`Resume`) a run folder this stage wrote.
fn check_out(out: &Path, existing: Existing) -> Result<Option<RunFile>> {
    let meta = match std::fs::symlink_metadata(out) {
        Ok(m) => m,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return if existing == Existing::Resume {
                Err(PipelineError::input(out, "there is no run to resume here"))
            } else {
                Ok(None)
            };
        }
        Err(e) => return Err(PipelineError::io(out, e)),
    };
    if !meta.is_dir() {
        return Err(PipelineError::input(out, "it is not a folder; nothing was changed"));
    }
    let mut names = Vec::new();
    for entry in std::fs::read_dir(out).map_err(|e| PipelineError::io(out, e))? {
        let entry = entry.map_err(|e| PipelineError::io(out, e))?;
        names.push(entry.file_name().to_string_lossy().into_owned());
    }
    // The run lock lives next to `out`, but a hidden temporary of an interrupted save may sit inside.
    names.retain(|n| !n.starts_with('.'));
    if names.is_empty() && existing != Existing::Resume {
        return Ok(None);
    }
    let run_path = out.join(RUN_FILE);
    let run: RunFile = read_json(&run_path).map_err(|_| {
        PipelineError::input(
            out,
            format!("it is not empty and has no readable {RUN_FILE}: not a trihands training run; nothing was changed"),
        )
    })?;
    if run.format != RUN_FORMAT {
        return Err(PipelineError::input(&run_path, format!("format {:?}, not {RUN_FORMAT:?}", run.format)));
    }
    if let Some(foreign) = names.iter().find(|n| !RUN_ENTRIES.contains(&n.as_str())) {
        return Err(PipelineError::input(
            out,
            format!("it holds {foreign:?}, which trihands did not write; nothing was changed"),
        ));
    }
    match existing {
        Existing::Refuse => Err(PipelineError::input(
            out,
            "it already holds a training run: resume it, or replace it explicitly (--force)",
        )),
        Existing::Replace => Ok(None),
        Existing::Resume => Ok(Some(run)),
    }
}

fn read_json<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<T> {
    let text = std::fs::read_to_string(path).map_err(|e| PipelineError::io(path, e))?;
    serde_json::from_str(&text).map_err(|e| PipelineError::Config { path: path.into(), message: e.to_string() })
}

fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    let text = serde_json::to_string_pretty(value).map_err(|e| PipelineError::InvalidConfig(e.to_string()))?;
    Ok(trihands_policy::train::write_atomic(path, text.as_bytes())?)
}

/// Trains a policy on `config`'s training sets into the run folder `out` (see the module docs), calling
/// `progress` after every step. With [`Existing::Resume`] the run continues from `out/last` with the config
/// saved in `out` (`config` is then ignored).
pub fn train(
    config: &TrainStageConfig,
    out: &Path,
    existing: Existing,
    progress: &mut dyn FnMut(&TrainProgress<'_>),
) -> Result<TrainReport> {
    // One run per folder at a time; checked before any work.
    let _lock = OutputLock::acquire(out, "run").map_err(|e| PipelineError::io(out, e))?;
    let previous = check_out(out, existing)?;
    let config = previous.as_ref().map_or_else(|| config.clone(), |r| r.config.clone());
    config.validate()?;
    let policy_config = config.policy_config();
    let Prepared { mut source, validation: val_batches, data, samples, validation_samples } =
        prepare(&config, &policy_config)?;
    let device = parse_device(&config.device)?;
    let parallel = config.data_parallel.iter().map(|d| parse_device(d)).collect::<std::result::Result<Vec<_>, _>>()?;
    let (mut trainer, mut best) = match &previous {
        Some(run) => (Trainer::resume(&out.join(LAST_DIR), &device)?, run.best),
        None => {
            clear_run(out)?;
            let t = Trainer::new(
                policy_config.clone(),
                config.train.clone(),
                PolicyStats::identity(&policy_config),
                &device,
            )?;
            (t, None)
        }
    };
    if trainer.config != policy_config {
        return Err(PipelineError::input(out.join(LAST_DIR), "its policy configuration differs from the run's config"));
    }
    if !parallel.is_empty() {
        trainer.set_data_parallel(&parallel)?;
    }
    trainer.data = Some(data);
    std::fs::create_dir_all(out).map_err(|e| PipelineError::io(out, e))?;
    let run_file = |best: Option<(usize, f64)>| RunFile { format: RUN_FORMAT.into(), config: config.clone(), best };
    write_json(&out.join(RUN_FILE), &run_file(best))?;
    let mut val_log = read_validation_log(&out.join("validation.csv"), trainer.step);
    let total = trainer.train.steps;
    while trainer.step < total {
        let log = trainer.step(source.as_mut())?;
        let done = trainer.step;
        let mut validation = None;
        if !val_batches.is_empty() && (done % config.validation.every_steps.max(1) == 0 || done == total) {
            let loss = trainer.validate(&val_batches, VAL_NOISE_SEED)?;
            validation = Some(loss);
            val_log.push((done, loss));
            if best.is_none_or(|(_, b)| loss < b) {
                best = Some((done, loss));
                Policy::from_trainer(&trainer).save(&out.join(BEST_DIR))?;
                write_json(&out.join(RUN_FILE), &run_file(best))?;
            }
        }
        progress(&TrainProgress { step: done, total, log: &log, validation });
        if config.checkpoint_every > 0 && done % config.checkpoint_every == 0 && done < total {
            trainer.save_checkpoint(&out.join(LAST_DIR))?;
            write_validation_log(&out.join("validation.csv"), &val_log)?;
        }
    }
    trainer.save_checkpoint(&out.join(LAST_DIR))?;
    if val_batches.is_empty() {
        best = Some((trainer.step, f64::NAN));
        Policy::from_trainer(&trainer).save(&out.join(BEST_DIR))?;
    }
    write_json(&out.join(RUN_FILE), &run_file(best))?;
    trainer.write_loss_csv(&out.join("loss.csv"))?;
    write_validation_log(&out.join("validation.csv"), &val_log)?;
    Ok(TrainReport {
        out: out.to_path_buf(),
        samples,
        validation_samples,
        best: best.unwrap_or((trainer.step, f64::NAN)),
        history: trainer.history.clone(),
    })
}

/// Removes a previous run's entries (only those this stage writes; `check_out` refused anything else).
fn clear_run(out: &Path) -> Result<()> {
    for name in RUN_ENTRIES {
        let p = out.join(name);
        match std::fs::symlink_metadata(&p) {
            Ok(m) if m.is_dir() => {
                if inspect_checkpoint_target(&p)? != CheckpointTarget::Absent {
                    std::fs::remove_dir_all(&p).map_err(|e| PipelineError::io(&p, e))?;
                }
            }
            Ok(_) => std::fs::remove_file(&p).map_err(|e| PipelineError::io(&p, e))?,
            Err(_) => {}
        }
    }
    Ok(())
}

fn read_validation_log(path: &Path, up_to: usize) -> Vec<(usize, f64)> {
    let Ok(text) = std::fs::read_to_string(path) else { return Vec::new() };
    text.lines()
        .skip(1)
        .filter_map(|l| {
            let mut f = l.split(',');
            Some((f.next()?.parse().ok()?, f.next()?.parse().ok()?))
        })
        .filter(|(s, _)| *s <= up_to)
        .collect()
}

fn write_validation_log(path: &Path, log: &[(usize, f64)]) -> Result<()> {
    let mut text = String::from("step,validation_loss\n");
    for (s, l) in log {
        text.push_str(&format!("{s},{l}\n"));
    }
    Ok(trihands_policy::train::write_atomic(path, text.as_bytes())?)
}

/// The inference checkpoint of a run folder (`best/`), or `dir` itself when it is a checkpoint.
pub fn checkpoint_of(dir: &Path) -> PathBuf {
    if dir.join(RUN_FILE).is_file() { dir.join(BEST_DIR) } else { dir.to_path_buf() }
}
