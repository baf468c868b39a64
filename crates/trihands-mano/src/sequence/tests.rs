use super::synthetic::{MotionSpec, smooth_motion};
use super::*;
use crate::ik::PoseSpace;
use crate::keypoints::NUM_KEYPOINTS;
use crate::metrics::{mean_acceleration, mean_joint_error, mpjpe, sequence_mean};
use crate::noise::NoiseModel;
use nalgebra::DMatrix;
use proptest::prelude::*;

const MODEL: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../fixtures/mano/synthetic_mano_right.npz");

/// All residuals of the sequence problem stacked: per-frame keypoints, pose priors, shape prior, smoothness.
fn stacked_residuals(
    solver: &SequenceSolver<'_>,
    linked: &[bool],
    state: &State,
    targets: &[IkTarget],
) -> DVector<f64> {
    let mut r = Vec::new();
    let mut work = Work::new(solver.eval.layout.n);
    for (u, t) in targets.iter().enumerate() {
        solver.frame_cost(state, u, t, &mut work);
        r.extend(work.res.iter());
    }
    let hand = solver.eval.layout.hand;
    for f in state.x.chunks(solver.m) {
        r.extend(f[3..3 + hand].iter().map(|a| solver.opts.pose_prior_weight.sqrt() * a));
    }
    if solver.opts.fit_shape {
        r.extend(state.betas.iter().map(|b| solver.opts.shape_prior_weight.sqrt() * b));
    }
    solver.smoothness(linked, state, |_, _, s| r.push(s));
    DVector::from_vec(r)
}

/// The stacked Jacobian built from the per-frame analytic keypoint Jacobians and the constant prior and
/// smoothness rows.
fn stacked_jacobian(solver: &SequenceSolver<'_>, linked: &[bool], state: &State, targets: &[IkTarget]) -> DMatrix<f64> {
    let (m, f) = (solver.m, targets.len());
    let nb = if solver.opts.fit_shape { NUM_BETAS } else { 0 };
    let rows = stacked_residuals(solver, linked, state, targets).len();
    let mut jac = DMatrix::zeros(rows, f * m + nb);
    let mut work = Work::new(solver.eval.layout.n);
    for (u, t) in targets.iter().enumerate() {
        let v = solver.frame_vector(state, u);
        let p = solver.eval.unpack(&v, &ManoParams::rest());
        solver.eval.evaluate(&v, &p, t, &mut work, true);
        let r0 = 3 * NUM_KEYPOINTS * u;
        jac.view_mut((r0, u * m), (3 * NUM_KEYPOINTS, m)).copy_from(&work.jac.columns(0, m));
        if nb > 0 {
            jac.view_mut((r0, f * m), (3 * NUM_KEYPOINTS, nb)).copy_from(&work.jac.columns(m, nb));
        }
    }
    let mut row = 3 * NUM_KEYPOINTS * f;
    let hand = solver.eval.layout.hand;
    for u in 0..f {
        for c in 3..3 + hand {
            jac[(row, u * m + c)] = solver.opts.pose_prior_weight.sqrt();
            row += 1;
        }
    }
    for l in 0..nb {
        jac[(row, f * m + l)] = solver.opts.shape_prior_weight.sqrt();
        row += 1;
    }
    solver.smoothness(linked, state, |u, c, _| {
        let sd = solver.smooth[c].sqrt();
        for (a, k) in [1.0, -2.0, 1.0].into_iter().enumerate() {
            jac[(row, (u + a) * m + c)] = sd * k;
        }
        row += 1;
    });
    jac
}

fn apply(state: &State, delta: &[f64], m: usize, frames: usize) -> State {
    let mut s = state.clone();
    for (x, d) in s.x.iter_mut().zip(delta) {
        *x += d;
    }
    for l in 0..delta.len() - frames * m {
        s.betas[l] += delta[frames * m + l];
    }
    s
}

