//! Cotraining (the paper's Algorithm 2) with Adam, two learning rates, global-norm clipping,
//! warmup + cosine schedule, validation and atomic, bit-exact resumable checkpoints.
//!
//! Each step draws a robot minibatch and (when cotraining) an independent human minibatch of
//! the same size from a [`DataSource`], runs each through the model with its own heads, and
//! sums the flow-matching losses (`L = L_robot + human_weight·L_human`, `human_weight = 1`);
//! EgoBridge adds `ot_weight·S_ε`. Robot-only training is `cotrain = false`.
//!
//! All randomness of step `s` (batch sampling, noise, flow times) comes from
//! `ChaCha8Rng::seed_from_u64(seed)` on stream `s`, so a resumed run draws exactly what the
//! uninterrupted run would have drawn.
//!
//! # Checkpoints
//!
//! A checkpoint is a folder with [`CONFIG_FILE`], [`STATS_FILE`], [`STATE_FILE`], [`WEIGHTS_FILE`],
//! [`OPTIM_FILE`] and the manifest [`MANIFEST_FILE`] (format name, version, step and the SHA-256 of every
//! other file), written last. [`Trainer::save_checkpoint`] builds it in a hidden sibling folder
//! (`.<name>.tmp-…`) and renames it into place; it replaces only a folder that is a trihands checkpoint
//! ([`inspect_checkpoint_target`]) and refuses anything else. [`Trainer::resume`] and
//! [`Policy::load`](crate::Policy::load) verify the checksums of the files they read first
//! ([`verify_checkpoint`]) and name the file that does not match.

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use burn::module::{Module, ModuleVisitor, Param};
use burn::optim::{AdamConfig, GradientsAccumulator, GradientsParams, ModuleOptimizer};
use burn::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use trihands_geometry::output::OutputLock;

use crate::batch::{PolicyStats, TrainBatch};
use crate::config::{Embodiment, PolicyConfig, Variant};
use crate::egobridge;
use crate::error::{PolicyError, Result};
use crate::flow;
use crate::model::{FlowQuery, PolicyModel};
use crate::siglip::SiglipVision;
use crate::training_data::{DATA_FILE, TrainingData};

/// Optimisation settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct TrainConfig {
    /// Total optimisation steps (the cosine reaches its floor here).
    pub steps: usize,
    /// Minibatch size per embodiment.
    pub batch_size: usize,
    /// Peak learning rate of the vision tower.
    pub lr_vision: f64,
    /// Peak learning rate of everything else.
    pub lr_rest: f64,
    /// Linear warmup steps.
    pub warmup_steps: usize,
    /// Final LR as a fraction of the peak.
    pub min_lr_ratio: f64,
    /// Global gradient-norm clip (≤ 0 disables).
    pub clip_norm: f64,
    /// Adam β₁.
    pub beta1: f32,
    /// Adam β₂.
    pub beta2: f32,
    /// Adam ε.
    pub epsilon: f32,
    /// Master seed (weights and every step's randomness).
    pub seed: u64,
    /// Cotrain on human data (false: robot-only arm).
    pub cotrain: bool,
    /// Weight of the human loss.
    pub human_weight: f64,
    /// Decay of the exponential moving average of the weights that validation, checkpoint selection and
    /// inference use ([`crate::ema`]); 0 (the default) keeps no average and evaluates the trained weights.
    #[serde(default)]
    pub ema_decay: f64,
    /// An HF SigLIP `model.safetensors` whose weights [`Trainer::new`] loads into the vision tower before
    /// the first step ([`crate::import::init_vision_tower`]: every tower tensor must be in the file with
    /// the tower's shape). Only a fresh trainer imports it: [`Trainer::resume`] continues from the
    /// checkpoint's weights and never reads the file again. `None` (the default): random initialisation.
    #[serde(default)]
    pub init_vision: Option<PathBuf>,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            steps: 1000,
            batch_size: 16,
            lr_vision: 3e-5,
            lr_rest: 3e-4,
            warmup_steps: 100,
            min_lr_ratio: 0.1,
            clip_norm: 1.0,
            beta1: 0.9,
            beta2: 0.95,
            epsilon: 1e-8,
            seed: 0,
            cotrain: true,
            human_weight: 1.0,
            ema_decay: 0.0,
            init_vision: None,
        }
    }
}

impl TrainConfig {
    /// Checks the settings that would otherwise panic or train on nonsense: a batch of at least one sample,
    /// finite non-negative learning rates, a finite clip norm and human weight.
    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(PolicyError::Config(m));
        if self.batch_size == 0 {
            return bad("batch_size must be at least 1".into());
        }
        for (name, v) in [("lr_vision", self.lr_vision), ("lr_rest", self.lr_rest), ("human_weight", self.human_weight)]
        {
            if !v.is_finite() || v < 0.0 {
                return bad(format!("{name} must be finite and ≥ 0, got {v}"));
            }
        }
        if !(0.0..1.0).contains(&self.ema_decay) {
            return bad(format!("ema_decay must be in [0, 1), got {}", self.ema_decay));
        }
        if !self.clip_norm.is_finite() || !self.min_lr_ratio.is_finite() {
            return bad(format!("clip_norm {} and min_lr_ratio {} must be finite", self.clip_norm, self.min_lr_ratio));
        }
        Ok(())
    }

    /// Warmup + cosine factor in `[min_lr_ratio, 1]` for step `s` (0-based).
    pub fn lr_factor(&self, s: usize) -> f64 {
        if s < self.warmup_steps {
            return (s + 1) as f64 / self.warmup_steps as f64;
        }
        let span = self.steps.saturating_sub(self.warmup_steps).max(1);
        let p = ((s - self.warmup_steps) as f64 / span as f64).min(1.0);
        self.min_lr_ratio + (1.0 - self.min_lr_ratio) * 0.5 * (1.0 + (std::f64::consts::PI * p).cos())
    }
}

/// Where a trainer gets its minibatches: the synthetic task, the in-memory training sets
/// ([`crate::data::TrainSetSource`]) or the streaming loader ([`crate::stream::StreamingSource`]).
pub trait DataSource {
    /// Draws a minibatch of `batch` samples of `embodiment` using `rng` only.
    fn sample(&mut self, embodiment: Embodiment, batch: usize, rng: &mut ChaCha8Rng) -> Result<TrainBatch>;

