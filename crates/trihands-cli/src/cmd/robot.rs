//! `trihands robot`: Piper kinematics (fk, ik), replaying recorded action chunks on the simulated arm or
//! a real bus, and monitoring the arm's feedback.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use indicatif::{ProgressBar, ProgressStyle};
use nalgebra::{Translation3, UnitQuaternion};
use trihands_geometry::Pose;
use trihands_geometry::rotation::{piper_euler_from_rotation, rotation_from_piper_euler};
use trihands_robot::bus::{CanBus, open_socketcan};
use trihands_robot::clock::{Clock, SimClock, SystemClock};
use trihands_robot::driver::{DriverConfig, PiperDriver, ReplayLimits, load_replay, validate_replay};
use trihands_robot::executor::{ChunkExecutor, ExecutorConfig, ReplayFile, demo_base_from_camera, demo_replay};
use trihands_robot::kinematics::{HOME, READY};
use trihands_robot::sim::{LockstepArm, SimConfig, SimulatedPiper, spawn_realtime};
use trihands_robot::{ArmModel, IkConfig, Joints, SafetyEnvelope, ZeroConvention, solve_tcp};

use super::limits::{f64_in, finite};

/// Arguments of `trihands robot`.
#[derive(clap::Args, Debug)]
pub struct RobotArgs {
    #[command(subcommand)]
    command: RobotCommand,
}

/// Firmware joint-zero convention (must match the arm: `legacy` before S-V1.6-3, `v1-6-3` from it on).
#[derive(clap::ValueEnum, Clone, Copy, Debug)]
pub(crate) enum Zero {
    /// Firmware older than S-V1.6-3 (URDF B).
    Legacy,
    /// Firmware S-V1.6-3 and later (URDF C).
    #[value(name = "v1-6-3")]
    V163,
}

impl From<Zero> for ZeroConvention {
    fn from(z: Zero) -> Self {
        match z {
            Zero::Legacy => ZeroConvention::Legacy,
            Zero::V163 => ZeroConvention::V1_6_3,
        }
    }
}

#[derive(clap::Args, Debug)]
struct ModelArgs {
    /// Firmware joint-zero convention of the arm (no default on purpose).
    #[arg(long, value_enum)]
    zero: Zero,
    /// TCP offset along the flange z axis (m, −1 to 1).
    #[arg(long, default_value_t = trihands_robot::kinematics::DEFAULT_TCP_OFFSET_M, allow_hyphen_values = true,
          value_parser = f64_in(-1.0, false, 1.0))]
    tcp_offset: f64,
}

impl ModelArgs {
    fn model(&self) -> anyhow::Result<ArmModel> {
        Ok(ArmModel::piper(self.zero.into())?.with_flange_from_tcp(Pose::translation(0.0, 0.0, self.tcp_offset)))
    }
}

#[derive(clap::Subcommand, Debug)]
enum RobotCommand {
    /// Forward kinematics: flange and TCP pose for joint values (rad).
    Fk {
        #[command(flatten)]
        model: ModelArgs,
        /// Six joint values in rad, comma separated.
        #[arg(long, value_delimiter = ',', allow_hyphen_values = true, value_parser = finite)]
        joints: Vec<f64>,
    },
    /// Inverse kinematics for a TCP pose in the base frame.
    Ik {
        #[command(flatten)]
        model: ModelArgs,
        /// TCP position x,y,z (m).
        #[arg(long, value_delimiter = ',', allow_hyphen_values = true, value_parser = finite)]
        xyz: Vec<f64>,
        /// TCP orientation rx,ry,rz (deg, Piper convention R = Rz·Ry·Rx).
        #[arg(long, value_delimiter = ',', allow_hyphen_values = true, value_parser = finite)]
        rpy_deg: Vec<f64>,
        /// Warm start (rad, comma separated); default: the home pose.
        #[arg(long, value_delimiter = ',', allow_hyphen_values = true, value_parser = finite)]
        seed: Option<Vec<f64>>,
    },
    /// Replay a recorded chunk file on the simulated arm, or on a real bus with --can.
    ///
    /// The file is checked before the arm is brought up (size, policy_rate_hz 1–200 Hz, finite poses, no
    /// empty chunks). Once the arm is enabled, any error or panic sends the shutdown frames (gripper and
    /// motors disabled).
    Replay {
        #[command(flatten)]
        model: ModelArgs,
        /// Replay file (JSON, see trihands_robot::executor::ReplayFile); default: a built-in demo.
        #[arg(long)]
        file: Option<PathBuf>,
        /// Length of the built-in demo (s, up to 3600).
        #[arg(long, default_value_t = 10.0, value_parser = f64_in(0.0, true, 3600.0))]
        demo_seconds: f64,
        /// Write the built-in demo to this file and exit.
        #[arg(long)]
        write_demo: Option<PathBuf>,
        /// SocketCAN interface of a real arm (e.g. can0).
        #[arg(long)]
        can: Option<String>,
        /// Run the simulated arm on wall time (reports real loop jitter) instead of simulated time.
        #[arg(long)]
        realtime: bool,
    },
    /// Print the arm's feedback at 10 Hz.
    Monitor {
        #[command(flatten)]
        model: ModelArgs,
        /// SocketCAN interface (default: the simulated arm).
        #[arg(long)]
        can: Option<String>,
        /// How long to monitor (s, up to 86400).
        #[arg(long, default_value_t = 2.0, value_parser = f64_in(0.0, true, 86_400.0))]
        seconds: f64,
    },
}

