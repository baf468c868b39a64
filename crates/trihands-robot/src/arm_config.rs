//! Reading and writing the arm's stored configuration — joint angle limits, max joint speeds and
//! accelerations (0x472 → 0x473 / 0x47C, 0x474, 0x475, 0x477 reset), end-effector limits (0x477 → 0x478),
//! collision levels (0x477 → 0x47B) and gripper / teach-pendant parameters (0x477 → 0x47E) — over a
//! [`PiperDriver`], without enabling the motors.
//!
//! Every write is checked before it is sent (motor 1–6, limits inside [`SDK_JOINT_LIMITS`], min < max,
//! speed 0–3000, acceleration 0–500) and read back afterwards: a value the arm does not report back is a
//! [`RobotError::ConfigMismatch`], no reply a [`RobotError::Timeout`]. Confirmation by the user is the
//! caller's job (the CLI asks, or takes `--yes`). The 0x476 acknowledgement is recorded
//! ([`crate::driver::ArmState::last_ack`]) but not required: which set commands the firmware acknowledges
//! is not documented; the read-back is what counts.

use std::time::Duration;

use crate::bus::CanBus;
use crate::clock::Clock;
use crate::driver::PiperDriver;
use crate::error::{Result, RobotError};
use crate::kinematics::{DOF, SDK_JOINT_LIMITS};
use crate::protocol::{
    Command, EndLoad, EndVelAcc, GripperTeachParams, LimitQuery, MAX_JOINT_SPEED_RAW, ParamQuery, ParamReset,
    PeriodicFeedback48x, UNCHANGED_ANGLE_DDEG, UNCHANGED_SETTING,
};

/// Largest max-acceleration setting the SDK accepts in 0x475 (0.01 rad/s²).
pub const MAX_JOINT_ACCEL_CENTIRAD_S2: u16 = 500;

/// One joint's stored limits as the arm reports them (protocol units).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct JointConfigReport {
    /// Motor 1–6.
    pub motor: u8,
    /// Min angle (0.1°).
    pub min_angle_ddeg: i16,
    /// Max angle (0.1°).
    pub max_angle_ddeg: i16,
    /// Max joint speed, raw (0.01 rad/s per AgileX support, 0.001 rad/s per the SDK text).
    pub max_speed_raw: u16,
    /// Max acceleration, raw (0x47C; SDK text 0.001 rad/s², the 0x475 setting uses 0.01 rad/s²).
    pub max_accel_raw: u16,
}

/// A change to one joint's limits; `None` leaves a value unchanged.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct JointLimitChange {
    /// Motor 1–6.
    pub motor: u8,
    /// New min angle (degrees).
    pub min_deg: Option<f64>,
    /// New max angle (degrees).
    pub max_deg: Option<f64>,
    /// New max joint speed, raw (0–3000).
    pub max_speed_raw: Option<u16>,
    /// New max acceleration (0.01 rad/s², 0–500), sent with 0x475.
    pub max_accel_centirad_s2: Option<u16>,
}

impl JointLimitChange {
    /// Whether the change sets anything.
    pub fn is_empty(&self) -> bool {
        self.min_deg.is_none()
            && self.max_deg.is_none()
            && self.max_speed_raw.is_none()
            && self.max_accel_centirad_s2.is_none()
    }

