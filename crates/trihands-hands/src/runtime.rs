//! Where a model runtime plugs in, the per-view chain detector → crop → estimator → uncrop, and test doubles.
//!
//! A runtime (ONNX Runtime in [`crate::onnx`]) implements [`TensorModel`];
//! [`YoloDetector`] wraps one into a [`HandDetector`]. An estimator runtime implements [`HandEstimator`]
//! directly: it receives the RGB crop and returns joints in crop pixels and the MANO parameters it predicts.

use image::RgbImage;
use nalgebra::Vector2;
use serde::{Deserialize, Serialize};
use trihands_geometry::{AnyCamera, CameraModel};

use crate::bbox::{Chirality, Detection};
use crate::crop::{CropConfig, HandCrop};
use crate::decode::{DecodeConfig, decode_and_suppress};
use crate::error::{HandsError, Result};
use crate::fisheye::FisheyeCrop;
use crate::letterbox::Letterbox;
use crate::tensor::{Tensor, image_to_chw};

/// A network: one input tensor, its output tensors (an ONNX session with one input).
pub trait TensorModel {
    /// Runs the network.
    fn run(&mut self, input: &Tensor) -> Result<Vec<Tensor>>;
}

/// Finds hands in an image; boxes in that image's pixels, highest score first.
pub trait HandDetector {
    /// Detects hands.
    fn detect(&mut self, image: &RgbImage) -> Result<Vec<Detection>>;
}

/// What a single-view estimator returns for one crop.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HandEstimate {
    /// 2-D joints in crop pixels (21 for MANO's joint set).
    pub joints_2d: Vec<Vector2<f64>>,
    /// MANO global orientation as the model outputs it, in the (possibly mirrored) crop's camera frame.
    pub global_orient: Vec<f64>,
    /// MANO hand pose (per-joint rotations) as the model outputs it.
    pub hand_pose: Vec<f64>,
    /// MANO shape coefficients.
    pub betas: Vec<f64>,
}

/// Estimates a right hand (mirrored left hands included) from an `S × S` crop.
pub trait HandEstimator {
    /// The crop side `S` the model takes.
    fn input_size(&self) -> u32;
    /// Estimates the hand in `crop`.
    fn estimate(&mut self, crop: &RgbImage) -> Result<HandEstimate>;
}

/// A YOLO detector: letterbox, `/255` CHW, the model, [`decode_and_suppress`] on its first output.
#[derive(Clone, Debug)]
pub struct YoloDetector<M> {
    /// The network.
    pub model: M,
    /// The square input side (640 for WiLoR's detector).
    pub input_size: u32,
    /// Decoding and NMS settings.
    pub config: DecodeConfig,
}

impl<M: TensorModel> HandDetector for YoloDetector<M> {
    fn detect(&mut self, image: &RgbImage) -> Result<Vec<Detection>> {
        let letterbox =
            Letterbox::new(trihands_geometry::ImageSize::new(image.width(), image.height()), self.input_size)?;
        let input = image_to_chw(&letterbox.apply(image)?, None);
        let outputs = self.model.run(&input)?;
        let first = outputs.first().ok_or_else(|| HandsError::Runtime("the detector returned no output".to_owned()))?;
        decode_and_suppress(first, &letterbox, &self.config)
    }
}

/// A crop of either kind.
#[derive(Clone, Debug, PartialEq)]
pub enum Crop {
    /// Affine (pinhole and Brown–Conrady images).
    Affine(HandCrop),
    /// Through a virtual pinhole (Kannala–Brandt and Fisheye624 images).
    Rectified(FisheyeCrop),
}

impl Crop {
    /// The crop a camera model calls for: rectified for the fisheye models, affine otherwise.
    pub fn for_camera(camera: &AnyCamera, detection: &Detection, hand: Chirality, config: &CropConfig) -> Result<Self> {
        Ok(match camera {
            AnyCamera::KannalaBrandt(_) | AnyCamera::Fisheye624(_) => {
                Self::Rectified(FisheyeCrop::from_box(camera, &detection.bbox, hand, config)?)
            }
            AnyCamera::Pinhole(_) | AnyCamera::BrownConrady(_) => {
                Self::Affine(HandCrop::from_box(&detection.bbox, hand, config)?)
            }
        })
    }

    /// The crop image.
    pub fn sample(&self, camera: &dyn CameraModel, image: &RgbImage) -> Result<RgbImage> {
        match self {
            Self::Affine(c) => c.sample(image),
            Self::Rectified(c) => c.sample(camera, image),
        }
    }

    /// Crop pixel → image pixel.
    pub fn crop_to_image(&self, camera: &dyn CameraModel, p: &Vector2<f64>) -> Result<Vector2<f64>> {
        match self {
            Self::Affine(c) => Ok(c.crop_to_image(p)),
            Self::Rectified(c) => c.crop_to_image(camera, p),
        }
    }
}

/// One hand in one view: the detection, its joints in image pixels (`None` where a rectified crop's joint
/// leaves the camera's valid field of view) and the estimator's output as it came.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HandObservation {
    /// The detection.
    pub detection: Detection,
    /// Which hand.
    pub hand: Chirality,
    /// Joints in image pixels.
    pub joints_2d: Vec<Option<Vector2<f64>>>,
    /// The estimate, joints in crop pixels.
    pub estimate: HandEstimate,
}

