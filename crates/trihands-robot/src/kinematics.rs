//! URDF serial-chain kinematics: forward kinematics, the geometric Jacobian, the gripper fingers and the
//! Piper presets with their explicit joint-zero convention.
//!
//! Conventions:
//! * Joint values are the **firmware's joint values** (what feedback 0x2A5–0x2A7 reports and 0x155–0x157
//!   takes), in rad, ordered J1…J6. Poses are `b_from_a` ([`Pose`]); `base_from_flange` is the pose of
//!   `link6` (the flange, = SDK DH frame 6) in `base_link`, `base_from_tcp = base_from_flange · flange_from_tcp`.
//! * URDF origins use `rpy` with R = Rz(y)·Ry(p)·Rx(r), which is the same convention as the Piper's
//!   end-pose Euler angles, so [`rotation_from_piper_euler`] builds both.
//! * The Jacobian is the geometric Jacobian of the TCP point in base-aligned axes: rows `vx, vy, vz`
//!   (linear velocity of the TCP origin) then `wx, wy, wz` (angular velocity), one column per joint.

use std::collections::HashMap;
use std::path::Path;

use nalgebra::{Matrix6, Translation3, Unit, UnitQuaternion, Vector3};
use trihands_geometry::Pose;
use trihands_geometry::rotation::rotation_from_piper_euler;

use crate::error::{Result, RobotError};

/// Degrees of freedom of the Piper arm (and of every chain this module builds).
pub const DOF: usize = 6;

/// A joint vector J1…J6 in rad (firmware joint values).
pub type Joints = [f64; DOF];

/// The type of a movable joint.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointKind {
    /// Rotation about the axis (URDF `revolute` or `continuous`), value in rad.
    Revolute,
    /// Translation along the axis (URDF `prismatic`), value in m.
    Prismatic,
}

/// Position and velocity limits of one joint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointLimit {
    /// Lower position limit (rad or m).
    pub lower: f64,
    /// Upper position limit (rad or m).
    pub upper: f64,
    /// Maximum speed (rad/s or m/s); URDF `velocity`.
    pub velocity: f64,
}

impl JointLimit {
    /// Whether `value` lies within `[lower, upper]`.
    pub fn contains(&self, value: f64) -> bool {
        value >= self.lower && value <= self.upper
    }

    /// `value` clamped into `[lower, upper]`.
    pub fn clamp(&self, value: f64) -> f64 {
        value.max(self.lower).min(self.upper)
    }
}

/// One movable joint of a serial chain.
#[derive(Debug, Clone)]
pub struct ChainJoint {
    /// URDF joint name.
    pub name: String,
    /// Pose of this joint's frame (before its motion) in the previous movable joint's frame (after its
    /// motion), or in the base link for the first joint; fixed joints in between are folded in.
    pub parent_from_joint: Pose,
    /// Unit axis in the joint frame.
    pub axis: Unit<Vector3<f64>>,
    /// Revolute or prismatic.
    pub kind: JointKind,
    /// Limits from the URDF (or an override, see [`SerialChain::set_limits`]).
    pub limit: JointLimit,
}

impl ChainJoint {
    fn motion(&self, value: f64) -> Pose {
        match self.kind {
            JointKind::Revolute => {
                Pose::from_parts(Translation3::identity(), UnitQuaternion::from_axis_angle(&self.axis, value))
            }
            JointKind::Prismatic => {
                Pose::from_parts(Translation3::from(self.axis.into_inner() * value), UnitQuaternion::identity())
            }
        }
    }
}

/// A 6-joint serial chain from `base_link` to a tip link, built from a URDF.
#[derive(Debug, Clone)]
pub struct SerialChain {
    base_link: String,
    tip_link: String,
    joints: Vec<ChainJoint>,
    last_from_tip: Pose,
}

fn urdf_origin(origin: &urdf_rs::Pose) -> Pose {
    let [x, y, z] = origin.xyz.0;
    let [r, p, yaw] = origin.rpy.0;
    let rot = UnitQuaternion::from_rotation_matrix(&rotation_from_piper_euler(r, p, yaw));
    Pose::from_parts(Translation3::new(x, y, z), rot)
}

