//! The driver and the chunk executor end to end on the simulated arm, on simulated time: bring-up, a
//! 10 s replay at 200 Hz, the feedback watchdog, the e-stop, and every safety rejection.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use trihands_geometry::Pose;
use trihands_robot::bus::{CanBus, RecordingBus};
use trihands_robot::clock::Clock;
use trihands_robot::executor::{ActionChunk, ActionStep, demo_base_from_camera, demo_replay};
use trihands_robot::kinematics::READY;
use trihands_robot::sim::{LockstepArm, SimConfig, SimulatedPiper};
use trihands_robot::{
    ArmModel, CanFrame, ChunkExecutor, DriverConfig, EStop, ExecutorConfig, Grasp, PiperDriver, RobotError,
    SafetyEnvelope, SafetyViolation, SimClock, ZeroConvention,
};

type Driver = PiperDriver<RecordingBus<LockstepArm>, SimClock>;

fn model() -> ArmModel {
    ArmModel::piper(ZeroConvention::V1_6_3).expect("model")
}

fn setup(sim: SimConfig) -> (Driver, Arc<Mutex<Vec<CanFrame>>>) {
    let clock = SimClock::new();
    let bus = RecordingBus::new(LockstepArm::new(SimulatedPiper::new(model(), sim), clock.clone()));
    let log = bus.log();
    let cfg = DriverConfig { expected_zero: Some(ZeroConvention::V1_6_3), ..DriverConfig::default() };
    (PiperDriver::new(bus, clock, cfg), log)
}

fn ids(log: &Arc<Mutex<Vec<CanFrame>>>) -> Vec<u16> {
    log.lock().expect("log").iter().map(|f| f.id).collect()
}

fn up() -> (Driver, Arc<Mutex<Vec<CanFrame>>>) {
    let (mut d, log) = setup(SimConfig::default());
    d.bring_up().expect("bring-up");
    (d, log)
}

fn executor() -> ChunkExecutor {
    ChunkExecutor::new(model(), demo_base_from_camera(), ExecutorConfig::default(), SafetyEnvelope::default())
}

#[test]
fn bring_up_follows_the_sdk_sequence() {
    let (mut d, log) = setup(SimConfig::default());
    let report = d.bring_up().expect("bring-up");
    assert_eq!(report.firmware.as_deref(), Some("S-V1.6-3"));
    assert_eq!(report.zero, Some(ZeroConvention::V1_6_3));
    assert!(report.enable_attempts >= 3, "30 ms enable delay at 10 ms retries: {report:?}");
    assert!(report.motor_limits.iter().all(Option::is_some));
    assert!(d.state().all_enabled());
    let sent = ids(&log);
    let mut expected = vec![0x472; 12];
    expected.extend([0x4AF, 0x470]);
    assert_eq!(&sent[..14], expected.as_slice());
    let frames = log.lock().expect("log").clone();
    assert_eq!(frames[0].to_string(), "472#0101000000000000");
    assert_eq!(frames[13].to_string(), "470#FC00000000000000");
    assert_eq!(frames[14].to_string(), "471#0702000000000000");
    let gripper = frames.iter().position(|f| f.id == 0x159).expect("gripper enable");
    assert_eq!(frames[gripper].to_string(), "159#0000000003E80100");
    assert!(frames[14..gripper].iter().all(|f| f.id == 0x471));
    assert_eq!(frames.last().map(ToString::to_string).as_deref(), Some("151#0101640000000000"));
    // Feedback arrived with timestamps on the simulated clock.
    let joints = d.state().joints().expect("joints");
    assert!(joints.at <= d.now() && d.now() - joints.at <= Duration::from_millis(10));
    for (a, b) in joints.value.iter().zip(READY.iter()) {
        assert!((a - b).abs() < 1e-4);
    }
    assert!(d.state().end_pose().is_some());
    assert_eq!(d.state().decode_errors, 0);
    d.shutdown().expect("shutdown");
    d.poll().expect("poll");
    let frames = log.lock().expect("log").clone();
    let tail: Vec<String> = frames[frames.len() - 3..].iter().map(ToString::to_string).collect();
    assert_eq!(tail, ["159#0000000000000000", "471#0701000000000000", "151#0000640000000000"]);
    assert!(!d.bus_mut().inner_mut().arm().all_enabled());
}

#[test]
fn bring_up_refuses_a_firmware_with_the_other_joint_zero() {
    let (mut d, _) = setup(SimConfig { firmware: "S-V1.5-8".into(), ..SimConfig::default() });
    let err = d.bring_up().expect_err("legacy firmware vs V1_6_3 model");
    assert!(matches!(err, RobotError::Chain(ref m) if m.contains("Legacy")), "{err}");
}

#[test]
fn bring_up_times_out_if_the_drivers_never_enable() {
    let (mut d, _) = setup(SimConfig { enable_delay: Duration::from_secs(3600), ..SimConfig::default() });
    assert!(matches!(d.bring_up(), Err(RobotError::Timeout(_))));
}

