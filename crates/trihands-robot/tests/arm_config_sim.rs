//! Reading and writing the arm's joint limits, speeds and parameters on the simulated arm (simulated
//! time): the read-back after a write, validation before anything is sent, and a write the arm ignores.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use trihands_robot::arm_config::JointLimitChange;
use trihands_robot::bus::{CanBus, RecordingBus};
use trihands_robot::sim::{LockstepArm, SimConfig, SimulatedPiper};
use trihands_robot::{ArmModel, CanFrame, DriverConfig, PiperDriver, RobotError, SimClock, ZeroConvention};

const TIMEOUT: Duration = Duration::from_millis(200);

fn model() -> ArmModel {
    ArmModel::piper(ZeroConvention::V1_6_3).expect("model")
}

type Driver = PiperDriver<RecordingBus<LockstepArm>, SimClock>;
type Log = Arc<Mutex<Vec<CanFrame>>>;

fn driver() -> (Driver, Log) {
    let clock = SimClock::new();
    let bus = RecordingBus::new(LockstepArm::new(SimulatedPiper::new(model(), SimConfig::default()), clock.clone()));
    let log = bus.log();
    (PiperDriver::new(bus, clock, DriverConfig::default()), log)
}

#[test]
fn joint_limits_are_read_written_and_read_back() {
    let (mut d, log) = driver();
    let before = d.read_joint_config(TIMEOUT).expect("read");
    // The simulated arm starts from the model's (SDK) limits: J2 0…180°, J6 max speed 3 rad/s = 300.
    assert_eq!((before[1].min_angle_ddeg, before[1].max_angle_ddeg), (0, 1799));
    assert_eq!(before[5].max_speed_raw, 300);
    let change = JointLimitChange {
        motor: 2,
        min_deg: Some(10.0),
        max_deg: Some(120.5),
        max_speed_raw: Some(150),
        max_accel_centirad_s2: Some(200),
    };
    let after = d.write_joint_limits(&change, TIMEOUT).expect("write");
    assert_eq!((after[1].min_angle_ddeg, after[1].max_angle_ddeg, after[1].max_speed_raw), (100, 1205, 150));
    assert_eq!(after[1].max_accel_raw, 200);
    assert_eq!(after[0], before[0], "other joints are untouched");
    let frames = log.lock().expect("log").clone();
    let set: Vec<String> = frames.iter().filter(|f| f.id == 0x474 || f.id == 0x475).map(|f| f.to_string()).collect();
    assert_eq!(set, ["474#0204B50064009600", "475#0200AE00C8000000"]);
    assert_eq!(d.state().last_ack.map(|a| a.value.0), Some(0x75));
    let reset = d.reset_joint_limits(TIMEOUT).expect("reset");
    assert_eq!(reset[1].max_angle_ddeg, 1799);
}

#[test]
fn invalid_changes_are_refused_before_sending() {
    let (mut d, log) = driver();
    let bad = [
        JointLimitChange { motor: 7, max_speed_raw: Some(100), ..Default::default() },
        JointLimitChange { motor: 1, ..Default::default() },
        JointLimitChange { motor: 1, max_deg: Some(200.0), ..Default::default() },
        JointLimitChange { motor: 3, min_deg: Some(-20.0), max_deg: Some(-30.0), ..Default::default() },
        JointLimitChange { motor: 1, min_deg: Some(f64::NAN), ..Default::default() },
        JointLimitChange { motor: 1, max_speed_raw: Some(3001), ..Default::default() },
        JointLimitChange { motor: 1, max_accel_centirad_s2: Some(501), ..Default::default() },
    ];
    for change in bad {
        assert!(matches!(d.write_joint_limits(&change, TIMEOUT), Err(RobotError::InvalidInput(_))), "{change:?}");
    }
    assert!(log.lock().expect("log").is_empty(), "nothing may be sent for a refused change");
}

/// Drops every 0x474 frame: the arm never sees the limit change.
struct Deaf<B>(B);

impl<B: CanBus> CanBus for Deaf<B> {
    fn send(&mut self, frame: &CanFrame) -> trihands_robot::Result<()> {
        if frame.id == 0x474 { Ok(()) } else { self.0.send(frame) }
    }

    fn try_recv(&mut self) -> trihands_robot::Result<Option<CanFrame>> {
        self.0.try_recv()
    }
}

#[test]
fn a_change_the_arm_does_not_report_back_is_an_error() {
    let clock = SimClock::new();
    let bus = Deaf(LockstepArm::new(SimulatedPiper::new(model(), SimConfig::default()), clock.clone()));
    let mut d = PiperDriver::new(bus, clock, DriverConfig::default());
    let change = JointLimitChange { motor: 4, max_deg: Some(90.0), ..Default::default() };
    let err = d.write_joint_limits(&change, TIMEOUT).unwrap_err();
    assert!(matches!(err, RobotError::ConfigMismatch(ref m) if m.contains("joint 4")), "{err}");
}

#[test]
fn parameters_are_queried() {
    let (mut d, _) = driver();
    let levels = d.read_collision_levels(TIMEOUT).expect("levels");
    assert!(levels.iter().all(|l| *l <= 8));
    let e = d.read_end_vel_acc(TIMEOUT).expect("end limits");
    assert!(e.max_linear_vel_mm_s > 0);
    let g = d.read_gripper_teach_params(TIMEOUT).expect("gripper");
    assert_eq!(g.max_stroke_mm, 70);
}

#[test]
fn a_silent_arm_times_out() {
    let clock = SimClock::new();
    // A bus whose far end never answers.
    let (host, _arm_end) = trihands_robot::InMemoryBus::pair();
    let mut d = PiperDriver::new(host, clock, DriverConfig::default());
    assert!(matches!(d.read_joint_config(TIMEOUT), Err(RobotError::Timeout(_))));
}
