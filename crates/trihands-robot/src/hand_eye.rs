//! Hand-eye calibration: solving AX = XB by Tsai–Lenz and by Park–Martin, for a camera on the gripper
//! (eye-in-hand, X = `gripper_from_camera`) or a static camera that sees a target on the gripper
//! (eye-to-hand, X = `base_from_camera`).
//!
//! Input: pairs of a gripper pose `base_from_gripper` (forward kinematics) and the calibration target's
//! pose in the camera `camera_from_target` (a board detector). The solvers follow OpenCV's
//! `cv::calibrateHandEye` (`CALIB_HAND_EYE_TSAI`, `CALIB_HAND_EYE_PARK`) step for step — every pair of
//! measurements (i < j) gives a motion, rotations are solved first, then translations by linear least
//! squares — so the results equal OpenCV's (checked against `fixtures/robot/hand_eye_golden.json`).
//! OpenCV's argument mapping: its `R_gripper2base` is `base_from_gripper` for eye-in-hand and the inverted
//! `gripper_from_base` for eye-to-hand; its `R_target2cam` is `camera_from_target`; its `R_cam2gripper` is X.
//!
//! Tsai–Lenz uses, as OpenCV does since 4.10 (PR #24897), only the motions whose modified Rodrigues
//! vectors `2·sin(θ/2)·n` (gripper and camera) have norms in [0.3, 1.7], i.e. rotations of about 17° to
//! 116°: smaller ones carry little information and larger ones break Tsai's equation 12. Where fewer than
//! two motions are left, OpenCV logs an error and returns the identity; here that is
//! [`HandEyeError::TooFewInformativeMotions`]. Park–Martin uses every motion.
//!
//! Residuals: with X solved, every pair gives the transform that should be constant — `base_from_target`
//! (eye-in-hand) or `gripper_from_target` (eye-to-hand). Their mean (translation mean, chordal rotation
//! mean) is reported as [`HandEyeCalibration::fixed`], and each pair's distance from it (rotation angle,
//! translation) as its residual.

use nalgebra::{
    DMatrix, DVector, Matrix3, Quaternion, Rotation3, SymmetricEigen, Translation3, UnitQuaternion, Vector3,
};
use trihands_geometry::Pose;

/// Fewest pairs the solvers accept (OpenCV's minimum: two independent motions need three poses).
pub const MIN_PAIRS: usize = 3;
/// Tsai–Lenz keeps a motion when both of its `2·sin(θ/2)` lie in this range (OpenCV's limits).
pub const TSAI_RODRIGUES_NORM_RANGE: (f64, f64) = (0.3, 1.7);
/// A gripper motion (between two pairs) counts as a rotation from this angle on (degrees).
pub const MIN_MOTION_ROTATION_DEG: f64 = 1.0;
/// The rotation axes of the gripper motions must spread by at least this angle (degrees): with all
/// rotations about one axis, the translation along it and the rotation about it are unobservable.
pub const MIN_AXIS_SPREAD_DEG: f64 = 2.0;

/// Where the camera is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum HandEyeMode {
    /// Camera on the gripper, target fixed in the base frame: X = `gripper_from_camera`.
    EyeInHand,
    /// Camera fixed, target on the gripper: X = `base_from_camera`.
    EyeToHand,
}

/// Which AX = XB solver.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum HandEyeMethod {
    /// R. Tsai, R. Lenz (1989): modified Rodrigues vectors, then linear translation.
    Tsai,
    /// F. Park, B. Martin (1994): rotation logarithms, closed-form rotation, then linear translation.
    Park,
}

/// One measurement: where the gripper was and where the camera saw the target.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandEyePair {
    /// Gripper pose in the arm base frame (forward kinematics).
    pub base_from_gripper: Pose,
    /// Target pose in the camera frame (board detector).
    pub camera_from_target: Pose,
}

/// How far one pair is from the solved, constant transform.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct PairResidual {
    /// Rotation angle between the pair's transform and the mean (rad).
    pub rotation_rad: f64,
    /// Distance between the pair's translation and the mean (m).
    pub translation_m: f64,
}

