//! Deploy: a checkpoint closes the loop on the arm (`trihands robot run`).
//!
//! Every policy call works on one observation (the cameras' newest images and the arm's measured TCP in the
//! ego camera's frame) and returns a 30-step chunk; the first `execute` steps run open loop (15 in the paper)
//! through the [`ChunkExecutor`] (IK, the safety envelope on every 200 Hz command, watchdog, e-stop).
//!
//! **Inference runs on its own thread** ([`InferenceThread`]), so the 200 Hz loop never waits on the model:
//! the next observation is captured [`DeployConfig::lead_steps`] steps before the current chunk's executed
//! part ends, and the model works while those steps run. The new chunk then starts at the step that is
//! "now" (the steps that passed since its observation are skipped). When a chunk is late anyway, the loop
//! holds the arm at 200 Hz until it arrives and counts the wait ([`EpisodeLog::inference_waits`]).
//!
//! Each chunk goes through the deployment filter the demo's evaluation uses ([`stream_chunk`]: moved into the
//! workspace box, rate limited from the last command) before the executor; the envelope still checks every
//! command. The loop is generic over the bus and the clock (the Piper over SocketCAN, or the simulated arm)
//! and over a [`Workcell`]: what is around the arm (the cameras; in simulation also the task world and its
//! success check, [`SimCell`]).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use image::RgbImage;
use serde::{Deserialize, Serialize};
use trihands_geometry::Pose;
use trihands_robot::clock::LoopTiming;
use trihands_robot::stream::{clamp_to_workspace, stream_chunk};
use trihands_robot::{ActionStep, CanBus, ChunkExecutor, Clock, Joints, PiperDriver, RobotError, StreamConfig};

use crate::act::{ActConfig, Actor, ChunkStep, RobotFrame};
use crate::error::{PipelineError, Result};

mod cameras;
mod record;
mod sim;

pub use cameras::CameraCell;
pub use record::{RolloutEpisode, RolloutFrame, write_rollout_dataset};
pub use sim::{CellFactory, ExpertPolicy, SimCell, SimDeployment, run_sim_episodes, sim_cells};

/// How the loop runs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DeployConfig {
    /// Steps of each chunk executed before the next call; `None`: the checkpoint's own (`execute`).
    pub execute_steps: Option<usize>,
    /// Episode length limit (30 Hz steps).
    pub max_steps: usize,
    /// Capture the next observation this many steps before the current chunk's executed part ends: the
    /// inference latency it hides (3 steps = 100 ms at 30 Hz).
    pub lead_steps: usize,
    /// The deployment filter applied to every chunk.
    pub stream: StreamConfig,
    /// Refused chunks an episode survives (the arm holds one step and the policy is asked again).
    pub max_refusals: usize,
    /// End the episode when the workcell reports success.
    pub stop_on_success: bool,
    /// Keep every executed step (images, state, action) for a rollout dataset.
    pub record: bool,
    /// How the checkpoint samples.
    pub act: ActConfig,
}

impl Default for DeployConfig {
    fn default() -> Self {
        Self {
            execute_steps: None,
            max_steps: 300,
            lead_steps: 3,
            stream: StreamConfig::default(),
            max_refusals: 10,
            stop_on_success: true,
            record: false,
            act: ActConfig { zero_noise: true, ..ActConfig::default() },
        }
    }
}

/// The arm's measured state, as the workcell sees it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ArmFeedback {
    /// Joint angles (rad).
    pub joints: Joints,
    /// Gripper opening (m).
    pub gripper_m: f64,
    /// The TCP in the arm's base frame.
    pub base_from_tcp: Pose,
}

/// The cameras' images for one observation.
#[derive(Clone, Debug)]
pub struct CameraImages {
    /// The ego (head) camera.
    pub ego: RgbImage,
    /// The wrist camera, when there is one.
    pub wrist: Option<RgbImage>,
    /// When the images were taken.
    pub captured_at: Instant,
}

