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
//! * The action-chunk type ([`executor::ActionChunk`]: camera-frame TCP poses + [`executor::Grasp`]) is
//!   defined here, to be aligned with the dataset crate later.

pub mod bus;
pub mod clock;
pub mod driver;
pub mod error;
pub mod executor;
pub mod ik;
pub mod kinematics;
pub mod protocol;
pub mod safety;
pub mod sim;

pub use bus::{CanBus, InMemoryBus, InMemoryEndpoint};
pub use clock::{Clock, SimClock, SystemClock};
pub use driver::{DriverConfig, PiperDriver};
pub use error::{Result, RobotError};
pub use executor::{ActionChunk, ActionStep, ChunkExecutor, EStop, ExecutorConfig, Grasp};
pub use ik::{IkConfig, IkSolution, solve_tcp};
pub use kinematics::{ArmModel, DOF, JointLimit, Joints, ZeroConvention};
pub use protocol::{CanFrame, Command, Feedback, ProtocolError};
pub use safety::{SafetyEnvelope, SafetyViolation};
