//! ONNX models through ONNX Runtime: [`OnnxModel`] (a [`TensorModel`]), [`OnnxEstimator`] (a
//! [`HandEstimator`] for WiLoR/HaMeR-shaped exports) and [`yolo_detector`] (a [`YoloDetector`] over an
//! [`OnnxModel`]).
//!
//! The runtime is the `ort` crate with `load-dynamic`: nothing is downloaded or linked at build time, and
//! `libonnxruntime.so` is opened on the first [`OnnxModel::load`]. It is found at `$ORT_DYLIB_PATH` if set,
//! else in the repository's `.onnxruntime/<version>/` where `scripts/install-onnxruntime.sh` puts it (the
//! pinned `onnxruntime` wheel's library). A missing library is [`OnnxError::LibraryMissing`], whose message
//! says to run that script.
//!
//! Why ort rather than tract (pure Rust): build cost. Cold dev-profile builds (`opt-level = 3` for
//! dependencies, `nice`, `-j 2`) of a minimal program running a conv + gemm model took 11 s of CPU for ort
//! (5 crates) and over 346 s for `tract-onnx` with 84 of its 123 crates built (its largest still to come) (details in
//! `fixtures/hands/README.md`). ort is therefore a plain dependency, not a cargo feature. It also *is*
//! onnxruntime, so users' exports run with the operators and numerics they were validated with: the golden
//! models agree with onnxruntime in Python to the last `f32` bit.
//!
//! Tensors are `f32` only, inputs and outputs; a model has exactly one input.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use image::RgbImage;
use nalgebra::{Matrix3, Rotation3, Vector2};
use serde::{Deserialize, Serialize};

use crate::decode::DecodeConfig;
use crate::error::{HandsError, Result};
use crate::runtime::{HandEstimate, HandEstimator, TensorModel, YoloDetector};
use crate::tensor::{Normalization, Tensor, image_to_chw};

/// The onnxruntime release `scripts/install-onnxruntime.sh` installs (the folder name under `.onnxruntime/`).
pub const ONNXRUNTIME_VERSION: &str = "1.31.1";

/// What can go wrong loading or running an ONNX model. Every variant names the file it is about.
#[derive(Debug, thiserror::Error)]
pub enum OnnxError {
    /// No ONNX Runtime shared library where it was looked for.
    #[error(
        "the ONNX Runtime library is not installed (looked for {}): run scripts/install-onnxruntime.sh, or set \
         ORT_DYLIB_PATH to a libonnxruntime.so",
        display_paths(searched)
    )]
    LibraryMissing {
        /// The paths tried, in order.
        searched: Vec<PathBuf>,
    },
    /// The library exists but could not be loaded or initialised (wrong file, too old a version).
    #[error("ONNX Runtime library {}: {reason}", path.display())]
    Library {
        /// The library file.
        path: PathBuf,
        /// What ort reported.
        reason: String,
    },
    /// The model file cannot be read.
    #[error("model file {}: {reason}", path.display())]
    ModelFile {
        /// The model file.
        path: PathBuf,
        /// The I/O error.
        reason: String,
    },
    /// The file is not an ONNX model ONNX Runtime can load (truncated, corrupt, unknown operators).
    #[error("model file {}: not a loadable ONNX model: {reason}", path.display())]
    ModelInvalid {
        /// The model file.
        path: PathBuf,
        /// What ONNX Runtime reported.
        reason: String,
    },
    /// A model this module cannot drive: not one input, or a non-`f32` input or output, or outputs missing.
    #[error("model file {}: unsupported model: {reason}", path.display())]
    Unsupported {
        /// The model file.
        path: PathBuf,
        /// Why.
        reason: String,
    },
    /// An input tensor whose rank or fixed dimensions differ from the model's input.
    #[error("model file {}: input '{name}' takes shape {expected}, got {got:?}", path.display())]
    InputShape {
        /// The model file.
        path: PathBuf,
        /// The model's input name.
        name: String,
        /// The model's input shape, `?` for dynamic dimensions.
        expected: String,
        /// The shape given.
        got: Vec<usize>,
    },
    /// ONNX Runtime failed while running the model.
    #[error("model file {}: run failed: {reason}", path.display())]
    Run {
        /// The model file.
        path: PathBuf,
        /// What ONNX Runtime reported.
        reason: String,
    },
    /// An output of unexpected type or size.
    #[error("model file {}: output '{name}': {reason}", path.display())]
    Output {
        /// The model file.
        path: PathBuf,
        /// The output's name.
        name: String,
        /// Why it is unusable.
        reason: String,
    },
}

