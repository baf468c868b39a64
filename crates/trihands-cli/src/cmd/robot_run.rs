//! `trihands robot run --checkpoint DIR --can sim`: a checkpoint closes the loop on the arm
//! (`trihands_pipeline::deploy`): inference on its own thread, the executed steps of each chunk through IK and
//! the safety envelope at 200 Hz, every episode logged (`--log`, what `trihands eval report` reads) and, with
//! `--record`, written as a LeRobot v3.0 dataset. Ctrl-C (and, from a terminal, Enter or closing stdin)
//! triggers the e-stop: the next 200 Hz cycle sends the arm's quick stop.

use std::io::IsTerminal;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use anyhow::{Context, bail};
use trihands_pipeline::act::{ActConfig, Actor};
use trihands_pipeline::deploy::{
    ChunkPolicy, DeployConfig, EpisodeLog, ExpertPolicy, RolloutEpisode, SimDeployment, run_sim_episodes,
    write_rollout_dataset,
};
use trihands_robot::EStop;
use trihands_sim::robot::{RigConfig, RobotRig};
use trihands_sim::rollout::{RolloutRecord, write_rollouts};
use trihands_sim::task::{EnvSpec, Split, TaskKind};

/// Which environments the simulated runs draw.
#[derive(clap::ValueEnum, Clone, Copy, Debug)]
pub enum SplitArg {
    /// The training distribution (new seeds of it).
    Train,
    /// Unseen environments (other colours, cloths, distractors).
    Test,
}

/// Arguments of `trihands robot run`.
#[derive(clap::Args, Debug)]
#[command(after_help = "With --can sim the arm is the simulated Piper on wall time and the cameras are the \
synthetic world's renderer (the rig of `trihands demo`); the checkpoint must be trained on that rig's images \
(the demo's `policies/<arm>`, or `policy train` on its datasets). Each episode prints its outcome, the policy \
calls' capture-to-chunk latency, how often the loop had to hold for a late chunk, and the 200 Hz loop's \
lateness (p99, worst, overruns). A real arm (--can can0) needs camera sources for its ego and wrist cameras; \
until they are wired in, only `sim` runs.")]
pub struct RunArgs {
    /// A checkpoint folder, or a training run folder (its `best/`); it must record its training sets (the demo's
    /// and `policy train`'s checkpoints do).
    #[arg(long, required_unless_present = "oracle")]
    checkpoint: Option<PathBuf>,
    /// sim: instead of a checkpoint, replay the simulator's scripted expert through the same loop (thread,
    /// filter, executor): the oracle that shows the loop completes the tasks.
    #[arg(long, conflicts_with = "checkpoint")]
    oracle: bool,
    /// `sim`: the simulated arm and cameras.
    #[arg(long)]
    can: String,
    /// Episodes to run.
    #[arg(long, default_value_t = 1, value_parser = super::limits::usize_in(1, 100_000))]
    episodes: usize,
    /// sim: the task (pick or pull).
    #[arg(long, default_value = "pick")]
    task: String,
    /// sim: which distribution the environments come from.
    #[arg(long, value_enum, default_value = "test")]
    split: SplitArg,
    /// sim: the first environment's seed (episode i uses seed + i).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Episode length limit (30 Hz steps).
    #[arg(long, default_value_t = 300, value_parser = super::limits::usize_in(1, 1_000_000))]
    max_steps: usize,
    /// Steps of each 30-step chunk executed before the next call (default: the checkpoint's).
    #[arg(long, value_parser = super::limits::usize_in(1, 1000))]
    execute_steps: Option<usize>,
    /// Capture the next observation this many steps before a chunk's executed part ends (hides that much
    /// inference latency).
    #[arg(long, default_value_t = 3, value_parser = super::limits::usize_in(0, 1000))]
    lead_steps: usize,
    /// Sample with seeded noise instead of the flow's deterministic zero-noise sample.
    #[arg(long)]
    noise: bool,
    /// Write every executed step as a LeRobot v3.0 dataset into this new folder.
    #[arg(long, value_name = "DIR")]
    record: Option<PathBuf>,
    /// Write the episodes' outcomes as a rollout log (JSON Lines, `trihands eval report` reads it).
    #[arg(long, value_name = "FILE")]
    log: Option<PathBuf>,
    /// The policy's name in the rollout log.
    #[arg(long, default_value = "policy")]
    name: String,
}

/// Ctrl-C and SIGTERM: the clean stop (the arm holds, the run ends). From a terminal, Enter or closing stdin:
/// the e-stop (the arm's quick stop).
fn install_stops(estop: &EStop, stop: &Arc<AtomicBool>) -> anyhow::Result<()> {
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(signal, stop.clone()).context("installing the Ctrl-C stop")?;
    }
    if std::io::stdin().is_terminal() {
        let estop = estop.clone();
        std::thread::spawn(move || {
            let mut line = String::new();
            // Any line, or the end of input, stops the arm.
            let _ = std::io::stdin().read_line(&mut line);
            estop.trigger();
        });
        eprintln!("e-stop: press Enter; Ctrl-C stops cleanly (the arm holds)");
    }
    Ok(())
}