fn movable_kind(t: &urdf_rs::JointType) -> Option<JointKind> {
    match t {
        urdf_rs::JointType::Revolute | urdf_rs::JointType::Continuous => Some(JointKind::Revolute),
        urdf_rs::JointType::Prismatic => Some(JointKind::Prismatic),
        _ => None,
    }
}

fn unit_axis(joint: &urdf_rs::Joint) -> Result<Unit<Vector3<f64>>> {
    let [x, y, z] = joint.axis.xyz.0;
    Unit::try_new(Vector3::new(x, y, z), 1e-12)
        .ok_or_else(|| RobotError::Chain(format!("joint {} has a zero axis", joint.name)))
}

fn urdf_limit(joint: &urdf_rs::Joint) -> JointLimit {
    if joint.joint_type == urdf_rs::JointType::Continuous {
        return JointLimit { lower: f64::NEG_INFINITY, upper: f64::INFINITY, velocity: joint.limit.velocity };
    }
    JointLimit { lower: joint.limit.lower, upper: joint.limit.upper, velocity: joint.limit.velocity }
}

/// Joints of `robot` on the path from `from` down to `to` (parent → child order), or `None` when `to` is
/// not below `from`.
fn path_between<'r>(robot: &'r urdf_rs::Robot, from: &str, to: &str) -> Option<Vec<&'r urdf_rs::Joint>> {
    let by_child: HashMap<&str, &urdf_rs::Joint> = robot.joints.iter().map(|j| (j.child.link.as_str(), j)).collect();
    let mut path = Vec::new();
    let mut link = to;
    while link != from {
        let joint = by_child.get(link)?;
        path.push(*joint);
        link = joint.parent.link.as_str();
        if path.len() > robot.joints.len() {
            return None;
        }
    }
    path.reverse();
    Some(path)
}

impl SerialChain {
    /// Builds the chain `base_link → … → tip_link` of `robot`; it must have exactly [`DOF`] movable joints.
    pub fn from_urdf(robot: &urdf_rs::Robot, base_link: &str, tip_link: &str) -> Result<Self> {
        let path = path_between(robot, base_link, tip_link)
            .ok_or_else(|| RobotError::Chain(format!("no joint path from {base_link} to {tip_link}")))?;
        let mut joints = Vec::with_capacity(DOF);
        let mut pending = Pose::identity();
        for joint in path {
            let origin = pending * urdf_origin(&joint.origin);
            match movable_kind(&joint.joint_type) {
                Some(kind) => {
                    joints.push(ChainJoint {
                        name: joint.name.clone(),
                        parent_from_joint: origin,
                        axis: unit_axis(joint)?,
                        kind,
                        limit: urdf_limit(joint),
                    });
                    pending = Pose::identity();
                }
                None if joint.joint_type == urdf_rs::JointType::Fixed => pending = origin,
                None => {
                    return Err(RobotError::Chain(format!(
                        "joint {} has unsupported type {:?}",
                        joint.name, joint.joint_type
                    )));
                }
            }
        }
        if joints.len() != DOF {
            return Err(RobotError::Chain(format!(
                "{base_link} → {tip_link} has {} movable joints, expected {DOF}",
                joints.len()
            )));
        }
        Ok(Self { base_link: base_link.to_owned(), tip_link: tip_link.to_owned(), joints, last_from_tip: pending })
    }

    /// The base link name.
    pub fn base_link(&self) -> &str {
        &self.base_link
    }

    /// The tip (flange) link name.
    pub fn tip_link(&self) -> &str {
        &self.tip_link
    }

    /// The movable joints, J1 first.
    pub fn joints(&self) -> &[ChainJoint] {
        &self.joints
    }

    /// Joint limits, J1 first.
    pub fn limits(&self) -> [JointLimit; DOF] {
        std::array::from_fn(|i| {
            self.joints.get(i).map_or(JointLimit { lower: 0.0, upper: 0.0, velocity: 0.0 }, |j| j.limit)
        })
    }

    /// Replaces the joint limits (J1 first).
    pub fn set_limits(&mut self, limits: &[JointLimit; DOF]) {
        for (joint, limit) in self.joints.iter_mut().zip(limits) {
            joint.limit = *limit;
        }
    }

