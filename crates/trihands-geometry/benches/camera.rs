//! Camera-model throughput: `geometry/project/<model>` and `geometry/unproject/<model>` (points per second) for
//! every model, on realistic calibrations (the Aria RGB 1408 calibration, the Ego-Exo4D GoPro row, a RealSense-
//! like Brown–Conrady colour camera) and points spread over each model's valid field of view.

use std::hint::black_box;
use std::time::Duration;

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use nalgebra::{Vector2, Vector3};
use trihands_geometry::camera::{AnyCamera, BrownConrady, CameraModel, ImageSize, KannalaBrandt, Pinhole};

mod common;

const POINTS: usize = 4096;

fn cameras() -> Vec<AnyCamera> {
    let aria = common::aria_rgb_1408();
    let gopro = KannalaBrandt::new(
        1761.275757,
        1761.275757,
        1920.0,
        1080.0,
        [0.036902, 0.057131, -0.057154, 0.018458],
        ImageSize::new(3840, 2160),
    )
    .expect("GoPro");
    let realsense =
        BrownConrady::new(616.86, 616.78, 319.90, 245.41, [0.1, -0.25, 0.001, -0.0005, 0.1], ImageSize::new(640, 480))
            .expect("RealSense-like");
    let pinhole = Pinhole::new(924.67, 926.50, 654.52, 355.19, ImageSize::new(1280, 720)).expect("pinhole");
    vec![pinhole.into(), realsense.into(), gopro.into(), aria.into()]
}

/// Deterministic points in front of the camera whose pixels fall inside the image (a Fibonacci-like spiral
/// over the image, unprojected and pushed to depths 0.3–3 m).
fn workload(camera: &AnyCamera) -> (Vec<Vector3<f64>>, Vec<Vector2<f64>>) {
    let size = camera.image_size();
    let (w, h) = (f64::from(size.width), f64::from(size.height));
    let mut points = Vec::with_capacity(POINTS);
    let mut pixels = Vec::with_capacity(POINTS);
    let mut i = 0u64;
    while points.len() < POINTS {
        i += 1;
        let (fu, fv) = ((i as f64 * 0.618_033_988_75).fract(), (i as f64 * 0.754_877_666_2).fract());
        let px = Vector2::new(fu * (w - 1.0), fv * (h - 1.0));
        let Some(ray) = camera.unproject(&px) else { continue };
        let depth = 0.3 + 2.7 * (i as f64 * 0.569_840_290_998).fract();
        let point = ray * depth;
        if let Some(back) = camera.project(&point) {
            points.push(point);
            pixels.push(back);
        }
        assert!(i < 100 * POINTS as u64, "{} has almost no valid pixels", camera.model_name());
    }
    (points, pixels)
}

fn bench(c: &mut Criterion) {
    let cams = cameras();
    let loads: Vec<_> = cams.iter().map(workload).collect();
    for (what, is_project) in [("geometry/project", true), ("geometry/unproject", false)] {
        let mut group = c.benchmark_group(what);
        group.sample_size(20).measurement_time(Duration::from_secs(2)).warm_up_time(Duration::from_millis(500));
        group.throughput(Throughput::Elements(POINTS as u64));
        for (camera, (points, pixels)) in cams.iter().zip(&loads) {
            group.bench_with_input(BenchmarkId::from_parameter(camera.model_name()), camera, |b, camera| {
                if is_project {
                    b.iter(|| {
                        let mut valid = 0usize;
                        for p in points {
                            valid += usize::from(camera.project(black_box(p)).is_some());
                        }
                        valid
                    });
                } else {
                    b.iter(|| {
                        let mut valid = 0usize;
                        for px in pixels {
                            valid += usize::from(camera.unproject(black_box(px)).is_some());
                        }
                        valid
                    });
                }
            });
        }
        group.finish();
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
