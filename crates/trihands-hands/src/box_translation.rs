//! Box translation (the paper's supplementary fix for the detector swap): a small MLP that maps a box in one
//! detector's convention (e.g. Hands23's) to the box another detector would draw around the same hand (the
//! convention the estimator was trained on), trained with burn on pairs of boxes where both detectors fired.
//!
//! * **Inputs** (5, per box): chirality (`−1` left, `+1` right) and the box's centre and extents normalised by
//!   the image size, `(cx/W − ½, cy/H − ½, w/W, h/H)` (the geometry crate's pixel convention, see
//!   [`crate::bbox`]), then standardised with the training set's mean and standard deviation.
//! * **Output** (4): the translated box's `(cx/W − ½, cy/H − ½, w/W, h/H)`, predicted as a residual on the
//!   input box and scaled by the training residuals' mean and standard deviation (an untrained network
//!   returns the mean correction).
//! * **Network**: `layers` hidden layers of `hidden` ReLU units, weights drawn Kaiming-uniform from the seed.
//! * **Training**: Adam, mean squared error of the standardised residuals (the normalised coordinates, each
//!   divided by its spread), minibatches shuffled by a ChaCha8 generator seeded from
//!   [`BoxTranslationConfig::seed`]; learning rate decayed linearly to 10 % over the epochs. Same seed, same
//!   pairs: the same weights (burn's flex CPU backend).
//!
//! # Files
//! * **Box pairs** (JSONL, one pair a line; blank lines skipped): `{"image_size": [w, h], "hand": "left" |
//!   "right", "from": [x0, y0, x1, y1], "to": [x0, y0, x1, y1]}`, corners in pixels. A bad line is
//!   [`HandsError::BoxPairs`] naming the file and the line ([`read_box_pairs`]).
//! * **Checkpoint**: the weights as a burn record (burnpack) at the output path, and beside it
//!   `<output>.json` ([`header_path`]), the [`BoxTranslatorHeader`]: format name, version, architecture,
//!   normalisation, a training summary and the SHA-256 of the weights file, which [`BoxTranslator::load`]
//!   checks. Both are written atomically (temporary file, then rename: weights first, header last), under an
//!   output lock; an existing output is replaced only when its header is a box-translation header trihands
//!   wrote — any other file, a symlink or a folder at either path is refused ([`HandsError::OutputRefused`]).

use std::fs;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};

use burn::module::{Module, ModuleMapper, Param};
use burn::nn::{Linear, LinearConfig};
use burn::optim::{AdamConfig, GradientsParams};
use burn::prelude::*;
use burn::store::ModuleRecord;
use burn::tensor::activation::relu;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use trihands_geometry::ImageSize;
use trihands_geometry::output::{OutputLock, unsafe_output_reason};

use crate::bbox::{BoundingBox, Chirality, Detection};
use crate::error::{HandsError, Result};

/// Inputs of the network: chirality and the normalised box.
pub const NUM_INPUTS: usize = 5;
/// Outputs: the normalised translated box.
pub const NUM_OUTPUTS: usize = 4;
/// `format` of a [`BoxTranslatorHeader`].
pub const HEADER_FORMAT: &str = "trihands-box-translation";
/// `version` of a [`BoxTranslatorHeader`] this build writes and reads.
pub const HEADER_VERSION: u32 = 1;

/// One training example: the same hand boxed by both detectors.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BoxPair {
    /// The image the boxes are in.
    pub image_size: ImageSize,
    /// Which hand.
    pub hand: Chirality,
    /// The box in the source convention.
    pub from: BoundingBox,
    /// The box in the target convention.
    pub to: BoundingBox,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct PairLine {
    image_size: [u32; 2],
    hand: Chirality,
    from: [f64; 4],
    to: [f64; 4],
}

