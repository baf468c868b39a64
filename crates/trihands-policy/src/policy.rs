//! Inference: [`Policy::act`] → a chunk of `horizon` actions in embodiment units.

use std::path::Path;

use burn::module::Module;
use burn::prelude::*;

use crate::batch::{Observation, PolicyStats};
use crate::config::{Embodiment, PolicyConfig};
use crate::error::{PolicyError, Result};
use crate::flow;
use crate::model::PolicyModel;
use crate::train::{CONFIG_FILE, EMA_FILE, STATS_FILE, Trainer, WEIGHTS_FILE, read_json, verify_checkpoint};
use crate::training_data::{DATA_FILE, TrainingData};

/// A chunk of predicted actions, row-major `[batch, horizon, dim]`, denormalised.
#[derive(Clone, Debug, PartialEq)]
pub struct ActionChunk {
    /// Values.
    pub actions: Vec<f32>,
    /// Batch size.
    pub batch: usize,
    /// Chunk length `H`.
    pub horizon: usize,
    /// Action dimension.
    pub dim: usize,
    /// How many leading actions the executor runs before re-planning.
    pub execute: usize,
}

impl ActionChunk {
    /// The actions of sample `b` to execute now (`execute × dim` values).
    pub fn to_execute(&self, b: usize) -> Option<&[f32]> {
        let start = b * self.horizon * self.dim;
        self.actions.get(start..start + self.execute * self.dim)
    }
}

/// A trained policy on an inference (non-autodiff) device.
#[derive(Clone, Debug)]
pub struct Policy {
    /// The network.
    pub model: PolicyModel,
    /// Normalisation statistics.
    pub stats: PolicyStats,
    /// The training sets it was trained on (their columns and normalisers), when the checkpoint says.
    pub data: Option<TrainingData>,
    device: Device,
}

impl Policy {
    /// Wraps a model and statistics.
    pub fn new(model: PolicyModel, stats: PolicyStats, device: &Device) -> Self {
        Self { model, stats, data: None, device: device.clone() }
    }

    /// A freshly initialised (untrained) policy, e.g. for latency measurements.
    pub fn random(config: &PolicyConfig, seed: u64, device: &Device) -> Result<Self> {
        Ok(Self::new(PolicyModel::new_seeded(config, seed, device)?, PolicyStats::identity(config), device))
    }

    /// The trainer's evaluation weights ([`Trainer::eval_model`]: the moving average when it keeps one), moved
    /// off autodiff.
    pub fn from_trainer(t: &Trainer) -> Self {
        let device = t.device().clone().inner();
        Self { data: t.data.clone(), ..Self::new(t.eval_model(), t.stats.clone(), &device) }
    }

    /// Loads a checkpoint folder written by [`Trainer::save_checkpoint`] or [`Policy::save`], after checking
    /// the SHA-256 of the files it reads against the checkpoint's manifest (a mismatch is
    /// [`PolicyError::Checksum`] naming the file). A trainer checkpoint that keeps a moving average of the
    /// weights runs the average ([`EMA_FILE`]), as validation and checkpoint selection did.
    pub fn load(dir: &Path, device: &Device) -> Result<Self> {
        let manifest = verify_checkpoint(dir, &[CONFIG_FILE, STATS_FILE])?;
        let weights = if manifest.files.contains_key(EMA_FILE) { EMA_FILE } else { WEIGHTS_FILE };
        verify_checkpoint(dir, &[weights])?;
        let config: PolicyConfig = read_json(&dir.join(CONFIG_FILE))?;
        let stats: PolicyStats = read_json(&dir.join(STATS_FILE))?;
        let wpath = dir.join(weights);
        let model = PolicyModel::new(&config, device)?
            .try_load_file(&wpath)
            .map_err(|e| PolicyError::Weights { path: wpath.clone(), message: format!("{e:?}") })?;
        let data = crate::train::read_training_data(dir, &manifest)?;
        Ok(Self { data, ..Self::new(model, stats, device) })
    }

    /// Writes an inference checkpoint (config, statistics, weights and the checksum manifest; no optimiser
    /// state, so it cannot be resumed) that [`Policy::load`] reads, with the same rules as
    /// [`Trainer::save_checkpoint`]: atomic, and refusing an output that is not a trihands checkpoint.
    pub fn save(&self, dir: &Path) -> Result<()> {
        let mut files = vec![CONFIG_FILE, STATS_FILE, WEIGHTS_FILE];
        if self.data.is_some() {
            files.push(DATA_FILE);
        }
        crate::train::write_checkpoint(dir, 0, &files, &|| {}, |tmp| {
            if let Some(data) = &self.data {
                crate::train::write_json(&tmp.join(DATA_FILE), data)?;
            }
            crate::train::write_json(&tmp.join(CONFIG_FILE), self.config())?;
            crate::train::write_json(&tmp.join(STATS_FILE), &self.stats)?;
            let wpath = tmp.join(WEIGHTS_FILE);
            self.model
                .clone()
                .save_file(&wpath)
                .map_err(|e| PolicyError::Weights { path: wpath.clone(), message: format!("{e:?}") })
        })
    }

    /// The configuration.
    pub fn config(&self) -> &PolicyConfig {
        &self.model.config
    }

    /// Samples an action chunk by Euler integration from the given standard-normal `noise`
    /// (`[B, H, D]` row-major), so results are reproducible. The vision prefix is computed once.
    pub fn act_with_noise(&self, obs: &Observation, noise: &[f32]) -> Result<ActionChunk> {
        let c = self.config();
        let e: Embodiment = obs.embodiment;
        let b = obs.batch();
        let (h, d) = (c.horizon, c.dims(e).action_dim);
        if noise.len() != b * h * d {
            return Err(PolicyError::Shape(format!("noise has {} values, expected {b}×{h}×{d}", noise.len())));
        }
        let t_obs = obs.to_tensors(c, &self.stats, &self.device)?;
        let prefix = self.model.encode_vision(&t_obs)?;
        let x0 = Tensor::<1>::from_floats(noise, &self.device).reshape([b, h, d]);
        let x = flow::euler_sample(x0, c.flow.num_steps, |x, t| {
            let ts = vec![t; b];
            self.model.velocity(&prefix, t_obs.proprio.clone(), x, &ts, e).map(|(v, _)| v)
        })?;
        let norm: Vec<f32> =
            x.try_into_vec_as::<f32>().map_err(|err| PolicyError::Numerical(format!("reading actions: {err:?}")))?;
        let actions = self.stats.get(e).action.denormalize(&norm)?;
        Ok(ActionChunk { actions, batch: b, horizon: h, dim: d, execute: c.execute })
    }

    /// [`Policy::act_with_noise`] with noise drawn from `seed`.
    pub fn act_seeded(&self, obs: &Observation, seed: u64) -> Result<ActionChunk> {
        let c = self.config();
        let n = obs.batch() * c.horizon * c.dims(obs.embodiment).action_dim;
        let mut rng = crate::train::step_rng(seed, 0);
        self.act_with_noise(obs, &flow::gaussian(&mut rng, n))
    }

    /// `act` for a robot: a chunk of `horizon` actions with zero-seeded noise.
    pub fn act(&self, obs: &Observation) -> Result<ActionChunk> {
        self.act_seeded(obs, 0)
    }
}
