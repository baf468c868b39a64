//! Invariant checks every camera model must pass: project∘unproject = id over the valid field of view,
//! unproject∘project = id on rays, analytic Jacobians equal central differences, invalid inputs give
//! `None` (never NaN).

use nalgebra::{Vector2, Vector3};

use super::*;

/// Example cameras of every model, including the real Aria RGB 1408 calibration of the MPS sample and the
/// GoPro row of projectaria_tools' static-calibration test (cameras.md §4.1).
pub(crate) fn examples() -> Vec<AnyCamera> {
    let aria_1408 = crate::calib::aria::mps_sample_rgb_1408().expect("valid");
    let gopro = KannalaBrandt::new(
        1761.276,
        1761.276,
        1920.0,
        1080.0,
        [0.036902, 0.057131, -0.057154, 0.018458],
        ImageSize::new(3840, 2160),
    )
    .expect("valid");
    let slam = Fisheye624::new(
        [
            241.6, 318.6, 236.6, -0.0255, 0.1017, -0.0706, 0.0157, 0.0017, -0.0012, 0.0007, 0.0001, -0.0005, 0.0001,
            0.0002, 0.0,
        ],
        ImageSize::new(640, 480),
        1.4,
        Some(330.0),
    )
    .expect("valid");
    vec![
        Pinhole::new(600.0, 610.0, 319.5, 239.5, ImageSize::new(640, 480)).expect("valid").into(),
        BrownConrady::new(615.0, 616.0, 320.0, 245.0, [0.1, -0.25, 0.001, -0.0005, 0.1], ImageSize::new(640, 480))
            .expect("valid")
            .into(),
        gopro.into(),
        aria_1408.into(),
        slam.into(),
    ]
}

fn grid(size: ImageSize, n: u32) -> Vec<Vector2<f64>> {
    let mut out = Vec::new();
    for i in 0..=n {
        for j in 0..=n {
            out.push(Vector2::new(
                -0.5 + f64::from(size.width) * f64::from(i) / f64::from(n),
                -0.5 + f64::from(size.height) * f64::from(j) / f64::from(n),
            ));
        }
    }
    out
}

#[test]
fn suite_has_every_model() {
    let names: std::collections::BTreeSet<_> = examples().iter().map(|c| c.model_name()).collect();
    assert_eq!(names.len(), 4);
}

#[test]
fn unproject_then_project_is_identity_on_the_valid_grid() {
    for camera in examples() {
        let mut valid = 0;
        for px in grid(camera.image_size(), 40) {
            if let Some(ray) = camera.unproject(&px) {
                assert!(ray.iter().all(|v| v.is_finite()));
                for depth in [0.1, 1.0, 7.0] {
                    let back = camera.project(&(ray * depth)).unwrap_or_else(|| panic!("{} {px}", camera.model_name()));
                    assert!((back - px).norm() < 1e-6, "{}: {px} -> {back}", camera.model_name());
                }
                valid += 1;
            }
        }
        assert!(valid > 400, "{}: only {valid} valid grid pixels", camera.model_name());
    }
}

#[test]
fn invalid_inputs_give_none_not_nan() {
    for camera in examples() {
        for p in [
            Vector3::new(0.1, 0.2, -1.0),
            Vector3::new(1.0, 0.0, 0.0),
            Vector3::new(f64::NAN, 0.0, 1.0),
            Vector3::zeros(),
        ] {
            assert!(camera.project(&p).is_none(), "{} {p}", camera.model_name());
        }
        // Far beyond the valid angle (but in front).
        if camera.max_valid_angle() < 1.5 {
            assert!(camera.project(&Vector3::new(10.0, 0.0, 1.0)).is_none(), "{}", camera.model_name());
        }
        assert!(camera.unproject(&Vector2::new(f64::NAN, 1.0)).is_none());
        if camera.max_valid_angle() < 1.5
            && let Some(r) = camera.unproject(&Vector2::new(1e7, 1e7))
        {
            panic!("{}: far pixel unprojected to {r}", camera.model_name());
        }
    }
}

mod props {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]

        #[test]
        fn project_then_unproject_recovers_the_ray(idx in 0usize..5, u in 0.0f64..1.0, phi in 0.0f64..std::f64::consts::TAU, depth in 0.05f64..20.0) {
            let cams = examples();
            let camera = &cams[idx];
            let theta = u * camera.max_valid_angle() * 0.999;
            let dir = Vector3::new(theta.sin() * phi.cos(), theta.sin() * phi.sin(), theta.cos());
            if let Some(px) = camera.project(&(dir * depth)) {
                let ray = camera.unproject(&px);
                prop_assert!(ray.is_some(), "{}: {px} (θ = {theta}) does not unproject", camera.model_name());
                let ray = ray.unwrap_or_default();
                let expected = dir / dir.z;
                prop_assert!((ray - expected).norm() < 1e-9 * expected.norm().max(1.0), "{} {ray} vs {expected}", camera.model_name());
            } else {
                // Only the Aria valid circle may cut the valid cone.
                prop_assert!(matches!(camera, AnyCamera::Fisheye624(_)), "{} rejected a valid direction", camera.model_name());
            }
        }

        #[test]
        fn jacobian_matches_central_differences(idx in 0usize..5, u in 0.0f64..1.0, phi in 0.0f64..std::f64::consts::TAU, depth in 0.2f64..5.0) {
            let cams = examples();
            let camera = &cams[idx];
            let theta = u * camera.max_valid_angle() * 0.95;
            let p = Vector3::new(theta.sin() * phi.cos(), theta.sin() * phi.sin(), theta.cos()) * depth;
            if let Some((_, j)) = camera.project_with_jacobian(&p) {
                let h = 1e-6 * depth;
                for col in 0..3 {
                    let mut dp = Vector3::zeros();
                    dp[col] = h;
                    let (Some(a), Some(b)) = (camera.project(&(p + dp)), camera.project(&(p - dp))) else { continue };
                    let numeric = (a - b) / (2.0 * h);
                    let analytic = j.column(col);
                    let scale = j.norm().max(1e-3);
                    prop_assert!((numeric - analytic).norm() <= 1e-6 * scale,
                        "{} col {col}: {numeric} vs {analytic}", camera.model_name());
                }
            }
        }
    }
}