/// Reads a box-pair file (see the module docs). Errors name the file and the 1-based line.
pub fn read_box_pairs(path: &Path) -> Result<Vec<BoxPair>> {
    let bad = |line: usize, reason: String| HandsError::BoxPairs { path: path.to_owned(), line, reason };
    let file = fs::File::open(path).map_err(|e| HandsError::Io { path: path.to_owned(), source: e })?;
    let mut out = Vec::new();
    for (i, line) in BufReader::new(file).lines().enumerate() {
        let line = line.map_err(|e| bad(i + 1, e.to_string()))?;
        if line.trim().is_empty() {
            continue;
        }
        let rec: PairLine = serde_json::from_str(&line).map_err(|e| bad(i + 1, e.to_string()))?;
        let [w, h] = rec.image_size;
        if w == 0 || h == 0 {
            return Err(bad(i + 1, format!("image_size {w}×{h} is empty")));
        }
        let corners = |c: [f64; 4], what: &str| {
            BoundingBox::new(c[0], c[1], c[2], c[3]).map_err(|e| bad(i + 1, format!("{what}: {e}")))
        };
        out.push(BoxPair {
            image_size: ImageSize::new(w, h),
            hand: rec.hand,
            from: corners(rec.from, "from")?,
            to: corners(rec.to, "to")?,
        });
    }
    if out.is_empty() {
        return Err(bad(0, "no box pairs".into()));
    }
    Ok(out)
}

/// Architecture and optimisation settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BoxTranslationConfig {
    /// Hidden units per layer.
    pub hidden: usize,
    /// Hidden layers (at least 1).
    pub layers: usize,
    /// Passes over the training pairs.
    pub epochs: usize,
    /// Pairs per Adam step.
    pub batch_size: usize,
    /// Initial learning rate (decayed linearly to 10 %).
    pub learning_rate: f64,
    /// Seed of the weights and of the minibatch order.
    pub seed: u64,
}

impl Default for BoxTranslationConfig {
    fn default() -> Self {
        Self { hidden: 64, layers: 2, epochs: 200, batch_size: 64, learning_rate: 3e-3, seed: 0 }
    }
}

impl BoxTranslationConfig {
    fn validate(&self) -> Result<()> {
        if self.hidden == 0 || self.layers == 0 || self.batch_size == 0 || self.epochs == 0 {
            return Err(HandsError::InvalidConfig(format!(
                "box translation needs hidden, layers, batch_size and epochs ≥ 1 (got {}, {}, {}, {})",
                self.hidden, self.layers, self.batch_size, self.epochs
            )));
        }
        if !(self.learning_rate.is_finite() && self.learning_rate > 0.0) {
            return Err(HandsError::InvalidConfig(format!("learning_rate {} must be > 0", self.learning_rate)));
        }
        Ok(())
    }
}

/// Per-feature mean and standard deviation of the inputs and of the residual targets.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Normalisation {
    /// What the features are (documentation for readers of the header).
    pub features: String,
    /// Mean of the inputs.
    pub input_mean: [f64; NUM_INPUTS],
    /// Standard deviation of the inputs (floored at 1e-6).
    pub input_std: [f64; NUM_INPUTS],
    /// Mean of the residuals (target − source, normalised box).
    pub output_mean: [f64; NUM_OUTPUTS],
    /// Standard deviation of the residuals (floored at 1e-6).
    pub output_std: [f64; NUM_OUTPUTS],
}

/// The network's shape.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Architecture {
    /// Inputs ([`NUM_INPUTS`]).
    pub inputs: usize,
    /// Hidden units per layer.
    pub hidden: usize,
    /// Hidden layers.
    pub layers: usize,
    /// Outputs ([`NUM_OUTPUTS`]).
    pub outputs: usize,
    /// Activation of the hidden layers (`relu`).
    pub activation: String,
}

/// What training did (stored in the header).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainingSummary {
    /// The settings.
    pub config: BoxTranslationConfig,
    /// Pairs trained on.
    pub pairs: usize,
    /// Adam steps.
    pub steps: usize,
    /// Loss of the last epoch (mean over its minibatches).
    pub final_loss: f64,
}

/// The checkpoint header (`<weights>.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BoxTranslatorHeader {
    /// [`HEADER_FORMAT`].
    pub format: String,
    /// [`HEADER_VERSION`].
    pub version: u32,
    /// The network.
    pub architecture: Architecture,
    /// Input and output scaling.
    pub normalisation: Normalisation,
    /// Training summary.
    pub training: TrainingSummary,
    /// SHA-256 (lower-case hex) of the weights file.
    pub weights_sha256: String,
}

/// The header path of a weights file: `<weights>.json`.
pub fn header_path(weights: &Path) -> PathBuf {
    let mut name = weights.file_name().map(|n| n.to_os_string()).unwrap_or_default();
    name.push(".json");
    weights.with_file_name(name)
}

#[derive(Module, Debug)]
struct Mlp {
    hidden: Vec<Linear>,
    out: Linear,
}

