//! criterion benches: `policy/train_step_tiny` (one cotraining step: robot + human minibatch
//! of 16, forward + backward + Adam) and `policy/act_tiny` (one 30-action chunk, N = 10 Euler
//! steps, batch 1), both on the `flex` CPU backend.

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use trihands_policy::burn::prelude::Device;
use trihands_policy::synthetic::SyntheticTask;
use trihands_policy::train::step_rng;
use trihands_policy::{Embodiment, Policy, PolicyConfig, PolicyStats, TrainConfig, Trainer};

fn benches(c: &mut Criterion) {
    let cfg = PolicyConfig::tiny();
    let dev = Device::flex();
    let Ok(mut task) = SyntheticTask::new(&cfg) else { return };
    let train = TrainConfig { steps: 1_000_000, batch_size: 16, ..TrainConfig::default() };
    let Ok(mut trainer) = Trainer::new(cfg.clone(), train, PolicyStats::identity(&cfg), &dev) else { return };
    let mut g = c.benchmark_group("policy");
    g.sample_size(10).measurement_time(Duration::from_secs(3)).warm_up_time(Duration::from_secs(1));
    g.throughput(Throughput::Elements(1));
    g.bench_function("train_step_tiny", |b| {
        b.iter(|| black_box(trainer.step(&mut task).map(|l| l.total).unwrap_or(f64::NAN)))
    });
    let policy = Policy::from_trainer(&trainer);
    let obs = task.batch(Embodiment::Robot, 1, &mut step_rng(1, 0)).obs;
    g.throughput(Throughput::Elements(1));
    g.bench_function("act_tiny", |b| b.iter(|| black_box(policy.act(&obs).map(|a| a.actions.len()).unwrap_or(0))));
    g.finish();
}

criterion_group!(policy_benches, benches);
criterion_main!(policy_benches);
