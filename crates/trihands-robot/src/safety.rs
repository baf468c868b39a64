//! The safety envelope every command passes before it reaches the bus, and the reasons it refuses one.

use nalgebra::Vector3;
use trihands_geometry::Pose;

use crate::collision::{CollisionPair, CollisionSpec, QueryError};
use crate::kinematics::{DOF, JointLimit, Joints, SDK_JOINT_LIMITS};

/// Why a command (or a whole action chunk) was refused. Nothing of a refused chunk is sent.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SafetyViolation {
    /// A pose or joint value is NaN/infinite.
    #[error("step {step}: non-finite value")]
    NotFinite {
        /// Step index in the chunk.
        step: usize,
    },
    /// The chunk is empty.
    #[error("empty action chunk")]
    EmptyChunk,
    /// IK found no solution within tolerance.
    #[error("step {step}: TCP pose unreachable (residual {position_error_m:.2e} m, {orientation_error_rad:.2e} rad)")]
    Unreachable {
        /// Step index.
        step: usize,
        /// Remaining position error (m).
        position_error_m: f64,
        /// Remaining orientation error (rad).
        orientation_error_rad: f64,
    },
    /// A joint target is outside the envelope's joint limits.
    #[error("step {step}: joint {joint} = {value_rad:.4} rad outside [{lower:.4}, {upper:.4}]")]
    JointLimit {
        /// Step index.
        step: usize,
        /// Joint 1–6.
        joint: usize,
        /// The target (rad).
        value_rad: f64,
        /// Lower limit (rad).
        lower: f64,
        /// Upper limit (rad).
        upper: f64,
    },
    /// Reaching a joint target would need more than the allowed joint speed.
    #[error("step {step}: joint {joint} needs {rad_s:.3} rad/s (limit {limit_rad_s:.3})")]
    JointVelocity {
        /// Step index.
        step: usize,
        /// Joint 1–6.
        joint: usize,
        /// Required speed (rad/s).
        rad_s: f64,
        /// Allowed speed (rad/s).
        limit_rad_s: f64,
    },
    /// The TCP target leaves the workspace box.
    #[error("step {step}: TCP at {position_m:?} m is outside the workspace box")]
    Workspace {
        /// Step index.
        step: usize,
        /// TCP position in the base frame (m).
        position_m: [f64; 3],
    },
    /// The TCP moves too far in one policy step.
    #[error(
        "step {step}: TCP jumps {metres:.4} m / {radians:.4} rad in one step (limits {limit_m} m, {limit_rad} rad)"
    )]
    TcpJump {
        /// Step index.
        step: usize,
        /// Translation of the jump (m).
        metres: f64,
        /// Rotation of the jump (rad).
        radians: f64,
        /// Allowed translation (m).
        limit_m: f64,
        /// Allowed rotation (rad).
        limit_rad: f64,
    },
    /// No (fresh) joint feedback to start from.
    #[error("no fresh joint feedback to plan from")]
    NoFeedback,
    /// The joint-space segment into this step brings two bodies of the arm, or a body and an obstacle,
    /// closer than the collision margin, or a moving pair within the margin plus the checker's tolerance
    /// ([`crate::collision`]).
    #[error("{0}")]
    Collision(Box<CollisionRefusal>),
    /// parry could not measure a pair's distance on the segment into this step, so it is not proven free.
    #[error("step {step}: {error}")]
    CollisionQuery {
        /// Step index.
        step: usize,
        /// The failed query.
        error: QueryError,
    },
}

/// Limits checked before anything is sent.
#[derive(Debug, Clone, PartialEq)]
pub struct SafetyEnvelope {
    /// Joint position limits (rad); their `velocity` is not used, see `max_joint_speed_rad_s`.
    pub joint_limits: [JointLimit; DOF],
    /// Maximum joint speed (rad/s).
    pub max_joint_speed_rad_s: [f64; DOF],
    /// Workspace box minimum corner, TCP in the base frame (m).
    pub workspace_min_m: [f64; 3],
    /// Workspace box maximum corner (m).
    pub workspace_max_m: [f64; 3],
    /// Largest TCP translation per policy step (m).
    pub max_tcp_step_m: f64,
    /// Largest TCP rotation per policy step (rad).
    pub max_tcp_step_rad: f64,
    /// IK residual accepted as reached (m).
    pub ik_position_tolerance_m: f64,
    /// IK residual accepted as reached (rad).
    pub ik_orientation_tolerance_rad: f64,
    /// Self-collision and obstacle checking of every joint-space segment between planned steps
    /// ([`crate::collision`]); `None` (the default) turns it off, [`SafetyEnvelope::with_collision`] on.
    pub collision: Option<CollisionSpec>,
}