impl Mlp {
    fn new(arch: &Architecture, device: &Device) -> Self {
        let mut hidden = Vec::with_capacity(arch.layers);
        let mut width = arch.inputs;
        for _ in 0..arch.layers {
            hidden.push(LinearConfig::new(width, arch.hidden).init(device));
            width = arch.hidden;
        }
        Self { hidden, out: LinearConfig::new(width, arch.outputs).init(device) }
    }

    fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let h = self.hidden.iter().fold(x, |h, l| relu(l.forward(h)));
        self.out.forward(h)
    }
}

/// Kaiming-uniform weights `U(±1/√fan_in)` and zero biases, drawn from one seeded generator in module order
/// (burn's own initialisers draw from a global generator).
struct SeededInit(ChaCha8Rng);

impl ModuleMapper for SeededInit {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let rng = &mut self.0;
        param.map(|t| {
            let dims = t.dims();
            let device = t.device();
            let n: usize = dims.iter().product();
            let fresh = if D == 1 {
                t.zeros_like()
            } else {
                let bound = 1.0 / (dims[0].max(1) as f32).sqrt();
                let vals: Vec<f32> = (0..n).map(|_| rng.random_range(-bound..=bound)).collect();
                Tensor::<1>::from_floats(vals.as_slice(), &device).reshape(dims)
            };
            if device.is_autodiff() { fresh.set_require_grad(true) } else { fresh }
        })
    }
}

fn chirality_feature(hand: Chirality) -> f64 {
    match hand {
        Chirality::Left => -1.0,
        Chirality::Right => 1.0,
    }
}

/// `(cx/W − ½, cy/H − ½, w/W, h/H)`.
fn normalised_box(b: &BoundingBox, size: ImageSize) -> [f64; NUM_OUTPUTS] {
    let (w, h) = (f64::from(size.width), f64::from(size.height));
    let c = b.center();
    [c.x / w - 0.5, c.y / h - 0.5, b.width() / w, b.height() / h]
}

fn features(hand: Chirality, b: &BoundingBox, size: ImageSize) -> [f64; NUM_INPUTS] {
    let n = normalised_box(b, size);
    [chirality_feature(hand), n[0], n[1], n[2], n[3]]
}

fn mean_std<const N: usize>(rows: &[[f64; N]]) -> ([f64; N], [f64; N]) {
    let n = rows.len().max(1) as f64;
    let mean: [f64; N] = std::array::from_fn(|k| rows.iter().map(|r| r[k]).sum::<f64>() / n);
    let std: [f64; N] =
        std::array::from_fn(|k| (rows.iter().map(|r| (r[k] - mean[k]).powi(2)).sum::<f64>() / n).sqrt().max(1e-6));
    (mean, std)
}

fn standardise<const N: usize>(rows: &[[f64; N]], mean: &[f64; N], std: &[f64; N]) -> Vec<f32> {
    rows.iter().flat_map(|r| (0..N).map(move |k| ((r[k] - mean[k]) / std[k]) as f32)).collect()
}

/// A trained box translation model (inference on burn's flex CPU backend).
#[derive(Debug)]
pub struct BoxTranslator {
    header: BoxTranslatorHeader,
    model: Mlp,
    device: Device,
}

