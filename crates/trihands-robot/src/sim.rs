//! A simulated Piper that answers like the arm: it decodes the host's commands, enables its motors after
//! a delay, tracks joint targets with a speed limit, and sends status, end-pose (from FK), joint, gripper
//! and driver feedback on a fixed schedule.
//!
//! Feedback schedule (an inference, piper.md §6: ≈3040 frames/s): 0x2A1–0x2A8 and 0x251–0x256 at
//! 200 Hz, 0x261–0x266 at 40 Hz. Time is whatever the caller passes, so the same arm runs on
//! [`crate::clock::SimClock`] in tests ([`LockstepArm`]) or on wall time in a thread
//! ([`spawn_realtime`]).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use trihands_geometry::rotation::piper_euler_from_rotation;

use crate::bus::{CanBus, InMemoryEndpoint};
use crate::clock::{Clock, SimClock, SystemClock};
use crate::error::Result;
use crate::kinematics::{ArmModel, DOF, Joints};
use crate::protocol::{
    ArmStatusCode, CanFrame, Command, ControlMode, DRIVER_STATUS_ENABLED, EmergencyStop, EndVelAcc, Feedback,
    FeedbackControlMode, GRIPPER_STATUS_ENABLED, GripperCode, GripperTeachParams, LimitQuery, MotorSelect, MoveMode,
    ParamQuery, ParamReset, UNCHANGED_ANGLE_DDEG, UNCHANGED_SETTING, m_to_um, mdeg_to_rad, rad_to_mdeg, um_to_m,
};

/// The simulated arm's stored configuration (what 0x472 / 0x477 queries report and the set commands change).
/// The defaults are the model's joint limits and made-up end-effector values: the vendor does not publish
/// the firmware defaults.
#[derive(Debug, Clone, Copy, PartialEq)]
struct StoredConfig {
    /// Per joint: max angle, min angle (0.1°), max speed raw (0.01 rad/s), max acceleration raw.
    joints: [(i16, i16, u16, u16); DOF],
    end_vel_acc: EndVelAcc,
    collision_levels: [u8; DOF],
    gripper_teach: GripperTeachParams,
}

impl StoredConfig {
    fn defaults(model: &ArmModel) -> Self {
        let mut joints = [(0, 0, 0, 500); DOF];
        for (slot, l) in joints.iter_mut().zip(model.limits()) {
            *slot = (
                (l.upper.to_degrees() * 10.0).round() as i16,
                (l.lower.to_degrees() * 10.0).round() as i16,
                (l.velocity * 100.0).round() as u16,
                500,
            );
        }
        Self {
            joints,
            end_vel_acc: EndVelAcc {
                max_linear_vel_mm_s: 1000,
                max_angular_vel_mrad_s: 1000,
                max_linear_acc_mm_s2: 1000,
                max_angular_acc_mrad_s2: 1000,
            },
            collision_levels: [1; DOF],
            gripper_teach: GripperTeachParams { teach_stroke_percent: 100, max_stroke_mm: 70, teach_friction: 1 },
        }
    }
}

fn keep_or<T: PartialEq>(new: T, unchanged: T, old: T) -> T {
    if new == unchanged { old } else { new }
}

/// Behaviour of the simulated arm.
#[derive(Debug, Clone)]
pub struct SimConfig {
    /// Firmware version string the arm reports over 0x4AF.
    pub firmware: String,
    /// Delay between the first enable command and the drivers reporting enabled.
    pub enable_delay: Duration,
    /// Joint speed at 100 % speed (rad/s).
    pub max_joint_speed_rad_s: f64,
    /// Gripper speed (m/s).
    pub gripper_speed_m_s: f64,
    /// Period of the 0x2Ax / 0x25x feedback.
    pub fast_period: Duration,
    /// Period of the 0x26x feedback.
    pub slow_period: Duration,
    /// Initial joints (rad); default [`crate::kinematics::READY`].
    pub initial_joints: Joints,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            firmware: "S-V1.6-3".into(),
            enable_delay: Duration::from_millis(30),
            max_joint_speed_rad_s: 3.0,
            gripper_speed_m_s: 0.1,
            fast_period: Duration::from_millis(5),
            slow_period: Duration::from_millis(25),
            initial_joints: crate::kinematics::READY,
        }
    }
}

