//! The Piper CAN protocol (piper_sdk 0.6.2, protocol v2): typed messages, byte-exact encoding and
//! decoding with typed errors.
//!
//! Frames are classic CAN with standard 11-bit ids and DLC 8; multi-byte fields are big-endian two's
//! complement; unused bytes are zero (piper.md §1). Message fields keep the protocol's integer units and
//! say so in their names (`_mdeg` = 0.001°, `_um` = 0.001 mm, `_mnm` = 0.001 N·m, …); helpers convert to SI.
//!
//! [`Command`] holds the host → arm frames (what the arm and [`crate::sim::SimulatedPiper`] decode), and
//! [`Feedback`] the arm → host frames (what the driver decodes), including the control frames a leader arm
//! puts on the bus (0x151, 0x155–0x157, 0x159), which the SDK also decodes. 0x4AF appears in both: the
//! query is [`Command::FirmwareQuery`], the reply chunks are [`Feedback::FirmwareChunk`].
//!
//! The configuration frames (0x474, 0x477, 0x479, 0x47A, 0x47D, their replies 0x478, 0x47B, 0x47E) and
//! 0x158 (MOVE C point), 0x191 (leader homing) are typed too. One check goes beyond the SDK: collision
//! levels (0x47A, 0x47B) above 8 are refused, where the SDK sends and accepts any byte.
//!
//! Decoding follows the SDK's byte layout and signedness, and is stricter where the SDK would pass garbage
//! on: a DLC other than 8, an unknown id, an enumerated byte outside its documented values, or a bad MIT
//! checksum is a [`ProtocolError`]. Encoding validates the ranges the SDK validates (it raises
//! `ValueError`); the MIT converter refuses out-of-range values instead of wrapping them as the SDK does.

use std::fmt;

/// Maximum standard (11-bit) CAN id.
pub const MAX_STANDARD_ID: u16 = 0x7FF;

/// A classic CAN frame with a standard id.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub struct CanFrame {
    /// 11-bit identifier.
    pub id: u16,
    /// Data length code (0–8).
    pub dlc: u8,
    /// Payload; bytes past `dlc` are zero.
    pub data: [u8; 8],
}

impl CanFrame {
    /// An 8-byte frame (what every Piper message is).
    pub fn new(id: u16, data: [u8; 8]) -> Self {
        Self { id, dlc: 8, data }
    }

    /// A frame from a raw id and payload; the id must be standard and the payload at most 8 bytes.
    pub fn from_parts(id: u32, payload: &[u8]) -> Result<Self, ProtocolError> {
        let id16 =
            u16::try_from(id).ok().filter(|i| *i <= MAX_STANDARD_ID).ok_or(ProtocolError::NotStandardId { id })?;
        if payload.len() > 8 {
            return Err(ProtocolError::WrongDlc { id: id16, dlc: payload.len() });
        }
        let mut data = [0u8; 8];
        if let Some(d) = data.get_mut(..payload.len()) {
            d.copy_from_slice(payload);
        }
        // payload.len() ≤ 8 was checked above, so it fits a u8.
        Ok(Self { id: id16, dlc: payload.len() as u8, data })
    }

    /// The valid payload bytes.
    pub fn payload(&self) -> &[u8] {
        self.data.get(..usize::from(self.dlc.min(8))).unwrap_or(&self.data)
    }
}

impl fmt::Display for CanFrame {
    /// `candump`/`cansend` notation, e.g. `155#00002CC300002CC3`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:03X}#", self.id)?;
        for b in self.payload() {
            write!(f, "{b:02X}")?;
        }
        Ok(())
    }
}

/// Why a frame could not be decoded or a message encoded.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ProtocolError {
    /// The id does not fit 11 bits.
    #[error("CAN id 0x{id:X} is not a standard 11-bit id")]
    NotStandardId {
        /// The raw id.
        id: u32,
    },
    /// Every Piper frame has DLC 8.
    #[error("frame 0x{id:03X}: DLC {dlc}, expected 8")]
    WrongDlc {
        /// Frame id.
        id: u16,
        /// The DLC found.
        dlc: usize,
    },
    /// The id is not one this codec knows in that direction.
    #[error("frame 0x{id:03X}: unknown id")]
    UnknownId {
        /// Frame id.
        id: u16,
    },
    /// A field holds a value outside its documented range.
    #[error("frame 0x{id:03X}: field {field} = {value} is out of range")]
    OutOfRange {
        /// Frame id.
        id: u16,
        /// Field name.
        field: &'static str,
        /// The offending value.
        value: i64,
    },
    /// The MIT frame's 4-bit checksum does not match.
    #[error("frame 0x{id:03X}: MIT checksum {found:#X}, expected {expected:#X}")]
    BadChecksum {
        /// Frame id.
        id: u16,
        /// Checksum in the frame.
        found: u8,
        /// Checksum of bytes 0–6.
        expected: u8,
    },
}

type PResult<T> = Result<T, ProtocolError>;

fn range(id: u16, field: &'static str, value: i64, ok: bool) -> PResult<()> {
    if ok { Ok(()) } else { Err(ProtocolError::OutOfRange { id, field, value }) }
}