    /// Called by [`Trainer::step`] before it draws step `plan.step`'s minibatches, so that a prefetching
    /// source can prepare the coming steps (their draws are a function of the plan alone, see
    /// [`step_rng`]). What [`DataSource::sample`] returns must not depend on it. Default: nothing.
    fn begin_step(&mut self, plan: &StepPlan) -> Result<()> {
        let _ = plan;
        Ok(())
    }
}

/// What a training step is about to draw ([`DataSource::begin_step`]): the robot minibatch, then the
/// human one when `cotrain`, both of `batch_size` samples, from `step_rng(seed, step)`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct StepPlan {
    /// Master seed.
    pub seed: u64,
    /// The step (0-based).
    pub step: usize,
    /// Samples per embodiment.
    pub batch_size: usize,
    /// Whether a human minibatch follows the robot one.
    pub cotrain: bool,
    /// Total steps of the run (nothing past it needs preparing).
    pub steps: usize,
}

/// One logged step.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StepLog {
    /// Step index (0-based).
    pub step: usize,
    /// Robot flow loss.
    pub robot: f64,
    /// Human flow loss (cotraining only).
    pub human: Option<f64>,
    /// EgoBridge OT loss.
    pub ot: Option<f64>,
    /// Total loss.
    pub total: f64,
    /// Global gradient norm before clipping.
    pub grad_norm: f64,
    /// LR of the non-vision parameters.
    pub lr: f64,
}

/// The training state.
pub struct Trainer {
    /// The model (on an autodiff device).
    pub model: PolicyModel,
    optim: ModuleOptimizer,
    /// Steps done.
    pub step: usize,
    /// Policy configuration.
    pub config: PolicyConfig,
    /// Optimisation settings.
    pub train: TrainConfig,
    /// Normalisation statistics.
    pub stats: PolicyStats,
    /// Per-step log.
    pub history: Vec<StepLog>,
    /// The moving average of the weights (off autodiff), when `train.ema_decay > 0`.
    ema: Option<PolicyModel>,
    /// The training sets the run draws from (saved with the checkpoint when known).
    pub data: Option<TrainingData>,
    device: Device,
    /// The devices of data-parallel training ([`Trainer::set_data_parallel`], autodiff); empty: one device.
    parallel: Vec<Device>,
}

/// RNG of step `s`.
pub fn step_rng(seed: u64, s: usize) -> ChaCha8Rng {
    let mut r = ChaCha8Rng::seed_from_u64(seed);
    r.set_stream(s as u64);
    r
}

struct SqNorm<'a> {
    grads: &'a GradientsParams,
    total: Option<Tensor<1>>,
}

impl ModuleVisitor for SqNorm<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(g) = self.grads.get::<D>(param.id) {
            let s = g.square().sum();
            self.total = Some(match self.total.take() {
                Some(t) => t + s,
                None => s,
            });
        }
    }
}

struct Scale<'a> {
    grads: &'a mut GradientsParams,
    factor: f64,
}

impl ModuleVisitor for Scale<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(g) = self.grads.remove::<D>(param.id) {
            self.grads.register(param.id, g.mul_scalar(self.factor));
        }
    }
}

fn optimizer(t: &TrainConfig) -> ModuleOptimizer {
    AdamConfig::new().with_beta_1(t.beta1).with_beta_2(t.beta2).with_epsilon(t.epsilon).init()
}

fn scalar(x: &Tensor<1>) -> Result<f64> {
    let v: f32 = x.clone().into_scalar::<f32>();
    if v.is_finite() { Ok(f64::from(v)) } else { Err(PolicyError::Numerical(format!("non-finite loss {v}"))) }
}

/// One batch's flow-matching inputs: noisy actions, target, padding and times.
struct FlowInputs {
    obs: crate::model::ObsTensors,
    x_t: Tensor<3>,
    target: Tensor<3>,
    pad: Tensor<2>,
    t: Vec<f32>,
}

/// Draws `batch`'s flow times, then its noise, from `rng` (the order of every training path).
fn draw_flow(c: &PolicyConfig, batch: &TrainBatch, rng: &mut ChaCha8Rng) -> Result<(Vec<f32>, Vec<f32>)> {
    let b = batch.obs.batch();
    let t = flow::sample_times(rng, b, &c.flow)?;
    let noise = flow::gaussian(rng, b * c.horizon * c.dims(batch.obs.embodiment).action_dim);
    Ok((t, noise))
}

/// `batch`'s flow inputs from its drawn times `t` and noise.
fn flow_inputs(
    model: &PolicyModel,
    batch: &TrainBatch,
    stats: &PolicyStats,
    (t, noise): (Vec<f32>, &[f32]),
    device: &Device,
) -> Result<FlowInputs> {
    let c = &model.config;
    let obs = batch.obs.to_tensors(c, stats, device)?;
    let (actions, pad) = batch.action_tensors(c, stats, device)?;
    let [b, h, d] = actions.dims();
    if t.len() != b || noise.len() != b * h * d {
        return Err(PolicyError::Shape(format!(
            "{} flow times and {} noise values for [{b}, {h}, {d}]",
            t.len(),
            noise.len()
        )));
    }
    let noise = Tensor::<1>::from_floats(noise, device).reshape([b, h, d]);
    let x_t = flow::interpolate(noise.clone(), actions.clone(), &t);
    let target = flow::velocity_target(noise, actions);
    Ok(FlowInputs { obs, x_t, target, pad, t })
}

/// Flow loss of one batch with the given RNG; returns `(loss, latents [B, H·W_a])`.
pub fn flow_loss(
    model: &PolicyModel,
    batch: &TrainBatch,
    stats: &PolicyStats,
    rng: &mut ChaCha8Rng,
    device: &Device,
) -> Result<(Tensor<1>, Tensor<2>)> {
    let mut out = flow_losses(model, &[batch], stats, rng, device)?;
    out.pop().ok_or_else(|| PolicyError::Shape("no batch".into()))
}

