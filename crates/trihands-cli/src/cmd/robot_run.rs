//! `trihands robot run --checkpoint DIR --can sim`: a checkpoint closes the loop on the arm
//! (`trihands_pipeline::deploy`): inference on its own thread, the executed steps of each chunk through IK and
//! the safety envelope at 200 Hz, every episode logged (`--log`, what `trihands eval report` reads) and, with
//! `--record`, written as a LeRobot v3.0 dataset. Ctrl-C (and, from a terminal, Enter or closing stdin)
//! triggers the e-stop: the next 200 Hz cycle sends the arm's quick stop.

use std::io::IsTerminal;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use trihands_robot::camera::{AtEnd, CameraSource, FramesFolderSource};

use anyhow::{Context, bail};
use trihands_pipeline::act::{ActConfig, Actor};
use trihands_pipeline::deploy::{CameraCell, Deployment, Workcell, run_arm_episodes, sim_cells};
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
lateness (p99, worst, overruns).

A real arm (--can can0, a build with the `socketcan` feature) needs --camera ego=SPEC (and wrist=SPEC when the \
policy has a wrist camera), --base-from-camera (the hand-eye result) and --zero. SPEC is a V4L2 device \
(/dev/video0; a build with the `v4l2` feature) or frames:DIR (a folder of frames replayed at --camera-fps). \
Frames are resized to the policy's input. It runs from a terminal: Enter (or closing stdin) is the e-stop during an \
episode; after each episode you mark success (y/n) and start the next one; at the end the arm holds its last \
pose. With --can sim, --camera replaces the synthetic cameras (replays through the real-camera path; the \
simulated task then has no success check).")]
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
    /// A camera: `ego=SPEC` or `wrist=SPEC`, SPEC a V4L2 device (`/dev/video0`) or `frames:DIR`.
    #[arg(long, value_name = "NAME=SPEC")]
    camera: Vec<String>,
    /// Requested camera size for V4L2 devices.
    #[arg(long, default_value = "640x480", value_name = "WxH")]
    camera_size: String,
    /// Camera frame rate (V4L2 request; the pace of a frames folder).
    #[arg(long, default_value_t = 30, value_parser = super::limits::usize_in(1, 1000))]
    camera_fps: usize,
    /// A real arm: the ego camera's pose in the arm's base frame (a pose file, e.g. from calibrate-hand-eye).
    #[arg(long, value_name = "FILE")]
    base_from_camera: Option<PathBuf>,
    /// A real arm: its firmware's joint-zero convention.
    #[arg(long, value_enum)]
    zero: Option<super::robot::Zero>,
}

/// Opens one camera from its SPEC.
fn open_camera(spec: &str, size: (u32, u32), fps: usize) -> anyhow::Result<Box<dyn CameraSource>> {
    if let Some(dir) = spec.strip_prefix("frames:") {
        let source = FramesFolderSource::open(dir, AtEnd::Loop)?.paced(fps as f64)?;
        return Ok(Box::new(source));
    }
    open_v4l2(spec, size, fps)
}

#[cfg(feature = "v4l2")]
fn open_v4l2(device: &str, (width, height): (u32, u32), fps: usize) -> anyhow::Result<Box<dyn CameraSource>> {
    use trihands_robot::camera::{V4l2Camera, V4l2Config};
    let config = V4l2Config { width, height, fps: fps as u32, ..V4l2Config::new(device) };
    Ok(Box::new(V4l2Camera::open(&config)?))
}

#[cfg(not(feature = "v4l2"))]
fn open_v4l2(device: &str, _size: (u32, u32), _fps: usize) -> anyhow::Result<Box<dyn CameraSource>> {
    bail!("camera {device}: live cameras need a build with the `v4l2` feature (or use frames:DIR)")
}

/// The cameras of `--camera`: (ego, wrist).
type Cameras = (Box<dyn CameraSource>, Option<Box<dyn CameraSource>>);

fn cameras(args: &RunArgs) -> anyhow::Result<Option<Cameras>> {
    if args.camera.is_empty() {
        return Ok(None);
    }
    let size = args
        .camera_size
        .split_once('x')
        .and_then(|(w, h)| Some((w.parse().ok()?, h.parse().ok()?)))
        .filter(|&(w, h): &(u32, u32)| w > 0 && h > 0)
        .with_context(|| format!("--camera-size {}: use WxH, e.g. 640x480", args.camera_size))?;
    let (mut ego, mut wrist) = (None, None);
    for c in &args.camera {
        let (name, spec) = c.split_once('=').with_context(|| format!("--camera {c}: use ego=SPEC or wrist=SPEC"))?;
        let slot = match name {
            "ego" => &mut ego,
            "wrist" => &mut wrist,
            other => bail!("--camera {other}=…: the cameras are `ego` and `wrist`"),
        };
        anyhow::ensure!(slot.is_none(), "--camera {name} is given twice");
        *slot = Some(open_camera(spec, size, args.camera_fps).with_context(|| format!("opening camera {name}"))?);
    }
    let ego = ego.context("--camera ego=SPEC is required when cameras are given")?;
    Ok(Some((ego, wrist)))
}