impl BoxTranslator {
    /// Trains on `pairs` (see the module docs).
    pub fn train(pairs: &[BoxPair], config: &BoxTranslationConfig) -> Result<Self> {
        config.validate()?;
        if pairs.is_empty() {
            return Err(HandsError::InvalidConfig("no box pairs to train on".into()));
        }
        let inputs: Vec<[f64; NUM_INPUTS]> = pairs.iter().map(|p| features(p.hand, &p.from, p.image_size)).collect();
        let residuals: Vec<[f64; NUM_OUTPUTS]> = pairs
            .iter()
            .map(|p| {
                let (a, b) = (normalised_box(&p.from, p.image_size), normalised_box(&p.to, p.image_size));
                std::array::from_fn(|k| b[k] - a[k])
            })
            .collect();
        let (input_mean, input_std) = mean_std(&inputs);
        let (output_mean, output_std) = mean_std(&residuals);
        let normalisation = Normalisation {
            features: "inputs: chirality (−1 left, +1 right), cx/W − 0.5, cy/H − 0.5, w/W, h/H; outputs: the \
                       translated box's cx/W − 0.5, cy/H − 0.5, w/W, h/H minus the input box's; both standardised \
                       with these means and standard deviations"
                .into(),
            input_mean,
            input_std,
            output_mean,
            output_std,
        };
        let arch = Architecture {
            inputs: NUM_INPUTS,
            hidden: config.hidden,
            layers: config.layers,
            outputs: NUM_OUTPUTS,
            activation: "relu".into(),
        };
        let device = Device::flex().autodiff();
        let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
        let mut model = Mlp::new(&arch, &device).map(&mut SeededInit(ChaCha8Rng::seed_from_u64(config.seed)));
        let x_all = standardise(&inputs, &input_mean, &input_std);
        let y_all = standardise(&residuals, &output_mean, &output_std);
        let mut optim = AdamConfig::new().init();
        let mut order: Vec<usize> = (0..pairs.len()).collect();
        let batches_per_epoch = pairs.len().div_ceil(config.batch_size);
        let total_steps = config.epochs * batches_per_epoch;
        let (mut step, mut final_loss) = (0usize, f64::NAN);
        for _ in 0..config.epochs {
            order.shuffle(&mut rng);
            let mut epoch_loss = 0.0;
            for chunk in order.chunks(config.batch_size) {
                let b = chunk.len();
                let x: Vec<f32> =
                    chunk.iter().flat_map(|&i| x_all[i * NUM_INPUTS..(i + 1) * NUM_INPUTS].to_vec()).collect();
                let y: Vec<f32> =
                    chunk.iter().flat_map(|&i| y_all[i * NUM_OUTPUTS..(i + 1) * NUM_OUTPUTS].to_vec()).collect();
                let x = Tensor::<1>::from_floats(x.as_slice(), &device).reshape([b, NUM_INPUTS]);
                let y = Tensor::<1>::from_floats(y.as_slice(), &device).reshape([b, NUM_OUTPUTS]);
                let loss = (model.forward(x) - y).square().mean();
                let value = f64::from(loss.clone().into_scalar::<f32>());
                if !value.is_finite() {
                    return Err(HandsError::Training(format!("non-finite loss {value} at step {step}")));
                }
                epoch_loss += value;
                let grads = GradientsParams::from_grads(loss.backward(), &model);
                let lr = config.learning_rate * (1.0 - 0.9 * step as f64 / total_steps.max(1) as f64);
                model = optim.step(lr, model, grads);
                step += 1;
            }
            final_loss = epoch_loss / batches_per_epoch as f64;
        }
        let header = BoxTranslatorHeader {
            format: HEADER_FORMAT.into(),
            version: HEADER_VERSION,
            architecture: arch,
            normalisation,
            training: TrainingSummary { config: config.clone(), pairs: pairs.len(), steps: step, final_loss },
            weights_sha256: String::new(),
        };
        Ok(Self { header, model: model.valid(), device: Device::flex() })
    }

    /// The header (architecture, normalisation, training summary; `weights_sha256` is set once saved or
    /// loaded).
    pub fn header(&self) -> &BoxTranslatorHeader {
        &self.header
    }

    /// Translates one detection of an image of `image_size` (score and class kept). A class that is neither
    /// left nor right is [`HandsError::InvalidConfig`]; a prediction that is not a valid box (non-positive
    /// extent) is [`HandsError::InvalidBox`].
    pub fn translate(&self, detection: &Detection, image_size: ImageSize) -> Result<Detection> {
        let hand = detection.chirality().ok_or_else(|| {
            HandsError::InvalidConfig(format!("class {} is neither a left nor a right hand", detection.class))
        })?;
        Ok(Detection { bbox: self.translate_box(hand, &detection.bbox, image_size)?, ..*detection })
    }

