//! FK and Jacobian against Pinocchio on the same URDFs (fixtures/robot/fk_golden.json), and IK on 1,000
//! random reachable TCP poses.

use std::time::Instant;

use nalgebra::Matrix4;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Deserialize;
use trihands_robot::kinematics::HOME;
use trihands_robot::{ArmModel, DOF, IkConfig, ZeroConvention, solve_tcp};

#[derive(Deserialize)]
struct Golden {
    models: std::collections::HashMap<String, Model>,
}

#[derive(Deserialize)]
struct Model {
    cases: Vec<Case>,
}

#[derive(Deserialize)]
struct Case {
    q_rad: Vec<f64>,
    base_from_link6: Vec<f64>,
    jacobian_rows: Vec<f64>,
}

fn golden() -> Golden {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../fixtures/robot/fk_golden.json");
    let text = std::fs::read_to_string(path).expect("fk_golden.json");
    serde_json::from_str(&text).expect("parse fk_golden.json")
}

#[test]
fn fk_and_jacobian_match_pinocchio() {
    let g = golden();
    for (key, zero) in [("legacy", ZeroConvention::Legacy), ("v1_6_3", ZeroConvention::V1_6_3)] {
        let arm = ArmModel::piper(zero).expect("model");
        let model = g.models.get(key).expect("model in fixture");
        assert!(model.cases.len() >= 50);
        let mut max_pos = 0.0f64;
        let mut max_rot = 0.0f64;
        let mut max_jac = 0.0f64;
        for case in &model.cases {
            let q: [f64; DOF] = case.q_rad.clone().try_into().expect("6 joints");
            let expected = Matrix4::from_row_slice(&case.base_from_link6);
            let got = arm.base_from_flange(&q).to_homogeneous();
            for r in 0..3 {
                max_pos = max_pos.max((got[(r, 3)] - expected[(r, 3)]).abs());
                for c in 0..3 {
                    max_rot = max_rot.max((got[(r, c)] - expected[(r, c)]).abs());
                }
            }
            let (_, jac) = arm.flange_jacobian(&q);
            for r in 0..6 {
                for c in 0..6 {
                    max_jac = max_jac.max((jac[(r, c)] - case.jacobian_rows[r * 6 + c]).abs());
                }
            }
        }
        assert!(max_pos < 1e-9, "{key}: position diff {max_pos} m");
        assert!(max_rot < 1e-9, "{key}: rotation element diff {max_rot}");
        assert!(max_jac < 1e-9, "{key}: jacobian diff {max_jac}");
    }
}

#[test]
fn ik_solves_random_reachable_poses() {
    let arm = ArmModel::piper(ZeroConvention::V1_6_3).expect("model");
    let limits = arm.limits();
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let cfg = IkConfig::default();
    let n = 1000;
    let mut solved = 0;
    let mut times = Vec::with_capacity(n);
    for _ in 0..n {
        let q: [f64; DOF] = std::array::from_fn(|i| rng.random_range(limits[i].lower..=limits[i].upper));
        let target = arm.base_from_tcp(&q);
        let t0 = Instant::now();
        let sol = solve_tcp(&arm, &target, &HOME, &cfg);
        times.push(t0.elapsed().as_secs_f64());
        let reached = arm.base_from_tcp(&sol.q);
        let dp = (reached.translation.vector - target.translation.vector).norm();
        let dr = (target.rotation * reached.rotation.inverse()).angle();
        if sol.reachable && dp < 1e-4 && dr < 1e-3 && arm.within_limits(&sol.q) {
            solved += 1;
        }
        assert!(arm.within_limits(&sol.q));
    }
    times.sort_by(f64::total_cmp);
    let rate = solved as f64 / n as f64;
    eprintln!(
        "IK: {solved}/{n} solved ({:.1} %), median {:.1} us, p99 {:.1} us (unoptimised test build)",
        rate * 100.0,
        times[n / 2] * 1e6,
        times[n * 99 / 100] * 1e6
    );
    assert!(rate >= 0.995, "success rate {rate}");
}
