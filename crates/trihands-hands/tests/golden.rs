//! Golden comparison with OpenCV 4.10 / numpy (fixtures/hands/, made by fixtures/hands/generate.py):
//! ultralytics' letterbox, `cv2.dnn.NMSBoxes` / `NMSBoxesBatched`, HaMeR's crop through `cv2.warpAffine`, and
//! the uncrop formula.

use image::RgbImage;
use nalgebra::{Matrix2x3, Matrix3, Vector2};
use serde_json::Value;
use trihands_geometry::ImageSize;
use trihands_hands::{BoundingBox, Chirality, CropConfig, Detection, HandCrop, Letterbox, nms};

const DIR: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../fixtures/hands");

fn golden() -> Value {
    let p = format!("{DIR}/hands_golden.json");
    serde_json::from_str(&std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{p}: {e}"))).expect("json")
}

fn png(name: &str) -> RgbImage {
    image::open(format!("{DIR}/{name}")).unwrap_or_else(|e| panic!("{name}: {e}")).to_rgb8()
}

fn f(v: &Value) -> f64 {
    v.as_f64().expect("number")
}

fn u(v: &Value) -> u32 {
    v.as_u64().expect("integer") as u32
}

fn list(v: &Value) -> &[Value] {
    v.as_array().expect("array")
}

/// Number of differing channel values and the largest difference.
fn compare(ours: &RgbImage, reference: &RgbImage) -> (usize, u8) {
    assert_eq!(ours.dimensions(), reference.dimensions());
    let diffs: Vec<u8> = ours.as_raw().iter().zip(reference.as_raw()).map(|(a, b)| a.abs_diff(*b)).collect();
    (diffs.iter().filter(|&&d| d > 0).count(), diffs.iter().copied().max().unwrap_or(0))
}

#[test]
fn letterbox_matches_ultralytics() {
    let g = golden();
    let source = png(g["source_image"].as_str().expect("name"));
    let mut images = 0;
    for case in list(&g["letterbox"]) {
        let size = match case.get("source") {
            Some(s) => ImageSize::new(u(&s[0]), u(&s[1])),
            None => ImageSize::new(source.width(), source.height()),
        };
        let lb = Letterbox::new(size, u(&case["size"])).unwrap();
        // serde_json's default float parsing may be one ulp off Python's repr.
        assert!((lb.scale - f(&case["scale"])).abs() <= 1e-15 * lb.scale, "{case}");
        assert_eq!(lb.resized, ImageSize::new(u(&case["resized"][0]), u(&case["resized"][1])), "{case}");
        assert_eq!((lb.pad_left, lb.pad_top), (u(&case["pad_left"]), u(&case["pad_top"])), "{case}");
        if let Some(name) = case["image"].as_str() {
            let (count, worst) = compare(&lb.apply(&source).unwrap(), &png(name));
            eprintln!("letterbox {name}: {count} channel values differ, at most by {worst}");
            assert!(worst <= 1, "{name}: off by {worst}");
            images += 1;
        }
    }
    assert_eq!(images, 3);
}

#[test]
fn nms_matches_cv2_dnn() {
    let g = golden();
    for case in list(&g["nms"]) {
        let detections: Vec<Detection> = list(&case["boxes_xywh"])
            .iter()
            .zip(list(&case["scores"]))
            .zip(list(&case["classes"]))
            .map(|((b, s), c)| Detection {
                bbox: BoundingBox::new(f(&b[0]), f(&b[1]), f(&b[0]) + f(&b[2]), f(&b[1]) + f(&b[3])).unwrap(),
                score: f(s) as f32,
                class: c.as_u64().expect("class") as usize,
            })
            .collect();
        let (score, iou) = (f(&case["score_threshold"]) as f32, f(&case["iou_threshold"]) as f32);
        let indices = |v: &Value| list(v).iter().map(|i| i.as_u64().expect("index") as usize).collect::<Vec<_>>();
        assert_eq!(nms(&detections, score, iou, true), indices(&case["kept_agnostic"]), "agnostic {iou}");
        assert_eq!(nms(&detections, score, iou, false), indices(&case["kept_per_class"]), "per class {iou}");
    }
}

fn matrix(v: &Value) -> Matrix2x3<f64> {
    Matrix2x3::from_fn(|r, c| f(&v[r][c]))
}

#[test]
fn crop_matches_hamer_warp_affine() {
    let g = golden();
    let source = png(g["source_image"].as_str().expect("name"));
    let width = f64::from(source.width());
    for case in list(&g["crops"]) {
        let b = &case["box"];
        let bbox = BoundingBox::new(f(&b[0]), f(&b[1]), f(&b[2]), f(&b[3])).unwrap();
        let hand = if case["right"].as_bool().expect("right") { Chirality::Right } else { Chirality::Left };
        let config =
            CropConfig { size: u(&case["size"]), rescale_factor: f(&case["rescale_factor"]), ..Default::default() };
        let crop = HandCrop::from_box(&bbox, hand, &config).unwrap();
        assert!((crop.side - f(&case["side"])).abs() < 1e-12);
        // Ours acts on the source; HaMeR's on the (possibly) flipped image: M_hamer · flip = ours.
        let flip = if crop.flip {
            Matrix3::new(-1.0, 0.0, width - 1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
        } else {
            Matrix3::identity()
        };
        let hamer = matrix(&case["hamer_matrix_on_flipped"]) * flip;
        assert!((hamer - crop.affine()).abs().max() < 1e-4, "{hamer} vs {}", crop.affine());
        let exact = matrix(&case["matrix_on_source"]) * flip;
        assert!((exact - crop.affine()).abs().max() < 1e-12);

        let name = case["image"].as_str().expect("image");
        let (count, worst) = compare(&crop.sample(&source).unwrap(), &png(name));
        eprintln!("crop {name}: {count} channel values differ, at most by {worst}");
        assert!(worst <= 1, "{name}: off by {worst}");

        for ((n, p), x) in
            list(&case["normalized"]).iter().zip(list(&case["crop_pixels"])).zip(list(&case["image_pixels"]))
        {
            let x = Vector2::new(f(&x[0]), f(&x[1]));
            assert!((crop.normalized_to_image(&Vector2::new(f(&n[0]), f(&n[1]))) - x).norm() < 1e-9);
            assert!((crop.crop_to_image(&Vector2::new(f(&p[0]), f(&p[1]))) - x).norm() < 1e-9);
        }
    }
}
