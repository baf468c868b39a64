//! Inverse kinematics of the TCP: Levenberg–Marquardt on the geometric Jacobian with joint-limit
//! projection, warm-started from the given joints, with seeded random restarts.
//!
//! The error of a candidate `q` is the 6-vector `e = [p* − p ; log(R*·Rᵀ)]` (base axes), which is what the
//! geometric Jacobian maps joint steps to. Each iteration solves `(JᵀWJ + λ·diag(JᵀWJ) + μI)·Δq = JᵀW·e`
//! (W weights rotation by [`IkConfig::rotation_weight_m`]² so both terms are in metres; μ is a small
//! Levenberg term, [`IkConfig::null_space_damping`], that keeps the solution near the warm start at
//! singularities), clamps `q + Δq`
//! into the joint limits and accepts the step only if the weighted error drops (λ ÷ 3), otherwise λ × 4.
//! When an attempt stalls or runs out of iterations a restart draws a new start uniformly inside the
//! limits from a ChaCha8 stream seeded by [`IkConfig::seed`], so results are deterministic.

use nalgebra::{Matrix6, Vector3, Vector6};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use trihands_geometry::Pose;

use crate::kinematics::{ArmModel, DOF, Joints};

/// IK settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkConfig {
    /// Converged when the position error is below this (m).
    pub position_tolerance_m: f64,
    /// Converged when the orientation error is below this (rad).
    pub orientation_tolerance_rad: f64,
    /// Iterations per attempt.
    pub max_iterations: usize,
    /// Random restarts after the warm-started attempt.
    pub restarts: usize,
    /// Length that converts rotation error to metres in the weighted error (m/rad).
    pub rotation_weight_m: f64,
    /// Initial LM damping.
    pub initial_lambda: f64,
    /// Relative Levenberg damping (μ = this × mean diagonal of JᵀWJ) of the warm-started attempt, which
    /// keeps its steps out of the near-null space at singularities (restarts use μ = 1e-9).
    pub null_space_damping: f64,
    /// Seed of the restart stream.
    pub seed: u64,
}

impl Default for IkConfig {
    fn default() -> Self {
        Self {
            position_tolerance_m: 1e-6,
            orientation_tolerance_rad: 1e-6,
            max_iterations: 100,
            restarts: 30,
            rotation_weight_m: 0.2,
            initial_lambda: 1e-3,
            null_space_damping: 1e-4,
            seed: 0x7a1_4a9d5,
        }
    }
}

/// The outcome of one IK solve. `q` is always within the joint limits; `reachable` says whether it
/// meets the tolerances (otherwise `q` is the best found).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkSolution {
    /// Joint values (rad), within the limits.
    pub q: Joints,
    /// Remaining TCP position error (m).
    pub position_error_m: f64,
    /// Remaining TCP orientation error (rad).
    pub orientation_error_rad: f64,
    /// Whether both errors are within tolerance.
    pub reachable: bool,
    /// Total LM iterations over all attempts.
    pub iterations: usize,
    /// Index of the attempt that produced `q` (0 = the warm start, k = the k-th random restart).
    pub restarts_used: usize,
}

fn pose_error(target: &Pose, current: &Pose) -> (Vector3<f64>, Vector3<f64>) {
    let dp = target.translation.vector - current.translation.vector;
    let dr = (target.rotation * current.rotation.inverse()).scaled_axis();
    (dp, dr)
}