/// The stacked Jacobian matches central finite differences, and the sparse normal equations assembled from it
/// are its `JᵀJ` and `Jᵀr` (every pose space, with and without a gap).
#[test]
fn jacobian_and_normal_equations_match_finite_differences() {
    let model = ManoModel::load(MODEL).unwrap();
    let truth = smooth_motion(&MotionSpec { frames: 7, seed: 4, ..MotionSpec::default() }).unwrap();
    let frames: Vec<u64> = vec![0, 1, 2, 3, 5, 6, 7];
    for (space, flat) in [(PoseSpace::AxisAngle, true), (PoseSpace::Pca(8), false)] {
        let ik = IkOptions { pose_space: space, flat_hand_mean: flat, pose_prior_weight: 1e-4, ..IkOptions::default() };
        let solver = SequenceSolver::new(&model, &ik, SequenceOptions::default()).unwrap();
        let mut targets: Vec<IkTarget> = truth
            .iter()
            .map(|p| {
                let mut kp = model.forward_keypoints(p).unwrap();
                kp[5].x += 0.01;
                IkTarget::new(kp)
            })
            .collect();
        targets[2].weights[7] = 0.0;
        targets[3].weights[0] = 2.5;
        let init: Vec<ManoParams> = truth.iter().map(|p| p.to_axis_angle(&model, flat).unwrap()).collect();
        let state = solver.initial_state(&init).unwrap();
        let f = frames.len();
        let linked: Vec<bool> = (0..f).map(|u| u + 2 < f && frames[u + 2] == frames[u] + 2).collect();
        assert_eq!(linked, [true, true, false, false, true, false, false]);
        let analytic = stacked_jacobian(&solver, &linked, &state, &targets);
        let n = analytic.ncols();
        let h = 1e-6;
        for col in 0..n {
            let mut d = vec![0.0; n];
            d[col] = h;
            let plus = stacked_residuals(&solver, &linked, &apply(&state, &d, solver.m, f), &targets);
            d[col] = -h;
            let minus = stacked_residuals(&solver, &linked, &apply(&state, &d, solver.m, f), &targets);
            let fd = (plus - minus) / (2.0 * h);
            let err = (fd - analytic.column(col)).amax();
            assert!(err < 1e-6, "{space:?} column {col}: error {err}");
        }
        let pattern = Pattern::new(solver.m, NUM_BETAS, &linked);
        let (values, grad, cost) = solver.linearise(&pattern, &linked, &state, &targets);
        let r = stacked_residuals(&solver, &linked, &state, &targets);
        let jtj = analytic.transpose() * &analytic;
        let dense = pattern.to_dense(&values);
        assert!((&dense - &jtj).amax() < 1e-9 * jtj.amax().max(1.0), "{space:?}: JᵀJ differs");
        let jtr = analytic.transpose() * &r;
        assert!((DVector::from_vec(grad) - jtr).amax() < 1e-12, "{space:?}: Jᵀr differs");
        assert!((cost - r.norm_squared()).abs() < 1e-12 * cost.max(1e-12), "{cost} vs {}", r.norm_squared());
        // Entries outside the pattern are structurally zero in JᵀJ.
        let mut outside = jtj.clone();
        for j in 0..n {
            for i in 0..n {
                if dense[(i, j)] != 0.0 {
                    outside[(i, j)] = 0.0;
                }
            }
        }
        assert_eq!(outside.amax(), 0.0, "{space:?}: JᵀJ has entries the pattern lacks");
    }
}

/// Keypoints of a parameter sequence, "MANO + tips" order.
fn keypoints(model: &ManoModel, params: &[ManoParams]) -> Vec<Vec<Vector3<f64>>> {
    params.iter().map(|p| model.forward_keypoints(p).unwrap().to_vec()).collect()
}

/// Mean acceleration over the runs of consecutive frames.
fn run_acceleration(frames: &[u64], kp: &[Vec<Vector3<f64>>]) -> f64 {
    let (mut sum, mut n, mut start) = (0.0, 0.0, 0);
    for i in 1..=frames.len() {
        if i == frames.len() || frames[i] != frames[i - 1] + 1 {
            if i - start >= 3 {
                let w = (i - start - 2) as f64;
                sum += mean_acceleration(&kp[start..i]).unwrap() * w;
                n += w;
            }
            start = i;
        }
    }
    sum / n
}