/// A solved hand-eye calibration.
#[derive(Debug, Clone, PartialEq)]
pub struct HandEyeCalibration {
    /// Camera placement.
    pub mode: HandEyeMode,
    /// Solver used.
    pub method: HandEyeMethod,
    /// X: `gripper_from_camera` (eye-in-hand) or `base_from_camera` (eye-to-hand).
    pub x: Pose,
    /// The mean constant transform: `base_from_target` (eye-in-hand) or `gripper_from_target` (eye-to-hand).
    pub fixed: Pose,
    /// One residual per input pair, in input order.
    pub residuals: Vec<PairResidual>,
    /// Root mean square of the rotation residuals (rad).
    pub rms_rotation_rad: f64,
    /// Root mean square of the translation residuals (m).
    pub rms_translation_m: f64,
    /// Spread of the gripper motions' rotation axes (rad; see [`MIN_AXIS_SPREAD_DEG`]).
    pub axis_spread_rad: f64,
}

/// Why a calibration could not be solved.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum HandEyeError {
    /// Fewer than [`MIN_PAIRS`] pairs.
    #[error("hand-eye calibration needs at least {needed} pairs, got {found}")]
    TooFewPairs {
        /// Pairs given.
        found: usize,
        /// Pairs needed.
        needed: usize,
    },
    /// A pose holds NaN or infinite values.
    #[error("pair {index}: non-finite {what}")]
    NonFinite {
        /// 0-based pair index.
        index: usize,
        /// Which pose.
        what: &'static str,
    },
    /// The gripper motions do not rotate about at least two distinct axes.
    #[error(
        "degenerate gripper motions: {rotating} of {motions} motions rotate by ≥ {MIN_MOTION_ROTATION_DEG}°, their axes \
         spread by {spread_deg:.3}° (at least {MIN_AXIS_SPREAD_DEG}° about two distinct axes is needed; rotate the gripper \
         about different axes between poses)"
    )]
    DegenerateMotion {
        /// Motions (pairs of measurements) considered.
        motions: usize,
        /// Motions with a rotation of at least [`MIN_MOTION_ROTATION_DEG`].
        rotating: usize,
        /// Spread of their axes (degrees).
        spread_deg: f64,
    },
    /// Tsai–Lenz needs two motions of about 17° to 116° ([`TSAI_RODRIGUES_NORM_RANGE`]).
    #[error(
        "Tsai–Lenz: only {usable} of {motions} motions rotate by about 17° to 116° (2 are needed); include larger rotations \
         between poses or use Park–Martin"
    )]
    TooFewInformativeMotions {
        /// Motions considered.
        motions: usize,
        /// Motions inside the range.
        usable: usize,
    },
    /// The linear algebra failed (an SVD or eigen-decomposition without a usable result).
    #[error("hand-eye solver failed: {0}")]
    Numerical(String),
}

/// One motion between measurements i and j (i < j), in OpenCV's notation: `a` = Hg_j⁻¹·Hg_i (gripper),
/// `b` = Hc_j·Hc_i⁻¹ (camera), so that a·X = X·b.
struct Motion {
    a: Pose,
    b: Pose,
}

fn finite(p: &Pose) -> bool {
    p.translation.vector.iter().chain(p.rotation.coords.iter()).all(|v| v.is_finite())
}