macro_rules! u8_enum {
    ($(#[$meta:meta])* $name:ident { $($(#[$vmeta:meta])* $variant:ident = $value:expr),+ $(,)? }) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
        pub enum $name {
            $($(#[$vmeta])* $variant),+
        }

        impl $name {
            /// Every value, in protocol order.
            pub const ALL: &'static [Self] = &[$(Self::$variant),+];

            /// The byte on the wire.
            pub fn to_u8(self) -> u8 {
                match self { $(Self::$variant => $value),+ }
            }

            /// Parses the byte on the wire; `id`/`field` name the error.
            pub fn from_u8(value: u8, id: u16, field: &'static str) -> Result<Self, ProtocolError> {
                match value {
                    $(v if v == $value => Ok(Self::$variant),)+
                    _ => Err(ProtocolError::OutOfRange { id, field, value: i64::from(value) }),
                }
            }
        }
    };
}

u8_enum! {
    /// 0x150 byte 0.
    EmergencyStop { /// No change.
        None = 0, /// Quick stop (arm holds, brakes).
        QuickStop = 1, /// Resume: de-powers the arm (it drops) and clears errors.
        Resume = 2 }
}

u8_enum! {
    /// Control mode commanded in 0x151 byte 0.
    ControlMode { /// Standby.
        Standby = 0, /// CAN command control (what the driver uses).
        CanCommand = 1, /// Ethernet.
        Ethernet = 3, /// Wi-Fi.
        Wifi = 4, /// Offline trajectory.
        OfflineTrajectory = 7 }
}

u8_enum! {
    /// Move mode, 0x151 byte 1 and 0x2A1 byte 2.
    MoveMode { /// MOVE P (Cartesian point).
        P = 0, /// MOVE J (joint).
        J = 1, /// MOVE L (linear).
        L = 2, /// MOVE C (circular).
        C = 3, /// MOVE M (MIT, fw ≥ V1.5-2).
        M = 4, /// MOVE CPV (fw ≥ V1.8-1).
        Cpv = 5 }
}

u8_enum! {
    /// 0x151 byte 3.
    MitMode { /// Position-velocity mode.
        PositionVelocity = 0x00, /// MIT mode.
        Mit = 0xAD, /// Invalid / unchanged.
        Invalid = 0xFF }
}

u8_enum! {
    /// 0x151 byte 5.
    InstallationPose { /// Invalid / unchanged.
        Unchanged = 0, /// Upright.
        Upright = 1, /// Side mount, left.
        SideLeft = 2, /// Side mount, right.
        SideRight = 3 }
}

u8_enum! {
    /// 0x159 byte 6.
    GripperCode { /// Disable.
        Disable = 0, /// Enable.
        Enable = 1, /// Disable and clear error.
        DisableClearError = 2, /// Enable and clear error.
        EnableClearError = 3 }
}

u8_enum! {
    /// 0x470 byte 0.
    Linkage { /// No linkage.
        None = 0x00, /// Teach-input (leader) arm.
        TeachInput = 0xFA, /// Motion-output (follower) arm: the state that reports feedback.
        MotionOutput = 0xFC }
}

u8_enum! {
    /// 0x470 id offsets.
    IdOffset { /// Default ids.
        Default = 0x00, /// +0x10.
        Plus0x10 = 0x10, /// +0x20.
        Plus0x20 = 0x20 }
}

u8_enum! {
    /// 0x472 byte 1.
    LimitQuery { /// Angle limits and max speed (reply 0x473).
        AngleAndMaxSpeed = 1, /// Max acceleration (reply 0x47C).
        MaxAcceleration = 2 }
}

u8_enum! {
    /// Control mode reported in 0x2A1 byte 0.
    FeedbackControlMode { /// Standby.
        Standby = 0, /// CAN command control.
        CanCommand = 1, /// Teach mode.
        Teach = 2, /// Ethernet.
        Ethernet = 3, /// Wi-Fi.
        Wifi = 4, /// Remote control.
        Remote = 5, /// Linkage teach-input.
        LinkageTeachInput = 6, /// Offline trajectory.
        OfflineTrajectory = 7 }
}

u8_enum! {
    /// Arm status, 0x2A1 byte 1.
    ArmStatusCode { /// Normal.
        Normal = 0, /// Emergency stop.
        EmergencyStop = 1, /// No IK solution.
        NoSolution = 2, /// Singularity.
        Singularity = 3, /// Target beyond limit.
        TargetBeyondLimit = 4, /// Joint communication error.
        JointCommError = 5, /// Brake not released.
        BrakeNotReleased = 6, /// Collision.
        Collision = 7, /// Overspeed while drag-teaching.
        DragTeachOverspeed = 8, /// Joint state abnormal.
        JointStateAbnormal = 9, /// Other.
        Other = 0x0A, /// Teach recording.
        TeachRecording = 0x0B, /// Teach replay.
        TeachReplay = 0x0C, /// Teach paused.
        TeachPaused = 0x0D, /// Controller NTC over-temperature.
        ControllerOverTemp = 0x0E, /// Brake-resistor NTC over-temperature.
        BrakeResistorOverTemp = 0x0F }
}

u8_enum! {
    /// 0x158 byte 0: which MOVE C point the preceding end-pose command (0x152–0x154) was.
    MoveCPoint { /// Invalid.
        Invalid = 0, /// Start point.
        Start = 1, /// Middle point.
        Middle = 2, /// End point.
        End = 3 }
}

u8_enum! {
    /// 0x477 byte 0: which parameters to query.
    ParamQuery { /// No query.
        None = 0, /// End-effector max velocity / acceleration (reply 0x478).
        EndVelAcc = 1, /// Collision-protection levels (reply 0x47B).
        CollisionLevels = 2, /// Current trajectory index.
        TrajectoryIndex = 3, /// Gripper / teach-pendant parameters (reply 0x47E, fw ≥ V1.5-2).
        GripperTeachParams = 4 }
}

u8_enum! {
    /// 0x477 byte 1: parameters to reset to their defaults.
    ParamReset { /// No reset.
        None = 0, /// End-effector velocity / acceleration defaults.
        EndVelAccDefaults = 1, /// All joint limits, max joint speeds and accelerations to their defaults.
        JointLimitsDefaults = 2 }
}

u8_enum! {
    /// 0x477 byte 2: the periodic 0x481–0x486 feedback switch. The vendor contradicts itself on which code is
    /// "on" (piper.md §3.3: one docstring 1 = on, every other text 1 = off, 2 = on), so the codes keep numbers.
    PeriodicFeedback48x { /// Unchanged.
        Unchanged = 0, /// Code 1 (off per most vendor texts).
        Code1 = 1, /// Code 2 (on per most vendor texts).
        Code2 = 2 }
}

u8_enum! {
    /// 0x477 byte 4: end load.
    EndLoad { /// No load.
        Empty = 0, /// Half load.
        Half = 1, /// Full load.
        Full = 2, /// Invalid / unchanged (the SDK's default).
        Unchanged = 3 }
}

u8_enum! {
    /// 0x191: leader ("master") arm homing request (fw ≥ V1.7-4); each mode has a fixed 3-byte pattern.
    MasterHomeMode { /// `01 00 00`: restore leader/follower mode.
        RestoreLinkage = 0, /// `01 01 01`: the leader arm homes.
        LeaderHomes = 1, /// `01 00 01`: leader and follower home together.
        BothHome = 2 }
}

impl MasterHomeMode {
    fn bytes(self) -> [u8; 3] {
        match self {
            Self::RestoreLinkage => [1, 0, 0],
            Self::LeaderHomes => [1, 1, 1],
            Self::BothHome => [1, 0, 1],
        }
    }
}

/// 0x474 / 0x475 / 0x479: the value that leaves a setting unchanged.
pub const UNCHANGED_SETTING: u16 = 0x7FFF;
/// 0x474: the angle value that leaves a limit unchanged (0x7FFF as i16).
pub const UNCHANGED_ANGLE_DDEG: i16 = 0x7FFF;
/// 0x474: largest max-speed value the SDK accepts (besides [`UNCHANGED_SETTING`]).
pub const MAX_JOINT_SPEED_RAW: u16 = 3000;
/// 0x47A / 0x47B: highest collision-protection level (0 = off).
pub const MAX_COLLISION_LEVEL: u8 = 8;

/// Which motors a 0x471 enable/disable addresses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum MotorSelect {
    /// One joint motor, 1–6.
    Joint(u8),
    /// Byte 7: "all motors" (what `EnableArm(7)` sends; the message docstring says gripper, piper.md §3.3).
    Seven,
    /// Byte 0xFF: all motors including the gripper.
    AllIncludingGripper,
}

impl MotorSelect {
    fn to_u8(self) -> u8 {
        match self {
            Self::Joint(j) => j,
            Self::Seven => 7,
            Self::AllIncludingGripper => 0xFF,
        }
    }

    fn from_u8(v: u8, id: u16) -> PResult<Self> {
        match v {
            1..=6 => Ok(Self::Joint(v)),
            7 => Ok(Self::Seven),
            0xFF => Ok(Self::AllIncludingGripper),
            _ => Err(ProtocolError::OutOfRange { id, field: "motor", value: i64::from(v) }),
        }
    }
}

/// MIT command quantisation ranges (SDK constants; piper.md §3.2).
pub mod mit {
    /// Position range (rad).
    pub const POS_RAD: (f64, f64) = (-12.5, 12.5);
    /// Velocity range (rad/s).
    pub const VEL_RAD_S: (f64, f64) = (-45.0, 45.0);
    /// Kp range.
    pub const KP: (f64, f64) = (0.0, 500.0);
    /// Kd range.
    pub const KD: (f64, f64) = (-5.0, 5.0);
    /// Feed-forward torque range (N·m, the code's ±8; the docstring says ±18).
    pub const TORQUE_NM: (f64, f64) = (-8.0, 8.0);
}

/// The SDK's `FloatToUint`: `int((x − min)·(2^bits − 1)/(max − min))` (truncation), refusing values
/// outside `[min, max]` or non-finite ones.
pub fn float_to_uint(x: f64, (min, max): (f64, f64), bits: u32, id: u16, field: &'static str) -> PResult<u16> {
    if !(x >= min && x <= max) {
        return Err(ProtocolError::OutOfRange { id, field, value: if x.is_finite() { x as i64 } else { i64::MAX } });
    }
    let steps = f64::from((1u32 << bits) - 1);
    // In range, so the value is in [0, 2^bits − 1] and fits u16 for bits ≤ 16.
    Ok(((x - min) * steps / (max - min)).trunc() as u16)
}

/// Inverse of [`float_to_uint`] (the value the raw integer stands for).
pub fn uint_to_float(u: u16, (min, max): (f64, f64), bits: u32) -> f64 {
    f64::from(u) * (max - min) / f64::from((1u32 << bits) - 1) + min
}

/// A per-joint MIT command (0x15A + joint − 1), holding the quantised integers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub struct MitCommand {
    /// Joint 1–6.
    pub joint: u8,
    /// 16-bit position reference.
    pub pos_raw: u16,
    /// 12-bit velocity reference.
    pub vel_raw: u16,
    /// 12-bit Kp.
    pub kp_raw: u16,
    /// 12-bit Kd.
    pub kd_raw: u16,
    /// 8-bit feed-forward torque.
    pub torque_raw: u8,
}

impl MitCommand {
    /// Quantises SI values exactly like the SDK's `JointMitCtrl`.
    pub fn from_si(joint: u8, pos_rad: f64, vel_rad_s: f64, kp: f64, kd: f64, torque_nm: f64) -> PResult<Self> {
        let id = 0x159 + u16::from(joint);
        range(id, "joint", i64::from(joint), (1..=6).contains(&joint))?;
        let torque = float_to_uint(torque_nm, mit::TORQUE_NM, 8, id, "t_ff")?;
        Ok(Self {
            joint,
            pos_raw: float_to_uint(pos_rad, mit::POS_RAD, 16, id, "pos_ref")?,
            vel_raw: float_to_uint(vel_rad_s, mit::VEL_RAD_S, 12, id, "vel_ref")?,
            kp_raw: float_to_uint(kp, mit::KP, 12, id, "kp")?,
            kd_raw: float_to_uint(kd, mit::KD, 12, id, "kd")?,
            torque_raw: u8::try_from(torque).unwrap_or(u8::MAX),
        })
    }

    /// Position reference (rad).
    pub fn pos_rad(&self) -> f64 {
        uint_to_float(self.pos_raw, mit::POS_RAD, 16)
    }
}

/// Host → arm messages.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum Command {
    /// 0x150: e-stop/resume, trajectory and drag-teach commands.
    MotionCtrl1 {
        /// Byte 0.
        emergency_stop: EmergencyStop,
        /// Byte 1, 0–8.
        trajectory: u8,
        /// Byte 2, 0–7.
        drag_teach: u8,
        /// Byte 3.
        trajectory_index: u8,
        /// Bytes 4–5.
        name_index: u16,
        /// Bytes 6–7.
        crc16: u16,
    },
    /// 0x151: control mode, move mode, speed, MIT flag.
    MotionCtrl2 {
        /// Byte 0.
        control_mode: ControlMode,
        /// Byte 1.
        move_mode: MoveMode,
        /// Byte 2, 0–100 %.
        speed_percent: u8,
        /// Byte 3.
        mit_mode: MitMode,
        /// Byte 4, 0–254 s, 255 = end of trajectory.
        residence_time_s: u8,
        /// Byte 5.
        installation: InstallationPose,
    },
    /// 0x152: Cartesian target X, Y.
    EndPoseXY {
        /// X (0.001 mm).
        x_um: i32,
        /// Y (0.001 mm).
        y_um: i32,
    },
    /// 0x153: Cartesian target Z, RX.
    EndPoseZRx {
        /// Z (0.001 mm).
        z_um: i32,
        /// RX (0.001°).
        rx_mdeg: i32,
    },
    /// 0x154: Cartesian target RY, RZ.
    EndPoseRyRz {
        /// RY (0.001°).
        ry_mdeg: i32,
        /// RZ (0.001°).
        rz_mdeg: i32,
    },
    /// 0x155: joint targets J1, J2.
    Joint12 {
        /// J1 (0.001°).
        j1_mdeg: i32,
        /// J2 (0.001°).
        j2_mdeg: i32,
    },
    /// 0x156: joint targets J3, J4.
    Joint34 {
        /// J3 (0.001°).
        j3_mdeg: i32,
        /// J4 (0.001°).
        j4_mdeg: i32,
    },
    /// 0x157: joint targets J5, J6.
    Joint56 {
        /// J5 (0.001°).
        j5_mdeg: i32,
        /// J6 (0.001°).
        j6_mdeg: i32,
    },
    /// 0x159: gripper command.
    Gripper {
        /// Total opening between the fingers (0.001 mm).
        stroke_um: i32,
        /// Effort (0.001 N·m), 0–5000.
        effort_mnm: u16,
        /// Enable/disable/clear.
        code: GripperCode,
        /// Byte 7 = 0xAE: set the current position as zero.
        set_zero: bool,
    },
    /// 0x15A–0x15F: per-joint MIT command.
    Mit(MitCommand),
    /// 0x470: leader/follower configuration and id offsets.
    MasterSlaveConfig {
        /// Byte 0.
        linkage: Linkage,
        /// Byte 1.
        feedback_offset: IdOffset,
        /// Byte 2.
        control_offset: IdOffset,
        /// Byte 3.
        linkage_offset: IdOffset,
    },
    /// 0x471: motor enable (true) / disable (false).
    MotorEnable {
        /// Which motors.
        motor: MotorSelect,
        /// Enable (byte 1 = 2) or disable (byte 1 = 1).
        enable: bool,
    },
    /// 0x472: query a motor's limits (reply 0x473 or 0x47C).
    QueryMotorLimits {
        /// Motor 1–6.
        motor: u8,
        /// What to query.
        content: LimitQuery,
    },
    /// 0x475: joint configuration.
    JointConfig {
        /// Motor 1–7 (7 = all).
        motor: u8,
        /// Byte 1 = 0xAE: set the current position as zero.
        set_zero: bool,
        /// Byte 2 = 0xAE: the acceleration value is valid.
        accel_valid: bool,
        /// Max acceleration (0.01 rad/s²), 0–500 or 0x7FFF.
        max_accel_centirad_s2: u16,
        /// Byte 5 = 0xAE: clear the joint's error.
        clear_error: bool,
    },
    /// 0x4AF: firmware-version query (`01 00 …`).
    FirmwareQuery,
    /// 0x158: MOVE C point index (send after each point's end-pose command).
    MoveCPoint {
        /// Byte 0.
        point: MoveCPoint,
    },
    /// 0x191: leader arm homing request.
    MasterArmHome {
        /// Bytes 0–2.
        mode: MasterHomeMode,
    },
    /// 0x474: set a motor's angle limits and max speed ([`UNCHANGED_ANGLE_DDEG`] / [`UNCHANGED_SETTING`]
    /// leave a value as it is).
    MotorLimitsSet {
        /// Motor 1–6.
        motor: u8,
        /// Max angle (0.1°).
        max_angle_ddeg: i16,
        /// Min angle (0.1°).
        min_angle_ddeg: i16,
        /// Max joint speed, raw: 0–3000 or 0x7FFF (SDK text: 0.001 rad/s; AgileX support: 0.01 rad/s, piper.md §5).
        max_speed_raw: u16,
    },
    /// 0x477: parameter query, reset, 0x48x feedback switch and end load.
    ParamQueryConfig {
        /// Byte 0.
        query: ParamQuery,
        /// Byte 1.
        reset: ParamReset,
        /// Byte 2.
        feedback_48x: PeriodicFeedback48x,
        /// Byte 3 = 0xAE: the end-load value is valid.
        end_load_valid: bool,
        /// Byte 4.
        end_load: EndLoad,
    },
    /// 0x479: end-effector max velocity / acceleration ([`UNCHANGED_SETTING`] leaves a value unchanged).
    EndVelAccSet(EndVelAcc),
    /// 0x47A: collision-protection level per joint, 0 (off) to 8.
    CollisionLevelsSet {
        /// Joints 1–6.
        levels: [u8; 6],
    },
    /// 0x47D: gripper / teach-pendant parameters (fw ≥ V1.5-2).
    GripperTeachParamsSet(GripperTeachParams),
}