/// The simulated arm's state machine.
#[derive(Debug)]
pub struct SimulatedPiper {
    config: SimConfig,
    model: ArmModel,
    joints: Joints,
    target: Joints,
    gripper_m: f64,
    gripper_target_m: f64,
    gripper_enabled: bool,
    enabled: [bool; DOF],
    enable_at: Option<Duration>,
    control_mode: ControlMode,
    move_mode: MoveMode,
    speed_percent: u8,
    estopped: bool,
    feedback_on: bool,
    last_step: Duration,
    next_fast: Duration,
    next_slow: Duration,
    outbox: Vec<CanFrame>,
    commands_seen: usize,
    rejected_frames: usize,
    stored: StoredConfig,
}

impl SimulatedPiper {
    /// A simulated arm using `model` for its end-pose feedback.
    pub fn new(model: ArmModel, config: SimConfig) -> Self {
        let q = model.clamp(&config.initial_joints);
        Self {
            stored: StoredConfig::defaults(&model),
            model,
            joints: q,
            target: q,
            gripper_m: 0.0,
            gripper_target_m: 0.0,
            gripper_enabled: false,
            enabled: [false; DOF],
            enable_at: None,
            control_mode: ControlMode::Standby,
            move_mode: MoveMode::P,
            speed_percent: 0,
            estopped: false,
            feedback_on: true,
            last_step: Duration::ZERO,
            next_fast: Duration::ZERO,
            next_slow: Duration::ZERO,
            outbox: Vec::new(),
            commands_seen: 0,
            rejected_frames: 0,
            config,
        }
    }

    /// Current joints (rad).
    pub fn joints(&self) -> Joints {
        self.joints
    }

    /// Current gripper opening (m).
    pub fn gripper_m(&self) -> f64 {
        self.gripper_m
    }

    /// Whether all six drivers are enabled.
    pub fn all_enabled(&self) -> bool {
        self.enabled.iter().all(|e| *e)
    }

    /// Whether the e-stop is latched.
    pub fn estopped(&self) -> bool {
        self.estopped
    }

    /// Stops (false) or resumes (true) all periodic feedback, e.g. to test the host's watchdog.
    pub fn set_feedback(&mut self, on: bool) {
        self.feedback_on = on;
    }

    /// Frames decoded as commands so far.
    pub fn commands_seen(&self) -> usize {
        self.commands_seen
    }

    /// Frames the arm could not decode.
    pub fn rejected_frames(&self) -> usize {
        self.rejected_frames
    }

    fn reply(&mut self, fb: Feedback) {
        if let Ok(f) = fb.encode() {
            self.outbox.push(f);
        }
    }

    fn set_pair(&mut self, i: usize, a: i32, b: i32) {
        if self.control_mode != ControlMode::CanCommand || self.move_mode != MoveMode::J || self.estopped {
            return;
        }
        if let Some(t) = self.target.get_mut(i) {
            *t = mdeg_to_rad(a);
        }
        if let Some(t) = self.target.get_mut(i + 1) {
            *t = mdeg_to_rad(b);
        }
        self.target = self.model.clamp(&self.target);
        // The stored (configurable) angle limits bound the targets too, as the firmware's do.
        for (t, (max, min, ..)) in self.target.iter_mut().zip(self.stored.joints) {
            let (lo, hi) = ((f64::from(min) / 10.0).to_radians(), (f64::from(max) / 10.0).to_radians());
            if lo <= hi {
                *t = t.clamp(lo, hi);
            }
        }
    }

    /// The stored angle limits (rad, lower and upper) of joint `motor` (1–6).
    pub fn stored_joint_limits(&self, motor: u8) -> Option<(f64, f64)> {
        let (max, min, ..) = *self.stored.joints.get(usize::from(motor).checked_sub(1)?)?;
        Some(((f64::from(min) / 10.0).to_radians(), (f64::from(max) / 10.0).to_radians()))
    }

