//! The action space shared by both embodiments.
//!
//! An action is `[x, y, z, rotation…, grasp]`:
//! * `x, y, z`: the tool-centre-point (TCP) position in the (observation-time) camera frame, metres;
//! * rotation: either the continuous 6D representation (the first two columns of the rotation matrix,
//!   column-major `[r00, r10, r20, r01, r11, r21]`, as `trihands_geometry::rotation::rotation_to_6d` and
//!   lerobot-tiny's `action`) or all 9 matrix entries in column-major order (`[r00, r10, r20, r01, …, r22]`);
//!   every entry lies in [−1, 1] and is never normalised;
//! * `grasp`: the ternary grasp command, [`Grasp::Open`] = +1, [`Grasp::Close`] = −1, [`Grasp::NoOp`] = 0.
//!
//! So the dimension is 10 (6D) or 13 (matrix).
//!
//! # Grasp rule
//! Humans always get [`Grasp::NoOp`]. Robots get open/close from the *commanded* gripper opening
//! `g_t` (larger = more open; lerobot-tiny's last action entry): [`grasp_from_gripper`] emits
//! `Open` when `g_{t+1} − g_t > threshold`, `Close` when `g_{t+1} − g_t < −threshold`, and otherwise
//! repeats the previous command (a latch), so a robot command is never `NoOp`. Before the first change the
//! command is `Open` if `g_t ≥ mid` (the mid-point of the episode's commanded range) and `Close` otherwise;
//! the last frame repeats the command before it.

use nalgebra::{Matrix3, Rotation3, Vector3};
use serde::{Deserialize, Serialize};
use trihands_geometry::Pose;
use trihands_geometry::rotation::{rotation_from_6d, rotation_to_6d};
use trihands_geometry::transform::{pose_from_parts, rotation_matrix};

use crate::error::{DatasetError, Result};

/// How rotations are written into the action vector.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RotationRepr {
    /// First two columns of the rotation matrix (6 numbers). Default, like lerobot-tiny.
    #[default]
    SixD,
    /// All 9 entries of the rotation matrix, column-major.
    Matrix9,
}

impl RotationRepr {
    /// Number of rotation entries in the action vector.
    pub fn len(self) -> usize {
        match self {
            Self::SixD => 6,
            Self::Matrix9 => 9,
        }
    }

    /// Always false (kept for clippy's `len_without_is_empty`).
    pub fn is_empty(self) -> bool {
        false
    }
}

/// The ternary grasp command.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Grasp {
    /// Open the gripper (+1).
    Open,
    /// Close the gripper (−1).
    Close,
    /// Leave the gripper as it is (0); the only value humans get.
    NoOp,
}

impl Grasp {
    /// The number written into the action vector.
    pub fn value(self) -> f64 {
        match self {
            Self::Open => 1.0,
            Self::Close => -1.0,
            Self::NoOp => 0.0,
        }
    }

    /// The nearest command to a (possibly normalised or predicted) value: > 0.5 open, < −0.5 close, else no-op.
    pub fn from_value(v: f64) -> Self {
        if v > 0.5 {
            Self::Open
        } else if v < -0.5 {
            Self::Close
        } else {
            Self::NoOp
        }
    }
}

/// The action-space configuration.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default)]
pub struct ActionSpace {
    /// Rotation representation.
    pub rotation: RotationRepr,
}

/// Which kind of quantity an action dimension holds (decides whether it is normalised).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DimKind {
    /// A TCP position coordinate: normalised.
    Position,
    /// A rotation-matrix entry: never normalised (already in [−1, 1]).
    Rotation,
    /// The ternary grasp command: never normalised (already in {−1, 0, 1}).
    Grasp,
}

impl ActionSpace {
    /// Dimension of an action vector (10 or 13).
    pub fn dim(&self) -> usize {
        3 + self.rotation.len() + 1
    }

    /// Names of the dimensions (`x, y, z, r00, r10, …, grasp`).
    pub fn names(&self) -> Vec<String> {
        let mut names = vec!["x".to_string(), "y".to_string(), "z".to_string()];
        let cols = match self.rotation {
            RotationRepr::SixD => 2,
            RotationRepr::Matrix9 => 3,
        };
        for c in 0..cols {
            for r in 0..3 {
                names.push(format!("r{r}{c}"));
            }
        }
        names.push("grasp".to_string());
        names
    }

    /// The kind of each dimension.
    pub fn kinds(&self) -> Vec<DimKind> {
        let mut kinds = vec![DimKind::Position; 3];
        kinds.extend(std::iter::repeat_n(DimKind::Rotation, self.rotation.len()));
        kinds.push(DimKind::Grasp);
        kinds
    }

    /// Writes `camera_from_tool` and a grasp command into `out` (length [`Self::dim`]).
    pub fn encode_into(&self, camera_from_tool: &Pose, grasp: Grasp, out: &mut [f64]) -> Result<()> {
        if out.len() != self.dim() {
            return Err(DatasetError::InvalidInput(format!(
                "action buffer has {} entries, the action space needs {}",
                out.len(),
                self.dim()
            )));
        }
        let t = camera_from_tool.translation.vector;
        out[0] = t.x;
        out[1] = t.y;
        out[2] = t.z;
        let m = rotation_matrix(camera_from_tool);
        match self.rotation {
            RotationRepr::SixD => {
                let six = rotation_to_6d(&Rotation3::from_matrix_unchecked(m));
                out[3..9].copy_from_slice(&six);
            }
            RotationRepr::Matrix9 => out[3..12].copy_from_slice(m.as_slice()),
        }
        out[self.dim() - 1] = grasp.value();
        Ok(())
    }

