//! IK solve time on random reachable TCP poses (warm start: the home pose), and FK + Jacobian.

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use trihands_robot::kinematics::HOME;
use trihands_robot::{ArmModel, DOF, IkConfig, ZeroConvention, solve_tcp};

fn bench(c: &mut Criterion) {
    let arm = ArmModel::piper(ZeroConvention::V1_6_3).expect("embedded model");
    let limits = arm.limits();
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let targets: Vec<_> = (0..1000)
        .map(|_| {
            let q: [f64; DOF] = std::array::from_fn(|i| rng.random_range(limits[i].lower..=limits[i].upper));
            arm.base_from_tcp(&q)
        })
        .collect();
    let cfg = IkConfig::default();

    // Per-solve distribution (median / p99) over the 1,000 poses, printed once.
    let mut times: Vec<f64> = Vec::with_capacity(targets.len());
    let mut solved = 0usize;
    for t in &targets {
        let t0 = std::time::Instant::now();
        let sol = solve_tcp(&arm, t, &HOME, &cfg);
        times.push(t0.elapsed().as_secs_f64());
        solved += usize::from(sol.reachable);
    }
    times.sort_by(f64::total_cmp);
    println!(
        "robot/ik distribution: {solved}/{} solved, median {:.1} us, p99 {:.1} us, max {:.1} us",
        targets.len(),
        times[times.len() / 2] * 1e6,
        times[times.len() * 99 / 100] * 1e6,
        times[times.len() - 1] * 1e6
    );

    let mut g = c.benchmark_group("robot");
    g.sample_size(10).measurement_time(Duration::from_secs(3)).warm_up_time(Duration::from_millis(500));
    g.throughput(Throughput::Elements(targets.len() as u64));
    g.bench_function("ik/1000_random_poses_from_home", |b| {
        b.iter(|| {
            for t in &targets {
                black_box(solve_tcp(&arm, black_box(t), &HOME, &cfg));
            }
        })
    });
    g.throughput(Throughput::Elements(1));
    let q = [0.3, 1.2, -1.0, 0.4, -0.5, 0.7];
    g.bench_function("fk_jacobian", |b| b.iter(|| black_box(arm.tcp_jacobian(black_box(&q)))));
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
