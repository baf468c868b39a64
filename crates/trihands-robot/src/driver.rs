//! The Piper driver: bring-up, mode switching, joint/gripper commands, timestamped feedback state and
//! shutdown, over any [`CanBus`] and [`Clock`].
//!
//! Bring-up follows the SDK (piper.md §6): the 13 `PiperInit` frames (limit queries for motors 1–6,
//! content 1 and 2, then the firmware query), optionally `MasterSlaveConfig(0xFC, 0, 0, 0)` to force the
//! follower role, `EnableArm(7)` every 10 ms until all six drivers report bit 6 (enabled) in their
//! 0x261–0x266 feedback, gripper enable `GripperCtrl(0, 1000, 0x01, 0)`, a wait for the firmware reply,
//! and the switch to CAN-command / MOVE J. Every 200 Hz cycle then sends 0x151 (re-sent each cycle, as the
//! SDK demos and the ROS node do), 0x155–0x157 and 0x159.
//!
//! **Validate before bring-up, disable on failure after it.** [`load_replay`] / [`validate_replay`] check a
//! replay file (size, rates, finite values, step counts) before anything is sent.
//! [`PiperDriver::bring_up_guarded`] returns an [`EnabledArm`] guard: dropping it without
//! [`EnabledArm::shutdown`] (an early error return, or a panic unwinding through it) sends the shutdown
//! frames (gripper disable, motors disable, standby), and a bring-up that fails part-way sends them too.

use std::ops::{Deref, DerefMut};
use std::path::Path;
use std::time::Duration;

use crate::bus::CanBus;
use crate::clock::Clock;
use crate::error::{Result, RobotError};
use crate::executor::ReplayFile;
use crate::kinematics::{DOF, Joints, ZeroConvention, check_finite};
use crate::protocol::{
    ArmStatusCode, CanFrame, Command, ControlMode, DRIVER_STATUS_ENABLED, EmergencyStop, EndVelAcc, Feedback,
    FeedbackControlMode, GRIPPER_STATUS_ENABLED, GripperCode, GripperTeachParams, IdOffset, InstallationPose,
    LimitQuery, Linkage, MitMode, MotorSelect, MoveMode, ProtocolError, firmware_version, joint_command_frames,
    m_to_um, mdeg_to_rad, um_to_m,
};

/// A value with the time it was received (the driver clock's time).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stamped<T> {
    /// The value.
    pub value: T,
    /// When it arrived.
    pub at: Duration,
}

/// Decoded 0x2A1.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ArmStatus {
    /// Control mode.
    pub control_mode: FeedbackControlMode,
    /// Status code.
    pub status: ArmStatusCode,
    /// Move mode.
    pub move_mode: MoveMode,
    /// Error bits (bit 8+k: joint k+1 angle limit, bit k: joint k+1 communication error).
    pub error_code: u16,
}

/// Angle limits and max speed of one motor, as reported in 0x473.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotorLimitReport {
    /// Lower limit (rad).
    pub min_rad: f64,
    /// Upper limit (rad).
    pub max_rad: f64,
    /// Raw max-speed value (unit in conflict, piper.md §5).
    pub max_speed_raw: u16,
    /// The raw 0.1° limits as sent by the arm (max, min).
    pub raw_ddeg: (i16, i16),
    /// When the reply arrived.
    pub at: Duration,
}

/// Everything the driver has heard from the arm, each with its arrival time.
#[derive(Debug, Clone, Default)]
pub struct ArmState {
    joint_pairs: [Option<Stamped<[f64; 2]>>; 3],
    end_pose_parts: [Option<Stamped<[i32; 2]>>; 3],
    /// Latest 0x2A1.
    pub status: Option<Stamped<ArmStatus>>,
    /// Latest gripper opening (m) and whether it is enabled.
    pub gripper: Option<Stamped<(f64, bool)>>,
    /// Latest per-driver enable bits (0x261–0x266).
    pub drivers_enabled: [Option<Stamped<bool>>; DOF],
    /// Latest per-motor position from the high-speed feedback (rad).
    pub motor_position_rad: [Option<Stamped<f64>>; DOF],
    /// Motor limit replies (0x473).
    pub motor_limits: [Option<MotorLimitReport>; DOF],
    /// Max-acceleration replies (0x47C), raw.
    pub motor_max_accel_raw: [Option<Stamped<u16>>; DOF],
    /// The latest set-command acknowledgement (0x476): instruction index and zero-set flag.
    pub last_ack: Option<Stamped<(u8, u8)>>,
    /// The latest end-effector limits reply (0x478).
    pub end_vel_acc: Option<Stamped<EndVelAcc>>,
    /// The latest collision-level reply (0x47B).
    pub collision_levels: Option<Stamped<[u8; DOF]>>,
    /// The latest gripper / teach-pendant parameter reply (0x47E).
    pub gripper_teach: Option<Stamped<GripperTeachParams>>,
    firmware_bytes: Vec<u8>,
    /// Frames that failed to decode, and the last such error.
    pub decode_errors: u64,
    /// The last decode error.
    pub last_decode_error: Option<ProtocolError>,
}

