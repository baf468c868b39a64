//! Executing policy action chunks safely on the arm.
//!
//! An [`ActionChunk`] is what the policy outputs: a sequence of TCP poses **in the camera frame**
//! (`camera_from_tcp`, the paper's action space) with a ternary [`Grasp`] per step. The lead will align
//! this type with the dataset crate's; until then it lives here.
//!
//! For each chunk the [`ChunkExecutor`]:
//! 1. maps the first `execute_steps` (15 of 30 by default) poses to the base frame with the camera
//!    extrinsics, `base_from_tcp = base_from_camera · camera_from_tcp`;
//! 2. solves IK for each (warm-started from the previous step, the first from the last command sent);
//! 3. checks the whole plan against the [`SafetyEnvelope`] — IK residual, joint limits, joint speed
//!    between steps at the policy rate, the workspace box, the TCP jump per step (the first step against
//!    the current TCP) — and refuses the chunk with the reason if anything fails, before sending anything;
//! 4. runs the 200 Hz loop, interpolating joints linearly between the 30 Hz waypoints, and on every cycle
//!    polls feedback, checks the e-stop and the feedback watchdog, re-checks the interpolated command and
//!    sends it.
//!
//! Watchdog: if the newest feedback is older than `hold_after`, the loop holds (re-sends the last command
//! and does not advance); older than `disable_after`, it disables the motors and fails with
//! [`RobotError::Watchdog`]. E-stop: [`EStop::trigger`] (any thread) makes the next cycle send the 0x150
//! quick stop and fail with [`RobotError::EmergencyStop`].

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use nalgebra::{Quaternion, Translation3, UnitQuaternion, Vector3};
use trihands_geometry::Pose;

use crate::bus::CanBus;
use crate::clock::{Clock, LoopTiming};
use crate::collision::CollisionChecker;
use crate::driver::PiperDriver;
use crate::error::{Result, RobotError};
use crate::ik::{IkConfig, solve_tcp};
use crate::kinematics::{ArmModel, DOF, Joints};
use crate::safety::{SafetyEnvelope, SafetyViolation, pose_is_finite};

/// The policy's ternary grasp command.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Grasp {
    /// Open the gripper.
    Open,
    /// Close the gripper.
    Close,
    /// Keep the gripper as it is.
    NoOp,
}

/// One step of an action chunk.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActionStep {
    /// TCP pose in the camera frame.
    pub camera_from_tcp: Pose,
    /// Grasp command.
    pub grasp: Grasp,
}

/// A policy action chunk (typically 30 steps at 30 Hz).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ActionChunk {
    /// The steps, first to be executed first.
    pub steps: Vec<ActionStep>,
}

/// Executor settings.
#[derive(Debug, Clone, PartialEq)]
pub struct ExecutorConfig {
    /// Steps executed from each chunk (receding horizon).
    pub execute_steps: usize,
    /// Rate of the chunk's steps (Hz).
    pub policy_rate_hz: f64,
    /// Rate of the command loop (Hz).
    pub loop_rate_hz: f64,
    /// Gripper opening for [`Grasp::Open`] (m).
    pub gripper_open_m: f64,
    /// Gripper opening for [`Grasp::Close`] (m).
    pub gripper_closed_m: f64,
    /// Feedback older than this: hold.
    pub hold_after: Duration,
    /// Feedback older than this: disable and fail.
    pub disable_after: Duration,
    /// IK settings.
    pub ik: IkConfig,
    /// Joint-speed rate limiting (libfranka-style): a step whose IK solution needs more than the envelope's
    /// speed at some joint is scaled, in joint space, to this fraction of the limit, so the arm lags its
    /// target instead of refusing the chunk; the envelope still checks every waypoint. `None` (default):
    /// such a step is refused.
    pub joint_speed_fraction: Option<f64>,
}

impl Default for ExecutorConfig {
    fn default() -> Self {
        Self {
            execute_steps: 15,
            policy_rate_hz: 30.0,
            loop_rate_hz: 200.0,
            gripper_open_m: 0.07,
            gripper_closed_m: 0.0,
            hold_after: Duration::from_millis(50),
            disable_after: Duration::from_millis(250),
            ik: IkConfig::default(),
            joint_speed_fraction: None,
        }
    }
}

