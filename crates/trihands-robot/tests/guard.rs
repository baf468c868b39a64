//! Validate before bring-up, disable on failure after it (issue 19): replay files are checked before
//! anything is sent, and every error or panic after enable leaves the simulated arm disabled.

use std::panic::{AssertUnwindSafe, catch_unwind};

use trihands_robot::driver::{EnabledArm, ReplayLimits, load_replay, validate_replay};
use trihands_robot::executor::{ReplayFile, demo_base_from_camera, demo_replay};
use trihands_robot::kinematics::READY;
use trihands_robot::sim::{LockstepArm, SimConfig, SimulatedPiper};
use trihands_robot::{ArmModel, DriverConfig, PiperDriver, RobotError, SimClock, ZeroConvention};

type Driver = PiperDriver<LockstepArm, SimClock>;

fn model() -> ArmModel {
    ArmModel::piper(ZeroConvention::V1_6_3).expect("model")
}

fn driver(expected: ZeroConvention) -> Driver {
    let clock = SimClock::new();
    let bus = LockstepArm::new(SimulatedPiper::new(model(), SimConfig::default()), clock.clone());
    PiperDriver::new(bus, clock, DriverConfig { expected_zero: Some(expected), ..DriverConfig::default() })
}

fn sim_enabled(d: &mut Driver) -> bool {
    d.bus_mut().arm().all_enabled()
}

/// Work after enable that fails half-way: one command, then an injected error.
fn fails_after_enable(arm: &mut EnabledArm<'_, LockstepArm, SimClock>) -> Result<(), RobotError> {
    arm.poll()?;
    let q = arm.state().joints().map(|j| j.value).unwrap_or(READY);
    arm.command_joints(&q, 0.03)?;
    assert!(arm.bus_mut().arm().all_enabled(), "the arm is enabled while the work runs");
    Err(RobotError::Bus("injected failure".into()))
}

fn session(d: &mut Driver) -> Result<(), RobotError> {
    let (mut arm, _) = d.bring_up_guarded()?;
    fails_after_enable(&mut arm)?;
    arm.shutdown()
}

#[test]
fn an_error_after_enable_disables_the_arm() {
    let mut d = driver(ZeroConvention::V1_6_3);
    let err = session(&mut d).expect_err("the injected failure comes back");
    assert!(err.to_string().contains("injected"), "{err}");
    assert!(!sim_enabled(&mut d), "the guard disabled the arm on the error path");
}

#[test]
fn a_panic_after_enable_disables_the_arm() {
    let mut d = driver(ZeroConvention::V1_6_3);
    let r = catch_unwind(AssertUnwindSafe(|| {
        let (mut arm, _) = d.bring_up_guarded().expect("bring-up");
        arm.poll().expect("poll");
        assert!(arm.bus_mut().arm().all_enabled());
        panic!("injected panic after enable");
    }));
    assert!(r.is_err());
    assert!(!sim_enabled(&mut d), "the guard disabled the arm while unwinding");
}

#[test]
fn a_bring_up_that_fails_after_enabling_disables_the_arm() {
    // The sim reports firmware S-V1.6-3; a host expecting the legacy zero refuses it, after enabling.
    let mut d = driver(ZeroConvention::Legacy);
    let err = d.bring_up_guarded().map(|_| ()).expect_err("zero convention mismatch");
    assert!(matches!(err, RobotError::Chain(_)), "{err}");
    assert!(!sim_enabled(&mut d), "the failed bring-up was shut down");
}

#[test]
fn a_clean_shutdown_disables_once() {
    let mut d = driver(ZeroConvention::V1_6_3);
    let (arm, _) = d.bring_up_guarded().expect("bring-up");
    let before = arm.frames_sent();
    arm.shutdown().expect("shutdown");
    assert_eq!(d.frames_sent(), before + 3, "gripper disable, motors disable, standby; the guard sends nothing more");
    assert!(!sim_enabled(&mut d));
}

fn demo() -> ReplayFile {
    demo_replay(&model(), &demo_base_from_camera(), &READY, 1.0, 30.0, 30, 15)
}

#[test]
fn replays_are_validated_before_bring_up() {
    let limits = ReplayLimits::default();
    validate_replay(&demo(), &limits).expect("the demo is valid");
    let mut cases: Vec<(&str, ReplayFile)> = Vec::new();
    for rate in [0.0, -30.0, f64::NAN, f64::INFINITY, 1e-300, 1e9] {
        cases.push(("policy_rate_hz", ReplayFile { policy_rate_hz: rate, ..demo() }));
    }
    let mut r = demo();
    r.chunks[1][3].camera_from_tcp.translation_m[2] = f64::NAN;
    cases.push(("chunk 1, step 3", r));
    let mut r = demo();
    r.chunks[0][0].camera_from_tcp.quat_wxyz = [0.0; 4];
    cases.push(("chunk 0, step 0", r));
    let mut r = demo();
    r.base_from_camera.translation_m[0] = 1e300;
    cases.push(("base_from_camera", r));
    cases.push(("no chunks", ReplayFile { chunks: Vec::new(), ..demo() }));
    let mut r = demo();
    r.chunks[0].clear();
    cases.push(("chunk 0 is empty", r));
    let mut r = demo();
    let step = r.chunks[0][0];
    r.chunks[0] = vec![step; limits.max_steps_per_chunk + 1];
    cases.push(("steps (at most", r));
    for (needle, replay) in cases {
        let err = validate_replay(&replay, &limits).expect_err(needle);
        assert!(matches!(err, RobotError::InvalidInput(_)), "{err}");
        assert!(err.to_string().contains(needle), "{needle}: {err}");
    }
}

#[test]
fn load_replay_names_the_file_and_refuses_huge_files() {
    let dir = tempfile::tempdir().expect("tmp");
    let path = dir.path().join("replay.json");
    ReplayFile { policy_rate_hz: 0.0, ..demo() }.save(&path).expect("save");
    let err = load_replay(&path, &ReplayLimits::default()).expect_err("rate 0");
    assert!(err.to_string().contains("replay.json") && err.to_string().contains("policy_rate_hz 0"), "{err}");
    demo().save(&path).expect("save");
    load_replay(&path, &ReplayLimits::default()).expect("valid");
    let err = load_replay(&path, &ReplayLimits { max_file_bytes: 100, ..ReplayLimits::default() }).expect_err("size");
    assert!(err.to_string().contains("more than the 100 bytes"), "{err}");
}
