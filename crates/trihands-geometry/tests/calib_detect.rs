//! File-kind detection and the camera list that `trihands calib show` prints.

use std::path::{Path, PathBuf};

use trihands_geometry::calib::{CalibrationKind, detect_kind, fit_to_image_size, read_calibration_file};
use trihands_geometry::{AnyCamera, CameraModel, GeometryError, ImageSize};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/geometry/calib").join(name)
}

#[test]
fn detects_every_kind() {
    let cases = [
        ("gopro_calibs.csv", CalibrationKind::GoProCsv, 4),
        ("gopro_calibs_reordered.csv", CalibrationKind::GoProCsv, 2),
        ("online_calibration.jsonl", CalibrationKind::AriaOnlineJsonl, 3),
        ("online_calibration_legacy.jsonl", CalibrationKind::AriaOnlineJsonl, 3),
        ("device_calibration.json", CalibrationKind::AriaDeviceJson, 5),
        ("closed_loop_trajectory.csv", CalibrationKind::TrajectoryCsv, 0),
        ("closed_loop_trajectory_ecef.csv", CalibrationKind::TrajectoryCsv, 0),
    ];
    for (name, kind, cameras) in cases {
        assert_eq!(detect_kind(&fixture(name)).unwrap(), kind, "{name}");
        let file = read_calibration_file(&fixture(name)).unwrap();
        assert_eq!(file.kind(), kind);
        assert_eq!(file.cameras().len(), cameras, "{name}");
    }
    let gopro = read_calibration_file(&fixture("gopro_calibs.csv")).unwrap().cameras();
    assert_eq!((gopro[0].label.as_str(), gopro[0].pose_name), ("cam01", "world_from_camera"));
    let aria = read_calibration_file(&fixture("device_calibration.json")).unwrap().cameras();
    assert_eq!((aria[2].label.as_str(), aria[2].pose_name), ("camera-rgb", "device_from_camera"));
}

#[test]
fn other_files_are_rejected_on_line_1() {
    let err = detect_kind(&fixture("README.md")).unwrap_err();
    assert!(matches!(err, GeometryError::Parse { line: 1, .. }), "{err:?}");
    // A truncated file still reports its own error through the reader.
    let err = read_calibration_file(&fixture("online_calibration_truncated.jsonl")).unwrap_err();
    assert!(matches!(err, GeometryError::Parse { line: 2, .. }), "{err:?}");
}

#[test]
fn cameras_fit_decoded_frame_sizes() {
    let gopro = read_calibration_file(&fixture("gopro_calibs.csv")).unwrap().cameras().remove(0).camera;
    let small = fit_to_image_size(&gopro, ImageSize::new(480, 270)).unwrap();
    let AnyCamera::KannalaBrandt(kb) = &small else { panic!("model changed: {small:?}") };
    assert!((kb.focal().0 - 1761.275757 / 8.0).abs() < 1e-9);
    assert!((kb.principal_point().0 - (1920.5 / 8.0 - 0.5)).abs() < 1e-9);
    assert!(matches!(fit_to_image_size(&gopro, ImageSize::new(480, 480)), Err(GeometryError::ImageSize(_))));

    // Aria RGB factory calibration onto 1408² frames: the VRS rescale with the (32, 32) offset.
    let cams = read_calibration_file(&fixture("device_calibration.json")).unwrap();
    let rgb = cams.cameras().remove(2).camera;
    let fitted = fit_to_image_size(&rgb, ImageSize::new(1408, 1408)).unwrap();
    let trihands_geometry::calib::CalibrationFile::AriaDevice(raw) = &cams else { panic!("kind") };
    let expected = raw[2].rescaled(ImageSize::new(1408, 1408), 0.5, [32.0, 32.0]).unwrap().camera;
    assert_eq!(fitted, expected);
    assert_eq!(fitted.image_size(), ImageSize::new(1408, 1408));
}