/// End-effector limits of 0x479 / 0x478, in the protocol's units.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub struct EndVelAcc {
    /// Max linear velocity (0.001 m/s).
    pub max_linear_vel_mm_s: u16,
    /// Max angular velocity (0.001 rad/s).
    pub max_angular_vel_mrad_s: u16,
    /// Max linear acceleration (0.001 m/s²).
    pub max_linear_acc_mm_s2: u16,
    /// Max angular acceleration (0.001 rad/s²).
    pub max_angular_acc_mrad_s2: u16,
}

/// Gripper / teach-pendant parameters of 0x47D / 0x47E.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub struct GripperTeachParams {
    /// Teach-pendant stroke factor (%), 100–200 when set.
    pub teach_stroke_percent: u8,
    /// Gripper / teach-pendant max stroke (mm): 0, 70 or 100 when set.
    pub max_stroke_mm: u8,
    /// Teach-pendant friction, 1–10 when set (reported 0 by firmware before V1.5-8).
    pub teach_friction: u8,
}

/// Arm → host messages.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum Feedback {
    /// 0x2A1: arm status.
    ArmStatus {
        /// Byte 0.
        control_mode: FeedbackControlMode,
        /// Byte 1.
        status: ArmStatusCode,
        /// Byte 2.
        move_mode: MoveMode,
        /// Byte 3, teach state 0–7.
        teach_state: u8,
        /// Byte 4: 0 target reached, 1 not reached.
        motion_not_reached: bool,
        /// Byte 5: trajectory point index.
        trajectory_point: u8,
        /// Bytes 6–7: bit 8+k joint k+1 angle limit, bit k joint k+1 communication error.
        error_code: u16,
    },
    /// 0x2A2: end pose X, Y.
    EndPoseXY {
        /// X (0.001 mm).
        x_um: i32,
        /// Y (0.001 mm).
        y_um: i32,
    },
    /// 0x2A3: end pose Z, RX.
    EndPoseZRx {
        /// Z (0.001 mm).
        z_um: i32,
        /// RX (0.001°).
        rx_mdeg: i32,
    },
    /// 0x2A4: end pose RY, RZ.
    EndPoseRyRz {
        /// RY (0.001°).
        ry_mdeg: i32,
        /// RZ (0.001°).
        rz_mdeg: i32,
    },
    /// 0x2A5: joints J1, J2.
    Joint12 {
        /// J1 (0.001°).
        j1_mdeg: i32,
        /// J2 (0.001°).
        j2_mdeg: i32,
    },
    /// 0x2A6: joints J3, J4.
    Joint34 {
        /// J3 (0.001°).
        j3_mdeg: i32,
        /// J4 (0.001°).
        j4_mdeg: i32,
    },
    /// 0x2A7: joints J5, J6.
    Joint56 {
        /// J5 (0.001°).
        j5_mdeg: i32,
        /// J6 (0.001°).
        j6_mdeg: i32,
    },
    /// 0x2A8: gripper state.
    Gripper {
        /// Total opening (0.001 mm).
        stroke_um: i32,
        /// Effort (0.001 N·m).
        effort_mnm: i16,
        /// Status bits (bit 6 = enabled, see [`GRIPPER_STATUS_ENABLED`]).
        status_bits: u8,
    },
    /// 0x251–0x256: high-speed driver feedback.
    HighSpeed {
        /// Motor 1–6.
        motor: u8,
        /// Speed (0.001 rad/s).
        speed_mrad_s: i16,
        /// Current (0.001 A), signed as the SDK decodes it.
        current_ma: i16,
        /// Position (0.001 rad).
        position_mrad: i32,
    },
    /// 0x261–0x266: low-speed driver feedback.
    LowSpeed {
        /// Motor 1–6.
        motor: u8,
        /// Driver voltage (0.1 V).
        voltage_dv: u16,
        /// Driver temperature (°C).
        driver_temp_c: i16,
        /// Motor temperature (°C).
        motor_temp_c: i8,
        /// Status bits (bit 6 = enabled, see [`DRIVER_STATUS_ENABLED`]).
        status_bits: u8,
        /// Bus current (0.001 A).
        bus_current_ma: u16,
    },
    /// 0x473: a motor's angle limits and max speed (reply to 0x472 content 1).
    MotorLimits {
        /// Motor 1–6.
        motor: u8,
        /// Max angle (0.1°).
        max_angle_ddeg: i16,
        /// Min angle (0.1°).
        min_angle_ddeg: i16,
        /// Max joint speed, raw (0.01 rad/s per AgileX support; the SDK text says 0.001 rad/s).
        max_speed_raw: u16,
    },
    /// 0x47C: a motor's max acceleration (reply to 0x472 content 2).
    MotorMaxAccel {
        /// Motor 1–6.
        motor: u8,
        /// Max acceleration, raw (SDK text: 0.001 rad/s²; the 0x475 setting uses 0.01 rad/s²).
        max_accel_raw: u16,
    },
    /// 0x476: acknowledgement of a set command.
    SetAck {
        /// Low byte of the acknowledged id (0x71 for 0x471, …).
        instruction_index: u8,
        /// Zero-set success (1 = ok).
        zero_set_ok: u8,
    },
    /// 0x478: end-effector max velocity / acceleration (reply to 0x477 query 1).
    EndVelAccParams(EndVelAcc),
    /// 0x47B: collision-protection levels (reply to 0x477 query 2).
    CollisionLevels {
        /// Joints 1–6, 0 (off) to 8.
        levels: [u8; 6],
    },
    /// 0x47E: gripper / teach-pendant parameters (reply to 0x477 query 4), as reported (not range-checked:
    /// older firmware leaves bytes at 0).
    GripperTeachParams(GripperTeachParams),
    /// 0x4AF: one 8-byte chunk of the ASCII firmware reply.
    FirmwareChunk([u8; 8]),
    /// A control frame seen on the bus (a leader arm's command): 0x151, 0x155–0x157, 0x159.
    LeaderCommand(Command),
}

