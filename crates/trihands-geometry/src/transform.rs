//! Rigid transforms (SE(3)) on nalgebra's `Isometry3<f64>`.
//!
//! Naming follows the `b_from_a` rule: a value `world_from_camera` maps points expressed in the camera
//! frame into the world frame, so `world_from_camera * camera_from_hand = world_from_hand` reads right to
//! left. The paper writes the same thing as ᵂT_C; [`between`] and [`reexpress`] cover its common idioms.
//!
//! The tangent space uses the Sophus order `[υ, ω]` (translational part first, υ ≠ t in general:
//! t = V(ω)·υ), so exp/log agree with `projectaria_tools.core.sophus.SE3`.

use nalgebra::{Isometry3, Matrix3, Matrix4, Matrix6, Rotation3, Translation3, UnitQuaternion, Vector3, Vector6};

use crate::error::Result;
use crate::rotation::rotation_from_matrix;

/// A rigid transform `b_from_a` (name variables after the two frames).
pub type Pose = Isometry3<f64>;

/// Builds `b_from_a` from a rotation matrix and a translation; the matrix is checked to be a rotation.
pub fn pose_from_rt(rotation: &Matrix3<f64>, translation: &Vector3<f64>) -> Result<Pose> {
    let r = rotation_from_matrix(rotation, 1e-6)?;
    Ok(Isometry3::from_parts(Translation3::from(*translation), UnitQuaternion::from_rotation_matrix(&r)))
}

/// Builds a pose from a homogeneous 4×4 matrix `[R t; 0 1]`.
pub fn pose_from_matrix(m: &Matrix4<f64>) -> Result<Pose> {
    let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
    let t: Vector3<f64> = m.fixed_view::<3, 1>(0, 3).into_owned();
    pose_from_rt(&r, &t)
}

/// `a_from_b = world_from_a⁻¹ · world_from_b`: the pose of frame b seen from frame a.
pub fn between(world_from_a: &Pose, world_from_b: &Pose) -> Pose {
    world_from_a.inverse() * world_from_b
}

/// Re-expresses `world_from_x` in frame c: `c_from_x = world_from_c⁻¹ · world_from_x`
/// (the paper's head-frame stabilisation of human action chunks).
pub fn reexpress(world_from_c: &Pose, world_from_x: &Pose) -> Pose {
    between(world_from_c, world_from_x)
}

/// The skew-symmetric matrix \[ω\]ₓ with \[ω\]ₓ v = ω × v.
pub fn hat(omega: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -omega.z, omega.y, omega.z, 0.0, -omega.x, -omega.y, omega.x, 0.0)
}

/// Inverse of [`hat`] (reads the skew part of any matrix).
pub fn vee(m: &Matrix3<f64>) -> Vector3<f64> {
    Vector3::new(m[(2, 1)] - m[(1, 2)], m[(0, 2)] - m[(2, 0)], m[(1, 0)] - m[(0, 1)]) * 0.5
}

/// The left Jacobian V(ω) of SO(3), which maps υ to the translation: t = V(ω)·υ.
pub fn so3_left_jacobian(omega: &Vector3<f64>) -> Matrix3<f64> {
    let theta2 = omega.norm_squared();
    let w = hat(omega);
    if theta2 < 1e-10 {
        // Taylor series to second order.
        return Matrix3::identity() + w * 0.5 + w * w / 6.0;
    }
    let theta = theta2.sqrt();
    let a = (1.0 - theta.cos()) / theta2;
    let b = (theta - theta.sin()) / (theta2 * theta);
    Matrix3::identity() + w * a + w * w * b
}

/// Inverse of [`so3_left_jacobian`].
pub fn so3_left_jacobian_inverse(omega: &Vector3<f64>) -> Matrix3<f64> {
    let theta2 = omega.norm_squared();
    let w = hat(omega);
    if theta2 < 1e-10 {
        return Matrix3::identity() - w * 0.5 + w * w / 12.0;
    }
    let theta = theta2.sqrt();
    let half = 0.5 * theta;
    let c = (1.0 - half * half.cos() / half.sin()) / theta2;
    Matrix3::identity() - w * 0.5 + w * w * c
}

/// SE(3) exponential of the tangent `[υ, ω]` (Sophus order).
pub fn se3_exp(tangent: &Vector6<f64>) -> Pose {
    let upsilon = tangent.fixed_rows::<3>(0).into_owned();
    let omega = tangent.fixed_rows::<3>(3).into_owned();
    let rotation = UnitQuaternion::from_scaled_axis(omega);
    let t = so3_left_jacobian(&omega) * upsilon;
    Isometry3::from_parts(Translation3::from(t), rotation)
}

/// SE(3) logarithm, the inverse of [`se3_exp`], with rotation angle in [0, π].
pub fn se3_log(pose: &Pose) -> Vector6<f64> {
    let omega = pose.rotation.scaled_axis();
    let upsilon = so3_left_jacobian_inverse(&omega) * pose.translation.vector;
    let mut out = Vector6::zeros();
    out.fixed_rows_mut::<3>(0).copy_from(&upsilon);
    out.fixed_rows_mut::<3>(3).copy_from(&omega);
    out
}