    /// Handles one frame from the host at time `now`.
    pub fn handle(&mut self, frame: &CanFrame, now: Duration) {
        let Ok(cmd) = Command::decode(frame) else {
            self.rejected_frames += 1;
            return;
        };
        self.commands_seen += 1;
        match cmd {
            Command::MotionCtrl1 { emergency_stop, .. } => match emergency_stop {
                EmergencyStop::QuickStop => {
                    self.estopped = true;
                    self.target = self.joints;
                }
                EmergencyStop::Resume => {
                    self.estopped = false;
                    self.enabled = [false; DOF];
                    self.enable_at = None;
                    self.target = self.joints;
                }
                EmergencyStop::None => {}
            },
            Command::MotionCtrl2 { control_mode, move_mode, speed_percent, .. } => {
                self.control_mode = control_mode;
                self.move_mode = move_mode;
                self.speed_percent = speed_percent;
            }
            Command::Joint12 { j1_mdeg, j2_mdeg } => self.set_pair(0, j1_mdeg, j2_mdeg),
            Command::Joint34 { j3_mdeg, j4_mdeg } => self.set_pair(2, j3_mdeg, j4_mdeg),
            Command::Joint56 { j5_mdeg, j6_mdeg } => self.set_pair(4, j5_mdeg, j6_mdeg),
            Command::Gripper { stroke_um, code, .. } => {
                self.gripper_enabled = matches!(code, GripperCode::Enable | GripperCode::EnableClearError);
                if self.gripper_enabled && !self.estopped {
                    self.gripper_target_m = um_to_m(stroke_um).clamp(0.0, 0.07);
                }
            }
            Command::MotorEnable { motor, enable } => {
                let all = matches!(motor, MotorSelect::Seven | MotorSelect::AllIncludingGripper);
                if enable {
                    if self.enable_at.is_none() && !self.all_enabled() {
                        self.enable_at = Some(now + self.config.enable_delay);
                    }
                } else {
                    for (i, e) in self.enabled.iter_mut().enumerate() {
                        if all || motor == MotorSelect::Joint(i as u8 + 1) {
                            *e = false;
                        }
                    }
                    self.enable_at = None;
                    self.target = self.joints;
                }
                self.reply(Feedback::SetAck { instruction_index: 0x71, zero_set_ok: 0 });
            }
            Command::QueryMotorLimits { motor, content } => {
                if let Some(&(max, min, speed, accel)) = self.stored.joints.get(usize::from(motor).saturating_sub(1)) {
                    self.reply(match content {
                        LimitQuery::AngleAndMaxSpeed => Feedback::MotorLimits {
                            motor,
                            max_angle_ddeg: max,
                            min_angle_ddeg: min,
                            max_speed_raw: speed,
                        },
                        LimitQuery::MaxAcceleration => Feedback::MotorMaxAccel { motor, max_accel_raw: accel },
                    });
                }
            }
            Command::JointConfig { motor, accel_valid, max_accel_centirad_s2, .. } => {
                if accel_valid && max_accel_centirad_s2 != UNCHANGED_SETTING {
                    for (i, j) in self.stored.joints.iter_mut().enumerate() {
                        if motor == 7 || usize::from(motor) == i + 1 {
                            j.3 = max_accel_centirad_s2;
                        }
                    }
                }
                self.reply(Feedback::SetAck { instruction_index: 0x75, zero_set_ok: 1 });
            }
            Command::MotorLimitsSet { motor, max_angle_ddeg, min_angle_ddeg, max_speed_raw } => {
                if let Some(j) = self.stored.joints.get_mut(usize::from(motor).saturating_sub(1)) {
                    j.0 = keep_or(max_angle_ddeg, UNCHANGED_ANGLE_DDEG, j.0);
                    j.1 = keep_or(min_angle_ddeg, UNCHANGED_ANGLE_DDEG, j.1);
                    j.2 = keep_or(max_speed_raw, UNCHANGED_SETTING, j.2);
                }
                self.reply(Feedback::SetAck { instruction_index: 0x74, zero_set_ok: 0 });
            }
            Command::ParamQueryConfig { query, reset, .. } => {
                let defaults = StoredConfig::defaults(&self.model);
                match reset {
                    ParamReset::None => {}
                    ParamReset::EndVelAccDefaults => self.stored.end_vel_acc = defaults.end_vel_acc,
                    ParamReset::JointLimitsDefaults => self.stored.joints = defaults.joints,
                }
                match query {
                    ParamQuery::EndVelAcc => self.reply(Feedback::EndVelAccParams(self.stored.end_vel_acc)),
                    ParamQuery::CollisionLevels => {
                        self.reply(Feedback::CollisionLevels { levels: self.stored.collision_levels });
                    }
                    ParamQuery::GripperTeachParams => {
                        self.reply(Feedback::GripperTeachParams(self.stored.gripper_teach))
                    }
                    ParamQuery::None | ParamQuery::TrajectoryIndex => {}
                }
                if reset != ParamReset::None {
                    self.reply(Feedback::SetAck { instruction_index: 0x77, zero_set_ok: 0 });
                }
            }
            Command::EndVelAccSet(e) => {
                let old = self.stored.end_vel_acc;
                self.stored.end_vel_acc = EndVelAcc {
                    max_linear_vel_mm_s: keep_or(e.max_linear_vel_mm_s, UNCHANGED_SETTING, old.max_linear_vel_mm_s),
                    max_angular_vel_mrad_s: keep_or(
                        e.max_angular_vel_mrad_s,
                        UNCHANGED_SETTING,
                        old.max_angular_vel_mrad_s,
                    ),
                    max_linear_acc_mm_s2: keep_or(e.max_linear_acc_mm_s2, UNCHANGED_SETTING, old.max_linear_acc_mm_s2),
                    max_angular_acc_mrad_s2: keep_or(
                        e.max_angular_acc_mrad_s2,
                        UNCHANGED_SETTING,
                        old.max_angular_acc_mrad_s2,
                    ),
                };
                self.reply(Feedback::SetAck { instruction_index: 0x79, zero_set_ok: 0 });
            }
            Command::CollisionLevelsSet { levels } => {
                self.stored.collision_levels = levels;
                self.reply(Feedback::SetAck { instruction_index: 0x7A, zero_set_ok: 0 });
            }
            Command::GripperTeachParamsSet(p) => {
                self.stored.gripper_teach = p;
                self.reply(Feedback::SetAck { instruction_index: 0x7D, zero_set_ok: 0 });
            }
            Command::MoveCPoint { .. } | Command::MasterArmHome { .. } => {}
            Command::MasterSlaveConfig { .. } => {}
            Command::FirmwareQuery => {
                let mut bytes = vec![0u8; 4];
                bytes.extend_from_slice(self.config.firmware.as_bytes());
                for chunk in bytes.chunks(8) {
                    let mut d = [0u8; 8];
                    if let Some(s) = d.get_mut(..chunk.len()) {
                        s.copy_from_slice(chunk);
                    }
                    self.reply(Feedback::FirmwareChunk(d));
                }
            }
            Command::EndPoseXY { .. } | Command::EndPoseZRx { .. } | Command::EndPoseRyRz { .. } | Command::Mit(_) => {}
        }
    }