/// Bit 6 of 0x261–0x266 byte 5: the driver is enabled.
pub const DRIVER_STATUS_ENABLED: u8 = 1 << 6;
/// Bit 6 of 0x2A8 byte 6: the gripper is enabled.
pub const GRIPPER_STATUS_ENABLED: u8 = 1 << 6;

/// mdeg per rad, exact (the SDK demos' 57295.7795; the ROS node's 1000·180/3.14 is 0.05 % off).
pub const MDEG_PER_RAD: f64 = 180_000.0 / std::f64::consts::PI;

/// rad → 0.001°, rounded, saturating at the i32 range (NaN → 0).
pub fn rad_to_mdeg(rad: f64) -> i32 {
    (rad * MDEG_PER_RAD).round() as i32
}

/// 0.001° → rad.
pub fn mdeg_to_rad(mdeg: i32) -> f64 {
    f64::from(mdeg) / MDEG_PER_RAD
}

/// m → 0.001 mm, rounded, saturating.
pub fn m_to_um(m: f64) -> i32 {
    (m * 1e6).round() as i32
}

/// 0.001 mm → m.
pub fn um_to_m(um: i32) -> f64 {
    f64::from(um) * 1e-6
}

fn put_i32(d: &mut [u8; 8], at: usize, v: i32) {
    if let Some(s) = d.get_mut(at..at + 4) {
        s.copy_from_slice(&v.to_be_bytes());
    }
}

fn put_u16(d: &mut [u8; 8], at: usize, v: u16) {
    if let Some(s) = d.get_mut(at..at + 2) {
        s.copy_from_slice(&v.to_be_bytes());
    }
}

fn get_i32(d: &[u8; 8], at: usize) -> i32 {
    let mut b = [0u8; 4];
    if let Some(s) = d.get(at..at + 4) {
        b.copy_from_slice(s);
    }
    i32::from_be_bytes(b)
}

fn get_u16(d: &[u8; 8], at: usize) -> u16 {
    let mut b = [0u8; 2];
    if let Some(s) = d.get(at..at + 2) {
        b.copy_from_slice(s);
    }
    u16::from_be_bytes(b)
}

fn byte(d: &[u8; 8], at: usize) -> u8 {
    d.get(at).copied().unwrap_or(0)
}

fn pair(id: u16, a: i32, b: i32) -> CanFrame {
    let mut d = [0u8; 8];
    put_i32(&mut d, 0, a);
    put_i32(&mut d, 4, b);
    CanFrame::new(id, d)
}

const AE: u8 = 0xAE;

