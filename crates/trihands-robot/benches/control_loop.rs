//! Real-time 200 Hz loop on wall time against the simulated arm in its own thread: reports the loop's
//! timing jitter (lateness of each cycle against its schedule) for a 2 s replay, plus the cost of one
//! simulated-time control cycle.

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use trihands_robot::executor::{ChunkExecutor, ExecutorConfig, demo_base_from_camera, demo_replay};
use trihands_robot::kinematics::READY;
use trihands_robot::sim::{LockstepArm, SimConfig, SimulatedPiper, spawn_realtime};
use trihands_robot::{ArmModel, DriverConfig, PiperDriver, SafetyEnvelope, SimClock, SystemClock, ZeroConvention};

fn bench(c: &mut Criterion) {
    let arm = ArmModel::piper(ZeroConvention::V1_6_3).expect("model");
    let cam = demo_base_from_camera();
    let replay = demo_replay(&arm, &cam, &READY, 2.0, 30.0, 30, 15);
    let chunks = replay.action_chunks().expect("chunks");
    let cfg = DriverConfig { expected_zero: Some(ZeroConvention::V1_6_3), ..DriverConfig::default() };

    // Wall-time run: jitter figures, printed once.
    let (handle, host) = spawn_realtime(SimulatedPiper::new(arm.clone(), SimConfig::default()));
    let mut driver = PiperDriver::new(host, SystemClock::new(), cfg.clone());
    let mut exec = ChunkExecutor::new(arm.clone(), cam, ExecutorConfig::default(), SafetyEnvelope::default());
    match driver.bring_up() {
        Ok(_) => {
            for chunk in &chunks {
                if let Err(e) = exec.execute_chunk(&mut driver, chunk) {
                    println!("robot/control_loop realtime run failed: {e}");
                    break;
                }
            }
            let t = exec.timing();
            println!(
                "robot/control_loop realtime 200 Hz: {} cycles, lateness mean {:.1} us, p99 {:.1} us, max {:.1} us, {} overruns",
                t.cycles,
                t.mean_late_s * 1e6,
                t.p99_late_s * 1e6,
                t.max_late_s * 1e6,
                t.overruns
            );
        }
        Err(e) => println!("robot/control_loop bring-up failed: {e}"),
    }
    drop(handle);

    // Simulated-time cost of executing one chunk (100 cycles incl. IK planning and the simulated arm).
    let mut g = c.benchmark_group("robot");
    g.sample_size(10).measurement_time(Duration::from_secs(3)).warm_up_time(Duration::from_millis(500));
    g.throughput(Throughput::Elements(100));
    g.bench_function("control_loop/sim_chunk_100_cycles", |b| {
        b.iter_with_setup(
            || {
                let clock = SimClock::new();
                let bus = LockstepArm::new(SimulatedPiper::new(arm.clone(), SimConfig::default()), clock.clone());
                let mut d = PiperDriver::new(bus, clock, cfg.clone());
                d.bring_up().expect("bring-up");
                let e = ChunkExecutor::new(arm.clone(), cam, ExecutorConfig::default(), SafetyEnvelope::default());
                (d, e)
            },
            |(mut d, mut e)| {
                if let Some(chunk) = chunks.first() {
                    black_box(e.execute_chunk(&mut d, chunk).ok());
                }
            },
        )
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
