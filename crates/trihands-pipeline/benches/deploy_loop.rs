//! Real-time bench of the deploy loop (`trihands robot run --can sim`): the demo's policy architecture
//! samples chunks on the inference thread while the 200 Hz loop drives the simulated Piper on wall time.
//!
//! `pipeline/deploy_loop_p99_lateness`: each iteration runs one 60-step episode (2 s) and contributes the
//! 99th-percentile lateness of its 200 Hz cycles (criterion's time is that lateness, flat sampling); the
//! target is < 2 ms. It also prints, over all episodes, the worst lateness, the overruns, the policy calls'
//! latency and how often the loop had to hold for a chunk that was late (the target: never).
//!
//! The checkpoint: two scripted-expert demonstrations recorded in the simulator, imported as a robot
//! training set and trained for two steps with the demo's architecture (the weights do not change the
//! inference cost).

use std::path::{Path, PathBuf};
use std::time::Duration;

use criterion::{Criterion, SamplingMode};
use trihands_pipeline::act::{ActConfig, Actor};
use trihands_pipeline::deploy::{DeployConfig, EpisodeLog, SimDeployment, run_sim_episodes, sim_cells};
use trihands_pipeline::presets::PolicyPreset;
use trihands_pipeline::robot_import::{RobotImportStageConfig, import_robot_stage};
use trihands_pipeline::train::{Existing, TrainStageConfig, ValidationConfig, train};
use trihands_sim::motion::MotionStyle;
use trihands_sim::robot::{EpisodeConfig, RigConfig, RobotRig, ScriptedExpert, run_episode, write_demonstrations};
use trihands_sim::task::{EnvSpec, Split, TaskKind};

fn demo_checkpoint(rig: &RobotRig, dir: &Path) -> PathBuf {
    let demos: Vec<_> = TaskKind::ALL
        .iter()
        .map(|&task| {
            let mut expert = ScriptedExpert::new(MotionStyle::robot_expert(), 30);
            let spec = EnvSpec { task, split: Split::Train, seed: 0 };
            run_episode(rig, spec, &mut expert, &EpisodeConfig::demonstration()).expect("a demonstration")
        })
        .collect();
    write_demonstrations(&demos, 30, &dir.join("demos")).expect("demonstrations written");
    let mut import = RobotImportStageConfig::default();
    import.import.carry.push("observation.images.head".into());
    import_robot_stage(&dir.join("demos"), &import, &dir.join("robot")).expect("robot set");
    let mut config = TrainStageConfig {
        robot: vec![dir.join("robot")],
        preset: PolicyPreset::Demo,
        validation: ValidationConfig { every_nth_episode: 0, ..ValidationConfig::default() },
        checkpoint_every: 0,
        ..TrainStageConfig::default()
    };
    config.train.cotrain = false;
    config.train.steps = 2;
    config.train.batch_size = 4;
    train(&config, &dir.join("run"), Existing::Refuse, &mut |_| {}).expect("training");
    dir.join("run")
}

fn main() {
    let mut c = Criterion::default().configure_from_args();
    let rig = RobotRig::new(&RigConfig::default()).expect("rig");
    let tmp = tempfile::tempdir().expect("tmp");
    let run = demo_checkpoint(&rig, tmp.path());
    let config = DeployConfig { max_steps: 60, stop_on_success: false, ..DeployConfig::default() };
    let sim = SimDeployment { rig: &rig, estop: trihands_robot::EStop::new(), stop: Default::default() };
    let mut logs: Vec<EpisodeLog> = Vec::new();
    let mut episode = 0u64;
    let mut g = c.benchmark_group("pipeline");
    g.sampling_mode(SamplingMode::Flat).sample_size(10).warm_up_time(Duration::from_millis(1));
    g.bench_function("deploy_loop_p99_lateness", |b| {
        b.iter_custom(|iters| {
            let mut total = Duration::ZERO;
            for _ in 0..iters {
                let actor = Actor::load(&run, ActConfig::default()).expect("the checkpoint loads");
                let task = TaskKind::ALL[(episode % 2) as usize];
                let spec = EnvSpec { task, split: Split::Test, seed: episode };
                episode += 1;
                let mut got =
                    run_sim_episodes(Box::new(actor), &sim, &[spec], &config, &mut sim_cells(&rig), &mut |_, _| {})
                        .expect("an episode");
                let log = got.remove(0);
                total += Duration::from_secs_f64(log.timing.p99_late_s);
                logs.push(log);
            }
            total
        })
    });
    g.finish();
    let worst = logs.iter().map(|l| l.timing.max_late_s).fold(0.0, f64::max);
    let overruns: usize = logs.iter().map(|l| l.timing.overruns).sum();
    let cycles: usize = logs.iter().map(|l| l.timing.cycles).sum();
    let waits: usize = logs.iter().map(|l| l.inference_waits).sum();
    let mut latency: Vec<f64> = logs.iter().flat_map(|l| l.latencies_s.iter().copied()).collect();
    latency.sort_by(f64::total_cmp);
    println!(
        "pipeline/deploy_loop: {} episodes, {cycles} cycles at 200 Hz: worst lateness {:.2} ms, {overruns} overruns; \
         {} policy calls, latency median {:.1} ms, worst {:.1} ms; {waits} holds for a late chunk",
        logs.len(),
        worst * 1e3,
        latency.len(),
        latency.get(latency.len() / 2).copied().unwrap_or(0.0) * 1e3,
        latency.last().copied().unwrap_or(0.0) * 1e3,
    );
    c.final_summary();
}