impl ArmState {
    /// Joint angles (rad) once all three joint frames have arrived, stamped with the oldest frame's time.
    pub fn joints(&self) -> Option<Stamped<Joints>> {
        let [Some(a), Some(b), Some(c)] = self.joint_pairs else { return None };
        Some(Stamped {
            value: [a.value[0], a.value[1], b.value[0], b.value[1], c.value[0], c.value[1]],
            at: a.at.min(b.at).min(c.at),
        })
    }

    /// The end pose the firmware reports: (x, y, z) in m and (rx, ry, rz) in rad, Piper Euler convention.
    pub fn end_pose(&self) -> Option<Stamped<([f64; 3], [f64; 3])>> {
        let [Some(a), Some(b), Some(c)] = self.end_pose_parts else { return None };
        let r = |mdeg: i32| mdeg_to_rad(mdeg);
        Some(Stamped {
            value: (
                [um_to_m(a.value[0]), um_to_m(a.value[1]), um_to_m(b.value[0])],
                [r(b.value[1]), r(c.value[0]), r(c.value[1])],
            ),
            at: a.at.min(b.at).min(c.at),
        })
    }

    /// Whether all six drivers last reported enabled.
    pub fn all_enabled(&self) -> bool {
        self.drivers_enabled.iter().all(|e| e.is_some_and(|s| s.value))
    }

    /// The firmware version from the 0x4AF replies so far.
    pub fn firmware(&self) -> Option<String> {
        firmware_version(&self.firmware_bytes)
    }

    /// Time of the newest periodic feedback frame of any kind.
    pub fn newest_feedback(&self) -> Option<Duration> {
        let joints = self.joint_pairs.iter().flatten().map(|s| s.at);
        let status = self.status.iter().map(|s| s.at);
        joints.chain(status).max()
    }

