//! Minibatches from trihands training sets: the dataset → policy glue.
//!
//! A [`TrainSetSource`] holds one [`EmbodimentData`] per embodiment, decoded once from a
//! [`trihands_dataset::TrainSet`]: images as bytes (CHW), proprioception and action chunks already
//! normalised by the set's own [`Normalizer`] (the paper's per-dataset mean-centring and ±1 scaling,
//! rotations untouched), so the model's own [`crate::PolicyStats`] should be the identity. Chunks whose
//! positions leave the 1st–99th percentile range are dropped when the set was built with
//! `OutlierMode::Drop`, and clipped otherwise.
//!
//! A set too large to decode into memory (`3·S²` bytes a sample) is streamed instead:
//! [`crate::stream::StreamingSource`] reads and decodes the images on demand in worker threads and returns
//! the same batches, bit for bit, through the shared functions of this module.

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use trihands_dataset::image::{Augment, ImageConfig, ImagePipeline};
use trihands_dataset::lerobot::Column;
use trihands_dataset::trainset::keys;
use trihands_dataset::{Normalizer, TrainSet};

use crate::batch::{ImageBatch, Observation, TrainBatch};
use crate::config::{Embodiment, PolicyConfig};
use crate::error::{PolicyError, Result};
use crate::train::DataSource;

/// Which columns of a training set feed the policy.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SourceConfig {
    /// Image feature of the ego camera.
    pub ego_key: String,
    /// Image feature of the wrist camera (robot only).
    pub wrist_key: Option<String>,
    /// One-value feature with the gripper opening as a fraction of fully open; it replaces the grasp
    /// dimension of the proprioception (as `2·fraction − 1`). Without it that dimension is 0.
    pub gripper_key: Option<String>,
    /// Chunk positions relative to the current position, in normalised units (openpi's delta-action
    /// transform): the target of step k is `norm(a_k) − norm(s)` on x, y, z, so the first step of a chunk
    /// sits near 0 whatever the model's absolute error. Rotations and the grasp stay absolute. Whoever
    /// executes the chunk adds the normalised state back ([`to_absolute`]).
    pub relative_positions: bool,
}

/// Undoes [`SourceConfig::relative_positions`] on one normalised action step, given the sample's
/// normalised proprioception.
pub fn to_absolute(step: &mut [f64], proprio: &[f32]) {
    for (a, s) in step.iter_mut().zip(proprio).take(3) {
        *a += f64::from(*s);
    }
}

/// One embodiment's samples, decoded.
#[derive(Clone, Debug)]
pub struct EmbodimentData {
    /// Whose samples.
    pub embodiment: Embodiment,
    /// Number of samples.
    pub len: usize,
    image_size: usize,
    ego: Vec<u8>,
    wrist_size: usize,
    wrist: Option<Vec<u8>>,
    proprio_dim: usize,
    proprio: Vec<f32>,
    horizon: usize,
    action_dim: usize,
    actions: Vec<f32>,
    pad: Vec<f32>,
    /// The action normaliser of the set (to map predictions back).
    pub normalizer: Normalizer,
    /// Samples dropped by the percentile filter.
    pub dropped: usize,
    /// The training-set row of each sample, ascending (rows the percentile filter dropped are absent).
    pub rows: Vec<usize>,
}

fn image_cells<'a>(set: &'a TrainSet, key: &str) -> Result<&'a [trihands_dataset::lerobot::ImageCell]> {
    match set.dataset.frames.columns.get(key) {
        Some(Column::Image(cells)) => Ok(cells),
        Some(_) => Err(PolicyError::Config(format!("training set column `{key}` is not an image"))),
        None => Err(PolicyError::Config(format!("training set has no column `{key}`"))),
    }
}

pub(crate) fn decode_chw(bytes: &[u8], name: &str, size: usize, out: &mut Vec<u8>) -> Result<()> {
    let img = trihands_dataset::image::decode_image(bytes, name)?;
    if img.width() as usize != size || img.height() as usize != size {
        return Err(PolicyError::Shape(format!(
            "{name}: image is {}×{}, the policy wants {size}²",
            img.width(),
            img.height()
        )));
    }
    let plane = size * size;
    let start = out.len();
    out.resize(start + 3 * plane, 0);
    for (i, p) in img.pixels().enumerate() {
        for c in 0..3 {
            out[start + c * plane + i] = p[c];
        }
    }
    Ok(())
}