    /// Pose of the tip link in the base link.
    pub fn base_from_tip(&self, q: &Joints) -> Pose {
        let mut pose = Pose::identity();
        for (joint, value) in self.joints.iter().zip(q) {
            pose = pose * joint.parent_from_joint * joint.motion(*value);
        }
        pose * self.last_from_tip
    }

    /// Pose of `base_from_tip · tip_from_point` together with the geometric Jacobian of that point
    /// (rows vx, vy, vz, wx, wy, wz in base axes).
    pub fn pose_and_jacobian(&self, q: &Joints, tip_from_point: &Pose) -> (Pose, Matrix6<f64>) {
        let mut pose = Pose::identity();
        let mut axes = [Vector3::zeros(); DOF];
        let mut origins = [Vector3::zeros(); DOF];
        for (i, (joint, value)) in self.joints.iter().zip(q).enumerate() {
            pose *= joint.parent_from_joint;
            if let (Some(a), Some(o)) = (axes.get_mut(i), origins.get_mut(i)) {
                *a = pose.rotation * joint.axis.into_inner();
                *o = pose.translation.vector;
            }
            pose *= joint.motion(*value);
        }
        let point = pose * self.last_from_tip * tip_from_point;
        let p = point.translation.vector;
        let mut jac = Matrix6::zeros();
        for (i, joint) in self.joints.iter().enumerate() {
            let (Some(z), Some(o)) = (axes.get(i), origins.get(i)) else { continue };
            let (lin, ang) = match joint.kind {
                JointKind::Revolute => (z.cross(&(p - o)), *z),
                JointKind::Prismatic => (*z, Vector3::zeros()),
            };
            jac.fixed_view_mut::<3, 1>(0, i).copy_from(&lin);
            jac.fixed_view_mut::<3, 1>(3, i).copy_from(&ang);
        }
        (point, jac)
    }
}

/// One gripper finger: a prismatic joint hanging (through fixed joints only) off the flange.
#[derive(Debug, Clone)]
pub struct Finger {
    /// URDF joint name.
    pub name: String,
    /// Pose of the finger joint frame (before motion) in the flange frame.
    pub flange_from_joint: Pose,
    /// Unit axis in the joint frame.
    pub axis: Unit<Vector3<f64>>,
    /// Travel limits (m).
    pub limit: JointLimit,
    /// +1 when the finger opens with positive joint values, −1 when with negative ones.
    pub opening_sign: f64,
}

/// The parallel gripper: its fingers and the mapping from the SDK stroke (total opening) to finger joints.
///
/// The SDK stroke (0x159 / 0x2A8) is the **total** opening between the fingers; each finger moves half
/// of it, in its opening direction (piper.md §7.5).
#[derive(Debug, Clone)]
pub struct GripperModel {
    /// The fingers, in URDF order.
    pub fingers: Vec<Finger>,
}

impl GripperModel {
    /// Collects every prismatic joint whose parent link hangs off `flange_link` through fixed joints.
    pub fn from_urdf(robot: &urdf_rs::Robot, flange_link: &str) -> Result<Self> {
        let mut fingers = Vec::new();
        for joint in &robot.joints {
            if joint.joint_type != urdf_rs::JointType::Prismatic {
                continue;
            }
            let Some(path) = path_between(robot, flange_link, &joint.parent.link) else { continue };
            if path.iter().any(|j| j.joint_type != urdf_rs::JointType::Fixed) {
                continue;
            }
            let fixed = path.iter().fold(Pose::identity(), |acc, j| acc * urdf_origin(&j.origin));
            let limit = urdf_limit(joint);
            fingers.push(Finger {
                name: joint.name.clone(),
                flange_from_joint: fixed * urdf_origin(&joint.origin),
                axis: unit_axis(joint)?,
                limit,
                opening_sign: if limit.upper > 0.0 { 1.0 } else { -1.0 },
            });
        }
        if fingers.is_empty() {
            return Err(RobotError::Chain(format!("no prismatic finger joints below {flange_link}")));
        }
        Ok(Self { fingers })
    }

    /// The largest total opening the finger limits allow (m).
    pub fn max_stroke_m(&self) -> f64 {
        self.fingers
            .iter()
            .map(|f| 2.0 * if f.opening_sign > 0.0 { f.limit.upper } else { -f.limit.lower })
            .fold(f64::INFINITY, f64::min)
    }

