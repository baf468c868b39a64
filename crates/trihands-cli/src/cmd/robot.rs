//! `trihands robot`: Piper kinematics (fk, ik), replaying recorded action chunks on the simulated arm or
//! a real bus, monitoring the arm's feedback, reading and setting its joint limits and speeds (with
//! confirmation), and hand-eye calibration from a pairs file.
//!
//! # Pairs file of `calibrate-hand-eye`
//! JSON written by any board detector, lengths in metres, angles in radians:
//! ```json
//! {"pairs": [
//!   {"joints_rad": [0.1, 1.2, -1.0, 0.2, 0.5, 0.0],
//!    "camera_from_target": {"translation": [0.02, -0.01, 0.45], "rotation_xyzw": [1.0, 0.0, 0.0, 0.0]}},
//!   {"base_from_gripper": {"translation": [0.3, 0.0, 0.3], "rotation_xyzw": [0.0, 1.0, 0.0, 0.0]},
//!    "camera_from_target": {"matrix": [[1, 0, 0, 0.02], [0, -1, 0, -0.01], [0, 0, -1, 0.45], [0, 0, 0, 1]]}}
//! ]}
//! ```
//! Each pair gives either the six joint angles (the gripper pose is then the flange, `link6`, by
//! trihands' Piper model with `--zero`) or the gripper pose itself, and the target's pose in the camera;
//! poses are in the pose-file format of `trihands_pipeline::pose_file` (`translation` + `rotation_xyzw`, or
//! `matrix`). The output (`--out`) is a pose file: `base_from_camera` for `--mode eye-to-hand` (what
//! `dataset import-robot --base-from-camera` reads), `gripper_from_camera` (flange frame) for `eye-in-hand`.

use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use indicatif::{ProgressBar, ProgressStyle};
use nalgebra::{Translation3, UnitQuaternion};
use trihands_geometry::Pose;
use trihands_geometry::rotation::{piper_euler_from_rotation, rotation_from_piper_euler};
use trihands_pipeline::pose_file::PoseFile;
use trihands_robot::arm_config::{JointConfigReport, JointLimitChange};
use trihands_robot::bus::{CanBus, open_socketcan};
use trihands_robot::clock::{Clock, SimClock, SystemClock};
use trihands_robot::driver::{DriverConfig, PiperDriver, ReplayLimits, load_replay, validate_replay};
use trihands_robot::executor::{ChunkExecutor, ExecutorConfig, ReplayFile, demo_base_from_camera, demo_replay};
use trihands_robot::hand_eye::{HandEyeCalibration, HandEyeMethod, HandEyeMode, HandEyePair, calibrate_hand_eye};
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
    /// Run a checkpoint closed loop on the arm (`--can sim`: the simulated arm and cameras): inference on its
    /// own thread, chunks through IK and the safety envelope at 200 Hz, episodes logged and recorded.
    Run(super::robot_run::RunArgs),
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
    /// Read or set the arm's stored joint limits, max joint speeds and accelerations (the motors stay
    /// disabled). Changes are shown and need --yes or a typed "yes"; every change is read back.
    Limits {
        #[command(subcommand)]
        action: LimitsAction,
    },
    /// Hand-eye calibration (AX = XB) from a pairs file; prints per-pair and RMS residuals and writes the
    /// camera pose.
    ///
    /// Pairs file: {"pairs": [{"joints_rad": [6 values] | "base_from_gripper": POSE, "camera_from_target":
    /// POSE}, ...]} with POSE = {"translation": [x, y, z], "rotation_xyzw": [x, y, z, w]} (m) or {"matrix":
    /// 4×4 rows}. Joint angles go through trihands' Piper model (--zero) to the flange (link6) pose.
    CalibrateHandEye {
        /// The pairs file (JSON).
        #[arg(long)]
        pairs: PathBuf,
        /// eye-to-hand: static camera, target on the gripper, X = base_from_camera; eye-in-hand: camera on
        /// the gripper, target fixed, X = gripper_from_camera (flange frame).
        #[arg(long, value_enum)]
        mode: CliHandEyeMode,
        /// AX = XB solver (both as OpenCV's calibrateHandEye).
        #[arg(long, value_enum)]
        method: CliHandEyeMethod,
        /// Firmware joint-zero convention, needed when pairs give joint angles.
        #[arg(long, value_enum)]
        zero: Option<Zero>,
        /// Write X as a pose file here (an existing file is replaced only with --force and only if it is a
        /// pose file).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Replace an existing pose file at --out.
        #[arg(long)]
        force: bool,
    },
}