/// Solves AX = XB for `pairs` (see the module docs for frames and residuals).
pub fn calibrate_hand_eye(
    pairs: &[HandEyePair],
    mode: HandEyeMode,
    method: HandEyeMethod,
) -> Result<HandEyeCalibration, HandEyeError> {
    if pairs.len() < MIN_PAIRS {
        return Err(HandEyeError::TooFewPairs { found: pairs.len(), needed: MIN_PAIRS });
    }
    for (index, p) in pairs.iter().enumerate() {
        if !finite(&p.base_from_gripper) {
            return Err(HandEyeError::NonFinite { index, what: "base_from_gripper" });
        }
        if !finite(&p.camera_from_target) {
            return Err(HandEyeError::NonFinite { index, what: "camera_from_target" });
        }
    }
    // OpenCV's Hg: base_from_gripper (eye-in-hand) or its inverse (eye-to-hand); Hc: camera_from_target.
    let hg: Vec<Pose> = pairs
        .iter()
        .map(|p| match mode {
            HandEyeMode::EyeInHand => p.base_from_gripper,
            HandEyeMode::EyeToHand => p.base_from_gripper.inverse(),
        })
        .collect();
    let hc: Vec<Pose> = pairs.iter().map(|p| p.camera_from_target).collect();
    let mut motions = Vec::with_capacity(pairs.len() * (pairs.len() - 1) / 2);
    for i in 0..pairs.len() {
        for j in i + 1..pairs.len() {
            if let (Some(gi), Some(gj), Some(ci), Some(cj)) = (hg.get(i), hg.get(j), hc.get(i), hc.get(j)) {
                motions.push(Motion { a: gj.inverse() * gi, b: cj * ci.inverse() });
            }
        }
    }
    let axis_spread_rad = check_motions(motions.iter())?;
    let (rotation, used) = match method {
        HandEyeMethod::Tsai => {
            let (lo, hi) = TSAI_RODRIGUES_NORM_RANGE;
            let inside = |q: &UnitQuaternion<f64>| (lo..=hi).contains(&modified_rodrigues(q).norm());
            let used: Vec<&Motion> =
                motions.iter().filter(|m| inside(&m.a.rotation) && inside(&m.b.rotation)).collect();
            if used.len() < 2 {
                return Err(HandEyeError::TooFewInformativeMotions { motions: motions.len(), usable: used.len() });
            }
            // The motions kept must still turn about two distinct axes.
            check_motions(used.iter().copied())?;
            (tsai_rotation(&used)?, used)
        }
        HandEyeMethod::Park => (park_rotation(&motions)?, motions.iter().collect()),
    };
    let translation = solve_translation(&used, &rotation)?;
    let x = Pose::from_parts(Translation3::from(translation), rotation);
    let constants: Vec<Pose> = hg.iter().zip(&hc).map(|(g, c)| g * x * c).collect();
    let fixed = mean_pose(&constants)?;
    let residuals: Vec<PairResidual> = constants
        .iter()
        .map(|c| PairResidual {
            rotation_rad: fixed.rotation.angle_to(&c.rotation),
            translation_m: (c.translation.vector - fixed.translation.vector).norm(),
        })
        .collect();
    let n = residuals.len() as f64;
    let rms = |f: fn(&PairResidual) -> f64| (residuals.iter().map(|r| f(r).powi(2)).sum::<f64>() / n).sqrt();
    Ok(HandEyeCalibration {
        mode,
        method,
        x,
        fixed,
        rms_rotation_rad: rms(|r| r.rotation_rad),
        rms_translation_m: rms(|r| r.translation_m),
        residuals,
        axis_spread_rad,
    })
}

/// Refuses motions that do not rotate about two distinct axes; returns the axes' spread (rad): for
/// S = Σ n·nᵀ over the unit axes with eigenvalues λ1 ≥ λ2, 2·atan(√(λ2/λ1)) — the angle between the axes
/// when there are two.
fn check_motions<'a>(motions: impl Iterator<Item = &'a Motion>) -> Result<f64, HandEyeError> {
    let mut s = Matrix3::zeros();
    let mut rotating = 0;
    let mut count = 0;
    for m in motions {
        count += 1;
        if let Some((axis, angle)) = m.a.rotation.axis_angle()
            && angle >= MIN_MOTION_ROTATION_DEG.to_radians()
        {
            s += axis.into_inner() * axis.into_inner().transpose();
            rotating += 1;
        }
    }
    let mut eig: Vec<f64> = SymmetricEigen::new(s).eigenvalues.iter().copied().collect();
    eig.sort_by(|a, b| b.total_cmp(a));
    let (l1, l2) = (eig.first().copied().unwrap_or(0.0), eig.get(1).copied().unwrap_or(0.0));
    let spread = if l1 > 0.0 { 2.0 * (l2.max(0.0) / l1).sqrt().atan() } else { 0.0 };
    if rotating < 2 || spread.is_nan() || spread < MIN_AXIS_SPREAD_DEG.to_radians() {
        return Err(HandEyeError::DegenerateMotion { motions: count, rotating, spread_deg: spread.to_degrees() });
    }
    Ok(spread)
}

