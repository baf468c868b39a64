//! # trihands-hands
//!
//! Stages 1–2 of the pipeline around a user's exported models: a hand detector on every frame of every
//! camera, a crop per hand, and a single-view 3-D hand estimator (WiLoR / HaMeR style) giving 2-D joints and
//! an initial MANO pose. This crate holds the model-independent part — pre- and post-processing and the
//! fisheye-aware crops; a runtime plugs in behind [`runtime::TensorModel`] (a tensor in, tensors out) or the
//! higher-level [`runtime::HandDetector`] / [`runtime::HandEstimator`]. [`onnx`] is that runtime for ONNX
//! exports: ONNX Runtime through `ort`, its library installed by `scripts/install-onnxruntime.sh` and loaded at
//! run time (chosen over tract by build cost: ~11 s of CPU cold against over 6 min; figures in
//! `fixtures/hands/README.md`).
//!
//! Conventions:
//! * Pixels: the geometry crate's — integer `(u, v)` is a pixel centre, an image spans
//!   `[-0.5, W−0.5] × [-0.5, H−0.5]`; [`BoundingBox`] uses it too. YOLO outputs (continuous coordinates,
//!   the input spanning `[0, S]`) are converted on decoding (`−0.5` after undoing the letterbox).
//! * Images are RGB8 ([`image::RgbImage`]); tensors are `f32` CHW with a batch dimension.
//! * Detector: ultralytics letterbox ([`letterbox`]), YOLO rows `[cx, cy, w, h, obj, classes…]`, classes
//!   0 = left, 1 = right (WiLoR's detector), greedy NMS as OpenCV's ([`mod@decode`]).
//! * Estimator: HaMeR's / WiLoR's crop — rescale 2.0, aspect 192:256, the square's longer side, box centre
//!   at `S/2`, left hands mirrored — and ImageNet normalisation ([`crop`]); for fisheye cameras the same
//!   square through a local virtual pinhole ([`fisheye`]).
//!
//! * Box translation (`box_translation`, feature `box-translation`): a small burn MLP mapping one detector's boxes to another's
//!   convention (the paper's fix for the detector swap), its box-pair file and checkpoint formats.
//!
//! Goldens against OpenCV 4.10 live in `fixtures/hands/` (see its README for the measured tolerances).

pub mod bbox;
#[cfg(feature = "box-translation")]
pub mod box_translation;
pub mod crop;
pub mod decode;
pub mod error;
pub mod fisheye;
pub mod letterbox;
pub mod onnx;
pub mod runtime;
pub mod tensor;

pub use bbox::{BoundingBox, Chirality, Detection};
#[cfg(feature = "box-translation")]
pub use box_translation::{BoxPair, BoxTranslationConfig, BoxTranslator};
pub use crop::{CropConfig, HandCrop};
pub use decode::{DecodeConfig, decode, decode_and_suppress, nms};
pub use error::{HandsError, Result};
pub use fisheye::FisheyeCrop;
pub use letterbox::Letterbox;
pub use onnx::{EstimatorConfig, OnnxError, OnnxEstimator, OnnxModel, yolo_detector};
pub use tensor::{Normalization, Tensor, image_to_chw};
