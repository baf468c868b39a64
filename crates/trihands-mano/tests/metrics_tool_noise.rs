//! Metrics (worked examples + PA invariance), the tool frame and the noise model.

use nalgebra::{Rotation3, Vector3};
use proptest::prelude::*;
use trihands_mano::metrics::{mpjpe, pa_mpjpe, umeyama, w_mpjpe, wa_mpjpe};
use trihands_mano::noise::NoiseModel;
use trihands_mano::tool::{MANO_TO_TCP, MIDDLE_PROXIMAL_JOINT, mano_to_tcp, tcp_pose, tcp_poses};
use trihands_mano::{ManoModel, ManoParams};

const MODEL: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../fixtures/mano/synthetic_mano_right.npz");

fn v(x: f64, y: f64, z: f64) -> Vector3<f64> {
    Vector3::new(x, y, z)
}

#[test]
fn mpjpe_worked_example() {
    let gt = [v(0.0, 0.0, 0.0), v(1.0, 0.0, 0.0)];
    let pred = [v(1.0, 1.0, 1.0), v(2.0, 1.0, 2.0)];
    // Root-aligned: pred − (1,1,1) = [(0,0,0), (1,0,1)] → errors 0 and 1.
    assert!((mpjpe(&pred, &gt, 0, None).unwrap() - 0.5).abs() < 1e-12);
    // The second joint masked out → only the root, error 0.
    assert!(mpjpe(&pred, &gt, 0, Some(&[true, false])).unwrap().abs() < 1e-12);
    assert!(mpjpe(&pred, &gt[..1], 0, None).is_err());
}

#[test]
fn pa_mpjpe_worked_example() {
    let gt = [v(-1.0, 0.0, 0.0), v(1.0, 0.0, 0.0), v(0.0, 1.0, 0.0), v(0.0, -1.0, 0.0)];
    let pred = [v(-1.0, 0.0, 0.0), v(1.0, 0.0, 0.0), v(0.0, 2.0, 0.0), v(0.0, -2.0, 0.0)];
    // Best scale 6/10, no rotation: aligned (∓0.6,0,0), (0,±1.2,0) → errors 0.4, 0.4, 0.2, 0.2 → 0.3.
    assert!((pa_mpjpe(&pred, &gt, None).unwrap() - 0.3).abs() < 1e-12);
    let sim = umeyama(&pred, &gt, true).unwrap();
    assert!((sim.scale - 0.6).abs() < 1e-12);
}

#[test]
fn world_metrics_worked_example() {
    let gt: Vec<Vec<Vector3<f64>>> =
        (0..3).map(|f| vec![v(0.0, f as f64, 0.0), v(1.0, f as f64, 0.0), v(0.0, f as f64, 1.0)]).collect();
    let rot = Rotation3::from_scaled_axis(v(0.1, -0.4, 0.3));
    let t = v(2.0, -1.0, 0.5);
    let mut pred: Vec<Vec<Vector3<f64>>> = gt.iter().map(|f| f.iter().map(|p| rot * p + t).collect()).collect();
    // Frame 2 drifts by 0.3 along z: the first-two-frames rigid alignment is exact, so W-MPJPE = 0.3 · 3/9.
    for p in &mut pred[2] {
        *p += v(0.0, 0.0, 0.3);
    }
    let w = w_mpjpe(&pred, &gt, 100).unwrap();
    assert!((w - 0.1).abs() < 1e-9, "{w}");
    let wa = wa_mpjpe(&pred, &gt, 100).unwrap();
    assert!(wa > 0.0 && wa < w, "{wa}");
    // A whole-sequence similarity is removed completely by WA-MPJPE.
    let scaled: Vec<Vec<Vector3<f64>>> = gt.iter().map(|f| f.iter().map(|p| 2.0 * (rot * p) + t).collect()).collect();
    assert!(wa_mpjpe(&scaled, &gt, 100).unwrap() < 1e-9);
    // One frame: WA-MPJPE is PA-MPJPE of that frame (0.3 in the PA example).
    let g1 = vec![vec![v(-1.0, 0.0, 0.0), v(1.0, 0.0, 0.0), v(0.0, 1.0, 0.0), v(0.0, -1.0, 0.0)]];
    let p1 = vec![vec![v(-1.0, 0.0, 0.0), v(1.0, 0.0, 0.0), v(0.0, 2.0, 0.0), v(0.0, -2.0, 0.0)]];
    assert!((wa_mpjpe(&p1, &g1, 100).unwrap() - 0.3).abs() < 1e-12);
    // Segments: with segment = 2 the drifting frame is aligned on its own.
    assert!(w_mpjpe(&pred, &gt, 2).unwrap() < 1e-9);
    assert!(w_mpjpe(&pred, &gt, 1).is_err());
}

fn arb_points() -> impl Strategy<Value = Vec<Vector3<f64>>> {
    prop::collection::vec((-0.2f64..0.2, -0.2f64..0.2, -0.2f64..0.2).prop_map(|(x, y, z)| v(x, y, z)), 21)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]
    #[test]
    fn pa_mpjpe_is_invariant_to_a_similarity_of_the_prediction(
        pred in arb_points(), gt in arb_points(),
        axis in (-3.0f64..3.0, -3.0f64..3.0, -3.0f64..3.0),
        scale in 0.2f64..5.0,
        t in (-2.0f64..2.0, -2.0f64..2.0, -2.0f64..2.0),
    ) {
        let rot = Rotation3::from_scaled_axis(v(axis.0, axis.1, axis.2));
        let moved: Vec<Vector3<f64>> = pred.iter().map(|p| scale * (rot * p) + v(t.0, t.1, t.2)).collect();
        let a = pa_mpjpe(&pred, &gt, None).unwrap();
        let b = pa_mpjpe(&moved, &gt, None).unwrap();
        prop_assert!((a - b).abs() < 1e-9, "{} vs {}", a, b);
    }
}