fn joints(v: &[f64]) -> anyhow::Result<Joints> {
    v.try_into().map_err(|_| anyhow::anyhow!("expected 6 joint values, got {}", v.len()))
}

fn describe(name: &str, p: &Pose) {
    let t = p.translation.vector;
    let (rx, ry, rz) = piper_euler_from_rotation(&p.rotation.to_rotation_matrix());
    println!(
        "{name}: xyz = ({:.6}, {:.6}, {:.6}) m, rx/ry/rz = ({:.4}, {:.4}, {:.4}) deg",
        t.x,
        t.y,
        t.z,
        rx.to_degrees(),
        ry.to_degrees(),
        rz.to_degrees()
    );
}

/// Runs `trihands robot`.
pub fn run(args: &RobotArgs) -> anyhow::Result<()> {
    match &args.command {
        RobotCommand::Fk { model, joints: q } => {
            let arm = model.model()?;
            let q = joints(q)?;
            if !arm.within_limits(&q) {
                eprintln!("warning: {q:?} is outside the joint limits");
            }
            describe("flange (link6)", &arm.base_from_flange(&q));
            describe("tcp", &arm.base_from_tcp(&q));
            Ok(())
        }
        RobotCommand::Ik { model, xyz, rpy_deg, seed } => {
            let arm = model.model()?;
            let [x, y, z]: [f64; 3] = xyz.as_slice().try_into().context("--xyz needs 3 values")?;
            let [rx, ry, rz]: [f64; 3] = rpy_deg.as_slice().try_into().context("--rpy-deg needs 3 values")?;
            let rot = rotation_from_piper_euler(rx.to_radians(), ry.to_radians(), rz.to_radians());
            let target = Pose::from_parts(Translation3::new(x, y, z), UnitQuaternion::from_rotation_matrix(&rot));
            let seed = seed.as_deref().map(joints).transpose()?.unwrap_or(HOME);
            let t0 = Instant::now();
            let sol = solve_tcp(&arm, &target, &seed, &IkConfig::default());
            let dt = t0.elapsed();
            println!("q (rad) = {:?}", sol.q.map(|v| (v * 1e6).round() / 1e6));
            println!(
                "reachable = {}, residual = {:.3e} m / {:.3e} rad, {} iterations, best attempt {} (0 = warm start), {:.1} us",
                sol.reachable,
                sol.position_error_m,
                sol.orientation_error_rad,
                sol.iterations,
                sol.restarts_used,
                dt.as_secs_f64() * 1e6
            );
            if !sol.reachable {
                bail!("pose not reachable within tolerance");
            }
            Ok(())
        }
        RobotCommand::Replay { model, file, demo_seconds, write_demo, can, realtime } => {
            let arm = model.model()?;
            let limits = ReplayLimits::default();
            let replay = match file {
                Some(path) => load_replay(path, &limits)?,
                None => {
                    let r = demo_replay(&arm, &demo_base_from_camera(), &READY, *demo_seconds, 30.0, 30, 15);
                    validate_replay(&r, &limits)?;
                    r
                }
            };
            if let Some(path) = write_demo {
                super::write_atomic(path, serde_json::to_string_pretty(&replay)?.as_bytes())?;
                println!("wrote {}", path.display());
                return Ok(());
            }
            let config = DriverConfig { expected_zero: Some(model.zero.into()), ..DriverConfig::default() };
            let exec_cfg = ExecutorConfig { policy_rate_hz: replay.policy_rate_hz, ..ExecutorConfig::default() };
            let executor =
                ChunkExecutor::new(arm.clone(), replay.base_from_camera()?, exec_cfg, SafetyEnvelope::default());
            let sim_cfg = SimConfig {
                firmware: match model.zero {
                    Zero::Legacy => "S-V1.5-8".into(),
                    Zero::V163 => "S-V1.6-3".into(),
                },
                ..SimConfig::default()
            };
            if let Some(name) = can {
                let bus = open_socketcan(name)?;
                replay_on(PiperDriver::new(bus, SystemClock::new(), config), executor, &replay)
            } else if *realtime {
                let (handle, host) = spawn_realtime(SimulatedPiper::new(arm, sim_cfg));
                let res = replay_on(PiperDriver::new(host, SystemClock::new(), config), executor, &replay);
                drop(handle);
                res
            } else {
                let clock = SimClock::new();
                let bus = LockstepArm::new(SimulatedPiper::new(arm, sim_cfg), clock.clone());
                replay_on(PiperDriver::new(bus, clock, config), executor, &replay)
            }
        }
        RobotCommand::Monitor { model, can, seconds } => {
            let arm = model.model()?;
            let config = DriverConfig { expected_zero: Some(model.zero.into()), ..DriverConfig::default() };
            match can {
                Some(name) => monitor(PiperDriver::new(open_socketcan(name)?, SystemClock::new(), config), *seconds),
                None => {
                    let (handle, host) = spawn_realtime(SimulatedPiper::new(arm, SimConfig::default()));
                    let res = monitor(PiperDriver::new(host, SystemClock::new(), config), *seconds);
                    drop(handle);
                    res
                }
            }
        }
    }
}

