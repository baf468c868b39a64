//! Human and robot training sets: chunked actions in the shared action space, written as LeRobot v3.0
//! datasets with trihands metadata.
//!
//! Every training set has the same columns, whatever the embodiment (`D` = action dimension, `H` = horizon):
//! * `observation.state` (float32 `D`): the tool/TCP pose at `t` in camera `t`, grasp entry 0;
//! * `action` (float32 `D`): the first step of the chunk (`a_t` in camera `t`), so plain lerobot loaders see
//!   a per-frame action;
//! * `action.chunk` (float32 `H·D`, flattened row-major `[k][d]`, because 2-D features are a lerobot trap):
//!   the head-stabilised chunk;
//! * `action.chunk_is_pad` (bool `H`);
//! * `observation.world_from_camera` (float32 12: translation, then the rotation matrix column-major);
//! * any carried-through source features (e.g. `observation.images.wrist`) unchanged.
//!
//! `meta/trihands.json` records the embodiment, action space, chunking and source; `meta/trihands_stats.json`
//! holds the [`StatsFile`] of the chunk actions (non-padded steps) with the normaliser's mode. With
//! [`ChunkEnd::Drop`](crate::chunk::ChunkEnd::Drop) the last `H − 1` frames of each episode are not written.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};
use serde_json::Value;
use trihands_geometry::Pose;
use trihands_geometry::rotation::rotation_from_6d;
use trihands_geometry::transform::{pose_from_parts, rotation_matrix};

use crate::action::{ActionSpace, Grasp, grasp_from_gripper};
use crate::chunk::{ChunkConfig, Chunks, human_chunks, robot_chunks};
use crate::error::{DatasetError, Result};
use crate::lerobot::{Column, DatasetBuilder, FeatureInfo, LeRobotDataset, write_v30};
use crate::sampler::Embodiment;
use crate::stats::{
    Normalizer, OutlierMode, SHARD_FORMAT, Scaling, Shard, ShardHeader, StatsAccumulator, StatsFile, StatsShard,
};

/// Format tag of `meta/trihands.json`.
pub const TRAINSET_FORMAT: &str = "trihands-trainset/1";

/// Column names.
pub mod keys {
    /// Current pose.
    pub const STATE: &str = "observation.state";
    /// First chunk step.
    pub const ACTION: &str = "action";
    /// Flattened chunk.
    pub const CHUNK: &str = "action.chunk";
    /// Chunk pad mask.
    pub const CHUNK_PAD: &str = "action.chunk_is_pad";
    /// Camera pose.
    pub const CAMERA: &str = "observation.world_from_camera";
}

/// Build settings shared by both embodiments.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct BuildConfig {
    /// Action space.
    pub space: ActionSpace,
    /// Chunking.
    pub chunk: ChunkConfig,
    /// Outlier handling recorded in (and used by) the stats.
    pub outliers: OutlierMode,
    /// Scaling rule of the normaliser.
    pub scaling: Scaling,
}

/// `meta/trihands.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainSetMeta {
    /// [`TRAINSET_FORMAT`].
    pub format: String,
    /// Human or robot.
    pub embodiment: Embodiment,
    /// Settings used.
    pub config: BuildConfig,
    /// Free-form provenance (source path, grasp threshold…).
    pub source: Value,
}

/// One human episode as the hand pipeline delivers it.
#[derive(Clone, Debug, PartialEq)]
pub struct HumanEpisode {
    /// Task text.
    pub task: String,
    /// Per-frame tool pose in that frame's camera (`camera_from_tool`).
    pub camera_from_tool: Vec<Pose>,
    /// Per-frame ego camera pose (`world_from_camera`).
    pub world_from_camera: Vec<Pose>,
    /// Optional per-frame ego images (PNG/JPEG bytes), written as `observation.images.ego`.
    pub images: Option<Vec<crate::lerobot::ImageCell>>,
}

fn camera_row(p: &Pose) -> [f32; 12] {
    let mut out = [0.0f32; 12];
    let t = p.translation.vector;
    out[0] = t.x as f32;
    out[1] = t.y as f32;
    out[2] = t.z as f32;
    for (o, v) in out[3..].iter_mut().zip(rotation_matrix(p).as_slice()) {
        *o = *v as f32;
    }
    out
}