    /// Finger joint values (m) for a total opening `stroke_m`, clamped to the finger limits.
    pub fn finger_values(&self, stroke_m: f64) -> Vec<f64> {
        self.fingers.iter().map(|f| f.limit.clamp(f.opening_sign * stroke_m / 2.0)).collect()
    }

    /// Poses of the finger links in the flange frame for a total opening `stroke_m`.
    pub fn flange_from_fingers(&self, stroke_m: f64) -> Vec<Pose> {
        self.fingers
            .iter()
            .zip(self.finger_values(stroke_m))
            .map(|(f, v)| {
                f.flange_from_joint
                    * Pose::from_parts(Translation3::from(f.axis.into_inner() * v), UnitQuaternion::identity())
            })
            .collect()
    }
}

/// Which joint-zero convention the arm's firmware uses (piper.md §7.1, §7.4).
///
/// Firmware S-V1.6-3 moved the zero of J2 and J3 by 2°: the same joint values give flange positions up
/// to ~10 mm apart. The model must match the firmware, so this is always chosen explicitly (or derived
/// from the version string the arm reports, [`ZeroConvention::for_firmware`]); nothing defaults to one.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ZeroConvention {
    /// Firmware older than S-V1.6-3 (SDK `dh_is_offset = 0`): URDF "B" (Piper_ros_moveit, humble).
    Legacy,
    /// Firmware S-V1.6-3 and later (SDK `dh_is_offset = 1`): URDF "C" (Piper_ros @ 0b420a5).
    V1_6_3,
}

impl ZeroConvention {
    /// The convention of a firmware version string such as `S-V1.6-3` (leading/trailing junk around the
    /// `S-V` token is tolerated, as the 0x4AF reply is padded).
    pub fn for_firmware(version: &str) -> Result<Self> {
        let bad = || RobotError::Firmware(version.to_owned());
        let start = version.find("S-V").ok_or_else(bad)?;
        let rest = version.get(start + 3..).ok_or_else(bad)?;
        let digits = |s: &str| -> Option<u32> {
            let end = s.find(|c: char| !c.is_ascii_digit()).unwrap_or(s.len());
            s.get(..end).and_then(|d| d.parse().ok())
        };
        let major = digits(rest).ok_or_else(bad)?;
        let after_major = rest.split_once('.').ok_or_else(bad)?.1;
        let minor = digits(after_major).ok_or_else(bad)?;
        let patch = after_major.split_once('-').and_then(|(_, p)| digits(p)).ok_or_else(bad)?;
        Ok(if (major, minor, patch) >= (1, 6, 3) { Self::V1_6_3 } else { Self::Legacy })
    }
}

/// URDF "B" (legacy zero, with gripper), embedded from `fixtures/robot/urdf/`.
pub const URDF_LEGACY: &str = include_str!(concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../fixtures/robot/urdf/piper_ros_moveit_humble/piper_description.urdf"
));

/// URDF "C" (S-V1.6-3 zero, arm only), embedded from `fixtures/robot/urdf/`.
pub const URDF_V1_6_3: &str = include_str!(concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../fixtures/robot/urdf/piper_ros_0b420a5/piper_no_gripper_description.xacro"
));

/// The piper_sdk joint clamp limits (piper.md §5), rad, with the URDF's 5 rad/s (J6: 3 rad/s) speeds.
///
/// The Piper presets use these instead of the URDF limits because URDF B's J1 upper limit 2.168 is a
/// typo for 2.618; both URDFs otherwise agree with them to the 4th decimal.
#[allow(clippy::approx_constant)] // 3.14 is the SDK's own (rounded) J2 limit, not π.
pub const SDK_JOINT_LIMITS: [JointLimit; DOF] = [
    JointLimit { lower: -2.6179, upper: 2.6179, velocity: 5.0 },
    JointLimit { lower: 0.0, upper: 3.14, velocity: 5.0 },
    JointLimit { lower: -2.967, upper: 0.0, velocity: 5.0 },
    JointLimit { lower: -1.745, upper: 1.745, velocity: 5.0 },
    JointLimit { lower: -1.22, upper: 1.22, velocity: 5.0 },
    JointLimit { lower: -2.09439, upper: 2.09439, velocity: 3.0 },
];

