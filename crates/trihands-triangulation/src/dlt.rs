//! Direct linear transform (DLT) triangulation, exactly as OpenCV's `triangulatePoints` and aniposelib's
//! `triangulate` compute it (cameras.md §6.1): for each view i with a projection `P_i` (3×4) and an
//! observation `(x_i, y_i)`, stack the rows `x_i·P_i⁽³⁾ − P_i⁽¹⁾` and `y_i·P_i⁽³⁾ − P_i⁽²⁾` into `A` (2N×4)
//! and take the right singular vector of the smallest singular value. No Hartley normalisation, weights
//! or cheirality check — with `P = [R|t]` the observations are undistorted normalised coordinates.
//!
//! Three solvers give the same answer (to ~1e-12 m on the golden fixtures):
//! * [`DltSolver::Svd`]: SVD of the stacked 2N×4 matrix (the reference; allocates).
//! * [`DltSolver::Eigen`]: symmetric eigen-decomposition of the 4×4 normal matrix `M = AᵀA`.
//! * [`DltSolver::InverseIteration`] (default): inverse iteration on `M` (shift 0, a 1e-14·tr(M) ridge so
//!   the Cholesky factor exists when the views agree exactly), started at the inhomogeneous solution
//!   `X̃₄ = 1` (which is `M⁻¹e₄` up to scale). Its contraction per step is λ₁/λ₂, tiny for triangulation, so 2–3 steps reach the
//!   machine-precision eigenvector. Falls back to `Eigen` if the factorisation fails or it does not converge.
//!
//! Because `M` is a sum of per-view terms, a camera-subset search builds each view's 4×4 term once
//! ([`NormalTerm`]) and sums the terms of a subset instead of re-stacking `A`.

use nalgebra::{DMatrix, Matrix3x4, Matrix4, Vector2, Vector3, Vector4};
use serde::{Deserialize, Serialize};

/// How the smallest-eigenvector problem of the DLT is solved.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DltSolver {
    /// SVD of the stacked 2N×4 matrix.
    Svd,
    /// Symmetric eigen-decomposition of `AᵀA`.
    Eigen,
    /// Inverse iteration on `AᵀA` (fastest; see the module docs).
    #[default]
    InverseIteration,
}

/// The two DLT rows of one view.
pub fn dlt_rows(projection: &Matrix3x4<f64>, observation: &Vector2<f64>) -> [Vector4<f64>; 2] {
    let p1 = projection.row(0).transpose();
    let p2 = projection.row(1).transpose();
    let p3 = projection.row(2).transpose();
    [p3 * observation.x - p1, p3 * observation.y - p2]
}

/// One view's contribution `a₁a₁ᵀ + a₂a₂ᵀ` to the DLT normal matrix `AᵀA`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NormalTerm(pub Matrix4<f64>);

impl NormalTerm {
    /// The term of a view with projection `P` and observation `(x, y)`.
    pub fn new(projection: &Matrix3x4<f64>, observation: &Vector2<f64>) -> Self {
        let [a1, a2] = dlt_rows(projection, observation);
        // The 10 distinct entries of the symmetric sum, mirrored.
        let mut m = Matrix4::zeros();
        for c in 0..4 {
            for r in c..4 {
                let v = a1[r] * a1[c] + a2[r] * a2[c];
                m[(r, c)] = v;
                m[(c, r)] = v;
            }
        }
        Self(m)
    }
}

