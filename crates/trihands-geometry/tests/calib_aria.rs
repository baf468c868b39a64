//! Aria `online_calibration.jsonl` and device calibration JSON readers on fixture copies in the real schema,
//! and one test per malformed copy.

use std::path::{Path, PathBuf};

use nalgebra::{Vector2, Vector3};
use trihands_geometry::calib::aria::{AriaCameraCalibration, read_device_calibration, read_online_calibrations};
use trihands_geometry::calib::central_field_of_view;
use trihands_geometry::{AnyCamera, CameraModel, Fisheye624, GeometryError, ImageSize, Pose};

const RGB_1408: [f64; 15] = [
    609.099, 714.494, 705.405, 0.41535, -0.46661, 0.03941, 1.30498, -1.76827, 0.65260, 7.80e-5, 6.02e-4, -1.115e-3,
    6.17e-4, -2.339e-3, 1.661e-3,
];

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/geometry/calib").join(name)
}

fn fisheye(c: &AriaCameraCalibration) -> &Fisheye624 {
    match &c.camera {
        AnyCamera::Fisheye624(f) => f,
        other => panic!("{}: expected fisheye624, got {}", c.label, other.model_name()),
    }
}

fn in_record(err: &GeometryError) -> (&Path, usize, &str, &GeometryError) {
    match err {
        GeometryError::InRecord { path, line, record, error } => (path, *line, record, error),
        other => panic!("expected InRecord, got {other:?}"),
    }
}

fn parse_error(err: &GeometryError) -> (&Path, usize, &str) {
    match err {
        GeometryError::Parse { path, line, message } => (path, *line, message),
        other => panic!("expected Parse, got {other:?}"),
    }
}

fn close(a: &Pose, b: &Pose) -> bool {
    a.rotation.angle_to(&b.rotation) < 1e-12 && (a.translation.vector - b.translation.vector).norm() < 1e-12
}

#[test]
fn online_calibration_v1_1_0() {
    let records = read_online_calibrations(&fixture("online_calibration.jsonl")).unwrap();
    assert_eq!(records.len(), 3);
    assert_eq!(records[0].tracking_timestamp_us, 4_813_520);
    assert_eq!(records[2].tracking_timestamp_us, 6_813_520);
    assert_eq!(records[1].utc_timestamp_ns, 1_683_577_464_218_305_432);
    for r in &records {
        let labels: Vec<&str> = r.cameras.iter().map(|c| c.label.as_str()).collect();
        assert_eq!(labels, ["camera-slam-left", "camera-slam-right", "camera-rgb"]);
    }
    let rgb = records[0].camera("camera-rgb").unwrap();
    let f = fisheye(rgb);
    assert_eq!(f.params(), &RGB_1408);
    assert_eq!(f.image_size(), ImageSize::new(1408, 1408), "size from ImageSizes");
    // MPS quirk: ImageSizes replaces only the size; the default RGB validity is kept.
    assert_eq!((f.max_solid_angle(), f.valid_radius()), (1.0, Some(1415.0)));
    assert_eq!(rgb.serial_number, "0450577b73c11b3a0100");
    assert_eq!(rgb.time_offset_secs, 1.34e-3);
    // The optical axis lands on the principal point.
    let px = rgb.camera.project(&Vector3::new(0.0, 0.0, 1.0)).unwrap();
    assert!((px - Vector2::new(714.494, 705.405)).norm() < 1e-12);
    // cameras.md §3.4: about 112° edge to edge.
    let (h, v) = central_field_of_view(&rgb.camera);
    for fov in [h.unwrap().to_degrees(), v.unwrap().to_degrees()] {
        assert!((108.0..116.0).contains(&fov), "{fov}");
    }

    let slam = &records[0].cameras[0];
    assert!(close(&slam.device_from_camera, &Pose::identity()), "the device frame is slam-left's");
    let sf = fisheye(slam);
    assert_eq!(
        (sf.image_size(), sf.max_solid_angle(), sf.valid_radius()),
        (ImageSize::new(640, 480), 1.4, Some(330.0))
    );
    // Online calibration moves the slam intrinsics between lines but not the RGB ones.
    assert!(fisheye(&records[2].cameras[0]).focal() > sf.focal());
    assert_eq!(records[2].camera("camera-rgb"), Some(rgb));
    assert!(records[0].camera("camera-et-left").is_none());
}