    /// Translates many boxes (each with its hand and image size) in one pass; [`BoxTranslator::translate`]
    /// for one.
    pub fn translate_boxes(&self, boxes: &[(Chirality, BoundingBox, ImageSize)]) -> Result<Vec<BoundingBox>> {
        if boxes.is_empty() {
            return Ok(Vec::new());
        }
        if let Some((_, _, s)) = boxes.iter().find(|(_, _, s)| s.width == 0 || s.height == 0) {
            return Err(HandsError::InvalidImage(format!("image size {}×{}", s.width, s.height)));
        }
        let n = &self.header.normalisation;
        let inputs: Vec<[f64; NUM_INPUTS]> = boxes.iter().map(|(h, b, s)| features(*h, b, *s)).collect();
        let x = standardise(&inputs, &n.input_mean, &n.input_std);
        let x = Tensor::<1>::from_floats(x.as_slice(), &self.device).reshape([boxes.len(), NUM_INPUTS]);
        let y = self
            .model
            .forward(x)
            .try_into_vec_as::<f32>()
            .map_err(|e| HandsError::Runtime(format!("reading the box translation output: {e:?}")))?;
        boxes
            .iter()
            .enumerate()
            .map(|(i, (_, b, s))| {
                let a = normalised_box(b, *s);
                let o: [f64; NUM_OUTPUTS] = std::array::from_fn(|k| {
                    a[k] + f64::from(y[i * NUM_OUTPUTS + k]) * n.output_std[k] + n.output_mean[k]
                });
                let (w, h) = (f64::from(s.width), f64::from(s.height));
                BoundingBox::from_center_size((o[0] + 0.5) * w, (o[1] + 0.5) * h, o[2] * w, o[3] * h)
            })
            .collect()
    }

    fn translate_box(&self, hand: Chirality, b: &BoundingBox, size: ImageSize) -> Result<BoundingBox> {
        let mut out = self.translate_boxes(&[(hand, *b, size)])?;
        out.pop().ok_or_else(|| HandsError::Runtime("no translated box".into()))
    }

    /// Writes the weights to `path` and the header to [`header_path`]`(path)` (see the module docs).
    pub fn save(&mut self, path: &Path) -> Result<()> {
        let header_file = header_path(path);
        let _lock =
            OutputLock::acquire(path, "write").map_err(|e| HandsError::Io { path: path.to_owned(), source: e })?;
        check_replaceable(path, &header_file)?;
        let bytes = self
            .model
            .clone()
            .into_record()
            .into_bytes()
            .map_err(|e| HandsError::Weights { path: path.to_owned(), message: e.to_string() })?;
        let mut header = self.header.clone();
        header.weights_sha256 = trihands_geometry::integrity::sha256_hex(&bytes);
        let json = serde_json::to_vec_pretty(&header)
            .map_err(|e| HandsError::Weights { path: header_file.clone(), message: e.to_string() })?;
        // Weights first, header last: a header always names the weights it was written with, and a crash in
        // between leaves a checksum mismatch that `load` reports.
        write_atomic(path, &bytes)?;
        write_atomic(&header_file, &json)?;
        self.header = header;
        Ok(())
    }

    /// Loads weights written by [`BoxTranslator::save`], after checking the header's format, version,
    /// architecture and the weights' SHA-256.
    pub fn load(path: &Path) -> Result<Self> {
        let header_file = header_path(path);
        let header = read_header(&header_file)?;
        let bad = |message: String| HandsError::Weights { path: path.to_owned(), message };
        let a = &header.architecture;
        if a.inputs != NUM_INPUTS
            || a.outputs != NUM_OUTPUTS
            || a.activation != "relu"
            || a.hidden == 0
            || a.layers == 0
        {
            return Err(HandsError::Weights { path: header_file, message: format!("unsupported architecture {a:?}") });
        }
        let bytes = fs::read(path).map_err(|e| HandsError::Io { path: path.to_owned(), source: e })?;
        let sha = trihands_geometry::integrity::sha256_hex(&bytes);
        if sha != header.weights_sha256 {
            return Err(bad(format!(
                "checksum mismatch (SHA-256 {sha}, {} says {}); the file is corrupt or was changed",
                header_file.display(),
                header.weights_sha256
            )));
        }
        let device = Device::flex();
        let record =
            ModuleRecord::from_bytes(burn::tensor::Bytes::from_bytes_vec(bytes)).map_err(|e| bad(e.to_string()))?;
        let model = Mlp::new(a, &device).try_load_record(record).map_err(|e| bad(e.to_string()))?;
        Ok(Self { header, model, device })
    }
}

fn read_header(path: &Path) -> Result<BoxTranslatorHeader> {
    let text = fs::read_to_string(path).map_err(|e| HandsError::Io { path: path.to_owned(), source: e })?;
    let header: BoxTranslatorHeader = serde_json::from_str(&text)
        .map_err(|e| HandsError::Weights { path: path.to_owned(), message: format!("line {}: {e}", e.line()) })?;
    if header.format != HEADER_FORMAT || header.version != HEADER_VERSION {
        return Err(HandsError::Weights {
            path: path.to_owned(),
            message: format!(
                "format {:?} version {}, this build reads {HEADER_FORMAT:?} version {HEADER_VERSION}",
                header.format, header.version
            ),
        });
    }
    Ok(header)
}

