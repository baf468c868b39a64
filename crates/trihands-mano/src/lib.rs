//! # trihands-mano
//!
//! The MANO hand model for trihands (paper Algorithm 1 stage 5 and "action space alignment"): loading model
//! files, the forward pass, batched IK from triangulated keypoints, the human tool frame, hand-quality
//! metrics and calibrated keypoint noise.
//!
//! ## Conventions
//! * Units: metres and radians. Poses are `b_from_a` ([`trihands_geometry::Pose`]).
//! * Model files: `.npz` (canonical; stored or deflated, dense `J_regressor`) or a chumpy-free `.pkl`
//!   (Python-2 layout with latin1 strings, or a Python-3 pickle). The pickle reader ([`pickle`]) is data-only:
//!   it never resolves or calls a pickled global. A chumpy object (the official release's `shapedirs`) gives
//!   [`ManoError::Chumpy`] with conversion instructions. Left models: `shapedirs[:, 0, :]` is negated on load
//!   by default (smplx issue #48, as HaWoR does); the side is guessed from `LEFT` in the file name.
//! * Forward pass: exactly smplx 0.1.28 `lbs` in `f64`: shape blend, joints regressed from the shaped unposed
//!   mesh, Rodrigues (exact, without smplx's `1e-8` epsilon), pose blend with `vec(R_j − I)`, forward
//!   kinematics, LBS, then translation. The root rotates about the wrist joint `J_0(β)`. smplx rounds the
//!   model through float32, so the golden test tolerance is 1e-6 m (observed ≈ 7e-9 m).
//! * Hand pose: axis-angle (45) or PCA (`c · hands_components[:k]`, rows are components); `flat_hand_mean =
//!   true` means no `hands_mean` is added (HaWoR/manopth), `false` adds it (smplx default). Parameters carry
//!   their convention ([`ManoParams::flat_hand_mean`]); [`ManoParams::to_axis_angle`] converts.
//! * 21 keypoints: 16 joints + smplx/HaWoR fingertip vertices 744/320/443/554/671 (thumb, index, middle, ring,
//!   pinky), computed in "MANO + tips" order; [`keypoints`] converts to and from Ego-Exo4D (= OpenPose) order.
//! * Joint frames: `G_j` with rotation `R_0⋯R_j` (own rotation included) and origin at the posed joint; all
//!   identity rotations at rest.
//! * IK ([`ik`]): Levenberg–Marquardt with analytic Jacobians over global orientation, hand pose (axis-angle or
//!   PCA), optional translation and shape, per-keypoint weights (0 = missing), zero-mean pose/shape priors,
//!   rayon over frames or warm start from the previous frame; every frame gets a [`FitReport`].
//! * Sequence fit ([`sequence`]): one β per take and hand, per-frame pose and translation, a second-difference
//!   smoothness term; Levenberg–Marquardt on the whole sequence with faer's sparse Cholesky, initialised from
//!   the per-frame fit, split into runs at gaps in the frame indices.
//! * Tool frame ([`tool`]): middle1 (joint 4, middle MCP) frame composed with a fixed rotation to the TCP
//!   convention `z` = toward the fingertips, `x` = out of the palm, `y` = toward the thumb (right hand).
//! * Metrics ([`metrics`]): root-aligned MPJPE, PA-MPJPE (similarity Procrustes), W-MPJPE (rigid alignment on
//!   the first two frames of each segment), WA-MPJPE (similarity alignment on the whole segment).
//! * Noise ([`noise`]): per-keypoint, per-axis Gaussian fitted between two label sources; injection at k·σ from
//!   a seeded ChaCha8 generator.
//! * Keypoint files ([`io`]): the JSON / CSV format that `trihands mano fit` reads for one hand.
//! * Estimator starts ([`estimator`]): the IK start from a single-view estimator's MANO pose (un-mirrored
//!   for left hands, rotated into the fit's frame, the wrist placed on the target's).
//! * Takes ([`take_fit`]): both hands of a triangulated take's parquet fitted, every input row kept (invalid
//!   ones marked), written as a fit parquet with parameters, per-frame fit errors and tool poses.
//!
//! ## Example: forward pass and IK
//! Load a model, pose it, and fit MANO parameters back to its 21 keypoints (the repository's synthetic
//! model stands in for `MANO_RIGHT.pkl` here, whose licence keeps it out of the repository).
//! ```
//! use nalgebra::Vector3;
//! use trihands_mano::ik::initial_guess;
//! use trihands_mano::{HandPose, IkOptions, IkSolver, IkTarget, ManoModel, ManoParams};
//!
//! let model = ManoModel::load(concat!(env!("CARGO_MANIFEST_DIR"), "/../../fixtures/mano/synthetic_mano_right.npz"))
//!     .unwrap();
//! let mut finger_pose = vec![0.0; 45];
//! finger_pose[2] = 0.4; // bend the index MCP
//! let truth = ManoParams {
//!     global_orient: Vector3::new(0.2, -0.1, 0.3),
//!     hand_pose: HandPose::AxisAngle(finger_pose),
//!     transl: Vector3::new(0.05, 0.0, 0.4),
//!     ..ManoParams::rest()
//! };
//! // 21 keypoints in metres: 16 joints and 5 fingertips, "MANO + tips" order.
//! let keypoints = model.forward_keypoints(&truth).unwrap();
//!
//! let target = IkTarget::new(keypoints);
//! let solver = IkSolver::new(&model, IkOptions::default()).unwrap();
//! let fit = solver.fit_frame(&target, &initial_guess(&model, &target, true).unwrap()).unwrap();
//! assert!(fit.report.mean_error < 1e-3, "{:?}", fit.report);
//! ```

pub mod error;
pub mod estimator;
pub mod forward;
pub mod ik;
pub mod io;
pub mod keypoints;
pub mod metrics;
pub mod model;
pub mod noise;
pub mod npz;
pub mod pickle;
pub mod sequence;
pub mod take_fit;
pub mod tool;

pub use error::{ManoError, Result};
pub use forward::{HandPose, ManoOutput, ManoParams};
pub use ik::{BatchSummary, FitReport, FitStatus, FrameFit, IkOptions, IkSolver, IkTarget, PoseSpace};
pub use keypoints::{KeypointOrder, NUM_KEYPOINTS};
pub use model::{LoadOptions, ManoModel, Side};
pub use sequence::{SequenceFit, SequenceOptions, SequenceReport, SequenceSolver};
