//! Training runs of a comparison in separate processes.
//!
//! burn's autodiff keeps one process-wide graph registry behind a mutex that every recorded operation
//! takes, so two runs trained on two threads of one process mostly wait for each other (measured: each
//! ran at about half speed, the pair used one core of two). Separate processes share nothing, so the
//! demo and `trihands experiment` start one `trihands train-worker` per run (at most one per core); the
//! worker writes the run's checkpoint folder (weights, `loss.csv`, `validation.csv`) where the parent
//! would have, and the parent loads it from there (burn maps the weights from the file, so the folder must
//! stay while the policy is in use). Each run draws only from its own seed, so the result is the one an
//! in-process run gives.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use anyhow::{Context, Result, bail};
use indicatif::ProgressBar;
use serde::{Deserialize, Serialize};
use trihands_policy::train::StepLog;
use trihands_policy::{Policy, PolicyConfig};

use crate::cmd::world::{self, ArmJob, Scale, TrainedArm, World};

/// Arguments of the hidden `trihands train-worker` command.
#[derive(clap::Args, Debug)]
pub struct WorkerArgs {
    /// The run to do (JSON, written by the parent process).
    #[arg(long)]
    spec: PathBuf,
}

/// One run, as the parent hands it to a worker.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct WorkerSpec {
    /// Folder holding `datasets/robot`, `datasets/human` and `robot/episodes.json`.
    data: PathBuf,
    config: PolicyConfig,
    scale: Scale,
    name: String,
    cotrain: bool,
    seed: u64,
    /// The run's checkpoint folder (written as `world::save_policy` writes it).
    checkpoint: PathBuf,
    /// Where the worker writes its [`WorkerResult`].
    result: PathBuf,
}

/// What a worker reports besides the checkpoint.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct WorkerResult {
    history: Vec<StepLog>,
    validation: Vec<(usize, f64)>,
    selected_step: usize,
    seconds: f64,
}

/// How often a worker reports progress (steps).
const PROGRESS_EVERY: usize = 50;

/// The executable that can run workers: this one, when it is the `trihands` binary (a test harness
/// that links the crate cannot).
pub fn worker_executable() -> Option<PathBuf> {
    let exe = std::env::current_exe().ok()?;
    (exe.file_stem()? == "trihands").then_some(exe)
}

/// Trains `jobs` in worker processes, at most one per core, on the data under `data` (as the demo's
/// stages wrote it); job `i` writes its checkpoint to `checkpoints[i]`; a hidden temporary folder inside
/// `scratch` holds the workers' specifications and results while they run and is removed afterwards.
pub fn train_in_processes(
    exe: &Path,
    data: &Path,
    scratch: &Path,
    w: &World,
    jobs: &[ArmJob],
    checkpoints: &[PathBuf],
    bars: &[ProgressBar],
) -> Result<Vec<TrainedArm>> {
    if checkpoints.len() != jobs.len() {
        bail!("{} checkpoint folders for {} runs", checkpoints.len(), jobs.len());
    }
    // A fresh hidden folder of our own (removed when dropped, on every exit path).
    std::fs::create_dir_all(scratch)?;
    let scratch_dir = tempfile::Builder::new().prefix(".train-workers-").tempdir_in(scratch)?;
    let scratch = scratch_dir.path();
    let trained = world::one_per_core(jobs.len(), |i| {
        let dir = scratch.join(format!("run{i}"));
        let out = run_worker(exe, data, &dir, &checkpoints[i], w, &jobs[i], &bars[i]);
        bars[i].finish_and_clear();
        out
    });
    drop(scratch_dir);
    trained
}

fn run_worker(
    exe: &Path,
    data: &Path,
    dir: &Path,
    checkpoint: &Path,
    w: &World,
    job: &ArmJob,
    bar: &ProgressBar,
) -> Result<TrainedArm> {
    std::fs::create_dir_all(dir)?;
    let spec = WorkerSpec {
        data: data.to_path_buf(),
        config: w.config.clone(),
        scale: w.scale,
        name: job.name.clone(),
        cotrain: job.cotrain,
        seed: job.seed,
        checkpoint: checkpoint.to_path_buf(),
        result: dir.join("result.json"),
    };
    let spec_path = dir.join("spec.json");
    std::fs::write(&spec_path, serde_json::to_vec_pretty(&spec)?)?;
    let mut child = Command::new(exe)
        .arg("train-worker")
        .arg("--spec")
        .arg(&spec_path)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .with_context(|| format!("starting {}", exe.display()))?;
    if let Some(stdout) = child.stdout.take() {
        for line in BufReader::new(stdout).lines() {
            if let Some(done) = line?.strip_prefix("progress ").and_then(|n| n.trim().parse::<u64>().ok()) {
                bar.set_position(done);
            }
        }
    }
    let status = child.wait()?;
    if !status.success() {
        bail!("the training run {} seed {} failed ({status})", job.name, job.seed);
    }
    let result: WorkerResult = serde_json::from_slice(&std::fs::read(&spec.result)?)
        .with_context(|| format!("reading {}", spec.result.display()))?;
    let device = trihands_policy::device::parse_device("flex")?;
    let policy = Policy::load(&spec.checkpoint, &device)
        .with_context(|| format!("loading the worker's checkpoint {}", spec.checkpoint.display()))?;
    Ok(TrainedArm {
        policy,
        history: result.history,
        validation: result.validation,
        selected_step: result.selected_step,
        seconds: result.seconds,
    })
}

/// Runs `trihands train-worker`: one training run, as the parent process specified it.
pub fn run(args: &WorkerArgs) -> Result<()> {
    let spec: WorkerSpec = serde_json::from_slice(&std::fs::read(&args.spec)?)
        .with_context(|| format!("reading {}", args.spec.display()))?;
    let mut w = World::new(spec.scale)?;
    w.config = spec.config.clone();
    w.robot_set = Some(trihands_dataset::TrainSet::open(&spec.data.join("datasets/robot"))?);
    world::load_demo_episodes(&spec.data, &mut w)?;
    let robot_set = w.robot_set.as_ref().context("no robot set")?;
    let (robot, robot_val) = world::robot_splits(robot_set, &w.demo_episodes, &w.config)?;
    let human = if spec.cotrain {
        let set = trihands_dataset::TrainSet::open(&spec.data.join("datasets/human"))?;
        world::human_data(&set, &w.config)?
    } else {
        robot.clone()
    };
    let val_batches = world::validation_batches(&robot_val, 32, 4)?;
    let job = ArmJob { name: spec.name.clone(), cotrain: spec.cotrain, seed: spec.seed };
    let bar = ProgressBar::hidden();
    let report = |done: usize| {
        if done.is_multiple_of(PROGRESS_EVERY) || done == spec.scale.train_steps {
            println!("progress {done}");
        }
    };
    let arm = world::train_job(&w.config, &w.scale, &job, &robot, &human, &val_batches, &bar, &report)?;
    world::save_policy(&arm, &spec.checkpoint)?;
    let result = WorkerResult {
        history: arm.history,
        validation: arm.validation,
        selected_step: arm.selected_step,
        seconds: arm.seconds,
    };
    std::fs::write(&spec.result, serde_json::to_vec(&result)?)?;
    Ok(())
}