fn base_features(cfg: &BuildConfig) -> Vec<(String, FeatureInfo)> {
    let names = cfg.space.names();
    let mut chunk_names = Vec::new();
    for k in 0..cfg.chunk.horizon {
        for n in &names {
            chunk_names.push(format!("{k}.{n}"));
        }
    }
    let cam: Vec<String> = ["x", "y", "z", "r00", "r10", "r20", "r01", "r11", "r21", "r02", "r12", "r22"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    vec![
        (keys::STATE.into(), FeatureInfo::float32(&names)),
        (keys::ACTION.into(), FeatureInfo::float32(&names)),
        (keys::CHUNK.into(), FeatureInfo::float32(&chunk_names)),
        (
            keys::CHUNK_PAD.into(),
            FeatureInfo { dtype: "bool".into(), shape: vec![cfg.chunk.horizon], names: Value::Null, info: None },
        ),
        (keys::CAMERA.into(), FeatureInfo::float32(&cam)),
    ]
}

/// The per-episode columns for chunked frames.
fn episode_columns(chunks: &Chunks, state: &[Pose], cameras: &[Pose], space: &ActionSpace) -> BTreeMap<String, Column> {
    let (h, d) = (chunks.horizon, chunks.dim);
    let mut state_v = Vec::with_capacity(chunks.len() * d);
    let mut action_v = Vec::with_capacity(chunks.len() * d);
    let mut cam_v = Vec::with_capacity(chunks.len() * 12);
    for (i, &t) in chunks.frames.iter().enumerate() {
        state_v.extend(space.encode(&state[t], Grasp::NoOp).iter().map(|&v| v as f32));
        action_v.extend(chunks.step(i, 0).unwrap_or_default().iter().map(|&v| v as f32));
        cam_v.extend(camera_row(&cameras[t]));
    }
    let mut cols = BTreeMap::new();
    cols.insert(keys::STATE.into(), Column::F32 { dim: d, values: state_v });
    cols.insert(keys::ACTION.into(), Column::F32 { dim: d, values: action_v });
    cols.insert(
        keys::CHUNK.into(),
        Column::F32 { dim: h * d, values: chunks.actions.iter().map(|&v| v as f32).collect() },
    );
    cols.insert(keys::CHUNK_PAD.into(), Column::Bool { dim: h, values: chunks.is_pad.clone() });
    cols.insert(keys::CAMERA.into(), Column::F32 { dim: 12, values: cam_v });
    cols
}

fn normalizer_from(acc: &StatsAccumulator, cfg: &BuildConfig) -> Result<Normalizer> {
    let stats = acc.finish(&cfg.space.names())?;
    Normalizer::new(stats, &cfg.space.kinds(), cfg.outliers, cfg.scaling)
}

/// Stats accumulator over the chunk actions of a training set (exact quantiles for positions only).
pub fn chunk_stats_accumulator(space: &ActionSpace) -> StatsAccumulator {
    let track: Vec<bool> = space.kinds().iter().map(|k| *k == crate::action::DimKind::Position).collect();
    StatsAccumulator::with_quantile_dims(&track)
}

/// Which samples of a training set the percentile filter keeps (see [`TrainSet::sample_filter`]).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SampleFilter {
    /// The outlier mode that decided.
    pub mode: OutlierMode,
    /// Indices of the kept samples, ascending: what samplers draw from.
    pub kept: Vec<usize>,
    /// Indices of the dropped samples, ascending (always empty in [`OutlierMode::Clip`]).
    pub dropped: Vec<usize>,
}

impl SampleFilter {
    /// Number of samples before filtering.
    pub fn total(&self) -> usize {
        self.kept.len() + self.dropped.len()
    }

    /// One line for logs: `drop: kept 99 of 101 samples, dropped 2 outside [q01, q99]`.
    pub fn summary(&self) -> String {
        let mode = match self.mode {
            OutlierMode::Clip => "clip",
            OutlierMode::Drop => "drop",
        };
        format!(
            "{mode}: kept {} of {} samples, dropped {} outside [q01, q99]",
            self.kept.len(),
            self.total(),
            self.dropped.len()
        )
    }
}