/// A planned waypoint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Waypoint {
    /// Joint target (rad).
    pub q: Joints,
    /// TCP target in the base frame.
    pub base_from_tcp: Pose,
    /// Gripper opening (m) after this step's grasp command.
    pub gripper_m: f64,
}

/// What one chunk's execution did.
#[derive(Debug, Clone, PartialEq)]
pub struct ChunkReport {
    /// 200 Hz cycles run.
    pub cycles: usize,
    /// Cycles spent holding because feedback was stale.
    pub hold_cycles: usize,
    /// Loop timing (lateness of each cycle against its schedule).
    pub timing: LoopTiming,
}

/// A shared emergency-stop flag.
#[derive(Debug, Clone, Default)]
pub struct EStop(Arc<AtomicBool>);

impl EStop {
    /// A released e-stop.
    pub fn new() -> Self {
        Self::default()
    }

    /// Triggers the stop (latched until [`EStop::reset`]).
    pub fn trigger(&self) {
        self.0.store(true, Ordering::SeqCst);
    }

    /// Releases it.
    pub fn reset(&self) {
        self.0.store(false, Ordering::SeqCst);
    }

    /// The flag itself, for code that sets it from outside (a signal handler: `signal_hook::flag::register`).
    pub fn flag(&self) -> Arc<AtomicBool> {
        self.0.clone()
    }

    /// Whether it is triggered.
    pub fn is_triggered(&self) -> bool {
        self.0.load(Ordering::SeqCst)
    }
}

/// Plans and executes action chunks under a safety envelope.
#[derive(Debug, Clone)]
pub struct ChunkExecutor {
    model: ArmModel,
    base_from_camera: Pose,
    config: ExecutorConfig,
    envelope: SafetyEnvelope,
    collision: Option<CollisionChecker>,
    estop: EStop,
    gripper_m: f64,
    lateness_s: Vec<f64>,
}

fn lerp(a: &Joints, b: &Joints, t: f64) -> Joints {
    std::array::from_fn(|i| {
        let (x, y) = (a.get(i).copied().unwrap_or(0.0), b.get(i).copied().unwrap_or(0.0));
        x + (y - x) * t
    })
}

impl ChunkExecutor {
    /// An executor for `model` with camera extrinsics `base_from_camera`.
    pub fn new(model: ArmModel, base_from_camera: Pose, config: ExecutorConfig, envelope: SafetyEnvelope) -> Self {
        let gripper_m = config.gripper_open_m;
        let collision = envelope.collision.as_ref().map(|spec| CollisionChecker::new(&model, spec));
        Self {
            model,
            base_from_camera,
            config,
            envelope,
            collision,
            estop: EStop::new(),
            gripper_m,
            lateness_s: Vec::new(),
        }
    }

    /// The e-stop handle (clone it to another thread).
    pub fn estop(&self) -> EStop {
        self.estop.clone()
    }

    /// The executor obeying `estop` (shared with a signal handler, a key watcher, other executors) instead
    /// of its own flag.
    pub fn with_estop(mut self, estop: EStop) -> Self {
        self.estop = estop;
        self
    }

    /// Lateness of every 200 Hz cycle run so far (s), in order.
    pub fn lateness_s(&self) -> &[f64] {
        &self.lateness_s
    }

    /// The kinematic model.
    pub fn model(&self) -> &ArmModel {
        &self.model
    }

    /// The configuration.
    pub fn config(&self) -> &ExecutorConfig {
        &self.config
    }

    /// The envelope.
    pub fn envelope(&self) -> &SafetyEnvelope {
        &self.envelope
    }

    /// Timing of every cycle run so far, across chunks.
    pub fn timing(&self) -> LoopTiming {
        LoopTiming::from_lateness(1.0 / self.config.loop_rate_hz, self.lateness_s.clone())
    }

