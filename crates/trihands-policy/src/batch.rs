//! Host-side batch and observation types (plain `Vec<f32>`, no burn types), and normalisation.
//!
//! These are what a data loader (e.g. `trihands-dataset`, which must not depend on burn) fills:
//!
//! | field | layout | units |
//! |---|---|---|
//! | `ego` | `[B, 3, S, S]` row-major (NCHW), `S = vision.image_size` | RGB in `[0, 1]` (mapped to `[−1, 1]` inside) |
//! | `wrist` | `[B, 3, s, s]`, `s = wrist_image_size`, or `None` (human data) | RGB in `[0, 1]` |
//! | `wrist_valid` | `[B]` | false masks a sample's wrist tokens (missing camera) |
//! | `proprio` | `[B, D_p]` | raw embodiment units (normalised inside with [`NormStats`]) |
//! | `actions` | `[B, H, D]` | raw embodiment units |
//! | `pad` | `[B, H]` | 1 = real step, 0 = padding past the episode end (excluded from the loss) |
//! | `embodiment` | human or robot | selects the encoder/decoder set |

use burn::prelude::*;
use serde::{Deserialize, Serialize};

use crate::config::{Embodiment, PolicyConfig};
use crate::error::{PolicyError, Result};
use crate::model::ObsTensors;

/// A batch of square images, NCHW, values in `[0, 1]`.
#[derive(Clone, Debug, PartialEq)]
pub struct ImageBatch {
    /// `batch·channels·size·size` values.
    pub data: Vec<f32>,
    /// Batch size.
    pub batch: usize,
    /// Channels (3).
    pub channels: usize,
    /// Height = width.
    pub size: usize,
}

impl ImageBatch {
    fn check(&self, what: &str) -> Result<()> {
        let n = self.batch * self.channels * self.size * self.size;
        if self.data.len() != n {
            return Err(PolicyError::Shape(format!(
                "{what}: {} values for [{}, {}, {}, {}]",
                self.data.len(),
                self.batch,
                self.channels,
                self.size,
                self.size
            )));
        }
        Ok(())
    }

    fn to_tensor(&self, device: &Device) -> Tensor<4> {
        let scaled: Vec<f32> = self.data.iter().map(|v| v * 2.0 - 1.0).collect();
        Tensor::<1>::from_floats(scaled.as_slice(), device).reshape([self.batch, self.channels, self.size, self.size])
    }
}

/// One minibatch of observations of a single embodiment.
#[derive(Clone, Debug, PartialEq)]
pub struct Observation {
    /// Ego camera.
    pub ego: ImageBatch,
    /// Wrist camera (robot only).
    pub wrist: Option<ImageBatch>,
    /// Per-sample validity of the wrist image.
    pub wrist_valid: Vec<bool>,
    /// `[B, D_p]` raw proprioception.
    pub proprio: Vec<f32>,
    /// Whose data.
    pub embodiment: Embodiment,
}

impl Observation {
    /// Batch size.
    pub fn batch(&self) -> usize {
        self.ego.batch
    }

    /// Validates sizes and converts to normalised tensors.
    pub fn to_tensors(&self, config: &PolicyConfig, stats: &PolicyStats, device: &Device) -> Result<ObsTensors> {
        self.ego.check("ego image")?;
        let b = self.batch();
        let dp = config.dims(self.embodiment).proprio_dim;
        if self.proprio.len() != b * dp {
            return Err(PolicyError::Shape(format!(
                "proprio has {} values, expected {b}×{dp} for {}",
                self.proprio.len(),
                self.embodiment.name()
            )));
        }
        let wrist = match &self.wrist {
            Some(w) => {
                w.check("wrist image")?;
                if w.batch != b {
                    return Err(PolicyError::Shape(format!("wrist batch {} ≠ ego batch {b}", w.batch)));
                }
                Some(w.to_tensor(device))
            }
            None => None,
        };
        let wrist_valid = if wrist.is_some() {
            if self.wrist_valid.is_empty() { vec![true; b] } else { self.wrist_valid.clone() }
        } else {
            Vec::new()
        };
        let st = stats.get(self.embodiment);
        let proprio = st.proprio.normalize(&self.proprio)?;
        Ok(ObsTensors {
            ego: self.ego.to_tensor(device),
            wrist,
            wrist_valid,
            proprio: Tensor::<1>::from_floats(proprio.as_slice(), device).reshape([b, dp]),
            embodiment: self.embodiment,
        })
    }
}