/// Reads the operator's lines: during an episode any line (or the end of input) is the e-stop; between
/// episodes lines answer the prompts.
struct Operator {
    in_episode: Arc<AtomicBool>,
    answers: std::sync::mpsc::Receiver<Option<String>>,
}

impl Operator {
    fn start(estop: &EStop) -> Self {
        let in_episode = Arc::new(AtomicBool::new(false));
        let (tx, answers) = std::sync::mpsc::channel();
        let (flag, estop) = (in_episode.clone(), estop.clone());
        std::thread::spawn(move || {
            loop {
                let mut line = String::new();
                let read = std::io::stdin().read_line(&mut line);
                let ended = !matches!(read, Ok(n) if n > 0);
                if ended || flag.load(Ordering::SeqCst) {
                    estop.trigger();
                }
                if tx.send((!ended).then(|| line.trim().to_owned())).is_err() || ended {
                    return;
                }
            }
        });
        Self { in_episode, answers }
    }

    /// Asks `question` and returns the answer (`None`: stdin closed).
    fn ask(&self, question: &str) -> Option<String> {
        eprint!("{question} ");
        // Lines typed during the episode (the e-stop) are not answers.
        while let Ok(stale) = self.answers.try_recv() {
            stale.as_ref()?;
        }
        self.answers.recv().ok().flatten()
    }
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
        return run_arm(args);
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
    let actor =
        args.checkpoint.as_ref().map(|dir| Actor::load(dir, act).with_context(|| format!("loading {}", dir.display())));
    let actor = actor.transpose()?;
    let sizes = actor.as_ref().map(input_sizes);
    let policy: Box<dyn ChunkPolicy> = match actor {
        Some(actor) => Box::new(actor),
        None => Box::new(ExpertPolicy::new(&rig, &specs, 30, args.execute_steps.unwrap_or(15))?),
    };
    let (estop, stop) = (EStop::new(), Arc::new(AtomicBool::new(false)));
    install_stops(&estop, &stop)?;
    let sim = SimDeployment { rig: &rig, estop, stop };
    let mut report = |i: usize, log: &EpisodeLog| println!("{}", summary(i, &specs[i], log));
    let logs = match cameras(args)? {
        None => run_sim_episodes(policy, &sim, &specs, &config, &mut sim_cells(&rig), &mut report)?,
        Some((ego, wrist)) => {
            anyhow::ensure!(args.episodes == 1, "with --can sim and --camera, run one episode");
            let (e, w) = sizes.context("replayed cameras need --checkpoint (the oracle does not look)")?;
            let mut cell = Some(CameraCell::start(ego, wrist, e, w, CAMERA_MAX_AGE)?);
            let mut cells = |_: usize, _: &EnvSpec| -> trihands_pipeline::Result<Box<dyn Workcell>> {
                cell.take().map(|c| Box::new(c) as Box<dyn Workcell>).ok_or_else(|| {
                    trihands_pipeline::PipelineError::InvalidConfig("replayed cameras run one episode".into())
                })
            };
            run_sim_episodes(policy, &sim, &specs, &config, &mut cells, &mut report)?
        }
    };
    let successes = logs.iter().filter(|l| l.success == Some(true)).count();
    println!("{successes} of {} episodes succeeded", logs.len());
    write_outputs(args, &logs, &specs)
}

/// `--log` and `--record`.
fn write_outputs(args: &RunArgs, logs: &[EpisodeLog], specs: &[EnvSpec]) -> anyhow::Result<()> {
    if let Some(path) = &args.log {
        let records: Vec<RolloutRecord> = logs
            .iter()
            .zip(specs)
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
            .iter()
            .zip(specs)
            .map(|(log, spec)| RolloutEpisode {
                task: spec.task.instruction().into(),
                success: log.success == Some(true),
                frames: log.frames.clone(),
            })
            .collect();
        write_rollout_dataset(&episodes, 30, dir).with_context(|| format!("writing {}", dir.display()))?;
        println!("rollouts (LeRobot v3.0) → {}", dir.display());
    }
    Ok(())
}