    /// Checks the change against the protocol ranges and the SDK joint limits; returns the 0x474 angles
    /// (max, min) in 0.1°, [`UNCHANGED_ANGLE_DDEG`] where unchanged.
    pub fn validate(&self) -> Result<(i16, i16)> {
        let bad = |m: String| Err(RobotError::InvalidInput(m));
        let Some(sdk) = usize::from(self.motor).checked_sub(1).and_then(|i| SDK_JOINT_LIMITS.get(i)) else {
            return bad(format!("motor {} is not a joint motor (1–6)", self.motor));
        };
        if self.is_empty() {
            return bad(format!("nothing to change for joint {}", self.motor));
        }
        let (lo, hi) = (sdk.lower.to_degrees(), sdk.upper.to_degrees());
        let ddeg = |name: &str, v: Option<f64>| -> Result<i16> {
            match v {
                None => Ok(UNCHANGED_ANGLE_DDEG),
                Some(d) if d.is_finite() && d >= lo - 0.05 && d <= hi + 0.05 => Ok((d * 10.0).round() as i16),
                Some(d) => Err(RobotError::InvalidInput(format!(
                    "joint {} {name} {d}° is outside the SDK joint range [{lo:.2}°, {hi:.2}°]",
                    self.motor
                ))),
            }
        };
        let (max, min) = (ddeg("max", self.max_deg)?, ddeg("min", self.min_deg)?);
        if let (Some(a), Some(b)) = (self.min_deg, self.max_deg)
            && a >= b
        {
            return bad(format!("joint {}: min {a}° is not below max {b}°", self.motor));
        }
        if let Some(v) = self.max_speed_raw
            && v > MAX_JOINT_SPEED_RAW
        {
            return bad(format!("max speed {v} is above {MAX_JOINT_SPEED_RAW}"));
        }
        if let Some(a) = self.max_accel_centirad_s2
            && a > MAX_JOINT_ACCEL_CENTIRAD_S2
        {
            return bad(format!("max acceleration {a} is above {MAX_JOINT_ACCEL_CENTIRAD_S2}"));
        }
        Ok((max, min))
    }
}

impl<B: CanBus, C: Clock> PiperDriver<B, C> {
    /// Polls every `retry` until `done` holds or `timeout` passes.
    fn wait_for(&mut self, timeout: Duration, what: &str, done: impl Fn(&Self) -> bool) -> Result<()> {
        let start = self.now();
        loop {
            self.poll()?;
            if done(self) {
                return Ok(());
            }
            if self.now() - start > timeout {
                return Err(RobotError::Timeout(format!("no {what} within {:.2} s", timeout.as_secs_f64())));
            }
            self.sleep_for(Duration::from_millis(5));
        }
    }

    /// Queries and returns all six joints' limits, max speeds and accelerations (0x472 content 1 and 2).
    pub fn read_joint_config(&mut self, timeout: Duration) -> Result<[JointConfigReport; DOF]> {
        let sent = self.now();
        for content in [LimitQuery::AngleAndMaxSpeed, LimitQuery::MaxAcceleration] {
            for motor in 1..=DOF as u8 {
                self.send(&Command::QueryMotorLimits { motor, content })?;
            }
        }
        self.wait_for(timeout, "reply to the joint-limit queries (0x473, 0x47C)", |d| {
            let s = d.state();
            s.motor_limits.iter().all(|l| l.is_some_and(|l| l.at >= sent))
                && s.motor_max_accel_raw.iter().all(|a| a.is_some_and(|a| a.at >= sent))
        })?;
        let s = self.state();
        let mut out =
            [JointConfigReport { motor: 0, min_angle_ddeg: 0, max_angle_ddeg: 0, max_speed_raw: 0, max_accel_raw: 0 };
                DOF];
        for (i, slot) in out.iter_mut().enumerate() {
            if let (Some(Some(l)), Some(Some(a))) = (s.motor_limits.get(i), s.motor_max_accel_raw.get(i)) {
                *slot = JointConfigReport {
                    motor: i as u8 + 1,
                    max_angle_ddeg: l.raw_ddeg.0,
                    min_angle_ddeg: l.raw_ddeg.1,
                    max_speed_raw: l.max_speed_raw,
                    max_accel_raw: a.value,
                };
            }
        }
        Ok(out)
    }