#[test]
fn ten_second_replay_at_200_hz_on_simulated_time() {
    let (mut d, log) = up();
    let mut exec = executor();
    let replay = demo_replay(&model(), &demo_base_from_camera(), &READY, 10.0, 30.0, 30, 15);
    let chunks = replay.action_chunks().expect("chunks");
    assert_eq!(chunks.len(), 20);
    assert!(chunks.iter().all(|c| c.steps.len() == 30));
    let before = log.lock().expect("log").len();
    let t_sim = d.now();
    let wall = Instant::now();
    for chunk in &chunks {
        let r = exec.execute_chunk(&mut d, chunk).expect("chunk executes");
        assert_eq!(r.cycles, 100);
        assert_eq!(r.hold_cycles, 0);
    }
    let wall = wall.elapsed();
    let sim = d.now() - t_sim;
    let timing = exec.timing();
    eprintln!(
        "10 s replay: {} cycles, {:.3} s simulated in {:.3} s wall, {timing:?}",
        timing.cycles,
        sim.as_secs_f64(),
        wall.as_secs_f64()
    );
    assert_eq!(timing.cycles, 2000);
    assert!((sim.as_secs_f64() - 10.0).abs() < 1e-6, "{sim:?}");
    assert!(timing.max_late_s < 1e-9, "simulated time has no jitter");
    assert!(wall < Duration::from_secs(5), "{wall:?}");
    // 5 frames per cycle: 0x151, 0x155–0x157, 0x159.
    assert_eq!(log.lock().expect("log").len() - before, 2000 * 5);
    // The simulated arm followed: its TCP ends near the last executed waypoint.
    let last = chunks.last().and_then(|c| c.steps.get(14)).expect("step");
    let target = demo_base_from_camera() * last.camera_from_tcp;
    let arm = d.bus_mut().inner_mut().arm().joints();
    let reached = model().base_from_tcp(&arm);
    let err = (reached.translation.vector - target.translation.vector).norm();
    assert!(err < 2e-3, "tracking error {err} m");
    // The grasp toggled: the demo closes from t = 2 s on odd 2-s intervals; at 10 s it is open again.
    assert!(d.last_command().is_some_and(|(_, g)| (g - 0.07).abs() < 1e-12 || g.abs() < 1e-12));
}

#[test]
fn watchdog_holds_then_disables_when_feedback_stops() {
    let (mut d, log) = up();
    let mut exec = executor();
    let replay = demo_replay(&model(), &demo_base_from_camera(), &READY, 2.0, 30.0, 30, 15);
    let chunks = replay.action_chunks().expect("chunks");
    exec.execute_chunk(&mut d, &chunks[0]).expect("first chunk");
    d.bus_mut().inner_mut().arm_mut().set_feedback(false);
    let muted_at = d.now();
    let n_before = log.lock().expect("log").len();
    let err = exec.execute_chunk(&mut d, &chunks[1]).expect_err("watchdog");
    let RobotError::Watchdog { age_s, limit_s } = err else { panic!("{err}") };
    assert!(age_s > limit_s && limit_s == 0.25);
    let fired_after = d.now() - muted_at;
    assert!(fired_after >= Duration::from_millis(250) && fired_after <= Duration::from_millis(270), "{fired_after:?}");
    let frames = log.lock().expect("log").clone();
    assert_eq!(frames.last().map(ToString::to_string).as_deref(), Some("471#0701000000000000"));
    // While holding, the same joint target was re-sent: the last joint frames before the disable are equal.
    let joint12: Vec<_> = frames[n_before..].iter().filter(|f| f.id == 0x155).collect();
    assert!(joint12.len() > 30);
    let tail = &joint12[joint12.len() - 30..];
    assert!(tail.windows(2).all(|w| w[0] == w[1]), "hold re-sends the last target");
    assert!(!d.bus_mut().inner_mut().arm().all_enabled());
}

/// Triggers the e-stop once simulated time passes `at`.
struct TriggerAt {
    inner: RecordingBus<LockstepArm>,
    clock: SimClock,
    at: Duration,
    estop: EStop,
}

impl CanBus for TriggerAt {
    fn send(&mut self, frame: &CanFrame) -> trihands_robot::Result<()> {
        self.inner.send(frame)
    }
    fn try_recv(&mut self) -> trihands_robot::Result<Option<CanFrame>> {
        if self.clock.now() >= self.at {
            self.estop.trigger();
        }
        self.inner.try_recv()
    }
}

