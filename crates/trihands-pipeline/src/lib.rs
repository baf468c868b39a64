//! trihands-pipeline: the pipeline's stages as library functions, for real data.
//!
//! Each stage reads the files the previous one wrote and writes typed files of its own, so every stage
//! runs alone (from the `trihands` CLI, an example, or a downstream crate) and a run is resumable stage by
//! stage. Every stage takes a serde config ([`config`]: JSON or TOML, every field defaulted) whose defaults
//! the CLI's `--print-config` writes out in full.
//!
//! | stage | reads | writes |
//! |---|---|---|
//! | [`detect`] | a trihands take (`take.json`) + per-camera mp4s or frame folders + ONNX models | `keypoints.jsonl` (2-D joints, scores, boxes, MANO initialisation) |
//! | [`triangulate`] | a raw Ego-Exo4D take (`egoexo_take.json`, calibrations, detector keypoints) | triangulation parquet |
//! | [`fit`] (mano fit) | triangulation parquet | MANO parameters, fit errors and camera-frame tool poses (parquet) |
//! | build human ([`human`]) | tool poses + the take's ego calibration and video | LeRobot v3.0 human training set (extent-matched images, scale alignment) |
//! | import robot ([`robot_import`]; [`joint_space`] for Piper joint recordings) | LeRobot v2.1/v3.0 robot dataset (TCP or joint space) | LeRobot v3.0 robot training set |
//! | [`train`] | human and robot training sets | a run folder: resumable `last/`, selected `best/` checkpoint |
//! | [`act`] | checkpoint + observation file | an action chunk in robot units |
//! | [`deploy`] | checkpoint + the arm and its cameras (or the simulated ones) | closed-loop episodes, rollouts as LeRobot v3.0 |
#![warn(missing_docs)]

pub mod act;
pub mod config;
pub mod deploy;
pub mod detect;
pub mod error;
pub mod fit;
pub mod fit_init;
pub mod human;
pub mod joint_space;
pub mod pose_file;
pub mod presets;
pub mod robot_import;
pub mod train;
pub mod triangulate;

pub use error::{PipelineError, Result};