/// [`flow_loss`] of several batches (drawing their times and noise from `rng` in order, exactly
/// as consecutive [`flow_loss`] calls would), run through the shared layers (vision tower,
/// time MLP, backbone) in one pass: the same losses with half the graph nodes per step.
pub fn flow_losses(
    model: &PolicyModel,
    batches: &[&TrainBatch],
    stats: &PolicyStats,
    rng: &mut ChaCha8Rng,
    device: &Device,
) -> Result<Vec<(Tensor<1>, Tensor<2>)>> {
    let inputs = batches
        .iter()
        .map(|b| {
            let (t, noise) = draw_flow(&model.config, b, rng)?;
            flow_inputs(model, b, stats, (t, &noise), device)
        })
        .collect::<Result<Vec<_>>>()?;
    losses_of(model, inputs)
}

/// The flow losses and latents of prepared inputs, through the shared layers in one pass.
fn losses_of(model: &PolicyModel, inputs: Vec<FlowInputs>) -> Result<Vec<(Tensor<1>, Tensor<2>)>> {
    let prefixes = model.encode_vision_many(&inputs.iter().map(|i| &i.obs).collect::<Vec<_>>())?;
    let queries = inputs
        .iter()
        .zip(&prefixes)
        .map(|(i, prefix)| FlowQuery {
            prefix,
            proprio: i.obs.proprio.clone(),
            x_t: i.x_t.clone(),
            t: &i.t,
            embodiment: i.obs.embodiment,
        })
        .collect();
    let outs = model.velocity_many(queries)?;
    Ok(inputs
        .into_iter()
        .zip(outs)
        .map(|(i, (v, latent))| {
            let [b, h, w] = latent.dims();
            (flow::masked_mse(v, i.target, i.pad), latent.reshape([b, h * w]))
        })
        .collect())
}

/// Only burn's flex backend has a backward pass for bicubic interpolation in 0.22.1 (burn-ndarray panics,
/// burn-cubecl — wgpu, cuda — fails the kernel with "Bicubic interpolation backward is not supported by JIT
/// backend"), and the wrist camera's position embeddings need it when the wrist grid differs from the
/// training grid: such a configuration is refused on other backends with [`PolicyError::Config`] before
/// anything is allocated (inference works on every backend).
fn refuse_untrainable(config: &PolicyConfig, device: &Device) -> Result<()> {
    let v = &config.vision;
    let interpolates = config.wrist_image_size / v.patch_size.max(1) != v.grid();
    let flex = matches!(device.clone().inner().as_dispatch(), burn::backend::DispatchDevice::Flex(_));
    if interpolates && !flex {
        return Err(PolicyError::Config(format!(
            "only the flex backend can train this configuration: the wrist camera's position embeddings are \
             bicubically interpolated ({} px wrist images, {} px training images), and burn 0.22 has no backward \
             pass for bicubic interpolation on ndarray, wgpu or cuda; train on flex, or with wrist_image_size = \
             {} (inference works on every backend)",
            config.wrist_image_size, v.image_size, v.image_size
        )));
    }
    Ok(())
}

impl Trainer {
    /// A fresh trainer: seeds the device, allocates the model on `device.autodiff()`.
    /// With `train.init_vision`, the vision tower starts from that SigLIP file (before the moving average
    /// is taken), so step 0 trains the imported weights.
    pub fn new(config: PolicyConfig, train: TrainConfig, stats: PolicyStats, device: &Device) -> Result<Self> {
        Self::build(config, train, stats, device, true)
    }

    /// [`Trainer::new`]; `import` false skips `train.init_vision` (a resumed run loads its own weights).
    fn build(
        config: PolicyConfig,
        train: TrainConfig,
        stats: PolicyStats,
        device: &Device,
        import: bool,
    ) -> Result<Self> {
        train.validate()?;
        refuse_untrainable(&config, device)?;
        let device = device.clone().autodiff();
        let mut model = PolicyModel::new_seeded(&config, train.seed, &device)?;
        if let (true, Some(path)) = (import, train.init_vision.as_deref()) {
            crate::import::init_vision_tower(&mut model.vision_tower, &config.vision, path)?;
        }
        let ema = (train.ema_decay > 0.0).then(|| model.valid());
        Ok(Self {
            model,
            optim: optimizer(&train),
            step: 0,
            config,
            train,
            stats,
            history: Vec::new(),
            ema,
            data: None,
            device,
            parallel: Vec::new(),
        })
    }

    /// The weights that are evaluated (validation, checkpoint selection, inference), off autodiff: the
    /// moving average when `train.ema_decay > 0`, otherwise the trained weights.
    pub fn eval_model(&self) -> PolicyModel {
        self.ema.clone().unwrap_or_else(|| self.model.valid())
    }

    /// The training device (autodiff).
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// Trains data-parallel on `devices` from the next step on: each step's robot and human minibatches are
    /// split into `devices.len()` equal, consecutive shares, share `i` runs forward and backward on
    /// `devices[i]` (each on its own thread, the model forked there), and the gradients are averaged on the
    /// trainer's own device, where clipping and Adam then run once. The reduction is burn's own multi-device
    /// one (burn-train's `MultiDeviceOptim::OptimMainDevice`): [`GradientsParams::to_device`], summed by
    /// [`burn::optim::GradientsAccumulator`], then divided by the number of devices. burn 0.22.1's collective
    /// all-reduce (`burn::tensor::distributed`, its DDP strategy) runs only on CUDA and the remote backend,
    /// see the README.
    ///
    /// The step computes the same function as on one device with the whole minibatch: the times and noise
    /// are drawn for the whole minibatch in the single-device order and split with it, and each share's loss
    /// is weighted by its share of the minibatch's valid (unpadded) steps, so that the mean of the shares'
    /// losses and gradients is the whole minibatch's. Errors ([`PolicyError::Config`]): no device, a batch
    /// size that the devices do not divide, or the EgoBridge variant (its OT loss couples the samples of a
    /// minibatch). An empty `devices` is refused; a resumed trainer trains on one device until this is called.
    pub fn set_data_parallel(&mut self, devices: &[Device]) -> Result<()> {
        let n = devices.len();
        if n == 0 {
            return Err(PolicyError::Config("data-parallel training needs at least one device".into()));
        }
        if !self.train.batch_size.is_multiple_of(n) {
            return Err(PolicyError::Config(format!(
                "batch_size {} is not a multiple of the {n} data-parallel devices (equal shares)",
                self.train.batch_size
            )));
        }
        if matches!(self.config.variant, Variant::EgoBridge(_)) {
            return Err(PolicyError::Config(
                "EgoBridge's OT loss couples the samples of a minibatch: it cannot be split across devices".into(),
            ));
        }
        self.parallel = devices.iter().map(|d| d.clone().autodiff()).collect();
        Ok(())
    }