/// Acceptance (issue 20): on synthetic sequences with 5 mm keypoint noise, the sequence fit lowers the mean
/// joint acceleration ≥ 3× against the per-frame fit, with an MPJPE (against the ground truth) no worse.
#[test]
fn sequence_fit_smooths_noisy_sequences() {
    let model = ManoModel::load(MODEL).unwrap();
    let ik = IkOptions::default();
    let solver = SequenceSolver::new(&model, &ik, SequenceOptions::default()).unwrap();
    let noise = NoiseModel::isotropic(NUM_KEYPOINTS, 0.005);
    for seed in 0..3u64 {
        let truth = smooth_motion(&MotionSpec { frames: 90, seed, ..MotionSpec::default() }).unwrap();
        // The third sequence has a gap (frames 40..45 missing): two runs sharing β.
        let frames: Vec<u64> = (0..90u64).filter(|&f| seed != 2 || !(40..45).contains(&f)).collect();
        let truth: Vec<ManoParams> = frames.iter().map(|&f| truth[f as usize].clone()).collect();
        let gt = keypoints(&model, &truth);
        let mut noisy = gt.clone();
        noise.inject(&mut noisy, 1.0, 100 + seed, false).unwrap();
        let targets: Vec<IkTarget> = noisy.iter().map(|f| IkTarget::new(std::array::from_fn(|i| f[i]))).collect();
        let (_, sequence) = solver.fit_from_per_frame(&frames, &targets).unwrap();
        assert_eq!(sequence.report.runs, if seed == 2 { 2 } else { 1 });
        // The baseline: the per-frame IK on its own (its default options, β at the mean shape, run to
        // convergence from the rigid guess), not the sequence's short initialisation fits.
        let baseline = IkSolver::new(&model, IkOptions { fit_shape: false, ..ik.clone() }).unwrap();
        let starts: Vec<ManoParams> =
            targets.iter().map(|t| crate::ik::initial_guess(&model, t, true).unwrap()).collect();
        let per_frame = baseline.fit_batch(&targets, &starts).unwrap();
        // The per-frame fit again, this time given the true shape (an oracle baseline).
        let per_frame_solver = IkSolver::new(&model, ik.clone()).unwrap();
        let oracle_init: Vec<ManoParams> = targets
            .iter()
            .map(|t| ManoParams { betas: truth[0].betas, ..crate::ik::initial_guess(&model, t, true).unwrap() })
            .collect();
        let oracle = per_frame_solver.fit_batch(&targets, &oracle_init).unwrap();
        let kp_or = keypoints(&model, &oracle.iter().map(|f| f.params.clone()).collect::<Vec<_>>());
        let pf: Vec<ManoParams> = per_frame.iter().map(|f| f.params.clone()).collect();
        let sq: Vec<ManoParams> = sequence.frames.iter().map(|f| f.params.clone()).collect();
        let (kp_pf, kp_sq) = (keypoints(&model, &pf), keypoints(&model, &sq));
        let acc = |kp: &[Vec<Vector3<f64>>]| run_acceleration(&frames, kp);
        let (acc_gt, acc_pf, acc_sq) = (acc(&gt), acc(&kp_pf), acc(&kp_sq));
        let mp = |kp: &[Vec<Vector3<f64>>]| sequence_mean(kp, &gt, |p, g| mpjpe(p, g, 0, None)).unwrap();
        let err = |kp: &[Vec<Vector3<f64>>]| sequence_mean(kp, &gt, |p, g| mean_joint_error(p, g, None)).unwrap();
        let ratio = acc_pf / acc_sq;
        eprintln!(
            "seed {seed}: acceleration gt {:.3} / per-frame {:.3} / sequence {:.3} mm/frame² (ratio {ratio:.2}); \
             MPJPE per-frame {:.3} / sequence {:.3} mm; joint error {:.3} / {:.3} mm; {:?}",
            acc_gt * 1e3,
            acc_pf * 1e3,
            acc_sq * 1e3,
            mp(&kp_pf) * 1e3,
            mp(&kp_sq) * 1e3,
            err(&kp_pf) * 1e3,
            err(&kp_sq) * 1e3,
            sequence.report
        );
        eprintln!(
            "seed {seed}: per-frame fit given the true β: acceleration {:.3} mm/frame², MPJPE {:.3} mm",
            acc(&kp_or) * 1e3,
            mp(&kp_or) * 1e3
        );
        assert!(ratio >= 3.0, "seed {seed}: acceleration ratio {ratio}");
        assert!(acc(&kp_or) / acc_sq >= 3.0, "seed {seed}: acceleration ratio against the true-β per-frame fit");
        assert!(mp(&kp_sq) <= mp(&kp_or), "seed {seed}: MPJPE {} vs the true-β per-frame {}", mp(&kp_sq), mp(&kp_or));
        assert!(mp(&kp_sq) <= mp(&kp_pf), "seed {seed}: MPJPE {} vs {}", mp(&kp_sq), mp(&kp_pf));
        assert!(err(&kp_sq) <= err(&kp_pf), "seed {seed}: joint error {} vs {}", err(&kp_sq), err(&kp_pf));
        // One β for the sequence, in every frame's parameters.
        assert!(sq.iter().all(|p| p.betas == sequence.betas));
    }
}

