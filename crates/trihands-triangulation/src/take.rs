//! The in-memory representation of one take: a rig of named cameras (one of them the ego camera), their
//! poses, and per frame and hand the 2-D keypoints of every camera.

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};
use trihands_geometry::{AnyCamera, Pose};

use crate::joints::NUM_JOINTS;
use crate::select::{FrameCamera, HandKeypoints};

/// One camera of a take.
#[derive(Clone, Debug, PartialEq)]
pub struct TakeCamera {
    /// Camera name as it appears in the observations (`aria01`, `cam01`, …).
    pub name: String,
    /// Intrinsics: the model the 2-D keypoints are expressed in.
    pub camera: AnyCamera,
    /// Static camera → world pose (exo cameras); `None` when the pose is given per frame (the ego camera).
    pub world_from_camera: Option<Pose>,
}

/// One 2-D keypoint with an optional detector confidence.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Keypoint {
    /// Pixel (raw image coordinates of the camera's model).
    pub pixel: Vector2<f64>,
    /// Detector confidence in [0, 1], if the source has one.
    pub confidence: Option<f64>,
}

/// A hand's keypoints in one camera (`None` = not detected).
pub type CameraHandKeypoints = [Option<Keypoint>; NUM_JOINTS];

/// One frame of a take.
#[derive(Clone, Debug, PartialEq)]
pub struct TakeFrame {
    /// Frame number (index on the take's frame-aligned timeline).
    pub frame: u64,
    /// Per-camera camera → world poses at this frame, overriding the static ones; empty, or one entry per
    /// camera (`None` = use the static pose).
    pub world_from_camera: Vec<Option<Pose>>,
    /// Per hand (right = 0, left = 1): `None` if the frame has no record of the hand, otherwise one entry per
    /// camera.
    pub hands: [Option<Vec<CameraHandKeypoints>>; 2],
}

/// A take: rig plus frames, in increasing frame order.
#[derive(Clone, Debug, PartialEq)]
pub struct Take {
    /// Take name (used for the output file names).
    pub name: String,
    /// Cameras.
    pub cameras: Vec<TakeCamera>,
    /// Index of the ego camera in `cameras`.
    pub ego: usize,
    /// Frames.
    pub frames: Vec<TakeFrame>,
}

impl Take {
    /// Index of a camera by name.
    pub fn camera_index(&self, name: &str) -> Option<usize> {
        self.cameras.iter().position(|c| c.name == name)
    }

    /// The rig of one frame (world → camera poses resolved from the per-frame and static poses).
    pub fn frame_cameras(&self, frame: &TakeFrame) -> Vec<FrameCamera<'_>> {
        self.cameras
            .iter()
            .enumerate()
            .map(|(i, c)| {
                let world_from_camera = frame.world_from_camera.get(i).copied().flatten().or(c.world_from_camera);
                FrameCamera { camera: &c.camera, camera_from_world: world_from_camera.map(|p| p.inverse()) }
            })
            .collect()
    }

    /// The world → ego-camera pose at a frame, if known.
    pub fn ego_from_world(&self, frame: &TakeFrame) -> Option<Pose> {
        let static_pose = self.cameras.get(self.ego).and_then(|c| c.world_from_camera);
        frame.world_from_camera.get(self.ego).copied().flatten().or(static_pose).map(|p| p.inverse())
    }
}

/// Converts a camera's keypoints to the pixel array the triangulator takes, dropping keypoints that are not
/// finite or whose confidence is below `min_confidence`.
pub fn usable_keypoints(kp: &CameraHandKeypoints, min_confidence: f64) -> HandKeypoints {
    let mut out = [None; NUM_JOINTS];
    for (o, k) in out.iter_mut().zip(kp) {
        *o = k
            .filter(|k| k.pixel.x.is_finite() && k.pixel.y.is_finite())
            .filter(|k| k.confidence.is_none_or(|c| c >= min_confidence))
            .map(|k| k.pixel);
    }
    out
}