#[derive(clap::ValueEnum, Clone, Copy, Debug)]
enum CliHandEyeMode {
    /// Static camera (e.g. ego), target on the gripper.
    EyeToHand,
    /// Camera on the gripper (wrist), target fixed.
    EyeInHand,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug)]
enum CliHandEyeMethod {
    /// Tsai–Lenz.
    Tsai,
    /// Park–Martin.
    Park,
}

#[derive(clap::Args, Debug)]
struct ArmLink {
    /// SocketCAN interface of a real arm (e.g. can0); default: the simulated arm (its changes do not persist).
    #[arg(long)]
    can: Option<String>,
    /// How long to wait for the arm's replies (s).
    #[arg(long, default_value_t = 0.5, value_parser = f64_in(0.0, true, 10.0))]
    timeout: f64,
}

#[derive(clap::Subcommand, Debug)]
enum LimitsAction {
    /// Print every joint's stored limits, max speed and max acceleration, and the arm's end-effector
    /// limits, collision levels and gripper parameters.
    Show {
        #[command(flatten)]
        link: ArmLink,
    },
    /// Change one joint's limits / max speed / max acceleration (only the values given).
    Set {
        #[command(flatten)]
        link: ArmLink,
        /// Joint 1–6.
        #[arg(long, value_parser = clap::value_parser!(u8).range(1..=6))]
        joint: u8,
        /// New lower angle limit (degrees, inside the SDK joint range).
        #[arg(long, allow_hyphen_values = true, value_parser = finite)]
        min_deg: Option<f64>,
        /// New upper angle limit (degrees, inside the SDK joint range).
        #[arg(long, allow_hyphen_values = true, value_parser = finite)]
        max_deg: Option<f64>,
        /// New max joint speed, raw 0–3000 (0.01 rad/s per AgileX support, 0.001 rad/s per the SDK text).
        #[arg(long, value_parser = clap::value_parser!(u16).range(0..=3000))]
        max_speed_raw: Option<u16>,
        /// New max joint acceleration (0.01 rad/s², 0–500).
        #[arg(long, value_parser = clap::value_parser!(u16).range(0..=500))]
        max_accel: Option<u16>,
        /// Write without asking.
        #[arg(long)]
        yes: bool,
    },
    /// Reset all joints' limits, speeds and accelerations to the firmware defaults.
    Reset {
        #[command(flatten)]
        link: ArmLink,
        /// Reset without asking.
        #[arg(long)]
        yes: bool,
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
        RobotCommand::Run(run) => super::robot_run::run(run),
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
        RobotCommand::Limits { action } => {
            let (LimitsAction::Show { link } | LimitsAction::Set { link, .. } | LimitsAction::Reset { link, .. }) =
                action;
            let timeout = Duration::from_secs_f64(link.timeout);
            match &link.can {
                Some(name) => limits_on(
                    PiperDriver::new(open_socketcan(name)?, SystemClock::new(), DriverConfig::default()),
                    action,
                    timeout,
                ),
                None => {
                    println!("simulated arm (changes last only for this command)");
                    let clock = SimClock::new();
                    let arm = SimulatedPiper::new(ArmModel::piper(ZeroConvention::V1_6_3)?, SimConfig::default());
                    let bus = LockstepArm::new(arm, clock.clone());
                    limits_on(PiperDriver::new(bus, clock, DriverConfig::default()), action, timeout)
                }
            }
        }
        RobotCommand::CalibrateHandEye { pairs, mode, method, zero, out, force } => {
            let pairs = read_pairs(pairs, *zero)?;
            let mode = match mode {
                CliHandEyeMode::EyeToHand => HandEyeMode::EyeToHand,
                CliHandEyeMode::EyeInHand => HandEyeMode::EyeInHand,
            };
            let method = match method {
                CliHandEyeMethod::Tsai => HandEyeMethod::Tsai,
                CliHandEyeMethod::Park => HandEyeMethod::Park,
            };
            let cal = calibrate_hand_eye(&pairs, mode, method)?;
            print_calibration(&cal);
            if let Some(path) = out {
                if path.exists() {
                    let is_pose = std::fs::read_to_string(path)
                        .ok()
                        .and_then(|t| serde_json::from_str::<PoseFile>(&t).ok())
                        .is_some_and(|p| p.pose().is_ok());
                    if !(*force && is_pose) {
                        bail!(
                            "refusing to replace {}: {}",
                            path.display(),
                            if is_pose {
                                "it exists (pass --force to replace this pose file)"
                            } else {
                                "it is not a pose file"
                            }
                        );
                    }
                }
                let json = serde_json::to_string_pretty(&PoseFile::from_pose(&cal.x))?;
                super::write_atomic(path, format!("{json}\n").as_bytes())?;
                println!("wrote {}", path.display());
            }
            Ok(())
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

/// A limits command on a driver; generic over the bus so the real and the simulated arm share it.
fn limits_on<B: CanBus, C: Clock>(
    mut driver: PiperDriver<B, C>,
    action: &LimitsAction,
    timeout: Duration,
) -> anyhow::Result<()> {
    match action {
        LimitsAction::Show { .. } => {
            print_joint_config(&driver.read_joint_config(timeout)?);
            // Older firmware may not answer these queries: report it instead of failing.
            match driver.read_end_vel_acc(timeout) {
                Ok(e) => println!(
                    "end effector: max linear vel {} mm/s, max angular vel {} mrad/s, max linear acc {} mm/s², max angular acc {} mrad/s²",
                    e.max_linear_vel_mm_s, e.max_angular_vel_mrad_s, e.max_linear_acc_mm_s2, e.max_angular_acc_mrad_s2
                ),
                Err(e) => println!("end effector limits: {e}"),
            }
            match driver.read_collision_levels(timeout) {
                Ok(l) => println!("collision levels (0 off … 8): {l:?}"),
                Err(e) => println!("collision levels: {e}"),
            }
            match driver.read_gripper_teach_params(timeout) {
                Ok(g) => println!(
                    "gripper / teach pendant: stroke factor {} %, max stroke {} mm, friction {}",
                    g.teach_stroke_percent, g.max_stroke_mm, g.teach_friction
                ),
                Err(e) => println!("gripper / teach pendant: {e}"),
            }
            Ok(())
        }
        LimitsAction::Set { joint, min_deg, max_deg, max_speed_raw, max_accel, yes, .. } => {
            let change = JointLimitChange {
                motor: *joint,
                min_deg: *min_deg,
                max_deg: *max_deg,
                max_speed_raw: *max_speed_raw,
                max_accel_centirad_s2: *max_accel,
            };
            change.validate()?;
            let now = driver.read_joint_config(timeout)?;
            let Some(cur) = now.get(usize::from(*joint) - 1) else { bail!("joint {joint}") };
            println!("joint {joint} now:");
            print_joint_config(std::slice::from_ref(cur));
            let show = |v: Option<String>| v.unwrap_or_else(|| "unchanged".into());
            println!(
                "change: min {} deg, max {} deg, max speed raw {}, max accel {} (0.01 rad/s²)",
                show(min_deg.map(|v| format!("{v:.1}"))),
                show(max_deg.map(|v| format!("{v:.1}"))),
                show(max_speed_raw.map(|v| v.to_string())),
                show(max_accel.map(|v| v.to_string()))
            );
            confirm(*yes, &format!("write these limits to joint {joint}"))?;
            let back = driver.write_joint_limits(&change, timeout)?;
            println!("written; the arm now reports:");
            print_joint_config(&back);
            Ok(())
        }
        LimitsAction::Reset { yes, .. } => {
            print_joint_config(&driver.read_joint_config(timeout)?);
            confirm(*yes, "reset ALL joint limits, max speeds and accelerations to the firmware defaults")?;
            let back = driver.reset_joint_limits(timeout)?;
            println!("reset; the arm now reports:");
            print_joint_config(&back);
            Ok(())
        }
    }
}

/// Never silent: `--yes`, or a line "yes" on stdin after the prompt (a terminal or a pipe).
fn confirm(yes: bool, what: &str) -> anyhow::Result<()> {
    if yes {
        return Ok(());
    }
    eprint!("{what}? Type 'yes' to confirm: ");
    std::io::stderr().flush().ok();
    let mut line = String::new();
    std::io::stdin().lock().read_line(&mut line).context("reading the confirmation from stdin")?;
    if line.trim() == "yes" { Ok(()) } else { bail!("not confirmed (pass --yes or type 'yes'); nothing was written") }
}

fn print_joint_config(joints: &[JointConfigReport]) {
    println!("joint   min (deg)   max (deg)   max speed raw (= rad/s at 0.01 | 0.001)   max accel raw");
    for j in joints {
        println!(
            "J{}   {:>9.1}   {:>9.1}   {:>6} ({:.2} | {:.3})   {:>6}",
            j.motor,
            f64::from(j.min_angle_ddeg) / 10.0,
            f64::from(j.max_angle_ddeg) / 10.0,
            j.max_speed_raw,
            f64::from(j.max_speed_raw) * 0.01,
            f64::from(j.max_speed_raw) * 0.001,
            j.max_accel_raw
        );
    }
}

/// One pair of the pairs file.
#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct PairRecord {
    #[serde(default)]
    joints_rad: Option<Vec<f64>>,
    #[serde(default)]
    base_from_gripper: Option<PoseFile>,
    camera_from_target: PoseFile,
}

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct PairsFile {
    pairs: Vec<PairRecord>,
}

/// Reads the pairs file; errors name the file and the pair (0-based).
fn read_pairs(path: &Path, zero: Option<Zero>) -> anyhow::Result<Vec<HandEyePair>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let file: PairsFile =
        serde_json::from_str(&text).with_context(|| format!("{}: not a pairs file", path.display()))?;
    let mut arm = None;
    let mut out = Vec::with_capacity(file.pairs.len());
    for (i, p) in file.pairs.iter().enumerate() {
        let at = |m: String| anyhow::anyhow!("{}: pair {i}: {m}", path.display());
        let base_from_gripper = match (&p.joints_rad, &p.base_from_gripper) {
            (Some(q), None) => {
                let q = joints(q).map_err(|e| at(e.to_string()))?;
                if q.iter().any(|v| !v.is_finite()) {
                    return Err(at("non-finite joint angle".into()));
                }
                if arm.is_none() {
                    let Some(z) = zero else { return Err(at("joint angles need --zero".into())) };
                    arm = Some(ArmModel::piper(z.into())?);
                }
                let Some(model) = arm.as_ref() else { return Err(at("no arm model".into())) };
                if !model.within_limits(&q) {
                    eprintln!("warning: {}: pair {i}: {q:?} is outside the joint limits", path.display());
                }
                model.base_from_flange(&q)
            }
            (None, Some(pose)) => pose.pose().map_err(|m| at(format!("base_from_gripper: {m}")))?,
            _ => return Err(at("give exactly one of joints_rad and base_from_gripper".into())),
        };
        let camera_from_target = p.camera_from_target.pose().map_err(|m| at(format!("camera_from_target: {m}")))?;
        out.push(HandEyePair { base_from_gripper, camera_from_target });
    }
    Ok(out)
}

fn print_calibration(c: &HandEyeCalibration) {
    let name = match c.mode {
        HandEyeMode::EyeToHand => ("base_from_camera", "gripper_from_target"),
        HandEyeMode::EyeInHand => ("gripper_from_camera", "base_from_target"),
    };
    let q = c.x.rotation.coords;
    let t = c.x.translation.vector;
    println!(
        "{:?} / {:?}: {} translation = ({:.6}, {:.6}, {:.6}) m, rotation_xyzw = ({:.6}, {:.6}, {:.6}, {:.6})",
        c.mode, c.method, name.0, t.x, t.y, t.z, q.x, q.y, q.z, q.w
    );
    let f = c.fixed.translation.vector;
    println!("{} (mean) translation = ({:.6}, {:.6}, {:.6}) m", name.1, f.x, f.y, f.z);
    println!("pair   rotation residual (deg)   translation residual (mm)");
    for (i, r) in c.residuals.iter().enumerate() {
        println!("{i:>4}   {:>23.4}   {:>25.3}", r.rotation_rad.to_degrees(), r.translation_m * 1e3);
    }
    println!(
        "RMS: rotation {:.4} deg, translation {:.3} mm over {} pairs; gripper rotation axes spread {:.1} deg",
        c.rms_rotation_rad.to_degrees(),
        c.rms_translation_m * 1e3,
        c.residuals.len(),
        c.axis_spread_rad.to_degrees()
    );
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
