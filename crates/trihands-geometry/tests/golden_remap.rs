//! Golden comparison of the OpenCV-compatible undistortion with OpenCV 4.10 (fixtures/geometry/remap/, made by
//! fixtures/geometry/generate.py): `cv2.fisheye.initUndistortRectifyMap(…, CV_32FC1)` maps (little-endian f32
//! files) and `cv2.remap(INTER_LINEAR | INTER_NEAREST, BORDER_CONSTANT, 0)` outputs (PNG) on a 200×150
//! synthetic image, for a balance-0.8 target, a rotated target and one that partly looks behind the camera.

use image::RgbImage;
use nalgebra::Matrix3;
use serde_json::Value;
use trihands_geometry::camera::{CameraModel, ImageSize, KannalaBrandt};
use trihands_geometry::undistort::{Interpolation, RemapTable, estimate_new_camera_matrix};

const DIR: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../fixtures/geometry/remap");

fn path(name: &str) -> String {
    format!("{DIR}/{name}")
}

fn load() -> Value {
    let p = path("remap_golden.json");
    let text = std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{p}: {e}"));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{p}: {e}"))
}

fn png(name: &str) -> RgbImage {
    image::open(path(name)).unwrap_or_else(|e| panic!("{name}: {e}")).to_rgb8()
}