/// `2·sin(θ/2)·n` of a rotation, from its quaternion with w ≥ 0.
fn modified_rodrigues(q: &UnitQuaternion<f64>) -> Vector3<f64> {
    let v = q.imag();
    2.0 * if q.w < 0.0 { -v } else { v }
}

fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// Linear least squares (the solution OpenCV's `DECOMP_SVD` gives for a full-rank system), by Householder
/// QR: backward stable, and the full rank is checked on R's diagonal.
fn least_squares(a: DMatrix<f64>, b: DVector<f64>) -> Result<Vector3<f64>, HandEyeError> {
    if a.nrows() < 3 || a.ncols() != 3 || b.len() != a.nrows() {
        return Err(HandEyeError::Numerical("fewer than 3 equations".into()));
    }
    let scale = a.amax().max(f64::MIN_POSITIVE);
    let qr = a.qr();
    // Thin QR of an m×3 matrix (m ≥ 3): R is 3×3 and Qᵀ·b has 3 rows.
    let (r, rhs) = (qr.r(), qr.q().transpose() * b);
    let r = Matrix3::from_fn(|i, j| r[(i, j)]);
    let rhs = Vector3::new(rhs[0], rhs[1], rhs[2]);
    if (0..3).any(|i| r[(i, i)].is_nan() || r[(i, i)].abs() <= 1e-12 * scale) {
        return Err(HandEyeError::Numerical("the linear system is rank-deficient".into()));
    }
    let v = r.solve_upper_triangular(&rhs).unwrap_or_else(|| Vector3::repeat(f64::NAN));
    if v.iter().all(|c| c.is_finite()) { Ok(v) } else { Err(HandEyeError::Numerical("non-finite solution".into())) }
}

/// Tsai–Lenz: skew(Pg + Pc)·P' = Pc − Pg per motion, P = 2·P'/√(1 + |P'|²) (Tsai's eq. 12–14).
fn tsai_rotation(motions: &[&Motion]) -> Result<UnitQuaternion<f64>, HandEyeError> {
    let k = motions.len();
    let mut a = DMatrix::zeros(3 * k, 3);
    let mut b = DVector::zeros(3 * k);
    for (idx, m) in motions.iter().enumerate() {
        let pg = modified_rodrigues(&m.a.rotation);
        let pc = modified_rodrigues(&m.b.rotation);
        a.view_mut((3 * idx, 0), (3, 3)).copy_from(&skew(&(pg + pc)));
        b.rows_mut(3 * idx, 3).copy_from(&(pc - pg));
    }
    let p_prime = least_squares(a, b)?;
    // q = P/2 is the vector part of the unit quaternion with w = √(1 − |q|²) ≥ 0.
    let q = p_prime / (1.0 + p_prime.norm_squared()).sqrt();
    let w = (1.0 - q.norm_squared()).max(0.0).sqrt();
    Ok(UnitQuaternion::from_quaternion(Quaternion::new(w, q.x, q.y, q.z)))
}

