//! The tiny ONNX models of `fixtures/hands/generate_onnx.py` through [`OnnxModel`] / [`OnnxEstimator`],
//! against the outputs onnxruntime gave in Python, and the error paths of loading and running.
//!
//! Needs the ONNX Runtime library: `scripts/install-onnxruntime.sh` (or `$ORT_DYLIB_PATH`).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use image::RgbImage;
use serde::Deserialize;
use trihands_hands::onnx::{EstimatorConfig, OnnxError, OnnxEstimator, OnnxModel, yolo_detector};
use trihands_hands::runtime::{HandDetector, HandEstimator, TensorModel};
use trihands_hands::{DecodeConfig, HandsError, Normalization, Tensor, image_to_chw};

/// Agreement asked of every output value: `|trihands − onnxruntime| ≤ TOL · max(1, |onnxruntime|)`
/// (absolute below 1, relative above).
const TOL: f64 = 1e-5;

#[derive(Deserialize)]
struct Golden {
    detector: Case,
    estimator: Case,
}

#[derive(Deserialize)]
struct Case {
    model: String,
    input: String,
    output_names: Vec<String>,
    outputs: BTreeMap<String, Output>,
}

#[derive(Deserialize)]
struct Output {
    shape: Vec<usize>,
    data: Vec<f64>,
}

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/hands")
}

fn golden() -> Golden {
    let path = fixtures().join("onnx_golden.json");
    serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap()
}

fn png(name: &str) -> RgbImage {
    image::open(fixtures().join(name)).unwrap().to_rgb8()
}

/// Largest absolute and relative differences; panics past [`TOL`].
fn compare(what: &str, got: &[f64], want: &[f64]) -> (f64, f64) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    let (mut abs, mut rel) = (0.0f64, 0.0f64);
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        let d = (g - w).abs();
        assert!(d <= TOL * w.abs().max(1.0), "{what}[{i}]: trihands {g}, onnxruntime {w}");
        abs = abs.max(d);
        rel = rel.max(d / w.abs().max(f64::MIN_POSITIVE));
    }
    println!("{what}: {} values, max abs {abs:.3e}, max rel {rel:.3e}", got.len());
    (abs, rel)
}

fn run_case(case: &Case, normalization: Option<&Normalization>) {
    let mut model = OnnxModel::load(fixtures().join(&case.model)).unwrap();
    assert_eq!(model.output_names(), &case.output_names[..]);
    let outputs = model.run(&image_to_chw(&png(&case.input), normalization)).unwrap();
    assert_eq!(outputs.len(), case.output_names.len());
    for (name, tensor) in case.output_names.iter().zip(&outputs) {
        let want = &case.outputs[name];
        assert_eq!(tensor.shape(), &want.shape[..], "{name}");
        let got: Vec<f64> = tensor.data().iter().map(|&v| f64::from(v)).collect();
        compare(name, &got, &want.data);
    }
}

#[test]
fn detector_matches_onnxruntime() {
    run_case(&golden().detector, None);
}

#[test]
fn estimator_model_matches_onnxruntime() {
    run_case(&golden().estimator, Some(&Normalization::IMAGENET));
}

#[test]
fn onnx_estimator_converts_to_crop_pixels() {
    let case = golden().estimator;
    let mut estimator = OnnxEstimator::load(fixtures().join(&case.model), EstimatorConfig::default()).unwrap();
    assert_eq!(estimator.input_size(), 32);
    let out = estimator.estimate_with_camera(&png(&case.input)).unwrap();
    let e = &out.estimate;
    // WiLoR's normalised crop coordinates n → crop pixels (n + 0.5)·S.
    let joints_px: Vec<f64> = case.outputs["pred_keypoints_2d"].data.iter().map(|n| (n + 0.5) * 32.0).collect();
    let got_px: Vec<f64> = e.joints_2d.iter().flat_map(|p| [p.x, p.y]).collect();
    assert_eq!(e.joints_2d.len(), 21);
    // In pixels the tolerance scales with S: compare in normalised units.
    let to_n = |v: &[f64]| v.iter().map(|p| p / 32.0).collect::<Vec<_>>();
    compare("joints_2d (normalised)", &to_n(&got_px), &to_n(&joints_px));
    compare("global_orient", &e.global_orient, &case.outputs["global_orient"].data);
    compare("hand_pose", &e.hand_pose, &case.outputs["hand_pose"].data);
    compare("betas", &e.betas, &case.outputs["betas"].data);
    compare("pred_cam", out.camera.as_deref().unwrap(), &case.outputs["pred_cam"].data);
    // The trait method gives the same estimate.
    assert_eq!(&estimator.estimate(&png(&case.input)).unwrap(), e);
    assert!(matches!(estimator.estimate(&RgbImage::new(31, 32)), Err(HandsError::InvalidImage(_))));
}