/// A camera frame older than this when observed means the camera stalled.
const CAMERA_MAX_AGE: Duration = Duration::from_millis(300);

/// The policy's ego and wrist input sizes.
fn input_sizes(actor: &Actor) -> (u32, u32) {
    let c = actor.policy().config();
    (c.vision.image_size as u32, c.wrist_image_size as u32)
}

/// `robot run --can IFACE`: the real arm from a terminal, the operator marking each episode.
fn run_arm(args: &RunArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        std::io::stdin().is_terminal(),
        "robot run on a real arm runs from a terminal: Enter is its e-stop, and you mark each episode"
    );
    let checkpoint = args.checkpoint.as_ref().context("a real arm runs a --checkpoint (--oracle is sim only)")?;
    let bfc = args.base_from_camera.as_ref().context("a real arm needs --base-from-camera FILE")?;
    let zero = args.zero.context("a real arm needs --zero (its firmware's joint-zero convention)")?;
    for p in [&args.record, &args.log].into_iter().flatten() {
        anyhow::ensure!(!p.exists(), "{} exists; rollouts are written to a new path", p.display());
    }
    let (ego, wrist) = cameras(args)?.context("a real arm needs --camera ego=SPEC")?;
    let base_from_camera = trihands_pipeline::pose_file::read_pose(bfc)?;
    let act = ActConfig { zero_noise: !args.noise, seed: args.seed, ..ActConfig::default() };
    let actor = Actor::load(checkpoint, act.clone()).with_context(|| format!("loading {}", checkpoint.display()))?;
    let (ego_size, wrist_size) = input_sizes(&actor);
    let mut cell = CameraCell::start(ego, wrist, ego_size, wrist_size, CAMERA_MAX_AGE)?;
    let model = trihands_robot::ArmModel::piper(zero.into())?;
    let driver_cfg = trihands_robot::DriverConfig { expected_zero: Some(zero.into()), ..Default::default() };
    let bus = trihands_robot::bus::open_socketcan(&args.can)?;
    let mut driver = trihands_robot::PiperDriver::new(bus, trihands_robot::SystemClock::new(), driver_cfg);
    let (estop, stop) = (EStop::new(), Arc::new(AtomicBool::new(false)));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(signal, stop.clone()).context("installing the Ctrl-C stop")?;
    }
    let operator = Operator::start(&estop);
    let exec_cfg = trihands_robot::ExecutorConfig {
        execute_steps: args.execute_steps.unwrap_or(actor.execute()),
        ..trihands_robot::ExecutorConfig::default()
    };
    let mut executor =
        trihands_robot::ChunkExecutor::new(model, base_from_camera, exec_cfg.clone(), Default::default())
            .with_estop(estop.clone());
    let question = format!("{}: bring up the arm on {}? [y/N]", checkpoint.display(), args.can);
    if operator.ask(&question).as_deref() != Some("y") {
        bail!("not confirmed; nothing was sent");
    }
    driver.bring_up()?;
    let config = DeployConfig {
        execute_steps: args.execute_steps,
        max_steps: args.max_steps,
        lead_steps: args.lead_steps,
        record: args.record.is_some(),
        act,
        ..DeployConfig::default()
    };
    let mut deployment = Deployment {
        driver: &mut driver,
        executor: &mut executor,
        base_from_camera,
        gripper_open_m: exec_cfg.gripper_open_m,
        stop,
    };
    let task = TaskKind::from_name(&args.task).unwrap_or(TaskKind::Pick);
    let spec = EnvSpec { task, split: Split::Test, seed: 0 };
    operator.in_episode.store(true, Ordering::SeqCst);
    let mut between = |i: usize, log: &mut EpisodeLog| -> trihands_pipeline::Result<bool> {
        operator.in_episode.store(false, Ordering::SeqCst);
        println!("{}", summary(i, &spec, log));
        log.success = Some(operator.ask(&format!("episode {i}: success? [y/n]")).as_deref() == Some("y"));
        let more = i + 1 < args.episodes
            && operator.ask("reset the scene; Enter starts the next episode, q ends the run").as_deref() != Some("q");
        operator.in_episode.store(more, Ordering::SeqCst);
        Ok(more)
    };
    let logs = run_arm_episodes(Box::new(actor), &mut deployment, &mut cell, args.episodes, &config, &mut between)?;
    let marked = logs.iter().filter(|l| l.success == Some(true)).count();
    println!("the arm holds its last pose; {marked} of {} episodes marked successful", logs.len());
    let specs = vec![spec; logs.len()];
    write_outputs(args, &logs, &specs)
}