impl Default for SafetyEnvelope {
    /// The SDK joint limits, half the URDF joint speeds (2.5 rad/s, J6 1.5 rad/s), a box in front of
    /// the arm (x 0.05–0.65 m, y ±0.5 m, z 0.02–0.7 m), 3 cm / 0.3 rad per 30 Hz step (0.9 m/s), and the
    /// IK acceptance tolerances 0.1 mm / 0.001 rad. No collision checking: it is opt-in
    /// ([`SafetyEnvelope::with_collision`]) because the scripted expert's grasps already bring a finger
    /// within 0.1 mm of the default 1 cm table margin, so a policy that grasps a little lower than the
    /// expert would be refused, and the demo's closed-loop figures would change.
    fn default() -> Self {
        Self {
            joint_limits: SDK_JOINT_LIMITS,
            max_joint_speed_rad_s: SDK_JOINT_LIMITS.map(|l| 0.5 * l.velocity),
            workspace_min_m: [0.05, -0.5, 0.02],
            workspace_max_m: [0.65, 0.5, 0.7],
            max_tcp_step_m: 0.03,
            max_tcp_step_rad: 0.3,
            ik_position_tolerance_m: 1e-4,
            ik_orientation_tolerance_rad: 1e-3,
            collision: None,
        }
    }
}

impl SafetyEnvelope {
    /// This envelope with collision checking by `spec` (e.g. [`CollisionSpec::piper_on_table`]).
    pub fn with_collision(self, spec: CollisionSpec) -> Self {
        Self { collision: Some(spec), ..self }
    }

    /// Joint position limits.
    pub fn check_joints(&self, step: usize, q: &Joints) -> Result<(), SafetyViolation> {
        for (i, (v, l)) in q.iter().zip(&self.joint_limits).enumerate() {
            if !v.is_finite() {
                return Err(SafetyViolation::NotFinite { step });
            }
            if !l.contains(*v) {
                return Err(SafetyViolation::JointLimit {
                    step,
                    joint: i + 1,
                    value_rad: *v,
                    lower: l.lower,
                    upper: l.upper,
                });
            }
        }
        Ok(())
    }

    /// Joint speed needed to go from `from` to `to` in `dt_s`.
    pub fn check_velocity(&self, step: usize, from: &Joints, to: &Joints, dt_s: f64) -> Result<(), SafetyViolation> {
        for (i, ((a, b), vmax)) in from.iter().zip(to).zip(&self.max_joint_speed_rad_s).enumerate() {
            let v = (b - a).abs() / dt_s;
            if v.is_nan() || v > *vmax {
                return Err(SafetyViolation::JointVelocity { step, joint: i + 1, rad_s: v, limit_rad_s: *vmax });
            }
        }
        Ok(())
    }

    /// The workspace box.
    pub fn check_workspace(&self, step: usize, base_from_tcp: &Pose) -> Result<(), SafetyViolation> {
        let p = base_from_tcp.translation.vector;
        let inside = (0..3).all(|i| {
            let (lo, hi) = (self.workspace_min_m.get(i), self.workspace_max_m.get(i));
            matches!((lo, hi), (Some(lo), Some(hi)) if p[i] >= *lo && p[i] <= *hi)
        });
        if inside { Ok(()) } else { Err(SafetyViolation::Workspace { step, position_m: [p.x, p.y, p.z] }) }
    }

    /// The per-step TCP jump.
    pub fn check_jump(&self, step: usize, from: &Pose, to: &Pose) -> Result<(), SafetyViolation> {
        let metres = (to.translation.vector - from.translation.vector).norm();
        let radians = (to.rotation * from.rotation.inverse()).angle();
        if metres <= self.max_tcp_step_m && radians <= self.max_tcp_step_rad {
            Ok(())
        } else {
            Err(SafetyViolation::TcpJump {
                step,
                metres,
                radians,
                limit_m: self.max_tcp_step_m,
                limit_rad: self.max_tcp_step_rad,
            })
        }
    }
}

/// Whether every coordinate of a pose is finite.
pub fn pose_is_finite(p: &Pose) -> bool {
    let t: Vector3<f64> = p.translation.vector;
    t.iter().all(|v| v.is_finite()) && p.rotation.coords.iter().all(|v| v.is_finite())
}

/// Where and how close a refused segment came to a collision ([`SafetyViolation::Collision`]; boxed, so that
/// every `Result` carrying a [`SafetyViolation`] stays small).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error(
    "step {step}: collision {pair} at t = {t:.3} of the segment (joints {joints_rad:.3?} rad): {distance_m:.4} m apart, {required_m:.4} m needed there (margin {margin_m} m)"
)]
pub struct CollisionRefusal {
    /// Step index.
    pub step: usize,
    /// What collides.
    pub pair: CollisionPair,
    /// The sample, as the fraction of the segment from the previous step's joints (0) to this step's (1).
    pub t: f64,
    /// Joints at the sample (rad).
    pub joints_rad: Joints,
    /// Distance between the shapes there (m).
    pub distance_m: f64,
    /// The clearance needed at that sample: the margin, plus the tolerance while the pair moves on (m).
    pub required_m: f64,
    /// The margin (m).
    pub margin_m: f64,
}
