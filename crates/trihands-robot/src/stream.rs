//! Streaming a predicted chunk from where the arm is: what the executor is given when a chunk's first
//! steps are away from the last command.
//!
//! A learned policy is a centimetre or two off, and its chunks start where *it* thinks the arm is. Sent
//! as predicted, the first step of such a chunk is a jump that the [`crate::SafetyEnvelope`] refuses (it
//! allows 3 cm and 2.5 rad/s per joint per 30 Hz step), and one refusal costs the whole chunk. Deployed
//! systems stream from the current state instead (openpi and lerobot start each chunk at the measured
//! state; ACT smooths over chunks). [`stream_chunk`] does that in two documented steps, before the envelope
//! sees anything:
//!
//! 1. **Blend** (optional): step `k < blend_steps` moves a fraction `(k+1)/(blend_steps+1)` of the way from
//!    the start pose to the predicted one (lerp for positions, slerp for rotations).
//! 2. **Rate limit**: each sent pose moves at most `max_step_m` and `max_step_rad` from the previous sent
//!    pose towards its target, along the straight line (slerp for the rotation). A chunk that is on time is
//!    unchanged; one that starts away from the arm is caught up at a bounded speed, and jitter between
//!    consecutive predicted steps is clipped to the limits.
//!
//! [`clamp_to_workspace`] optionally moves predicted positions onto the workspace box first (a grasp
//! predicted a few millimetres below the table-height floor is sent at the floor).
//!
//! The limits sit below the envelope's, so the envelope's checks (joint limits and speeds, workspace,
//! per-step jumps, IK residual) still run on every streamed pose and still refuse what is unsafe; the
//! filter only decides *how fast* the arm follows the prediction. Grasp commands pass unchanged.

use serde::{Deserialize, Serialize};
use trihands_geometry::Pose;

use crate::error::{Result, RobotError};
use crate::executor::ActionStep;

/// How [`stream_chunk`] turns predicted poses into sent poses.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StreamConfig {
    /// Blend this many leading steps from the start pose (0: off).
    pub blend_steps: usize,
    /// Largest translation between consecutive sent poses (m per policy step).
    pub max_step_m: f64,
    /// Largest rotation between consecutive sent poses (rad per policy step).
    pub max_step_rad: f64,
}

impl Default for StreamConfig {
    /// No blending; 1 cm and 0.02 rad per 30 Hz step (0.3 m/s, 0.6 rad/s): a third of the envelope's jump
    /// limit and above the scripted expert's 95th-percentile step (7.5 mm). With the tool held top-down, a
    /// sideways TCP step turns joint 1 and joint 6 counter-turns by the same angle: 1 cm at 0.3 m from the
    /// base is 0.033 rad, inside joint 6's 0.05 rad (1.5 rad/s) per step.
    fn default() -> Self {
        Self { blend_steps: 0, max_step_m: 0.01, max_step_rad: 0.02 }
    }
}

impl StreamConfig {
    /// Checks that the limits are positive and finite.
    pub fn validate(&self) -> Result<()> {
        let ok = |v: f64| v.is_finite() && v > 0.0;
        if ok(self.max_step_m) && ok(self.max_step_rad) {
            Ok(())
        } else {
            Err(RobotError::InvalidInput(format!(
                "stream limits must be positive and finite, got {} m and {} rad per step",
                self.max_step_m, self.max_step_rad
            )))
        }
    }
}

/// Moves `from` towards `to` by a fraction `a` ∈ [0, 1] (lerp + slerp).
fn interpolate(from: &Pose, to: &Pose, a: f64) -> Pose {
    let t = from.translation.vector.lerp(&to.translation.vector, a);
    let q = from.rotation.try_slerp(&to.rotation, a, 1e-9).unwrap_or(to.rotation);
    Pose::from_parts(t.into(), q)
}

/// The poses to send for `steps`, streamed from `start` (the last commanded camera-frame TCP pose, or the
/// measured one before anything was sent); see the module docs.
pub fn stream_chunk(start: &Pose, steps: &[ActionStep], config: &StreamConfig) -> Result<Vec<ActionStep>> {
    config.validate()?;
    let mut prev = *start;
    let mut out = Vec::with_capacity(steps.len());
    for (k, s) in steps.iter().enumerate() {
        let mut target = s.camera_from_tcp;
        if k < config.blend_steps {
            target = interpolate(start, &target, (k + 1) as f64 / (config.blend_steps + 1) as f64);
        }
        let metres = (target.translation.vector - prev.translation.vector).norm();
        let radians = prev.rotation.angle_to(&target.rotation);
        let a = (config.max_step_m / metres).min(config.max_step_rad / radians).min(1.0);
        let sent = if a < 1.0 { interpolate(&prev, &target, a) } else { target };
        out.push(ActionStep { camera_from_tcp: sent, grasp: s.grasp });
        prev = sent;
    }
    Ok(out)
}

/// How far inside the workspace box [`clamp_to_workspace`] puts a clamped position (m).
pub const WORKSPACE_MARGIN_M: f64 = 1e-3;