    /// The data-parallel devices ([`Trainer::set_data_parallel`]; empty: one device).
    pub fn data_parallel_devices(&self) -> &[Device] {
        &self.parallel
    }

    /// One data-parallel forward and backward ([`Trainer::set_data_parallel`]): each batch's weighted mean
    /// loss over the shares (the whole batch's loss), and the averaged gradients of the vision tower and of
    /// the rest, on the trainer's device.
    fn parallel_gradients(
        &self,
        batches: &[&TrainBatch],
        rng: &mut ChaCha8Rng,
    ) -> Result<(Vec<f64>, GradientsParams, GradientsParams)> {
        let n = self.parallel.len();
        // The whole minibatch's draws, in the single-device order, then split with it.
        let draws = batches.iter().map(|b| draw_flow(&self.config, b, rng)).collect::<Result<Vec<_>>>()?;
        let valid: Vec<f64> = batches.iter().map(|b| b.pad.iter().map(|&p| f64::from(p)).sum::<f64>()).collect();
        let mut shares = Vec::with_capacity(batches.len());
        for b in batches {
            let size = b.obs.batch();
            if !size.is_multiple_of(n) {
                return Err(PolicyError::Shape(format!(
                    "a minibatch of {size} samples does not split over {n} devices"
                )));
            }
            shares.push(size / n);
        }
        let weights: Vec<f64> =
            std::iter::once(1.0).chain(std::iter::repeat(self.train.human_weight)).take(batches.len()).collect();
        let run = |i: usize, device: &Device| -> Result<(Vec<f64>, GradientsParams, GradientsParams)> {
            let model = self.model.clone().fork(device);
            let mut inputs = Vec::with_capacity(batches.len());
            let mut factors = Vec::with_capacity(batches.len());
            for (k, b) in batches.iter().enumerate() {
                let s = shares[k];
                let share = b.samples(i * s, s);
                let (t, noise) = &draws[k];
                let per = noise.len() / b.obs.batch().max(1);
                let noise = &noise[i * s * per..(i + 1) * s * per];
                inputs.push(flow_inputs(&model, &share, &self.stats, (t[i * s..(i + 1) * s].to_vec(), noise), device)?);
                // masked_mse divides by the share's valid steps (at least 1): rescale to the whole batch's.
                let share_valid = share.pad.iter().map(|&p| f64::from(p)).sum::<f64>().max(1.0);
                factors.push(n as f64 * share_valid / valid[k].max(1.0));
            }
            let mut losses = Vec::with_capacity(batches.len());
            let mut total: Option<Tensor<1>> = None;
            for (k, (loss, _)) in losses_of(&model, inputs)?.into_iter().enumerate() {
                let loss = loss.mul_scalar(factors[k]);
                losses.push(scalar(&loss)?);
                let term = loss.mul_scalar(weights[k]);
                total = Some(match total.take() {
                    Some(t) => t + term,
                    None => term,
                });
            }
            let total = total.ok_or_else(|| PolicyError::Shape("no batch".into()))?;
            let mut grads = total.backward();
            let g_vis = GradientsParams::from_module(&mut grads, &model.vision_tower)
                .to_device(&self.device, &model.vision_tower);
            let g_rest = GradientsParams::from_grads(grads, &model).to_device(&self.device, &model);
            Ok((losses, g_vis, g_rest))
        };
        let outs: Vec<Result<_>> = std::thread::scope(|scope| {
            let handles: Vec<_> =
                self.parallel.iter().enumerate().map(|(i, d)| scope.spawn(move || run(i, d))).collect();
            handles
                .into_iter()
                .enumerate()
                .map(|(device, h)| {
                    h.join().unwrap_or_else(|e| {
                        let message = e
                            .downcast_ref::<String>()
                            .cloned()
                            .or_else(|| e.downcast_ref::<&str>().map(|s| s.to_string()))
                            .unwrap_or_default();
                        Err(PolicyError::Worker { device, message })
                    })
                })
                .collect()
        });
        let mut acc_vis = GradientsAccumulator::<SiglipVision>::new();
        let mut acc_rest = GradientsAccumulator::<PolicyModel>::new();
        let mut losses = vec![0.0; batches.len()];
        for out in outs {
            let (l, g_vis, g_rest) = out?;
            losses.iter_mut().zip(&l).for_each(|(m, v)| *m += v / n as f64);
            acc_vis.accumulate(&self.model.vision_tower, g_vis);
            acc_rest.accumulate(&self.model, g_rest);
        }
        let (mut g_vis, mut g_rest) = (acc_vis.grads(), acc_rest.grads());
        let mean = 1.0 / n as f64;
        self.model.vision_tower.visit(&mut Scale { grads: &mut g_vis, factor: mean });
        self.model.visit(&mut Scale { grads: &mut g_rest, factor: mean });
        Ok((losses, g_vis, g_rest))
    }