fn display_paths(paths: &[PathBuf]) -> String {
    paths.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", ")
}

/// Where the runtime library is looked for: `$ORT_DYLIB_PATH` if set (and only there), else the install
/// script's folder in this repository.
pub fn library_candidates() -> Vec<PathBuf> {
    if let Some(path) = std::env::var_os("ORT_DYLIB_PATH").filter(|p| !p.is_empty()) {
        return vec![PathBuf::from(path)];
    }
    // The script installs into <repo>/.onnxruntime; this crate lives at <repo>/crates/trihands-hands.
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    vec![repo.join(".onnxruntime").join(ONNXRUNTIME_VERSION).join(format!("libonnxruntime.so.{ONNXRUNTIME_VERSION}"))]
}

/// The process-wide ONNX Runtime environment; the library is loaded once, by the first model.
fn environment() -> std::result::Result<&'static ort::environment::Environment, OnnxError> {
    // A failure is kept as a message: a retry in the same process would find the same missing file.
    static ENV: OnceLock<std::result::Result<ort::environment::Environment, String>> = OnceLock::new();
    static PATH: OnceLock<PathBuf> = OnceLock::new();
    let candidates = library_candidates();
    let Some(found) = candidates.iter().find(|p| p.is_file()).cloned() else {
        return Err(OnnxError::LibraryMissing { searched: candidates });
    };
    let path = PATH.get_or_init(|| found).clone();
    ENV.get_or_init(|| {
        let builder = ort::init_from(&path).map_err(|e| e.to_string())?;
        builder.with_name("trihands").build().map_err(|e| e.to_string())
    })
    .as_ref()
    .map_err(|reason| OnnxError::Library { path, reason: reason.clone() })
}

/// An ONNX model with one `f32` input, run by ONNX Runtime.
#[derive(Debug)]
pub struct OnnxModel {
    session: ort::session::Session,
    path: PathBuf,
    input_name: String,
    input_shape: Vec<Option<usize>>,
    output_names: Vec<String>,
}

impl OnnxModel {
    /// Loads the model at `path` (CPU execution, ONNX Runtime's default graph optimisations and threads).
    pub fn load(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref().to_path_buf();
        // Read here so that a missing or unreadable file is our error, not a runtime message.
        let bytes =
            std::fs::read(&path).map_err(|e| OnnxError::ModelFile { path: path.clone(), reason: e.to_string() })?;
        let env = environment()?;
        let invalid = |e: ort::Error| OnnxError::ModelInvalid { path: path.clone(), reason: e.to_string() };
        let session =
            ort::session::Session::builder(env).map_err(invalid)?.commit_from_memory(&bytes).map_err(invalid)?;
        let unsupported = |reason: String| OnnxError::Unsupported { path: path.clone(), reason };
        let [input] = session.inputs() else {
            return Err(unsupported(format!("{} inputs, expected one", session.inputs().len())).into());
        };
        let input_name = input.name().to_owned();
        let input_shape = match input.dtype() {
            ort::value::ValueType::Tensor { ty: ort::value::TensorElementType::Float32, shape, .. } => {
                shape.iter().map(|&d| usize::try_from(d).ok()).collect()
            }
            other => return Err(unsupported(format!("input '{input_name}' is {other}, expected an f32 tensor")).into()),
        };
        let mut output_names = Vec::new();
        for output in session.outputs() {
            if output.dtype().tensor_type() != Some(ort::value::TensorElementType::Float32) {
                return Err(unsupported(format!(
                    "output '{}' is {}, expected an f32 tensor",
                    output.name(),
                    output.dtype()
                ))
                .into());
            }
            output_names.push(output.name().to_owned());
        }
        if output_names.is_empty() {
            return Err(unsupported("no outputs".to_owned()).into());
        }
        Ok(Self { session, path, input_name, input_shape, output_names })
    }

