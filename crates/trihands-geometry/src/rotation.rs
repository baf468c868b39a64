//! Rotation conversions: matrices, unit quaternions in both file orders, axis-angle, the continuous 6D
//! representation (Zhou et al.: first two columns, Gram–Schmidt back) and the AgileX Piper Euler convention.

use nalgebra::{Matrix3, Rotation3, Unit, UnitQuaternion, Vector3};

use crate::error::{GeometryError, Result};

/// Accepted |‖q‖ − 1| for quaternions read from files (they are usually printed with ~9 digits).
pub const QUATERNION_NORM_TOLERANCE: f64 = 1e-4;

/// Quaternion from `[w, x, y, z]` (Aria calibration JSON order). Errors when not unit length.
pub fn quat_from_wxyz(wxyz: [f64; 4]) -> Result<UnitQuaternion<f64>> {
    let [w, x, y, z] = wxyz;
    checked_unit_quaternion(nalgebra::Quaternion::new(w, x, y, z), wxyz)
}

/// Quaternion from `[x, y, z, w]` (gopro_calibs.csv, closed_loop_trajectory.csv, Eigen `coeffs()`).
pub fn quat_from_xyzw(xyzw: [f64; 4]) -> Result<UnitQuaternion<f64>> {
    let [x, y, z, w] = xyzw;
    checked_unit_quaternion(nalgebra::Quaternion::new(w, x, y, z), xyzw)
}

fn checked_unit_quaternion(q: nalgebra::Quaternion<f64>, raw: [f64; 4]) -> Result<UnitQuaternion<f64>> {
    let norm = q.norm();
    if !norm.is_finite() || (norm - 1.0).abs() > QUATERNION_NORM_TOLERANCE {
        return Err(GeometryError::NonUnitQuaternion { quat: raw, norm, tolerance: QUATERNION_NORM_TOLERANCE });
    }
    // Renormalise the small print error away.
    Ok(UnitQuaternion::from_quaternion(q))
}

/// `[w, x, y, z]` of a unit quaternion.
pub fn quat_to_wxyz(q: &UnitQuaternion<f64>) -> [f64; 4] {
    [q.w, q.i, q.j, q.k]
}

/// `[x, y, z, w]` of a unit quaternion.
pub fn quat_to_xyzw(q: &UnitQuaternion<f64>) -> [f64; 4] {
    [q.i, q.j, q.k, q.w]
}

/// Rotation of angle ‖v‖ about v/‖v‖ (the MANO / OpenCV `rvec` convention).
pub fn rotation_from_axis_angle(axis_angle: &Vector3<f64>) -> Rotation3<f64> {
    Rotation3::new(*axis_angle)
}

/// Axis-angle vector of a rotation, angle in [0, π].
pub fn axis_angle_from_rotation(rotation: &Rotation3<f64>) -> Vector3<f64> {
    rotation.scaled_axis()
}

/// Rotation from a 3×3 matrix, checked to be orthonormal with det +1 within `tolerance`.
pub fn rotation_from_matrix(m: &Matrix3<f64>, tolerance: f64) -> Result<Rotation3<f64>> {
    let error = (m.transpose() * m - Matrix3::identity()).norm() + (m.determinant() - 1.0).abs();
    if !error.is_finite() || error > tolerance {
        return Err(GeometryError::NotARotation { error });
    }
    Ok(Rotation3::from_matrix_unchecked(*m))
}

/// The continuous 6D representation: the first two columns, column-major
/// `[r00, r10, r20, r01, r11, r21]`.
pub fn rotation_to_6d(rotation: &Rotation3<f64>) -> [f64; 6] {
    let m = rotation.matrix();
    [m[(0, 0)], m[(1, 0)], m[(2, 0)], m[(0, 1)], m[(1, 1)], m[(2, 1)]]
}

/// Back from the 6D representation by Gram–Schmidt: b1 = a1/‖a1‖, b2 = normalise(a2 − (b1·a2)b1), b3 = b1 × b2.
/// Errors when the columns are zero or parallel.
pub fn rotation_from_6d(six: &[f64; 6]) -> Result<Rotation3<f64>> {
    let a1 = Vector3::new(six[0], six[1], six[2]);
    let a2 = Vector3::new(six[3], six[4], six[5]);
    let n1 = a1.norm();
    if !n1.is_finite() || n1 < 1e-12 {
        return Err(GeometryError::Degenerate6d);
    }
    let b1 = a1 / n1;
    let a2_orth = a2 - b1 * b1.dot(&a2);
    let n2 = a2_orth.norm();
    if !n2.is_finite() || n2 < 1e-12 * a2.norm().max(1.0) {
        return Err(GeometryError::Degenerate6d);
    }
    let b2 = a2_orth / n2;
    let b3 = b1.cross(&b2);
    Ok(Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[b1, b2, b3])))
}

/// The Piper's end-pose Euler angles (fixed axes X-Y-Z): R = Rz(rz)·Ry(ry)·Rx(rx), radians.
pub fn rotation_from_piper_euler(rx: f64, ry: f64, rz: f64) -> Rotation3<f64> {
    let x = Rotation3::from_axis_angle(&Vector3::x_axis(), rx);
    let y = Rotation3::from_axis_angle(&Vector3::y_axis(), ry);
    let z = Rotation3::from_axis_angle(&Vector3::z_axis(), rz);
    z * y * x
}