#[test]
fn online_calibration_without_image_sizes_uses_the_default_config() {
    let records = read_online_calibrations(&fixture("online_calibration_v1_0.jsonl")).unwrap();
    assert_eq!(records.len(), 2);
    let rgb = records[0].camera("camera-rgb").unwrap();
    assert_eq!(rgb.camera.image_size(), ImageSize::new(2880, 2880));
    // cameras.md §3.4 example: f=1220.019, c=(1461.091, 1447.087) at 2880 → f=610.010, c=(714.296, 707.294).
    let small = rgb.rescaled(ImageSize::new(1408, 1408), 0.5, [32.0, 32.0]).unwrap();
    let f = fisheye(&small);
    assert!((f.focal() - 610.010).abs() < 1e-3);
    let (cx, cy) = f.principal_point();
    assert!((cx - 714.296).abs() < 1e-3 && (cy - 707.294).abs() < 1e-3, "{cx} {cy}");
    assert_eq!(f.valid_radius(), Some(707.5));
    assert_eq!(small.device_from_camera, rgb.device_from_camera);
}

#[test]
fn legacy_string_format_reads_like_the_new_one() {
    let legacy = read_online_calibrations(&fixture("online_calibration_legacy.jsonl")).unwrap();
    let current = read_online_calibrations(&fixture("online_calibration_v1_0.jsonl")).unwrap();
    assert_eq!(legacy, current);
}

#[test]
fn device_calibration_json() {
    let cams = read_device_calibration(&fixture("device_calibration.json")).unwrap();
    let labels: Vec<&str> = cams.iter().map(|c| c.label.as_str()).collect();
    assert_eq!(labels, ["camera-slam-left", "camera-slam-right", "camera-rgb", "camera-et-left", "camera-et-right"]);
    // ConfigData overrides the defaults.
    let right = fisheye(&cams[1]);
    assert_eq!((right.max_solid_angle(), right.valid_radius()), (1.3, Some(320.0)));
    let rgb = fisheye(&cams[2]);
    assert_eq!(rgb.image_size(), ImageSize::new(2880, 2880));
    assert_eq!((rgb.focal(), rgb.principal_point()), (1220.019, (1461.091, 1447.087)));
    match &cams[3].camera {
        AnyCamera::KannalaBrandt(kb) => {
            assert_eq!(kb.focal(), (395.1, 395.1));
            assert_eq!(kb.distortion(), [0.0123, -0.0457, 0.0311, -0.0082]);
            assert_eq!(kb.image_size(), ImageSize::new(640, 480));
        }
        other => panic!("et camera: {other:?}"),
    }
    // Same T_Device_Camera as the online file.
    let online = read_online_calibrations(&fixture("online_calibration.jsonl")).unwrap();
    assert!(close(&cams[2].device_from_camera, &online[0].camera("camera-rgb").unwrap().device_from_camera));
    // world_from_camera composes on the right.
    let world_from_device = Pose::translation(1.0, 2.0, 3.0);
    let p = cams[2].world_from_camera(&world_from_device) * nalgebra::Point3::origin();
    let expected = world_from_device * nalgebra::Point3::from(cams[2].device_from_camera.translation.vector);
    assert!((p - expected).norm() < 1e-15);
}