    /// One optimisation step.
    pub fn step(&mut self, source: &mut dyn DataSource) -> Result<StepLog> {
        let s = self.step;
        let mut rng = step_rng(self.train.seed, s);
        let bs = self.train.batch_size;
        source.begin_step(&StepPlan {
            seed: self.train.seed,
            step: s,
            batch_size: bs,
            cotrain: self.train.cotrain,
            steps: self.train.steps,
        })?;
        let robot = source.sample(Embodiment::Robot, bs, &mut rng)?;
        let human = if self.train.cotrain { Some(source.sample(Embodiment::Human, bs, &mut rng)?) } else { None };
        let batches: Vec<&TrainBatch> = std::iter::once(&robot).chain(&human).collect();
        let (robot_v, log_h, log_ot, total_v, mut g_vis, mut g_rest) = if self.parallel.is_empty() {
            let mut losses = flow_losses(&self.model, &batches, &self.stats, &mut rng, &self.device)?.into_iter();
            let (loss_r, lat_r) = losses.next().ok_or_else(|| PolicyError::Shape("no robot loss".into()))?;
            let mut total = loss_r.clone();
            let mut log_h = None;
            let mut log_ot = None;
            if let (Some(hb), Some((loss_h, lat_h))) = (&human, losses.next()) {
                log_h = Some(scalar(&loss_h)?);
                total = total + loss_h.mul_scalar(self.train.human_weight);
                if let Variant::EgoBridge(eb) = &self.config.variant {
                    let (w, _, _) = egobridge::dtw_weights(
                        &hb.actions,
                        self.config.human.action_dim,
                        &robot.actions,
                        self.config.robot.action_dim,
                        self.config.horizon,
                        eb,
                    )?;
                    let ot = egobridge::ot_loss(lat_h, lat_r, &w, eb)?;
                    log_ot = Some(scalar(&ot)?);
                    total = total + ot.mul_scalar(eb.ot_weight);
                }
            }
            let total_v = scalar(&total)?;
            let robot_v = scalar(&loss_r)?;
            let mut grads = total.backward();
            let g_vis = GradientsParams::from_module(&mut grads, &self.model.vision_tower);
            let g_rest = GradientsParams::from_grads(grads, &self.model);
            (robot_v, log_h, log_ot, total_v, g_vis, g_rest)
        } else {
            let (losses, g_vis, g_rest) = self.parallel_gradients(&batches, &mut rng)?;
            let robot_v = losses[0];
            let log_h = losses.get(1).copied();
            let total_v = robot_v + log_h.map_or(0.0, |h| self.train.human_weight * h);
            (robot_v, log_h, None, total_v, g_vis, g_rest)
        };
        let mut sq = SqNorm { grads: &g_vis, total: None };
        self.model.vision_tower.visit(&mut sq);
        let n_vis = sq.total;
        let mut sq = SqNorm { grads: &g_rest, total: None };
        self.model.visit(&mut sq);
        let norm2 = match (n_vis, sq.total) {
            (Some(a), Some(b)) => scalar(&(a + b))?,
            (Some(a), None) | (None, Some(a)) => scalar(&a)?,
            (None, None) => 0.0,
        };
        let norm = norm2.sqrt();
        if self.train.clip_norm > 0.0 && norm > self.train.clip_norm {
            let factor = self.train.clip_norm / (norm + 1e-6);
            self.model.vision_tower.visit(&mut Scale { grads: &mut g_vis, factor });
            self.model.visit(&mut Scale { grads: &mut g_rest, factor });
        }
        let f = self.train.lr_factor(s);
        let model = self.model.clone();
        let model = self.optim.step(self.train.lr_vision * f, model, g_vis);
        self.model = self.optim.step(self.train.lr_rest * f, model, g_rest);
        if let Some(ema) = self.ema.take() {
            self.ema =
                Some(crate::ema::update(ema, &self.model.valid(), crate::ema::warmed_decay(self.train.ema_decay, s)));
        }
        let log = StepLog {
            step: s,
            robot: robot_v,
            human: log_h,
            ot: log_ot,
            total: total_v,
            grad_norm: norm,
            lr: self.train.lr_rest * f,
        };
        self.history.push(log.clone());
        self.step += 1;
        Ok(log)
    }

    /// Mean flow loss of [`Trainer::eval_model`] over fixed validation batches (noise and times from `seed`,
    /// no gradients).
    pub fn validate(&self, batches: &[TrainBatch], seed: u64) -> Result<f64> {
        validation_loss(&self.eval_model(), batches, &self.stats, seed, &self.device.clone().inner())
    }

    /// Writes config, weights, optimizer state, statistics, history and the checksum manifest to `dir`
    /// atomically (a hidden sibling folder renamed into place). `dir` may be absent, an empty folder or a
    /// trihands checkpoint (which is replaced); anything else is refused with
    /// [`PolicyError::OutputRefused`] and left untouched. The hidden temporary and old folders are removed
    /// on every exit path; if the final rename fails, the previous checkpoint is put back.
    pub fn save_checkpoint(&self, dir: &Path) -> Result<()> {
        self.save_checkpoint_with(dir, &|| {})
    }

    /// [`Trainer::save_checkpoint`] with a hook run after the new checkpoint is complete and before it is
    /// swapped in (tests use it to make the swap fail).
    fn save_checkpoint_with(&self, dir: &Path, before_swap: &dyn Fn()) -> Result<()> {
        let mut files = CHECKPOINT_FILES.to_vec();
        if self.ema.is_some() {
            files.push(EMA_FILE);
        }
        if self.data.is_some() {
            files.push(DATA_FILE);
        }
        write_checkpoint(dir, self.step, &files, before_swap, |tmp| {
            if let Some(data) = &self.data {
                write_json(&tmp.join(DATA_FILE), data)?;
            }
            write_json(&tmp.join(CONFIG_FILE), &self.config)?;
            write_json(&tmp.join(STATS_FILE), &self.stats)?;
            let state = TrainState { train: self.train.clone(), step: self.step, history: self.history.clone() };
            write_json(&tmp.join(STATE_FILE), &state)?;
            let wpath = tmp.join(WEIGHTS_FILE);
            self.model
                .clone()
                .save_file(&wpath)
                .map_err(|e| PolicyError::Weights { path: wpath.clone(), message: format!("{e:?}") })?;
            if let Some(ema) = &self.ema {
                let epath = tmp.join(EMA_FILE);
                ema.clone()
                    .save_file(&epath)
                    .map_err(|e| PolicyError::Weights { path: epath.clone(), message: format!("{e:?}") })?;
            }
            let opath = tmp.join(OPTIM_FILE);
            self.optim.save(&opath).map_err(|e| PolicyError::Weights { path: opath.clone(), message: format!("{e:?}") })
        })
    }

    /// Restores a trainer from [`Trainer::save_checkpoint`]'s folder, after verifying the checksums of
    /// every file of its manifest.
    pub fn resume(dir: &Path, device: &Device) -> Result<Self> {
        let manifest = verify_checkpoint(dir, &CHECKPOINT_FILES)?;
        let config: PolicyConfig = read_json(&dir.join(CONFIG_FILE))?;
        let stats: PolicyStats = read_json(&dir.join(STATS_FILE))?;
        let state: TrainState = read_json(&dir.join(STATE_FILE))?;
        // The checkpoint's weights replace everything: `init_vision` is not imported again.
        let mut t = Self::build(config, state.train, stats, device, false)?;
        let wpath = dir.join(WEIGHTS_FILE);
        t.model = t
            .model
            .try_load_file(&wpath)
            .map_err(|e| PolicyError::Weights { path: wpath.clone(), message: format!("{e:?}") })?;
        let opath = dir.join(OPTIM_FILE);
        t.optim = optimizer(&t.train)
            .load(&opath)
            .map_err(|e| PolicyError::Weights { path: opath.clone(), message: format!("{e:?}") })?;
        if let Some(ema) = t.ema.take() {
            if !manifest.files.contains_key(EMA_FILE) {
                return Err(PolicyError::NotACheckpoint {
                    path: dir.to_path_buf(),
                    reason: format!(
                        "its training settings keep a weight average (ema_decay > 0) but it has no {EMA_FILE}"
                    ),
                });
            }
            verify_checkpoint(dir, &[EMA_FILE])?;
            let epath = dir.join(EMA_FILE);
            t.ema = Some(
                ema.try_load_file(&epath)
                    .map_err(|e| PolicyError::Weights { path: epath.clone(), message: format!("{e:?}") })?,
            );
        }
        t.data = read_training_data(dir, &manifest)?;
        t.step = state.step;
        t.history = state.history;
        Ok(t)
    }

