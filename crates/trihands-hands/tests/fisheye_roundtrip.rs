//! The fisheye crop round trip: a 3-D point projected by the real camera (pixel A), through the virtual
//! pinhole to a crop pixel, and back through `crop_to_image`, lands on A within 1e-6 px — for the Aria
//! Fisheye624 and GoPro KB4 models, both hands, fixed and random points and boxes.

use image::{Rgb, RgbImage};
use nalgebra::{Vector2, Vector3};
use proptest::prelude::*;
use trihands_geometry::{AnyCamera, CameraModel, Fisheye624, ImageSize, KannalaBrandt};
use trihands_hands::{BoundingBox, Chirality, CropConfig, FisheyeCrop};

#[allow(clippy::excessive_precision)] // the calibration as published (f32 values printed in full)
fn cameras() -> [AnyCamera; 2] {
    let size = ImageSize::new(640, 480);
    let kb = KannalaBrandt::new(300.0, 301.0, 319.5, 239.5, [0.0369, 0.0571, -0.0572, 0.0185], size).unwrap();
    // Aria slam-left's online calibration (fixtures/geometry/generate.py).
    let aria = [
        241.746429443359375,
        320.628753662109375,
        242.64068603515625,
        -0.02694184333086,
        0.103186674416065,
        -0.072545729577541,
        0.01231786981225,
        0.001513113966211,
        -0.000479895825264,
        0.001933769090101,
        0.001900697243399,
        -0.003100696252658,
        0.000424591481078,
        0.000521543413196,
        -0.000308027927373,
    ];
    [kb.into(), Fisheye624::new(aria, size, 1.4, Some(330.0)).unwrap().into()]
}

fn roundtrip(camera: &AnyCamera, point: &Vector3<f64>, bbox: &BoundingBox, hand: Chirality) -> Option<f64> {
    let crop = FisheyeCrop::from_box(camera, bbox, hand, &CropConfig::default()).ok()?;
    let a = camera.project(point)?;
    let p = crop.point_to_crop(point)?;
    let back = crop.crop_to_image(camera, &p).ok()?;
    Some((back - a).norm())
}

#[test]
fn known_point_maps_back_to_its_pixel() {
    for camera in cameras() {
        // A hand 40 cm away, off to the lower right (about 40° off axis), and its box.
        let point = Vector3::new(0.25, 0.18, 0.4);
        let a = camera.project(&point).unwrap();
        let bbox = BoundingBox::from_center_size(a.x + 3.0, a.y - 2.0, 40.0, 50.0).unwrap();
        for hand in [Chirality::Left, Chirality::Right] {
            let err = roundtrip(&camera, &point, &bbox, hand).expect("valid");
            assert!(err < 1e-6, "{} {hand:?}: {err}", camera.model_name());
        }
        // The box centre lands on the crop centre (S/2, S/2).
        let crop = FisheyeCrop::from_box(&camera, &bbox, Chirality::Right, &CropConfig::default()).unwrap();
        let ray = camera.unproject(&bbox.center()).unwrap();
        assert!((crop.point_to_crop(&ray).unwrap() - Vector2::new(128.0, 128.0)).norm() < 1e-9);
    }
}

#[test]
fn crop_image_samples_the_fisheye() {
    let camera = &cameras()[0];
    let image = RgbImage::from_pixel(640, 480, Rgb([90, 120, 150]));
    let bbox = BoundingBox::from_center_size(500.0, 380.0, 40.0, 40.0).unwrap();
    let crop = FisheyeCrop::from_box(camera, &bbox, Chirality::Left, &CropConfig::default()).unwrap();
    let out = crop.sample(camera, &image).unwrap();
    assert_eq!(out.dimensions(), (256, 256));
    assert_eq!(out.get_pixel(128, 128), &Rgb([90, 120, 150]));
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]
    #[test]
    fn random_points_and_boxes_round_trip(
        which in 0usize..2,
        theta in 0.0f64..1.1,
        phi in 0.0f64..std::f64::consts::TAU,
        depth in 0.2f64..3.0,
        dx in -30.0f64..30.0,
        dy in -30.0f64..30.0,
        w in 5.0f64..120.0,
        h in 5.0f64..120.0,
        left in any::<bool>(),
    ) {
        let camera = &cameras()[which];
        let point = Vector3::new(theta.sin() * phi.cos(), theta.sin() * phi.sin(), theta.cos()) * depth;
        let Some(a) = camera.project(&point) else { return Ok(()) };
        let bbox = BoundingBox::from_center_size(a.x + dx, a.y + dy, w, h).unwrap();
        let hand = if left { Chirality::Left } else { Chirality::Right };
        if let Some(err) = roundtrip(camera, &point, &bbox, hand) {
            prop_assert!(err < 1e-6, "{}: {err}", camera.model_name());
        }
    }
}