/// Moves every step's position into the envelope's workspace box (`base_from_camera` maps the chunk's
/// camera-frame poses to the base frame the box is given in). A prediction a few millimetres below the
/// table-height floor is then sent at the floor instead of refused; rotations and grasps are unchanged, and
/// the envelope still checks every step.
pub fn clamp_to_workspace(steps: &mut [ActionStep], base_from_camera: &Pose, envelope: &crate::SafetyEnvelope) {
    let camera_from_base = base_from_camera.inverse();
    for s in steps {
        let mut p = (base_from_camera * s.camera_from_tcp).translation.vector;
        for i in 0..3 {
            // A millimetre inside, so that rounding on the way back to the base frame stays inside too.
            let lo = envelope.workspace_min_m[i] + WORKSPACE_MARGIN_M;
            let hi = envelope.workspace_max_m[i] - WORKSPACE_MARGIN_M;
            p[i] = if lo <= hi { p[i].clamp(lo, hi) } else { 0.5 * (lo + hi) };
        }
        let base_from_tcp = Pose::from_parts(p.into(), (base_from_camera * s.camera_from_tcp).rotation);
        s.camera_from_tcp = camera_from_base * base_from_tcp;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::executor::Grasp;
    use nalgebra::{Translation3, UnitQuaternion, Vector3};
    use proptest::prelude::*;

    fn pose(t: [f64; 3], r: [f64; 3]) -> Pose {
        Pose::from_parts(Translation3::new(t[0], t[1], t[2]), UnitQuaternion::from_scaled_axis(Vector3::from(r)))
    }

    fn steps(poses: &[Pose]) -> Vec<ActionStep> {
        poses.iter().map(|p| ActionStep { camera_from_tcp: *p, grasp: Grasp::Close }).collect()
    }

    #[test]
    fn a_chunk_within_the_limits_is_sent_unchanged() {
        let poses: Vec<Pose> =
            (0..30).map(|k| pose([0.005 * k as f64, 0.0, 0.5], [0.0, 0.0, 0.01 * k as f64])).collect();
        let out = stream_chunk(&poses[0], &steps(&poses), &StreamConfig::default()).unwrap();
        for (a, b) in out.iter().zip(&poses) {
            assert_eq!(a.camera_from_tcp, *b);
            assert_eq!(a.grasp, Grasp::Close);
        }
    }

    #[test]
    fn an_offset_chunk_is_caught_up_at_the_limit_and_then_followed() {
        let start = pose([0.0, 0.0, 0.5], [0.0; 3]);
        let target = pose([0.06, 0.0, 0.5], [0.0; 3]);
        let out = stream_chunk(&start, &steps(&vec![target; 8]), &StreamConfig::default()).unwrap();
        let x: Vec<f64> = out.iter().map(|s| s.camera_from_tcp.translation.vector.x).collect();
        for (got, want) in x.iter().zip([0.01, 0.02, 0.03, 0.04, 0.05, 0.06, 0.06, 0.06]) {
            assert!((got - want).abs() < 1e-12, "{x:?}");
        }
    }

    #[test]
    fn positions_outside_the_workspace_are_moved_onto_its_boundary() {
        let env = crate::SafetyEnvelope::default();
        let base_from_camera = pose([0.1, 0.0, 0.5], [0.3, 0.0, 0.0]);
        let inside = base_from_camera.inverse() * pose([0.3, 0.1, 0.2], [0.0; 3]);
        let below = base_from_camera.inverse() * pose([0.3, 0.1, 0.01], [0.0, 0.2, 0.0]);
        let mut s = steps(&[inside, below]);
        clamp_to_workspace(&mut s, &base_from_camera, &env);
        assert!((s[0].camera_from_tcp.translation.vector - inside.translation.vector).norm() < 1e-12);
        let moved = base_from_camera * s[1].camera_from_tcp;
        let floor = env.workspace_min_m[2] + WORKSPACE_MARGIN_M;
        assert!((moved.translation.vector - Vector3::new(0.3, 0.1, floor)).norm() < 1e-12);
        assert!(moved.rotation.angle_to(&(base_from_camera * below).rotation) < 1e-12);
    }

    #[test]
    fn invalid_limits_are_errors() {
        let p = pose([0.0; 3], [0.0; 3]);
        for (m, r) in [(0.0, 0.1), (0.01, -1.0), (f64::NAN, 0.1), (0.01, f64::INFINITY)] {
            let cfg = StreamConfig { blend_steps: 0, max_step_m: m, max_step_rad: r };
            assert!(stream_chunk(&p, &steps(&[p]), &cfg).is_err());
        }
    }

    proptest! {
        /// Every streamed step is within the limits of the previous one, and the last step reaches a
        /// target that was held long enough.
        #[test]
        fn streamed_steps_respect_the_limits(
            start in (prop::array::uniform3(-0.3f64..0.3), prop::array::uniform3(-1.5f64..1.5)),
            targets in prop::collection::vec((prop::array::uniform3(-0.3f64..0.3), prop::array::uniform3(-1.5f64..1.5)), 1..10),
            blend in 0usize..5,
        ) {
            let cfg = StreamConfig { blend_steps: blend, ..StreamConfig::default() };
            let start = pose(start.0, start.1);
            let mut poses: Vec<Pose> = targets.iter().map(|(t, r)| pose(*t, *r)).collect();
            let last = *poses.last().unwrap();
            poses.extend(std::iter::repeat_n(last, 200));
            let out = stream_chunk(&start, &steps(&poses), &cfg).unwrap();
            let mut prev = start;
            for s in &out {
                let p = s.camera_from_tcp;
                prop_assert!((p.translation.vector - prev.translation.vector).norm() <= cfg.max_step_m + 1e-9);
                prop_assert!(prev.rotation.angle_to(&p.rotation) <= cfg.max_step_rad + 1e-9);
                prev = p;
            }
            let end = out.last().unwrap().camera_from_tcp;
            prop_assert!((end.translation.vector - last.translation.vector).norm() < 1e-9);
            prop_assert!(end.rotation.angle_to(&last.rotation) < 1e-6);
        }
    }
}