#[test]
fn emergency_stop_sends_the_stop_frame_and_halts() {
    let clock = SimClock::new();
    let inner = RecordingBus::new(LockstepArm::new(SimulatedPiper::new(model(), SimConfig::default()), clock.clone()));
    let log = inner.log();
    let mut exec = executor();
    let bus = TriggerAt { inner, clock: clock.clone(), at: Duration::from_secs(3600), estop: exec.estop() };
    let cfg = DriverConfig { expected_zero: Some(ZeroConvention::V1_6_3), ..DriverConfig::default() };
    let mut d = PiperDriver::new(bus, clock, cfg);
    d.bring_up().expect("bring-up");
    d.bus_mut().at = d.now() + Duration::from_millis(200);
    let replay = demo_replay(&model(), &demo_base_from_camera(), &READY, 1.0, 30.0, 30, 15);
    let chunks = replay.action_chunks().expect("chunks");
    let err = exec.execute_chunk(&mut d, &chunks[0]).expect_err("e-stop");
    assert!(matches!(err, RobotError::EmergencyStop), "{err}");
    let frames = log.lock().expect("log").clone();
    assert_eq!(frames.last().map(ToString::to_string).as_deref(), Some("150#0100000000000000"));
    assert!(d.bus_mut().inner.inner_mut().arm().estopped());
    // Latched: the next chunk stops at once, before any joint command.
    let n = frames.len();
    assert!(matches!(exec.execute_chunk(&mut d, &chunks[1]), Err(RobotError::EmergencyStop)));
    let frames = log.lock().expect("log").clone();
    assert_eq!(frames[n..].iter().map(|f| f.id).collect::<Vec<_>>(), vec![0x150]);
}

fn chunk_of(poses: &[Pose]) -> ActionChunk {
    let cam_from_base = demo_base_from_camera().inverse();
    ActionChunk {
        steps: poses.iter().map(|p| ActionStep { camera_from_tcp: cam_from_base * p, grasp: Grasp::NoOp }).collect(),
    }
}

fn home_tcp() -> Pose {
    model().base_from_tcp(&READY)
}

#[test]
fn each_safety_rejection_is_reported_and_nothing_is_sent() {
    let (mut d, log) = up();
    let mut exec = executor();
    let n = log.lock().expect("log").len();
    let mut expect_refusal =
        |chunk: ActionChunk, check: &dyn Fn(&SafetyViolation) -> bool| match exec.execute_chunk(&mut d, &chunk) {
            Err(RobotError::Safety(v)) => assert!(check(&v), "unexpected reason {v}"),
            other => panic!("expected a safety refusal, got {other:?}"),
        };
    // Outside the workspace box.
    let mut below = home_tcp();
    below.translation.vector.z = -0.05;
    expect_refusal(chunk_of(&[below]), &|v| matches!(v, SafetyViolation::Workspace { step: 0, .. }));
    // Too large a TCP jump (5 cm in one 30 Hz step), at step 1.
    let mut a = home_tcp();
    a.translation.vector.y += 0.003;
    let mut b = a;
    b.translation.vector.y += 0.05;
    expect_refusal(chunk_of(&[a, b]), &|v| matches!(v, SafetyViolation::TcpJump { step: 1, .. }));
    // Non-finite pose and empty chunk.
    let mut nan = home_tcp();
    nan.translation.vector.x = f64::NAN;
    expect_refusal(chunk_of(&[nan]), &|v| matches!(v, SafetyViolation::NotFinite { step: 0 }));
    expect_refusal(ActionChunk::default(), &|v| matches!(v, SafetyViolation::EmptyChunk));
    // Joint speed: a 0.2 rad turn of J6 in one step (6 rad/s > 1.5 rad/s).
    let mut q = READY;
    q[5] += 0.2;
    expect_refusal(chunk_of(&[model().base_from_tcp(&q)]), &|v| {
        matches!(v, SafetyViolation::JointVelocity { joint: 6, .. })
    });
    assert_eq!(log.lock().expect("log").len(), n, "nothing of a refused chunk reached the bus");

    // Limits that need a different envelope: an unreachable pose (jump limit lifted) and tighter joint limits.
    let mut wide = SafetyEnvelope { max_tcp_step_m: 10.0, max_tcp_step_rad: 10.0, ..SafetyEnvelope::default() };
    let cfg = ExecutorConfig::default();
    let far = Pose::translation(0.64, 0.45, 0.69) * home_tcp().rotation;
    let plan =
        ChunkExecutor::new(model(), demo_base_from_camera(), cfg.clone(), wide.clone()).plan(&chunk_of(&[far]), &READY);
    assert!(matches!(plan, Err(SafetyViolation::Unreachable { step: 0, .. })), "{plan:?}");
    wide.joint_limits[0].lower = -0.05;
    wide.joint_limits[0].upper = 0.05;
    let mut q = READY;
    q[0] = 0.08;
    let plan = ChunkExecutor::new(model(), demo_base_from_camera(), cfg, wide)
        .plan(&chunk_of(&[model().base_from_tcp(&q)]), &READY);
    assert!(matches!(plan, Err(SafetyViolation::JointLimit { joint: 1, .. })), "{plan:?}");
}

#[test]
fn no_fresh_feedback_means_no_plan() {
    let (mut d, log) = setup(SimConfig::default());
    d.bus_mut().inner_mut().arm_mut().set_feedback(false);
    let mut exec = executor();
    let err = exec.execute_chunk(&mut d, &chunk_of(&[home_tcp()])).expect_err("no feedback yet");
    assert!(matches!(err, RobotError::Safety(SafetyViolation::NoFeedback)), "{err}");
    assert!(log.lock().expect("log").is_empty());
}