/// The normalised proprioception of one state: the encoded TCP pose (`D` values, grasp slot last),
/// normalised, with the grasp slot set from the gripper fraction (`2·f − 1`) or 0.
pub fn proprio_vector(normalizer: &Normalizer, state: &[f64], gripper_fraction: Option<f64>) -> Vec<f32> {
    let mut v = state.to_vec();
    normalizer.normalize(&mut v);
    if let Some(last) = v.last_mut() {
        *last = gripper_fraction.map_or(0.0, |f| 2.0 * f.clamp(0.0, 1.0) - 1.0);
    }
    v.into_iter().map(|x| x as f32).collect()
}

/// Checks that `set`'s actions fit `config`'s `embodiment` dims and horizon; returns the action dimension.
pub(crate) fn check_set_dims(set: &TrainSet, embodiment: Embodiment, config: &PolicyConfig) -> Result<usize> {
    let dims = config.dims(embodiment);
    let space_dim = set.meta.config.space.dim();
    let horizon = set.meta.config.chunk.horizon;
    if dims.action_dim != space_dim || dims.proprio_dim != space_dim || horizon != config.horizon {
        return Err(PolicyError::Config(format!(
            "training set has {space_dim}-D actions over {horizon} steps; the {} policy wants {}-D actions, {}-D proprio, {} steps",
            embodiment.name(),
            dims.action_dim,
            dims.proprio_dim,
            config.horizon
        )));
    }
    Ok(space_dim)
}

/// The set's `action` normaliser.
pub(crate) fn set_normalizer(set: &TrainSet) -> Result<Normalizer> {
    set.stats
        .features
        .get(keys::ACTION)
        .cloned()
        .ok_or_else(|| PolicyError::Config("training set stats have no `action` normaliser".into()))
}

/// The gripper-fraction column the source names, if any.
pub(crate) fn gripper_column<'a>(set: &'a TrainSet, source: &SourceConfig) -> Result<Option<&'a [f32]>> {
    match source.gripper_key.as_deref() {
        Some(k) => match set.dataset.frames.columns.get(k) {
            Some(Column::F32 { dim: 1, values }) => Ok(Some(values.as_slice())),
            _ => Err(PolicyError::Config(format!("training set has no one-value float column `{k}`"))),
        },
        None => Ok(None),
    }
}

/// Training-set row `i` as the policy is trained on it: normalised actions (`H·D`, relative positions
/// where the source asks for them), appended to `actions`; padding flags (1 = real step) to `pad`; and
/// the normalised proprioception to `proprio`. Both loaders call this, so their batches agree bit for bit.
pub(crate) fn push_targets(
    set: &TrainSet,
    i: usize,
    normalizer: &Normalizer,
    gripper: Option<&[f32]>,
    source: &SourceConfig,
    out: (&mut Vec<f32>, &mut Vec<f32>, &mut Vec<f32>),
) -> Result<()> {
    let (actions, pads, proprios) = out;
    let space_dim = set.meta.config.space.dim();
    let (chunk, pad) = set.chunk(i).ok_or_else(|| PolicyError::Shape(format!("sample {i}: no chunk")))?;
    let state = set
        .dataset
        .row_f64(keys::STATE, i)
        .ok_or_else(|| PolicyError::Shape(format!("sample {i}: no `{}`", keys::STATE)))?;
    let fraction = gripper.and_then(|g| g.get(i)).map(|&f| f64::from(f));
    let proprio = proprio_vector(normalizer, &state, fraction);
    for (step, &p) in chunk.chunks_exact(space_dim).zip(pad) {
        let mut v: Vec<f64> = step.iter().map(|&x| f64::from(x)).collect();
        normalizer.normalize(&mut v);
        if source.relative_positions {
            for (a, s) in v.iter_mut().zip(&proprio).take(3) {
                *a -= f64::from(*s);
            }
        }
        actions.extend(v.iter().map(|&x| x as f32));
        pads.push(if p { 0.0 } else { 1.0 });
    }
    proprios.extend(proprio);
    Ok(())
}