    /// Writes one joint's limits (0x474 and/or 0x475), then reads all joints back and checks that the
    /// changed values took effect; returns the read-back.
    pub fn write_joint_limits(
        &mut self,
        change: &JointLimitChange,
        timeout: Duration,
    ) -> Result<[JointConfigReport; DOF]> {
        let (max, min) = change.validate()?;
        if change.min_deg.is_some() || change.max_deg.is_some() || change.max_speed_raw.is_some() {
            self.send(&Command::MotorLimitsSet {
                motor: change.motor,
                max_angle_ddeg: max,
                min_angle_ddeg: min,
                max_speed_raw: change.max_speed_raw.unwrap_or(UNCHANGED_SETTING),
            })?;
        }
        if let Some(acc) = change.max_accel_centirad_s2 {
            self.send(&Command::JointConfig {
                motor: change.motor,
                set_zero: false,
                accel_valid: true,
                max_accel_centirad_s2: acc,
                clear_error: false,
            })?;
        }
        let back = self.read_joint_config(timeout)?;
        let Some(got) = back.get(usize::from(change.motor) - 1) else {
            return Err(RobotError::InvalidInput(format!("motor {}", change.motor)));
        };
        let mut wrong = Vec::new();
        if max != UNCHANGED_ANGLE_DDEG && got.max_angle_ddeg != max {
            wrong.push(format!("max angle {} instead of {max} (0.1°)", got.max_angle_ddeg));
        }
        if min != UNCHANGED_ANGLE_DDEG && got.min_angle_ddeg != min {
            wrong.push(format!("min angle {} instead of {min} (0.1°)", got.min_angle_ddeg));
        }
        if let Some(v) = change.max_speed_raw
            && got.max_speed_raw != v
        {
            wrong.push(format!("max speed {} instead of {v}", got.max_speed_raw));
        }
        // 0x47C reports the acceleration raw; its unit is disputed, so only a readable value is required.
        if wrong.is_empty() {
            Ok(back)
        } else {
            Err(RobotError::ConfigMismatch(format!("joint {} reads back {}", change.motor, wrong.join(", "))))
        }
    }

    /// Resets all joint limits, max speeds and accelerations to the firmware defaults (0x477 byte 1 = 2),
    /// then reads them back.
    pub fn reset_joint_limits(&mut self, timeout: Duration) -> Result<[JointConfigReport; DOF]> {
        self.send(&param_command(ParamQuery::None, ParamReset::JointLimitsDefaults))?;
        self.read_joint_config(timeout)
    }

    /// Queries the end-effector max velocity / acceleration (0x477 query 1 → 0x478).
    pub fn read_end_vel_acc(&mut self, timeout: Duration) -> Result<EndVelAcc> {
        let sent = self.now();
        self.send(&param_command(ParamQuery::EndVelAcc, ParamReset::None))?;
        self.wait_for(timeout, "end-effector limits reply (0x478)", |d| {
            d.state().end_vel_acc.is_some_and(|e| e.at >= sent)
        })?;
        self.state().end_vel_acc.map(|e| e.value).ok_or_else(|| RobotError::Timeout("0x478".into()))
    }

    /// Queries the collision-protection levels (0x477 query 2 → 0x47B).
    pub fn read_collision_levels(&mut self, timeout: Duration) -> Result<[u8; DOF]> {
        let sent = self.now();
        self.send(&param_command(ParamQuery::CollisionLevels, ParamReset::None))?;
        self.wait_for(timeout, "collision-level reply (0x47B)", |d| {
            d.state().collision_levels.is_some_and(|e| e.at >= sent)
        })?;
        self.state().collision_levels.map(|e| e.value).ok_or_else(|| RobotError::Timeout("0x47B".into()))
    }

    /// Queries the gripper / teach-pendant parameters (0x477 query 4 → 0x47E).
    pub fn read_gripper_teach_params(&mut self, timeout: Duration) -> Result<GripperTeachParams> {
        let sent = self.now();
        self.send(&param_command(ParamQuery::GripperTeachParams, ParamReset::None))?;
        self.wait_for(timeout, "gripper / teach-pendant reply (0x47E)", |d| {
            d.state().gripper_teach.is_some_and(|e| e.at >= sent)
        })?;
        self.state().gripper_teach.map(|e| e.value).ok_or_else(|| RobotError::Timeout("0x47E".into()))
    }
}

fn param_command(query: ParamQuery, reset: ParamReset) -> Command {
    Command::ParamQueryConfig {
        query,
        reset,
        feedback_48x: PeriodicFeedback48x::Unchanged,
        end_load_valid: false,
        end_load: EndLoad::Unchanged,
    }
}