/// What is around the arm.
pub trait Workcell {
    /// The cameras' newest images; must not block for long (the 200 Hz loop calls it between cycles).
    fn observe(&mut self, arm: &ArmFeedback) -> Result<CameraImages>;
    /// Called after every executed 30 Hz step (the simulator advances its task world).
    fn after_step(&mut self, _arm: &ArmFeedback) -> Result<()> {
        Ok(())
    }
    /// Whether the task is done, when the workcell can tell (the simulator can; a real cell asks the operator).
    fn success(&self) -> Option<bool> {
        None
    }
}

/// Where in a run an observation was taken.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct StepIndex {
    /// Episode of the run (0-based).
    pub episode: usize,
    /// 30 Hz step of the episode.
    pub step: usize,
}

/// What the inference thread runs: a checkpoint ([`Actor`]), or an oracle that replays known actions
/// through the same loop (the simulator's scripted expert, [`sim::ExpertPolicy`]).
pub trait ChunkPolicy: Send {
    /// Steps of each chunk to execute before the next call.
    fn execute(&self) -> usize;
    /// The chunk for an observation.
    fn act(&mut self, frame: &RobotFrame, at: StepIndex) -> Result<Vec<ChunkStep>>;
}

impl ChunkPolicy for Actor {
    fn execute(&self) -> usize {
        Actor::execute(self)
    }

    fn act(&mut self, frame: &RobotFrame, _at: StepIndex) -> Result<Vec<ChunkStep>> {
        Actor::act(self, frame)
    }
}

/// One chunk from the inference thread.
#[derive(Debug)]
pub struct InferenceReply {
    /// The decoded chunk, or why the model failed.
    pub steps: Result<Vec<ChunkStep>>,
    /// When its observation was captured.
    pub captured_at: Instant,
    /// Capture to chunk ready.
    pub latency: Duration,
}

/// The model on its own thread: one request in flight at a time.
pub struct InferenceThread {
    requests: Option<mpsc::Sender<(RobotFrame, Instant, StepIndex)>>,
    replies: mpsc::Receiver<InferenceReply>,
    handle: Option<JoinHandle<()>>,
    in_flight: bool,
    execute: usize,
}

impl InferenceThread {
    /// Starts the thread; it owns `policy`.
    pub fn spawn(mut policy: Box<dyn ChunkPolicy>) -> Result<Self> {
        let execute = policy.execute();
        let (requests, inbox) = mpsc::channel::<(RobotFrame, Instant, StepIndex)>();
        let (outbox, replies) = mpsc::channel();
        let handle = std::thread::Builder::new()
            .name("trihands-inference".into())
            .spawn(move || {
                for (frame, captured_at, at) in inbox {
                    let steps = policy.act(&frame, at);
                    let reply = InferenceReply { steps, captured_at, latency: captured_at.elapsed() };
                    if outbox.send(reply).is_err() {
                        break;
                    }
                }
            })
            .map_err(|e| PipelineError::io("inference thread", e))?;
        Ok(Self { requests: Some(requests), replies, handle: Some(handle), in_flight: false, execute })
    }

    /// The checkpoint's executed steps per chunk.
    pub fn execute(&self) -> usize {
        self.execute
    }

    /// Whether a request is being worked on.
    pub fn in_flight(&self) -> bool {
        self.in_flight
    }

    /// Asks for a chunk; refused while one is in flight.
    pub fn request(&mut self, frame: RobotFrame, captured_at: Instant, at: StepIndex) -> Result<()> {
        if self.in_flight {
            return Err(PipelineError::InvalidConfig("an inference request is already in flight".into()));
        }
        let sender = self.requests.as_ref().ok_or_else(stopped)?;
        sender.send((frame, captured_at, at)).map_err(|_| stopped())?;
        self.in_flight = true;
        Ok(())
    }

    /// The reply, if it is ready.
    pub fn try_reply(&mut self) -> Result<Option<InferenceReply>> {
        if !self.in_flight {
            return Ok(None);
        }
        match self.replies.try_recv() {
            Ok(r) => {
                self.in_flight = false;
                Ok(Some(r))
            }
            Err(mpsc::TryRecvError::Empty) => Ok(None),
            Err(mpsc::TryRecvError::Disconnected) => Err(stopped()),
        }
    }
}

