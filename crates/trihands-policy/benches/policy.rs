//! criterion benches: `policy/train_step_tiny` (one cotraining step: robot + human minibatch
//! of 16, forward + backward + Adam) and `policy/act_tiny` (one 30-action chunk, N = 10 Euler
//! steps, batch 1), both on the `flex` CPU backend, timed by wall clock.
//!
//! On Linux the same two are repeated as `policy_cpu/*`, measured in CPU time of the whole
//! process (all threads, from `/proc/self/task/*/schedstat`): on the shared 2-core machine wall
//! time mostly measures the other load, while CPU time is what the code costs (compare it with
//! `bench_reference.py`'s `*_cpu_ms`).

use std::hint::black_box;
use std::time::Duration;

use criterion::measurement::{Measurement, ValueFormatter, WallTime};
use criterion::{BenchmarkGroup, Criterion, Throughput, criterion_group, criterion_main};
use trihands_policy::burn::prelude::Device;
use trihands_policy::synthetic::SyntheticTask;
use trihands_policy::train::step_rng;
use trihands_policy::{Embodiment, Policy, PolicyConfig, PolicyStats, TrainConfig, Trainer};

/// CPU time of every thread of this process, in nanoseconds (`None` without `/proc`).
fn process_cpu_ns() -> Option<u64> {
    let mut total = 0u64;
    for task in std::fs::read_dir("/proc/self/task").ok()?.flatten() {
        let s = std::fs::read_to_string(task.path().join("schedstat")).ok()?;
        total += s.split_whitespace().next()?.parse::<u64>().ok()?;
    }
    Some(total)
}

/// Process CPU time as a criterion measurement (formatted like wall time).
struct ProcessCpu {
    wall: WallTime,
}

impl Measurement for ProcessCpu {
    type Intermediate = u64;
    type Value = Duration;

    fn start(&self) -> u64 {
        process_cpu_ns().unwrap_or(0)
    }

    fn end(&self, start: u64) -> Duration {
        Duration::from_nanos(process_cpu_ns().unwrap_or(start).saturating_sub(start))
    }

    fn add(&self, a: &Duration, b: &Duration) -> Duration {
        *a + *b
    }

    fn zero(&self) -> Duration {
        Duration::ZERO
    }

    fn to_f64(&self, v: &Duration) -> f64 {
        v.as_nanos() as f64
    }

    fn formatter(&self) -> &dyn ValueFormatter {
        self.wall.formatter()
    }
}

/// Registers both benches in `g` (fresh trainer and task, so each group measures the same steps).
fn register<M: Measurement>(g: &mut BenchmarkGroup<'_, M>) {
    let cfg = PolicyConfig::tiny();
    let dev = Device::flex();
    let Ok(mut task) = SyntheticTask::new(&cfg) else { return };
    let train = TrainConfig { steps: 1_000_000, batch_size: 16, ..TrainConfig::default() };
    let Ok(mut trainer) = Trainer::new(cfg.clone(), train, PolicyStats::identity(&cfg), &dev) else { return };
    g.sample_size(10).measurement_time(Duration::from_secs(3)).warm_up_time(Duration::from_secs(1));
    g.throughput(Throughput::Elements(1));
    g.bench_function("train_step_tiny", |b| {
        b.iter(|| black_box(trainer.step(&mut task).map(|l| l.total).unwrap_or(f64::NAN)))
    });
    let policy = Policy::from_trainer(&trainer);
    let obs = task.batch(Embodiment::Robot, 1, &mut step_rng(1, 0)).obs;
    g.throughput(Throughput::Elements(1));
    g.bench_function("act_tiny", |b| b.iter(|| black_box(policy.act(&obs).map(|a| a.actions.len()).unwrap_or(0))));
}

fn benches(c: &mut Criterion) {
    let mut g = c.benchmark_group("policy");
    register(&mut g);
    g.finish();
}

fn cpu_benches(c: &mut Criterion<ProcessCpu>) {
    if process_cpu_ns().is_none() {
        return;
    }
    let mut g = c.benchmark_group("policy_cpu");
    register(&mut g);
    g.finish();
}

criterion_group!(policy_benches, benches);
criterion_group! {
    name = policy_cpu_benches;
    config = Criterion::default().with_measurement(ProcessCpu { wall: WallTime });
    targets = cpu_benches
}
criterion_main!(policy_benches, policy_cpu_benches);