#[test]
fn estimator_with_missing_output_names_is_refused() {
    let case = golden().estimator;
    let config = EstimatorConfig { betas: "shape".to_owned(), ..EstimatorConfig::default() };
    let err = OnnxEstimator::load(fixtures().join(&case.model), config).unwrap_err();
    assert!(matches!(err, HandsError::Onnx(OnnxError::Unsupported { .. })), "{err}");
    assert!(err.to_string().contains("'shape'"), "{err}");
    // A camera output the model lacks is optional.
    let config = EstimatorConfig { camera: Some("cam_t".to_owned()), ..EstimatorConfig::default() };
    let mut estimator = OnnxEstimator::load(fixtures().join(&case.model), config).unwrap();
    assert_eq!(estimator.estimate_with_camera(&png(&case.input)).unwrap().camera, None);
}

#[test]
fn yolo_detector_runs_on_the_source_image() {
    let config = DecodeConfig { objectness: false, ..DecodeConfig::default() };
    let mut detector = yolo_detector(fixtures().join("tiny_detector.onnx"), config).unwrap();
    assert_eq!(detector.input_size, 64);
    let source = png("source.png");
    let found = detector.detect(&source).unwrap();
    // Random weights: sigmoid class scores near 0.5 clear the 0.3 threshold, so boxes come out; what is
    // checked is that they are valid boxes on the image, sorted, and NMS-thinned.
    assert!(!found.is_empty());
    assert!(found.len() < 64);
    for pair in found.windows(2) {
        assert!(pair[0].score >= pair[1].score);
    }
    for d in &found {
        let b = d.bbox;
        assert!(b.x0 >= -0.5 && b.y0 >= -0.5 && b.x1 <= 63.5 && b.y1 <= 47.5, "{b:?}");
        assert!(d.class < 2 && d.score > 0.3 && d.score < 1.0);
    }
}

#[test]
fn missing_file_is_a_model_file_error() {
    let path = fixtures().join("no_such_model.onnx");
    let err = OnnxModel::load(&path).unwrap_err();
    assert!(matches!(err, HandsError::Onnx(OnnxError::ModelFile { .. })), "{err}");
    assert!(err.to_string().contains("no_such_model.onnx"), "{err}");
}

#[test]
fn truncated_and_garbage_files_are_invalid_models() {
    let dir = tempfile::tempdir().unwrap();
    let bytes = std::fs::read(fixtures().join("tiny_detector.onnx")).unwrap();
    let truncated = dir.path().join("truncated.onnx");
    std::fs::write(&truncated, &bytes[..bytes.len() / 2]).unwrap();
    let garbage = dir.path().join("garbage.onnx");
    std::fs::write(&garbage, b"not an onnx model at all").unwrap();
    for path in [truncated, garbage] {
        let err = OnnxModel::load(&path).unwrap_err();
        assert!(matches!(err, HandsError::Onnx(OnnxError::ModelInvalid { .. })), "{err}");
        assert!(err.to_string().contains(&path.file_name().unwrap().to_string_lossy().into_owned()), "{err}");
    }
}

#[test]
fn wrong_input_shapes_are_refused_before_running() {
    let mut model = OnnxModel::load(fixtures().join("tiny_detector.onnx")).unwrap();
    assert_eq!(model.input_shape(), &[Some(1), Some(3), Some(64), Some(64)]);
    for shape in [vec![1, 3, 64], vec![1, 3, 32, 32], vec![1, 1, 64, 64], vec![2, 3, 64, 64]] {
        let n = shape.iter().product();
        let err = model.run(&Tensor::new(shape.clone(), vec![0.0; n]).unwrap()).unwrap_err();
        match err {
            HandsError::Onnx(OnnxError::InputShape { ref got, .. }) => assert_eq!(got, &shape),
            other => panic!("{shape:?}: {other}"),
        }
    }
    // A detector of the wrong input size through the YOLO wrapper is refused the same way.
    let mut detector = yolo_detector(fixtures().join("tiny_detector.onnx"), DecodeConfig::default()).unwrap();
    detector.input_size = 96;
    assert!(matches!(detector.detect(&png("source.png")), Err(HandsError::Onnx(OnnxError::InputShape { .. }))));
}

/// Re-runs this test binary with `ORT_DYLIB_PATH` at a file that does not exist (the library is loaded once
/// per process, so the check needs a process of its own).
#[test]
fn missing_library_tells_to_run_the_install_script() {
    const NAME: &str = "missing_library_tells_to_run_the_install_script";
    if std::env::var_os("TRIHANDS_ONNX_CHILD").is_some() {
        let err = OnnxModel::load(fixtures().join("tiny_detector.onnx")).unwrap_err();
        assert!(matches!(err, HandsError::Onnx(OnnxError::LibraryMissing { .. })), "{err}");
        let msg = err.to_string();
        assert!(
            msg.contains("scripts/install-onnxruntime.sh") && msg.contains("/nonexistent/libonnxruntime.so"),
            "{msg}"
        );
        return;
    }
    let out = std::process::Command::new(std::env::current_exe().unwrap())
        .args(["--exact", NAME, "--test-threads", "1"])
        .env("TRIHANDS_ONNX_CHILD", "1")
        .env("ORT_DYLIB_PATH", "/nonexistent/libonnxruntime.so")
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}{}", String::from_utf8_lossy(&out.stderr));
    // The child ran exactly this test (a filter that matched nothing would pass too).
    assert!(stdout.contains("1 passed"), "{stdout}");
}