impl Drop for InferenceThread {
    fn drop(&mut self) {
        self.requests = None;
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

fn stopped() -> PipelineError {
    PipelineError::InvalidConfig("the inference thread stopped (the model panicked)".into())
}

/// What one episode did.
#[derive(Clone, Debug, Default, Serialize)]
pub struct EpisodeLog {
    /// 30 Hz steps executed.
    pub steps: usize,
    /// The workcell's success check at the end (`None` where it has none).
    pub success: Option<bool>,
    /// Why the episode ended early, or the last refusal it survived.
    pub reason: Option<String>,
    /// Chunks the envelope refused.
    pub refusals: usize,
    /// Policy calls.
    pub chunks: usize,
    /// Capture-to-chunk latency of every call (s).
    pub latencies_s: Vec<f64>,
    /// Capture to the first command of each chunk (s): what the arm's reaction lags its observation by.
    pub command_latencies_s: Vec<f64>,
    /// Times the loop had to hold for a chunk that was not ready when the previous one ended (the first
    /// call of an episode not counted).
    pub inference_waits: usize,
    /// Time spent holding for late chunks (s; the first call not counted).
    pub wait_s: f64,
    /// The 200 Hz loop's timing over the episode (the executor's cycles and the hold cycles).
    pub timing: LoopTiming,
    /// The executed steps, when recording.
    #[serde(skip)]
    pub frames: Vec<RolloutFrame>,
}

/// The arm, its executor and how it relates to the cameras.
pub struct Deployment<'a, B: CanBus, C: Clock> {
    /// The driver (brought up).
    pub driver: &'a mut PiperDriver<B, C>,
    /// The executor (IK, envelope).
    pub executor: &'a mut ChunkExecutor,
    /// The ego camera's pose in the base frame.
    pub base_from_camera: Pose,
    /// Fully open gripper (m), for the observed opening fraction.
    pub gripper_open_m: f64,
    /// A clean stop (Ctrl-C): the episode ends after the current step and the arm holds where it is (the
    /// e-stop, [`ChunkExecutor::estop`], is the hard one: the arm's quick stop).
    pub stop: Arc<AtomicBool>,
}

/// How long the arm holds its last command after a clean stop, before the episode returns.
const STOP_HOLD: Duration = Duration::from_millis(500);

/// Why an episode ended after a clean stop.
pub const STOPPED: &str = "stopped by the operator";

impl<B: CanBus, C: Clock> Deployment<'_, B, C> {
    fn feedback(&mut self) -> Result<ArmFeedback> {
        self.driver.poll()?;
        let q = self
            .driver
            .state()
            .joints()
            .ok_or(PipelineError::Robot(RobotError::Safety(trihands_robot::SafetyViolation::NoFeedback)))?;
        let gripper_m = self.driver.state().gripper.map_or(self.gripper_open_m, |g| g.value.0);
        let base_from_tcp = self.executor.model().base_from_tcp(&q.value);
        Ok(ArmFeedback { joints: q.value, gripper_m, base_from_tcp })
    }

    /// One hold cycle: waits for `deadline`, records its lateness, polls, obeys the e-stop and the feedback
    /// watchdog (as the executor's own cycles do), and re-sends the last command.
    fn hold_cycle(&mut self, deadline: Duration, lateness: &mut Vec<f64>) -> Result<()> {
        self.driver.clock_mut().sleep_until(deadline);
        lateness.push(self.driver.now().saturating_sub(deadline).as_secs_f64());
        self.driver.poll()?;
        if self.executor.estop().is_triggered() {
            self.driver.emergency_stop()?;
            return Err(RobotError::EmergencyStop.into());
        }
        let newest = self.driver.state().joints().map(|j| j.at);
        let age = newest.map_or(Duration::MAX, |at| self.driver.now().saturating_sub(at));
        let limit = self.executor.config().disable_after;
        if age > limit {
            self.driver.disable()?;
            return Err(RobotError::Watchdog { age_s: age.as_secs_f64(), limit_s: limit.as_secs_f64() }.into());
        }
        if let Some((q, g)) = self.driver.last_command() {
            self.driver.command_joints(&q, g)?;
        }
        Ok(())
    }

