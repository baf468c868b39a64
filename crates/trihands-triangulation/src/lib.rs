//! # trihands-triangulation
//!
//! The TriHands multi-view hand triangulation pipeline (paper, Algorithm 1, stages 3–4), at dataset scale:
//! per frame and hand, DLT on undistorted normalised coordinates for every camera subset that contains the
//! ego camera, the paper's subset rule, a Huber refinement on pixel residuals of the full camera models, then
//! temporal gap filling, per-take parquet outputs and sharded, idempotent multi-take runs.
//!
//! ## Modules
//! * [`dlt`] — DLT exactly as OpenCV / aniposelib (no normalisation or weights); three solvers.
//! * [`refine`] — component-wise Huber refinement (Levenberg–Marquardt, analytic Jacobians).
//! * [`select`] — the per-hand, per-frame subset search and drop reasons.
//! * [`plausibility`] — the per-joint plausibility checks and their missing-joint reasons (issue 15).
//! * [`temporal`] — linear gap filling (≤ 12 frames).
//! * [`pipeline`] — a whole take (rayon over frames) and its summary.
//! * [`take`], [`io`], [`batch`] — the take representation, readers (trihands take directory, Ego-Exo4D hand
//!   annotations), parquet/summary writers, manifests and `--shard i/n` runs (rayon over takes).
//! * [`take_parquet`] — reading a take's parquet back (the input of `trihands mano fit`).
//! * [`egoexo_raw`] — a raw Ego-Exo4D take (gopro_calibs.csv, Aria calibration, MPS trajectory, timesync.csv)
//!   with a 2-D detector's keypoints.
//! * [`synthetic`] — a seeded synthetic rig (Aria Fisheye624 ego camera on a moving head, 4–5 GoPro-like
//!   fisheye exo cameras) with two hands and realistic corruptions, for tests, benches and the demo.
//! * [`joints`] — the Ego-Exo4D 21-joint order.
//!
//! ## Conventions
//! * Units metres and pixels; integer pixel coordinates are pixel centres (cameras.md §1).
//! * Poses follow trihands-geometry: `world_from_camera` maps camera-frame points into the world. DLT
//!   projections are world → camera `[R|t]`, observations the camera model's `normalized` (x/z, y/z).
//! * Camera subsets are bit masks over a frame's camera indices (bit i = camera i of the take).
//! * Hands: right = index 0, left = 1; joints in Ego-Exo4D order (0 wrist, 1–4 thumb, …, 17–20 pinky).
//!
//! ## How the paper's open points are settled (cameras.md §6.5); all are [`select::SelectionConfig`] fields
//! * **Threshold** τ_c = `threshold_fraction` (0.01) · max(H_c, W_c), measured in **raw (distorted) pixels** of
//!   camera c's own model — the space the 2-D keypoints live in — after reprojecting the subset's DLT point
//!   through the full model. (Undistorted pixels are not used: they depend on an arbitrary new K.)
//! * **What 95 % counts** (`counting`): by default **per joint** — a joint passes when its error is under τ_c in
//!   *every* subset camera that observes it, and ≥ `min_joint_fraction` (0.95) of the joints must pass. With 21
//!   joints that is ⌈0.95·21⌉ = 20, so exactly one joint may fail. Alternatives: `per_camera` (each subset camera
//!   has ≥ 95 % of its observed joints under τ_c) and `pooled` (≥ 95 % of all observations of the subset).
//! * **Untriangulable joints** (fewer than 2 observing subset cameras) count as **failures** by default
//!   (`untriangulable_joint_fails`), so the denominator is always all 21 joints; with `false` they are left out
//!   of the denominator. Under `per_camera`/`pooled` they count as failed observations of the cameras that see
//!   them.
//! * **Which cameras are candidates**: a camera takes part if it has a pose for the frame and observes at least
//!   `min_camera_joints` (1) joints of the hand; a camera that sees nothing would add nothing but a count.
//!   The ego camera must be a candidate (otherwise the hand is dropped: `ego_not_observed`).
//! * **Size first**: the largest valid subset wins; the number of cameras is the subset size.
//! * **Ties** between equally large valid subsets (`tie_break`): the **lowest mean pixel reprojection error**
//!   over the subset's observations, then the lower bit mask.
//! * **Selection is on DLT points**; the Huber refinement (δ = `huber.delta_px` = 2 px) runs only on the winner.
//!   A joint that failed the threshold in the winner is output as missing unless `keep_failed_joints`.
//! * **Huber** is component-wise on the u and v pixel residuals (scipy's `loss="huber"` with `f_scale = δ`,
//!   cameras.md §6.4), minimised per joint by LM that only accepts cost-decreasing steps, so the refined cost
//!   never exceeds the DLT start.
//! * **Search** (`search`): largest sizes first, stopping after the first size that has a valid subset (all
//!   subsets of that size are evaluated, so ties are broken exactly as an exhaustive search would);
//!   `exhaustive` evaluates all 2^(C−1) − 1 subsets and gives the same answer. Either way a subset is rejected
//!   as soon as its failures exceed what the 95 % rule allows (the denominators are known before any DLT), and
//!   the joints that failed in earlier subsets of the hand are tried first, so an invalid subset usually costs
//!   two or three DLTs instead of 21; valid subsets are always evaluated in full.
//! * **Gap filling** ([`temporal`]): gaps of ≤ `max_gap` (12) frames between two frames that have the joint are
//!   filled linearly per joint; gaps are measured in frame numbers; leading/trailing gaps stay missing; filled
//!   joints are flagged. Keypoints below `min_confidence` (default 0: all kept) are ignored.
//!
//! ## Presets: `robust` (default) and `paper`
//! The default [`SelectionConfig`] adds per-joint plausibility checks to the paper's rule ([`plausibility`]:
//! cheirality, depth range, left-out cameras of two-view subsets, per-take bone lengths, velocity), each with
//! its own [`plausibility::MissingReason`] in `HandEstimate::missing` and `TakeSummary::missing_joints`.
//! [`SelectionConfig::paper`] / [`TakeConfig::paper`] (`trihands triangulate --preset paper`) turn them off and
//! reproduce the paper's rule exactly. Accuracy per rig size: docs/triangulation-accuracy.md.
//!
//! ## Drop reasons
//! `not_annotated` (no record of the hand), `ego_pose_missing`, `ego_not_observed`, `too_few_cameras`
//! (< `min_cameras` candidates), `no_valid_subset`. Non-finite keypoints are treated as missed detections.
//!
//! ## Example: one hand in one frame
//! The ego camera (index 0, an Aria Fisheye624) and two exo GoPros (Kannala–Brandt) see a right hand;
//! [`triangulate_hand`] picks the largest camera subset that meets the reprojection rule and refines the joints.
//! ```
//! use nalgebra::{Point3, Vector3};
//! use trihands_geometry::CameraModel;
//! use trihands_triangulation::select::{FrameCamera, HandOutcome};
//! use trihands_triangulation::synthetic::{ego_camera, exo_camera, hand_joints_local, look_at};
//! use trihands_triangulation::{Hand, SelectionConfig, triangulate_hand};
//!
//! let hand_centre = Vector3::new(0.0, 0.4, 1.0);
//! let joints_in_world = hand_joints_local(Hand::Right, 0.3, 0.2).map(|j| j + hand_centre);
//! let models = [ego_camera().unwrap(), exo_camera().unwrap(), exo_camera().unwrap()];
//! let eyes = [Vector3::new(0.0, 0.0, 1.6), Vector3::new(1.5, 0.5, 1.5), Vector3::new(-1.5, 0.8, 1.4)];
//! let cameras: Vec<FrameCamera> = models
//!     .iter()
//!     .zip(&eyes)
//!     .map(|(camera, eye)| FrameCamera { camera, camera_from_world: Some(look_at(eye, &hand_centre, 0.0).inverse()) })
//!     .collect();
//! // The 2-D keypoints a detector would give (here: exact projections).
//! let keypoints: Vec<_> = cameras
//!     .iter()
//!     .map(|c| {
//!         let camera_from_world = c.camera_from_world.unwrap();
//!         joints_in_world.map(|j| c.camera.project_in_image(&(camera_from_world * Point3::from(j)).coords))
//!     })
//!     .collect();
//!
//! let HandOutcome::Estimated(hand) = triangulate_hand(&cameras, 0, &keypoints, &SelectionConfig::default()).unwrap()
//! else {
//!     panic!("dropped")
//! };
//! assert_eq!(hand.num_cameras(), 3);
//! for (estimate, truth) in hand.joints.iter().zip(&joints_in_world) {
//!     assert!((estimate.unwrap() - truth).norm() < 1e-6);
//! }
//! ```

pub mod accuracy;
pub mod batch;
pub mod dlt;
pub mod egoexo_raw;
pub mod error;
pub mod io;
pub mod joints;
pub mod pipeline;
pub mod plausibility;
pub mod refine;
pub mod select;
pub mod synthetic;
pub mod take;
pub mod take_parquet;
pub mod temporal;

pub use error::{Result, TriangulationError};
pub use joints::{Hand, NUM_JOINTS};
pub use pipeline::{TakeConfig, TakeResult, TakeSummary, triangulate_take};
pub use select::{DropReason, HandEstimate, HandOutcome, SelectionConfig, triangulate_hand};
pub use take::Take;