    fn step_dynamics(&mut self, to: Duration) {
        let dt = to.saturating_sub(self.last_step).as_secs_f64();
        self.last_step = to;
        if let Some(at) = self.enable_at
            && to >= at
        {
            self.enabled = [true; DOF];
            self.enable_at = None;
        }
        let moving = self.all_enabled() && !self.estopped;
        if moving {
            let vmax = self.config.max_joint_speed_rad_s * f64::from(self.speed_percent.min(100)) / 100.0;
            for (q, t) in self.joints.iter_mut().zip(self.target.iter()) {
                let step = (t - *q).clamp(-vmax * dt, vmax * dt);
                *q += step;
            }
        }
        if self.gripper_enabled && !self.estopped {
            let g = self.config.gripper_speed_m_s * dt;
            self.gripper_m += (self.gripper_target_m - self.gripper_m).clamp(-g, g);
        }
    }

    fn emit_fast(&mut self) {
        let status = Feedback::ArmStatus {
            control_mode: match self.control_mode {
                ControlMode::CanCommand => FeedbackControlMode::CanCommand,
                _ => FeedbackControlMode::Standby,
            },
            status: if self.estopped { ArmStatusCode::EmergencyStop } else { ArmStatusCode::Normal },
            move_mode: self.move_mode,
            teach_state: 0,
            motion_not_reached: self.joints.iter().zip(&self.target).any(|(q, t)| (q - t).abs() > 1e-4),
            trajectory_point: 0,
            error_code: 0,
        };
        self.reply(status);
        let flange = self.model.base_from_flange(&self.joints);
        let t = flange.translation.vector;
        let (rx, ry, rz) = piper_euler_from_rotation(&flange.rotation.to_rotation_matrix());
        self.reply(Feedback::EndPoseXY { x_um: m_to_um(t.x), y_um: m_to_um(t.y) });
        self.reply(Feedback::EndPoseZRx { z_um: m_to_um(t.z), rx_mdeg: rad_to_mdeg(rx) });
        self.reply(Feedback::EndPoseRyRz { ry_mdeg: rad_to_mdeg(ry), rz_mdeg: rad_to_mdeg(rz) });
        let m = self.joints.map(rad_to_mdeg);
        self.reply(Feedback::Joint12 { j1_mdeg: m[0], j2_mdeg: m[1] });
        self.reply(Feedback::Joint34 { j3_mdeg: m[2], j4_mdeg: m[3] });
        self.reply(Feedback::Joint56 { j5_mdeg: m[4], j6_mdeg: m[5] });
        self.reply(Feedback::Gripper {
            stroke_um: m_to_um(self.gripper_m),
            effort_mnm: 0,
            status_bits: if self.gripper_enabled { GRIPPER_STATUS_ENABLED } else { 0 },
        });
        for motor in 1..=DOF as u8 {
            let q = self.joints.get(usize::from(motor - 1)).copied().unwrap_or(0.0);
            self.reply(Feedback::HighSpeed {
                motor,
                speed_mrad_s: 0,
                current_ma: 0,
                position_mrad: (q * 1000.0).round() as i32,
            });
        }
    }

