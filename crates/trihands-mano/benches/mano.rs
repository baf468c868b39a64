//! Benchmarks: forward pass and batched IK (1,024 frames from a ~20 mm start, noise-free targets, β fixed
//! at the truth as in the PyTorch reference of fixtures/mano/bench_reference.py), and the sequence fit of a
//! 1,000-frame synthetic take with 5 mm keypoint noise: `sequence_fit_1000` from scratch (per-frame fits from the
//! rigid guess in parallel, then the sequence refinement: LM with one banded sparse Cholesky per iteration), `sequence_refine_1000` the refinement alone from given per-frame fits. The target of
//! `sequence_fit_1000` (`cargo xtask bench`) is 1,000 frames/s, the whole take in a second on 2 cores.

use std::time::Duration;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use trihands_mano::noise::NoiseModel;
use trihands_mano::sequence::synthetic::{MotionSpec, smooth_motion};
use trihands_mano::{BatchSummary, HandPose, IkOptions, IkSolver, IkTarget, ManoModel, ManoParams};
use trihands_mano::{NUM_KEYPOINTS, SequenceOptions, SequenceSolver};

const MODEL: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../fixtures/mano/synthetic_mano_right.npz");

fn gauss(rng: &mut ChaCha8Rng, s: f64) -> f64 {
    Normal::new(0.0, s).map(|d| d.sample(rng)).unwrap_or(0.0)
}

fn problem(model: &ManoModel, n: usize) -> (Vec<IkTarget>, Vec<ManoParams>) {
    let mut rng = ChaCha8Rng::seed_from_u64(1234);
    let mut targets = Vec::with_capacity(n);
    let mut starts = Vec::with_capacity(n);
    for _ in 0..n {
        let hp: Vec<f64> = (0..45).map(|_| gauss(&mut rng, 0.3)).collect();
        let truth = ManoParams {
            global_orient: Vector3::from_fn(|_, _| gauss(&mut rng, 0.8)),
            hand_pose: HandPose::AxisAngle(hp.clone()),
            betas: std::array::from_fn(|_| gauss(&mut rng, 1.0)),
            transl: Vector3::new(0.0, 0.0, 0.5),
            flat_hand_mean: true,
        };
        let start = ManoParams {
            global_orient: truth.global_orient + Vector3::from_fn(|_, _| gauss(&mut rng, 0.1)),
            hand_pose: HandPose::AxisAngle(hp.iter().map(|v| v + gauss(&mut rng, 0.15)).collect()),
            transl: truth.transl + Vector3::from_fn(|_, _| gauss(&mut rng, 0.01)),
            ..truth.clone()
        };
        if let Ok(kp) = model.forward_keypoints(&truth) {
            targets.push(IkTarget::new(kp));
            starts.push(start);
        }
    }
    (targets, starts)
}

fn benches(c: &mut Criterion) {
    let Ok(model) = ManoModel::load(MODEL) else {
        eprintln!("cannot load {MODEL}");
        return;
    };
    let params = ManoParams { global_orient: Vector3::new(0.2, 0.1, -0.3), ..ManoParams::rest() };
    let mut g = c.benchmark_group("mano");
    g.sample_size(10).measurement_time(Duration::from_secs(3)).warm_up_time(Duration::from_millis(500));
    g.throughput(Throughput::Elements(1));
    g.bench_function("forward_full", |b| b.iter(|| model.forward(&params)));
    g.bench_function("forward_keypoints", |b| b.iter(|| model.forward_keypoints(&params)));

    let (targets, starts) = problem(&model, 1024);
    let Ok(solver) = IkSolver::new(&model, IkOptions::default()) else {
        return;
    };
    if let Ok(fits) = solver.fit_batch(&targets, &starts) {
        let s = BatchSummary::new(&fits);
        eprintln!(
            "mano/ik_batch_1024: start {:.2} mm → mean {:.5} mm, p99 {:.5} mm, {:.1}% < 0.1 mm, converged {:.1}%, {:.1} iterations",
            s.mean_initial_error * 1e3,
            s.mean_error * 1e3,
            s.p99_error * 1e3,
            100.0 * BatchSummary::fraction_below(&fits, 1e-4),
            100.0 * s.converged_fraction,
            s.mean_iterations
        );
    }
    g.throughput(Throughput::Elements(targets.len() as u64));
    g.bench_function("ik_batch_1024", |b| b.iter(|| solver.fit_batch(&targets, &starts)));
    sequence_benches(&mut g, &model);
    g.finish();
}

/// The sequence fit of a 1,000-frame noisy take (one run, shared β fitted).
fn sequence_benches(g: &mut criterion::BenchmarkGroup<'_, criterion::measurement::WallTime>, model: &ManoModel) {
    const FRAMES: usize = 1000;
    let Ok(truth) = smooth_motion(&MotionSpec { frames: FRAMES, seed: 7, ..MotionSpec::default() }) else {
        return;
    };
    let Ok(mut points) =
        truth.iter().map(|p| model.forward_keypoints(p).map(|k| k.to_vec())).collect::<Result<Vec<_>, _>>()
    else {
        return;
    };
    if NoiseModel::isotropic(NUM_KEYPOINTS, 0.005).inject(&mut points, 1.0, 8, false).is_err() {
        return;
    }
    let targets: Vec<IkTarget> = points.iter().map(|f| IkTarget::new(std::array::from_fn(|i| f[i]))).collect();
    let frames: Vec<u64> = (0..FRAMES as u64).collect();
    let ik = IkOptions { fit_shape: true, ..IkOptions::default() };
    let Ok(solver) = SequenceSolver::new(model, &ik, SequenceOptions::default()) else {
        return;
    };
    let Ok((per_frame, fit)) = solver.fit_from_per_frame(&frames, &targets) else {
        eprintln!("the sequence fit failed");
        return;
    };
    eprintln!("mano/sequence_fit_1000: {:?}", fit.report);
    let init: Vec<ManoParams> = per_frame.into_iter().map(|f| f.params).collect();
    g.throughput(Throughput::Elements(FRAMES as u64));
    g.bench_function("sequence_fit_1000", |b| b.iter(|| solver.fit_from_per_frame(&frames, &targets)));
    g.bench_function("sequence_refine_1000", |b| b.iter(|| solver.fit(&frames, &targets, &init)));
}

criterion_group!(mano, benches);
criterion_main!(mano);