/// Solves for joints placing the TCP of `arm` at `base_from_tcp`, starting from `warm_start`.
/// A non-finite target or warm start gives an unreachable solution at the clamped warm start.
pub fn solve_tcp(arm: &ArmModel, base_from_tcp: &Pose, warm_start: &Joints, config: &IkConfig) -> IkSolution {
    let limits = arm.limits();
    let start = arm.clamp(&warm_start.map(|v| if v.is_finite() { v } else { 0.0 }));
    let finite = base_from_tcp.translation.vector.iter().all(|v| v.is_finite())
        && base_from_tcp.rotation.coords.iter().all(|v| v.is_finite());
    let w = config.rotation_weight_m;
    let cost = |q: &Joints| -> (f64, f64, f64, Vector6<f64>) {
        let (dp, dr) = pose_error(base_from_tcp, &arm.base_from_tcp(q));
        let e = Vector6::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z);
        (dp.norm_squared() + w * w * dr.norm_squared(), dp.norm(), dr.norm(), e)
    };
    let (c0, p0, r0, _) = cost(&start);
    let mut best = IkSolution {
        q: start,
        position_error_m: p0,
        orientation_error_rad: r0,
        reachable: false,
        iterations: 0,
        restarts_used: 0,
    };
    if !finite || !c0.is_finite() {
        return best;
    }
    let mut best_cost = c0;
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let weights = Vector6::new(1.0, 1.0, 1.0, w * w, w * w, w * w);
    let mut total_iterations = 0;
    for attempt in 0..=config.restarts {
        let mut q = if attempt == 0 {
            start
        } else {
            std::array::from_fn(|i| limits.get(i).map_or(0.0, |l| rng.random_range(l.lower..=l.upper)))
        };
        let (mut c, mut pe, mut re, mut e) = cost(&q);
        let mut lambda = config.initial_lambda;
        for _ in 0..config.max_iterations {
            if pe < config.position_tolerance_m && re < config.orientation_tolerance_rad {
                break;
            }
            total_iterations += 1;
            let (_, jac) = arm.tcp_jacobian(&q);
            let jtw = jac.transpose() * Matrix6::from_diagonal(&weights);
            let jtj = jtw * jac;
            let g = jtw * e;
            // Active set: a joint sitting on a limit whose step would push it further out is frozen and
            // the step re-solved without it, so the other joints can still slide along the boundary.
            // Levenberg term μ·I on top of Marquardt's λ·diag: near singularities (q5 ≈ 0 aligns J4 and J6)
            // it keeps the step out of the near-null space, so the solution stays next to the warm start.
            let damping = if attempt == 0 { config.null_space_damping } else { 0.0 };
            let mu = damping * jtj.trace() / DOF as f64 + 1e-9;
            let mut frozen = [false; DOF];
            let mut dq = Vector6::zeros();
            let mut solved = false;
            for _ in 0..3 {
                let mut a = jtj;
                let mut rhs = g;
                for i in 0..DOF {
                    a[(i, i)] += lambda * jtj[(i, i)] + mu;
                    if frozen[i] {
                        for k in 0..DOF {
                            a[(i, k)] = 0.0;
                            a[(k, i)] = 0.0;
                        }
                        a[(i, i)] = 1.0;
                        rhs[i] = 0.0;
                    }
                }
                let Some(chol) = a.cholesky() else { break };
                dq = chol.solve(&rhs);
                solved = true;
                let mut changed = false;
                for (i, (l, v)) in limits.iter().zip(q.iter()).enumerate() {
                    let out = (*v <= l.lower && dq[i] < 0.0) || (*v >= l.upper && dq[i] > 0.0);
                    if out && !frozen[i] {
                        frozen[i] = true;
                        changed = true;
                    }
                }
                if !changed {
                    break;
                }
            }
            if !solved {
                lambda *= 4.0;
                continue;
            }
            let candidate = arm.clamp(&std::array::from_fn(|i| q.get(i).copied().unwrap_or(0.0) + dq[i]));
            let (cc, cp, cr, ce) = cost(&candidate);
            if cc < c {
                let progress = (c - cc) / c.max(f64::MIN_POSITIVE);
                q = candidate;
                (c, pe, re, e) = (cc, cp, cr, ce);
                lambda = (lambda / 3.0).max(1e-9);
                if progress < 1e-6 && pe >= config.position_tolerance_m * 100.0 {
                    break; // stalled far from the target (often against a limit): restart
                }
            } else {
                lambda *= 4.0;
                if lambda > 1e6 {
                    break;
                }
            }
        }
        if c < best_cost {
            best_cost = c;
            best.q = q;
            best.position_error_m = pe;
            best.orientation_error_rad = re;
            best.restarts_used = attempt;
        }
        if pe < config.position_tolerance_m && re < config.orientation_tolerance_rad {
            best.restarts_used = attempt;
            break;
        }
    }
    best.iterations = total_iterations;
    best.reachable = best.position_error_m < config.position_tolerance_m
        && best.orientation_error_rad < config.orientation_tolerance_rad;
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::{HOME, ZeroConvention};

    #[test]
    fn recovers_a_pose_from_home() {
        let arm = ArmModel::piper(ZeroConvention::V1_6_3).expect("arm");
        let q = [0.5, 1.0, -1.2, 0.3, 0.6, -0.4];
        let target = arm.base_from_tcp(&q);
        let sol = solve_tcp(&arm, &target, &HOME, &IkConfig::default());
        assert!(sol.reachable, "{sol:?}");
        assert!(arm.within_limits(&sol.q));
        let (dp, dr) = pose_error(&target, &arm.base_from_tcp(&sol.q));
        assert!(dp.norm() < 1e-6 && dr.norm() < 1e-6);
    }

    #[test]
    fn unreachable_and_nan_targets_are_reported() {
        let arm = ArmModel::piper(ZeroConvention::Legacy).expect("arm");
        let far = Pose::translation(3.0, 0.0, 0.0);
        let cfg = IkConfig { restarts: 2, ..IkConfig::default() };
        let sol = solve_tcp(&arm, &far, &HOME, &cfg);
        assert!(!sol.reachable);
        assert!(sol.position_error_m > 2.0);
        assert!(arm.within_limits(&sol.q));
        let nan = Pose::translation(f64::NAN, 0.0, 0.0);
        let sol = solve_tcp(&arm, &nan, &[f64::NAN; DOF], &cfg);
        assert!(!sol.reachable);
        assert!(arm.within_limits(&sol.q));
    }
}
