//! `trihands-robot`: the AgileX Piper arm for trihands — URDF kinematics, inverse kinematics, the CAN
//! protocol, a simulated arm, the driver and a safe executor for policy action chunks.
//!
//! # Conventions and choices
//! * Units are SI (m, rad, s) in every API except the CAN messages ([`protocol`]), whose fields keep the
//!   protocol's integer units and name them (`_mdeg`, `_um`, `_mnm`, …).
//! * Poses are `b_from_a` ([`trihands_geometry::Pose`]). The arm frame is `base_link` (z up, x forward at
//!   J1 = 0); the flange is `link6` (= SDK DH frame 6, the frame of the 0x2A2–0x2A4 end-pose feedback);
//!   the TCP is `base_from_flange · flange_from_tcp`, by default 0.1358 m along the flange z axis
//!   ([`kinematics::DEFAULT_TCP_OFFSET_M`], the finger joint origin), configurable.
//! * Joint values are the firmware's joint values. Which URDF matches them depends on the firmware's
//!   joint-zero convention, always an explicit choice ([`ZeroConvention`]): `Legacy` (fw < S-V1.6-3) uses
//!   URDF B, `V1_6_3` uses URDF C (+ B's gripper); the driver checks the reported firmware against it.
//! * Joint limits are the piper_sdk clamp limits ([`kinematics::SDK_JOINT_LIMITS`]), not URDF B's, whose J1
//!   upper limit 2.168 is a typo.
//! * IK ([`ik`]) is numerical (Levenberg–Marquardt on the geometric Jacobian, limits by projection,
//!   seeded restarts), not analytic: the URDF's rounded constants make the wrist only nearly spherical.
//! * The gripper stroke on the bus is the total finger opening; each finger moves half of it.
//! * Time is injected through [`clock::Clock`]; tests run the 200 Hz loop on [`clock::SimClock`] with the
//!   [`sim::SimulatedPiper`] stepped in lock-step ([`sim::LockstepArm`]); real-time jitter is measured by
//!   the `control_loop` bench and `trihands robot replay --realtime`.
//! * CAN decoding is stricter than the SDK where the SDK passes garbage on: a DLC other than 8, an unknown
//!   id, an enumerated byte outside its documented values, a bad MIT checksum, and the values the SDK's
//!   abnormal-data filter silently drops are all typed [`ProtocolError`]s. The MIT converter refuses
//!   out-of-range values instead of wrapping them. Vendor conflicts are kept visible, not resolved:
//!   0x471 motor 7 is [`protocol::MotorSelect::Seven`] (what `EnableArm(7)` sends), the 0x473 max-speed
//!   value stays raw (`max_speed_raw`, unit disputed), the MIT torque range is the code's ±8 N·m.
//! * The simulated arm's feedback rates (200 Hz for 0x2Ax/0x25x, 40 Hz for 0x26x) are an inference from
//!   the vendor's ≈3040 frames/s, not a vendor statement.
//! * Safety defaults ([`SafetyEnvelope::default`], [`ExecutorConfig::default`]): SDK joint limits, half the
//!   URDF joint speeds, a workspace box in front of the arm, ≤ 3 cm / 0.3 rad TCP motion per 30 Hz step,
//!   IK accepted at 0.1 mm / 0.001 rad; the watchdog holds after 50 ms without feedback and disables the
//!   motors after 250 ms. [`driver::PiperDriver::shutdown`] disables the motors (the arm drops): bring it
//!   to a rest pose first.
//! * Hand-eye calibration ([`hand_eye`]) follows OpenCV's `calibrateHandEye` (Tsai–Lenz, Park–Martin) and
//!   refuses what OpenCV answers with garbage or the identity: fewer than 3 pairs, rotations about one axis.
//!   The arm's stored limits and speeds ([`arm_config`]) are only written after validation and always read back.
//! * Camera frames for deployment come from a [`camera::CameraSource`]: [`camera::FramesFolderSource`] replays
//!   a frames folder, `camera::V4l2Camera` (feature `v4l2`) reads a UVC/USB camera; a finite source ends with
//!   [`camera::CameraError::EndOfStream`], never a panic.
//! * The action-chunk type ([`executor::ActionChunk`]: camera-frame TCP poses + [`executor::Grasp`]) is
//!   defined here, to be aligned with the dataset crate later.
//!
//! # Example: kinematics and IK
//! The TCP pose of a joint configuration, and the joints that reach a target TCP pose.
//! ```
//! use trihands_robot::{ArmModel, IkConfig, ZeroConvention, solve_tcp};
//!
//! let arm = ArmModel::piper(ZeroConvention::V1_6_3).unwrap();
//! let q = [0.2, 0.8, -0.9, 0.1, 0.4, -0.2];
//! let base_from_tcp = arm.base_from_tcp(&q);
//!
//! // Solve from the zero pose and check that the solution reaches the same TCP pose.
//! let solution = solve_tcp(&arm, &base_from_tcp, &[0.0; 6], &IkConfig::default());
//! assert!(solution.reachable && arm.within_limits(&solution.q));
//! let reached = arm.base_from_tcp(&solution.q);
//! assert!((reached.translation.vector - base_from_tcp.translation.vector).norm() < 1e-3);
//! ```

pub mod arm_config;
pub mod bus;
pub mod camera;
pub mod clock;
pub mod collision;
pub mod driver;
pub mod error;
pub mod executor;
pub mod hand_eye;
pub mod ik;
pub mod kinematics;
pub mod protocol;
pub mod safety;
pub mod sim;
pub mod stream;

pub use bus::{CanBus, InMemoryBus, InMemoryEndpoint};
pub use camera::{AtEnd, CameraError, CameraSource, Frame, FramesFolderSource};
pub use clock::{Clock, SimClock, SystemClock};
pub use driver::{DriverConfig, PiperDriver};
pub use error::{Result, RobotError};
pub use executor::{ActionChunk, ActionStep, ChunkExecutor, EStop, ExecutorConfig, Grasp};
pub use hand_eye::{HandEyeCalibration, HandEyeError, HandEyeMethod, HandEyeMode, HandEyePair, calibrate_hand_eye};
pub use ik::{IkConfig, IkSolution, solve_tcp};
pub use kinematics::{ArmModel, DOF, JointLimit, Joints, ZeroConvention};
pub use protocol::{CanFrame, Command, Feedback, ProtocolError};
pub use safety::{SafetyEnvelope, SafetyViolation};
pub use stream::{StreamConfig, clamp_to_workspace, stream_chunk};