    /// The model file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The input's name.
    pub fn input_name(&self) -> &str {
        &self.input_name
    }

    /// The input's shape as the model declares it, `None` for dynamic dimensions.
    pub fn input_shape(&self) -> &[Option<usize>] {
        &self.input_shape
    }

    /// The side `S` of a `[1, 3, S, S]` (or `[?, 3, S, S]`) image input with fixed `S`, if it is one.
    pub fn square_image_side(&self) -> Option<u32> {
        match self.input_shape[..] {
            [Some(1) | None, Some(3), Some(h), Some(w)] if h == w => u32::try_from(h).ok(),
            _ => None,
        }
    }

    /// The outputs' names, in the model's order (the order of [`TensorModel::run`]'s result).
    pub fn output_names(&self) -> &[String] {
        &self.output_names
    }

    /// Checks `shape` against the model's input: same rank, same size wherever the model fixes one.
    fn check_input(&self, shape: &[usize]) -> Result<()> {
        let fits = shape.len() == self.input_shape.len()
            && shape.iter().zip(&self.input_shape).all(|(&d, m)| m.is_none_or(|m| m == d));
        if fits {
            return Ok(());
        }
        let expected = self.input_shape.iter().map(|d| d.map_or("?".to_owned(), |d| d.to_string())).collect::<Vec<_>>();
        Err(OnnxError::InputShape {
            path: self.path.clone(),
            name: self.input_name.clone(),
            expected: format!("[{}]", expected.join(", ")),
            got: shape.to_vec(),
        }
        .into())
    }
}

impl TensorModel for OnnxModel {
    fn run(&mut self, input: &Tensor) -> Result<Vec<Tensor>> {
        self.check_input(input.shape())?;
        let path = self.path.clone();
        let run_error = |e: ort::Error| OnnxError::Run { path: path.clone(), reason: e.to_string() };
        let value =
            ort::value::Tensor::from_array((input.shape().to_vec(), input.data().to_vec())).map_err(run_error)?;
        let outputs = self.session.run(ort::inputs![self.input_name.as_str() => value]).map_err(run_error)?;
        let mut tensors = Vec::with_capacity(self.output_names.len());
        for name in &self.output_names {
            let output_error = |reason: String| OnnxError::Output { path: path.clone(), name: name.clone(), reason };
            let value = outputs.get(name).ok_or_else(|| output_error("missing from the run's outputs".to_owned()))?;
            let (shape, data) = value.try_extract_tensor::<f32>().map_err(|e| output_error(e.to_string()))?;
            let shape = shape.iter().map(|&d| usize::try_from(d).unwrap_or(0)).collect();
            tensors.push(Tensor::new(shape, data.to_vec()).map_err(|e| output_error(e.to_string()))?);
        }
        Ok(tensors)
    }
}

/// A [`YoloDetector`] over the model at `path`, its input side read from the model (`[1, 3, S, S]`; 640, as
/// WiLoR's detector, where the model leaves it dynamic).
pub fn yolo_detector(path: impl AsRef<Path>, config: DecodeConfig) -> Result<YoloDetector<OnnxModel>> {
    let model = OnnxModel::load(path)?;
    let input_size = model.square_image_side().unwrap_or(640);
    Ok(YoloDetector { model, input_size, config })
}