/// A training minibatch: observations and the demonstrated action chunks.
#[derive(Clone, Debug, PartialEq)]
pub struct TrainBatch {
    /// Observations.
    pub obs: Observation,
    /// `[B, H, D]` raw actions.
    pub actions: Vec<f32>,
    /// `[B, H]` validity (1 real, 0 padding).
    pub pad: Vec<f32>,
}

impl ImageBatch {
    /// Samples `start..start + len` (clamped to the batch).
    pub fn samples(&self, start: usize, len: usize) -> Self {
        let per = self.channels * self.size * self.size;
        let (a, b) = (start.min(self.batch), (start + len).min(self.batch));
        // Field by field: `..self.clone()` would copy the whole batch's pixels for every share.
        Self { data: self.data[a * per..b * per].to_vec(), batch: b - a, channels: self.channels, size: self.size }
    }
}

/// Elements `start..start + len` of rows of `per` values each (clamped to the data).
fn rows(v: &[f32], per: usize, start: usize, len: usize) -> Vec<f32> {
    let n = v.len() / per.max(1);
    let (a, b) = (start.min(n), (start + len).min(n));
    v[a * per..b * per].to_vec()
}

impl Observation {
    /// Samples `start..start + len` (clamped to the batch).
    pub fn samples(&self, start: usize, len: usize) -> Self {
        let b = self.batch().max(1);
        let valid_end = (start + len).min(self.wrist_valid.len());
        Self {
            ego: self.ego.samples(start, len),
            wrist: self.wrist.as_ref().map(|w| w.samples(start, len)),
            wrist_valid: self.wrist_valid.get(start.min(valid_end)..valid_end).unwrap_or_default().to_vec(),
            proprio: rows(&self.proprio, self.proprio.len() / b, start, len),
            embodiment: self.embodiment,
        }
    }
}

impl TrainBatch {
    /// Samples `start..start + len` (clamped to the batch): one device's share of a data-parallel step.
    pub fn samples(&self, start: usize, len: usize) -> Self {
        let b = self.obs.batch().max(1);
        Self {
            obs: self.obs.samples(start, len),
            actions: rows(&self.actions, self.actions.len() / b, start, len),
            pad: rows(&self.pad, self.pad.len() / b, start, len),
        }
    }

    /// Normalised action tensor `[B, H, D]` and pad tensor `[B, H]`.
    pub fn action_tensors(
        &self,
        config: &PolicyConfig,
        stats: &PolicyStats,
        device: &Device,
    ) -> Result<(Tensor<3>, Tensor<2>)> {
        let b = self.obs.batch();
        let h = config.horizon;
        let d = config.dims(self.obs.embodiment).action_dim;
        if self.actions.len() != b * h * d || self.pad.len() != b * h {
            return Err(PolicyError::Shape(format!(
                "actions have {} values (pad {}), expected {b}×{h}×{d} (pad {b}×{h})",
                self.actions.len(),
                self.pad.len()
            )));
        }
        let a = stats.get(self.obs.embodiment).action.normalize(&self.actions)?;
        Ok((
            Tensor::<1>::from_floats(a.as_slice(), device).reshape([b, h, d]),
            Tensor::<1>::from_floats(self.pad.as_slice(), device).reshape([b, h]),
        ))
    }
}

/// Per-dimension mean and standard deviation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NormStats {
    /// Mean per dimension.
    pub mean: Vec<f32>,
    /// Standard deviation per dimension (floored at [`NormStats::MIN_STD`] when used).
    pub std: Vec<f32>,
}

impl NormStats {
    /// Floor of the standard deviation (constant dimensions stay finite).
    pub const MIN_STD: f32 = 1e-3;

    /// Identity normalisation of `d` dims.
    pub fn identity(d: usize) -> Self {
        Self { mean: vec![0.0; d], std: vec![1.0; d] }
    }

