//! trihands-sim: a synthetic tabletop world in which the whole trihands pipeline runs end to end.
//!
//! * [`scene`]: the table, tablecloths and rigid bodies with colours and textures;
//! * [`render`]: a ray-casting renderer through any [`trihands_geometry::CameraModel`] (the human's
//!   fisheye, the robot's pinhole ego and wrist cameras), so the paper's image-space scale mismatch is
//!   real in the images; [`overlay`] draws reprojected hands on frames;
//! * [`task`]: the tasks (Pick, Pull), their train/test environments, grasp attachment and success checks;
//! * [`motion`]: scripted tool trajectories with natural variation, shared by the human and the robot expert;
//! * [`human`]: a scripted MANO hand, a moving head, exo cameras and detector-like 2-D keypoints;
//! * [`robot`]: the Piper expert (LeRobot v3.0 demonstrations) and closed-loop execution on the simulated
//!   CAN arm;
//! * [`real_layout`]: one human take in the raw Ego-Exo4D layout and a joint-space Piper dataset (LeRobot
//!   v3.0), the inputs of the real-data stages;
//! * [`stats`] and [`rollout`]: the paper's evaluation statistics and rollout logs.
//!
//! This crate never depends on the policy (or burn): closed-loop evaluation takes any [`robot::Controller`].
#![warn(missing_docs)]

pub mod error;
pub mod human;
pub mod motion;
pub mod overlay;
pub mod real_layout;
pub mod render;
pub mod robot;
pub mod rollout;
pub mod scene;
pub mod stats;
pub mod task;

pub use error::{Result, SimError};
