//! Forward pass against smplx 0.1.28 on the synthetic model (fixtures/mano/golden_forward.json).

use nalgebra::Vector3;
use serde::Deserialize;
use trihands_mano::{HandPose, ManoModel, ManoParams};

const MODEL: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../fixtures/mano/synthetic_mano_right.npz");
const GOLDEN: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../fixtures/mano/golden_forward.json");
/// smplx rounds the model arrays through float32; the difference is ~1e-8 m, far inside this.
const TOL: f64 = 1e-6;

#[derive(Deserialize)]
struct Case {
    hand_pose_kind: String,
    flat_hand_mean: bool,
    global_orient: [f64; 3],
    hand_pose: Vec<f64>,
    betas: [f64; 10],
    transl: [f64; 3],
    joints: Vec<[f64; 3]>,
    keypoints: Vec<[f64; 3]>,
    vertex_ids: Vec<usize>,
    vertices: Vec<[f64; 3]>,
    joint_frames: Vec<[[f64; 4]; 4]>,
}

#[derive(Deserialize)]
struct Golden {
    fingertip_vertices: Vec<usize>,
    cases: Vec<Case>,
}

fn params(c: &Case) -> ManoParams {
    ManoParams {
        global_orient: Vector3::from(c.global_orient),
        hand_pose: if c.hand_pose_kind == "pca" {
            HandPose::Pca(c.hand_pose.clone())
        } else {
            HandPose::AxisAngle(c.hand_pose.clone())
        },
        betas: c.betas,
        transl: Vector3::from(c.transl),
        flat_hand_mean: c.flat_hand_mean,
    }
}

fn dist(a: &Vector3<f64>, b: &[f64; 3]) -> f64 {
    (a - Vector3::from(*b)).norm()
}

#[test]
fn forward_matches_smplx_on_48_parameter_sets() {
    let model = ManoModel::load(MODEL).unwrap();
    let golden: Golden = serde_json::from_str(&std::fs::read_to_string(GOLDEN).unwrap()).unwrap();
    assert_eq!(golden.fingertip_vertices, trihands_mano::model::FINGERTIP_VERTICES.to_vec());
    assert!(golden.cases.len() >= 40);
    let (mut kinds, mut flats) = (std::collections::BTreeSet::new(), std::collections::BTreeSet::new());
    let mut worst = 0.0f64;
    for (i, c) in golden.cases.iter().enumerate() {
        kinds.insert(format!("{}{}", c.hand_pose_kind, c.hand_pose.len()));
        flats.insert(c.flat_hand_mean);
        let p = params(c);
        let out = model.forward(&p).unwrap();
        for (j, g) in c.joints.iter().enumerate() {
            worst = worst.max(dist(&out.joints[j], g));
        }
        for (k, g) in c.keypoints.iter().enumerate() {
            worst = worst.max(dist(&out.keypoints[k], g));
        }
        for (&v, g) in c.vertex_ids.iter().zip(&c.vertices) {
            worst = worst.max(dist(&out.vertices[v], g));
        }
        let kp = model.forward_keypoints(&p).unwrap();
        for (a, b) in kp.iter().zip(out.keypoints.iter()) {
            assert!((a - b).norm() < 1e-12, "case {i}: keypoint-only forward differs");
        }
        let frames = model.joint_frames(&p).unwrap();
        for (j, g) in c.joint_frames.iter().enumerate() {
            let m = out.joint_frames[j].to_homogeneous();
            let m2 = frames[j].to_homogeneous();
            for r in 0..4 {
                for col in 0..4 {
                    let e = (m[(r, col)] - g[r][col]).abs();
                    assert!(e < TOL, "case {i} joint {j} frame ({r},{col}): {} vs {}", m[(r, col)], g[r][col]);
                    assert!((m2[(r, col)] - m[(r, col)]).abs() < 1e-12);
                }
            }
        }
        assert!(worst < TOL, "case {i}: max error {worst:e} m");
    }
    assert_eq!(kinds.len(), 4, "axis-angle and PCA 6/12/45 all covered: {kinds:?}");
    assert_eq!(flats.len(), 2, "flat_hand_mean both ways");
    eprintln!("worst position error vs smplx: {worst:e} m");
}

#[test]
fn flat_hand_mean_conversion_preserves_the_hand() {
    let model = ManoModel::load(MODEL).unwrap();
    let golden: Golden = serde_json::from_str(&std::fs::read_to_string(GOLDEN).unwrap()).unwrap();
    for c in golden.cases.iter().take(12) {
        let p = params(c);
        let base = model.forward_keypoints(&p).unwrap();
        for flat in [true, false] {
            let q = p.to_axis_angle(&model, flat).unwrap();
            assert_eq!(q.flat_hand_mean, flat);
            let kp = model.forward_keypoints(&q).unwrap();
            for (a, b) in kp.iter().zip(base.iter()) {
                assert!((a - b).norm() < 1e-12);
            }
        }
    }
    // The two conventions differ by exactly hands_mean.
    let flat = ManoParams::rest();
    let mean = ManoParams { flat_hand_mean: false, ..ManoParams::rest() };
    let a = flat.full_hand_pose(&model).unwrap();
    let b = mean.full_hand_pose(&model).unwrap();
    assert!(a.iter().all(|x| *x == 0.0));
    assert_eq!(b.to_vec(), model.hands_mean.to_vec());
}

#[test]
fn rest_pose_frames_are_identity_and_bad_params_are_errors() {
    let model = ManoModel::load(MODEL).unwrap();
    let out = model.forward(&ManoParams::rest()).unwrap();
    for f in &out.joint_frames {
        assert!((f.rotation.to_rotation_matrix().into_inner() - nalgebra::Matrix3::identity()).norm() < 1e-15);
    }
    // The wrist sits near (0.084, 0.004, 0.006) m in the synthetic model.
    assert!((out.joints[0] - Vector3::new(0.084, 0.004, 0.006)).norm() < 0.01);
    let bad = ManoParams { hand_pose: HandPose::AxisAngle(vec![0.0; 44]), ..ManoParams::rest() };
    assert!(model.forward(&bad).is_err());
    let bad = ManoParams { hand_pose: HandPose::Pca(vec![0.0; 46]), ..ManoParams::rest() };
    assert!(model.forward(&bad).is_err());
    let bad = ManoParams { global_orient: Vector3::new(f64::NAN, 0.0, 0.0), ..ManoParams::rest() };
    assert!(model.forward_keypoints(&bad).is_err());
}