    fn period(&self) -> Duration {
        Duration::from_secs_f64(1.0 / self.executor.config().loop_rate_hz)
    }

    /// Holds the last command at the loop rate until the inference thread replies.
    fn hold_for_reply(&mut self, inference: &mut InferenceThread, lateness: &mut Vec<f64>) -> Result<InferenceReply> {
        let mut deadline = self.driver.now();
        loop {
            if let Some(reply) = inference.try_reply()? {
                return Ok(reply);
            }
            deadline += self.period();
            self.hold_cycle(deadline, lateness)?;
        }
    }

    /// Holds the last command at the loop rate for `duration`.
    fn hold(&mut self, duration: Duration, lateness: &mut Vec<f64>) -> Result<()> {
        let start = self.driver.now();
        let mut deadline = start;
        while deadline < start + duration {
            deadline += self.period();
            self.hold_cycle(deadline, lateness)?;
        }
        Ok(())
    }
}

/// Runs one episode (see the module docs): observe, ask, execute, until the step limit, success (when
/// `config.stop_on_success`), too many refusals, or an error of the arm (watchdog, e-stop: returned as
/// errors after the arm was stopped).
pub fn run_episode<B: CanBus, C: Clock>(
    arm: &mut Deployment<'_, B, C>,
    inference: &mut InferenceThread,
    cell: &mut dyn Workcell,
    config: &DeployConfig,
    episode: usize,
) -> Result<EpisodeLog> {
    let execute = config.execute_steps.unwrap_or(inference.execute()).max(1);
    let lead = config.lead_steps.min(execute - 1);
    let camera_from_base = arm.base_from_camera.inverse();
    let mut log = EpisodeLog::default();
    let mut hold_lateness = Vec::new();
    let cycles_before = arm.executor.lateness_s().len();

    // The cameras' images and the measured state, as the policy sees them.
    let observe =
        |arm: &mut Deployment<'_, B, C>, cell: &mut dyn Workcell| -> Result<(RobotFrame, ArmFeedback, Instant)> {
            let fb = arm.feedback()?;
            let images = cell.observe(&fb)?;
            let frame = RobotFrame {
                ego: images.ego,
                wrist: images.wrist,
                camera_from_tcp: camera_from_base * fb.base_from_tcp,
                gripper_fraction: Some((fb.gripper_m / arm.gripper_open_m).clamp(0.0, 1.0)),
            };
            Ok((frame, fb, images.captured_at))
        };

    let (frame, fb, at) = observe(arm, cell)?;
    let mut current = Some((frame.clone(), fb));
    inference.request(frame, at, StepIndex { episode, step: log.steps })?;
    let mut capture_step = 0usize;
    let mut first = true;
    'episode: while log.steps < config.max_steps {
        let waited = Instant::now();
        let reply = arm.hold_for_reply(inference, &mut hold_lateness)?;
        if !first && waited.elapsed() > Duration::from_millis(1) {
            log.inference_waits += 1;
            log.wait_s += waited.elapsed().as_secs_f64();
        }
        first = false;
        log.chunks += 1;
        log.latencies_s.push(reply.latency.as_secs_f64());
        let steps = reply.steps?;
        // The chunk's first steps belong to the time that passed since its observation.
        let skip = (log.steps - capture_step).min(steps.len().saturating_sub(1));
        let mut chunk: Vec<ActionStep> = steps[skip..].iter().map(ChunkStep::to_action_step).collect();
        clamp_to_workspace(&mut chunk, &arm.base_from_camera, arm.executor.envelope());
        let start = match arm.driver.last_command() {
            Some((q, _)) => camera_from_base * arm.executor.model().base_from_tcp(&q),
            None => camera_from_base * arm.feedback()?.base_from_tcp,
        };
        let chunk = stream_chunk(&start, &chunk, &config.stream)?;
        let run = chunk.len().min(execute);
        let mut asked = false;
        for (k, step) in chunk.iter().take(run).enumerate() {
            if log.steps >= config.max_steps {
                break 'episode;
            }
            if arm.stop.load(Ordering::SeqCst) {
                arm.hold(STOP_HOLD, &mut hold_lateness)?;
                log.reason = Some(STOPPED.into());
                break 'episode;
            }
            if k == 0 {
                log.command_latencies_s.push(reply.captured_at.elapsed().as_secs_f64());
            }
            if !asked && k + lead >= run {
                let (frame, fb, at) = observe(arm, cell)?;
                inference.request(frame.clone(), at, StepIndex { episode, step: log.steps })?;
                asked = true;
                capture_step = log.steps;
                current = Some((frame, fb));
            } else if config.record && current.is_none() {
                let (frame, fb, _) = observe(arm, cell)?;
                current = Some((frame, fb));
            }
            match arm.executor.execute_chunk(arm.driver, &trihands_robot::ActionChunk { steps: vec![*step] }) {
                Ok(_) => {}
                Err(RobotError::Safety(v)) => {
                    log.refusals += 1;
                    log.reason = Some(v.to_string());
                    if log.refusals > config.max_refusals {
                        break 'episode;
                    }
                    log.steps += 1;
                    current = None;
                    break;
                }
                Err(e) => return Err(e.into()),
            }
            let fb = arm.feedback()?;
            cell.after_step(&fb)?;
            if let Some((observation, observed)) = current.take().filter(|_| config.record) {
                let (action_joints, action_gripper_m) = arm.driver.last_command().unwrap_or((fb.joints, fb.gripper_m));
                log.frames.push(RolloutFrame {
                    observation,
                    observed,
                    action_camera_from_tcp: step.camera_from_tcp,
                    action_joints,
                    action_gripper_m,
                });
            }
            current = None;
            log.steps += 1;
            if config.stop_on_success && cell.success() == Some(true) {
                break 'episode;
            }
        }
        if !asked && log.steps < config.max_steps {
            let (frame, _, at) = observe(arm, cell)?;
            inference.request(frame, at, StepIndex { episode, step: log.steps })?;
            capture_step = log.steps;
        }
    }
    // A chunk still being computed is collected, so the thread is free for the next episode.
    while inference.in_flight() {
        let _ = arm.hold_for_reply(inference, &mut hold_lateness)?;
    }
    log.success = cell.success();
    let mut lateness: Vec<f64> = arm.executor.lateness_s()[cycles_before..].to_vec();
    lateness.extend(hold_lateness);
    log.timing = LoopTiming::from_lateness(arm.period().as_secs_f64(), lateness);
    Ok(log)
}

/// Runs `episodes` episodes on one brought-up arm in one workcell (a real cell: the scene is reset by the
/// operator between episodes). After each, `between` may set the episode's success (the operator's mark)
/// and says whether to go on. A clean stop ends the run after the stopped episode; the arm then holds.
pub fn run_arm_episodes<B: CanBus, C: Clock>(
    policy: Box<dyn ChunkPolicy>,
    arm: &mut Deployment<'_, B, C>,
    cell: &mut dyn Workcell,
    episodes: usize,
    config: &DeployConfig,
    between: &mut dyn FnMut(usize, &mut EpisodeLog) -> Result<bool>,
) -> Result<Vec<EpisodeLog>> {
    let mut inference = InferenceThread::spawn(policy)?;
    let mut logs = Vec::with_capacity(episodes);
    for i in 0..episodes {
        let mut log = run_episode(arm, &mut inference, cell, config, i)?;
        let stopped = log.reason.as_deref() == Some(STOPPED);
        let go_on = between(i, &mut log)?;
        logs.push(log);
        if stopped || !go_on {
            break;
        }
    }
    Ok(logs)
}
