//! `closed_loop_trajectory.csv` reader on fixture copies in the real layout, and one test per malformed copy.

use std::path::{Path, PathBuf};

use nalgebra::{Rotation3, UnitQuaternion, Vector3};
use trihands_geometry::GeometryError;
use trihands_geometry::calib::trajectory::ClosedLoopTrajectory;

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/geometry/calib").join(name)
}

fn parse_error(err: &GeometryError) -> (&Path, usize, &str) {
    match err {
        GeometryError::Parse { path, line, message } => (path, *line, message),
        other => panic!("expected Parse, got {other:?}"),
    }
}

#[test]
fn reads_the_real_layout() {
    let traj = ClosedLoopTrajectory::read(&fixture("closed_loop_trajectory.csv")).unwrap();
    assert_eq!(traj.len(), 20);
    assert_eq!(traj.time_range_us(), Some((4_813_000, 4_832_000)));
    let s = &traj.samples()[0];
    assert_eq!(s.utc_timestamp_ns, 1_683_577_463_217_785_000);
    assert_eq!(s.world_from_device.translation.vector, Vector3::new(0.412, -0.188, 1.537));
    assert_eq!(traj.samples()[7].quality_score, 0.873);
    // The fixture's device turns about the world z axis: world_from_device = Rz(0.35 + 0.8 t)·Rx(−0.25).
    for (i, s) in traj.samples().iter().enumerate() {
        let yaw = 0.35 + 0.8 * i as f64 * 1e-3;
        let expected = UnitQuaternion::from_rotation_matrix(&Rotation3::from_euler_angles(-0.25, 0.0, yaw));
        assert!(s.world_from_device.rotation.angle_to(&expected) < 1e-8, "sample {i}");
    }
}

#[test]
fn nearest_sample_lookup() {
    let traj = ClosedLoopTrajectory::read(&fixture("closed_loop_trajectory.csv")).unwrap();
    assert_eq!(traj.nearest(4_813_499).unwrap().tracking_timestamp_us, 4_813_000);
    assert_eq!(traj.nearest(4_813_500).unwrap().tracking_timestamp_us, 4_813_000, "tie → earlier");
    assert_eq!(traj.nearest(4_813_501).unwrap().tracking_timestamp_us, 4_814_000);
    assert_eq!(traj.nearest(0).unwrap().tracking_timestamp_us, 4_813_000);
    assert_eq!(traj.nearest(9_000_000).unwrap().tracking_timestamp_us, 4_832_000);
    assert!(traj.nearest_within(9_000_000, 1_000).is_none());
    assert_eq!(traj.world_from_device_at(4_820_100), Some(traj.samples()[7].world_from_device));
}

#[test]
fn newer_files_with_ecef_columns() {
    let ecef = ClosedLoopTrajectory::read(&fixture("closed_loop_trajectory_ecef.csv")).unwrap();
    let plain = ClosedLoopTrajectory::read(&fixture("closed_loop_trajectory.csv")).unwrap();
    assert_eq!(ecef.samples(), &plain.samples()[..6]);
}

#[test]
fn rows_going_back_in_time_are_rejected() {
    let err = ClosedLoopTrajectory::read(&fixture("closed_loop_trajectory_unsorted.csv")).unwrap_err();
    let (path, line, message) = parse_error(&err);
    assert!(path.ends_with("closed_loop_trajectory_unsorted.csv"));
    assert_eq!(line, 7);
    assert!(message.contains("non-decreasing") && message.contains("line 6"), "{message}");
}

#[test]
fn missing_column_is_reported_on_the_header_line() {
    let err = ClosedLoopTrajectory::read(&fixture("closed_loop_trajectory_missing_column.csv")).unwrap_err();
    let (_, line, message) = parse_error(&err);
    assert_eq!(line, 1);
    assert!(message.contains("qw_world_device"), "{message}");
}

#[test]
fn non_unit_quaternion_is_typed() {
    let err = ClosedLoopTrajectory::read(&fixture("closed_loop_trajectory_non_unit_quaternion.csv")).unwrap_err();
    match &err {
        GeometryError::InRecord { line, record, error, .. } => {
            assert_eq!((*line, record.as_str()), (11, "tracking_timestamp_us 4822000"));
            assert!(matches!(**error, GeometryError::NonUnitQuaternion { .. }), "{error:?}");
        }
        other => panic!("expected InRecord, got {other:?}"),
    }
    assert!(err.to_string().contains("closed_loop_trajectory_non_unit_quaternion.csv:11:"), "{err}");
}

#[test]
fn bad_number_names_the_column() {
    let err = ClosedLoopTrajectory::read(&fixture("closed_loop_trajectory_bad_number.csv")).unwrap_err();
    let (_, line, message) = parse_error(&err);
    assert_eq!(line, 14);
    assert!(message.contains("ty_world_device") && message.contains("-0.18x"), "{message}");
}