/// Default TCP: 0.1358 m along the flange z axis, the finger joint origins of URDF B/C (the point
/// between the fingertip pads' mounting frames). Change it with [`ArmModel::with_flange_from_tcp`].
pub const DEFAULT_TCP_OFFSET_M: f64 = 0.1358;

/// A rest/home configuration inside the limits (Menagerie's `home` keyframe), a good IK warm start.
pub const HOME: Joints = [0.0, 1.57, -1.3485, 0.0, 0.0, 0.0];

/// A ready pose away from the wrist singularity (J5 = 0.5 rad instead of HOME's 0, where J4 and J6
/// align): where the simulated arm starts and the demo replay is centred.
pub const READY: Joints = [0.0, 1.57, -1.3485, 0.0, 0.5, 0.0];

/// An arm: the `base_link → link6` chain, an optional gripper and a TCP offset.
#[derive(Debug, Clone)]
pub struct ArmModel {
    chain: SerialChain,
    gripper: Option<GripperModel>,
    flange_from_tcp: Pose,
    zero: Option<ZeroConvention>,
}

/// Deepest element nesting accepted in a URDF (real ones nest about 4 deep); the XML parser recurses.
pub const MAX_URDF_NESTING: usize = 64;
/// Largest URDF file read.
pub const MAX_URDF_BYTES: u64 = 64 << 20;

/// The deepest element nesting of an XML text, counted without parsing (comments, processing
/// instructions, declarations and CDATA skipped; quoted attribute values may hold `>`), or `None` once it
/// passes `limit`.
fn xml_nesting(text: &str, limit: usize) -> Option<usize> {
    let b = text.as_bytes();
    let (mut i, mut depth, mut deepest) = (0, 0usize, 0usize);
    let skip_to = |from: usize, end: &[u8]| {
        b[from..].windows(end.len()).position(|w| w == end).map_or(b.len(), |k| from + k + end.len())
    };
    while i < b.len() {
        if b[i] != b'<' {
            i += 1;
            continue;
        }
        let rest = &b[i..];
        if rest.starts_with(b"<!--") {
            i = skip_to(i + 4, b"-->");
        } else if rest.starts_with(b"<![CDATA[") {
            i = skip_to(i + 9, b"]]>");
        } else if rest.starts_with(b"<?") {
            i = skip_to(i + 2, b"?>");
        } else if rest.starts_with(b"<!") {
            i = skip_to(i + 2, b">");
        } else {
            let closing = rest.get(1) == Some(&b'/');
            let mut j = i + 1;
            let mut quote = None;
            while j < b.len() {
                match (quote, b[j]) {
                    (None, q @ (b'"' | b'\'')) => quote = Some(q),
                    (Some(q), c) if c == q => quote = None,
                    (None, b'>') => break,
                    _ => {}
                }
                j += 1;
            }
            let self_closing = j > i && b.get(j - 1) == Some(&b'/');
            if closing {
                depth = depth.saturating_sub(1);
            } else if !self_closing {
                depth += 1;
                deepest = deepest.max(depth);
                if deepest > limit {
                    return None;
                }
            }
            i = j + 1;
        }
    }
    Some(deepest)
}

fn parse_urdf(text: &str, origin: &Path) -> Result<urdf_rs::Robot> {
    let err = |message: String| RobotError::Urdf { path: origin.to_path_buf(), message };
    if xml_nesting(text, MAX_URDF_NESTING).is_none() {
        return Err(err(format!("elements nested deeper than {MAX_URDF_NESTING}")));
    }
    urdf_rs::read_from_string(text).map_err(|e| err(e.to_string()))
}

impl ArmModel {
    /// The Piper for the given firmware joint-zero convention, from the embedded URDFs, with the SDK joint
    /// limits and the default TCP. URDF C has no gripper; B's fingers are attached to its link6 (both
    /// share the link6 frame convention).
    pub fn piper(zero: ZeroConvention) -> Result<Self> {
        let legacy = parse_urdf(URDF_LEGACY, Path::new("<embedded URDF B>"))?;
        let gripper = GripperModel::from_urdf(&legacy, "link6")?;
        let mut chain = match zero {
            ZeroConvention::Legacy => SerialChain::from_urdf(&legacy, "base_link", "link6")?,
            ZeroConvention::V1_6_3 => {
                let c = parse_urdf(URDF_V1_6_3, Path::new("<embedded URDF C>"))?;
                SerialChain::from_urdf(&c, "base_link", "link6")?
            }
        };
        chain.set_limits(&SDK_JOINT_LIMITS);
        Ok(Self {
            chain,
            gripper: Some(gripper),
            flange_from_tcp: Pose::translation(0.0, 0.0, DEFAULT_TCP_OFFSET_M),
            zero: Some(zero),
        })
    }