/// One shard's stats state over a training set's chunk actions (non-padded steps, exact quantiles for the
/// positions), for a sharded stats pass: shard `i/n` takes the episodes [`Shard::range`] of `0..episodes`.
/// [`merge_shards`](crate::stats::merge_shards) of all `n` shards gives the same [`StatsFile`] as one pass.
pub fn shard_stats(set: &TrainSet, shard: Shard, mode: OutlierMode, scaling: Scaling) -> Result<StatsShard> {
    let space = set.meta.config.space;
    let d = space.dim();
    let mut acc = chunk_stats_accumulator(&space);
    let mut samples = 0u64;
    for e in shard.range(set.dataset.episodes.len()) {
        let rows = set.dataset.episode_rows(e).unwrap_or_default();
        for i in rows {
            let (chunk, pad) = set.chunk(i).ok_or_else(|| DatasetError::MissingColumn {
                path: set.dataset.root.join("data"),
                column: format!("{} of sample {i}", keys::CHUNK),
            })?;
            let mut step = vec![0.0; d];
            for (s, &p) in chunk.chunks_exact(d).zip(pad) {
                if !p {
                    step.iter_mut().zip(s).for_each(|(o, &v)| *o = f64::from(v));
                    acc.push(&step)?;
                }
            }
            samples += 1;
        }
    }
    Ok(StatsShard {
        header: ShardHeader {
            format: SHARD_FORMAT.into(),
            source: embodiment_label(set.meta.embodiment).into(),
            feature: keys::ACTION.into(),
            names: space.names(),
            kinds: space.kinds(),
            mode,
            scaling,
            shard,
            samples,
        },
        accumulator: acc,
    })
}

/// The stats-file source label of an embodiment (`"human"`, `"robot"`).
pub fn embodiment_label(e: Embodiment) -> &'static str {
    match e {
        Embodiment::Human => "human",
        Embodiment::Robot => "robot",
    }
}

/// A training set in memory.
#[derive(Clone, Debug, PartialEq)]
pub struct TrainSet {
    /// The LeRobot dataset.
    pub dataset: LeRobotDataset,
    /// trihands metadata.
    pub meta: TrainSetMeta,
    /// The stats of the chunk actions.
    pub stats: StatsFile,
}

impl TrainSet {
    /// Writes the set as a LeRobot v3.0 dataset (atomically; `out` must not exist).
    pub fn write(&self, out: &Path) -> Result<()> {
        let meta = serde_json::to_vec_pretty(&self.meta).map_err(|e| DatasetError::InvalidInput(e.to_string()))?;
        let stats = self.stats.to_json()?.into_bytes();
        write_v30(&self.dataset, out, &[("meta/trihands.json", meta), ("meta/trihands_stats.json", stats)])
    }

    /// Opens a training set written by [`Self::write`], after verifying every file against its checksum
    /// manifest ([`crate::integrity`]); a set without one is refused ([`DatasetError::Unverified`]).
    pub fn open(root: &Path) -> Result<Self> {
        // Every file, `meta/trihands*.json` included, against `meta/trihands_checksums.json` (required).
        crate::integrity::require_verified(root)?;
        let dataset = LeRobotDataset::open_unverified(root)?;
        Self::from_opened(root, dataset)
    }

    /// [`Self::write`] for a set too large to hold its images: the `image` features of
    /// `self.dataset.info.features` that `self.dataset.frames.columns` lacks come from `fetch` (feature key,
    /// row), one episode at a time ([`crate::lerobot::write_v30_with_images`]).
    pub fn write_with_images(&self, out: &Path, fetch: crate::lerobot::ImageFetch<'_>) -> Result<()> {
        let meta = serde_json::to_vec_pretty(&self.meta).map_err(|e| DatasetError::InvalidInput(e.to_string()))?;
        let stats = self.stats.to_json()?.into_bytes();
        crate::lerobot::write_v30_with_images(
            &self.dataset,
            out,
            &[("meta/trihands.json", meta), ("meta/trihands_stats.json", stats)],
            fetch,
        )
    }