fn map(name: &str) -> Vec<f32> {
    let bytes = std::fs::read(path(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
    assert_eq!(bytes.len() % 4, 0, "{name}");
    bytes.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect()
}

/// Float64 values carried as their IEEE-754 bits (hex), so the parameters are exactly OpenCV's.
fn from_bits(v: &Value) -> Vec<f64> {
    v.as_array()
        .expect("bits array")
        .iter()
        .map(|s| f64::from_bits(u64::from_str_radix(s.as_str().expect("hex string"), 16).expect("hex")))
        .collect()
}

fn mat3(v: &Value) -> Matrix3<f64> {
    let m = from_bits(v);
    assert_eq!(m.len(), 9);
    Matrix3::from_row_slice(&m)
}

fn size(v: &Value) -> ImageSize {
    ImageSize::new(v[0].as_u64().expect("width") as u32, v[1].as_u64().expect("height") as u32)
}

fn cases(golden: &Value) -> &[Value] {
    let list = golden["cases"].as_array().expect("cases");
    assert!(list.len() >= 3);
    list
}

/// Number of pixels whose RGB differs, and the largest per-channel difference.
fn compare(ours: &RgbImage, reference: &RgbImage) -> (usize, u8) {
    assert_eq!(ours.dimensions(), reference.dimensions());
    let mut pixels = 0;
    let mut worst = 0;
    for (a, b) in ours.pixels().zip(reference.pixels()) {
        let d = a.0.iter().zip(b.0).map(|(x, y)| x.abs_diff(y)).max().unwrap_or(0);
        pixels += usize::from(d > 0);
        worst = worst.max(d);
    }
    (pixels, worst)
}

#[test]
fn our_remap_of_cv2_maps_is_bit_exact() {
    let golden = load();
    let source = png(golden["source_image"].as_str().expect("source"));
    for case in cases(&golden) {
        let name = case["name"].as_str().expect("name");
        let table = RemapTable::from_maps(
            size(&case["size"]),
            map(case["map_x"].as_str().expect("map_x")),
            map(case["map_y"].as_str().expect("map_y")),
        )
        .expect("maps");
        for (interpolation, key) in [(Interpolation::OpenCvLinear, "linear"), (Interpolation::Nearest, "nearest")] {
            let reference = png(case[key].as_str().expect("png"));
            let ours = table.apply(&source, interpolation).expect("remap");
            let (pixels, worst) = compare(&ours, &reference);
            assert_eq!(pixels, 0, "{name} {key}: {pixels} pixels differ from cv2.remap (up to {worst})");
            // The portable kernel too (the vector kernel above runs where the CPU has AVX2).
            let prepared = table.prepare(ImageSize::new(source.width(), source.height()), interpolation);
            let mut portable = RgbImage::new(ours.width(), ours.height());
            prepared.apply_into_portable(&source, &mut portable).expect("remap");
            let (pixels, worst) = compare(&portable, &reference);
            assert_eq!(pixels, 0, "{name} {key} portable: {pixels} pixels differ from cv2.remap (up to {worst})");
        }
    }
}

#[test]
fn opencv_fisheye_map_and_remap_are_bit_exact() {
    let golden = load();
    let source = png(golden["source_image"].as_str().expect("source"));
    for case in cases(&golden) {
        let name = case["name"].as_str().expect("name");
        let d = from_bits(&case["d_bits"]);
        let table = RemapTable::opencv_fisheye(
            &mat3(&case["k_bits"]),
            [d[0], d[1], d[2], d[3]],
            &mat3(&case["r_bits"]),
            &mat3(&case["p_bits"]),
            size(&case["size"]),
        )
        .expect("map");
        // The maps: same entries where OpenCV's are finite, invalid (NaN) where OpenCV writes ±inf (w ≤ 0).
        let (cv_x, cv_y) = (map(case["map_x"].as_str().expect("x")), map(case["map_y"].as_str().expect("y")));
        let mut differing = 0;
        for (i, ((ox, oy), (cx, cy))) in table.map_x().iter().zip(table.map_y()).zip(cv_x.iter().zip(&cv_y)).enumerate()
        {
            if cx.is_finite() && cy.is_finite() {
                let ulps = |a: f32, b: f32| (a.to_bits() as i64 - b.to_bits() as i64).unsigned_abs();
                assert!(ulps(*ox, *cx) <= 1 && ulps(*oy, *cy) <= 1, "{name}[{i}]: ({ox}, {oy}) vs cv2 ({cx}, {cy})");
                differing += usize::from(ox != cx || oy != cy);
            } else {
                assert!(!ox.is_finite() || !oy.is_finite(), "{name}[{i}]: cv2 has no source, ours ({ox}, {oy})");
            }
        }
        assert_eq!(differing, 0, "{name}: {differing} map entries differ from cv2 by one ulp");
        let invalid = table.map_x().iter().filter(|v| !v.is_finite()).count();
        assert_eq!(invalid as u64, case["invalid_entries"].as_u64().expect("count"), "{name}");
        for (interpolation, key) in [(Interpolation::OpenCvLinear, "linear"), (Interpolation::Nearest, "nearest")] {
            let ours = table.apply(&source, interpolation).expect("remap");
            let (pixels, worst) = compare(&ours, &png(case[key].as_str().expect("png")));
            assert_eq!(pixels, 0, "{name} {key}: {pixels} pixels differ from cv2 (up to {worst})");
        }
    }
}

#[test]
fn float_bilinear_stays_within_a_few_levels_of_cv2() {
    // Plain float bilinear (no 1/32 quantisation) is not bit-exact: ±1 on smooth content, more on sharp edges.
    let golden = load();
    let source = png(golden["source_image"].as_str().expect("source"));
    let case = &cases(&golden)[0];
    let table = RemapTable::from_maps(
        size(&case["size"]),
        map(case["map_x"].as_str().expect("map_x")),
        map(case["map_y"].as_str().expect("map_y")),
    )
    .expect("maps");
    let ours = table.apply(&source, Interpolation::Bilinear).expect("remap");
    let (_, worst) = compare(&ours, &png(case["linear"].as_str().expect("png")));
    assert!(worst <= 8, "float bilinear differs from cv2 INTER_LINEAR by {worst} levels");
}

#[test]
fn balance_helper_gives_the_fixture_target() {
    let golden = load();
    let case = cases(&golden).iter().find(|c| c["name"] == "balance08").expect("balance08 case");
    let k = from_bits(&case["k_bits"]);
    let d = from_bits(&case["d_bits"]);
    let source_size = size(&golden["source_size"]);
    let camera = KannalaBrandt::new(k[0], k[4], k[2], k[5], [d[0], d[1], d[2], d[3]], source_size).expect("camera");
    assert_eq!(camera.image_size(), source_size);
    let ours = estimate_new_camera_matrix(&camera, 0.8, Some(size(&case["size"])), 1.0).expect("estimate");
    let p = mat3(&case["p_bits"]);
    for (o, e) in [(ours.fx, p[(0, 0)]), (ours.fy, p[(1, 1)]), (ours.cx, p[(0, 2)]), (ours.cy, p[(1, 2)])] {
        assert!((o - e).abs() <= 1e-9 * e.abs(), "ours {ours:?} vs cv2 {p}");
    }
}