fn summary(i: usize, spec: &EnvSpec, log: &EpisodeLog) -> String {
    let stats = |v: &[f64]| {
        let mut v = v.to_vec();
        v.sort_by(f64::total_cmp);
        (v.get(v.len() / 2).copied().unwrap_or(0.0), v.last().copied().unwrap_or(0.0))
    };
    let (median, worst) = stats(&log.latencies_s);
    let (to_command, _) = stats(&log.command_latencies_s);

    let t = &log.timing;
    format!(
        "episode {i} ({} {} seed {}): {} after {} steps; {} chunks, latency median {:.1} ms, worst {:.1} ms, capture \
         to first command median {:.0} ms; \
         {} waits for a late chunk ({:.0} ms); 200 Hz loop p99 lateness {:.2} ms, worst {:.2} ms, {} overruns in {} \
         cycles{}",
        spec.task.name(),
        spec.split.name(),
        spec.seed,
        match log.success {
            Some(true) => "success",
            Some(false) => "failure",
            None => "ended",
        },
        log.steps,
        log.chunks,
        median * 1e3,
        worst * 1e3,
        to_command * 1e3,
        log.inference_waits,
        log.wait_s * 1e3,
        t.p99_late_s * 1e3,
        t.max_late_s * 1e3,
        t.overruns,
        t.cycles,
        log.reason.as_ref().map_or(String::new(), |r| format!("; {} refusals, last: {r}", log.refusals)),
    )
}

/// Runs `trihands robot run`.
pub fn run(args: &RunArgs) -> anyhow::Result<()> {
    if args.can != "sim" {
        bail!(
            "--can {}: a real arm needs its camera sources wired into `robot run`, which is not done yet; \
             run `--can sim`, or `robot replay` for recorded chunks on the arm",
            args.can
        );
    }
    let task = TaskKind::from_name(&args.task).with_context(|| format!("--task {}: use pick or pull", args.task))?;
    for p in [&args.record, &args.log].into_iter().flatten() {
        anyhow::ensure!(!p.exists(), "{} exists; rollouts are written to a new path", p.display());
    }
    let act = ActConfig { zero_noise: !args.noise, seed: args.seed, ..ActConfig::default() };
    let rig = RobotRig::new(&RigConfig::default())?;
    let config = DeployConfig {
        execute_steps: args.execute_steps,
        max_steps: args.max_steps,
        lead_steps: args.lead_steps,
        record: args.record.is_some(),
        act: act.clone(),
        ..DeployConfig::default()
    };
    let split = match args.split {
        SplitArg::Train => Split::Train,
        SplitArg::Test => Split::Test,
    };
    let specs: Vec<EnvSpec> =
        (0..args.episodes as u64).map(|i| EnvSpec { task, split, seed: args.seed.wrapping_add(i) }).collect();
    let policy: Box<dyn ChunkPolicy> = match &args.checkpoint {
        Some(dir) => Box::new(Actor::load(dir, act).with_context(|| format!("loading {}", dir.display()))?),
        None => Box::new(ExpertPolicy::new(&rig, &specs, 30, args.execute_steps.unwrap_or(15))?),
    };
    let (estop, stop) = (EStop::new(), Arc::new(AtomicBool::new(false)));
    install_stops(&estop, &stop)?;
    let sim = SimDeployment { rig: &rig, estop, stop };
    let logs =
        run_sim_episodes(policy, &sim, &specs, &config, &mut |i, log| println!("{}", summary(i, &specs[i], log)))?;
    let successes = logs.iter().filter(|l| l.success == Some(true)).count();
    println!("{successes} of {} episodes succeeded", logs.len());
    if let Some(path) = &args.log {
        let records: Vec<RolloutRecord> = logs
            .iter()
            .zip(&specs)
            .enumerate()
            .map(|(i, (log, spec))| RolloutRecord {
                policy: args.name.clone(),
                task: spec.task.name().into(),
                environment: spec.split.name().into(),
                episode: i as u64,
                seed: spec.seed,
                success: log.success == Some(true),
                steps: log.steps as u64,
                reason: if log.success == Some(true) { None } else { log.reason.clone() },
                train_seed: None,
                grasp_offset_m: None,
            })
            .collect();
        write_rollouts(path, &records)?;
        println!("rollout log → {}", path.display());
    }
    if let Some(dir) = &args.record {
        let episodes: Vec<RolloutEpisode> = logs
            .into_iter()
            .zip(&specs)
            .map(|(log, spec)| RolloutEpisode {
                task: spec.task.instruction().into(),
                success: log.success == Some(true),
                frames: log.frames,
            })
            .collect();
        write_rollout_dataset(&episodes, 30, dir).with_context(|| format!("writing {}", dir.display()))?;
        println!("rollouts (LeRobot v3.0) → {}", dir.display());
    }
    Ok(())
}
