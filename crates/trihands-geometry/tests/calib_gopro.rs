//! `gopro_calibs.csv` reader on fixture copies in the real layout, and one test per malformed copy.

use std::path::{Path, PathBuf};

use nalgebra::{Point3, UnitQuaternion, Vector3};
use trihands_geometry::calib::central_field_of_view;
use trihands_geometry::calib::gopro::{GoProCalibration, read_gopro_calibs};
use trihands_geometry::{CameraModel, GeometryError, ImageSize};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/geometry/calib").join(name)
}

fn read(name: &str) -> Vec<GoProCalibration> {
    read_gopro_calibs(&fixture(name)).unwrap_or_else(|e| panic!("{name}: {e}"))
}

/// The file, line and typed cause of an `InRecord` error.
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

#[test]
fn reads_the_real_layout() {
    let cams = read("gopro_calibs.csv");
    assert_eq!(cams.len(), 4);
    let c = &cams[0];
    assert_eq!(c.cam_uid, "cam01");
    assert_eq!(c.graph_uid, "40084458-f219-16ca-0c3c-8bd94ee06e6c");
    assert_eq!(c.camera.focal(), (1761.275757, 1761.275757));
    assert_eq!(c.camera.principal_point(), (1920.0, 1080.0));
    assert_eq!(c.camera.distortion(), [0.036902, 0.057131, -0.057154, 0.018458]);
    assert_eq!(c.camera.image_size(), ImageSize::new(3840, 2160));
    assert_eq!((c.start_frame, c.end_frame, c.quality), (None, None, Some(1)));
    assert!(c.is_good() && c.covers_frame(0) && c.covers_frame(1_000_000));
    assert_eq!(c.world_from_camera.translation.vector, Vector3::new(1.691723, 0.545741, -0.116511));
    // qx,qy,qz,qw order in the file.
    let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(0.346871, -0.437056, -0.661141, 0.501553));
    assert!(c.world_from_camera.rotation.angle_to(&q) < 1e-12);

    assert_eq!((cams[1].start_frame, cams[1].end_frame), (Some(0), Some(17999)));
    assert!(cams[1].covers_frame(17999) && !cams[1].covers_frame(18000));
    assert_eq!(cams[2].quality, Some(0));
    assert!(!cams[2].is_good() && cams[2].is_marked_not_good());
    assert_eq!(cams[3].quality, Some(-1), "an explicit unknown is kept as written");
    assert!(!cams[3].is_good() && cams[3].is_marked_not_good());
    assert_eq!(cams[3].camera.image_size(), ImageSize::new(2160, 3840), "portrait camera");
}

#[test]
fn poses_are_world_from_camera() {
    // cam02..cam04 were generated looking at (0, 0, 0.75): that point must project near their principal point.
    let target = Point3::new(0.0, 0.0, 0.75);
    for c in &read("gopro_calibs.csv")[1..] {
        let in_camera = c.camera_from_world() * target;
        assert!(in_camera.z > 0.0, "{}: target behind the camera", c.cam_uid);
        let px = c.camera.project(&in_camera.coords).unwrap();
        let (cx, cy) = c.camera.principal_point();
        assert!((px.x - cx).abs() < 0.5 && (px.y - cy).abs() < 0.5, "{}: {px}", c.cam_uid);
        // Upright mount: the world's up (z) points towards −v in the image.
        let up = c.camera_from_world().rotation * Vector3::z();
        assert!(up.y < -0.5, "{}: {up}", c.cam_uid);
    }
}

#[test]
fn real_row_spans_118_by_69_degrees() {
    let c = &read("gopro_calibs.csv")[0];
    let (h, v) = central_field_of_view(&c.camera);
    let (h, v) = (h.unwrap().to_degrees(), v.unwrap().to_degrees());
    assert!((h - 118.0).abs() < 1.0 && (v - 69.0).abs() < 1.0, "{h} x {v}");
}

#[test]
fn columns_are_matched_by_name() {
    let reordered = read("gopro_calibs_reordered.csv");
    let original = read("gopro_calibs.csv");
    assert_eq!(reordered.len(), 2);
    for (r, o) in reordered.iter().zip(&original) {
        // No quality column: not rated (not an explicit −1).
        assert_eq!(r.quality, None);
        assert!(!r.is_good() && !r.is_marked_not_good());
        assert_eq!(&GoProCalibration { quality: o.quality, ..r.clone() }, o);
    }
}

#[test]
fn projectaria_tools_test_layout_without_quality() {
    let cams = read("gopro_calibs_mps_test.csv");
    assert_eq!(cams.len(), 1);
    assert_eq!(cams[0].cam_uid, "cam01", "leading space trimmed");
    assert_eq!(cams[0].quality, None);
    assert!(!cams[0].is_marked_not_good());
    assert_eq!(cams[0].camera, read("gopro_calibs.csv")[0].camera);
}

#[test]
fn missing_column_is_reported_on_the_header_line() {
    let err = read_gopro_calibs(&fixture("gopro_calibs_missing_column.csv")).unwrap_err();
    let (path, line, message) = parse_error(&err);
    assert!(path.ends_with("gopro_calibs_missing_column.csv"));
    assert_eq!(line, 1);
    assert!(message.contains("qw_world_cam"), "{message}");
}

#[test]
fn unknown_model_names_file_line_and_camera() {
    let err = read_gopro_calibs(&fixture("gopro_calibs_unknown_model.csv")).unwrap_err();
    let (path, line, record, cause) = in_record(&err);
    assert!(path.ends_with("gopro_calibs_unknown_model.csv"));
    assert_eq!((line, record), (3, "cam_uid cam02"));
    assert!(matches!(cause, GeometryError::UnknownModel(name) if name == "OPENCV_PINHOLE"), "{cause:?}");
    let text = err.to_string();
    assert!(text.contains("gopro_calibs_unknown_model.csv:3:") && text.contains("OPENCV_PINHOLE"), "{text}");
}

#[test]
fn non_unit_quaternion_is_typed() {
    let err = read_gopro_calibs(&fixture("gopro_calibs_non_unit_quaternion.csv")).unwrap_err();
    let (_, line, record, cause) = in_record(&err);
    assert_eq!((line, record), (2, "cam_uid cam01"));
    assert!(matches!(cause, GeometryError::NonUnitQuaternion { .. }), "{cause:?}");
}

#[test]
fn bad_number_names_the_column() {
    let err = read_gopro_calibs(&fixture("gopro_calibs_bad_number.csv")).unwrap_err();
    let (_, line, message) = parse_error(&err);
    assert_eq!(line, 4);
    assert!(message.contains("intrinsics_0") && message.contains("1770.2o5"), "{message}");
}

#[test]
fn short_row_is_rejected() {
    let err = read_gopro_calibs(&fixture("gopro_calibs_short_row.csv")).unwrap_err();
    let (_, line, message) = parse_error(&err);
    assert_eq!(line, 4);
    assert!(message.contains("fields"), "{message}");
}

#[test]
fn frame_range_must_be_ordered() {
    let err = read_gopro_calibs(&fixture("gopro_calibs_bad_frames.csv")).unwrap_err();
    let (_, line, message) = parse_error(&err);
    assert_eq!(line, 5);
    assert!(message.contains("end_frame_idx"), "{message}");
}

#[test]
fn missing_file_is_an_io_error_naming_it() {
    let err = read_gopro_calibs(&fixture("no_such_gopro_calibs.csv")).unwrap_err();
    assert!(matches!(&err, GeometryError::Io { path, .. } if path.ends_with("no_such_gopro_calibs.csv")), "{err:?}");
}