/// Whether an existing weights/header pair may be replaced: both absent, or a header trihands wrote (its
/// weights may be missing after an interrupted save). Symlinks, folders and special files are never replaced.
fn check_replaceable(weights: &Path, header: &Path) -> Result<()> {
    let refuse = |path: &Path, reason: String| HandsError::OutputRefused { path: path.to_owned(), reason };
    for p in [weights, header] {
        if let Some(reason) = unsafe_output_reason(p).map_err(|e| HandsError::Io { path: p.to_owned(), source: e })? {
            return Err(refuse(p, reason.into()));
        }
    }
    match (weights.exists(), header.exists()) {
        (false, false) => Ok(()),
        (_, true) => read_header(header).map(|_| ()).map_err(|e| {
            refuse(
                header,
                format!("it exists and is not a box translation header trihands wrote ({e}); nothing was changed"),
            )
        }),
        (true, false) => Err(refuse(
            weights,
            format!(
                "it exists without a {} header, so trihands did not write it; nothing was changed",
                header.display()
            ),
        )),
    }
}

/// [`trihands_geometry::output::write_atomic`], its error naming `path`.
fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    trihands_geometry::output::write_atomic(path, bytes)
        .map_err(|e| HandsError::Io { path: path.to_owned(), source: e })
}

/// Box-size-relative error of a translation against the target box: the mean over the four corners of the
/// corner distance divided by the target box's diagonal.
pub fn relative_corner_error(predicted: &BoundingBox, target: &BoundingBox) -> f64 {
    let diag = target.width().hypot(target.height());
    let d = |ax: f64, ay: f64, bx: f64, by: f64| (ax - bx).hypot(ay - by);
    let p = predicted;
    let t = target;
    (d(p.x0, p.y0, t.x0, t.y0) + d(p.x1, p.y0, t.x1, t.y0) + d(p.x0, p.y1, t.x0, t.y1) + d(p.x1, p.y1, t.x1, t.y1))
        / (4.0 * diag)
}

/// Held-out figures of a model on pairs: mean and 95th percentile of [`relative_corner_error`], mean IoU,
/// and the same mean error of the untranslated source boxes (the identity baseline).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct TranslationError {
    /// Pairs evaluated.
    pub pairs: usize,
    /// Mean relative corner error of the translated boxes.
    pub mean: f64,
    /// 95th percentile of it.
    pub p95: f64,
    /// Mean IoU of translated and target boxes.
    pub mean_iou: f64,
    /// Mean relative corner error of the source boxes (no translation).
    pub identity_mean: f64,
}

impl BoxTranslator {
    /// Evaluates the model on pairs it was not trained on ([`TranslationError`]).
    pub fn evaluate(&self, pairs: &[BoxPair]) -> Result<TranslationError> {
        let boxes: Vec<_> = pairs.iter().map(|p| (p.hand, p.from, p.image_size)).collect();
        let pred = self.translate_boxes(&boxes)?;
        let mut errs: Vec<f64> = pred.iter().zip(pairs).map(|(b, p)| relative_corner_error(b, &p.to)).collect();
        let n = errs.len().max(1) as f64;
        let mean = errs.iter().sum::<f64>() / n;
        errs.sort_by(f64::total_cmp);
        let p95 = errs.get(((errs.len() as f64 - 1.0) * 0.95).round() as usize).copied().unwrap_or(0.0);
        let mean_iou = pred.iter().zip(pairs).map(|(b, p)| b.iou(&p.to)).sum::<f64>() / n;
        let identity_mean = pairs.iter().map(|p| relative_corner_error(&p.from, &p.to)).sum::<f64>() / n;
        Ok(TranslationError { pairs: pairs.len(), mean, p95, mean_iou, identity_mean })
    }
}