    /// Statistics of row-major `[N, d]` data.
    pub fn from_data(values: &[f32], d: usize) -> Result<Self> {
        if d == 0 || values.is_empty() || !values.len().is_multiple_of(d) {
            return Err(PolicyError::Shape(format!("{} values are not a non-empty [N, {d}] array", values.len())));
        }
        let n = (values.len() / d) as f64;
        let mut mean = vec![0f64; d];
        for row in values.chunks(d) {
            for (m, v) in mean.iter_mut().zip(row) {
                *m += f64::from(*v);
            }
        }
        mean.iter_mut().for_each(|m| *m /= n);
        let mut var = vec![0f64; d];
        for row in values.chunks(d) {
            for ((s, v), m) in var.iter_mut().zip(row).zip(&mean) {
                *s += (f64::from(*v) - m).powi(2);
            }
        }
        Ok(Self {
            mean: mean.iter().map(|&m| m as f32).collect(),
            std: var.iter().map(|&s| (s / n).sqrt() as f32).collect(),
        })
    }

    fn dim(&self) -> usize {
        self.mean.len()
    }

    /// `(x − mean) / std` over rows of `[N, d]`.
    pub fn normalize(&self, x: &[f32]) -> Result<Vec<f32>> {
        let d = self.dim();
        if d == 0 || !x.len().is_multiple_of(d) || self.std.len() != d {
            return Err(PolicyError::Shape(format!("{} values do not fit stats of dim {d}", x.len())));
        }
        Ok(x.iter().enumerate().map(|(i, v)| (v - self.mean[i % d]) / self.std[i % d].max(Self::MIN_STD)).collect())
    }

    /// Inverse of [`NormStats::normalize`].
    pub fn denormalize(&self, x: &[f32]) -> Result<Vec<f32>> {
        let d = self.dim();
        if d == 0 || !x.len().is_multiple_of(d) || self.std.len() != d {
            return Err(PolicyError::Shape(format!("{} values do not fit stats of dim {d}", x.len())));
        }
        Ok(x.iter().enumerate().map(|(i, v)| v * self.std[i % d].max(Self::MIN_STD) + self.mean[i % d]).collect())
    }
}

/// Action and proprio statistics of one embodiment.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EmbodimentStats {
    /// Per action dimension.
    pub action: NormStats,
    /// Per proprio dimension.
    pub proprio: NormStats,
}

/// Normalisation statistics of both embodiments (stored in checkpoints).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PolicyStats {
    /// Human.
    pub human: EmbodimentStats,
    /// Robot.
    pub robot: EmbodimentStats,
}

impl PolicyStats {
    /// Identity statistics for a config.
    pub fn identity(c: &PolicyConfig) -> Self {
        let s = |e: Embodiment| EmbodimentStats {
            action: NormStats::identity(c.dims(e).action_dim),
            proprio: NormStats::identity(c.dims(e).proprio_dim),
        };
        Self { human: s(Embodiment::Human), robot: s(Embodiment::Robot) }
    }

    /// Statistics of one embodiment.
    pub fn get(&self, e: Embodiment) -> &EmbodimentStats {
        match e {
            Embodiment::Human => &self.human,
            Embodiment::Robot => &self.robot,
        }
    }

    /// Computes one embodiment's statistics from training batches.
    pub fn from_batches(batches: &[TrainBatch], c: &PolicyConfig, e: Embodiment) -> Result<EmbodimentStats> {
        let d = c.dims(e);
        let mut acts = Vec::new();
        let mut props = Vec::new();
        for b in batches.iter().filter(|b| b.obs.embodiment == e) {
            let h = c.horizon;
            for (s, row) in b.actions.chunks(h * d.action_dim).enumerate() {
                for (k, step) in row.chunks(d.action_dim).enumerate() {
                    if b.pad.get(s * h + k).copied().unwrap_or(0.0) > 0.5 {
                        acts.extend_from_slice(step);
                    }
                }
            }
            props.extend_from_slice(&b.obs.proprio);
        }
        Ok(EmbodimentStats {
            action: NormStats::from_data(&acts, d.action_dim)?,
            proprio: NormStats::from_data(&props, d.proprio_dim)?,
        })
    }
}
