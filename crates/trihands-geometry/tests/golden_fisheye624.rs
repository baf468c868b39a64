//! Golden comparison of [`Fisheye624`] with projectaria-tools 2.3.0 `CameraCalibration`
//! (fixtures/geometry/fisheye624_golden.json, made by fixtures/geometry/generate.py) on the real Aria RGB
//! factory calibration of the MPS sample (2880², rescaled to 1408² and 704², and turned 90° clockwise) and the
//! real slam-left calibration: project / unproject with and without checks, `rescale`, and
//! `rotate_camera_calib_cw90deg`.

use nalgebra::{Matrix3, Vector2, Vector3};
use serde_json::Value;
use trihands_geometry::camera::{
    ARIA_RGB_1408_RESCALE, CameraModel, Fisheye624, ImageSize, rescale_fisheye624, rotate_fisheye624_cw90,
};

const FIXTURE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../fixtures/geometry/fisheye624_golden.json");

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

fn params(c: &Value) -> [f64; 15] {
    let list = c["params"].as_array().expect("params");
    assert_eq!(list.len(), 15);
    std::array::from_fn(|i| num(&list[i]))
}

fn camera(c: &Value) -> Fisheye624 {
    let radius = (!c["valid_radius"].is_null()).then(|| num(&c["valid_radius"]));
    Fisheye624::new(params(c), size(&c["size"]), num(&c["max_solid_angle"]), radius).expect("fixture camera")
}

fn rotation(c: &Value) -> Matrix3<f64> {
    let t = &c["t_device_camera"];
    Matrix3::from_fn(|r, col| num(&t[r][col]))
}

fn assert_same_camera(ours: &Fisheye624, golden: &Value, what: &str) {
    for (i, (o, e)) in ours.params().iter().zip(params(golden)).enumerate() {
        assert!((o - e).abs() <= 1e-12 * e.abs().max(1.0), "{what}: param {i}: ours {o} vs projectaria {e}");
    }
    assert_eq!(ours.image_size(), size(&golden["size"]), "{what}: size");
    assert_eq!(ours.max_solid_angle(), num(&golden["max_solid_angle"]), "{what}: max_solid_angle");
    let radius = (!golden["valid_radius"].is_null()).then(|| num(&golden["valid_radius"]));
    assert_eq!(ours.valid_radius(), radius, "{what}: valid_radius");
}

/// The cameras with project/unproject cases.
const CASE_CAMERAS: [&str; 4] = ["rgb_2880", "rgb_1408", "rgb_1408_cw90", "slam_left"];

#[test]
fn rescale_matches_projectaria() {
    let golden = load();
    let cams = &golden["cameras"];
    for case in golden["rescale"].as_array().expect("rescale cases") {
        let from = camera(&cams[case["from"].as_str().expect("from")]);
        let offset = vec2(&case["offset"]);
        let ours = rescale_fisheye624(&from, size(&case["new_size"]), num(&case["scale"]), [offset.x, offset.y])
            .expect("rescale");
        assert_same_camera(&ours, &cams[case["to"].as_str().expect("to")], &case.to_string());
    }
    // The VRS provider's 2880 → 1408 constant gives the same camera.
    let (new_size, scale, offset) = ARIA_RGB_1408_RESCALE;
    let ours = rescale_fisheye624(&camera(&cams["rgb_2880"]), new_size, scale, offset).expect("rescale");
    assert_same_camera(&ours, &cams["rgb_1408"], "ARIA_RGB_1408_RESCALE");
}

#[test]
fn rotate_cw90_matches_projectaria() {
    let golden = load();
    let cams = &golden["cameras"];
    for case in golden["rotate_cw90"].as_array().expect("rotation cases") {
        let (from, to) = (&cams[case["from"].as_str().expect("from")], &cams[case["to"].as_str().expect("to")]);
        let (ours, camera_from_rotated) = rotate_fisheye624_cw90(&camera(from)).expect("rotate");
        assert_same_camera(&ours, to, "rotate_cw90");
        // T_Device_Camera' = T_Device_Camera · camera_from_rotated.
        let device_from_rotated = rotation(from) * camera_from_rotated.matrix();
        let err = (device_from_rotated - rotation(to)).abs().max();
        assert!(
            err < 1e-12,
            "rotation differs from projectaria's by {err:e}:\n{device_from_rotated}\n{}",
            rotation(to)
        );
    }
}

#[test]
fn projection_matches_projectaria_within_1e9_px() {
    let golden = load();
    let mut compared = 0;
    for name in CASE_CAMERAS {
        let c = &golden["cameras"][name];
        let cam = camera(c);
        for case in c["project"].as_array().expect("project cases") {
            let point = vec3(&case["point"]);
            // projectaria's checked `project` = angle ≤ max_solid_angle, inside the valid radius, inside the image.
            let ours = cam.project_in_image(&point);
            match (&ours, case["checked"].is_null()) {
                (None, true) => {}
                (Some(px), false) => {
                    let err = (px - vec2(&case["checked"])).norm();
                    assert!(err <= 1e-9, "{name}: {point:?}: {px:?} vs {} ({err:e} px)", case["checked"]);
                    compared += 1;
                }
                _ => panic!("{name}: {point:?}: ours {ours:?}, projectaria {}", case["checked"]),
            }
            // Without the image-bounds check, in front and inside the cone: still projectaria's formula.
            if let Some(px) = cam.project(&point) {
                let err = (px - vec2(&case["no_checks"])).norm();
                assert!(err <= 1e-9, "{name}: {point:?}: {px:?} vs no_checks {} ({err:e} px)", case["no_checks"]);
            }
        }
    }
    assert!(compared > 300, "only {compared} projections compared");
}

#[test]
fn unprojection_matches_projectaria_within_1e9() {
    let golden = load();
    let mut compared = 0;
    for name in CASE_CAMERAS {
        let c = &golden["cameras"][name];
        let cam = camera(c);
        let max_angle = num(&c["max_solid_angle"]);
        for case in c["unproject"].as_array().expect("unproject cases") {
            let pixel = vec2(&case["pixel"]);
            let ours = cam.unproject(&pixel).filter(|_| cam.image_size().contains(&pixel));
            // projectaria's checked `unproject` tests the image bounds and the valid radius; trihands also refuses
            // directions past max_solid_angle (none of the real calibrations has such a pixel inside its radius).
            let expected_valid = !case["checked"].is_null() && num(&case["theta"]) <= max_angle;
            assert_eq!(
                ours.is_some(),
                expected_valid,
                "{name}: {pixel:?}: ours {ours:?}, projectaria {}",
                case["checked"]
            );
            if let Some(ray) = ours {
                assert!(ray.iter().all(|v| v.is_finite()));
                if case["roundtrip_ok"].as_bool() == Some(true) {
                    let err = (Vector2::new(ray.x / ray.z, ray.y / ray.z) - vec2(&case["checked"])).norm();
                    assert!(err <= 1e-9, "{name}: {pixel:?}: {ray:?} vs {} ({err:e})", case["checked"]);
                    compared += 1;
                }
            }
        }
    }
    assert!(compared > 300, "only {compared} unprojections compared");
}