    fn apply(&mut self, fb: Feedback, at: Duration) {
        let pair = |a: i32, b: i32| Stamped { value: [mdeg_to_rad(a), mdeg_to_rad(b)], at };
        match fb {
            Feedback::ArmStatus { control_mode, status, move_mode, error_code, .. } => {
                self.status = Some(Stamped { value: ArmStatus { control_mode, status, move_mode, error_code }, at });
            }
            Feedback::EndPoseXY { x_um, y_um } => self.end_pose_parts[0] = Some(Stamped { value: [x_um, y_um], at }),
            Feedback::EndPoseZRx { z_um, rx_mdeg } => {
                self.end_pose_parts[1] = Some(Stamped { value: [z_um, rx_mdeg], at });
            }
            Feedback::EndPoseRyRz { ry_mdeg, rz_mdeg } => {
                self.end_pose_parts[2] = Some(Stamped { value: [ry_mdeg, rz_mdeg], at });
            }
            Feedback::Joint12 { j1_mdeg, j2_mdeg } => self.joint_pairs[0] = Some(pair(j1_mdeg, j2_mdeg)),
            Feedback::Joint34 { j3_mdeg, j4_mdeg } => self.joint_pairs[1] = Some(pair(j3_mdeg, j4_mdeg)),
            Feedback::Joint56 { j5_mdeg, j6_mdeg } => self.joint_pairs[2] = Some(pair(j5_mdeg, j6_mdeg)),
            Feedback::Gripper { stroke_um, status_bits, .. } => {
                self.gripper =
                    Some(Stamped { value: (um_to_m(stroke_um), status_bits & GRIPPER_STATUS_ENABLED != 0), at });
            }
            Feedback::HighSpeed { motor, position_mrad, .. } => {
                if let Some(slot) = self.motor_position_rad.get_mut(usize::from(motor).wrapping_sub(1)) {
                    *slot = Some(Stamped { value: f64::from(position_mrad) * 1e-3, at });
                }
            }
            Feedback::LowSpeed { motor, status_bits, .. } => {
                if let Some(slot) = self.drivers_enabled.get_mut(usize::from(motor).wrapping_sub(1)) {
                    *slot = Some(Stamped { value: status_bits & DRIVER_STATUS_ENABLED != 0, at });
                }
            }
            Feedback::MotorLimits { motor, max_angle_ddeg, min_angle_ddeg, max_speed_raw } => {
                if let Some(slot) = self.motor_limits.get_mut(usize::from(motor).wrapping_sub(1)) {
                    *slot = Some(MotorLimitReport {
                        min_rad: (f64::from(min_angle_ddeg) / 10.0).to_radians(),
                        max_rad: (f64::from(max_angle_ddeg) / 10.0).to_radians(),
                        max_speed_raw,
                        raw_ddeg: (max_angle_ddeg, min_angle_ddeg),
                        at,
                    });
                }
            }
            Feedback::MotorMaxAccel { motor, max_accel_raw } => {
                if let Some(slot) = self.motor_max_accel_raw.get_mut(usize::from(motor).wrapping_sub(1)) {
                    *slot = Some(Stamped { value: max_accel_raw, at });
                }
            }
            Feedback::SetAck { instruction_index, zero_set_ok } => {
                self.last_ack = Some(Stamped { value: (instruction_index, zero_set_ok), at });
            }
            Feedback::EndVelAccParams(e) => self.end_vel_acc = Some(Stamped { value: e, at }),
            Feedback::CollisionLevels { levels } => self.collision_levels = Some(Stamped { value: levels, at }),
            Feedback::GripperTeachParams(p) => self.gripper_teach = Some(Stamped { value: p, at }),
            Feedback::FirmwareChunk(bytes) => {
                if self.firmware_bytes.len() < 256 {
                    self.firmware_bytes.extend_from_slice(&bytes);
                }
            }
            Feedback::LeaderCommand(_) => {}
        }
    }
}

/// Driver settings.
#[derive(Debug, Clone)]
pub struct DriverConfig {
    /// The joint-zero convention the host's kinematic model uses. Bring-up fails if the firmware
    /// reports a version with the other convention; `None` skips the check (not recommended).
    pub expected_zero: Option<ZeroConvention>,
    /// Send `MasterSlaveConfig(0xFC, 0, 0, 0)` during bring-up to force the follower role.
    pub force_follower: bool,
    /// Give up enabling after this long.
    pub enable_timeout: Duration,
    /// Interval between enable commands.
    pub enable_retry: Duration,
    /// How long to wait for the firmware reply after enabling.
    pub firmware_timeout: Duration,
    /// Speed percentage sent in 0x151 (0–100).
    pub speed_percent: u8,
    /// Gripper effort sent in 0x159 (0.001 N·m, 0–5000).
    pub gripper_effort_mnm: u16,
}

impl Default for DriverConfig {
    fn default() -> Self {
        Self {
            expected_zero: None,
            force_follower: true,
            enable_timeout: Duration::from_secs(3),
            enable_retry: Duration::from_millis(10),
            firmware_timeout: Duration::from_millis(500),
            speed_percent: 100,
            gripper_effort_mnm: 1000,
        }
    }
}

/// What bring-up found.
#[derive(Debug, Clone, PartialEq)]
pub struct BringUpReport {
    /// Firmware version, if the arm answered.
    pub firmware: Option<String>,
    /// Its joint-zero convention.
    pub zero: Option<ZeroConvention>,
    /// Time from the first enable command to all drivers enabled.
    pub enable_time: Duration,
    /// Enable commands sent.
    pub enable_attempts: usize,
    /// Reported motor limits (those that arrived).
    pub motor_limits: [Option<MotorLimitReport>; DOF],
}

/// The Piper driver.
#[derive(Debug)]
pub struct PiperDriver<B, C> {
    bus: B,
    clock: C,
    config: DriverConfig,
    state: ArmState,
    last_command: Option<(Joints, f64)>,
    frames_sent: u64,
}

impl<B: CanBus, C: Clock> PiperDriver<B, C> {
    /// A driver on `bus` with time from `clock`.
    pub fn new(bus: B, clock: C, config: DriverConfig) -> Self {
        Self { bus, clock, config, state: ArmState::default(), last_command: None, frames_sent: 0 }
    }