/// The adjoint Ad(T) acting on tangents `[υ, ω]`: T·exp(ξ)·T⁻¹ = exp(Ad(T)·ξ).
pub fn adjoint(pose: &Pose) -> Matrix6<f64> {
    let r = pose.rotation.to_rotation_matrix().into_inner();
    let t = pose.translation.vector;
    let mut ad = Matrix6::zeros();
    ad.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
    ad.fixed_view_mut::<3, 3>(0, 3).copy_from(&(hat(&t) * r));
    ad.fixed_view_mut::<3, 3>(3, 3).copy_from(&r);
    ad
}

/// Rotation part of a pose as a matrix.
pub fn rotation_matrix(pose: &Pose) -> Matrix3<f64> {
    pose.rotation.to_rotation_matrix().into_inner()
}

/// Builds a pose from a rotation and a translation.
pub fn pose_from_parts(rotation: &Rotation3<f64>, translation: &Vector3<f64>) -> Pose {
    Isometry3::from_parts(Translation3::from(*translation), UnitQuaternion::from_rotation_matrix(rotation))
}

/// Geodesic rotation distance (radians) and translation distance (metres) between two poses.
pub fn pose_distance(a: &Pose, b: &Pose) -> (f64, f64) {
    (a.rotation.angle_to(&b.rotation), (a.translation.vector - b.translation.vector).norm())
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point3;
    use proptest::prelude::*;

    fn tangent(max_angle: f64) -> impl Strategy<Value = Vector6<f64>> {
        (prop::array::uniform3(-2.0f64..2.0), prop::array::uniform3(-1.0f64..1.0), 0.0..max_angle).prop_map(
            |(u, w, angle)| {
                let w = Vector3::from(w);
                let w = if w.norm() > 1e-9 { w.normalize() * angle } else { Vector3::zeros() };
                Vector6::new(u[0], u[1], u[2], w.x, w.y, w.z)
            },
        )
    }

    fn pose() -> impl Strategy<Value = Pose> {
        tangent(3.1).prop_map(|t| se3_exp(&t))
    }

    fn close(a: &Pose, b: &Pose, tol: f64) -> bool {
        let (r, t) = pose_distance(a, b);
        r < tol && t < tol
    }

    proptest! {
        #[test]
        fn group_associativity(a in pose(), b in pose(), c in pose()) {
            prop_assert!(close(&((a * b) * c), &(a * (b * c)), 1e-12));
        }

        #[test]
        fn group_identity_and_inverse(a in pose()) {
            prop_assert!(close(&(a * Pose::identity()), &a, 1e-15));
            prop_assert!(close(&(a * a.inverse()), &Pose::identity(), 1e-12));
            prop_assert!(close(&(a.inverse() * a), &Pose::identity(), 1e-12));
        }

        #[test]
        fn exp_log_round_trip(t in tangent(3.1)) {
            let back = se3_log(&se3_exp(&t));
            prop_assert!((back - t).norm() < 1e-9, "{t} -> {back}");
        }

        #[test]
        fn log_exp_round_trip(a in pose()) {
            prop_assert!(close(&se3_exp(&se3_log(&a)), &a, 1e-10));
        }

        #[test]
        fn action_composes(a in pose(), b in pose(), p in prop::array::uniform3(-3.0f64..3.0)) {
            let p = Point3::from(p);
            prop_assert!(((a * b) * p - a * (b * p)).norm() < 1e-12);
        }

        #[test]
        fn adjoint_conjugates_exp(a in pose(), t in tangent(1.0)) {
            let lhs = a * se3_exp(&t) * a.inverse();
            let rhs = se3_exp(&(adjoint(&a) * t));
            prop_assert!(close(&lhs, &rhs, 1e-9));
        }

        #[test]
        fn reexpress_is_invariant_to_world_motion(c in pose(), x in pose(), m in pose()) {
            // Moving the whole world by m leaves c_from_x unchanged.
            prop_assert!(close(&reexpress(&(m * c), &(m * x)), &reexpress(&c, &x), 1e-10));
        }
    }

    #[test]
    fn translation_first_tangent_order() {
        let t = Vector6::new(1.0, 2.0, 3.0, 0.0, 0.0, 0.0);
        let p = se3_exp(&t);
        assert!((p.translation.vector - Vector3::new(1.0, 2.0, 3.0)).norm() < 1e-15);
        assert!(p.rotation.angle() < 1e-15);
    }

    #[test]
    fn hat_vee() {
        let w = Vector3::new(0.3, -0.2, 0.9);
        assert_eq!(vee(&hat(&w)), w);
        assert!((hat(&w) * Vector3::new(1.0, 2.0, 3.0) - w.cross(&Vector3::new(1.0, 2.0, 3.0))).norm() < 1e-15);
    }

    #[test]
    fn pose_from_matrix_rejects_non_rotation() {
        let mut m = Matrix4::identity();
        m[(0, 0)] = 2.0;
        assert!(pose_from_matrix(&m).is_err());
    }
}