/// Park–Martin: M = Σ β·αᵀ over the rotation logarithms (α gripper, β camera); OpenCV's
/// R = (MᵀM)^(−1/2)·Mᵀ equals V·Uᵀ for M = U·S·Vᵀ, which is computed here from the SVD of M itself (not of
/// MᵀM, whose condition number is squared), with the sign of the last singular direction fixed so that R is
/// a proper rotation (this also settles a rank-2 M, e.g. from three poses).
fn park_rotation(motions: &[Motion]) -> Result<UnitQuaternion<f64>, HandEyeError> {
    let mut m = Matrix3::zeros();
    for mo in motions {
        m += mo.b.rotation.scaled_axis() * mo.a.rotation.scaled_axis().transpose();
    }
    let svd = m.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return Err(HandEyeError::Numerical("SVD of Park–Martin's M failed".into()));
    };
    let mut singular: Vec<(f64, usize)> = svd.singular_values.iter().copied().zip(0..).collect();
    singular.sort_by(|a, b| b.0.total_cmp(&a.0));
    let (largest, second) = (singular.first().map_or(0.0, |s| s.0), singular.get(1).map_or(0.0, |s| s.0));
    if second.is_nan() || second <= 1e-12 * largest {
        return Err(HandEyeError::Numerical(format!("Park–Martin's M has rank < 2 ({:?})", svd.singular_values)));
    }
    let v = v_t.transpose();
    let mut d = Vector3::repeat(1.0);
    if (v * u.transpose()).determinant() < 0.0
        && let Some((_, smallest)) = singular.last()
    {
        d[*smallest] = -1.0;
    }
    let r = v * Matrix3::from_diagonal(&d) * u.transpose();
    if !r.iter().all(|x| x.is_finite()) {
        return Err(HandEyeError::Numerical("Park–Martin rotation is not finite".into()));
    }
    Ok(UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r)))
}

/// (Rg − I)·t = R·tc − tg per motion (Tsai's eq. 15; Park–Martin's system, negated).
fn solve_translation(motions: &[&Motion], r: &UnitQuaternion<f64>) -> Result<Vector3<f64>, HandEyeError> {
    let k = motions.len();
    let mut a = DMatrix::zeros(3 * k, 3);
    let mut b = DVector::zeros(3 * k);
    for (idx, m) in motions.iter().enumerate() {
        let rg = m.a.rotation.to_rotation_matrix().into_inner();
        a.view_mut((3 * idx, 0), (3, 3)).copy_from(&(rg - Matrix3::identity()));
        b.rows_mut(3 * idx, 3).copy_from(&(r * m.b.translation.vector - m.a.translation.vector));
    }
    least_squares(a, b)
}