    /// Encodes one action as a new vector.
    pub fn encode(&self, camera_from_tool: &Pose, grasp: Grasp) -> Vec<f64> {
        let mut out = vec![0.0; self.dim()];
        // The buffer has the right length by construction, so this cannot fail.
        let _ = self.encode_into(camera_from_tool, grasp, &mut out);
        out
    }

    /// Decodes an action vector back to a pose (the rotation re-orthonormalised) and grasp command.
    pub fn decode(&self, action: &[f64]) -> Result<(Pose, Grasp)> {
        if action.len() != self.dim() {
            return Err(DatasetError::InvalidInput(format!(
                "action has {} entries, the action space needs {}",
                action.len(),
                self.dim()
            )));
        }
        if action.iter().any(|v| !v.is_finite()) {
            return Err(DatasetError::InvalidInput("action holds a non-finite value".into()));
        }
        let t = Vector3::new(action[0], action[1], action[2]);
        let rotation = match self.rotation {
            RotationRepr::SixD => {
                let mut six = [0.0; 6];
                six.copy_from_slice(&action[3..9]);
                rotation_from_6d(&six)?
            }
            RotationRepr::Matrix9 => {
                let m = Matrix3::from_column_slice(&action[3..12]);
                // Project onto SO(3) via the first two columns (Gram–Schmidt), like the 6D path.
                let mut six = [0.0; 6];
                six.copy_from_slice(&m.as_slice()[..6]);
                rotation_from_6d(&six)?
            }
        };
        let grasp = Grasp::from_value(action[self.dim() - 1]);
        Ok((pose_from_parts(&rotation, &t), grasp))
    }
}

/// Robot grasp commands from the commanded gripper opening per frame (see the module docs for the rule).
///
/// `threshold` is the smallest change that counts (in the gripper's units); it must be ≥ 0 and finite.
pub fn grasp_from_gripper(commanded: &[f64], threshold: f64) -> Result<Vec<Grasp>> {
    if !threshold.is_finite() || threshold < 0.0 {
        return Err(DatasetError::InvalidInput(format!("grasp threshold must be finite and >= 0, got {threshold}")));
    }
    if let Some(i) = commanded.iter().position(|g| !g.is_finite()) {
        return Err(DatasetError::InvalidInput(format!("commanded gripper at frame {i} is not finite")));
    }
    let (lo, hi) = commanded.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &g| (lo.min(g), hi.max(g)));
    let mid = 0.5 * (lo + hi);
    let mut out = Vec::with_capacity(commanded.len());
    let mut latched: Option<Grasp> = None;
    for (t, &g) in commanded.iter().enumerate() {
        let next = commanded.get(t + 1).copied();
        let change = next.map(|n| n - g);
        let cmd = match change {
            Some(d) if d > threshold => Grasp::Open,
            Some(d) if d < -threshold => Grasp::Close,
            _ => latched.unwrap_or(if g >= mid { Grasp::Open } else { Grasp::Close }),
        };
        latched = Some(cmd);
        out.push(cmd);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    #[test]
    fn dims_and_names() {
        let six = ActionSpace { rotation: RotationRepr::SixD };
        let nine = ActionSpace { rotation: RotationRepr::Matrix9 };
        assert_eq!(six.dim(), 10);
        assert_eq!(nine.dim(), 13);
        assert_eq!(six.names()[3..9], ["r00", "r10", "r20", "r01", "r11", "r21"]);
        assert_eq!(nine.names().len(), 13);
        assert_eq!(nine.kinds().iter().filter(|k| **k == DimKind::Rotation).count(), 9);
    }

    #[test]
    fn encode_decode_round_trip() {
        let pose =
            Pose::from_parts(Translation3::new(0.1, -0.2, 0.5), UnitQuaternion::from_euler_angles(0.3, -0.7, 1.9));
        for rotation in [RotationRepr::SixD, RotationRepr::Matrix9] {
            let space = ActionSpace { rotation };
            let a = space.encode(&pose, Grasp::Close);
            assert!(a[3..space.dim() - 1].iter().all(|v| v.abs() <= 1.0 + 1e-12));
            let (back, g) = space.decode(&a).unwrap();
            assert_eq!(g, Grasp::Close);
            assert!((back.translation.vector - pose.translation.vector).norm() < 1e-12);
            assert!(back.rotation.angle_to(&pose.rotation) < 1e-9);
        }
        let space = ActionSpace::default();
        assert!(space.decode(&[0.0; 9]).is_err());
        assert!(space.decode(&[f64::NAN; 10]).is_err());
    }

    #[test]
    fn grasp_rule() {
        let g = [1.0, 1.0, 0.8, 0.5, 0.5, 0.5, 0.9, 1.0, 1.0];
        let cmds = grasp_from_gripper(&g, 0.05).unwrap();
        use Grasp::*;
        assert_eq!(cmds, vec![Open, Close, Close, Close, Close, Open, Open, Open, Open]);
        assert!(cmds.iter().all(|c| *c != NoOp));
        // Constant closed gripper: below the mid-point? lo == hi, so g >= mid -> open; a low constant is open too.
        assert_eq!(grasp_from_gripper(&[0.2, 0.2], 0.01).unwrap(), vec![Open, Open]);
        assert_eq!(grasp_from_gripper(&[0.0, 1.0, 1.0, 1.0, 0.0], 0.5).unwrap(), vec![Open, Open, Open, Close, Close]);
        assert!(grasp_from_gripper(&[0.0, f64::NAN], 0.1).is_err());
        assert!(grasp_from_gripper(&[0.0], -1.0).is_err());
        assert_eq!(Grasp::from_value(0.9), Open);
        assert_eq!(Grasp::from_value(-0.9), Close);
        assert_eq!(Grasp::from_value(0.1), NoOp);
    }
}
