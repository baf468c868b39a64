//! The human "tool frame": the middle-finger proximal joint frame expressed in the robot TCP convention.
//!
//! The middle-finger proximal joint is **middle1** (MANO joint 4, at the middle-finger MCP); its global frame
//! `G_4` has its origin at the posed middle MCP and rotation `R_0 · R_4` (root and middle1 rotations; middle1
//! drives the proximal phalanx). At rest its axes are MANO's model axes (right hand):
//!
//! ```text
//!   MANO joint frame (right hand, back of the hand seen from above, palm facing away = −y):
//!
//!                 +z (radial: toward index / thumb)
//!                  ^
//!                  |      thumb
//!     fingertips   |    /
//!     <------------o------------> +x (toward the wrist)
//!   (fingers along −x)   +y out of the page (dorsal), palm normal = −y
//!
//!   Robot TCP convention used here (parallel gripper, z = approach):
//!
//!     z_tcp = −x_mano   approach: from the hand toward the fingertips
//!     x_tcp = −y_mano   out of the palm (the side the gripper jaws close on)
//!     y_tcp = +z_mano   across the hand toward the thumb (z × x, right-handed)
//!
//!              z_tcp (fingertips)
//!               ^
//!               |
//!      y_tcp <--o   middle MCP, x_tcp into the page (palm side)
//!     (thumb)
//! ```
//!
//! The tool frame is `camera_from_tcp = camera_from_joint4 · [R_fixed | 0]`: `R_fixed` (= [`MANO_TO_TCP`]) is
//! right-multiplied, i.e. expressed in the joint's local axes, and its columns are the TCP axes written in the
//! joint frame. Note that the proximal phalanx is not exactly along −x (about 12° off in the synthetic
//! model), so `z_tcp` is the joint's −x axis, not the bone direction.
//!
//! **Left hand.** `MANO_LEFT` is mirrored in x (fingers along +x, palm still −y, thumb side still +z), so
//! [`mano_to_tcp_for`] uses `z_tcp = +x`, `x_tcp = −y` (approach and palm normal as for the right hand) and
//! `y_tcp = z × x = −z`: a right-handed frame can keep only two of the three anatomical meanings, and on the
//! left hand `y_tcp` points toward the pinky side.

use nalgebra::{Matrix3, Rotation3};

use crate::error::Result;
use crate::forward::ManoParams;
use crate::model::{ManoModel, Side};
use trihands_geometry::Pose;
use trihands_geometry::transform::pose_from_parts;

/// MANO joint index of the middle-finger proximal joint (middle1, MCP).
pub const MIDDLE_PROXIMAL_JOINT: usize = 4;

/// The fixed rotation from the middle1 joint axes to the TCP axes (columns: TCP x, y, z in joint axes).
pub const MANO_TO_TCP: [[f64; 3]; 3] = [
    // row-major: rows are joint x, y, z; columns are TCP x, y, z.
    [0.0, 0.0, -1.0],
    [-1.0, 0.0, 0.0],
    [0.0, 1.0, 0.0],
];

/// The left-hand counterpart of [`MANO_TO_TCP`] (see the module docs).
pub const MANO_LEFT_TO_TCP: [[f64; 3]; 3] = [[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]];

/// The fixed rotation for a hand side.
pub fn mano_to_tcp_for(side: Side) -> Rotation3<f64> {
    let m = match side {
        Side::Right => MANO_TO_TCP,
        Side::Left => MANO_LEFT_TO_TCP,
    };
    Rotation3::from_matrix_unchecked(Matrix3::new(
        m[0][0], m[0][1], m[0][2], m[1][0], m[1][1], m[1][2], m[2][0], m[2][1], m[2][2],
    ))
}

/// The fixed rotation [`MANO_TO_TCP`] as a rotation.
pub fn mano_to_tcp() -> Rotation3<f64> {
    let m = MANO_TO_TCP;
    Rotation3::from_matrix_unchecked(Matrix3::new(
        m[0][0], m[0][1], m[0][2], m[1][0], m[1][1], m[1][2], m[2][0], m[2][1], m[2][2],
    ))
}

/// The TCP pose of one frame: `frame_from_tcp = G_4 · [R_fixed | 0]`, in the frame the parameters live in
/// (the camera frame when the IK targets were camera-frame keypoints).
pub fn tcp_pose(model: &ManoModel, params: &ManoParams, fixed: &Rotation3<f64>) -> Result<Pose> {
    let frames = model.joint_frames(params)?;
    let g = frames[MIDDLE_PROXIMAL_JOINT];
    Ok(g * pose_from_parts(fixed, &nalgebra::Vector3::zeros()))
}

/// TCP poses of a sequence (see [`tcp_pose`]) with the fixed rotation of the model's side.
pub fn tcp_poses(model: &ManoModel, sequence: &[ManoParams]) -> Result<Vec<Pose>> {
    let fixed = mano_to_tcp_for(model.side);
    sequence.iter().map(|p| tcp_pose(model, p, &fixed)).collect()
}