/// Inverse of [`rotation_from_piper_euler`], as the vendor SDK extracts it:
/// rx = atan2(r32, r33), ry = atan2(−r31, √(r11²+r21²)), rz = atan2(r21, r11). Returns `(rx, ry, rz)`.
/// Near ry = ±90° (gimbal lock, √(r11²+r21²) < 1e-9) the SDK's choice rz = 0 is made and rx absorbs the rest.
pub fn piper_euler_from_rotation(rotation: &Rotation3<f64>) -> (f64, f64, f64) {
    let m = rotation.matrix();
    let cy = m[(0, 0)].hypot(m[(1, 0)]);
    let ry = (-m[(2, 0)]).atan2(cy);
    if cy < 1e-9 {
        // R = Ry(±90°)·Rx(rx'): use the top row, which is then (0, ±sin rx', ±cos rx') up to sign.
        let rx = if ry > 0.0 { m[(0, 1)].atan2(m[(1, 1)]) } else { (-m[(0, 1)]).atan2(m[(1, 1)]) };
        return (rx, ry, 0.0);
    }
    let rx = m[(2, 1)].atan2(m[(2, 2)]);
    let rz = m[(1, 0)].atan2(m[(0, 0)]);
    (rx, ry, rz)
}

/// A unit axis helper for tests and callers building rotations about arbitrary axes.
pub fn rotation_about(axis: &Vector3<f64>, angle: f64) -> Option<Rotation3<f64>> {
    Unit::try_new(*axis, 1e-12).map(|a| Rotation3::from_axis_angle(&a, angle))
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use proptest::prelude::*;

    fn any_rotation() -> impl Strategy<Value = Rotation3<f64>> {
        (-1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0)
            .prop_filter("non-zero", |(a, b, c, d)| a * a + b * b + c * c + d * d > 1e-3)
            .prop_map(|(w, x, y, z)| {
                UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z)).to_rotation_matrix()
            })
    }

    proptest! {
        #[test]
        fn quaternion_orders_round_trip(r in any_rotation()) {
            let q = UnitQuaternion::from_rotation_matrix(&r);
            let a = quat_from_wxyz(quat_to_wxyz(&q)).unwrap();
            let b = quat_from_xyzw(quat_to_xyzw(&q)).unwrap();
            prop_assert!(a.angle_to(&q) < 1e-12);
            prop_assert!(b.angle_to(&q) < 1e-12);
        }

        #[test]
        fn axis_angle_round_trip(r in any_rotation()) {
            let back = rotation_from_axis_angle(&axis_angle_from_rotation(&r));
            prop_assert!((back.matrix() - r.matrix()).norm() < 1e-9);
        }

        #[test]
        fn six_d_round_trip(r in any_rotation()) {
            let back = rotation_from_6d(&rotation_to_6d(&r)).unwrap();
            prop_assert!((back.matrix() - r.matrix()).norm() < 1e-12);
        }

        #[test]
        fn six_d_gram_schmidt_of_perturbed_columns_is_a_rotation(r in any_rotation(), s in 0.1f64..10.0, e in -0.2f64..0.2) {
            let mut six = rotation_to_6d(&r);
            for v in six.iter_mut().take(3) { *v *= s; }
            six[3] += e;
            let back = rotation_from_6d(&six).unwrap();
            prop_assert!(rotation_from_matrix(back.matrix(), 1e-9).is_ok());
            // The first column is kept up to scale.
            prop_assert!((back.matrix().column(0) - r.matrix().column(0)).norm() < 1e-9);
        }

        #[test]
        fn piper_euler_round_trip(rx in -3.1f64..3.1, ry in -1.5f64..1.5, rz in -3.1f64..3.1) {
            let r = rotation_from_piper_euler(rx, ry, rz);
            let (a, b, c) = piper_euler_from_rotation(&r);
            prop_assert!((a - rx).abs() < 1e-9 && (b - ry).abs() < 1e-9 && (c - rz).abs() < 1e-9);
        }
    }

    #[test]
    fn piper_euler_is_fixed_axis_xyz() {
        // Rz·Ry·Rx applied to x̂ with only ry set tilts x̂ towards −z.
        let r = rotation_from_piper_euler(0.0, std::f64::consts::FRAC_PI_2, 0.0);
        assert_relative_eq!(r * Vector3::x(), -Vector3::z(), epsilon = 1e-12);
        let r = rotation_from_piper_euler(0.1, 0.2, 0.3);
        let expected = Rotation3::from_euler_angles(0.1, 0.2, 0.3); // nalgebra: roll, pitch, yaw = Rz·Ry·Rx
        assert_relative_eq!(r.matrix(), expected.matrix(), epsilon = 1e-12);
    }

    #[test]
    fn piper_euler_gimbal_lock_reconstructs_rotation() {
        for ry in [std::f64::consts::FRAC_PI_2, -std::f64::consts::FRAC_PI_2] {
            let r = rotation_from_piper_euler(0.4, ry, 0.3);
            let (a, b, c) = piper_euler_from_rotation(&r);
            assert_eq!(c, 0.0);
            assert_relative_eq!(rotation_from_piper_euler(a, b, c).matrix(), r.matrix(), epsilon = 1e-7);
        }
    }

    #[test]
    fn non_unit_quaternions_are_rejected() {
        assert!(matches!(quat_from_wxyz([1.0, 1.0, 0.0, 0.0]), Err(GeometryError::NonUnitQuaternion { .. })));
        assert!(quat_from_xyzw([f64::NAN, 0.0, 0.0, 1.0]).is_err());
        assert!(rotation_from_6d(&[1.0, 0.0, 0.0, 2.0, 0.0, 0.0]).is_err());
        assert!(rotation_from_matrix(&Matrix3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, -1.0), 1e-6).is_err());
    }
}
