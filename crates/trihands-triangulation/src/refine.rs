//! Robust refinement of one 3-D point: minimise the component-wise Huber cost of the pixel residuals of
//! the full camera models, by Levenberg–Marquardt with the analytic Jacobians of
//! [`CameraModel::project_with_jacobian`].
//!
//! The cost is the one of `scipy.optimize.least_squares(loss="huber", f_scale=δ)` (cameras.md §6.4): for
//! every scalar residual component r (u and v separately), ½r² when |r| ≤ δ, δ|r| − ½δ² otherwise. A Huber
//! on the per-camera 2-D norm would be a different objective; this crate uses the component-wise one.
//!
//! Each iteration builds two Gauss–Newton models — the exact one (curvature weight 1 inside δ, 0 beyond) and
//! the iteratively-reweighted one (1 or δ/|r|) — and tries the damped step `(H + λ·diag H_irls) Δ = −g` of
//! each, exact first; an accepted step is extrapolated (doubling) while the cost keeps falling, which matters
//! along the flat valleys an outlier view creates. Only steps that strictly lower the cost are accepted, so
//! the result is never worse than the start (the DLT point); if the start cannot be projected into every
//! view the point is returned unchanged. On the golden scenes the result matches scipy's
//! `least_squares(loss="huber")` to 1e-9 in cost and 1e-6 m for ≥ 220 of 240 joints, and is within 0.1 % in
//! cost for the rest (degenerate 3-camera scenes with a fully offset camera).

use nalgebra::{Matrix3, Vector2, Vector3};
use serde::{Deserialize, Serialize};
use trihands_geometry::{AnyCamera, CameraModel, Pose};

/// Options of the Huber refinement.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct HuberOptions {
    /// Huber scale δ in pixels (default 2 px).
    pub delta_px: f64,
    /// Maximum number of LM iterations (default 100; reweighting converges linearly when residuals sit in the
    /// linear part of the loss).
    pub max_iterations: usize,
    /// Stop when the relative cost decrease of an accepted step is below this (default 1e-15).
    pub cost_tolerance: f64,
    /// Stop when the step is shorter than this many metres (default 1e-12).
    pub step_tolerance: f64,
}

impl Default for HuberOptions {
    fn default() -> Self {
        Self { delta_px: 2.0, max_iterations: 100, cost_tolerance: 1e-15, step_tolerance: 1e-12 }
    }
}

/// One view of a point: a camera, its pose and the observed pixel.
#[derive(Clone, Copy, Debug)]
pub struct PixelView<'a> {
    /// The camera model.
    pub camera: &'a AnyCamera,
    /// World → camera.
    pub camera_from_world: &'a Pose,
    /// Observed pixel (raw, distorted image coordinates).
    pub pixel: Vector2<f64>,
}

/// The outcome of [`refine_point`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Refined {
    /// The refined point (the start if no step was accepted).
    pub point: Vector3<f64>,
    /// Huber cost at the start (`+∞` if the start does not project into every view).
    pub initial_cost: f64,
    /// Huber cost at the result (≤ `initial_cost`).
    pub final_cost: f64,
    /// Iterations run.
    pub iterations: usize,
}

/// Component-wise Huber ρ_δ(r): ½r² for |r| ≤ δ, δ|r| − ½δ² beyond.
pub fn huber(r: f64, delta: f64) -> f64 {
    let a = r.abs();
    if a <= delta { 0.5 * r * r } else { delta * a - 0.5 * delta * delta }
}

/// Pixel residual `project(point) − observed` of one view, `None` if the point does not project.
pub fn residual(view: &PixelView<'_>, point: &Vector3<f64>) -> Option<Vector2<f64>> {
    let p = view.camera_from_world * nalgebra::Point3::from(*point);
    view.camera.project(&p.coords).map(|px| px - view.pixel)
}

/// Huber cost of a point over views (`+∞` if some view cannot project it).
pub fn huber_cost(views: &[PixelView<'_>], point: &Vector3<f64>, delta: f64) -> f64 {
    let mut cost = 0.0;
    for v in views {
        match residual(v, point) {
            Some(r) => cost += huber(r.x, delta) + huber(r.y, delta),
            None => return f64::INFINITY,
        }
    }
    cost
}

/// A view with its pose as a rotation matrix and translation: the LM loop transforms the point many times,
/// and a matrix product is cheaper than rotating by the quaternion every time.
struct MatrixView<'a> {
    camera: &'a AnyCamera,
    rotation: Matrix3<f64>,
    translation: Vector3<f64>,
    pixel: Vector2<f64>,
}