    /// Writes the loss curve as CSV (`step,robot,human,ot,total,grad_norm,lr`), atomically.
    pub fn write_loss_csv(&self, path: &Path) -> Result<()> {
        write_loss_csv(&self.history, path)
    }
}

/// Writes a step log as CSV (`step,robot,human,ot,total,grad_norm,lr`), atomically.
pub fn write_loss_csv(history: &[StepLog], path: &Path) -> Result<()> {
    let mut s = String::from("step,robot,human,ot,total,grad_norm,lr\n");
    let opt = |v: Option<f64>| v.map(|x| format!("{x}")).unwrap_or_default();
    for l in history {
        s.push_str(&format!(
            "{},{},{},{},{},{},{}\n",
            l.step,
            l.robot,
            opt(l.human),
            opt(l.ot),
            l.total,
            l.grad_norm,
            l.lr
        ));
    }
    write_atomic(path, s.as_bytes())
}

/// Mean flow loss of `model` over `batches` with noise/times drawn from `seed`.
pub fn validation_loss(
    model: &PolicyModel,
    batches: &[TrainBatch],
    stats: &PolicyStats,
    seed: u64,
    device: &Device,
) -> Result<f64> {
    if batches.is_empty() {
        return Err(PolicyError::Shape("no validation batches".into()));
    }
    let mut sum = 0.0;
    for (i, b) in batches.iter().enumerate() {
        let mut rng = step_rng(seed, i);
        let (l, _) = flow_loss(model, b, stats, &mut rng, device)?;
        sum += scalar(&l)?;
    }
    Ok(sum / batches.len() as f64)
}

#[derive(Serialize, Deserialize)]
struct TrainState {
    train: TrainConfig,
    step: usize,
    history: Vec<StepLog>,
}

/// Policy configuration file of a checkpoint.
pub const CONFIG_FILE: &str = "config.json";
/// Normalisation statistics file of a checkpoint.
pub const STATS_FILE: &str = "stats.json";
/// Trainer state (train config, step, history) of a checkpoint.
pub const STATE_FILE: &str = "train_state.json";
/// Model weights (burnpack) of a checkpoint.
pub const WEIGHTS_FILE: &str = "model.bpk";
/// Optimizer state (burnpack) of a checkpoint.
pub const OPTIM_FILE: &str = "optim.bpk";
/// Moving average of the weights (burnpack) of a trainer checkpoint with `ema_decay > 0`; when a checkpoint
/// has it, [`Policy::load`](crate::Policy::load) runs these weights.
pub const EMA_FILE: &str = "ema.bpk";

/// Writes a checkpoint folder at `dir`: `fill` writes `files` into a hidden sibling folder, their SHA-256
/// go into the manifest, `before_swap` runs, and the folder is renamed into place. `dir` may be absent, an
/// empty folder or a trihands checkpoint (replaced); anything else is refused with
/// [`PolicyError::OutputRefused`] and left untouched. The hidden folders are removed on every exit path;
/// if the final rename fails, the previous checkpoint is put back.
pub(crate) fn write_checkpoint(
    dir: &Path,
    step: usize,
    files: &[&str],
    before_swap: &dyn Fn(),
    fill: impl FnOnce(&Path) -> Result<()>,
) -> Result<()> {
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    // One writer at a time: a second save to the same folder (another process or thread) is refused.
    let _lock = OutputLock::acquire(dir, "write").map_err(|e| PolicyError::io(dir, e))?;
    let target = inspect_checkpoint_target(dir)?;
    let parent = dir.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    fs::create_dir_all(parent).map_err(|e| PolicyError::io(parent, e))?;
    let name = dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "checkpoint".into());
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    let tmp = parent.join(format!(".{name}.tmp-{}-{step}-{n}", std::process::id()));
    fs::create_dir(&tmp).map_err(|e| PolicyError::io(&tmp, e))?;
    let tmp_guard = RemoveOnDrop(Some(tmp.clone()));
    fill(&tmp)?;
    let mut sums = BTreeMap::new();
    for f in files {
        sums.insert(f.to_string(), sha256_file(&tmp.join(f))?);
    }
    let manifest =
        CheckpointManifest { format: CHECKPOINT_FORMAT.into(), version: CHECKPOINT_VERSION, step, files: sums };
    write_json(&tmp.join(MANIFEST_FILE), &manifest)?;
    before_swap();
    match target {
        // rename(2) replaces an empty directory.
        CheckpointTarget::Absent | CheckpointTarget::EmptyDir => {
            fs::rename(&tmp, dir).map_err(|e| PolicyError::io(dir, e))?;
        }
        CheckpointTarget::Checkpoint => {
            let old = parent.join(format!(".{name}.old-{}-{n}", std::process::id()));
            fs::rename(dir, &old).map_err(|e| PolicyError::io(dir, e))?;
            if let Err(e) = fs::rename(&tmp, dir) {
                return Err(match fs::rename(&old, dir) {
                    Ok(()) => PolicyError::io(dir, e),
                    Err(back) => PolicyError::Io {
                        path: dir.to_path_buf(),
                        source: std::io::Error::new(
                            e.kind(),
                            format!("{e}; the previous checkpoint is in {} ({back})", old.display()),
                        ),
                    },
                });
            }
            fs::remove_dir_all(&old).map_err(|e| PolicyError::io(&old, e))?;
        }
    }
    tmp_guard.disarm();
    Ok(())
}