    /// The training set around an already opened (and verified) dataset: reads and checks the trihands
    /// metadata and stats.
    pub(crate) fn from_opened(root: &Path, dataset: LeRobotDataset) -> Result<Self> {
        let meta_path = root.join("meta/trihands.json");
        let text = std::fs::read_to_string(&meta_path).map_err(crate::error::io_err(&meta_path))?;
        let meta: TrainSetMeta = serde_json::from_str(&text).map_err(|e| DatasetError::Json {
            path: meta_path.clone(),
            line: e.line(),
            message: e.to_string(),
        })?;
        if meta.format != TRAINSET_FORMAT {
            return Err(DatasetError::Unsupported { path: meta_path, message: format!("format {}", meta.format) });
        }
        let stats = StatsFile::load(&root.join("meta/trihands_stats.json"))?;
        for key in [keys::STATE, keys::ACTION, keys::CHUNK, keys::CHUNK_PAD] {
            if !dataset.frames.columns.contains_key(key) {
                return Err(DatasetError::MissingColumn { path: root.join("data"), column: key.into() });
            }
        }
        Ok(Self { dataset, meta, stats })
    }

    /// Number of samples (frames with a chunk).
    pub fn len(&self) -> usize {
        self.dataset.frames.len()
    }

    /// True when empty.
    pub fn is_empty(&self) -> bool {
        self.dataset.frames.is_empty()
    }

    /// The chunk of sample `i` (`H·D` values) and its pad mask.
    pub fn chunk(&self, i: usize) -> Option<(&[f32], &[bool])> {
        let (Some(Column::F32 { dim, values }), Some(Column::Bool { dim: h, values: pad })) =
            (self.dataset.frames.columns.get(keys::CHUNK), self.dataset.frames.columns.get(keys::CHUNK_PAD))
        else {
            return None;
        };
        Some((values.get(i * dim..(i + 1) * dim)?, pad.get(i * h..(i + 1) * h)?))
    }

    /// The action normaliser of the set's stats file.
    pub fn normalizer(&self) -> Result<&Normalizer> {
        self.stats.features.get(keys::ACTION).ok_or_else(|| DatasetError::Inconsistent {
            path: self.dataset.root.join("meta/trihands_stats.json"),
            message: format!("no `{}` normaliser", keys::ACTION),
        })
    }

    /// The samples that training uses under the set's own stats: every sample in
    /// [`OutlierMode::Clip`]; in [`OutlierMode::Drop`] those whose non-padded chunk steps all have positions
    /// inside `[q01, q99]` (the paper's percentile filtering, read literally).
    pub fn sample_filter(&self) -> Result<SampleFilter> {
        self.sample_filter_with(self.normalizer()?)
    }

    /// [`Self::sample_filter`] under another normaliser (e.g. stats recomputed with a different mode).
    pub fn sample_filter_with(&self, normalizer: &Normalizer) -> Result<SampleFilter> {
        let d = self.meta.config.space.dim();
        if normalizer.kinds.len() != d {
            return Err(DatasetError::InvalidInput(format!(
                "normaliser of {} dimensions for a {d}-D training set",
                normalizer.kinds.len()
            )));
        }
        let mut filter = SampleFilter { mode: normalizer.mode, kept: Vec::new(), dropped: Vec::new() };
        for i in 0..self.len() {
            let (chunk, pad) = self.chunk(i).ok_or_else(|| DatasetError::MissingColumn {
                path: self.dataset.root.join("data"),
                column: format!("{} / {} of sample {i}", keys::CHUNK, keys::CHUNK_PAD),
            })?;
            if chunk.len() != pad.len() * d {
                return Err(DatasetError::WrongLength {
                    path: self.dataset.root.join("data"),
                    row: i,
                    column: keys::CHUNK.into(),
                    expected: pad.len() * d,
                    found: chunk.len(),
                });
            }
            if normalizer.keeps_flat_chunk(chunk, pad) {
                filter.kept.push(i);
            } else {
                filter.dropped.push(i);
            }
        }
        Ok(filter)
    }

    /// All non-padded chunk steps, flat (`D` values each) as `f64`: the data behind the stats and plots.
    pub fn chunk_steps(&self) -> Vec<f64> {
        let d = self.meta.config.space.dim();
        let mut out = Vec::new();
        for i in 0..self.len() {
            if let Some((c, pad)) = self.chunk(i) {
                for (step, p) in c.chunks_exact(d).zip(pad) {
                    if !p {
                        out.extend(step.iter().map(|&v| f64::from(v)));
                    }
                }
            }
        }
        out
    }
}