fn end_vel_acc_bytes(e: &EndVelAcc) -> [u8; 8] {
    let mut d = [0u8; 8];
    put_u16(&mut d, 0, e.max_linear_vel_mm_s);
    put_u16(&mut d, 2, e.max_angular_vel_mrad_s);
    put_u16(&mut d, 4, e.max_linear_acc_mm_s2);
    put_u16(&mut d, 6, e.max_angular_acc_mrad_s2);
    d
}

fn end_vel_acc_from(d: &[u8; 8]) -> EndVelAcc {
    EndVelAcc {
        max_linear_vel_mm_s: get_u16(d, 0),
        max_angular_vel_mrad_s: get_u16(d, 2),
        max_linear_acc_mm_s2: get_u16(d, 4),
        max_angular_acc_mrad_s2: get_u16(d, 6),
    }
}

fn mit_crc(d: &[u8; 8]) -> u8 {
    d.iter().take(7).fold(0u8, |acc, b| acc ^ b) & 0x0F
}

impl Command {
    /// The frame id this command is sent with.
    pub fn id(&self) -> u16 {
        match self {
            Self::MotionCtrl1 { .. } => 0x150,
            Self::MotionCtrl2 { .. } => 0x151,
            Self::EndPoseXY { .. } => 0x152,
            Self::EndPoseZRx { .. } => 0x153,
            Self::EndPoseRyRz { .. } => 0x154,
            Self::Joint12 { .. } => 0x155,
            Self::Joint34 { .. } => 0x156,
            Self::Joint56 { .. } => 0x157,
            Self::Gripper { .. } => 0x159,
            Self::Mit(m) => 0x159 + u16::from(m.joint),
            Self::MasterSlaveConfig { .. } => 0x470,
            Self::MotorEnable { .. } => 0x471,
            Self::QueryMotorLimits { .. } => 0x472,
            Self::JointConfig { .. } => 0x475,
            Self::FirmwareQuery => 0x4AF,
            Self::MoveCPoint { .. } => 0x158,
            Self::MasterArmHome { .. } => 0x191,
            Self::MotorLimitsSet { .. } => 0x474,
            Self::ParamQueryConfig { .. } => 0x477,
            Self::EndVelAccSet(_) => 0x479,
            Self::CollisionLevelsSet { .. } => 0x47A,
            Self::GripperTeachParamsSet(_) => 0x47D,
        }
    }

    /// Encodes the command, validating its ranges as the SDK does.
    pub fn encode(&self) -> PResult<CanFrame> {
        let id = self.id();
        let mut d = [0u8; 8];
        match *self {
            Self::MotionCtrl1 { emergency_stop, trajectory, drag_teach, trajectory_index, name_index, crc16 } => {
                range(id, "trajectory", i64::from(trajectory), trajectory <= 8)?;
                range(id, "drag_teach", i64::from(drag_teach), drag_teach <= 7)?;
                d[0] = emergency_stop.to_u8();
                d[1] = trajectory;
                d[2] = drag_teach;
                d[3] = trajectory_index;
                put_u16(&mut d, 4, name_index);
                put_u16(&mut d, 6, crc16);
            }
            Self::MotionCtrl2 { control_mode, move_mode, speed_percent, mit_mode, residence_time_s, installation } => {
                range(id, "speed_percent", i64::from(speed_percent), speed_percent <= 100)?;
                d[0] = control_mode.to_u8();
                d[1] = move_mode.to_u8();
                d[2] = speed_percent;
                d[3] = mit_mode.to_u8();
                d[4] = residence_time_s;
                d[5] = installation.to_u8();
            }
            Self::EndPoseXY { x_um: a, y_um: b }
            | Self::EndPoseZRx { z_um: a, rx_mdeg: b }
            | Self::EndPoseRyRz { ry_mdeg: a, rz_mdeg: b }
            | Self::Joint12 { j1_mdeg: a, j2_mdeg: b }
            | Self::Joint34 { j3_mdeg: a, j4_mdeg: b }
            | Self::Joint56 { j5_mdeg: a, j6_mdeg: b } => return Ok(pair(id, a, b)),
            Self::Gripper { stroke_um, effort_mnm, code, set_zero } => {
                range(id, "effort_mnm", i64::from(effort_mnm), effort_mnm <= 5000)?;
                put_i32(&mut d, 0, stroke_um);
                put_u16(&mut d, 4, effort_mnm);
                d[6] = code.to_u8();
                d[7] = if set_zero { AE } else { 0 };
            }
            Self::Mit(m) => {
                range(id, "joint", i64::from(m.joint), (1..=6).contains(&m.joint))?;
                for (field, v) in [("vel_ref", m.vel_raw), ("kp", m.kp_raw), ("kd", m.kd_raw)] {
                    range(id, field, i64::from(v), v <= 0x0FFF)?;
                }
                put_u16(&mut d, 0, m.pos_raw);
                d[2] = (m.vel_raw >> 4) as u8;
                d[3] = (((m.vel_raw & 0xF) << 4) as u8) | ((m.kp_raw >> 8) as u8 & 0x0F);
                d[4] = (m.kp_raw & 0xFF) as u8;
                d[5] = (m.kd_raw >> 4) as u8;
                d[6] = (((m.kd_raw & 0xF) << 4) as u8) | (m.torque_raw >> 4);
                d[7] = ((m.torque_raw & 0x0F) << 4) | mit_crc(&d);
            }
            Self::MasterSlaveConfig { linkage, feedback_offset, control_offset, linkage_offset } => {
                d[0] = linkage.to_u8();
                d[1] = feedback_offset.to_u8();
                d[2] = control_offset.to_u8();
                d[3] = linkage_offset.to_u8();
            }
            Self::MotorEnable { motor, enable } => {
                if let MotorSelect::Joint(j) = motor {
                    range(id, "motor", i64::from(j), (1..=6).contains(&j))?;
                }
                d[0] = motor.to_u8();
                d[1] = if enable { 2 } else { 1 };
            }
            Self::QueryMotorLimits { motor, content } => {
                range(id, "motor", i64::from(motor), (1..=6).contains(&motor))?;
                d[0] = motor;
                d[1] = content.to_u8();
            }
            Self::JointConfig { motor, set_zero, accel_valid, max_accel_centirad_s2: acc, clear_error } => {
                range(id, "motor", i64::from(motor), (1..=7).contains(&motor))?;
                range(id, "max_accel_centirad_s2", i64::from(acc), acc <= 500 || acc == 0x7FFF)?;
                d[0] = motor;
                d[1] = if set_zero { AE } else { 0 };
                d[2] = if accel_valid { AE } else { 0 };
                put_u16(&mut d, 3, acc);
                d[5] = if clear_error { AE } else { 0 };
            }
            Self::FirmwareQuery => d[0] = 1,
            Self::MoveCPoint { point } => d[0] = point.to_u8(),
            Self::MasterArmHome { mode } => d[..3].copy_from_slice(&mode.bytes()),
            Self::MotorLimitsSet { motor, max_angle_ddeg, min_angle_ddeg, max_speed_raw: v } => {
                range(id, "motor", i64::from(motor), (1..=6).contains(&motor))?;
                range(id, "max_speed_raw", i64::from(v), v <= MAX_JOINT_SPEED_RAW || v == UNCHANGED_SETTING)?;
                d[0] = motor;
                d[1..3].copy_from_slice(&max_angle_ddeg.to_be_bytes());
                d[3..5].copy_from_slice(&min_angle_ddeg.to_be_bytes());
                put_u16(&mut d, 5, v);
            }
            Self::ParamQueryConfig { query, reset, feedback_48x, end_load_valid, end_load } => {
                d[0] = query.to_u8();
                d[1] = reset.to_u8();
                d[2] = feedback_48x.to_u8();
                d[3] = if end_load_valid { AE } else { 0 };
                d[4] = end_load.to_u8();
            }
            Self::EndVelAccSet(e) => d = end_vel_acc_bytes(&e),
            Self::CollisionLevelsSet { levels } => {
                for (slot, level) in d.iter_mut().zip(levels) {
                    range(id, "collision_level", i64::from(level), level <= MAX_COLLISION_LEVEL)?;
                    *slot = level;
                }
            }
            Self::GripperTeachParamsSet(p) => {
                let f = p.teach_stroke_percent;
                range(id, "teach_stroke_percent", i64::from(f), (100..=200).contains(&f))?;
                range(id, "max_stroke_mm", i64::from(p.max_stroke_mm), matches!(p.max_stroke_mm, 0 | 70 | 100))?;
                range(id, "teach_friction", i64::from(p.teach_friction), (1..=10).contains(&p.teach_friction))?;
                d[..3].copy_from_slice(&[f, p.max_stroke_mm, p.teach_friction]);
            }
        }
        Ok(CanFrame::new(id, d))
    }