    /// The feedback state.
    pub fn state(&self) -> &ArmState {
        &self.state
    }

    /// The clock.
    pub fn clock(&self) -> &C {
        &self.clock
    }

    /// The clock, mutably (to sleep on it).
    pub fn clock_mut(&mut self) -> &mut C {
        &mut self.clock
    }

    /// The bus.
    pub fn bus_mut(&mut self) -> &mut B {
        &mut self.bus
    }

    /// The configuration.
    pub fn config(&self) -> &DriverConfig {
        &self.config
    }

    /// The last joint/gripper command sent (rad, m).
    pub fn last_command(&self) -> Option<(Joints, f64)> {
        self.last_command
    }

    /// Frames sent so far.
    pub fn frames_sent(&self) -> u64 {
        self.frames_sent
    }

    /// Time now on the driver's clock.
    pub fn now(&self) -> Duration {
        self.clock.now()
    }

    fn send_frame(&mut self, frame: &CanFrame) -> Result<()> {
        self.bus.send(frame)?;
        self.frames_sent += 1;
        Ok(())
    }

    /// Encodes and sends one command.
    pub fn send(&mut self, cmd: &Command) -> Result<()> {
        let frame = cmd.encode()?;
        self.send_frame(&frame)
    }

    /// Reads every waiting frame into the feedback state; returns how many were read.
    pub fn poll(&mut self) -> Result<usize> {
        let mut n = 0;
        while let Some(frame) = self.bus.try_recv()? {
            n += 1;
            let at = self.clock.now();
            match Feedback::decode(&frame) {
                Ok(fb) => self.state.apply(fb, at),
                Err(e) => {
                    self.state.decode_errors += 1;
                    self.state.last_decode_error = Some(e);
                }
            }
        }
        Ok(n)
    }

    pub(crate) fn sleep_for(&mut self, dt: Duration) {
        let t = self.clock.now() + dt;
        self.clock.sleep_until(t);
    }

    /// Switches control mode / move mode (0x151).
    pub fn set_mode(&mut self, control_mode: ControlMode, move_mode: MoveMode) -> Result<()> {
        self.send(&Command::MotionCtrl2 {
            control_mode,
            move_mode,
            speed_percent: self.config.speed_percent,
            mit_mode: MitMode::PositionVelocity,
            residence_time_s: 0,
            installation: InstallationPose::Unchanged,
        })
    }

    /// Brings the arm up (see the module docs).
    pub fn bring_up(&mut self) -> Result<BringUpReport> {
        for content in [LimitQuery::AngleAndMaxSpeed, LimitQuery::MaxAcceleration] {
            for motor in 1..=DOF as u8 {
                self.send(&Command::QueryMotorLimits { motor, content })?;
            }
        }
        self.send(&Command::FirmwareQuery)?;
        if self.config.force_follower {
            self.send(&Command::MasterSlaveConfig {
                linkage: Linkage::MotionOutput,
                feedback_offset: IdOffset::Default,
                control_offset: IdOffset::Default,
                linkage_offset: IdOffset::Default,
            })?;
        }
        let start = self.clock.now();
        let mut attempts = 0;
        loop {
            self.poll()?;
            if self.state.all_enabled() {
                break;
            }
            if self.clock.now() - start > self.config.enable_timeout {
                return Err(RobotError::Timeout(format!(
                    "drivers not enabled after {:.2} s ({attempts} enable commands)",
                    self.config.enable_timeout.as_secs_f64()
                )));
            }
            self.send(&Command::MotorEnable { motor: MotorSelect::Seven, enable: true })?;
            attempts += 1;
            self.sleep_for(self.config.enable_retry);
        }
        let enable_time = self.clock.now() - start;
        self.send(&Command::Gripper {
            stroke_um: 0,
            effort_mnm: self.config.gripper_effort_mnm,
            code: GripperCode::Enable,
            set_zero: false,
        })?;
        let fw_start = self.clock.now();
        while self.state.firmware().is_none_or(|f| f.len() < 8)
            && self.clock.now() - fw_start < self.config.firmware_timeout
        {
            self.sleep_for(self.config.enable_retry);
            self.poll()?;
        }
        let firmware = self.state.firmware();
        let zero = firmware.as_deref().and_then(|f| ZeroConvention::for_firmware(f).ok());
        if let (Some(expected), Some(found)) = (self.config.expected_zero, zero)
            && expected != found
        {
            return Err(RobotError::Chain(format!(
                "firmware {} uses the {found:?} joint zero but the kinematic model is {expected:?}",
                firmware.as_deref().unwrap_or("?")
            )));
        }
        self.set_mode(ControlMode::CanCommand, MoveMode::J)?;
        Ok(BringUpReport {
            firmware,
            zero,
            enable_time,
            enable_attempts: attempts,
            motor_limits: self.state.motor_limits,
        })
    }