    /// Plans the executed part of `chunk` from joints `q_start` (the last command or the feedback),
    /// checking every limit; nothing is sent.
    pub fn plan(&self, chunk: &ActionChunk, q_start: &Joints) -> Result<Vec<Waypoint>, SafetyViolation> {
        if chunk.steps.is_empty() {
            return Err(SafetyViolation::EmptyChunk);
        }
        if !q_start.iter().all(|v| v.is_finite()) {
            return Err(SafetyViolation::NoFeedback);
        }
        let dt = 1.0 / self.config.policy_rate_hz;
        let env = &self.envelope;
        let mut q_prev = *q_start;
        let mut tcp_prev = self.model.base_from_tcp(q_start);
        let mut gripper = self.gripper_m;
        let mut plan = Vec::with_capacity(self.config.execute_steps);
        for (step, s) in chunk.steps.iter().take(self.config.execute_steps).enumerate() {
            if !pose_is_finite(&s.camera_from_tcp) {
                return Err(SafetyViolation::NotFinite { step });
            }
            let base_from_tcp = self.base_from_camera * s.camera_from_tcp;
            env.check_workspace(step, &base_from_tcp)?;
            env.check_jump(step, &tcp_prev, &base_from_tcp)?;
            let sol = solve_tcp(&self.model, &base_from_tcp, &q_prev, &self.config.ik);
            if !(sol.position_error_m <= env.ik_position_tolerance_m
                && sol.orientation_error_rad <= env.ik_orientation_tolerance_rad)
            {
                return Err(SafetyViolation::Unreachable {
                    step,
                    position_error_m: sol.position_error_m,
                    orientation_error_rad: sol.orientation_error_rad,
                });
            }
            let q = match self.config.joint_speed_fraction {
                Some(f) => rate_limit(&q_prev, &sol.q, &env.max_joint_speed_rad_s, f * dt),
                None => sol.q,
            };
            env.check_joints(step, &q)?;
            env.check_velocity(step, &q_prev, &q, dt)?;
            if let Some(checker) = &self.collision {
                checker.check_segment(step, &q_prev, &q)?;
            }
            gripper = match s.grasp {
                Grasp::Open => self.config.gripper_open_m,
                Grasp::Close => self.config.gripper_closed_m,
                Grasp::NoOp => gripper,
            };
            let base_from_tcp = if q == sol.q { base_from_tcp } else { self.model.base_from_tcp(&q) };
            plan.push(Waypoint { q, base_from_tcp, gripper_m: gripper });
            q_prev = q;
            tcp_prev = base_from_tcp;
        }
        Ok(plan)
    }

    fn feedback_age<B: CanBus, C: Clock>(driver: &PiperDriver<B, C>) -> Option<Duration> {
        let newest = driver.state().joints()?.at;
        Some(driver.now().saturating_sub(newest))
    }

    /// Plans `chunk` and runs it on `driver` (see the module docs).
    pub fn execute_chunk<B: CanBus, C: Clock>(
        &mut self,
        driver: &mut PiperDriver<B, C>,
        chunk: &ActionChunk,
    ) -> Result<ChunkReport> {
        if self.estop.is_triggered() {
            driver.emergency_stop()?;
            return Err(RobotError::EmergencyStop);
        }
        driver.poll()?;
        let fresh = Self::feedback_age(driver).is_some_and(|age| age <= self.config.hold_after);
        let Some(feedback) = driver.state().joints().filter(|_| fresh) else {
            return Err(SafetyViolation::NoFeedback.into());
        };
        let q_start = driver.last_command().map_or(feedback.value, |(q, _)| q);
        let plan = self.plan(chunk, &q_start)?;
        let loop_dt = 1.0 / self.config.loop_rate_hz;
        let policy_dt = 1.0 / self.config.policy_rate_hz;
        let total_cycles = (plan.len() as f64 * policy_dt / loop_dt).round() as usize;
        let period = Duration::from_secs_f64(loop_dt);
        let mut deadline = driver.now();
        let mut last_sent = q_start;
        let mut progress = 0usize;
        let mut report = ChunkReport { cycles: 0, hold_cycles: 0, timing: LoopTiming::default() };
        let mut lateness = Vec::with_capacity(total_cycles);
        while progress < total_cycles {
            deadline += period;
            driver.clock_mut().sleep_until(deadline);
            lateness.push(driver.now().saturating_sub(deadline).as_secs_f64());
            report.cycles += 1;
            driver.poll()?;
            if self.estop.is_triggered() {
                driver.emergency_stop()?;
                return Err(RobotError::EmergencyStop);
            }
            let age = Self::feedback_age(driver).unwrap_or(Duration::MAX);
            if age > self.config.disable_after {
                driver.disable()?;
                return Err(RobotError::Watchdog {
                    age_s: age.as_secs_f64(),
                    limit_s: self.config.disable_after.as_secs_f64(),
                });
            }
            if age > self.config.hold_after {
                report.hold_cycles += 1;
                driver.command_joints(&last_sent, self.gripper_m)?;
                continue;
            }
            progress += 1;
            let t = progress as f64 * loop_dt;
            let seg = ((t / policy_dt).ceil() as usize).clamp(1, plan.len());
            let alpha = ((t - (seg - 1) as f64 * policy_dt) / policy_dt).clamp(0.0, 1.0);
            let from = if seg >= 2 { plan.get(seg - 2).map_or(q_start, |w| w.q) } else { q_start };
            let Some(wp) = plan.get(seg - 1) else { break };
            let q = lerp(&from, &wp.q, alpha);
            let check = self
                .envelope
                .check_joints(seg - 1, &q)
                .and_then(|_| self.envelope.check_velocity(seg - 1, &last_sent, &q, loop_dt * (1.0 + 1e-9)));
            if let Err(v) = check {
                driver.command_joints(&last_sent, self.gripper_m)?;
                return Err(v.into());
            }
            self.gripper_m = wp.gripper_m;
            driver.command_joints(&q, self.gripper_m)?;
            last_sent = q;
        }
        self.lateness_s.extend_from_slice(&lateness);
        report.timing = LoopTiming::from_lateness(loop_dt, lateness);
        Ok(report)
    }
}