/// Homogeneous DLT solution (unit norm, sign as the solver returns it) by SVD of the stacked `A`.
/// `None` with fewer than two views or non-finite input.
pub fn dlt_homogeneous_svd(projections: &[Matrix3x4<f64>], observations: &[Vector2<f64>]) -> Option<Vector4<f64>> {
    let n = projections.len().min(observations.len());
    if n < 2 {
        return None;
    }
    // With exactly two views A is 4×4; with more it is tall. Pad to at least 4 rows (always true for n ≥ 2).
    let mut a = DMatrix::<f64>::zeros(2 * n, 4);
    for (i, (p, x)) in projections.iter().zip(observations).enumerate() {
        let [r1, r2] = dlt_rows(p, x);
        for c in 0..4 {
            a[(2 * i, c)] = r1[c];
            a[(2 * i + 1, c)] = r2[c];
        }
    }
    if !a.iter().all(|v| v.is_finite()) {
        return None;
    }
    let svd = a.svd(false, true);
    let v_t = svd.v_t?;
    let (k, _) = svd.singular_values.iter().enumerate().min_by(|a, b| a.1.total_cmp(b.1))?;
    let row = v_t.row(k);
    Some(Vector4::new(row[0], row[1], row[2], row[3]))
}

/// Smallest eigenvector (unit norm) of a symmetric positive semi-definite 4×4 matrix.
pub fn smallest_eigenvector(m: &Matrix4<f64>, solver: DltSolver) -> Option<Vector4<f64>> {
    if !m.iter().all(|v| v.is_finite()) {
        return None;
    }
    match solver {
        DltSolver::InverseIteration => inverse_iteration(m).or_else(|| eigen_smallest(m)),
        DltSolver::Eigen | DltSolver::Svd => eigen_smallest(m),
    }
}

fn eigen_smallest(m: &Matrix4<f64>) -> Option<Vector4<f64>> {
    let eig = m.symmetric_eigen();
    let (k, _) = eig.eigenvalues.iter().enumerate().min_by(|a, b| a.1.total_cmp(b.1))?;
    let v = eig.eigenvectors.column(k).into_owned();
    v.iter().all(|x| x.is_finite()).then_some(v)
}

fn inverse_iteration(m: &Matrix4<f64>) -> Option<Vector4<f64>> {
    let ridge = 1e-14 * m.trace().max(f64::MIN_POSITIVE);
    let shifted = m + Matrix4::identity() * ridge;
    let chol = shifted.cholesky()?;
    // Start at the inhomogeneous solution (X̃₄ = 1): with M₃₃x = −m₃₄, M·(x, 1) = s·e₄ for the Schur complement
    // s, so M⁻¹e₄ is that solution up to scale — one solve with the factor already at hand.
    let mut v = chol.solve(&Vector4::new(0.0, 0.0, 0.0, 1.0));
    let norm = v.norm();
    if !(norm.is_finite() && norm > 0.0) {
        return None;
    }
    v /= norm;
    // Converges linearly by ρ = λ₁/λ₂ per step: 2–3 steps normally, more when a gross outlier makes the two
    // smallest eigenvalues comparable. The error left after a step of length e is about e·ρ/(1 − ρ), with ρ
    // estimated from the last two step lengths, so iteration stops once that is below 1e-15.
    let mut previous = f64::INFINITY;
    for _ in 0..200 {
        let mut w = chol.solve(&v);
        let norm = w.norm();
        if !(norm.is_finite() && norm > 0.0) {
            return None;
        }
        w /= norm;
        if w.dot(&v) < 0.0 {
            w = -w;
        }
        let step = (w - v).norm();
        v = w;
        let rho = step / previous;
        if step < 1e-15 || (previous.is_finite() && rho < 0.5 && step * rho / (1.0 - rho) < 1e-15) {
            return Some(v);
        }
        previous = step;
    }
    None
}

/// Dehomogenises `X̃` to a 3-D point; `None` at (or numerically at) infinity.
pub fn dehomogenize(x: &Vector4<f64>) -> Option<Vector3<f64>> {
    let scale = x.fixed_rows::<3>(0).norm();
    if x.w.is_nan() || x.w.abs() <= 1e-12 * scale {
        return None;
    }
    let p = x.fixed_rows::<3>(0) / x.w;
    p.iter().all(|v| v.is_finite()).then_some(p)
}