    /// One control-loop command: 0x151 (CAN command, MOVE J), 0x155–0x157 and 0x159 (gripper opening in m).
    /// This is the raw path; [`crate::executor`] checks the safety envelope before calling it.
    pub fn command_joints(&mut self, q_rad: &Joints, gripper_m: f64) -> Result<()> {
        check_finite(q_rad)?;
        if !gripper_m.is_finite() {
            return Err(RobotError::InvalidInput(format!("gripper opening {gripper_m} is not finite")));
        }
        self.set_mode(ControlMode::CanCommand, MoveMode::J)?;
        for f in joint_command_frames(q_rad) {
            self.send_frame(&f)?;
        }
        self.send(&Command::Gripper {
            stroke_um: m_to_um(gripper_m),
            effort_mnm: self.config.gripper_effort_mnm,
            code: GripperCode::Enable,
            set_zero: false,
        })?;
        self.last_command = Some((*q_rad, gripper_m));
        Ok(())
    }

    /// Emergency stop: 0x150 quick stop.
    pub fn emergency_stop(&mut self) -> Result<()> {
        self.send(&Command::MotionCtrl1 {
            emergency_stop: EmergencyStop::QuickStop,
            trajectory: 0,
            drag_teach: 0,
            trajectory_index: 0,
            name_index: 0,
            crc16: 0,
        })
    }

    /// Disables all motors (0x471 `07 01`). The arm is de-powered and drops: move it to a rest pose first.
    pub fn disable(&mut self) -> Result<()> {
        self.send(&Command::MotorEnable { motor: MotorSelect::Seven, enable: false })
    }

    /// Clean shutdown: gripper disable, all motors disabled, control mode back to standby. Each frame is
    /// tried even when an earlier one failed; the first error is returned.
    pub fn shutdown(&mut self) -> Result<()> {
        let gripper =
            self.send(&Command::Gripper { stroke_um: 0, effort_mnm: 0, code: GripperCode::Disable, set_zero: false });
        let motors = self.disable();
        let mode = self.set_mode(ControlMode::Standby, MoveMode::P);
        gripper.and(motors).and(mode)
    }

    /// [`PiperDriver::bring_up`], returning a guard that shuts the arm down when dropped (see
    /// [`EnabledArm`]). If bring-up fails after enable commands may have been sent (timeout, firmware
    /// mismatch, bus error), the shutdown frames are sent before the error is returned.
    pub fn bring_up_guarded(&mut self) -> Result<(EnabledArm<'_, B, C>, BringUpReport)> {
        match self.bring_up() {
            Ok(report) => Ok((EnabledArm { driver: self, armed: true }, report)),
            Err(e) => {
                let _ = self.shutdown();
                Err(e)
            }
        }
    }
}

/// An enabled arm. It dereferences to its [`PiperDriver`]; [`EnabledArm::shutdown`] ends the session
/// cleanly. Dropped any other way — an error returned with `?`, or a panic unwinding through its owner —
/// it sends the shutdown frames (gripper disable, all motors disabled, standby), ignoring bus errors.
#[derive(Debug)]
pub struct EnabledArm<'a, B: CanBus, C: Clock> {
    driver: &'a mut PiperDriver<B, C>,
    armed: bool,
}

impl<B: CanBus, C: Clock> EnabledArm<'_, B, C> {
    /// Clean shutdown ([`PiperDriver::shutdown`]); the guard then does nothing more.
    pub fn shutdown(mut self) -> Result<()> {
        self.armed = false;
        self.driver.shutdown()
    }
}

impl<B: CanBus, C: Clock> Deref for EnabledArm<'_, B, C> {
    type Target = PiperDriver<B, C>;

    fn deref(&self) -> &Self::Target {
        self.driver
    }
}

impl<B: CanBus, C: Clock> DerefMut for EnabledArm<'_, B, C> {
    fn deref_mut(&mut self) -> &mut Self::Target {
        self.driver
    }
}