/// Manifest of a checkpoint folder (format, version, SHA-256 of the other files), written last.
pub const MANIFEST_FILE: &str = "trihands_checkpoint.json";
/// The `format` field of [`MANIFEST_FILE`].
pub const CHECKPOINT_FORMAT: &str = "trihands-checkpoint";
/// The `version` field of [`MANIFEST_FILE`] this build writes and reads.
pub const CHECKPOINT_VERSION: u32 = 1;
/// The files of a checkpoint that its manifest checksums.
pub const CHECKPOINT_FILES: [&str; 5] = [CONFIG_FILE, STATS_FILE, STATE_FILE, WEIGHTS_FILE, OPTIM_FILE];
/// Files that trihands writes into a checkpoint folder after saving it (loss and validation curves). They
/// are not checksummed, and replacing the checkpoint removes them with it.
pub const AUXILIARY_FILES: [&str; 3] = ["loss.csv", "validation.csv", "loss.png"];

/// The contents of [`MANIFEST_FILE`].
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct CheckpointManifest {
    /// Always [`CHECKPOINT_FORMAT`].
    pub format: String,
    /// [`CHECKPOINT_VERSION`].
    pub version: u32,
    /// Training steps done when it was written.
    pub step: usize,
    /// File name → SHA-256 (lower-case hex) of each file of [`CHECKPOINT_FILES`].
    pub files: BTreeMap<String, String>,
}

/// What an output path of [`Trainer::save_checkpoint`] holds now.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CheckpointTarget {
    /// Nothing.
    Absent,
    /// An empty folder.
    EmptyDir,
    /// A trihands checkpoint (a valid manifest, or an older manifest-less checkpoint holding only trihands'
    /// checkpoint files) with no other files in it.
    Checkpoint,
}

fn refused(path: &Path, reason: impl Into<String>) -> PolicyError {
    PolicyError::OutputRefused { path: path.to_path_buf(), reason: reason.into() }
}

/// Inspects `dir` as a checkpoint output. Refuses ([`PolicyError::OutputRefused`]) a symlink, a file or any
/// other non-folder, and a folder that is not a trihands checkpoint or that also holds files trihands did
/// not write there ([`CHECKPOINT_FILES`], [`MANIFEST_FILE`], [`AUXILIARY_FILES`]).
pub fn inspect_checkpoint_target(dir: &Path) -> Result<CheckpointTarget> {
    let meta = match fs::symlink_metadata(dir) {
        Ok(m) => m,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(CheckpointTarget::Absent),
        Err(e) => return Err(PolicyError::io(dir, e)),
    };
    let t = meta.file_type();
    if t.is_symlink() {
        return Err(refused(dir, "it is a symbolic link; give the real folder"));
    }
    if !t.is_dir() {
        return Err(refused(dir, "it is a file, not a checkpoint folder; nothing was changed"));
    }
    let mut names = Vec::new();
    for entry in fs::read_dir(dir).map_err(|e| PolicyError::io(dir, e))? {
        let entry = entry.map_err(|e| PolicyError::io(dir, e))?;
        let is_file = entry.file_type().map_err(|e| PolicyError::io(entry.path(), e))?.is_file();
        names.push((entry.file_name().to_string_lossy().into_owned(), is_file));
    }
    if names.is_empty() {
        return Ok(CheckpointTarget::EmptyDir);
    }
    let has = |n: &str| names.iter().any(|(m, f)| *f && m == n);
    if has(MANIFEST_FILE) {
        let manifest: CheckpointManifest = read_json(&dir.join(MANIFEST_FILE)).map_err(|e| {
            refused(
                dir,
                format!("its {MANIFEST_FILE} is not a trihands checkpoint manifest ({e}); nothing was changed"),
            )
        })?;
        if manifest.format != CHECKPOINT_FORMAT {
            return Err(refused(
                dir,
                format!("{MANIFEST_FILE} names format {:?}; nothing was changed", manifest.format),
            ));
        }
    } else if !(has(CONFIG_FILE) && has(WEIGHTS_FILE)) {
        return Err(refused(
            dir,
            format!("it exists and is not a trihands checkpoint (no {MANIFEST_FILE}); nothing was changed"),
        ));
    }
    let ours = |n: &str| {
        n == MANIFEST_FILE
            || n == EMA_FILE
            || n == DATA_FILE
            || CHECKPOINT_FILES.contains(&n)
            || AUXILIARY_FILES.contains(&n)
    };
    if let Some((foreign, _)) = names.iter().find(|(n, f)| !*f || !ours(n)) {
        return Err(refused(
            dir,
            format!(
                "it is a trihands checkpoint but also holds {foreign:?}, which trihands did not write; nothing was changed"
            ),
        ));
    }
    Ok(CheckpointTarget::Checkpoint)
}

/// The checkpoint's [`DATA_FILE`] when its manifest lists one (checksum verified), else `None`.
pub fn read_training_data(dir: &Path, manifest: &CheckpointManifest) -> Result<Option<TrainingData>> {
    if !manifest.files.contains_key(DATA_FILE) {
        return Ok(None);
    }
    verify_checkpoint(dir, &[DATA_FILE])?;
    Ok(Some(read_json(&dir.join(DATA_FILE))?))
}

/// SHA-256 (lower-case hex) of a file.
pub fn sha256_file(path: &Path) -> Result<String> {
    trihands_geometry::integrity::sha256_file(path).map_err(|e| PolicyError::io(path, e))
}

/// Reads `dir`'s manifest and checks the SHA-256 of each file of `needed` (each must be listed). Errors:
/// [`PolicyError::NotACheckpoint`] for a missing or foreign manifest, [`PolicyError::Checksum`] naming the
/// first file that does not match.
pub fn verify_checkpoint(dir: &Path, needed: &[&str]) -> Result<CheckpointManifest> {
    let not = |reason: String| PolicyError::NotACheckpoint { path: dir.to_path_buf(), reason };
    let mpath = dir.join(MANIFEST_FILE);
    if !mpath.is_file() {
        return Err(if dir.is_dir() {
            not(format!("no {MANIFEST_FILE} (written by an older trihands, or not a checkpoint); train it again"))
        } else {
            not("no such folder".into())
        });
    }
    let manifest: CheckpointManifest = read_json(&mpath)?;
    if manifest.format != CHECKPOINT_FORMAT || manifest.version != CHECKPOINT_VERSION {
        return Err(not(format!(
            "{MANIFEST_FILE} is format {:?} version {}, this build reads {CHECKPOINT_FORMAT:?} version {CHECKPOINT_VERSION}",
            manifest.format, manifest.version
        )));
    }
    for name in needed {
        let expected = manifest.files.get(*name).ok_or_else(|| not(format!("{MANIFEST_FILE} does not list {name}")))?;
        let path = dir.join(name);
        let found = sha256_file(&path)?;
        if &found != expected {
            return Err(PolicyError::Checksum { path, expected: expected.clone(), found });
        }
    }
    Ok(manifest)
}

