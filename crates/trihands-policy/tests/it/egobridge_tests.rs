//! Soft-DTW golden values (tslearn), Sinkhorn and the pairwise EgoBridge cost.

use trihands_policy::burn::prelude::*;
use trihands_policy::config::EgoBridgeConfig;
use trihands_policy::egobridge::{dtw_weights, half_sq_dists, ot_loss, sinkhorn, soft_dtw};

use crate::common::{dev, host};

#[test]
fn soft_dtw_matches_tslearn_golden_values() {
    let x = vec![0.0f64; 10 * 8];
    let y = vec![1.0f64; 12 * 8];
    // tslearn prints 7–8 significant digits (float32 test values): compare relatively
    let close = |v: f64, want: f64| (v - want).abs() < 1e-7 * want.abs().max(1.0) * 100.0;
    assert!(close(soft_dtw(&x, &y, 8, 1.0).expect("sdtw"), 91.980_613_7));
    assert!(close(soft_dtw(&x, &x, 8, 1.0).expect("sdtw"), -14.195_700_6));
    assert!(close(soft_dtw(&x, &y, 8, 0.1).expect("sdtw"), 95.599_266_7));
    assert!(close(soft_dtw(&x, &x, 8, 0.1).expect("sdtw"), -1.419_570_09));
    assert!(soft_dtw(&x, &y, 0, 1.0).is_err());
}

#[test]
fn sinkhorn_transports_a_permutation() {
    // two point sets that are a permutation of each other: OT ≈ 0 along the permutation
    let n = 4;
    let xs = [0.0f64, 1.0, 2.0, 3.0];
    let ys = [2.0f64, 0.0, 3.0, 1.0];
    let c: Vec<f64> = (0..n * n).map(|k| 0.5 * (xs[k / n] - ys[k % n]).powi(2)).collect();
    let (ot, plan) = sinkhorn(&c, n, n, 0.05, 0.5).expect("sinkhorn");
    assert!(ot.abs() < 0.02, "OT {ot}");
    for i in 0..n {
        let j = ys.iter().position(|&y| y == xs[i]).expect("perm");
        assert!((plan[i * n + j] - 0.25).abs() < 1e-3);
        let row: f64 = plan[i * n..(i + 1) * n].iter().sum();
        assert!((row - 0.25).abs() < 1e-6);
    }
    assert!(sinkhorn(&[f64::NAN], 1, 1, 0.05, 0.5).is_err());
}

#[test]
fn pairwise_cost_is_truly_pairwise() {
    let x = Tensor::<1>::from_floats([0.0f32, 0.0, 1.0, 0.0].as_slice(), &dev()).reshape([2, 2]);
    let y = Tensor::<1>::from_floats([0.0f32, 2.0, 3.0, 0.0, 1.0, 1.0].as_slice(), &dev()).reshape([3, 2]);
    let c = host(half_sq_dists(x, y));
    let want = [2.0f32, 4.5, 1.0, 2.5, 2.0, 0.5];
    for (a, b) in c.iter().zip(want) {
        assert!((a - b).abs() < 1e-5, "{c:?}");
    }
}

#[test]
fn ot_loss_is_zero_for_identical_batches_and_positive_otherwise() {
    let cfg = EgoBridgeConfig { lambda: 1.0, ..EgoBridgeConfig::default() };
    let d = dev();
    let z = Tensor::<1>::from_floats([0.0f32, 0.0, 1.0, 0.0, 0.0, 1.0].as_slice(), &d).reshape([3, 2]);
    let w = vec![1.0; 9];
    let same = ot_loss(z.clone(), z.clone(), &w, &cfg).expect("ot").into_scalar::<f32>();
    assert!(same.abs() < 1e-4, "S(z, z) = {same}");
    let other = ot_loss(z.clone(), z.add_scalar(1.0), &w, &cfg).expect("ot").into_scalar::<f32>();
    assert!(other > 0.5, "S = {other}");
}

#[test]
fn dtw_pairs_each_human_sample_with_its_nearest_robot_sample() {
    let cfg = EgoBridgeConfig::default();
    let h = 2;
    // human (dim 3) chunks: sample 0 near robot 1, sample 1 near robot 0
    let human = [0.0f32, 0.0, 0.0, 0.0, 0.0, 0.0, 5.0, 5.0, 5.0, 5.0, 5.0, 5.0];
    let robot = [5.0f32, 5.0, 5.0, 9.0, 5.0, 5.0, 5.0, 9.0, 0.1, 0.0, 0.0, 9.0, 0.1, 0.0, 0.0, 9.0];
    let (w, nh, nr) = dtw_weights(&human, 3, &robot, 4, h, &cfg).expect("weights");
    assert_eq!((nh, nr), (2, 2));
    assert_eq!(w, vec![1.0, cfg.lambda, cfg.lambda, 1.0]);
}