/// Brings the arm up and replays `replay`. Everything that can be checked is checked before bring-up; after
/// it, the `EnabledArm` guard sends the shutdown frames on every error and on a panic.
fn replay_on<B: CanBus, C: Clock>(
    mut driver: PiperDriver<B, C>,
    mut executor: ChunkExecutor,
    replay: &ReplayFile,
) -> anyhow::Result<()> {
    let chunks = replay.action_chunks()?;
    let (mut arm, report) = driver.bring_up_guarded()?;
    println!(
        "bring-up: firmware {:?}, zero {:?}, enabled after {:.3} s ({} enable commands)",
        report.firmware,
        report.zero,
        report.enable_time.as_secs_f64(),
        report.enable_attempts
    );
    let bar = ProgressBar::new(chunks.len() as u64);
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} chunks {elapsed}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let wall = Instant::now();
    let sim_start = arm.now();
    let mut result = Ok(());
    for chunk in &chunks {
        if let Err(e) = executor.execute_chunk(&mut *arm, chunk) {
            result = Err(e);
            break;
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    let timing = executor.timing();
    println!(
        "{} cycles of {:.1} ms in {:.2} s loop time ({:.2} s wall): lateness mean {:.1} us, p99 {:.1} us, max {:.1} us, {} overruns",
        timing.cycles,
        timing.period_s * 1e3,
        (arm.now() - sim_start).as_secs_f64(),
        wall.elapsed().as_secs_f64(),
        timing.mean_late_s * 1e6,
        timing.p99_late_s * 1e6,
        timing.max_late_s * 1e6,
        timing.overruns
    );
    let shutdown = arm.shutdown();
    result?;
    shutdown?;
    Ok(())
}

fn monitor<B: CanBus, C: Clock>(mut driver: PiperDriver<B, C>, seconds: f64) -> anyhow::Result<()> {
    let start = driver.now();
    let mut next = start;
    while (driver.now() - start).as_secs_f64() < seconds {
        next += Duration::from_millis(100);
        driver.clock_mut().sleep_until(next);
        driver.poll()?;
        let s = driver.state();
        let q = s.joints().map(|j| j.value.map(|v| (v.to_degrees() * 100.0).round() / 100.0));
        println!(
            "t={:.1}s joints(deg)={:?} status={:?} enabled={} gripper={:?} decode_errors={}",
            (driver.now() - start).as_secs_f64(),
            q,
            s.status.map(|x| x.value.status),
            s.all_enabled(),
            s.gripper.map(|g| g.value.0),
            s.decode_errors
        );
    }
    Ok(())
}
