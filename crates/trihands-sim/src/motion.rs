//! Scripted tool trajectories: what a demonstrator's tool frame (the robot TCP, or the human's
//! middle-finger proximal frame in TCP convention) does over time, with the grasp schedule.

use nalgebra::{Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use rand::Rng;
use serde::{Deserialize, Serialize};
use trihands_dataset::Grasp;
use trihands_geometry::Pose;

/// A tool trajectory sampled at `fps`: one pose, closure and grasp command per frame.
#[derive(Debug, Clone, PartialEq)]
pub struct ToolTrajectory {
    /// Frame rate (Hz).
    pub fps: u32,
    /// The tool frame in the world (TCP convention: z = approach, x = the side the jaws close on).
    pub world_from_tool: Vec<Pose>,
    /// How closed the grasp is, 0 (open) … 1 (closed); drives the hand's finger curl and the gripper width.
    pub closure: Vec<f64>,
    /// The ternary grasp command at each frame (close / open where the grasp state changes, no-op otherwise).
    pub grasp: Vec<Grasp>,
}

impl ToolTrajectory {
    /// Number of frames.
    pub fn len(&self) -> usize {
        self.world_from_tool.len()
    }

    /// Whether there are no frames.
    pub fn is_empty(&self) -> bool {
        self.world_from_tool.is_empty()
    }
}

/// How a demonstrator moves (the natural variation of the brief: speed, curvature, approach side, pauses).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MotionStyle {
    /// Mean tool speed during transport (m/s).
    pub speed_m_s: f64,
    /// Sideways bulge of transport paths, as a fraction of their length.
    pub curvature: f64,
    /// Approach side: the lateral (world y) offset of the pre-grasp point (m).
    pub approach_side_m: f64,
    /// Pause at each key pose (s).
    pub pause_s: f64,
    /// Tilt of the tool's approach axis away from straight down (rad).
    pub tilt_rad: f64,
}

/// The robot expert's approach tilt: leaning 0.15 rad away from the base keeps the whole task workspace
/// (x 0.24–0.42 m, z 0.02–0.14 m) inside the Piper's reach with the jaws closing along world y.
pub const ROBOT_TILT_RAD: f64 = -0.15;

impl MotionStyle {
    /// The robot expert's style: steady, straight, short pauses.
    pub fn robot_expert() -> Self {
        Self { speed_m_s: 0.12, curvature: 0.0, approach_side_m: 0.0, pause_s: 0.2, tilt_rad: ROBOT_TILT_RAD }
    }

    /// A human style drawn at random: speed, curvature, approach side, pauses and tilt all vary from
    /// demonstration to demonstration.
    pub fn human_random(rng: &mut impl Rng) -> Self {
        Self {
            speed_m_s: rng.random_range(0.10..0.22),
            curvature: rng.random_range(-0.25..0.25),
            approach_side_m: rng.random_range(-0.04..0.04),
            pause_s: rng.random_range(0.05..0.5),
            tilt_rad: ROBOT_TILT_RAD + rng.random_range(-0.35..0.35),
        }
    }

    /// A mild random perturbation of the robot expert (so that demonstrations are not all identical).
    pub fn robot_jittered(rng: &mut impl Rng) -> Self {
        let base = Self::robot_expert();
        Self {
            speed_m_s: base.speed_m_s * rng.random_range(0.85..1.15),
            curvature: rng.random_range(-0.05..0.05),
            approach_side_m: rng.random_range(-0.01..0.01),
            pause_s: base.pause_s * rng.random_range(0.5..1.5),
            tilt_rad: ROBOT_TILT_RAD,
        }
    }
}

/// One key pose of a scripted motion: where the tool goes, how closed the grasp is when it gets there,
/// and how long it stays.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KeyPose {
    /// Target tool pose (world).
    pub world_from_tool: Pose,
    /// Grasp closure on arrival (0 open … 1 closed); it ramps during the pause that follows.
    pub closure: f64,
    /// Extra dwell at this key pose (s), on top of the style's pause.
    pub dwell_s: f64,
}

/// The top-down tool orientation (approach axis = −z of the world, jaws closing along world y),
/// tilted by `tilt_rad` about world y.
pub fn top_down(tilt_rad: f64) -> UnitQuaternion<f64> {
    let z = Vector3::new(0.0, 0.0, -1.0);
    let x = Vector3::new(0.0, 1.0, 0.0);
    let y = z.cross(&x);
    let base =
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z])));
    UnitQuaternion::from_axis_angle(&Vector3::y_axis(), tilt_rad) * base
}

/// Minimum-jerk time scaling `s(τ)` for τ ∈ [0, 1].
pub fn minimum_jerk(tau: f64) -> f64 {
    let t = tau.clamp(0.0, 1.0);
    t * t * t * (10.0 - 15.0 * t + 6.0 * t * t)
}