/// Translation mean and chordal rotation mean (the rotation nearest to the sum of the rotation matrices).
fn mean_pose(poses: &[Pose]) -> Result<Pose, HandEyeError> {
    let n = poses.len() as f64;
    let t = poses.iter().map(|p| p.translation.vector).sum::<Vector3<f64>>() / n;
    let sum: Matrix3<f64> = poses.iter().map(|p| p.rotation.to_rotation_matrix().into_inner()).sum();
    let svd = sum.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return Err(HandEyeError::Numerical("SVD of the rotation sum failed".into()));
    };
    let d = if (u * v_t).determinant() < 0.0 { -1.0 } else { 1.0 };
    let r = u * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * v_t;
    Ok(Pose::from_parts(
        Translation3::from(t),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r)),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose(axis: [f64; 3], angle: f64, t: [f64; 3]) -> Pose {
        let axis = nalgebra::Unit::new_normalize(Vector3::from(axis));
        Pose::from_parts(Translation3::from(Vector3::from(t)), UnitQuaternion::from_axis_angle(&axis, angle))
    }

    fn eye_in_hand_pairs(grippers: &[Pose], x: &Pose, base_from_target: &Pose) -> Vec<HandEyePair> {
        grippers
            .iter()
            .map(|g| HandEyePair {
                base_from_gripper: *g,
                camera_from_target: x.inverse() * g.inverse() * base_from_target,
            })
            .collect()
    }

    #[test]
    fn too_few_pairs_and_non_finite_poses_are_refused() {
        let x = pose([0.0, 0.0, 1.0], 0.3, [0.0, 0.0, 0.05]);
        let target = pose([1.0, 0.0, 0.0], 0.2, [0.4, 0.0, 0.0]);
        let grippers = [pose([1.0, 0.0, 0.0], 0.4, [0.3, 0.0, 0.3]), pose([0.0, 1.0, 0.0], 0.5, [0.3, 0.1, 0.3])];
        let pairs = eye_in_hand_pairs(&grippers, &x, &target);
        let err = calibrate_hand_eye(&pairs, HandEyeMode::EyeInHand, HandEyeMethod::Tsai).unwrap_err();
        assert_eq!(err, HandEyeError::TooFewPairs { found: 2, needed: 3 });
        let mut pairs = eye_in_hand_pairs(&[grippers[0], grippers[1], grippers[0]], &x, &target);
        pairs[2].camera_from_target.translation.vector.x = f64::NAN;
        let err = calibrate_hand_eye(&pairs, HandEyeMode::EyeInHand, HandEyeMethod::Park).unwrap_err();
        assert_eq!(err, HandEyeError::NonFinite { index: 2, what: "camera_from_target" });
    }

    #[test]
    fn rotations_about_one_axis_are_degenerate() {
        let x = pose([0.0, 0.0, 1.0], 0.3, [0.0, 0.0, 0.05]);
        let target = pose([1.0, 0.0, 0.0], 0.2, [0.4, 0.0, 0.0]);
        // Every gripper pose turns about the same base z axis (only J1 moves).
        let grippers: Vec<Pose> = (0..5).map(|k| pose([0.0, 0.0, 1.0], 0.2 * f64::from(k), [0.0; 3])).collect();
        let pairs = eye_in_hand_pairs(&grippers, &x, &target);
        for method in [HandEyeMethod::Tsai, HandEyeMethod::Park] {
            let err = calibrate_hand_eye(&pairs, HandEyeMode::EyeInHand, method).unwrap_err();
            assert!(matches!(err, HandEyeError::DegenerateMotion { rotating: 10, .. }), "{err}");
        }
        // Pure translations rotate nothing at all.
        let grippers: Vec<Pose> = (0..4).map(|k| pose([0.0, 0.0, 1.0], 0.0, [0.1 * f64::from(k), 0.0, 0.0])).collect();
        let err =
            calibrate_hand_eye(&eye_in_hand_pairs(&grippers, &x, &target), HandEyeMode::EyeInHand, HandEyeMethod::Tsai)
                .unwrap_err();
        assert!(matches!(err, HandEyeError::DegenerateMotion { rotating: 0, .. }), "{err}");
    }

    #[test]
    fn residuals_grow_with_a_perturbed_pair() {
        let x = pose([0.1, 0.2, 1.0], 0.4, [0.03, -0.02, 0.06]);
        let target = pose([1.0, 0.0, 0.3], 0.2, [0.4, 0.0, 0.0]);
        let grippers = [
            pose([1.0, 0.0, 0.0], 0.4, [0.3, 0.0, 0.3]),
            pose([0.0, 1.0, 0.0], 0.5, [0.3, 0.1, 0.3]),
            pose([0.3, 0.2, 1.0], 0.7, [0.2, 0.1, 0.35]),
            pose([1.0, -1.0, 0.0], 0.6, [0.25, -0.1, 0.3]),
        ];
        let mut pairs = eye_in_hand_pairs(&grippers, &x, &target);
        let exact = calibrate_hand_eye(&pairs, HandEyeMode::EyeInHand, HandEyeMethod::Park).expect("solves");
        assert!(exact.rms_translation_m < 1e-12 && exact.rms_rotation_rad < 1e-12);
        assert!((exact.fixed.to_homogeneous() - target.to_homogeneous()).amax() < 1e-12);
        pairs[1].camera_from_target.translation.vector.y += 0.002;
        let noisy = calibrate_hand_eye(&pairs, HandEyeMode::EyeInHand, HandEyeMethod::Park).expect("solves");
        assert!(noisy.rms_translation_m > 1e-4, "{}", noisy.rms_translation_m);
        assert_eq!(noisy.residuals.len(), 4);
    }
}