/// Splits pairs into training and held-out sets: a seeded shuffle, then the last `held_out` fraction
/// (rounded, at least one pair when the fraction is positive and there are two pairs or more).
pub fn split_pairs(pairs: &[BoxPair], held_out: f64, seed: u64) -> Result<(Vec<BoxPair>, Vec<BoxPair>)> {
    if !(0.0..1.0).contains(&held_out) {
        return Err(HandsError::InvalidConfig(format!("held-out fraction {held_out} is not in [0, 1)")));
    }
    let mut order: Vec<usize> = (0..pairs.len()).collect();
    order.shuffle(&mut ChaCha8Rng::seed_from_u64(seed ^ 0x5eed_b0c5));
    let mut k = (held_out * pairs.len() as f64).round() as usize;
    if held_out > 0.0 && pairs.len() >= 2 {
        k = k.clamp(1, pairs.len() - 1);
    }
    let (train, test) = order.split_at(pairs.len() - k);
    Ok((train.iter().map(|&i| pairs[i]).collect(), test.iter().map(|&i| pairs[i]).collect()))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The synthetic "second detector": right boxes scaled by 1.25 about their centre and shifted right by 5 %
    /// of their width; left boxes scaled by 1.1 and shifted left by 5 % of their width and down by 3 % of their
    /// height.
    fn synthetic_pairs(n: usize, seed: u64) -> Vec<BoxPair> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|i| {
                let size = if i % 3 == 0 { ImageSize::new(640, 480) } else { ImageSize::new(1280, 720) };
                let (w, h) = (f64::from(size.width), f64::from(size.height));
                let bw = rng.random_range(0.04..0.25) * w;
                let bh = bw * rng.random_range(0.7..1.4);
                let cx = rng.random_range(0.2..0.8) * w;
                let cy = rng.random_range(0.2..0.8) * h;
                let hand = if rng.random_bool(0.5) { Chirality::Left } else { Chirality::Right };
                let from = BoundingBox::from_center_size(cx, cy, bw, bh).unwrap();
                let to = match hand {
                    Chirality::Right => BoundingBox::from_center_size(cx + 0.05 * bw, cy, 1.25 * bw, 1.25 * bh),
                    Chirality::Left => {
                        BoundingBox::from_center_size(cx - 0.05 * bw, cy + 0.03 * bh, 1.1 * bw, 1.1 * bh)
                    }
                }
                .unwrap();
                BoxPair { image_size: size, hand, from, to }
            })
            .collect()
    }

    fn quick() -> BoxTranslationConfig {
        BoxTranslationConfig { epochs: 60, ..BoxTranslationConfig::default() }
    }

    #[test]
    fn learns_a_known_mapping_to_a_stated_held_out_error() {
        let train = synthetic_pairs(800, 1);
        let held_out = synthetic_pairs(200, 2);
        let model = BoxTranslator::train(&train, &quick()).unwrap();
        let e = model.evaluate(&held_out).unwrap();
        eprintln!("box translation, held out: {e:?}, final training loss {}", model.header().training.final_loss);
        // Untranslated boxes are off by ~8 % of the diagonal: the model must remove nearly all of it.
        assert!(e.identity_mean > 0.06, "{e:?}");
        assert!(e.mean < 0.005, "mean relative corner error {} (≥ 0.5 % of the box diagonal)", e.mean);
        assert!(e.p95 < 0.01, "{e:?}");
        assert!(e.mean_iou > 0.98, "{e:?}");
        // Chirality matters: the same box is translated differently for the two hands.
        let b = BoundingBox::from_center_size(600.0, 300.0, 150.0, 150.0).unwrap();
        let size = ImageSize::new(1280, 720);
        let right = model.translate(&Detection { bbox: b, score: 0.9, class: 1 }, size).unwrap();
        let left = model.translate(&Detection { bbox: b, score: 0.9, class: 0 }, size).unwrap();
        assert!((right.bbox.width() - 187.5).abs() < 3.0 && (left.bbox.width() - 165.0).abs() < 3.0);
        assert!((right.bbox.center().x - 607.5).abs() < 3.0 && (left.bbox.center().x - 592.5).abs() < 3.0);
        assert_eq!((right.score, right.class), (0.9, 1));
        assert!(model.translate(&Detection { bbox: b, score: 0.9, class: 7 }, size).is_err());
    }

    #[test]
    fn training_is_deterministic_and_save_load_round_trips() {
        let pairs = synthetic_pairs(100, 3);
        let config = BoxTranslationConfig { epochs: 3, ..BoxTranslationConfig::default() };
        let mut a = BoxTranslator::train(&pairs, &config).unwrap();
        let b = BoxTranslator::train(&pairs, &config).unwrap();
        let boxes: Vec<_> = pairs.iter().map(|p| (p.hand, p.from, p.image_size)).collect();
        let out_a = a.translate_boxes(&boxes).unwrap();
        assert_eq!(out_a, b.translate_boxes(&boxes).unwrap(), "same seed, same pairs: same model");
        let other = BoxTranslator::train(&pairs, &BoxTranslationConfig { seed: 9, ..config.clone() }).unwrap();
        assert_ne!(out_a, other.translate_boxes(&boxes).unwrap());

        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("box.bpk");
        a.save(&path).unwrap();
        let loaded = BoxTranslator::load(&path).unwrap();
        assert_eq!(loaded.translate_boxes(&boxes).unwrap(), out_a, "identical outputs after a round trip");
        assert_eq!(loaded.header(), a.header());
        // Saving again replaces trihands' own checkpoint.
        a.save(&path).unwrap();

        // A changed weights file is caught by the header's checksum.
        let mut bytes = fs::read(&path).unwrap();
        let last = bytes.len() - 1;
        bytes[last] ^= 0x55;
        fs::write(&path, &bytes).unwrap();
        let err = BoxTranslator::load(&path).unwrap_err().to_string();
        assert!(err.contains("checksum mismatch") && err.contains("box.bpk"), "{err}");

        // Files trihands did not write are refused and left as they are.
        let foreign = dir.path().join("notes.bpk");
        fs::write(&foreign, b"mine").unwrap();
        let err = a.save(&foreign).unwrap_err();
        assert!(matches!(err, HandsError::OutputRefused { .. }), "{err}");
        assert_eq!(fs::read(&foreign).unwrap(), b"mine");
        let foreign_header = dir.path().join("other.bpk");
        fs::write(header_path(&foreign_header), b"{\"format\": \"something else\"}").unwrap();
        assert!(matches!(a.save(&foreign_header).unwrap_err(), HandsError::OutputRefused { .. }));
        assert!(!foreign_header.exists());
        let missing = BoxTranslator::load(&dir.path().join("absent.bpk")).unwrap_err();
        assert!(missing.to_string().contains("absent.bpk.json"), "{missing}");
    }

    #[test]
    fn corrupt_pair_files_name_the_file_and_line() {
        let dir = tempfile::tempdir().unwrap();
        let good = r#"{"image_size": [640, 480], "hand": "left", "from": [10, 10, 50, 60], "to": [8, 8, 52, 62]}"#;
        let cases = [
            (format!("{good}\n{{\"image_size\": [640, 480], \"hand\": \"left\"\n"), 2, ""),
            (format!("{good}\n\n{}\n", good.replace("left", "middle")), 3, "middle"),
            (format!("{}\n", good.replace("[10, 10, 50, 60]", "[50, 10, 10, 60]")), 1, "from"),
            (format!("{}\n", good.replace("[640, 480]", "[0, 480]")), 1, "empty"),
            (format!("{}\n", good.replace("\"to\"", "\"extra\": 1, \"to\"")), 1, "extra"),
            ("\n\n".to_owned(), 0, "no box pairs"),
        ];
        for (i, (text, line, needle)) in cases.iter().enumerate() {
            let path = dir.path().join(format!("pairs{i}.jsonl"));
            fs::write(&path, text).unwrap();
            let err = read_box_pairs(&path).unwrap_err();
            let HandsError::BoxPairs { path: p, line: l, reason } = &err else { panic!("case {i}: {err}") };
            assert_eq!((p, *l), (&path, *line), "case {i}: {err}");
            assert!(reason.contains(needle), "case {i}: {err}");
        }
        let path = dir.path().join("ok.jsonl");
        fs::write(&path, format!("{good}\n{good}\n")).unwrap();
        let pairs = read_box_pairs(&path).unwrap();
        assert_eq!(pairs.len(), 2);
        assert_eq!(pairs[0].hand, Chirality::Left);
        assert_eq!(pairs[0].to, BoundingBox::new(8.0, 8.0, 52.0, 62.0).unwrap());
        assert!(matches!(read_box_pairs(&dir.path().join("none.jsonl")), Err(HandsError::Io { .. })));
    }

    #[test]
    fn split_is_seeded_and_disjoint() {
        let pairs = synthetic_pairs(50, 4);
        let (train, test) = split_pairs(&pairs, 0.2, 1).unwrap();
        assert_eq!((train.len(), test.len()), (40, 10));
        assert!(test.iter().all(|t| !train.contains(t)));
        assert_eq!(split_pairs(&pairs, 0.2, 1).unwrap().1, test);
        assert!(split_pairs(&pairs, 1.0, 1).is_err());
    }
}