    fn emit_slow(&mut self) {
        for motor in 1..=DOF as u8 {
            let on = self.enabled.get(usize::from(motor - 1)).copied().unwrap_or(false);
            self.reply(Feedback::LowSpeed {
                motor,
                voltage_dv: 240,
                driver_temp_c: 35,
                motor_temp_c: 30,
                status_bits: if on { DRIVER_STATUS_ENABLED } else { 0 },
                bus_current_ma: 0,
            });
        }
    }

    /// Advances the arm to `now`, emitting every periodic feedback frame that falls due; returns the
    /// frames to put on the bus (replies first).
    pub fn poll(&mut self, now: Duration) -> Vec<CanFrame> {
        while self.next_fast <= now || self.next_slow <= now {
            if self.next_fast <= self.next_slow {
                let t = self.next_fast;
                self.step_dynamics(t);
                if self.feedback_on {
                    self.emit_fast();
                }
                self.next_fast += self.config.fast_period;
            } else {
                let t = self.next_slow;
                self.step_dynamics(t);
                if self.feedback_on {
                    self.emit_slow();
                }
                self.next_slow += self.config.slow_period;
            }
        }
        std::mem::take(&mut self.outbox)
    }

    /// Reads all frames waiting at `endpoint`, handles them, advances to `now` and sends the feedback.
    pub fn service(&mut self, endpoint: &mut InMemoryEndpoint, now: Duration) -> Result<()> {
        while let Some(f) = endpoint.try_recv()? {
            self.handle(&f, now);
        }
        for f in self.poll(now) {
            endpoint.send(&f)?;
        }
        Ok(())
    }
}

/// The host's end of an in-memory bus whose other end is a [`SimulatedPiper`] stepped in lock-step
/// with a [`SimClock`]: every send and receive first brings the arm up to the clock's time. This is
/// how tests run the 200 Hz loop on simulated time.
#[derive(Debug)]
pub struct LockstepArm {
    host: InMemoryEndpoint,
    arm_end: InMemoryEndpoint,
    arm: SimulatedPiper,
    clock: SimClock,
}

impl LockstepArm {
    /// Connects `arm` to a fresh in-memory bus driven by `clock`.
    pub fn new(arm: SimulatedPiper, clock: SimClock) -> Self {
        let (host, arm_end) = crate::bus::InMemoryBus::pair();
        Self { host, arm_end, arm, clock }
    }

    /// The simulated arm.
    pub fn arm(&self) -> &SimulatedPiper {
        &self.arm
    }

    /// The simulated arm, mutably (e.g. to stop its feedback).
    pub fn arm_mut(&mut self) -> &mut SimulatedPiper {
        &mut self.arm
    }

    fn sync(&mut self) -> Result<()> {
        let now = self.clock.now();
        self.arm.service(&mut self.arm_end, now)
    }
}

impl CanBus for LockstepArm {
    fn send(&mut self, frame: &CanFrame) -> Result<()> {
        self.host.send(frame)?;
        self.sync()
    }

    fn try_recv(&mut self) -> Result<Option<CanFrame>> {
        self.sync()?;
        self.host.try_recv()
    }
}

/// A simulated arm running on wall time in its own thread, serving the arm end of an in-memory bus
/// every 0.5 ms. Dropping the handle (or [`RealtimeArm::stop`]) ends the thread.
#[derive(Debug)]
pub struct RealtimeArm {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<SimulatedPiper>>,
}

impl RealtimeArm {
    /// Stops the thread and returns the arm's final state.
    pub fn stop(mut self) -> Option<SimulatedPiper> {
        self.stop.store(true, Ordering::SeqCst);
        self.thread.take().and_then(|t| t.join().ok())
    }
}

impl Drop for RealtimeArm {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Starts `arm` on wall time; returns the thread handle and the host's endpoint.
pub fn spawn_realtime(mut arm: SimulatedPiper) -> (RealtimeArm, InMemoryEndpoint) {
    let (host, mut arm_end) = crate::bus::InMemoryBus::pair();
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    let thread = std::thread::spawn(move || {
        let mut clock = SystemClock::new();
        let tick = Duration::from_micros(500);
        let mut next = Duration::ZERO;
        while !flag.load(Ordering::SeqCst) {
            if arm.service(&mut arm_end, clock.now()).is_err() {
                break;
            }
            next += tick;
            clock.sleep_until(next);
        }
        arm
    });
    (RealtimeArm { stop, thread: Some(thread) }, host)
}