/// Builds a human training set.
pub fn build_human(episodes: &[HumanEpisode], fps: u32, cfg: &BuildConfig, source: Value) -> Result<TrainSet> {
    let mut features = base_features(cfg);
    let with_images = episodes.first().is_some_and(|e| e.images.is_some());
    if with_images {
        features.push((
            "observation.images.ego".into(),
            FeatureInfo {
                dtype: "image".into(),
                shape: vec![0, 0, 3],
                names: serde_json::json!(["height", "width", "channels"]),
                info: None,
            },
        ));
    }
    let mut builder = DatasetBuilder::new(fps, Some("human"), features)?;
    let mut acc = chunk_stats_accumulator(&cfg.space);
    for (e, ep) in episodes.iter().enumerate() {
        let chunks = human_chunks(&ep.camera_from_tool, &ep.world_from_camera, &cfg.space, &cfg.chunk)
            .map_err(|err| with_episode(err, e))?;
        if chunks.is_empty() {
            continue;
        }
        acc.push_chunks(&chunks)?;
        let mut cols = episode_columns(&chunks, &ep.camera_from_tool, &ep.world_from_camera, &cfg.space);
        if with_images {
            let imgs = ep.images.as_ref().filter(|i| i.len() == ep.camera_from_tool.len()).ok_or_else(|| {
                DatasetError::InvalidInput(format!("episode {e}: images missing or not one per frame"))
            })?;
            cols.insert(
                "observation.images.ego".into(),
                Column::Image(chunks.frames.iter().filter_map(|&t| imgs.get(t).cloned()).collect()),
            );
        }
        builder.add_episode(&ep.task, chunks.len(), cols)?;
    }
    let normalizer = normalizer_from(&acc, cfg)?;
    Ok(TrainSet {
        dataset: builder.finish(),
        meta: TrainSetMeta { format: TRAINSET_FORMAT.into(), embodiment: Embodiment::Human, config: *cfg, source },
        stats: StatsFile::new("human", keys::ACTION, normalizer),
    })
}

fn with_episode(err: DatasetError, e: usize) -> DatasetError {
    match err {
        DatasetError::NonFinite { row, column, .. } => {
            DatasetError::NonFinite { path: format!("episode {e}").into(), row, column }
        }
        other => other,
    }
}

/// How a robot dataset stores the TCP pose and gripper in a float feature.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct RobotImportConfig {
    /// Feature with the commanded TCP pose in the camera frame and the commanded gripper, laid out
    /// `[x, y, z, r00, r10, r20, r01, r11, r21, gripper]` (lerobot-tiny's `action`). Default `"action"`.
    pub pose_key: String,
    /// Smallest commanded-gripper change that counts as open/close (default 0.01).
    pub grasp_threshold: f64,
    /// Source features copied through unchanged (default none; e.g. `observation.images.wrist`).
    pub carry: Vec<String>,
    /// Feature with the *measured* TCP pose in the same layout as `pose_key` (lerobot's
    /// `observation.state`), stored as the training set's `observation.state`: what a policy sees as
    /// proprioception when it runs. `None` (default): the commanded pose at `t`, which the arm reaches
    /// only at `t + 1`, so the state a policy is trained on differs from the one it is given on the arm.
    #[serde(default)]
    pub state_key: Option<String>,
}

impl Default for RobotImportConfig {
    fn default() -> Self {
        Self { pose_key: "action".into(), grasp_threshold: 0.01, carry: Vec::new(), state_key: None }
    }
}