    /// Decodes a host → arm frame.
    pub fn decode(frame: &CanFrame) -> PResult<Self> {
        let id = frame.id;
        if frame.dlc != 8 {
            return Err(ProtocolError::WrongDlc { id, dlc: usize::from(frame.dlc) });
        }
        let d = &frame.data;
        let flag = |at: usize, field: &'static str| -> PResult<bool> {
            match byte(d, at) {
                0 => Ok(false),
                AE => Ok(true),
                v => Err(ProtocolError::OutOfRange { id, field, value: i64::from(v) }),
            }
        };
        let cmd = match id {
            0x150 => Self::MotionCtrl1 {
                emergency_stop: EmergencyStop::from_u8(d[0], id, "emergency_stop")?,
                trajectory: d[1],
                drag_teach: d[2],
                trajectory_index: d[3],
                name_index: get_u16(d, 4),
                crc16: get_u16(d, 6),
            },
            0x151 => Self::MotionCtrl2 {
                control_mode: ControlMode::from_u8(d[0], id, "control_mode")?,
                move_mode: MoveMode::from_u8(d[1], id, "move_mode")?,
                speed_percent: d[2],
                mit_mode: MitMode::from_u8(d[3], id, "mit_mode")?,
                residence_time_s: d[4],
                installation: InstallationPose::from_u8(d[5], id, "installation")?,
            },
            0x152 => Self::EndPoseXY { x_um: get_i32(d, 0), y_um: get_i32(d, 4) },
            0x153 => Self::EndPoseZRx { z_um: get_i32(d, 0), rx_mdeg: get_i32(d, 4) },
            0x154 => Self::EndPoseRyRz { ry_mdeg: get_i32(d, 0), rz_mdeg: get_i32(d, 4) },
            0x155 => Self::Joint12 { j1_mdeg: get_i32(d, 0), j2_mdeg: get_i32(d, 4) },
            0x156 => Self::Joint34 { j3_mdeg: get_i32(d, 0), j4_mdeg: get_i32(d, 4) },
            0x157 => Self::Joint56 { j5_mdeg: get_i32(d, 0), j6_mdeg: get_i32(d, 4) },
            0x159 => Self::Gripper {
                stroke_um: get_i32(d, 0),
                effort_mnm: get_u16(d, 4),
                code: GripperCode::from_u8(d[6], id, "gripper_code")?,
                set_zero: flag(7, "set_zero")?,
            },
            0x15A..=0x15F => {
                let expected = mit_crc(d);
                let found = d[7] & 0x0F;
                if found != expected {
                    return Err(ProtocolError::BadChecksum { id, found, expected });
                }
                Self::Mit(MitCommand {
                    joint: (id - 0x159) as u8,
                    pos_raw: get_u16(d, 0),
                    vel_raw: (u16::from(d[2]) << 4) | u16::from(d[3] >> 4),
                    kp_raw: (u16::from(d[3] & 0x0F) << 8) | u16::from(d[4]),
                    kd_raw: (u16::from(d[5]) << 4) | u16::from(d[6] >> 4),
                    torque_raw: ((d[6] & 0x0F) << 4) | (d[7] >> 4),
                })
            }
            0x470 => Self::MasterSlaveConfig {
                linkage: Linkage::from_u8(d[0], id, "linkage")?,
                feedback_offset: IdOffset::from_u8(d[1], id, "feedback_offset")?,
                control_offset: IdOffset::from_u8(d[2], id, "control_offset")?,
                linkage_offset: IdOffset::from_u8(d[3], id, "linkage_offset")?,
            },
            0x471 => Self::MotorEnable {
                motor: MotorSelect::from_u8(d[0], id)?,
                enable: match d[1] {
                    1 => false,
                    2 => true,
                    v => return Err(ProtocolError::OutOfRange { id, field: "enable_flag", value: i64::from(v) }),
                },
            },
            0x472 => Self::QueryMotorLimits { motor: d[0], content: LimitQuery::from_u8(d[1], id, "search_content")? },
            0x475 => Self::JointConfig {
                motor: d[0],
                set_zero: flag(1, "set_zero")?,
                accel_valid: flag(2, "accel_valid")?,
                max_accel_centirad_s2: get_u16(d, 3),
                clear_error: flag(5, "clear_error")?,
            },
            0x4AF => Self::FirmwareQuery,
            0x158 => Self::MoveCPoint { point: MoveCPoint::from_u8(d[0], id, "move_c_point")? },
            0x191 => Self::MasterArmHome {
                mode: MasterHomeMode::ALL
                    .iter()
                    .copied()
                    .find(|m| m.bytes() == [d[0], d[1], d[2]])
                    .ok_or(ProtocolError::OutOfRange { id, field: "home_mode", value: i64::from(get_u16(d, 1)) })?,
            },
            0x474 => Self::MotorLimitsSet {
                motor: d[0],
                max_angle_ddeg: get_u16(d, 1) as i16,
                min_angle_ddeg: get_u16(d, 3) as i16,
                max_speed_raw: get_u16(d, 5),
            },
            0x477 => Self::ParamQueryConfig {
                query: ParamQuery::from_u8(d[0], id, "param_query")?,
                reset: ParamReset::from_u8(d[1], id, "param_reset")?,
                feedback_48x: PeriodicFeedback48x::from_u8(d[2], id, "feedback_48x")?,
                end_load_valid: flag(3, "end_load_valid")?,
                end_load: EndLoad::from_u8(d[4], id, "end_load")?,
            },
            0x479 => Self::EndVelAccSet(end_vel_acc_from(d)),
            0x47A => Self::CollisionLevelsSet { levels: [d[0], d[1], d[2], d[3], d[4], d[5]] },
            0x47D => Self::GripperTeachParamsSet(GripperTeachParams {
                teach_stroke_percent: d[0],
                max_stroke_mm: d[1],
                teach_friction: d[2],
            }),
            _ => return Err(ProtocolError::UnknownId { id }),
        };
        // Re-run the encoder's range checks so a decoded command is always encodable.
        cmd.encode()?;
        Ok(cmd)
    }
}

impl Feedback {
    /// The frame id of this message.
    pub fn id(&self) -> u16 {
        match self {
            Self::ArmStatus { .. } => 0x2A1,
            Self::EndPoseXY { .. } => 0x2A2,
            Self::EndPoseZRx { .. } => 0x2A3,
            Self::EndPoseRyRz { .. } => 0x2A4,
            Self::Joint12 { .. } => 0x2A5,
            Self::Joint34 { .. } => 0x2A6,
            Self::Joint56 { .. } => 0x2A7,
            Self::Gripper { .. } => 0x2A8,
            Self::HighSpeed { motor, .. } => 0x250 + u16::from(*motor),
            Self::LowSpeed { motor, .. } => 0x260 + u16::from(*motor),
            Self::MotorLimits { .. } => 0x473,
            Self::MotorMaxAccel { .. } => 0x47C,
            Self::SetAck { .. } => 0x476,
            Self::EndVelAccParams(_) => 0x478,
            Self::CollisionLevels { .. } => 0x47B,
            Self::GripperTeachParams(_) => 0x47E,
            Self::FirmwareChunk(_) => 0x4AF,
            Self::LeaderCommand(c) => c.id(),
        }
    }