impl MatrixView<'_> {
    fn to_camera(&self, point: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * point + self.translation
    }
}

/// [`huber_cost`] over matrix views.
fn matrix_cost(views: &[MatrixView<'_>], point: &Vector3<f64>, delta: f64) -> f64 {
    let mut cost = 0.0;
    for v in views {
        match v.camera.project(&v.to_camera(point)) {
            Some(px) => {
                let r = px - v.pixel;
                cost += huber(r.x, delta) + huber(r.y, delta);
            }
            None => return f64::INFINITY,
        }
    }
    cost
}

/// Refines `start` by LM on the component-wise Huber cost (see the module docs).
pub fn refine_point(views: &[PixelView<'_>], start: &Vector3<f64>, options: &HuberOptions) -> Refined {
    let delta = options.delta_px;
    let views: Vec<MatrixView<'_>> = views
        .iter()
        .map(|v| MatrixView {
            camera: v.camera,
            rotation: *v.camera_from_world.rotation.to_rotation_matrix().matrix(),
            translation: v.camera_from_world.translation.vector,
            pixel: v.pixel,
        })
        .collect();
    let views = views.as_slice();
    let initial_cost = matrix_cost(views, start, delta);
    let mut out = Refined { point: *start, initial_cost, final_cost: initial_cost, iterations: 0 };
    if !initial_cost.is_finite() || views.len() < 2 || delta.is_nan() || delta <= 0.0 {
        return out;
    }
    let mut x = *start;
    let mut cost = initial_cost;
    let mut lambda = 1e-6;
    for it in 0..options.max_iterations {
        out.iterations = it + 1;
        // Two Gauss–Newton models of the Huber cost: the reweighted one (weights 1 or δ/|r|, a majoriser) and
        // the exact one (weights 1 or 0: the linear part of the loss has no curvature). The exact model
        // converges fast once the set of components beyond δ settles; the reweighted one is the safe fallback.
        let mut h_irls = Matrix3::<f64>::zeros();
        let mut h_exact = Matrix3::<f64>::zeros();
        let mut g = Vector3::<f64>::zeros();
        for v in views {
            let Some((px, jp)) = v.camera.project_with_jacobian(&v.to_camera(&x)) else {
                out.point = x;
                out.final_cost = cost;
                return out;
            };
            let j = jp * v.rotation;
            let r = px - v.pixel;
            for k in 0..2 {
                let rk = r[k];
                let jk = j.row(k).transpose();
                let jj = jk * jk.transpose();
                if rk.abs() <= delta {
                    h_irls += jj;
                    h_exact += jj;
                    g += jk * rk;
                } else {
                    h_irls += jj * (delta / rk.abs());
                    g += jk * (delta * rk.signum());
                }
            }
        }
        // Converged when even the reweighted model (a majoriser, so its prediction is a safe bound on what a step
        // can gain) predicts a decrease below the tolerance: trying damped steps there only burns cost
        // evaluations on rounding noise.
        if let Some(c) = h_irls.cholesky() {
            let predicted = 0.5 * g.dot(&c.solve(&g));
            // NaN predictions also stop.
            if predicted.is_nan() || predicted <= options.cost_tolerance * cost {
                break;
            }
        }
        let scale = Vector3::new(h_irls[(0, 0)], h_irls[(1, 1)], h_irls[(2, 2)]).map(|d| d.max(1e-12));
        let mut accepted = None;
        while accepted.is_none() && lambda < 1e12 {
            for (exact, h) in [(true, &h_exact), (false, &h_irls)] {
                let mut a = *h;
                for d in 0..3 {
                    a[(d, d)] += lambda * scale[d];
                }
                let Some(step) = a.cholesky().map(|c| -c.solve(&g)) else { continue };
                let trial = x + step;
                let trial_cost = matrix_cost(views, &trial, delta);
                if trial_cost < cost {
                    let predicted = -(g.dot(&step) + 0.5 * step.dot(&(h * step)));
                    let (mut best, mut best_cost, mut len) = (trial, trial_cost, step);
                    // Extrapolate along an accepted step while that keeps lowering the cost: the reweighted model
                    // is conservative along the flat valleys that outlier views create. An exact-model step that
                    // gained what its model predicted is a Newton step and needs no extrapolation.
                    let newton_like = exact && cost - trial_cost >= 0.5 * predicted;
                    for _ in 0..if newton_like { 0 } else { 30 } {
                        let further = best + len;
                        let c = matrix_cost(views, &further, delta);
                        if c.is_nan() || c >= best_cost {
                            break;
                        }
                        best = further;
                        best_cost = c;
                        len *= 2.0;
                    }
                    accepted = Some((best, best_cost, (best - x).norm()));
                    break;
                }
            }
            if accepted.is_none() {
                lambda *= 10.0;
            }
        }
        let Some((trial, trial_cost, step_norm)) = accepted else { break };
        let decrease = cost - trial_cost;
        x = trial;
        cost = trial_cost;
        lambda = (lambda * 0.1).max(1e-12);
        if decrease <= options.cost_tolerance * cost.max(f64::MIN_POSITIVE) || step_norm <= options.step_tolerance {
            break;
        }
    }
    out.point = x;
    out.final_cost = cost;
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Isometry3, Translation3, UnitQuaternion};
    use proptest::prelude::*;
    use trihands_geometry::{ImageSize, KannalaBrandt};

    fn rig() -> (Vec<AnyCamera>, Vec<Pose>) {
        let cam: AnyCamera =
            KannalaBrandt::new(900.0, 900.0, 960.0, 540.0, [0.03, 0.05, -0.05, 0.02], ImageSize::new(1920, 1080))
                .unwrap()
                .into();
        let poses = (0..4)
            .map(|i| {
                let yaw = -0.6 + 0.4 * i as f64;
                let rot = UnitQuaternion::from_euler_angles(0.0, yaw, 0.0);
                let centre = rot * nalgebra::Vector3::new(0.0, 0.0, -2.0);
                // camera_from_world maps the world origin to depth 2.
                Isometry3::from_parts(Translation3::from(-(rot.inverse() * centre)), rot.inverse())
            })
            .collect();
        (vec![cam; 4], poses)
    }

    proptest! {
        #[test]
        fn refinement_never_increases_cost_and_fits_outliers(
            noise in prop::collection::vec(-3.0f64..3.0, 8),
            outlier in 0usize..4, offset in 20.0f64..300.0,
            start_err in prop::collection::vec(-0.02f64..0.02, 3),
        ) {
            let (cams, poses) = rig();
            let truth = Vector3::new(0.05, -0.03, 0.1);
            let views: Vec<_> = (0..4).map(|i| {
                let pc = poses[i] * nalgebra::Point3::from(truth);
                let mut px = cams[i].project(&pc.coords).unwrap() + Vector2::new(noise[2 * i], noise[2 * i + 1]);
                if i == outlier { px.x += offset; }
                PixelView { camera: &cams[i], camera_from_world: &poses[i], pixel: px }
            }).collect();
            let start = truth + Vector3::new(start_err[0], start_err[1], start_err[2]);
            let r = refine_point(&views, &start, &HuberOptions::default());
            prop_assert!(r.final_cost <= r.initial_cost);
            prop_assert!((r.final_cost - huber_cost(&views, &r.point, 2.0)).abs() < 1e-9);
            // A local minimum: no small step in any axis direction lowers the cost.
            for d in 0..3 {
                for s in [-1e-5, 1e-5] {
                    let mut p = r.point;
                    p[d] += s;
                    prop_assert!(huber_cost(&views, &p, 2.0) >= r.final_cost - 1e-9, "not a minimum along {d}");
                }
            }
            // The robust fit stays near the truth despite one outlier camera.
            prop_assert!((r.point - truth).norm() < 0.06, "{}", (r.point - truth).norm());
        }
    }

    #[test]
    fn huber_matches_scipy_definition() {
        assert_eq!(huber(1.0, 2.0), 0.5);
        assert_eq!(huber(-3.0, 2.0), 2.0 * 3.0 - 2.0);
        // ½δ²·ρ((r/δ)²) with ρ(z) = 2√z − 1 beyond 1.
        let (r, d) = (7.5_f64, 2.0_f64);
        assert!((huber(r, d) - 0.5 * d * d * (2.0 * (r / d) - 1.0)).abs() < 1e-12);
    }
}