/// `to`, moved back towards `from` along the joint-space segment so that no joint moves more than
/// `speed[i]·dt` (all joints scaled by one factor, so the direction is kept).
fn rate_limit(from: &Joints, to: &Joints, speed: &[f64; crate::kinematics::DOF], dt: f64) -> Joints {
    let mut a: f64 = 1.0;
    for i in 0..from.len() {
        let d = (to[i] - from[i]).abs();
        if d > speed[i] * dt {
            a = a.min(speed[i] * dt / d);
        }
    }
    if a >= 1.0 {
        return *to;
    }
    let mut q = *from;
    for i in 0..q.len() {
        q[i] += a * (to[i] - from[i]);
    }
    q
}

/// A pose as stored in replay files: translation (m) and unit quaternion (w, x, y, z).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PoseRecord {
    /// Translation (m).
    pub translation_m: [f64; 3],
    /// Rotation as (w, x, y, z).
    pub quat_wxyz: [f64; 4],
}

impl PoseRecord {
    /// From a pose.
    pub fn from_pose(p: &Pose) -> Self {
        let t = p.translation.vector;
        let q = p.rotation.quaternion();
        Self { translation_m: [t.x, t.y, t.z], quat_wxyz: [q.w, q.i, q.j, q.k] }
    }

    /// To a pose (the quaternion is normalised; a zero quaternion is an error).
    pub fn to_pose(&self) -> Result<Pose> {
        let [w, x, y, z] = self.quat_wxyz;
        let q = Quaternion::new(w, x, y, z);
        let n = q.norm();
        if n.is_nan() || n <= 1e-9 || !n.is_finite() {
            return Err(RobotError::InvalidInput(format!("quaternion {:?} cannot be normalised", self.quat_wxyz)));
        }
        let [tx, ty, tz] = self.translation_m;
        Ok(Pose::from_parts(Translation3::new(tx, ty, tz), UnitQuaternion::from_quaternion(q)))
    }
}

/// One step as stored in replay files.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StepRecord {
    /// TCP pose in the camera frame.
    pub camera_from_tcp: PoseRecord,
    /// Grasp command.
    pub grasp: Grasp,
}

/// A recorded sequence of action chunks with the camera extrinsics (JSON).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ReplayFile {
    /// Camera pose in the robot base frame.
    pub base_from_camera: PoseRecord,
    /// Rate of the chunks' steps (Hz).
    pub policy_rate_hz: f64,
    /// Chunks, each a list of steps.
    pub chunks: Vec<Vec<StepRecord>>,
}

impl ReplayFile {
    /// Reads a replay file; errors name the file, line and column.
    pub fn load(path: &Path) -> Result<Self> {
        let text =
            std::fs::read_to_string(path).map_err(|source| RobotError::Io { path: path.to_path_buf(), source })?;
        serde_json::from_str(&text).map_err(|e| RobotError::Json {
            path: path.to_path_buf(),
            line: e.line(),
            column: e.column(),
            message: e.to_string(),
        })
    }

