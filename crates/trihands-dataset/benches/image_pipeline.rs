//! Image pipeline throughput, 1408² Aria fisheye → undistort into the extent-matched pinhole → seeded
//! crop/resize to 224² → colour jitter (`dataset/image_pipeline`), and the same without undistortion
//! (`dataset/image_resize_augment`).

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use image::{Rgb, RgbImage};
use nalgebra::Rotation3;
use rayon::prelude::*;
use trihands_dataset::image::{ImageConfig, ImagePipeline};
use trihands_geometry::camera::{Fisheye624, ImageSize, Pinhole};
use trihands_geometry::undistort::{Interpolation, RemapTable};

fn aria_rgb_1408() -> Fisheye624 {
    // The MPS sample's factory RGB calibration rescaled 2880 → 1408 (fixtures/geometry/fisheye624_golden.json).
    Fisheye624::new(
        [
            610.009719411475,
            714.2956248395055,
            707.293603993677,
            0.411035882200732,
            -0.456468282322496,
            0.038303075146701,
            1.298336637403988,
            -1.770471163632234,
            0.654993502244781,
            -0.000079203062637,
            0.000044207001233,
            -0.000587384169463,
            0.00056439365081,
            0.000515794638327,
            0.000235027249453,
        ],
        ImageSize::new(1408, 1408),
        1.0,
        Some(707.5),
    )
    .expect("Aria RGB 1408")
}

fn bench(c: &mut Criterion) {
    let src = RgbImage::from_fn(1408, 1408, |x, y| Rgb([(x % 251) as u8, (y % 241) as u8, ((x + y) % 239) as u8]));
    // The paper's "medium" extent-matched view (1280×720, f = 460) at 0.35 scale: 448×252, then square crop → 224.
    let target = Pinhole::centered(161.0, 161.0, ImageSize::new(448, 252)).expect("target pinhole");
    let remap = RemapTable::build(&aria_rgb_1408(), &target, &Rotation3::identity())
        .prepare(ImageSize::new(1408, 1408), Interpolation::Bilinear);
    let full = ImagePipeline::new(ImageConfig::default()).expect("valid config").with_remap(remap);
    let plain = ImagePipeline::new(ImageConfig::default()).expect("valid config");
    let batch = 16u64;
    let mut g = c.benchmark_group("dataset");
    g.sample_size(10).measurement_time(std::time::Duration::from_secs(3));
    g.throughput(Throughput::Elements(batch));
    for (id, pipeline) in [("image_pipeline", &full), ("image_resize_augment", &plain)] {
        g.bench_function(id, |b| {
            let mut seed = 0u64;
            b.iter(|| {
                seed += batch;
                (0..batch).into_par_iter().map(|i| pipeline.process(&src, Some(seed + i)).expect("ok")).count()
            })
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
