//! IK acceptance: noise-free and noisy fits on keypoints generated from known parameters.

use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use trihands_mano::ik::initial_guess;
use trihands_mano::noise::NoiseModel;
use trihands_mano::{BatchSummary, HandPose, IkOptions, IkSolver, IkTarget, ManoModel, ManoParams, PoseSpace};

const MODEL: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../fixtures/mano/synthetic_mano_right.npz");

fn gauss(rng: &mut ChaCha8Rng, s: f64) -> f64 {
    Normal::new(0.0, s).map(|d| d.sample(rng)).unwrap_or(0.0)
}

/// Random ground truth and a "HaWoR-like" perturbed start (hand σ 0.15 rad, root σ 0.1 rad, transl σ 1 cm).
fn problem(n: usize, seed: u64, perturb_betas: bool) -> (Vec<ManoParams>, Vec<ManoParams>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut truth = Vec::new();
    let mut start = Vec::new();
    for _ in 0..n {
        let t = ManoParams {
            global_orient: Vector3::from_fn(|_, _| gauss(&mut rng, 0.8)),
            hand_pose: HandPose::AxisAngle((0..45).map(|_| gauss(&mut rng, 0.3)).collect()),
            betas: std::array::from_fn(|_| gauss(&mut rng, 1.0)),
            transl: Vector3::new(gauss(&mut rng, 0.1), gauss(&mut rng, 0.1), 0.5 + gauss(&mut rng, 0.1)),
            flat_hand_mean: true,
        };
        let HandPose::AxisAngle(hp) = &t.hand_pose else { unreachable!() };
        let s = ManoParams {
            global_orient: t.global_orient + Vector3::from_fn(|_, _| gauss(&mut rng, 0.1)),
            hand_pose: HandPose::AxisAngle(hp.iter().map(|v| v + gauss(&mut rng, 0.15)).collect()),
            betas: if perturb_betas { [0.0; 10] } else { t.betas },
            transl: t.transl + Vector3::from_fn(|_, _| gauss(&mut rng, 0.01)),
            flat_hand_mean: true,
        };
        truth.push(t);
        start.push(s);
    }
    (truth, start)
}

fn targets(model: &ManoModel, truth: &[ManoParams]) -> Vec<IkTarget> {
    truth.iter().map(|p| IkTarget::new(model.forward_keypoints(p).unwrap())).collect()
}

#[test]
fn noise_free_fits_reach_a_tenth_of_a_millimetre() {
    let model = ManoModel::load(MODEL).unwrap();
    // β fixed at the truth (as in the PyTorch reference) and β free from β = 0.
    for (fit_shape, n) in [(false, 200), (true, 100)] {
        let (truth, start) = problem(n, 7 + u64::from(fit_shape), fit_shape);
        let tg = targets(&model, &truth);
        let opts = IkOptions { fit_shape, ..IkOptions::default() };
        let solver = IkSolver::new(&model, opts).unwrap();
        let fits = solver.fit_batch(&tg, &start).unwrap();
        let s = BatchSummary::new(&fits);
        let below = BatchSummary::fraction_below(&fits, 1e-4);
        eprintln!("fit_shape={fit_shape}: {s:?}, below 0.1 mm: {below}");
        assert!(s.mean_initial_error > 0.01, "start error {} m", s.mean_initial_error);
        assert!(below >= 0.99, "only {below} of frames below 0.1 mm");
        if !fit_shape {
            // With β free (61 unknowns for 63 residuals) frames reach ~10 µm but creep on to the cap.
            assert!(s.converged_fraction >= 0.95, "converged {}", s.converged_fraction);
        }
    }
}

#[test]
fn pca_fit_and_warm_start_and_initial_guess() {
    let model = ManoModel::load(MODEL).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    // Ground truth in a 12-component PCA space, mean-hand convention.
    let truth: Vec<ManoParams> = (0..30)
        .map(|i| ManoParams {
            global_orient: Vector3::new(0.3, -0.2, 0.1) * (1.0 + 0.02 * i as f64),
            hand_pose: HandPose::Pca((0..12).map(|_| gauss(&mut rng, 0.8)).collect()),
            betas: [0.0; 10],
            transl: Vector3::new(0.0, 0.0, 0.4),
            flat_hand_mean: false,
        })
        .collect();
    let tg = targets(&model, &truth);
    let opts = IkOptions { pose_space: PoseSpace::Pca(12), flat_hand_mean: false, ..IkOptions::default() };
    let solver = IkSolver::new(&model, opts).unwrap();
    let first = initial_guess(&model, &tg[0], false).unwrap();
    let mut seen = 0;
    let fits = solver.fit_sequence(&tg, &first, |_| seen += 1).unwrap();
    assert_eq!(seen, 30);
    let s = BatchSummary::new(&fits);
    eprintln!("PCA sequence: {s:?}");
    assert!(s.p99_error < 1e-4, "{s:?}");
    assert!(matches!(fits[5].params.hand_pose, HandPose::Pca(ref c) if c.len() == 12));
    // A bad PCA size is an error, not a panic.
    assert!(IkSolver::new(&model, IkOptions { pose_space: PoseSpace::Pca(99), ..IkOptions::default() }).is_err());
}