    /// Any 6-joint arm from a URDF file, with the file's own limits, no TCP offset, and no declared
    /// joint-zero convention.
    pub fn from_urdf_file(path: &Path, base_link: &str, flange_link: &str) -> Result<Self> {
        let meta = std::fs::metadata(path).map_err(|source| RobotError::Io { path: path.to_path_buf(), source })?;
        if meta.len() > MAX_URDF_BYTES {
            return Err(RobotError::Urdf {
                path: path.to_path_buf(),
                message: format!("{} bytes, more than the {MAX_URDF_BYTES} a URDF may have", meta.len()),
            });
        }
        let text =
            std::fs::read_to_string(path).map_err(|source| RobotError::Io { path: path.to_path_buf(), source })?;
        let robot = parse_urdf(&text, path)?;
        let chain = SerialChain::from_urdf(&robot, base_link, flange_link)?;
        let gripper = GripperModel::from_urdf(&robot, flange_link).ok();
        Ok(Self { chain, gripper, flange_from_tcp: Pose::identity(), zero: None })
    }

    /// The same model with a different TCP (pose of the TCP in the flange frame).
    pub fn with_flange_from_tcp(mut self, flange_from_tcp: Pose) -> Self {
        self.flange_from_tcp = flange_from_tcp;
        self
    }

    /// The same model with different joint limits.
    pub fn with_limits(mut self, limits: &[JointLimit; DOF]) -> Self {
        self.chain.set_limits(limits);
        self
    }

    /// The serial chain.
    pub fn chain(&self) -> &SerialChain {
        &self.chain
    }

    /// The gripper, when the model has one.
    pub fn gripper(&self) -> Option<&GripperModel> {
        self.gripper.as_ref()
    }

    /// The TCP pose in the flange frame.
    pub fn flange_from_tcp(&self) -> &Pose {
        &self.flange_from_tcp
    }

    /// The firmware joint-zero convention this model was built for (`None` for a custom URDF).
    pub fn zero_convention(&self) -> Option<ZeroConvention> {
        self.zero
    }

    /// Joint limits, J1 first.
    pub fn limits(&self) -> [JointLimit; DOF] {
        self.chain.limits()
    }

    /// Whether every joint is within its limits.
    pub fn within_limits(&self, q: &Joints) -> bool {
        self.chain.joints().iter().zip(q).all(|(j, v)| j.limit.contains(*v))
    }

    /// `q` clamped into the joint limits.
    pub fn clamp(&self, q: &Joints) -> Joints {
        let limits = self.limits();
        std::array::from_fn(|i| limits.get(i).zip(q.get(i)).map_or(0.0, |(l, v)| l.clamp(*v)))
    }

    /// Pose of the flange (`link6`) in `base_link`.
    pub fn base_from_flange(&self, q: &Joints) -> Pose {
        self.chain.base_from_tip(q)
    }

    /// Pose of the TCP in `base_link`.
    pub fn base_from_tcp(&self, q: &Joints) -> Pose {
        self.chain.base_from_tip(q) * self.flange_from_tcp
    }

    /// TCP pose and its geometric Jacobian (rows vx, vy, vz, wx, wy, wz in base axes).
    pub fn tcp_jacobian(&self, q: &Joints) -> (Pose, Matrix6<f64>) {
        self.chain.pose_and_jacobian(q, &self.flange_from_tcp)
    }

    /// Flange pose and its geometric Jacobian.
    pub fn flange_jacobian(&self, q: &Joints) -> (Pose, Matrix6<f64>) {
        self.chain.pose_and_jacobian(q, &Pose::identity())
    }
}