/// Triangulates one point from ≥ 2 views (`P_i`, observation in the coordinates `P_i` expects).
pub fn triangulate(
    projections: &[Matrix3x4<f64>],
    observations: &[Vector2<f64>],
    solver: DltSolver,
) -> Option<Vector3<f64>> {
    let n = projections.len().min(observations.len());
    if n < 2 {
        return None;
    }
    match solver {
        DltSolver::Svd => dehomogenize(&dlt_homogeneous_svd(projections, observations)?),
        _ => {
            let mut m = Matrix4::zeros();
            for (p, x) in projections.iter().zip(observations).take(n) {
                m += NormalTerm::new(p, x).0;
            }
            dehomogenize(&smallest_eigenvector(&m, solver)?)
        }
    }
}

/// Triangulates from an accumulated normal matrix (the sum of ≥ 2 [`NormalTerm`]s).
pub fn triangulate_normal(m: &Matrix4<f64>, solver: DltSolver) -> Option<Vector3<f64>> {
    let solver = if solver == DltSolver::Svd { DltSolver::Eigen } else { solver };
    dehomogenize(&smallest_eigenvector(m, solver)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Rotation3, Vector3};
    use proptest::prelude::*;

    fn projection(yaw: f64, pitch: f64, t: Vector3<f64>) -> Matrix3x4<f64> {
        let r = Rotation3::from_euler_angles(pitch, yaw, 0.0).into_inner();
        let mut p = Matrix3x4::zeros();
        p.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
        p.fixed_view_mut::<3, 1>(0, 3).copy_from(&t);
        p
    }

    fn observe(p: &Matrix3x4<f64>, x: &Vector3<f64>) -> Vector2<f64> {
        let c = p * x.push(1.0);
        Vector2::new(c.x / c.z, c.y / c.z)
    }

    proptest! {
        #[test]
        fn solvers_agree_and_recover_noise_free_points(
            px in -0.3f64..0.3, py in -0.3f64..0.3, pz in -0.3f64..0.3,
            noise in prop::collection::vec(-2e-3f64..2e-3, 12),
            yaws in prop::collection::vec(-0.6f64..0.6, 6),
        ) {
            let x = Vector3::new(px, py, pz);
            let ps: Vec<_> = yaws.iter().enumerate().map(|(i, &y)| projection(y, 0.1 * i as f64 - 0.2, Vector3::new(0.1 * i as f64, -0.05, 2.0))).collect();
            let clean: Vec<_> = ps.iter().map(|p| observe(p, &x)).collect();
            for solver in [DltSolver::Svd, DltSolver::Eigen, DltSolver::InverseIteration] {
                let est = triangulate(&ps, &clean, solver).unwrap();
                prop_assert!((est - x).norm() < 1e-9, "{solver:?} {est} {x}");
            }
            let noisy: Vec<_> = clean.iter().enumerate().map(|(i, o)| o + Vector2::new(noise[2 * i], noise[2 * i + 1])).collect();
            let a = triangulate(&ps, &noisy, DltSolver::Svd).unwrap();
            let b = triangulate(&ps, &noisy, DltSolver::Eigen).unwrap();
            let c = triangulate(&ps, &noisy, DltSolver::InverseIteration).unwrap();
            prop_assert!((a - b).norm() < 1e-9 && (a - c).norm() < 1e-9, "{a} {b} {c}");
        }
    }

    #[test]
    fn degenerate_inputs_give_none() {
        let p = projection(0.0, 0.0, Vector3::new(0.0, 0.0, 2.0));
        assert!(triangulate(&[p], &[Vector2::zeros()], DltSolver::InverseIteration).is_none());
        let nan = Vector2::new(f64::NAN, 0.0);
        assert!(triangulate(&[p, p], &[nan, nan], DltSolver::Svd).is_none());
        assert!(triangulate(&[p, p], &[nan, nan], DltSolver::InverseIteration).is_none());
    }
}