/// One sample's parts, borrowed, for [`assemble_batch`].
pub(crate) struct SampleParts<'a> {
    /// Ego image, CHW bytes.
    pub ego: &'a [u8],
    /// Wrist image, CHW bytes.
    pub wrist: Option<&'a [u8]>,
    /// `H·D` normalised actions.
    pub actions: &'a [f32],
    /// `H` padding flags.
    pub pad: &'a [f32],
    /// Normalised proprioception.
    pub proprio: &'a [f32],
}

/// A minibatch from samples (images scaled to `[0, 1]` as `byte / 255`); `wrist` says whether the batch
/// carries a wrist camera (of side `ws`).
pub(crate) fn assemble_batch(
    embodiment: Embodiment,
    (s, ws): (usize, usize),
    wrist: bool,
    samples: &[SampleParts<'_>],
) -> Result<TrainBatch> {
    let b = samples.len();
    let mut ego = Vec::with_capacity(b * 3 * s * s);
    let mut wrist_data = wrist.then(|| Vec::with_capacity(b * 3 * ws * ws));
    let (mut proprio, mut actions, mut pad) = (Vec::new(), Vec::new(), Vec::new());
    for p in samples {
        ego.extend(p.ego.iter().map(|&v| f32::from(v) / 255.0));
        if let Some(out) = wrist_data.as_mut() {
            let src = p.wrist.ok_or_else(|| PolicyError::Shape("sample without its wrist image".into()))?;
            out.extend(src.iter().map(|&v| f32::from(v) / 255.0));
        }
        proprio.extend_from_slice(p.proprio);
        actions.extend_from_slice(p.actions);
        pad.extend_from_slice(p.pad);
    }
    let wrist = wrist_data.map(|data| ImageBatch { data, batch: b, channels: 3, size: ws });
    Ok(TrainBatch {
        obs: Observation {
            ego: ImageBatch { data: ego, batch: b, channels: 3, size: s },
            wrist_valid: if wrist.is_some() { vec![true; b] } else { Vec::new() },
            wrist,
            proprio,
            embodiment,
        },
        actions,
        pad,
    })
}

/// What a uniform draw of one minibatch takes from the step's RNG: `batch` sample indices in `0..len`,
/// then (with augmentation) the images' seed. Both loaders draw through this, in this order.
pub(crate) fn draw_batch(rng: &mut ChaCha8Rng, len: usize, batch: usize, augment: bool) -> (Vec<usize>, Option<u64>) {
    let indices: Vec<usize> = (0..batch).map(|_| rng.random_range(0..len)).collect();
    let seed = augment.then(|| rng.random::<u64>());
    (indices, seed)
}

/// Augments a drawn minibatch's images with `seed` (the wrist camera with `seed ^ WRIST_SEED`).
pub fn augment_batch(batch: &mut TrainBatch, augment: &Augment, seed: u64) -> Result<()> {
    augment_images(&mut batch.obs.ego, augment, seed)?;
    if let Some(w) = batch.obs.wrist.as_mut() {
        augment_images(w, augment, seed ^ WRIST_SEED)?;
    }
    Ok(())
}

impl EmbodimentData {
    /// Decodes `set` for `embodiment` under `config`.
    pub fn from_trainset(
        set: &TrainSet,
        embodiment: Embodiment,
        source: &SourceConfig,
        config: &PolicyConfig,
    ) -> Result<Self> {
        let space_dim = check_set_dims(set, embodiment, config)?;
        let horizon = set.meta.config.chunk.horizon;
        let normalizer = set_normalizer(set)?;
        let ego_cells = image_cells(set, &source.ego_key)?;
        let wrist_cells = source.wrist_key.as_deref().map(|k| image_cells(set, k)).transpose()?;
        let gripper = gripper_column(set, source)?;
        let (s, ws) = (config.vision.image_size, config.wrist_image_size);
        let mut data = Self {
            embodiment,
            len: 0,
            image_size: s,
            ego: Vec::new(),
            wrist_size: ws,
            wrist: wrist_cells.map(|_| Vec::new()),
            proprio_dim: space_dim,
            proprio: Vec::new(),
            horizon,
            action_dim: space_dim,
            actions: Vec::new(),
            pad: Vec::new(),
            normalizer,
            dropped: 0,
            rows: Vec::new(),
        };
        // Drop mode (the dataset's rule): samples with an unpadded step outside [q01, q99] are left out.
        let filter = set.sample_filter_with(&data.normalizer)?;
        data.dropped = filter.dropped.len();
        for &i in &filter.kept {
            push_targets(
                set,
                i,
                &data.normalizer,
                gripper,
                source,
                (&mut data.actions, &mut data.pad, &mut data.proprio),
            )?;
            let cell = ego_cells.get(i).ok_or_else(|| PolicyError::Shape(format!("sample {i}: no ego image")))?;
            decode_chw(&cell.bytes, &format!("{} row {i}", source.ego_key), s, &mut data.ego)?;
            if let (Some(cells), Some(buf)) = (wrist_cells, data.wrist.as_mut()) {
                let cell = cells.get(i).ok_or_else(|| PolicyError::Shape(format!("sample {i}: no wrist image")))?;
                decode_chw(&cell.bytes, &format!("wrist row {i}"), ws, buf)?;
            }
            data.rows.push(i);
            data.len += 1;
        }
        if data.len == 0 {
            return Err(PolicyError::Config(format!("no usable {} samples in the training set", embodiment.name())));
        }
        Ok(data)
    }

    /// The samples whose training-set row passes `keep` (e.g. the episodes held out for validation).
    pub fn filter_rows(&self, keep: impl Fn(usize) -> bool) -> Self {
        let (img, wimg) = (3 * self.image_size * self.image_size, 3 * self.wrist_size * self.wrist_size);
        let hd = self.horizon * self.action_dim;
        let mut out = Self {
            len: 0,
            ego: Vec::new(),
            wrist: self.wrist.as_ref().map(|_| Vec::new()),
            proprio: Vec::new(),
            actions: Vec::new(),
            pad: Vec::new(),
            rows: Vec::new(),
            ..self.clone_meta()
        };
        for (i, &row) in self.rows.iter().enumerate().filter(|(_, r)| keep(**r)) {
            out.ego.extend_from_slice(&self.ego[i * img..(i + 1) * img]);
            if let (Some(dst), Some(src)) = (out.wrist.as_mut(), self.wrist.as_ref()) {
                dst.extend_from_slice(&src[i * wimg..(i + 1) * wimg]);
            }
            out.proprio.extend_from_slice(&self.proprio[i * self.proprio_dim..(i + 1) * self.proprio_dim]);
            out.actions.extend_from_slice(&self.actions[i * hd..(i + 1) * hd]);
            out.pad.extend_from_slice(&self.pad[i * self.horizon..(i + 1) * self.horizon]);
            out.rows.push(row);
            out.len += 1;
        }
        out
    }

    /// Everything but the samples.
    fn clone_meta(&self) -> Self {
        Self {
            embodiment: self.embodiment,
            len: 0,
            image_size: self.image_size,
            ego: Vec::new(),
            wrist_size: self.wrist_size,
            wrist: None,
            proprio_dim: self.proprio_dim,
            proprio: Vec::new(),
            horizon: self.horizon,
            action_dim: self.action_dim,
            actions: Vec::new(),
            pad: Vec::new(),
            normalizer: self.normalizer.clone(),
            dropped: self.dropped,
            rows: Vec::new(),
        }
    }

    /// The sample stored for training-set row `row`, if the percentile filter kept it.
    pub fn sample_of_row(&self, row: usize) -> Option<usize> {
        self.rows.binary_search(&row).ok()
    }

    /// Sample `i`'s chunk exactly as the policy is trained on it: normalised actions (`H·D`, relative
    /// positions where the source asked for them), its padding flags (1 = real step) and its normalised
    /// proprioception.
    pub fn sample(&self, i: usize) -> Option<(&[f32], &[f32], &[f32])> {
        let hd = self.horizon * self.action_dim;
        Some((
            self.actions.get(i * hd..(i + 1) * hd)?,
            self.pad.get(i * self.horizon..(i + 1) * self.horizon)?,
            self.proprio.get(i * self.proprio_dim..(i + 1) * self.proprio_dim)?,
        ))
    }

    /// A minibatch of the samples `indices`.
    pub fn batch(&self, indices: &[usize]) -> Result<TrainBatch> {
        let (s, ws) = (self.image_size, self.wrist_size);
        let (img, wimg) = (3 * s * s, 3 * ws * ws);
        let hd = self.horizon * self.action_dim;
        let mut parts = Vec::with_capacity(indices.len());
        for &i in indices {
            if i >= self.len {
                return Err(PolicyError::Shape(format!("sample {i} of {}", self.len)));
            }
            parts.push(SampleParts {
                ego: &self.ego[i * img..(i + 1) * img],
                wrist: self.wrist.as_ref().map(|w| &w[i * wimg..(i + 1) * wimg]),
                actions: &self.actions[i * hd..(i + 1) * hd],
                pad: &self.pad[i * self.horizon..(i + 1) * self.horizon],
                proprio: &self.proprio[i * self.proprio_dim..(i + 1) * self.proprio_dim],
            });
        }
        assemble_batch(self.embodiment, (s, ws), self.wrist.is_some(), &parts)
    }
}

/// Applies `augment` (seeded: one draw per image from `seed`, then `seed + 1`, …) to every image of a
/// batch in place, through the dataset crate's [`ImagePipeline`] — the same pipeline and parameters in
/// training and at inference.
pub fn augment_images(images: &mut ImageBatch, augment: &Augment, seed: u64) -> Result<()> {
    let s = images.size;
    let plane = s * s;
    if images.channels != 3 || images.data.len() != images.batch * 3 * plane {
        return Err(PolicyError::Shape(format!(
            "cannot augment a batch of {} values as {}×{}×{s}²",
            images.data.len(),
            images.batch,
            images.channels
        )));
    }
    let pipeline = ImagePipeline::new(ImageConfig { size: s as u32, augment: Some(*augment) })?;
    for (b, sample) in images.data.chunks_exact_mut(3 * plane).enumerate() {
        let img = image::RgbImage::from_fn(s as u32, s as u32, |x, y| {
            let i = y as usize * s + x as usize;
            let px = |c: usize| (sample[c * plane + i] * 255.0).round().clamp(0.0, 255.0) as u8;
            image::Rgb([px(0), px(1), px(2)])
        });
        let out = pipeline.process(&img, Some(seed.wrapping_add(b as u64)))?;
        for (i, p) in out.pixels().enumerate() {
            for c in 0..3 {
                sample[c * plane + i] = f32::from(p[c]) / 255.0;
            }
        }
    }
    Ok(())
}

/// Minibatches drawn uniformly (with replacement) from decoded training sets.
#[derive(Clone, Debug)]
pub struct TrainSetSource {
    /// Human samples (absent for robot-only training).
    pub human: Option<EmbodimentData>,
    /// Robot samples.
    pub robot: EmbodimentData,
    /// Image augmentation of every drawn minibatch (the policy's [`PolicyConfig::augment`]).
    pub augment: Option<Augment>,
}

/// Seeds the wrist camera's augmentation apart from the ego camera's.
pub const WRIST_SEED: u64 = 0x5752_4953_5400_0000;

impl DataSource for TrainSetSource {
    fn sample(&mut self, embodiment: Embodiment, batch: usize, rng: &mut ChaCha8Rng) -> Result<TrainBatch> {
        let data = match embodiment {
            Embodiment::Robot => &self.robot,
            Embodiment::Human => {
                self.human.as_ref().ok_or_else(|| PolicyError::Config("no human data to sample".into()))?
            }
        };
        let (indices, seed) = draw_batch(rng, data.len, batch, self.augment.is_some());
        let mut out = data.batch(&indices)?;
        if let (Some(augment), Some(seed)) = (&self.augment, seed) {
            augment_batch(&mut out, augment, seed)?;
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};
    use rand::SeedableRng;
    use trihands_dataset::lerobot::ImageCell;
    use trihands_dataset::trainset::{BuildConfig, build_human};
    use trihands_dataset::{ActionSpace, HumanEpisode, RotationRepr};

    fn human_set(frames: usize, size: u32) -> TrainSet {
        let episode = |offset: f64| HumanEpisode {
            task: "pick".into(),
            camera_from_tool: (0..frames)
                .map(|t| {
                    let x = offset + 0.01 * t as f64;
                    nalgebra::Isometry3::from_parts(
                        Translation3::new(x, -0.5 * x, 0.5),
                        UnitQuaternion::from_euler_angles(0.1 * x, 0.0, 0.0),
                    )
                })
                .collect(),
            world_from_camera: vec![nalgebra::Isometry3::identity(); frames],
            images: Some(
                (0..frames)
                    .map(|t| {
                        let img = image::RgbImage::from_pixel(size, size, image::Rgb([t as u8, 100, 200]));
                        ImageCell { bytes: trihands_dataset::image::encode_png(&img).unwrap(), path: String::new() }
                    })
                    .collect(),
            ),
        };
        let cfg = BuildConfig { space: ActionSpace { rotation: RotationRepr::SixD }, ..BuildConfig::default() };
        build_human(&[episode(0.0), episode(0.2)], 30, &cfg, serde_json::Value::Null).unwrap()
    }

    fn config() -> PolicyConfig {
        let mut c = PolicyConfig::tiny();
        c.human.action_dim = 10;
        c.human.proprio_dim = 10;
        c
    }

    fn source() -> SourceConfig {
        SourceConfig {
            ego_key: "observation.images.ego".into(),
            wrist_key: None,
            gripper_key: None,
            relative_positions: false,
        }
    }

    #[test]
    fn batches_carry_normalised_chunks_images_and_proprio() {
        let set = human_set(40, 16);
        let c = config();
        let data = EmbodimentData::from_trainset(&set, Embodiment::Human, &source(), &c).unwrap();
        assert_eq!(data.len, set.len());
        let batch = data.batch(&[0, data.len - 1]).unwrap();
        assert_eq!(batch.obs.ego.data.len(), 2 * 3 * 16 * 16);
        // The red channel of sample 0 is frame 0's value (0), of the last sample frame 39's.
        assert_eq!(batch.obs.ego.data[0], 0.0);
        assert!((batch.obs.ego.data[3 * 16 * 16] - 39.0 / 255.0).abs() < 1e-6);
        assert_eq!(batch.actions.len(), 2 * 30 * 10);
        // Normalised positions stay in ±1; the chunk's first step is the normalised state's next pose.
        assert!(batch.actions.chunks(10).all(|a| a[..3].iter().all(|v| v.abs() <= 1.0 + 1e-6)));
        let mut first = set.chunk(0).unwrap().0[..10].iter().map(|&v| f64::from(v)).collect::<Vec<_>>();
        data.normalizer.normalize(&mut first);
        for (a, b) in batch.actions[..10].iter().zip(&first) {
            assert!((f64::from(*a) - b).abs() < 1e-6);
        }
        // The grasp slot of the proprioception is 0 without a gripper column.
        assert_eq!(batch.obs.proprio[9], 0.0);
        // Padded steps are flagged 0 at the end of an episode.
        let last = &batch.pad[30..];
        assert_eq!(last[0], 1.0);
        assert_eq!(last[29], 0.0);
        let mut src = TrainSetSource { human: Some(data.clone()), robot: data, augment: None };
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        assert_eq!(src.sample(Embodiment::Human, 4, &mut rng).unwrap().obs.batch(), 4);
    }

    #[test]
    fn relative_positions_round_trip() {
        let set = human_set(40, 16);
        let c = config();
        let abs = EmbodimentData::from_trainset(&set, Embodiment::Human, &source(), &c).unwrap();
        let rel_source = SourceConfig { relative_positions: true, ..source() };
        let rel = EmbodimentData::from_trainset(&set, Embodiment::Human, &rel_source, &c).unwrap();
        let (a, r) = (abs.batch(&[3]).unwrap(), rel.batch(&[3]).unwrap());
        for k in 0..30 {
            let mut step: Vec<f64> = r.actions[k * 10..(k + 1) * 10].iter().map(|&v| f64::from(v)).collect();
            to_absolute(&mut step, &r.obs.proprio);
            for (x, y) in step.iter().zip(&a.actions[k * 10..(k + 1) * 10]) {
                assert!((x - f64::from(*y)).abs() < 1e-5);
            }
        }
    }

    #[test]
    fn mismatched_sets_are_errors_not_panics() {
        let set = human_set(35, 16);
        let mut c = config();
        c.human.action_dim = 4;
        assert!(EmbodimentData::from_trainset(&set, Embodiment::Human, &source(), &c).is_err());
        let bad = SourceConfig { ego_key: "nope".into(), ..source() };
        assert!(EmbodimentData::from_trainset(&set, Embodiment::Human, &bad, &config()).is_err());
        let wrong_size = human_set(35, 8);
        assert!(EmbodimentData::from_trainset(&wrong_size, Embodiment::Human, &source(), &config()).is_err());
        let data = EmbodimentData::from_trainset(&set, Embodiment::Human, &source(), &config()).unwrap();
        assert!(data.batch(&[data.len]).is_err());
    }
}
