//! The core API of trihands-geometry, used as a downstream project would (default features off).

use nalgebra::{Point3, Translation3, UnitQuaternion, Vector3};
use trihands_downstream_check::{matched_depth, pixel_of, slam_like_fisheye};
use trihands_geometry::calib::fit_to_image_size;
use trihands_geometry::rotation::{quat_from_xyzw, rotation_from_6d, rotation_to_6d};
use trihands_geometry::transform::{se3_exp, se3_log};
use trihands_geometry::{AnyCamera, CameraModel, ImageSize, Pinhole, Pose};

#[test]
fn a_point_ahead_projects_and_unprojects() {
    let camera = slam_like_fisheye().unwrap();
    let world_from_camera = Pose::from_parts(Translation3::new(0.0, 0.0, 1.5), UnitQuaternion::identity());
    let point = Point3::new(0.2, -0.1, 3.0);
    let [u, v] = pixel_of(&camera, &world_from_camera, &point).unwrap();
    let ray = camera.unproject(&nalgebra::Vector2::new(u, v)).unwrap();
    let in_camera = world_from_camera.inverse() * point;
    assert!((ray * in_camera.z - in_camera.coords).norm() < 1e-6);
    // Behind the camera: nothing.
    assert_eq!(pixel_of(&camera, &world_from_camera, &Point3::new(0.0, 0.0, 0.0)), None);
}

#[test]
fn rotations_and_poses_round_trip() {
    let q = quat_from_xyzw([0.0, 0.0, 0.0, 1.0]).unwrap();
    let rotation = q.to_rotation_matrix() * nalgebra::Rotation3::new(Vector3::new(0.3, 0.2, -0.1));
    assert!(rotation_from_6d(&rotation_to_6d(&rotation)).unwrap().angle_to(&rotation) < 1e-12);
    let pose = se3_exp(&nalgebra::Vector6::new(0.1, 0.2, 0.3, 0.4, -0.2, 0.1));
    assert!((se3_log(&pose) - nalgebra::Vector6::new(0.1, 0.2, 0.3, 0.4, -0.2, 0.1)).norm() < 1e-12);
}

#[test]
fn extent_matching_and_camera_fitting_are_in_the_core() {
    let human = Pinhole::centered(300.0, 300.0, ImageSize::new(448, 448)).unwrap();
    let robot = Pinhole::centered(627.0, 627.0, ImageSize::new(1280, 720)).unwrap();
    let z = matched_depth(0.5, &human, &robot);
    assert!((z - 0.5 * (448.0 / 300.0) * (627.0 / 720.0)).abs() < 1e-12);
    let half = fit_to_image_size(&AnyCamera::from(human), ImageSize::new(224, 224)).unwrap();
    assert_eq!(half.image_size(), ImageSize::new(224, 224));
}