impl<B: CanBus, C: Clock> Drop for EnabledArm<'_, B, C> {
    fn drop(&mut self) {
        if self.armed {
            let _ = self.driver.shutdown();
        }
    }
}

/// Bounds a replay file must satisfy before the arm is brought up.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayLimits {
    /// Largest file accepted by [`load_replay`] (bytes).
    pub max_file_bytes: u64,
    /// Most chunks.
    pub max_chunks: usize,
    /// Most steps in one chunk.
    pub max_steps_per_chunk: usize,
    /// Slowest step rate (Hz).
    pub min_rate_hz: f64,
    /// Fastest step rate (Hz); the executor's command loop runs at 200 Hz.
    pub max_rate_hz: f64,
    /// Largest |translation| component of any pose (m).
    pub max_translation_m: f64,
}

impl Default for ReplayLimits {
    fn default() -> Self {
        Self {
            max_file_bytes: 256 << 20,
            max_chunks: 1_000_000,
            max_steps_per_chunk: 10_000,
            min_rate_hz: 1.0,
            max_rate_hz: 200.0,
            max_translation_m: 100.0,
        }
    }
}

/// Checks a replay before bring-up: `policy_rate_hz` finite and within the limits, at least one chunk and
/// no empty chunk, sizes within the limits, every translation finite and bounded, every quaternion finite
/// and normalisable. Errors are [`RobotError::InvalidInput`] naming the chunk and step.
pub fn validate_replay(replay: &ReplayFile, limits: &ReplayLimits) -> Result<()> {
    let bad = |m: String| Err(RobotError::InvalidInput(m));
    let r = replay.policy_rate_hz;
    if !r.is_finite() || r < limits.min_rate_hz || r > limits.max_rate_hz {
        return bad(format!(
            "policy_rate_hz {r} is outside {}–{} Hz (it must be a finite positive rate)",
            limits.min_rate_hz, limits.max_rate_hz
        ));
    }
    if replay.chunks.is_empty() {
        return bad("the replay has no chunks".into());
    }
    if replay.chunks.len() > limits.max_chunks {
        return bad(format!("{} chunks (at most {})", replay.chunks.len(), limits.max_chunks));
    }
    let check_pose = |what: &str, p: &crate::executor::PoseRecord| -> Result<()> {
        if let Some(v) = p.translation_m.iter().find(|v| !v.is_finite() || v.abs() > limits.max_translation_m) {
            return bad(format!(
                "{what}: translation component {v} m is not finite or beyond {} m",
                limits.max_translation_m
            ));
        }
        if p.quat_wxyz.iter().any(|v| !v.is_finite()) {
            return bad(format!("{what}: quaternion {:?} is not finite", p.quat_wxyz));
        }
        p.to_pose().map(|_| ()).map_err(|e| RobotError::InvalidInput(format!("{what}: {e}")))
    };
    check_pose("base_from_camera", &replay.base_from_camera)?;
    for (c, chunk) in replay.chunks.iter().enumerate() {
        if chunk.is_empty() {
            return bad(format!("chunk {c} is empty"));
        }
        if chunk.len() > limits.max_steps_per_chunk {
            return bad(format!("chunk {c} has {} steps (at most {})", chunk.len(), limits.max_steps_per_chunk));
        }
        for (k, step) in chunk.iter().enumerate() {
            check_pose(&format!("chunk {c}, step {k}"), &step.camera_from_tcp)?;
        }
    }
    Ok(())
}

/// Reads a replay file (refusing files over `limits.max_file_bytes` before reading them) and
/// [`validate_replay`]s it; errors name the file.
pub fn load_replay(path: &Path, limits: &ReplayLimits) -> Result<ReplayFile> {
    let meta = std::fs::metadata(path).map_err(|source| RobotError::Io { path: path.to_path_buf(), source })?;
    if !meta.is_file() {
        return Err(RobotError::InvalidInput(format!("{}: not a regular file", path.display())));
    }
    if meta.len() > limits.max_file_bytes {
        return Err(RobotError::InvalidInput(format!(
            "{}: {} bytes, more than the {} bytes a replay file may have",
            path.display(),
            meta.len(),
            limits.max_file_bytes
        )));
    }
    let replay = ReplayFile::load(path)?;
    validate_replay(&replay, limits).map_err(|e| match e {
        RobotError::InvalidInput(m) => RobotError::InvalidInput(format!("{}: {m}", path.display())),
        other => other,
    })?;
    Ok(replay)
}