/// Detector → crop → estimator → uncrop on one image of `camera`. Detections of classes other than left /
/// right are skipped; the crop side is the estimator's.
pub fn observe_hands(
    camera: &AnyCamera,
    image: &RgbImage,
    detector: &mut dyn HandDetector,
    estimator: &mut dyn HandEstimator,
    config: &CropConfig,
) -> Result<Vec<HandObservation>> {
    let config = CropConfig { size: estimator.input_size(), ..*config };
    let mut out = Vec::new();
    for detection in detector.detect(image)? {
        let Some(hand) = detection.chirality() else { continue };
        let crop = Crop::for_camera(camera, &detection, hand, &config)?;
        let estimate = estimator.estimate(&crop.sample(camera, image)?)?;
        let joints_2d = estimate.joints_2d.iter().map(|p| crop.crop_to_image(camera, p).ok()).collect();
        out.push(HandObservation { detection, hand, joints_2d, estimate });
    }
    Ok(out)
}

/// Test doubles for the runtime traits.
pub mod testing {
    use super::*;

    /// A [`TensorModel`] that returns fixed outputs and records the inputs' shapes.
    #[derive(Clone, Debug, Default)]
    pub struct FixedModel {
        /// What every run returns.
        pub outputs: Vec<Tensor>,
        /// The shapes of the inputs seen.
        pub seen: Vec<Vec<usize>>,
    }

    impl TensorModel for FixedModel {
        fn run(&mut self, input: &Tensor) -> Result<Vec<Tensor>> {
            self.seen.push(input.shape().to_vec());
            Ok(self.outputs.clone())
        }
    }

    /// A [`HandDetector`] that returns fixed detections.
    #[derive(Clone, Debug, Default)]
    pub struct FixedDetector(pub Vec<Detection>);

    impl HandDetector for FixedDetector {
        fn detect(&mut self, _image: &RgbImage) -> Result<Vec<Detection>> {
            Ok(self.0.clone())
        }
    }

    /// A [`HandEstimator`] that returns a fixed estimate for any crop of its size.
    #[derive(Clone, Debug)]
    pub struct FixedEstimator {
        /// The crop side.
        pub size: u32,
        /// What every call returns.
        pub estimate: HandEstimate,
    }

    impl HandEstimator for FixedEstimator {
        fn input_size(&self) -> u32 {
            self.size
        }
        fn estimate(&mut self, crop: &RgbImage) -> Result<HandEstimate> {
            if crop.dimensions() != (self.size, self.size) {
                return Err(HandsError::InvalidImage(format!(
                    "a {:?} crop for a {}² estimator",
                    crop.dimensions(),
                    self.size
                )));
            }
            Ok(self.estimate.clone())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::testing::*;
    use super::*;
    use crate::bbox::BoundingBox;
    use trihands_geometry::{ImageSize, Pinhole};

    #[test]
    fn yolo_detector_through_a_fixed_model() {
        let rows = vec![48.0, 48.0, 30.0, 15.0, 0.9, 0.2, 0.8, 49.0, 48.0, 30.0, 15.0, 0.8, 0.2, 0.8];
        let model = FixedModel { outputs: vec![Tensor::new(vec![1, 2, 7], rows).unwrap()], seen: vec![] };
        let mut det = YoloDetector { model, input_size: 96, config: DecodeConfig::default() };
        let found = det.detect(&RgbImage::new(64, 48)).unwrap();
        assert_eq!(found.len(), 1);
        assert_eq!(det.model.seen, vec![vec![1, 3, 96, 96]]);
        det.model.outputs.clear();
        assert!(det.detect(&RgbImage::new(64, 48)).is_err());
    }

    #[test]
    fn observe_hands_maps_joints_back() {
        let camera: AnyCamera = Pinhole::new(50.0, 50.0, 31.5, 23.5, ImageSize::new(64, 48)).unwrap().into();
        let bbox = BoundingBox::from_center_size(30.0, 20.0, 12.0, 16.0).unwrap();
        let detection = Detection { bbox, score: 0.9, class: 0 };
        let estimate = HandEstimate {
            joints_2d: vec![Vector2::new(128.0, 128.0), Vector2::new(192.0, 64.0)],
            global_orient: vec![0.0; 3],
            hand_pose: vec![0.0; 45],
            betas: vec![0.0; 10],
        };
        let mut detector = FixedDetector(vec![detection]);
        let mut estimator = FixedEstimator { size: 256, estimate };
        let obs = observe_hands(&camera, &RgbImage::new(64, 48), &mut detector, &mut estimator, &CropConfig::default())
            .unwrap();
        assert_eq!(obs.len(), 1);
        assert_eq!(obs[0].hand, Chirality::Left);
        // Side 2·16 = 32: crop px (192, 64) is n = (0.25, −0.25) → mirrored x: 30 − 8, y: 20 − 8.
        assert_eq!(obs[0].joints_2d[0], Some(Vector2::new(30.0, 20.0)));
        assert_eq!(obs[0].joints_2d[1], Some(Vector2::new(22.0, 12.0)));
    }
}