/// Samples a path through `keys` starting at `start` (closure `start_closure`) at `fps`: each segment
/// takes length / speed seconds (at least 0.3 s) with minimum-jerk timing, bulges sideways by the
/// style's curvature, slerps the orientation, then dwells. Grasp commands are `Close` on the frame where
/// the closure starts rising, `Open` where it starts falling, `NoOp` otherwise.
pub fn sample_path(
    start: &Pose,
    start_closure: f64,
    keys: &[KeyPose],
    style: &MotionStyle,
    fps: u32,
) -> crate::Result<ToolTrajectory> {
    let speed_ok = style.speed_m_s.is_finite() && style.speed_m_s > 0.0;
    if fps == 0 || !speed_ok || !style.pause_s.is_finite() || style.pause_s < 0.0 {
        return Err(crate::SimError::InvalidConfig(format!("bad motion: fps {fps}, style {style:?}")));
    }
    let dt = 1.0 / f64::from(fps);
    let mut out = ToolTrajectory { fps, world_from_tool: Vec::new(), closure: Vec::new(), grasp: Vec::new() };
    let mut from = *start;
    let mut closure = start_closure;
    let push = |out: &mut ToolTrajectory, p: Pose, c: f64| {
        out.world_from_tool.push(p);
        out.closure.push(c);
        out.grasp.push(Grasp::NoOp);
    };
    for key in keys {
        let a = from.translation.vector;
        let b = key.world_from_tool.translation.vector;
        let length = (b - a).norm();
        let frames = ((length / style.speed_m_s).max(0.3) / dt).ceil() as usize;
        // Bulge direction: horizontal and perpendicular to the segment (none for vertical moves).
        let along = b - a;
        let side = Vector3::new(-along.y, along.x, 0.0).try_normalize(1e-9).unwrap_or_else(Vector3::zeros);
        for i in 1..=frames {
            let s = minimum_jerk(i as f64 / frames as f64);
            let bulge = side * (style.curvature * length * (std::f64::consts::PI * s).sin());
            let p = a + along * s + bulge;
            let q = from.rotation.slerp(&key.world_from_tool.rotation, s);
            push(&mut out, Pose::from_parts(Translation3::from(p), q), closure);
        }
        let dwell = ((style.pause_s + key.dwell_s) / dt).round() as usize;
        let ramp = if (key.closure - closure).abs() > 1e-9 { dwell.max(6) } else { dwell };
        for i in 1..=ramp {
            let c = closure + (key.closure - closure) * minimum_jerk(i as f64 / ramp as f64);
            push(&mut out, key.world_from_tool, c);
        }
        from = key.world_from_tool;
        closure = key.closure;
    }
    label_grasps(&mut out);
    Ok(out)
}

/// Sets `Close` where the closure starts rising and `Open` where it starts falling; `NoOp` elsewhere.
fn label_grasps(t: &mut ToolTrajectory) {
    let mut trend = 0i8;
    let mut prev = t.closure.first().copied().unwrap_or(0.0);
    for (g, &c) in t.grasp.iter_mut().zip(&t.closure) {
        let now = if c > prev + 1e-9 {
            1
        } else if c < prev - 1e-9 {
            -1
        } else {
            0
        };
        *g = match (now, trend) {
            (1, t) if t != 1 => Grasp::Close,
            (-1, t) if t != -1 => Grasp::Open,
            _ => Grasp::NoOp,
        };
        if now != 0 {
            trend = now;
        }
        prev = c;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(x: f64, y: f64, z: f64) -> Pose {
        Pose::from_parts(Translation3::new(x, y, z), top_down(0.0))
    }

    #[test]
    fn path_reaches_every_key_and_labels_grasps() {
        let keys = [
            KeyPose { world_from_tool: at(0.3, 0.0, 0.1), closure: 0.0, dwell_s: 0.0 },
            KeyPose { world_from_tool: at(0.3, 0.0, 0.03), closure: 1.0, dwell_s: 0.0 },
            KeyPose { world_from_tool: at(0.3, 0.0, 0.15), closure: 1.0, dwell_s: 0.0 },
            KeyPose { world_from_tool: at(0.3, 0.0, 0.15), closure: 0.0, dwell_s: 0.0 },
        ];
        let style = MotionStyle::robot_expert();
        let t = sample_path(&at(0.2, 0.0, 0.2), 0.0, &keys, &style, 30).unwrap();
        assert_eq!(t.world_from_tool.len(), t.closure.len());
        let last = t.world_from_tool.last().unwrap().translation.vector;
        assert!((last - Vector3::new(0.3, 0.0, 0.15)).norm() < 1e-12);
        let closes = t.grasp.iter().filter(|g| **g == Grasp::Close).count();
        let opens = t.grasp.iter().filter(|g| **g == Grasp::Open).count();
        assert_eq!((closes, opens), (1, 1));
        // Steps stay small at 30 Hz (the executor's TCP jump limit is 3 cm).
        for w in t.world_from_tool.windows(2) {
            assert!((w[1].translation.vector - w[0].translation.vector).norm() < 0.03);
        }
        assert!(t.closure.iter().all(|c| (0.0..=1.0).contains(c)));
    }

    #[test]
    fn top_down_points_the_approach_axis_down() {
        let z = top_down(0.0) * Vector3::z();
        assert!((z - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-12);
        let tilted = top_down(0.3) * Vector3::z();
        assert!((tilted.z + 0.3f64.cos()).abs() < 1e-12);
    }

    #[test]
    fn bad_style_is_an_error() {
        let style = MotionStyle { speed_m_s: 0.0, ..MotionStyle::robot_expert() };
        assert!(sample_path(&at(0.0, 0.0, 0.1), 0.0, &[], &style, 30).is_err());
    }
}