    /// Encodes the message (used by the simulated arm and the tests).
    pub fn encode(&self) -> PResult<CanFrame> {
        self.check_plausible()?;
        let id = self.id();
        let mut d = [0u8; 8];
        match *self {
            Self::ArmStatus {
                control_mode,
                status,
                move_mode,
                teach_state,
                motion_not_reached,
                trajectory_point,
                error_code,
            } => {
                range(id, "teach_state", i64::from(teach_state), teach_state <= 7)?;
                d[0] = control_mode.to_u8();
                d[1] = status.to_u8();
                d[2] = move_mode.to_u8();
                d[3] = teach_state;
                d[4] = u8::from(motion_not_reached);
                d[5] = trajectory_point;
                put_u16(&mut d, 6, error_code);
            }
            Self::EndPoseXY { x_um: a, y_um: b }
            | Self::EndPoseZRx { z_um: a, rx_mdeg: b }
            | Self::EndPoseRyRz { ry_mdeg: a, rz_mdeg: b }
            | Self::Joint12 { j1_mdeg: a, j2_mdeg: b }
            | Self::Joint34 { j3_mdeg: a, j4_mdeg: b }
            | Self::Joint56 { j5_mdeg: a, j6_mdeg: b } => return Ok(pair(id, a, b)),
            Self::Gripper { stroke_um, effort_mnm, status_bits } => {
                put_i32(&mut d, 0, stroke_um);
                d[4..6].copy_from_slice(&effort_mnm.to_be_bytes());
                d[6] = status_bits;
            }
            Self::HighSpeed { motor, speed_mrad_s, current_ma, position_mrad } => {
                range(id, "motor", i64::from(motor), (1..=6).contains(&motor))?;
                d[0..2].copy_from_slice(&speed_mrad_s.to_be_bytes());
                d[2..4].copy_from_slice(&current_ma.to_be_bytes());
                put_i32(&mut d, 4, position_mrad);
            }
            Self::LowSpeed { motor, voltage_dv, driver_temp_c, motor_temp_c, status_bits, bus_current_ma } => {
                range(id, "motor", i64::from(motor), (1..=6).contains(&motor))?;
                put_u16(&mut d, 0, voltage_dv);
                d[2..4].copy_from_slice(&driver_temp_c.to_be_bytes());
                d[4] = motor_temp_c.to_be_bytes()[0];
                d[5] = status_bits;
                put_u16(&mut d, 6, bus_current_ma);
            }
            Self::MotorLimits { motor, max_angle_ddeg, min_angle_ddeg, max_speed_raw } => {
                range(id, "motor", i64::from(motor), (1..=6).contains(&motor))?;
                d[0] = motor;
                d[1..3].copy_from_slice(&max_angle_ddeg.to_be_bytes());
                d[3..5].copy_from_slice(&min_angle_ddeg.to_be_bytes());
                put_u16(&mut d, 5, max_speed_raw);
            }
            Self::MotorMaxAccel { motor, max_accel_raw } => {
                range(id, "motor", i64::from(motor), (1..=6).contains(&motor))?;
                d[0] = motor;
                put_u16(&mut d, 1, max_accel_raw);
            }
            Self::SetAck { instruction_index, zero_set_ok } => {
                d[0] = instruction_index;
                d[1] = zero_set_ok;
            }
            Self::EndVelAccParams(e) => d = end_vel_acc_bytes(&e),
            Self::CollisionLevels { levels } => {
                for (slot, level) in d.iter_mut().zip(levels) {
                    range(id, "collision_level", i64::from(level), level <= MAX_COLLISION_LEVEL)?;
                    *slot = level;
                }
            }
            Self::GripperTeachParams(p) => {
                d[..3].copy_from_slice(&[p.teach_stroke_percent, p.max_stroke_mm, p.teach_friction])
            }
            Self::FirmwareChunk(bytes) => d = bytes,
            Self::LeaderCommand(c) => {
                return match c {
                    Command::MotionCtrl2 { .. }
                    | Command::Joint12 { .. }
                    | Command::Joint34 { .. }
                    | Command::Joint56 { .. }
                    | Command::Gripper { .. } => c.encode(),
                    _ => Err(ProtocolError::UnknownId { id }),
                };
            }
        }
        Ok(CanFrame::new(id, d))
    }

    /// Decodes an arm → host frame.
    pub fn decode(frame: &CanFrame) -> PResult<Self> {
        let id = frame.id;
        if frame.dlc != 8 {
            return Err(ProtocolError::WrongDlc { id, dlc: usize::from(frame.dlc) });
        }
        let d = &frame.data;
        let i16_at = |at: usize| get_u16(d, at) as i16;
        let msg = match id {
            0x2A1 => {
                let teach_state = d[3];
                range(id, "teach_state", i64::from(teach_state), teach_state <= 7)?;
                range(id, "motion_state", i64::from(d[4]), d[4] <= 1)?;
                Self::ArmStatus {
                    control_mode: FeedbackControlMode::from_u8(d[0], id, "control_mode")?,
                    status: ArmStatusCode::from_u8(d[1], id, "arm_status")?,
                    move_mode: MoveMode::from_u8(d[2], id, "move_mode")?,
                    teach_state,
                    motion_not_reached: d[4] == 1,
                    trajectory_point: d[5],
                    error_code: get_u16(d, 6),
                }
            }
            0x2A2 => Self::EndPoseXY { x_um: get_i32(d, 0), y_um: get_i32(d, 4) },
            0x2A3 => Self::EndPoseZRx { z_um: get_i32(d, 0), rx_mdeg: get_i32(d, 4) },
            0x2A4 => Self::EndPoseRyRz { ry_mdeg: get_i32(d, 0), rz_mdeg: get_i32(d, 4) },
            0x2A5 => Self::Joint12 { j1_mdeg: get_i32(d, 0), j2_mdeg: get_i32(d, 4) },
            0x2A6 => Self::Joint34 { j3_mdeg: get_i32(d, 0), j4_mdeg: get_i32(d, 4) },
            0x2A7 => Self::Joint56 { j5_mdeg: get_i32(d, 0), j6_mdeg: get_i32(d, 4) },
            0x2A8 => Self::Gripper { stroke_um: get_i32(d, 0), effort_mnm: i16_at(4), status_bits: d[6] },
            0x251..=0x256 => Self::HighSpeed {
                motor: (id - 0x250) as u8,
                speed_mrad_s: i16_at(0),
                current_ma: i16_at(2),
                position_mrad: get_i32(d, 4),
            },
            0x261..=0x266 => Self::LowSpeed {
                motor: (id - 0x260) as u8,
                voltage_dv: get_u16(d, 0),
                driver_temp_c: i16_at(2),
                motor_temp_c: i8::from_be_bytes([d[4]]),
                status_bits: d[5],
                bus_current_ma: get_u16(d, 6),
            },
            0x473 => {
                range(id, "motor", i64::from(d[0]), (1..=6).contains(&d[0]))?;
                Self::MotorLimits {
                    motor: d[0],
                    max_angle_ddeg: i16_at(1),
                    min_angle_ddeg: i16_at(3),
                    max_speed_raw: get_u16(d, 5),
                }
            }
            0x47C => {
                range(id, "motor", i64::from(d[0]), (1..=6).contains(&d[0]))?;
                Self::MotorMaxAccel { motor: d[0], max_accel_raw: get_u16(d, 1) }
            }
            0x476 => Self::SetAck { instruction_index: d[0], zero_set_ok: d[1] },
            0x478 => Self::EndVelAccParams(end_vel_acc_from(d)),
            0x47B => {
                let levels = [d[0], d[1], d[2], d[3], d[4], d[5]];
                for level in levels {
                    range(id, "collision_level", i64::from(level), level <= MAX_COLLISION_LEVEL)?;
                }
                Self::CollisionLevels { levels }
            }
            0x47E => Self::GripperTeachParams(GripperTeachParams {
                teach_stroke_percent: d[0],
                max_stroke_mm: d[1],
                teach_friction: d[2],
            }),
            0x4AF => Self::FirmwareChunk(*d),
            0x151 | 0x155 | 0x156 | 0x157 | 0x159 => Self::LeaderCommand(Command::decode(frame)?),
            _ => return Err(ProtocolError::UnknownId { id }),
        };
        msg.check_plausible()?;
        Ok(msg)
    }

