//! Hand-eye calibration against OpenCV's `cv2.calibrateHandEye` (fixtures/robot/hand_eye_golden.json,
//! from gen_hand_eye_golden.py), and exact recovery of X from noise-free data (property test).

use nalgebra::{Matrix3, Quaternion, Translation3, Unit, UnitQuaternion, Vector3};
use proptest::prelude::*;
use serde::Deserialize;
use trihands_geometry::Pose;
use trihands_robot::hand_eye::*;

#[derive(Deserialize)]
struct Golden {
    sets: Vec<Set>,
}

#[derive(Deserialize)]
struct JsonPose {
    translation: [f64; 3],
    rotation_xyzw: [f64; 4],
}

impl JsonPose {
    fn pose(&self) -> Pose {
        let [x, y, z, w] = self.rotation_xyzw;
        let [tx, ty, tz] = self.translation;
        Pose::from_parts(Translation3::new(tx, ty, tz), UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z)))
    }
}

#[derive(Deserialize)]
struct JsonPair {
    base_from_gripper: JsonPose,
    camera_from_target: JsonPose,
}

#[derive(Deserialize)]
struct Solution {
    rotation: [[f64; 3]; 3],
    translation: [f64; 3],
}

#[derive(Deserialize)]
struct Truth {
    x: JsonPose,
    fixed: JsonPose,
}

#[derive(Deserialize)]
struct OpenCv {
    tsai: Solution,
    park: Solution,
}

#[derive(Deserialize)]
struct Set {
    name: String,
    mode: String,
    pairs: Vec<JsonPair>,
    truth: Truth,
    opencv: OpenCv,
}

fn golden() -> Golden {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../fixtures/robot/hand_eye_golden.json");
    serde_json::from_str(&std::fs::read_to_string(path).expect("hand_eye_golden.json")).expect("parse")
}

/// Largest difference in rotation-matrix entries and in translation (m).
fn diff(p: &Pose, r: &Matrix3<f64>, t: &Vector3<f64>) -> (f64, f64) {
    let ours = p.rotation.to_rotation_matrix().into_inner();
    ((ours - r).amax(), (p.translation.vector - t).amax())
}

#[test]
fn results_equal_opencv_on_every_golden_set() {
    let g = golden();
    assert!(g.sets.len() >= 6);
    let mut noisy_sets = 0;
    for set in &g.sets {
        let mode = match set.mode.as_str() {
            "eye_in_hand" => HandEyeMode::EyeInHand,
            "eye_to_hand" => HandEyeMode::EyeToHand,
            other => panic!("mode {other}"),
        };
        let pairs: Vec<HandEyePair> = set
            .pairs
            .iter()
            .map(|p| HandEyePair {
                base_from_gripper: p.base_from_gripper.pose(),
                camera_from_target: p.camera_from_target.pose(),
            })
            .collect();
        let exact = set.name.ends_with("_exact");
        noisy_sets += usize::from(!exact);
        for (method, cv) in [(HandEyeMethod::Tsai, &set.opencv.tsai), (HandEyeMethod::Park, &set.opencv.park)] {
            let ours = calibrate_hand_eye(&pairs, mode, method).unwrap_or_else(|e| panic!("{}: {e}", set.name));
            let r = Matrix3::from_fn(|i, j| cv.rotation[i][j]);
            let (dr, dt) = diff(&ours.x, &r, &Vector3::from(cv.translation));
            // Acceptance is 1e-6; the solvers follow OpenCV step for step and agree to ~1e-14.
            assert!(dr < 1e-9 && dt < 1e-9, "{} {method:?}: rotation {dr:e}, translation {dt:e} from OpenCV", set.name);
            let truth = set.truth.x.pose();
            let truth_r = truth.rotation.to_rotation_matrix().into_inner();
            let (tr, tt) = diff(&ours.x, &truth_r, &truth.translation.vector);
            let fixed = (ours.fixed.to_homogeneous() - set.truth.fixed.pose().to_homogeneous()).amax();
            if exact {
                assert!(tr < 1e-9 && tt < 1e-9 && fixed < 1e-9, "{} {method:?}: {tr:e} {tt:e} {fixed:e}", set.name);
                assert!(ours.rms_rotation_rad < 1e-9 && ours.rms_translation_m < 1e-9);
            } else {
                // Noise of a few mm / mrad: X is close to the truth but not equal, and the residuals say so.
                assert!(tr < 0.02 && tt < 0.01, "{} {method:?}: {tr} {tt}", set.name);
                assert!(ours.rms_rotation_rad > 1e-5 && ours.rms_translation_m > 1e-5, "{}", set.name);
                assert!(ours.rms_rotation_rad < 0.05 && ours.rms_translation_m < 0.02, "{}", set.name);
            }
            assert_eq!(ours.residuals.len(), pairs.len());
        }
    }
    assert!(noisy_sets >= 3);
}