/// Reads a 10-D `[xyz, 6D rotation, gripper]` column of rows `from..to` as poses and gripper values.
fn pose_rows(source: &LeRobotDataset, key: &str, from: usize, to: usize) -> Result<(Vec<Pose>, Vec<f64>)> {
    let col = source
        .frames
        .columns
        .get(key)
        .ok_or_else(|| DatasetError::MissingColumn { path: source.root.join("data"), column: key.to_string() })?;
    let dim = match col {
        Column::F32 { dim, .. } | Column::F64 { dim, .. } => *dim,
        _ => 0,
    };
    if dim != 10 {
        return Err(DatasetError::ColumnType {
            path: source.root.join("data"),
            column: key.to_string(),
            expected: "float vector of 10 (xyz, 6D rotation, gripper)".into(),
            found: format!("{dim} values"),
        });
    }
    let mut poses = Vec::with_capacity(to.saturating_sub(from));
    let mut gripper = Vec::with_capacity(to.saturating_sub(from));
    for row in from..to {
        let v = col.row_f64(row).ok_or_else(|| DatasetError::InvalidInput(format!("row {row} missing")))?;
        let mut six = [0.0; 6];
        six.copy_from_slice(&v[3..9]);
        let r = rotation_from_6d(&six).map_err(|_| DatasetError::NonFinite {
            path: source.root.join("data"),
            row,
            column: format!("{key} (degenerate rotation)"),
        })?;
        poses.push(pose_from_parts(&r, &nalgebra::Vector3::new(v[0], v[1], v[2])));
        gripper.push(v[9]);
    }
    Ok((poses, gripper))
}

fn slice_column(col: &Column, from: usize, frames: &[usize]) -> Column {
    let pick = |dim: usize| frames.iter().flat_map(move |&t| (from + t) * dim..(from + t + 1) * dim);
    match col {
        Column::F32 { dim, values } => {
            Column::F32 { dim: *dim, values: pick(*dim).filter_map(|i| values.get(i).copied()).collect() }
        }
        Column::F64 { dim, values } => {
            Column::F64 { dim: *dim, values: pick(*dim).filter_map(|i| values.get(i).copied()).collect() }
        }
        Column::I64 { dim, values } => {
            Column::I64 { dim: *dim, values: pick(*dim).filter_map(|i| values.get(i).copied()).collect() }
        }
        Column::Bool { dim, values } => {
            Column::Bool { dim: *dim, values: pick(*dim).filter_map(|i| values.get(i).copied()).collect() }
        }
        Column::Image(cells) => Column::Image(frames.iter().filter_map(|&t| cells.get(from + t).cloned()).collect()),
    }
}

/// Imports a LeRobot robot dataset (v2.1 or v3.0, already opened) into a robot training set.
pub fn import_robot(source: &LeRobotDataset, import: &RobotImportConfig, cfg: &BuildConfig) -> Result<TrainSet> {
    // Types are checked up front, before any episode is read.
    pose_rows(source, &import.pose_key, 0, 0)?;
    if let Some(k) = &import.state_key {
        pose_rows(source, k, 0, 0)?;
    }
    let mut features = base_features(cfg);
    for k in &import.carry {
        let f = source.feature(k).ok_or_else(|| DatasetError::MissingColumn {
            path: source.root.join("meta/info.json"),
            column: k.clone(),
        })?;
        if !source.frames.columns.contains_key(k) {
            return Err(DatasetError::Unsupported {
                path: source.root.clone(),
                message: format!("cannot carry `{k}` ({})", f.dtype),
            });
        }
        features.push((k.clone(), f.clone()));
    }
    let mut builder = DatasetBuilder::new(source.info.fps, source.info.robot_type.as_deref(), features)?;
    let mut acc = chunk_stats_accumulator(&cfg.space);
    for (e, meta) in source.episodes.iter().enumerate() {
        let (poses, gripper) = pose_rows(source, &import.pose_key, meta.from, meta.to)?;
        let grasp = grasp_from_gripper(&gripper, import.grasp_threshold)?;
        let chunks = robot_chunks(&poses, &grasp, None, &cfg.space, &cfg.chunk).map_err(|err| with_episode(err, e))?;
        if chunks.is_empty() {
            continue;
        }
        acc.push_chunks(&chunks)?;
        let cameras = vec![Pose::identity(); poses.len()];
        let state = match &import.state_key {
            Some(k) => pose_rows(source, k, meta.from, meta.to)?.0,
            None => poses.clone(),
        };
        let mut cols = episode_columns(&chunks, &state, &cameras, &cfg.space);
        for k in &import.carry {
            if let Some(c) = source.frames.columns.get(k) {
                cols.insert(k.clone(), slice_column(c, meta.from, &chunks.frames));
            }
        }
        let task = source
            .frames
            .task_index
            .get(meta.from)
            .and_then(|&t| source.tasks.get(t as usize))
            .cloned()
            .unwrap_or_default();
        builder.add_episode(&task, chunks.len(), cols)?;
    }
    let normalizer = normalizer_from(&acc, cfg)?;
    let provenance = serde_json::json!({
        "source": source.root.display().to_string(),
        "codebase_version": source.info.codebase_version,
        "pose_key": import.pose_key,
        "grasp_threshold": import.grasp_threshold,
        "carry": import.carry,
        "state_key": import.state_key,
    });
    Ok(TrainSet {
        dataset: builder.finish(),
        meta: TrainSetMeta {
            format: TRAINSET_FORMAT.into(),
            embodiment: Embodiment::Robot,
            config: *cfg,
            source: provenance,
        },
        stats: StatsFile::new("robot", keys::ACTION, normalizer),
    })
}