    /// Writes the file atomically (temporary file in the same directory, then rename).
    pub fn save(&self, path: &Path) -> Result<()> {
        let io = |source| RobotError::Io { path: path.to_path_buf(), source };
        let text = serde_json::to_string_pretty(self).map_err(|e| RobotError::InvalidInput(e.to_string()))?;
        let mut tmp = path.as_os_str().to_owned();
        tmp.push(".tmp");
        let tmp = std::path::PathBuf::from(tmp);
        std::fs::write(&tmp, text).map_err(io)?;
        std::fs::rename(&tmp, path).map_err(io)
    }

    /// The camera extrinsics.
    pub fn base_from_camera(&self) -> Result<Pose> {
        self.base_from_camera.to_pose()
    }

    /// The chunks as [`ActionChunk`]s.
    pub fn action_chunks(&self) -> Result<Vec<ActionChunk>> {
        self.chunks
            .iter()
            .map(|c| {
                let steps = c
                    .iter()
                    .map(|s| Ok(ActionStep { camera_from_tcp: s.camera_from_tcp.to_pose()?, grasp: s.grasp }))
                    .collect::<Result<Vec<_>>>()?;
                Ok(ActionChunk { steps })
            })
            .collect()
    }
}

/// A demonstration replay: the TCP draws a 3 cm circle (period 4 s) in the base y–z plane around its pose
/// at `q_start`, toggling the grasp every 2 s; `seconds` of chunks of `chunk_len` steps at
/// `policy_rate_hz`, consecutive chunks starting `execute_steps` steps apart (as a receding-horizon
/// policy's would).
pub fn demo_replay(
    model: &ArmModel,
    base_from_camera: &Pose,
    q_start: &Joints,
    seconds: f64,
    policy_rate_hz: f64,
    chunk_len: usize,
    execute_steps: usize,
) -> ReplayFile {
    let centre = model.base_from_tcp(q_start);
    let camera_from_base = base_from_camera.inverse();
    let n_chunks = (seconds * policy_rate_hz / execute_steps.max(1) as f64).ceil() as usize;
    let radius = 0.03;
    let omega = 2.0 * std::f64::consts::PI / 4.0;
    let chunks = (0..n_chunks)
        .map(|c| {
            (0..chunk_len)
                .map(|j| {
                    let t = ((c * execute_steps + j + 1) as f64) / policy_rate_hz;
                    let offset = Vector3::new(0.0, radius * (omega * t).sin(), radius * (1.0 - (omega * t).cos()));
                    let base_from_tcp =
                        Pose::from_parts(Translation3::from(centre.translation.vector + offset), centre.rotation);
                    let grasp = if (t / 2.0).floor() as i64 % 2 == 0 { Grasp::Open } else { Grasp::Close };
                    StepRecord { camera_from_tcp: PoseRecord::from_pose(&(camera_from_base * base_from_tcp)), grasp }
                })
                .collect()
        })
        .collect();
    ReplayFile { base_from_camera: PoseRecord::from_pose(base_from_camera), policy_rate_hz, chunks }
}

/// A fixed, plausible camera placement for demos and tests: 0.5 m in front of and 0.4 m above the
/// base, looking back at the arm.
pub fn demo_base_from_camera() -> Pose {
    let rot = UnitQuaternion::from_euler_angles(-std::f64::consts::FRAC_PI_2 - 0.5, 0.0, std::f64::consts::FRAC_PI_2);
    Pose::from_parts(Translation3::new(0.8, 0.0, 0.4), rot)
}

/// Number of joints, re-exported for callers sizing buffers.
pub const JOINTS: usize = DOF;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rate_limit_scales_the_whole_joint_step_to_the_fastest_joints_limit() {
        let speed = [2.0; crate::kinematics::DOF];
        let from = [0.0; crate::kinematics::DOF];
        let mut to = [0.01, 0.0, 0.0, 0.0, 0.0, 0.2];
        assert_eq!(rate_limit(&from, &to, &speed, 0.1), to);
        to[5] = 0.4;
        let q = rate_limit(&from, &to, &speed, 0.1);
        assert!((q[5] - 0.2).abs() < 1e-12 && (q[0] - 0.005).abs() < 1e-12, "{q:?}");
    }
}