fn unit_axis() -> impl Strategy<Value = Unit<Vector3<f64>>> {
    (-1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0)
        .prop_filter("not too short", |(x, y, z)| (x * x + y * y + z * z).sqrt() > 0.3)
        .prop_map(|(x, y, z)| Unit::new_normalize(Vector3::new(x, y, z)))
}

fn pose(max_angle: f64, max_t: f64) -> impl Strategy<Value = Pose> {
    (unit_axis(), 0.0..max_angle, -max_t..max_t, -max_t..max_t, -max_t..max_t).prop_map(|(axis, angle, x, y, z)| {
        Pose::from_parts(Translation3::new(x, y, z), UnitQuaternion::from_axis_angle(&axis, angle))
    })
}

fn gripper_poses() -> impl Strategy<Value = Vec<Pose>> {
    // Rotations of 0.2–1.0 rad about random axes around a nominal downward-looking pose.
    proptest::collection::vec(
        (unit_axis(), 0.2f64..1.0, pose(0.0001, 0.1)).prop_map(|(axis, angle, offset)| {
            let nominal = Pose::from_parts(
                Translation3::new(0.3, 0.0, 0.3),
                UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 2.8),
            );
            offset * nominal * Pose::from_parts(Translation3::identity(), UnitQuaternion::from_axis_angle(&axis, angle))
        }),
        3..10,
    )
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn exact_data_recovers_x(
        grippers in gripper_poses(),
        x in pose(3.0, 0.5),
        fixed in pose(3.0, 0.5),
        eye_in_hand in any::<bool>(),
    ) {
        let mode = if eye_in_hand { HandEyeMode::EyeInHand } else { HandEyeMode::EyeToHand };
        let pairs: Vec<HandEyePair> = grippers
            .iter()
            .map(|g| HandEyePair {
                base_from_gripper: *g,
                // eye-in-hand: X = gripper_from_camera, fixed = base_from_target;
                // eye-to-hand: X = base_from_camera, fixed = gripper_from_target.
                camera_from_target: match mode {
                    HandEyeMode::EyeInHand => x.inverse() * g.inverse() * fixed,
                    HandEyeMode::EyeToHand => x.inverse() * g * fixed,
                },
            })
            .collect();
        // Park–Martin uses every motion: only degenerate draws are skipped. Tsai–Lenz may also lack motions
        // in its 17°–116° range.
        // Near-parallel rotation axes make AX = XB ill-conditioned: an exact answer is then only as exact as
        // the conditioning allows (a draw with axes 3° apart missed 1e-9 by 2 %). The property is stated for
        // motions whose axes spread at least 20°, as a calibration should be recorded.
        let park = calibrate_hand_eye(&pairs, mode, HandEyeMethod::Park);
        prop_assume!(matches!(&park, Ok(c) if c.axis_spread_rad >= 20f64.to_radians()));
        for method in [HandEyeMethod::Tsai, HandEyeMethod::Park] {
            match calibrate_hand_eye(&pairs, mode, method) {
                Err(HandEyeError::TooFewInformativeMotions { .. } | HandEyeError::DegenerateMotion { .. })
                    if method == HandEyeMethod::Tsai => {}
                Err(e) => prop_assert!(false, "{method:?}: {e}"),
                Ok(cal) => {
                    let dx = (cal.x.to_homogeneous() - x.to_homogeneous()).amax();
                    let df = (cal.fixed.to_homogeneous() - fixed.to_homogeneous()).amax();
                    prop_assert!(dx < 1e-9, "{method:?} {mode:?}: X off by {dx:e}");
                    prop_assert!(df < 1e-9, "{method:?} {mode:?}: fixed off by {df:e}");
                    prop_assert!(cal.rms_translation_m < 1e-9 && cal.rms_rotation_rad < 1e-9);
                }
            }
        }
    }
}