/// A pose in JSON: `[x, y, z, qw, qx, qy, qz]` (translation in metres, unit quaternion).
pub type PoseJson = [f64; 7];

/// One episode of a human-episodes JSON file (what the hand pipeline hands to `trihands dataset build-human`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HumanEpisodeJson {
    /// Task text.
    pub task: String,
    /// `camera_from_tool` per frame.
    pub camera_from_tool: Vec<PoseJson>,
    /// `world_from_camera` per frame.
    pub world_from_camera: Vec<PoseJson>,
}

/// A human-episodes JSON file: `{"fps": 30, "episodes": [...]}`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HumanEpisodesFile {
    /// Frame rate.
    pub fps: u32,
    /// Episodes.
    pub episodes: Vec<HumanEpisodeJson>,
}

/// `[x, y, z, qw, qx, qy, qz]` of a pose.
pub fn pose_to_json(p: &Pose) -> PoseJson {
    let t = p.translation.vector;
    let q = trihands_geometry::rotation::quat_to_wxyz(&p.rotation);
    [t.x, t.y, t.z, q[0], q[1], q[2], q[3]]
}

impl HumanEpisodesFile {
    /// Reads and converts a human-episodes file; errors name the episode, the array and the frame.
    pub fn load(path: &Path) -> Result<(u32, Vec<HumanEpisode>)> {
        let text = std::fs::read_to_string(path).map_err(crate::error::io_err(path))?;
        let file: HumanEpisodesFile = serde_json::from_str(&text).map_err(|e| DatasetError::Json {
            path: path.into(),
            line: e.line(),
            message: e.to_string(),
        })?;
        let mut out = Vec::new();
        for (e, ep) in file.episodes.iter().enumerate() {
            let conv = |poses: &[PoseJson], name: &str| -> Result<Vec<Pose>> {
                poses
                    .iter()
                    .enumerate()
                    .map(|(row, p)| {
                        let bad = || DatasetError::NonFinite {
                            path: path.into(),
                            row,
                            column: format!("episodes[{e}].{name} (non-finite or non-unit quaternion)"),
                        };
                        if p.iter().any(|v| !v.is_finite()) {
                            return Err(bad());
                        }
                        let q =
                            trihands_geometry::rotation::quat_from_wxyz([p[3], p[4], p[5], p[6]]).map_err(|_| bad())?;
                        Ok(Pose::from_parts(nalgebra::Translation3::new(p[0], p[1], p[2]), q))
                    })
                    .collect()
            };
            out.push(HumanEpisode {
                task: ep.task.clone(),
                camera_from_tool: conv(&ep.camera_from_tool, "camera_from_tool")?,
                world_from_camera: conv(&ep.world_from_camera, "world_from_camera")?,
                images: None,
            });
        }
        Ok((file.fps, out))
    }
}

/// The dataset guard of the human build (issue 15): a human frame whose tool position lies farther from the
/// head (the ego camera, so `|camera_from_tool.translation|`) than an arm can reach comes from a bad
/// triangulation or hand fit, and a handful of them would set the normalisation range. The guard reports
/// them and, with `refuse`, keeps them out of the training set.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ReachGuard {
    /// Largest plausible distance (metres) of the tool from the ego camera (default 1.2: an adult's arm,
    /// shoulder to fingertips ≈ 0.8 m, plus the head–shoulder offset ≈ 0.3 m, with margin).
    pub max_reach_m: f64,
    /// Refuse the implausible frames (default false: report only). A refused frame is cut out of its
    /// episode, and each run of plausible frames between refused ones becomes an episode of its own, so no
    /// chunk spans a refused frame.
    pub refuse: bool,
}