/// Checks that a joint vector is finite.
pub fn check_finite(q: &Joints) -> Result<()> {
    if q.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(RobotError::InvalidInput(format!("joint vector {q:?} is not finite")))
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn xml_nesting_is_counted_without_parsing() {
        assert_eq!(
            super::xml_nesting("<?xml version=\"1.0\"?><robot a='>'><link/><!-- <x> --><j><o/></j></robot>", 64),
            Some(2)
        );
        let deep = format!("<robot>{}{}</robot>", "<a>".repeat(100), "</a>".repeat(100));
        assert_eq!(super::xml_nesting(&deep, 64), None);
        let err = super::parse_urdf(&deep, std::path::Path::new("deep.urdf")).unwrap_err();
        assert!(err.to_string().contains("nested deeper"), "{err}");
    }

    use super::*;

    #[test]
    fn firmware_strings_map_to_conventions() {
        assert_eq!(ZeroConvention::for_firmware("S-V1.6-3").ok(), Some(ZeroConvention::V1_6_3));
        assert_eq!(ZeroConvention::for_firmware("xxS-V1.8-1\0").ok(), Some(ZeroConvention::V1_6_3));
        assert_eq!(ZeroConvention::for_firmware("S-V1.6-2").ok(), Some(ZeroConvention::Legacy));
        assert_eq!(ZeroConvention::for_firmware("S-V1.5-8").ok(), Some(ZeroConvention::Legacy));
        assert!(ZeroConvention::for_firmware("V1.6").is_err());
        assert!(ZeroConvention::for_firmware("S-V1").is_err());
    }

    #[test]
    fn piper_models_load_with_gripper() {
        for zero in [ZeroConvention::Legacy, ZeroConvention::V1_6_3] {
            let arm = ArmModel::piper(zero).expect("embedded URDF");
            assert_eq!(arm.chain().joints().len(), DOF);
            let g = arm.gripper().expect("gripper");
            assert_eq!(g.fingers.len(), 2);
            assert!((g.max_stroke_m() - 0.07).abs() < 1e-12);
            let v = g.finger_values(0.05);
            assert!((v[0] - 0.025).abs() < 1e-12 && (v[1] + 0.025).abs() < 1e-12, "{v:?}");
            assert!((arm.limits()[0].upper - 2.6179).abs() < 1e-12);
        }
    }

    #[test]
    fn zero_conventions_differ_by_millimetres() {
        let a = ArmModel::piper(ZeroConvention::Legacy).expect("B");
        let c = ArmModel::piper(ZeroConvention::V1_6_3).expect("C");
        let q = [0.0; DOF];
        let d = (a.base_from_flange(&q).translation.vector - c.base_from_flange(&q).translation.vector).norm();
        assert!(d > 1e-3 && d < 0.02, "{d}");
        // piper.md §7.1: zero-joint flange ≈ (54.953, 0, 203.387) mm for the legacy zero (URDF B ≈ DH ± 0.1 mm).
        let t = a.base_from_flange(&q).translation.vector * 1000.0;
        assert!((t - Vector3::new(54.953, 0.0, 203.387)).norm() < 0.2, "{t}");
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let arm = ArmModel::piper(ZeroConvention::V1_6_3).expect("C");
        let q = [0.3, 1.2, -1.0, 0.4, -0.5, 0.7];
        let (pose, jac) = arm.tcp_jacobian(&q);
        let h = 1e-6;
        for i in 0..DOF {
            let mut qp = q;
            qp[i] += h;
            let p2 = arm.base_from_tcp(&qp);
            let dv = (p2.translation.vector - pose.translation.vector) / h;
            let dw = (p2.rotation * pose.rotation.inverse()).scaled_axis() / h;
            for r in 0..3 {
                assert!((jac[(r, i)] - dv[r]).abs() < 1e-5, "v {r} {i}");
                assert!((jac[(r + 3, i)] - dw[r]).abs() < 1e-5, "w {r} {i}");
            }
        }
    }

    #[test]
    fn bad_chains_are_errors() {
        let robot = parse_urdf(URDF_LEGACY, Path::new("x")).expect("parse");
        assert!(SerialChain::from_urdf(&robot, "base_link", "nope").is_err());
        assert!(SerialChain::from_urdf(&robot, "base_link", "link3").is_err());
        assert!(parse_urdf("<robot><joint></robot>", Path::new("x")).is_err());
    }
}
