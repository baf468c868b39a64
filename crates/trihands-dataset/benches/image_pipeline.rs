//! Image pipeline throughput, 1408² → 224² with augmentation (`dataset/image_pipeline`).

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use image::{Rgb, RgbImage};
use rayon::prelude::*;
use trihands_dataset::image::{ImageConfig, ImagePipeline};

fn bench(c: &mut Criterion) {
    let src = RgbImage::from_fn(1408, 1408, |x, y| Rgb([(x % 251) as u8, (y % 241) as u8, ((x + y) % 239) as u8]));
    let pipeline = ImagePipeline::new(ImageConfig::default()).expect("valid config");
    let batch = 16u64;
    let mut g = c.benchmark_group("dataset");
    g.sample_size(10).measurement_time(std::time::Duration::from_secs(3));
    g.throughput(Throughput::Elements(batch));
    g.bench_function("image_pipeline", |b| {
        let mut seed = 0u64;
        b.iter(|| {
            seed += batch;
            (0..batch).into_par_iter().map(|i| pipeline.process(&src, Some(seed + i)).expect("ok")).count()
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
