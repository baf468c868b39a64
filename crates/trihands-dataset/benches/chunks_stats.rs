//! Chunks + exact stats over synthetic human frames (`dataset/chunks_stats`).
//!
//! Default: 200k frames (35 episodes of 5720 frames, the paper's average take length). Set
//! `TRIHANDS_BENCH_FRAMES=1000000` for the acceptance figure (1M frames; target < 60 s on 2 cores).

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use nalgebra::{Translation3, UnitQuaternion, Vector3};
use rayon::prelude::*;
use trihands_dataset::action::ActionSpace;
use trihands_dataset::chunk::{ChunkConfig, human_chunks};
use trihands_dataset::trainset::chunk_stats_accumulator;
use trihands_geometry::Pose;

const EPISODE: usize = 5720;

fn episode(e: usize) -> (Vec<Pose>, Vec<Pose>) {
    let heads: Vec<Pose> = (0..EPISODE)
        .map(|t| {
            let s = t as f64 / 30.0 + e as f64;
            Pose::from_parts(
                Translation3::new(0.2 * s.sin(), 1.6 + 0.01 * s.cos(), 0.1 * (0.3 * s).sin()),
                UnitQuaternion::from_scaled_axis(Vector3::new(0.2 * (0.7 * s).sin(), 0.5 * (0.2 * s).sin(), 0.05)),
            )
        })
        .collect();
    let tools: Vec<Pose> = heads
        .iter()
        .enumerate()
        .map(|(t, h)| {
            let s = t as f64 / 30.0;
            let world = Pose::from_parts(
                Translation3::new(0.3 * (0.4 * s).cos(), 1.1, 0.4 + 0.1 * (0.9 * s).sin()),
                UnitQuaternion::from_scaled_axis(Vector3::new(0.3 * s.sin(), 0.1, 0.2 * s.cos())),
            );
            h.inverse() * world
        })
        .collect();
    (tools, heads)
}

fn bench(c: &mut Criterion) {
    let frames: usize = std::env::var("TRIHANDS_BENCH_FRAMES").ok().and_then(|v| v.parse().ok()).unwrap_or(200_000);
    let n_eps = frames.div_ceil(EPISODE);
    let eps: Vec<(Vec<Pose>, Vec<Pose>)> = (0..n_eps).into_par_iter().map(episode).collect();
    let space = ActionSpace::default();
    let cfg = ChunkConfig::default();
    let mut g = c.benchmark_group("dataset");
    g.sample_size(10).measurement_time(std::time::Duration::from_secs(3));
    g.throughput(Throughput::Elements((n_eps * EPISODE) as u64));
    g.bench_function("chunks_stats", |b| {
        b.iter(|| {
            let mut acc = chunk_stats_accumulator(&space);
            for (tools, heads) in &eps {
                let chunks = human_chunks(tools, heads, &space, &cfg).expect("synthetic poses are valid");
                acc.push_chunks(&chunks).expect("finite");
            }
            acc.finish(&space.names()).expect("non-empty")
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
