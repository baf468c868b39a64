//! Golden comparison of [`KannalaBrandt`] with OpenCV 4.10's `cv2.fisheye` (fixtures/geometry/kb4_golden.json,
//! made by fixtures/geometry/generate.py): projectPoints, undistortPoints (with the regime of every pixel, see
//! cameras.md §2.2) and estimateNewCameraMatrixForUndistortRectify, on the real Ego-Exo4D GoPro row and on
//! synthetic lenses that fold or pass 90°.

use nalgebra::{Vector2, Vector3};
use serde_json::Value;
use trihands_geometry::camera::{CameraModel, ImageSize, KannalaBrandt};
use trihands_geometry::undistort::estimate_new_camera_matrix;

const FIXTURE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../fixtures/geometry/kb4_golden.json");

fn load() -> Value {
    let text = std::fs::read_to_string(FIXTURE).unwrap_or_else(|e| panic!("{FIXTURE}: {e}"));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{FIXTURE}: {e}"))
}

fn num(v: &Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
}

fn vec2(v: &Value) -> Vector2<f64> {
    Vector2::new(num(&v[0]), num(&v[1]))
}

fn vec3(v: &Value) -> Vector3<f64> {
    Vector3::new(num(&v[0]), num(&v[1]), num(&v[2]))
}

fn size(v: &Value) -> ImageSize {
    ImageSize::new(num(&v[0]) as u32, num(&v[1]) as u32)
}

fn camera(c: &Value) -> KannalaBrandt {
    let k = [num(&c["k"][0]), num(&c["k"][1]), num(&c["k"][2]), num(&c["k"][3])];
    KannalaBrandt::new(num(&c["fx"]), num(&c["fy"]), num(&c["cx"]), num(&c["cy"]), k, size(&c["size"]))
        .expect("fixture camera is valid")
}

fn cameras(golden: &Value) -> Vec<(String, &Value)> {
    let map = golden["cameras"].as_object().expect("cameras object");
    assert!(map.len() >= 4, "expected the gopro, fold, beyond90 and small cameras");
    map.iter().map(|(k, v)| (k.clone(), v)).collect()
}

fn cases<'a>(c: &'a Value, key: &str) -> &'a [Value] {
    c[key].as_array().map(Vec::as_slice).unwrap_or_else(|| panic!("missing {key}"))
}

#[test]
fn projection_matches_cv2_project_points_within_1e9_px() {
    let golden = load();
    let mut compared = 0;
    for (name, c) in cameras(&golden) {
        let cam = camera(c);
        for case in cases(c, "project") {
            let point = vec3(&case["point"]);
            let ours = cam.project(&point);
            match case["label"].as_str().expect("label") {
                "ok" => {
                    let ours = ours.unwrap_or_else(|| panic!("{name}: {point:?} should project"));
                    let err = (ours - vec2(&case["pixel"])).norm();
                    assert!(err <= 1e-9, "{name}: {point:?}: {ours:?} vs cv2 {:?} ({err:e} px)", case["pixel"]);
                    compared += 1;
                }
                // OpenCV mirrors points behind the camera onto the front and keeps projecting past the fold;
                // past θ_d(θ) = π/2 its inverse clamps (cameras.md §2.2), so trihands treats it as invalid too.
                "behind" | "past_fold" | "clamped" => {
                    assert!(ours.is_none(), "{name}: {point:?} ({}) must be None, got {ours:?}", case["label"]);
                }
                other => panic!("unknown label {other}"),
            }
        }
    }
    assert!(compared > 300, "only {compared} projections compared");
}

#[test]
fn unprojection_inverts_on_the_ok_regime_within_1e9() {
    let golden = load();
    let mut compared = 0;
    for (name, c) in cameras(&golden) {
        let cam = camera(c);
        for case in cases(c, "undistort") {
            let regime = case["regime"].as_str().expect("regime");
            if regime != "ok" && regime != "center" {
                continue;
            }
            let pixel = vec2(&case["pixel"]);
            let ray = cam.unproject(&pixel).unwrap_or_else(|| panic!("{name}: {pixel:?} ({regime}) should unproject"));
            assert!((ray.z - 1.0).abs() < 1e-15, "rays are (x/z, y/z, 1)");
            let ours = Vector2::new(ray.x, ray.y);
            // cv2 where it found the root of the increasing branch, the bisected truth where it did not.
            let reference = if case["matches_truth"].as_bool() == Some(true) || regime == "center" {
                vec2(&case["normalized"])
            } else {
                vec2(&case["truth"])
            };
            let tolerance = if regime == "center" { 1e-8 } else { 1e-9 * reference.norm().max(1.0) };
            let err = (ours - reference).norm();
            assert!(err <= tolerance, "{name}: {pixel:?} ({regime}): {ours:?} vs {reference:?} ({err:e})");
            compared += 1;
        }
    }
    assert!(compared > 300, "only {compared} inverses compared");
}

#[test]
fn invalid_regimes_give_none_never_nan() {
    let golden = load();
    let mut seen = std::collections::BTreeMap::new();
    for (name, c) in cameras(&golden) {
        let cam = camera(c);
        for case in cases(c, "undistort") {
            let regime = case["regime"].as_str().expect("regime");
            if regime == "ok" || regime == "center" {
                continue;
            }
            let pixel = if case["pixel"].is_null() { Vector2::new(f64::NAN, 10.0) } else { vec2(&case["pixel"]) };
            let ours = cam.unproject(&pixel);
            assert!(ours.is_none(), "{name}: {pixel:?} is in regime {regime}: expected None, got {ours:?}");
            *seen.entry(regime.to_owned()).or_insert(0) += 1;
        }
    }
    for regime in ["clamped", "fold", "beyond90", "nonconverged", "nan_input"] {
        assert!(seen.contains_key(regime), "fixture lacks regime {regime}: {seen:?}");
    }
}

#[test]
fn estimate_new_camera_matrix_matches_cv2() {
    let golden = load();
    let cases = golden["estimate_new_camera_matrix"].as_array().expect("estimates");
    assert!(cases.len() >= 40);
    for case in cases {
        let cam = camera(&golden["cameras"][case["camera"].as_str().expect("camera")]);
        let new_size = (!case["new_size"].is_null()).then(|| size(&case["new_size"]));
        let balance = num(&case["balance"]);
        let ours = estimate_new_camera_matrix(&cam, balance, new_size, num(&case["fov_scale"])).expect("estimate");
        let k = &case["k_new"];
        let expected = [num(&k[0][0]), num(&k[1][1]), num(&k[0][2]), num(&k[1][2])];
        for (o, e) in [ours.fx, ours.fy, ours.cx, ours.cy].into_iter().zip(expected) {
            assert!((o - e).abs() <= 1e-9 * e.abs().max(1.0), "{case}: ours {ours:?} vs cv2 {expected:?}");
        }
        assert_eq!(ours.size, new_size.unwrap_or(cam.image_size()), "{case}");
    }
}