    /// The SDK's abnormal-data filter (on by default; piper.md §5): joint values beyond ±3,000,000 mdeg,
    /// end-pose positions beyond ±1,000,000 um or angles beyond ±361,000 mdeg, and gripper strokes beyond
    /// ±150,000 um are implausible. The SDK silently drops such frames; here they are
    /// [`ProtocolError::OutOfRange`], both when decoding and when encoding.
    pub fn check_plausible(&self) -> PResult<()> {
        let id = self.id();
        let check = |field: &'static str, v: i32, limit: i32| {
            range(id, field, i64::from(v), v.unsigned_abs() <= limit.unsigned_abs())
        };
        const JOINT: i32 = 3_000_000;
        const POS: i32 = 1_000_000;
        const ANGLE: i32 = 361_000;
        match *self {
            Self::EndPoseXY { x_um, y_um } => check("x_um", x_um, POS).and(check("y_um", y_um, POS)),
            Self::EndPoseZRx { z_um, rx_mdeg } => check("z_um", z_um, POS).and(check("rx_mdeg", rx_mdeg, ANGLE)),
            Self::EndPoseRyRz { ry_mdeg, rz_mdeg } => {
                check("ry_mdeg", ry_mdeg, ANGLE).and(check("rz_mdeg", rz_mdeg, ANGLE))
            }
            Self::Joint12 { j1_mdeg: a, j2_mdeg: b }
            | Self::Joint34 { j3_mdeg: a, j4_mdeg: b }
            | Self::Joint56 { j5_mdeg: a, j6_mdeg: b } => {
                check("joint_mdeg", a, JOINT).and(check("joint_mdeg", b, JOINT))
            }
            Self::Gripper { stroke_um, .. } => check("stroke_um", stroke_um, 150_000),
            _ => Ok(()),
        }
    }
}

/// The SDK's derived driver "effort" (0.001 N·m) from a 0x251–0x256 current (0.001 A): current × 1.18125
/// for motors 1–3 and × 0.95844 for motors 4–6 (with firmware ≤ 1.8-2 the Q&A says J1–3 read 4× low).
pub fn driver_effort_mnm(motor: u8, current_ma: i16) -> f64 {
    let k = if motor <= 3 { 1.18125 } else { 0.95844 };
    f64::from(current_ma) * k
}

/// Extracts the firmware version from the concatenated 0x4AF reply payloads as the SDK does: the 8
/// characters starting at `S-V` (fewer if the reply is short), or `None` when there is no `S-V`.
pub fn firmware_version(reply: &[u8]) -> Option<String> {
    let start = reply.windows(3).position(|w| w == b"S-V")?;
    let end = (start + 8).min(reply.len());
    reply.get(start..end).map(|b| String::from_utf8_lossy(b).into_owned())
}

/// The three frames of a joint command (0x155, 0x156, 0x157, in that order) for joints in rad.
pub fn joint_command_frames(q_rad: &[f64; 6]) -> [CanFrame; 3] {
    let m = q_rad.map(rad_to_mdeg);
    [pair(0x155, m[0], m[1]), pair(0x156, m[2], m[3]), pair(0x157, m[4], m[5])]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hex(f: &CanFrame) -> String {
        f.to_string()
    }

    #[test]
    fn piper_md_examples() {
        let f = joint_command_frames(&[0.2, 0.2, -0.2, 0.3, -0.2, 0.5]);
        assert_eq!(f.map(|x| hex(&x)), ["155#00002CC300002CC3", "156#FFFFD33D00004325", "157#FFFFD33D00006FE8"]);
        let c = Command::Gripper { stroke_um: 0, effort_mnm: 1000, code: GripperCode::Enable, set_zero: false };
        assert_eq!(hex(&c.encode().expect("ok")), "159#0000000003E80100");
        let c = Command::MotorEnable { motor: MotorSelect::Seven, enable: true };
        assert_eq!(hex(&c.encode().expect("ok")), "471#0702000000000000");
        let m = MitCommand::from_si(6, -0.5, 0.0, 10.0, 0.8, 0.0).expect("in range");
        assert_eq!(hex(&Command::Mit(m).encode().expect("ok")), "15F#7AE07FF0519477F7");
        let f = CanFrame::new(0x2A1, [0x00, 0x01, 0x00, 0x00, 0x01, 0x07, 0x21, 0x04]);
        let Feedback::ArmStatus { status, error_code, trajectory_point, .. } = Feedback::decode(&f).expect("ok") else {
            panic!("wrong variant")
        };
        assert_eq!((status, error_code, trajectory_point), (ArmStatusCode::EmergencyStop, 0x2104, 7));
    }

    #[test]
    fn malformed_frames_are_typed_errors() {
        let short = CanFrame::from_parts(0x2A5, &[0; 4]).expect("frame");
        assert!(matches!(Feedback::decode(&short), Err(ProtocolError::WrongDlc { dlc: 4, .. })));
        assert!(matches!(Command::decode(&short), Err(ProtocolError::WrongDlc { .. })));
        assert!(matches!(Feedback::decode(&CanFrame::new(0x2AF, [0; 8])), Err(ProtocolError::UnknownId { .. })));
        assert!(matches!(Command::decode(&CanFrame::new(0x121, [0; 8])), Err(ProtocolError::UnknownId { .. })));
        let home = CanFrame::new(0x191, [1, 1, 0, 0, 0, 0, 0, 0]);
        assert!(matches!(Command::decode(&home), Err(ProtocolError::OutOfRange { field: "home_mode", .. })));
        let level = Command::CollisionLevelsSet { levels: [0, 1, 2, 9, 0, 0] };
        assert!(matches!(level.encode(), Err(ProtocolError::OutOfRange { field: "collision_level", value: 9, .. })));
        let levels = CanFrame::new(0x47B, [1, 2, 3, 4, 5, 9, 0, 0]);
        assert!(matches!(Feedback::decode(&levels), Err(ProtocolError::OutOfRange { field: "collision_level", .. })));
        let bad_mode = CanFrame::new(0x151, [2, 1, 100, 0, 0, 0, 0, 0]);
        assert!(matches!(Command::decode(&bad_mode), Err(ProtocolError::OutOfRange { field: "control_mode", .. })));
        let fast = CanFrame::new(0x151, [1, 1, 101, 0, 0, 0, 0, 0]);
        assert!(matches!(Command::decode(&fast), Err(ProtocolError::OutOfRange { field: "speed_percent", .. })));
        let status = CanFrame::new(0x2A1, [0, 0x10, 0, 0, 0, 0, 0, 0]);
        assert!(matches!(Feedback::decode(&status), Err(ProtocolError::OutOfRange { field: "arm_status", .. })));
        let mut mit = Command::Mit(MitCommand::from_si(1, 0.1, 0.0, 5.0, 0.1, 0.0).expect("ok")).encode().expect("ok");
        mit.data[7] ^= 1;
        assert!(matches!(Command::decode(&mit), Err(ProtocolError::BadChecksum { .. })));
        assert!(CanFrame::from_parts(0x800, &[]).is_err());
        assert!(CanFrame::from_parts(0x100, &[0; 9]).is_err());
        let effort = Command::Gripper { stroke_um: 0, effort_mnm: 5001, code: GripperCode::Enable, set_zero: false };
        assert!(effort.encode().is_err());
        assert!(MitCommand::from_si(1, 13.0, 0.0, 0.0, 0.0, 0.0).is_err());
        assert!(MitCommand::from_si(7, 0.0, 0.0, 0.0, 0.0, 0.0).is_err());
        assert!(MitCommand::from_si(1, f64::NAN, 0.0, 0.0, 0.0, 0.0).is_err());
    }

    #[test]
    fn firmware_reply_is_parsed_like_the_sdk() {
        assert_eq!(firmware_version(b"\x00\x00S-V1.6-3\x00\x00").as_deref(), Some("S-V1.6-3"));
        assert_eq!(firmware_version(b"garbage"), None);
    }
}