impl Default for ReachGuard {
    fn default() -> Self {
        Self { max_reach_m: 1.2, refuse: false }
    }
}

/// What the [`ReachGuard`] found.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ReachReport {
    /// The guard's limit (metres).
    pub max_reach_m: f64,
    /// Frames checked.
    pub frames: usize,
    /// Frames farther than the limit (or non-finite).
    pub implausible_frames: usize,
    /// Episodes with at least one implausible frame.
    pub episodes_affected: usize,
    /// Farthest finite tool distance seen (metres).
    pub max_distance_m: f64,
    /// Whether the implausible frames were refused.
    pub refused: bool,
    /// Up to 20 (episode, frame, distance in metres) examples.
    pub examples: Vec<(usize, usize, f64)>,
}

fn reach_ok(p: &Pose, max: f64) -> bool {
    let d = p.translation.vector.norm();
    d.is_finite() && d <= max
}

/// Reports the human frames outside the guard's reach.
pub fn reach_report(episodes: &[HumanEpisode], guard: &ReachGuard) -> ReachReport {
    let mut r = ReachReport { max_reach_m: guard.max_reach_m, refused: guard.refuse, ..ReachReport::default() };
    for (e, ep) in episodes.iter().enumerate() {
        let mut affected = false;
        for (t, p) in ep.camera_from_tool.iter().enumerate() {
            r.frames += 1;
            let d = p.translation.vector.norm();
            if d.is_finite() {
                r.max_distance_m = r.max_distance_m.max(d);
            }
            if !reach_ok(p, guard.max_reach_m) {
                r.implausible_frames += 1;
                affected = true;
                if r.examples.len() < 20 {
                    r.examples.push((e, t, d));
                }
            }
        }
        r.episodes_affected += usize::from(affected);
    }
    r
}

/// The episodes with the implausible frames cut out (each run of plausible frames becomes an episode).
pub fn refuse_out_of_reach(episodes: &[HumanEpisode], guard: &ReachGuard) -> Vec<HumanEpisode> {
    let mut out = Vec::new();
    for ep in episodes {
        let n = ep.camera_from_tool.len().min(ep.world_from_camera.len());
        let mut t = 0;
        while t < n {
            if !reach_ok(&ep.camera_from_tool[t], guard.max_reach_m) {
                t += 1;
                continue;
            }
            let start = t;
            while t < n && reach_ok(&ep.camera_from_tool[t], guard.max_reach_m) {
                t += 1;
            }
            out.push(HumanEpisode {
                task: ep.task.clone(),
                camera_from_tool: ep.camera_from_tool[start..t].to_vec(),
                world_from_camera: ep.world_from_camera[start..t].to_vec(),
                images: ep.images.as_ref().map(|i| i.get(start..t).map(<[_]>::to_vec).unwrap_or_default()),
            });
        }
    }
    out
}

/// [`build_human`] behind the [`ReachGuard`]: the report is recorded in the source (`"reach_guard"`) and
/// returned; with `guard.refuse` the implausible frames are left out ([`refuse_out_of_reach`]).
pub fn build_human_guarded(
    episodes: &[HumanEpisode],
    fps: u32,
    cfg: &BuildConfig,
    source: Value,
    guard: &ReachGuard,
) -> Result<(TrainSet, ReachReport)> {
    let report = reach_report(episodes, guard);
    let mut source = match source {
        Value::Object(m) => Value::Object(m),
        Value::Null => Value::Object(serde_json::Map::new()),
        other => serde_json::json!({ "source": other }),
    };
    source["reach_guard"] = serde_json::to_value(&report).map_err(|e| DatasetError::InvalidInput(e.to_string()))?;
    let set = if guard.refuse && report.implausible_frames > 0 {
        build_human(&refuse_out_of_reach(episodes, guard), fps, cfg, source)?
    } else {
        build_human(episodes, fps, cfg, source)?
    };
    Ok((set, report))
}
