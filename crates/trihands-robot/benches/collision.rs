//! Cost of checking one joint-space segment against self-collision and the table (issue 16: < 100 µs
//! median). Three sets of segments, each a 30 Hz policy step as the executor checks it:
//! * `demo_replay`: the executor's demo replay (2 s of chunks from READY, planned by the executor);
//! * `grasp_approach`: from READY straight down towards the table, 3 cm per step and then 1 mm per step
//!   until the next step would be refused (a finger at the margin above the table, as the scripted
//!   expert's grasps come within 0.1 mm of it), where pairs near the margin need the most samples;
//! * `worst_random`: the accepted segment with the most samples among 2 000 seeded random large moves
//!   (up to ±1.2 rad per joint) around READY, far larger than any 30 Hz step.
//!
//! Besides criterion's mean per segment, each set's per-segment median, p90 and maximum (each segment
//! timed alone, best of 20 runs) and its samples are printed.

use std::hint::black_box;
use std::time::{Duration, Instant};

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use rand::{Rng, SeedableRng};
use trihands_geometry::Pose;
use trihands_robot::collision::{CollisionChecker, CollisionSpec};
use trihands_robot::executor::{ChunkExecutor, ExecutorConfig, demo_base_from_camera, demo_replay};
use trihands_robot::kinematics::READY;
use trihands_robot::{ArmModel, IkConfig, Joints, SafetyEnvelope, ZeroConvention, solve_tcp};

fn demo_segments(arm: &ArmModel) -> Vec<(Joints, Joints)> {
    let cam = demo_base_from_camera();
    let chunks = demo_replay(arm, &cam, &READY, 2.0, 30.0, 30, 15).action_chunks().expect("chunks");
    let exec = ChunkExecutor::new(arm.clone(), cam, ExecutorConfig::default(), SafetyEnvelope::default());
    let mut q = READY;
    let mut out = Vec::new();
    for chunk in &chunks {
        for w in exec.plan(chunk, &q).expect("the demo replay is free") {
            out.push((q, w.q));
            q = w.q;
        }
    }
    out
}

fn grasp_segments(arm: &ArmModel, checker: &CollisionChecker) -> Vec<(Joints, Joints)> {
    let start = arm.base_from_tcp(&READY);
    let mut q = READY;
    let mut out = Vec::new();
    let ik = IkConfig::default();
    // Down in 3 cm steps, then 1 mm steps until the next would bring a body within 11 mm of the table.
    let mut z = start.translation.vector.z;
    let mut step = 0.03;
    loop {
        let target = Pose::from_parts(
            (start.translation.vector + nalgebra::Vector3::new(0.05, 0.0, z - step - start.translation.vector.z))
                .into(),
            start.rotation,
        );
        let next = solve_tcp(arm, &target, &q, &ik).q;
        if checker.check_segment(0, &q, &next).is_err() {
            if step > 0.001 {
                step = 0.001;
                continue;
            }
            break;
        }
        out.push((q, next));
        q = next;
        z -= step;
    }
    out
}

fn worst_random(checker: &CollisionChecker, arm: &ArmModel) -> Vec<(Joints, Joints)> {
    let limits = arm.limits();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(16);
    let mut worst = (0, (READY, READY));
    for _ in 0..2000 {
        let q0: Joints = std::array::from_fn(|k| limits[k].clamp(READY[k] + rng.random_range(-0.5..0.5)));
        let q1: Joints = std::array::from_fn(|k| limits[k].clamp(q0[k] + rng.random_range(-1.2..1.2)));
        if let Ok(check) = checker.check_segment(0, &q0, &q1)
            && check.samples > worst.0
        {
            worst = (check.samples, (q0, q1));
        }
    }
    vec![worst.1]
}

fn per_segment_figures(name: &str, checker: &CollisionChecker, segments: &[(Joints, Joints)]) {
    let mut times: Vec<f64> = segments
        .iter()
        .map(|(a, b)| {
            (0..20)
                .map(|_| {
                    let t = Instant::now();
                    let _ = black_box(checker.check_segment(0, black_box(a), black_box(b)));
                    t.elapsed().as_secs_f64()
                })
                .fold(f64::INFINITY, f64::min)
        })
        .collect();
    times.sort_by(f64::total_cmp);
    let at = |p: f64| times.get(((times.len() - 1) as f64 * p).round() as usize).copied().unwrap_or(f64::NAN) * 1e6;
    let samples: Vec<usize> =
        segments.iter().map(|(a, b)| checker.check_segment(0, a, b).map_or(0, |c| c.samples)).collect();
    println!(
        "robot/collision/{name}: {} segments, per segment median {:.1} us, p90 {:.1} us, max {:.1} us; samples median {}, max {}",
        segments.len(),
        at(0.5),
        at(0.9),
        at(1.0),
        {
            let mut s = samples.clone();
            s.sort_unstable();
            s.get(s.len() / 2).copied().unwrap_or(0)
        },
        samples.iter().max().copied().unwrap_or(0)
    );
}

fn bench(c: &mut Criterion) {
    let arm = ArmModel::piper(ZeroConvention::V1_6_3).expect("model");
    let checker = CollisionChecker::new(&arm, &CollisionSpec::piper_on_table().expect("spec"));
    let sets = [
        ("demo_replay", demo_segments(&arm)),
        ("grasp_approach", grasp_segments(&arm, &checker)),
        ("worst_random", worst_random(&checker, &arm)),
    ];
    let mut g = c.benchmark_group("robot");
    g.sample_size(20).measurement_time(Duration::from_secs(3)).warm_up_time(Duration::from_millis(500));
    for (name, segments) in &sets {
        for (a, b) in segments {
            checker.check_segment(0, a, b).expect("every benchmarked segment is accepted");
        }
        per_segment_figures(name, &checker, segments);
        g.throughput(Throughput::Elements(segments.len() as u64));
        g.bench_function(format!("collision/segment_{name}"), |bch| {
            bch.iter(|| {
                for (a, b) in segments {
                    let _ = black_box(checker.check_segment(0, black_box(a), black_box(b)));
                }
            })
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