#[test]
fn tool_frame_follows_the_middle_mcp() {
    let model = ManoModel::load(MODEL).unwrap();
    let rest = ManoParams::rest();
    let out = model.forward(&rest).unwrap();
    let tcp = tcp_pose(&model, &rest, &mano_to_tcp()).unwrap();
    // Origin at middle1, rotation = the fixed matrix at rest (joint frames are identity there).
    assert!((tcp.translation.vector - out.joints[MIDDLE_PROXIMAL_JOINT]).norm() < 1e-15);
    let r = tcp.rotation.to_rotation_matrix().into_inner();
    for i in 0..3 {
        for j in 0..3 {
            assert!((r[(i, j)] - MANO_TO_TCP[i][j]).abs() < 1e-12);
        }
    }
    assert!((r.determinant() - 1.0).abs() < 1e-12);
    // z_tcp points from the middle MCP toward the middle fingertip (within ~25°); x_tcp out of the palm (−y).
    let to_tip = (out.keypoints[18] - out.joints[MIDDLE_PROXIMAL_JOINT]).normalize();
    assert!(to_tip.dot(&r.column(2).into_owned()) > 0.9);
    assert!(r.column(0).into_owned().dot(&v(0.0, -1.0, 0.0)) > 0.99);
    // A posed sequence: the TCP is G_4 · R_fixed, in the parameters' (camera) frame.
    let seq: Vec<ManoParams> = (0..5)
        .map(|i| ManoParams {
            global_orient: v(0.1 * i as f64, 0.3, -0.2),
            transl: v(0.0, 0.1, 0.5 + 0.01 * i as f64),
            ..ManoParams::rest()
        })
        .collect();
    let poses = tcp_poses(&model, &seq).unwrap();
    assert_eq!(poses.len(), 5);
    for (p, s) in poses.iter().zip(&seq) {
        let g = model.joint_frames(s).unwrap()[MIDDLE_PROXIMAL_JOINT];
        let expect = g.rotation.to_rotation_matrix().into_inner() * mano_to_tcp().into_inner();
        assert!((p.rotation.to_rotation_matrix().into_inner() - expect).norm() < 1e-12);
        assert!((p.translation.vector - g.translation.vector).norm() < 1e-15);
    }
}

#[test]
#[allow(clippy::needless_range_loop)]
fn noise_model_fits_and_injects_reproducibly() {
    let sig: Vec<f64> = (0..21).map(|j| 0.001 + 0.0005 * j as f64).collect();
    let reference: Vec<Vec<Option<Vector3<f64>>>> =
        (0..4000).map(|f| (0..21).map(|j| Some(v(f as f64 * 1e-3, j as f64 * 1e-2, 0.5))).collect()).collect();
    let clean: Vec<Vec<Vector3<f64>>> =
        reference.iter().map(|f| f.iter().map(|p| p.unwrap_or_default()).collect()).collect();
    let truth = NoiseModel {
        mean: vec![v(0.002, 0.0, -0.001); 21],
        std: sig.iter().map(|s| Vector3::repeat(*s)).collect(),
        samples: vec![0; 21],
    };
    let mut noisy = clean.clone();
    truth.inject(&mut noisy, 1.0, 42, true).unwrap();
    let mut noisy_opt: Vec<Vec<Option<Vector3<f64>>>> =
        noisy.iter().map(|f| f.iter().map(|p| Some(*p)).collect()).collect();
    noisy_opt[0][3] = None; // a missing label is skipped
    let fitted = NoiseModel::fit(&noisy_opt, &reference).unwrap();
    assert_eq!(fitted.samples[3], 3999);
    for j in 0..21 {
        for a in 0..3 {
            assert!((fitted.std[j][a] / sig[j] - 1.0).abs() < 0.06, "joint {j}: {}", fitted.std[j][a]);
            assert!((fitted.mean[j][a] - truth.mean[j][a]).abs() < 4.0 * sig[j] / 60.0);
        }
    }
    // Seeded: same seed, same noise; k scales the standard deviation.
    let (mut a, mut b, mut c) = (clean.clone(), clean.clone(), clean.clone());
    fitted.inject(&mut a, 2.0, 7, false).unwrap();
    fitted.inject(&mut b, 2.0, 7, false).unwrap();
    fitted.inject(&mut c, 2.0, 8, false).unwrap();
    assert_eq!(a, b);
    assert_ne!(a, c);
    let a_opt: Vec<Vec<Option<Vector3<f64>>>> = a.iter().map(|f| f.iter().map(|p| Some(*p)).collect()).collect();
    let refit = NoiseModel::fit(&a_opt, &reference).unwrap();
    assert!((refit.std[10][1] / fitted.std[10][1] - 2.0).abs() < 0.15);
    assert!(refit.mean[10].norm() < 3e-4);
    assert!(fitted.inject(&mut a, -1.0, 0, false).is_err());
    assert!(NoiseModel::fit(&noisy_opt[..1], &reference[..1]).is_err());
}