/// How an [`OnnxEstimator`] reads its model: input normalisation and the outputs' names. The defaults are
/// WiLoR's output keys.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EstimatorConfig {
    /// Crop side `S`; `None` reads it from a model input `[1, 3, S, S]`.
    pub input_size: Option<u32>,
    /// Applied after `/255` ([`image_to_chw`]).
    pub normalization: Normalization,
    /// 2-D joints, `J × 2` values (any shape) in normalised crop coordinates `n = p/S − 0.5` (WiLoR's
    /// `pred_keypoints_2d`).
    pub joints_2d: String,
    /// MANO global orientation: 3 axis-angle values or one 3×3 rotation matrix (row-major).
    pub global_orient: String,
    /// MANO hand pose: 15 axis-angle triples (45 values) or 15 rotation matrices (135 values).
    pub hand_pose: String,
    /// MANO shape coefficients (10 for MANO).
    pub betas: String,
    /// The weak-perspective camera `[s, tx, ty]` (WiLoR's `pred_cam`), read when the model has this output.
    pub camera: Option<String>,
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        Self {
            input_size: None,
            normalization: Normalization::IMAGENET,
            joints_2d: "pred_keypoints_2d".to_owned(),
            global_orient: "global_orient".to_owned(),
            hand_pose: "hand_pose".to_owned(),
            betas: "betas".to_owned(),
            camera: Some("pred_cam".to_owned()),
        }
    }
}

/// An estimate with the camera the model predicts, if it has one.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EstimateWithCamera {
    /// Joints in crop pixels, MANO parameters as axis-angle.
    pub estimate: HandEstimate,
    /// The model's camera output as it came (`[s, tx, ty]` for WiLoR).
    pub camera: Option<Vec<f64>>,
}

/// A WiLoR/HaMeR-shaped estimator: RGB crop `S × S` → [`image_to_chw`] with the configured normalisation
/// → the model → joints converted from normalised crop coordinates to crop pixels (`p = (n + 0.5)·S`),
/// rotations converted to axis-angle where the model outputs matrices.
#[derive(Debug)]
pub struct OnnxEstimator {
    model: OnnxModel,
    config: EstimatorConfig,
    size: u32,
    /// Output indices: joints, global orientation, hand pose, betas, camera.
    indices: [usize; 4],
    camera: Option<usize>,
}

impl OnnxEstimator {
    /// Loads the model at `path` and resolves the configured outputs by name.
    pub fn load(path: impl AsRef<Path>, config: EstimatorConfig) -> Result<Self> {
        Self::from_model(OnnxModel::load(path)?, config)
    }

    /// Wraps a loaded model.
    pub fn from_model(model: OnnxModel, config: EstimatorConfig) -> Result<Self> {
        let unsupported =
            |reason: String| -> HandsError { OnnxError::Unsupported { path: model.path.clone(), reason }.into() };
        let size = match (config.input_size, model.square_image_side()) {
            (Some(s), _) | (None, Some(s)) => s,
            (None, None) => {
                return Err(unsupported(format!(
                    "input shape {:?} is not [1, 3, S, S] with a fixed S; give EstimatorConfig::input_size",
                    model.input_shape
                )));
            }
        };
        if size == 0 {
            return Err(HandsError::InvalidConfig("an estimator crop side of 0".to_owned()));
        }
        let find = |name: &str| model.output_names.iter().position(|n| n == name);
        let mut indices = [0; 4];
        for (slot, name) in
            indices.iter_mut().zip([&config.joints_2d, &config.global_orient, &config.hand_pose, &config.betas])
        {
            *slot = find(name).ok_or_else(|| {
                unsupported(format!("no output named '{name}' (the model has {:?})", model.output_names))
            })?;
        }
        let camera = config.camera.as_deref().and_then(find);
        Ok(Self { model, config, size, indices, camera })
    }

    /// The underlying model.
    pub fn model(&self) -> &OnnxModel {
        &self.model
    }

