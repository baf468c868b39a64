//! Undistortion of the Ego-Exo4D ego camera: the 1408×1408 Aria RGB (Fisheye624) → 1280×720 pinhole job.
//!
//! * `geometry/build_map` — building the remap table (one Fisheye624 projection per target pixel).
//! * `geometry/remap_opencv_linear`, `geometry/remap_bilinear`, `geometry/remap_nearest` — applying a prepared
//!   table to an RGB8 1408² frame (target pixels per second); `*_portable` are the bilinear kernels
//!   without AVX2. `fixtures/geometry/bench_reference.py` times
//!   cv2.remap INTER_LINEAR on the same shapes; the target is ≥ 1.5× faster than cv2.remap.

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use image::{Rgb, RgbImage};
use nalgebra::Rotation3;
use trihands_geometry::camera::{ImageSize, Pinhole};
use trihands_geometry::undistort::{Interpolation, RemapTable};

mod common;
use common::aria_rgb_1408;

fn target() -> Pinhole {
    // The paper's "medium" extent-matched view: 1280×720, f = 460 (108.6° × 76.1°).
    Pinhole::centered(460.0, 460.0, ImageSize::new(1280, 720)).expect("target")
}

/// A textured frame (the content does not change the work, but keeps the compiler honest).
fn frame() -> RgbImage {
    RgbImage::from_fn(1408, 1408, |x, y| {
        Rgb([(x * 7 + y) as u8, (y * 13 + (x >> 3)) as u8, (((x >> 4) ^ (y >> 4)) * 37) as u8])
    })
}

fn bench(c: &mut Criterion) {
    let source = aria_rgb_1408();
    let target = target();
    let pixels = u64::from(target.size.width) * u64::from(target.size.height);
    let mut group = c.benchmark_group("geometry");
    group.sample_size(10).measurement_time(Duration::from_secs(3)).warm_up_time(Duration::from_millis(500));
    group.throughput(Throughput::Elements(pixels));
    group.bench_function("build_map", |b| {
        b.iter(|| RemapTable::build(black_box(&source), black_box(&target), &Rotation3::identity()))
    });
    let table = RemapTable::build(&source, &target, &Rotation3::identity());
    let src = frame();
    let mut dst = RgbImage::new(target.size.width, target.size.height);
    for (id, interpolation) in [
        ("remap_opencv_linear", Interpolation::OpenCvLinear),
        ("remap_bilinear", Interpolation::Bilinear),
        ("remap_nearest", Interpolation::Nearest),
    ] {
        let prepared = table.prepare(ImageSize::new(1408, 1408), interpolation);
        group.bench_function(id, |b| {
            b.iter(|| prepared.apply_into(black_box(&src), &mut dst).expect("sizes match"));
        });
        if interpolation != Interpolation::Nearest {
            // The same integers without the AVX2 kernel (what CPUs without it run).
            group.bench_function(format!("{id}_portable"), |b| {
                b.iter(|| prepared.apply_into_portable(black_box(&src), &mut dst).expect("sizes match"));
            });
        }
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
