//! Rigid poses in files: `{"translation": [x, y, z], "rotation_xyzw": [qx, qy, qz, qw]}` in metres, or
//! `{"matrix": [[4×4 rows]]}`. A quaternion must be of unit length (within 1e-6) and a matrix a rigid
//! transform (rotation orthonormal within 1e-6, last row `0 0 0 1`): a wrong convention is refused rather
//! than normalised away.

use std::path::Path;

use nalgebra::{Matrix3, Quaternion, Rotation3, Translation3, UnitQuaternion};
use serde::{Deserialize, Serialize};
use trihands_geometry::Pose;

use crate::error::{PipelineError, Result};

/// A pose as written in files (see the module docs).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseFile {
    /// Translation (m).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub translation: Option<[f64; 3]>,
    /// Unit quaternion, scalar last.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rotation_xyzw: Option<[f64; 4]>,
    /// Homogeneous 4×4 matrix, rows.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub matrix: Option<[[f64; 4]; 4]>,
}

impl PoseFile {
    /// The translation + quaternion form of `pose`.
    pub fn from_pose(pose: &Pose) -> Self {
        let t = pose.translation.vector;
        let q = pose.rotation.coords; // x, y, z, w
        Self { translation: Some([t.x, t.y, t.z]), rotation_xyzw: Some([q.x, q.y, q.z, q.w]), matrix: None }
    }

    /// The pose, or what is wrong with the file's values.
    pub fn pose(&self) -> std::result::Result<Pose, String> {
        let pose = match (self.translation, self.rotation_xyzw, self.matrix) {
            (Some(t), Some([x, y, z, w]), None) => {
                let q = Quaternion::new(w, x, y, z);
                if (q.norm() - 1.0).abs() >= 1e-6 {
                    return Err(format!(
                        "rotation_xyzw has length {} (a unit quaternion x, y, z, w is expected)",
                        q.norm()
                    ));
                }
                Pose::from_parts(Translation3::new(t[0], t[1], t[2]), UnitQuaternion::from_quaternion(q))
            }
            (None, None, Some(m)) => {
                if m[3] != [0.0, 0.0, 0.0, 1.0] {
                    return Err("the matrix's last row is not 0 0 0 1".into());
                }
                let r = Matrix3::from_fn(|i, j| m[i][j]);
                let orthonormal = (r.transpose() * r - Matrix3::identity()).amax() < 1e-6 && r.determinant() > 0.0;
                if !orthonormal {
                    return Err("the matrix's 3×3 block is not a rotation".into());
                }
                let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
                Pose::from_parts(Translation3::new(m[0][3], m[1][3], m[2][3]), rotation)
            }
            _ => return Err("give either translation + rotation_xyzw or matrix".into()),
        };
        let finite =
            pose.translation.vector.iter().all(|v| v.is_finite()) && pose.rotation.coords.iter().all(|v| v.is_finite());
        if finite { Ok(pose) } else { Err("non-finite values".into()) }
    }
}

/// Reads a pose file.
pub fn read_pose(path: &Path) -> Result<Pose> {
    let text = std::fs::read_to_string(path).map_err(|e| PipelineError::io(path, e))?;
    let file: PoseFile =
        serde_json::from_str(&text).map_err(|e| PipelineError::Config { path: path.into(), message: e.to_string() })?;
    file.pose().map_err(|m| PipelineError::input(path, m))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn poses_round_trip_and_bad_conventions_are_refused() {
        let pose =
            Pose::from_parts(Translation3::new(0.1, -0.2, 0.3), UnitQuaternion::from_euler_angles(0.3, -0.5, 1.1));
        let back = PoseFile::from_pose(&pose).pose().unwrap();
        assert!((back.to_homogeneous() - pose.to_homogeneous()).amax() < 1e-15);
        let m = pose.to_homogeneous();
        let matrix = PoseFile {
            translation: None,
            rotation_xyzw: None,
            matrix: Some(std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)]))),
        };
        assert!((matrix.pose().unwrap().to_homogeneous() - m).amax() < 1e-12);
        let scaled = PoseFile { rotation_xyzw: Some([0.0, 0.0, 0.0, 2.0]), ..PoseFile::from_pose(&pose) };
        assert!(scaled.pose().unwrap_err().contains("length 2"));
        let none = PoseFile { translation: None, rotation_xyzw: None, matrix: None };
        assert!(none.pose().is_err());
    }
}