    /// [`HandEstimator::estimate`] with the model's camera output.
    pub fn estimate_with_camera(&mut self, crop: &RgbImage) -> Result<EstimateWithCamera> {
        if crop.dimensions() != (self.size, self.size) {
            return Err(HandsError::InvalidImage(format!(
                "a {:?} crop for the {}² estimator {}",
                crop.dimensions(),
                self.size,
                self.model.path.display()
            )));
        }
        let outputs = self.model.run(&image_to_chw(crop, Some(&self.config.normalization)))?;
        let [joints, global_orient, hand_pose, betas] = self.indices.map(|i| &outputs[i]);
        let path = &self.model.path;
        let bad = |name: &str, reason: String| -> HandsError {
            OnnxError::Output { path: path.clone(), name: name.to_owned(), reason }.into()
        };
        let values = |t: &Tensor| t.data().iter().map(|&v| f64::from(v)).collect::<Vec<_>>();
        let joint_values = values(joints);
        if joint_values.is_empty() || joint_values.len() % 2 != 0 {
            return Err(bad(&self.config.joints_2d, format!("{} values, expected J × 2", joint_values.len())));
        }
        let s = f64::from(self.size);
        let joints_2d =
            joint_values.chunks_exact(2).map(|n| Vector2::new((n[0] + 0.5) * s, (n[1] + 0.5) * s)).collect();
        let global_orient = axis_angles(&values(global_orient), 1).ok_or_else(|| {
            bad(&self.config.global_orient, format!("shape {:?}, expected 3 or 3×3", global_orient.shape()))
        })?;
        let hand_pose = axis_angles(&values(hand_pose), 15).ok_or_else(|| {
            bad(&self.config.hand_pose, format!("shape {:?}, expected 45 or 15×3×3", hand_pose.shape()))
        })?;
        let estimate = HandEstimate { joints_2d, global_orient, hand_pose, betas: values(betas) };
        Ok(EstimateWithCamera { estimate, camera: self.camera.map(|i| values(&outputs[i])) })
    }
}

impl HandEstimator for OnnxEstimator {
    fn input_size(&self) -> u32 {
        self.size
    }

    fn estimate(&mut self, crop: &RgbImage) -> Result<HandEstimate> {
        Ok(self.estimate_with_camera(crop)?.estimate)
    }
}

/// `joints` rotations as axis-angle triples: `3·joints` values pass through, `9·joints` are row-major
/// rotation matrices (HaMeR's and WiLoR's PyTorch heads) converted; any other count is `None`.
pub fn axis_angles(values: &[f64], joints: usize) -> Option<Vec<f64>> {
    if values.len() == 3 * joints {
        return Some(values.to_vec());
    }
    if values.len() != 9 * joints {
        return None;
    }
    Some(
        values
            .chunks_exact(9)
            .flat_map(|m| {
                let r = Rotation3::from_matrix(&Matrix3::from_row_slice(m));
                let v = r.scaled_axis();
                [v.x, v.y, v.z]
            })
            .collect(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn axis_angles_from_matrices() {
        let aa = nalgebra::Vector3::new(0.3, -0.2, 1.1);
        let m = Rotation3::from_scaled_axis(aa);
        let rows: Vec<f64> = (0..3).flat_map(|i| (0..3).map(move |j| m[(i, j)])).collect();
        let got = axis_angles(&rows, 1).unwrap();
        assert!((nalgebra::Vector3::from_column_slice(&got) - aa).norm() < 1e-9, "{got:?}");
        assert_eq!(axis_angles(&[1.0, 2.0, 3.0], 1), Some(vec![1.0, 2.0, 3.0]));
        assert_eq!(axis_angles(&[0.0; 4], 1), None);
        assert_eq!(axis_angles(&[0.0; 135], 15).map(|v| v.len()), Some(45));
    }

    #[test]
    fn library_missing_names_the_script() {
        let e = OnnxError::LibraryMissing { searched: vec![PathBuf::from("/nowhere/libonnxruntime.so")] };
        let msg = e.to_string();
        assert!(msg.contains("scripts/install-onnxruntime.sh") && msg.contains("/nowhere/libonnxruntime.so"), "{msg}");
    }
}