/// Frames with too few keypoints inside a run are carried by the smoothness term; bad input is a typed error.
#[test]
fn partial_frames_and_bad_input() {
    let model = ManoModel::load(MODEL).unwrap();
    let ik = IkOptions::default();
    let solver = SequenceSolver::new(&model, &ik, SequenceOptions::default()).unwrap();
    let truth = smooth_motion(&MotionSpec { frames: 20, seed: 9, ..MotionSpec::default() }).unwrap();
    let frames: Vec<u64> = (0..20).collect();
    let mut targets: Vec<IkTarget> =
        keypoints(&model, &truth).iter().map(|f| IkTarget::new(std::array::from_fn(|i| f[i]))).collect();
    targets[10].weights = [0.0; NUM_KEYPOINTS];
    let (_, fit) = solver.fit_from_per_frame(&frames, &targets).unwrap();
    assert_eq!(fit.frames[10].report.status, FitStatus::TooFewKeypoints);
    // The empty frame lands between its neighbours (the per-frame fit of it stays at the rest hand).
    let kp = keypoints(&model, &fit.frames.iter().map(|f| f.params.clone()).collect::<Vec<_>>());
    let gt = keypoints(&model, &truth);
    let e = mean_joint_error(&kp[10], &gt[10], None).unwrap();
    assert!(e < 0.01, "bridged frame error {e} m");
    let worst =
        fit.frames.iter().enumerate().filter(|(u, _)| *u != 10).map(|(_, f)| f.report.mean_error).fold(0.0, f64::max);
    eprintln!(
        "noise-free sequence with an empty frame: bridged frame {:.3} mm, worst other frame {:.3} mm",
        e * 1e3,
        worst * 1e3
    );
    // Noise-free targets: what is left is the smoothness term's bias on the (really accelerating) motion.
    assert!(worst < 5e-3, "worst frame error {worst} m");

    let init = vec![ManoParams::rest(); 3];
    let t3 = &targets[..3];
    let err = |r: Result<SequenceFit>| match r {
        Err(ManoError::Sequence(e)) => e,
        other => panic!("expected a sequence error, got {other:?}"),
    };
    assert!(matches!(err(solver.fit(&[], &[], &[])), SequenceError::Empty));
    assert!(matches!(err(solver.fit(&[0, 1], t3, &init)), SequenceError::LengthMismatch { .. }));
    assert!(matches!(err(solver.fit(&[0, 2, 2], t3, &init)), SequenceError::FrameOrder { index: 2, .. }));
    let mut bad = t3.to_vec();
    bad[1].weights[0] = f64::NAN;
    assert!(matches!(err(solver.fit(&[0, 1, 2], &bad, &init)), SequenceError::InvalidTarget { frame: 1 }));
    let bad_opts = SequenceOptions { smoothness_weight: -1.0, ..SequenceOptions::default() };
    assert!(matches!(SequenceSolver::new(&model, &ik, bad_opts), Err(ManoError::Sequence(SequenceError::Options(_)))));
    let no_transl = IkOptions { fit_translation: false, ..IkOptions::default() };
    assert!(SequenceSolver::new(&model, &no_transl, SequenceOptions::default()).is_err());
}

#[test]
fn options_round_trip_with_defaults() {
    let o: SequenceOptions = serde_json::from_str(r#"{"smoothness_weight": 5.0}"#).unwrap();
    assert_eq!(o, SequenceOptions { smoothness_weight: 5.0, ..SequenceOptions::default() });
    let back: SequenceOptions = serde_json::from_str(&serde_json::to_string(&o).unwrap()).unwrap();
    assert_eq!(back, o);
    assert!(serde_json::from_str::<SequenceOptions>(r#"{"smoothnes_weight": 5.0}"#).is_err());
}

proptest! {
    /// Unwrapping keeps the rotation and never moves farther from the previous frame.
    #[test]
    fn unwrapped_rotation_is_the_same_rotation(r in prop::array::uniform3(-3.1f64..3.1), prev in prop::array::uniform3(-6.0f64..6.0)) {
        let (r, prev) = (Vector3::from(r), Vector3::from(prev));
        let u = unwrap_rotation(&r, &prev);
        let a = nalgebra::Rotation3::new(r);
        let b = nalgebra::Rotation3::new(u);
        prop_assert!((a.matrix() - b.matrix()).amax() < 1e-12);
        prop_assert!((u - prev).norm() <= (r - prev).norm() + 1e-12);
    }

    /// The acceleration of a quadratic trajectory `a + b t + c t²` is `‖2c‖` everywhere.
    #[test]
    fn acceleration_of_a_quadratic(a in prop::array::uniform3(-1.0f64..1.0), b in prop::array::uniform3(-1.0f64..1.0), c in prop::array::uniform3(-1.0f64..1.0), n in 3usize..20) {
        let (a, b, c) = (Vector3::from(a), Vector3::from(b), Vector3::from(c));
        let seq: Vec<Vec<Vector3<f64>>> = (0..n).map(|t| { let t = t as f64; vec![a + b * t + c * t * t; 2] }).collect();
        let acc = mean_acceleration(&seq).unwrap();
        prop_assert!((acc - 2.0 * c.norm()).abs() < 1e-9);
    }
}