#[test]
fn missing_keypoints_are_ignored() {
    let model = ManoModel::load(MODEL).unwrap();
    let (truth, start) = problem(20, 11, false);
    let mut tg = targets(&model, &truth);
    for t in &mut tg {
        t.weights[3] = 0.0;
        t.keypoints[3] = Vector3::new(9.0, 9.0, 9.0);
        t.weights[18] = 0.0;
    }
    let solver = IkSolver::new(&model, IkOptions::default()).unwrap();
    let fits = solver.fit_batch(&tg, &start).unwrap();
    for (f, t) in fits.iter().zip(&truth) {
        let kp = model.forward_keypoints(&f.params).unwrap();
        let gt = model.forward_keypoints(t).unwrap();
        let valid_err = (0..21).filter(|&i| i != 3 && i != 18).map(|i| (kp[i] - gt[i]).norm()).fold(0.0, f64::max);
        assert!(valid_err < 1e-3, "{valid_err}");
    }
    let mut few = tg[0].clone();
    few.weights = [0.0; 21];
    let fit = solver.fit_frame(&few, &start[0]).unwrap();
    assert_eq!(fit.report.status, trihands_mano::FitStatus::TooFewKeypoints);
    few.keypoints[0] = Vector3::new(f64::NAN, 0.0, 0.0);
    few.weights[0] = 1.0;
    assert!(solver.fit_frame(&few, &start[0]).is_err());
}

#[test]
fn noisy_fits_stay_within_ten_percent_of_the_noise_floor() {
    let model = ManoModel::load(MODEL).unwrap();
    let sigma = 0.005;
    let (truth, start) = problem(200, 21, false);
    let clean: Vec<Vec<Vector3<f64>>> = truth.iter().map(|p| model.forward_keypoints(p).unwrap().to_vec()).collect();
    let mut noisy = clean.clone();
    NoiseModel::isotropic(21, sigma).inject(&mut noisy, 1.0, 5, false).unwrap();
    let tg: Vec<IkTarget> = noisy.iter().map(|f| IkTarget::new(std::array::from_fn(|i| f[i]))).collect();
    let solver = IkSolver::new(&model, IkOptions::default()).unwrap();
    let fits = solver.fit_batch(&tg, &start).unwrap();
    // Noise floor: the error the true parameters make against the noisy targets.
    let n = (clean.len() * 21) as f64;
    let floor: f64 =
        clean.iter().zip(&noisy).flat_map(|(c, z)| c.iter().zip(z).map(|(a, b)| (a - b).norm())).sum::<f64>() / n;
    let to_target = BatchSummary::new(&fits).mean_error;
    let to_clean: f64 = fits
        .iter()
        .zip(&clean)
        .flat_map(|(f, c)| {
            let kp = model.forward_keypoints(&f.params).unwrap();
            c.iter().zip(kp).map(|(a, b)| (a - b).norm()).collect::<Vec<_>>()
        })
        .sum::<f64>()
        / n;
    eprintln!("σ = 5 mm: floor {floor:.5} m, fit→noisy {to_target:.5} m, fit→clean {to_clean:.5} m");
    assert!(floor > 1.4 * sigma && floor < 1.8 * sigma, "floor {floor}");
    assert!(to_target <= 1.1 * floor, "fit to noisy targets {to_target} vs floor {floor}");
    assert!(to_clean <= 1.1 * floor, "fit to clean keypoints {to_clean} vs floor {floor}");
}

/// The IK's start (issue 17, stage 2's initialisation): from an estimator-like pose (HaWoR/WiLoR: the truth with
/// root σ 0.1 rad, hand σ 0.15 rad, translation σ 1 cm, mean β) against the rigid rest-pose guess
/// (`initial_guess`), on the same noise-free targets, β fixed at the mean shape in both (as a take fit does).
/// The estimator start must converge at least as often, to a lower error, in fewer iterations.
#[test]
fn estimator_start_against_the_rest_pose_start() {
    let model = ManoModel::load(MODEL).unwrap();
    let (truth, estimator) = problem(200, 11, true);
    // β at the mean shape: the targets come from it, so both starts can reach zero error.
    let truth: Vec<ManoParams> = truth.into_iter().map(|t| ManoParams { betas: [0.0; 10], ..t }).collect();
    let tg = targets(&model, &truth);
    let rest: Vec<ManoParams> = tg.iter().map(|t| initial_guess(&model, t, true).unwrap()).collect();
    let solver = IkSolver::new(&model, IkOptions::default()).unwrap();
    let fits_rest = solver.fit_batch(&tg, &rest).unwrap();
    let fits_estimator = solver.fit_batch(&tg, &estimator).unwrap();
    let (from_rest, from_estimator) = (BatchSummary::new(&fits_rest), BatchSummary::new(&fits_estimator));
    let rest_below = BatchSummary::fraction_below(&fits_rest, 1e-4);
    let estimator_below = BatchSummary::fraction_below(&fits_estimator, 1e-4);
    eprintln!(
        "IK start — rest pose: converged {:.3}, below 0.1 mm {rest_below:.3}, {:.1} iterations, mean error {:.3} mm, \
         p99 {:.3} mm; estimator: converged {:.3}, below 0.1 mm {estimator_below:.3}, {:.1} iterations, mean error \
         {:.3} mm, p99 {:.3} mm",
        from_rest.converged_fraction,
        from_rest.mean_iterations,
        from_rest.mean_error * 1e3,
        from_rest.p99_error * 1e3,
        from_estimator.converged_fraction,
        from_estimator.mean_iterations,
        from_estimator.mean_error * 1e3,
        from_estimator.p99_error * 1e3,
    );
    assert!(estimator_below >= rest_below, "below 0.1 mm: estimator {estimator_below} vs rest {rest_below}");
    assert!(from_estimator.converged_fraction >= from_rest.converged_fraction);
    assert!(from_estimator.mean_error <= from_rest.mean_error);
    assert!(from_estimator.mean_iterations <= from_rest.mean_iterations);
}