/// Removes a folder when dropped (error and panic paths), unless disarmed.
struct RemoveOnDrop(Option<PathBuf>);

impl RemoveOnDrop {
    fn disarm(mut self) {
        self.0 = None;
    }
}

impl Drop for RemoveOnDrop {
    fn drop(&mut self) {
        if let Some(p) = self.0.take() {
            let _ = fs::remove_dir_all(p);
        }
    }
}

/// Writes `bytes` to `path` through a temporary file in the same folder, then a rename. A `path` that exists
/// and is not a regular file (a symlink, folder, device …) is refused with [`PolicyError::OutputRefused`];
/// the temporary file is removed on every error.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomic_with(path, bytes, &|| {})
}

fn check_output_file(path: &Path) -> Result<()> {
    let meta = match fs::symlink_metadata(path) {
        Ok(m) => m,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(PolicyError::io(path, e)),
    };
    let t = meta.file_type();
    if t.is_symlink() {
        Err(refused(path, "it is a symbolic link (trihands does not write through or replace links)"))
    } else if t.is_dir() {
        Err(refused(path, "it is a directory"))
    } else if !t.is_file() {
        Err(refused(path, "it is not a regular file (a device, FIFO or socket)"))
    } else {
        Ok(())
    }
}

fn write_atomic_with(path: &Path, bytes: &[u8], before_rename: &dyn Fn()) -> Result<()> {
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    check_output_file(path)?;
    let tmp: PathBuf = {
        let mut n = std::ffi::OsString::from(".");
        n.push(path.file_name().unwrap_or_default());
        n.push(format!(".tmp-{}-{}", std::process::id(), COUNTER.fetch_add(1, Ordering::Relaxed)));
        path.with_file_name(n)
    };
    let mut created = false;
    let result = (|| {
        use std::io::Write;
        let mut f =
            fs::OpenOptions::new().write(true).create_new(true).open(&tmp).map_err(|e| PolicyError::io(&tmp, e))?;
        created = true;
        f.write_all(bytes).map_err(|e| PolicyError::io(&tmp, e))?;
        drop(f);
        before_rename();
        check_output_file(path)?;
        fs::rename(&tmp, path).map_err(|e| PolicyError::io(path, e))
    })();
    if result.is_err() && created {
        let _ = fs::remove_file(&tmp);
    }
    result
}

pub(crate) fn write_json<T: Serialize>(path: &Path, v: &T) -> Result<()> {
    let s = serde_json::to_string_pretty(v).map_err(|e| PolicyError::Json { path: path.into(), source: e })?;
    write_atomic(path, s.as_bytes())
}

/// Reads a JSON file (errors name the file, line and column).
pub fn read_json<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<T> {
    let s = fs::read_to_string(path).map_err(|e| PolicyError::io(path, e))?;
    serde_json::from_str(&s).map_err(|e| PolicyError::Json { path: path.into(), source: e })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn trainer() -> Trainer {
        let c = PolicyConfig::tiny();
        let stats = PolicyStats::identity(&c);
        let t = TrainConfig { steps: 2, batch_size: 2, ..TrainConfig::default() };
        Trainer::new(c, t, stats, &Device::flex()).expect("trainer")
    }

    fn hidden(dir: &Path) -> Vec<PathBuf> {
        fs::read_dir(dir)
            .expect("read dir")
            .filter_map(|e| e.ok())
            .filter(|e| e.file_name().to_string_lossy().starts_with('.'))
            .map(|e| e.path())
            .collect()
    }

    #[test]
    fn a_failed_swap_removes_the_temporary_folder_and_keeps_the_previous_checkpoint() {
        let root = tempfile::tempdir().expect("tmp");
        let mut t = trainer();
        // Nothing there yet, and a file appears at the output before the rename: the rename fails.
        let ck = root.path().join("ck");
        let err = t
            .save_checkpoint_with(&ck, &|| fs::write(&ck, b"someone else's").expect("write"))
            .expect_err("renaming a folder over a file fails");
        assert!(matches!(err, PolicyError::Io { .. }), "{err}");
        assert_eq!(fs::read(&ck).expect("kept"), b"someone else's");
        assert_eq!(hidden(root.path()), Vec::<PathBuf>::new());
        fs::remove_file(&ck).expect("rm");
        // Replacing a checkpoint whose new version vanished before the swap: the old one is put back.
        t.save_checkpoint(&ck).expect("save");
        t.step = 5;
        let parent = root.path().to_path_buf();
        let err = t
            .save_checkpoint_with(&ck, &|| {
                // The new checkpoint's temporary folder (not the writer's lock file beside it).
                for p in hidden(&parent).into_iter().filter(|p| p.is_dir()) {
                    fs::remove_dir_all(p).expect("rm tmp");
                }
            })
            .expect_err("the new checkpoint is gone");
        assert!(matches!(err, PolicyError::Io { .. }), "{err}");
        let manifest: CheckpointManifest = read_json(&ck.join(MANIFEST_FILE)).expect("old checkpoint back");
        assert_eq!(manifest.step, 0);
        verify_checkpoint(&ck, &CHECKPOINT_FILES).expect("intact");
        assert_eq!(hidden(root.path()), Vec::<PathBuf>::new());
    }

    #[test]
    fn write_atomic_removes_its_temporary_file_on_error() {
        let root = tempfile::tempdir().expect("tmp");
        let out = root.path().join("loss.csv");
        let err = write_atomic_with(&out, b"x", &|| fs::create_dir(&out).expect("mkdir"))
            .expect_err("the target turned into a directory");
        assert!(matches!(err, PolicyError::OutputRefused { .. }), "{err}");
        assert_eq!(hidden(root.path()), Vec::<PathBuf>::new());
    }
}