#[test]
fn upright_turn_moves_pixels_and_pose_consistently() {
    let online = read_online_calibrations(&fixture("online_calibration.jsonl")).unwrap();
    let raw = online[0].camera("camera-rgb").unwrap();
    let upright = raw.rotated_cw90().unwrap();
    assert_eq!(upright.camera.image_size(), ImageSize::new(1408, 1408));
    let h = 1408.0;
    for point_in_device in [Vector3::new(0.05, -0.02, 1.0), Vector3::new(-0.3, 0.2, 0.8), Vector3::new(0.4, 0.35, 0.6)]
    {
        let in_raw = raw.device_from_camera.inverse_transform_vector(&point_in_device);
        let in_upright = upright.device_from_camera.inverse_transform_vector(&point_in_device);
        let (u, v) = {
            let px = raw.camera.project(&in_raw).unwrap();
            (px.x, px.y)
        };
        let turned = upright.camera.project(&in_upright).unwrap();
        assert!((turned - Vector2::new(h - 1.0 - v, u)).norm() < 1e-9, "{turned} vs ({}, {u})", h - 1.0 - v);
    }
    let kb = read_device_calibration(&fixture("device_calibration.json")).unwrap().remove(3);
    assert!(matches!(kb.rotated_cw90(), Err(GeometryError::InvalidCamera(_))));
}

#[test]
fn truncated_line_is_a_parse_error_on_that_line() {
    let err = read_online_calibrations(&fixture("online_calibration_truncated.jsonl")).unwrap_err();
    let (path, line, message) = parse_error(&err);
    assert!(path.ends_with("online_calibration_truncated.jsonl"));
    assert_eq!(line, 2);
    assert!(message.contains("invalid JSON"), "{message}");
    assert!(err.to_string().contains("online_calibration_truncated.jsonl:2:"));
}

#[test]
fn unknown_model_names_line_and_camera() {
    let err = read_online_calibrations(&fixture("online_calibration_unknown_model.jsonl")).unwrap_err();
    let (_, line, record, cause) = in_record(&err);
    assert_eq!((line, record), (1, "CameraCalibrations[2] (camera-rgb)"));
    assert!(matches!(cause, GeometryError::UnknownModel(name) if name == "Spherical"), "{cause:?}");
}

#[test]
fn non_unit_quaternion_is_typed() {
    let err = read_online_calibrations(&fixture("online_calibration_non_unit_quaternion.jsonl")).unwrap_err();
    let (_, line, record, cause) = in_record(&err);
    assert_eq!((line, record), (3, "CameraCalibrations[1] (camera-slam-right)"));
    assert!(matches!(cause, GeometryError::NonUnitQuaternion { .. }), "{cause:?}");
}

#[test]
fn missing_field_is_named() {
    let err = read_online_calibrations(&fixture("online_calibration_missing_field.jsonl")).unwrap_err();
    let (_, line, message) = parse_error(&err);
    assert_eq!(line, 2);
    assert!(message.contains("camera-rgb") && message.contains("missing T_Device_Camera"), "{message}");
}

#[test]
fn wrong_parameter_count_is_rejected() {
    let err = read_online_calibrations(&fixture("online_calibration_wrong_param_count.jsonl")).unwrap_err();
    let (_, line, message) = parse_error(&err);
    assert_eq!(line, 2);
    assert!(message.contains("needs 15 parameters, got 14"), "{message}");
}

#[test]
fn truncated_device_json_reports_serde_line() {
    let err = read_device_calibration(&fixture("device_calibration_truncated.json")).unwrap_err();
    let (_, line, message) = parse_error(&err);
    let lines = std::fs::read_to_string(fixture("device_calibration_truncated.json")).unwrap().lines().count();
    assert!(line >= lines, "{line} vs {lines}");
    assert!(message.contains("invalid JSON"), "{message}");
}

#[test]
fn device_json_unknown_model_points_at_the_camera_entry() {
    let path = fixture("device_calibration_unknown_model.json");
    let err = read_device_calibration(&path).unwrap_err();
    let (_, line, record, cause) = in_record(&err);
    assert_eq!(record, "CameraCalibrations[3] (camera-et-left)");
    assert!(matches!(cause, GeometryError::UnknownModel(name) if name == "DoubleSphere"), "{cause:?}");
    let text = std::fs::read_to_string(&path).unwrap();
    let expected = text.lines().position(|l| l.contains("\"Label\": \"camera-et-left\"")).unwrap() + 1;
    assert_eq!(line, expected);
}
