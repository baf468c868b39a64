//! IK starts from a single-view estimator's MANO pose (issue 17: the HaWoR-style initialisation the paper needs
//! because IK "often fails from random initialization").
//!
//! A WiLoR/HaMeR-style estimator sees every hand as a right hand: left-hand crops are mirrored (x → −x) before
//! the network, so its pose of a left hand is the pose of the mirrored (right) hand. Mirroring a rotation by
//! `M = diag(−1, 1, 1)` maps `R` to `M R M`, whose axis-angle is `(x, y, z) → (x, −y, −z)`
//! ([`mirror_axis_angle`], its own inverse). Applied to the global orientation and every finger joint, it turns
//! the estimator's output for a mirrored left hand into the pose of trihands' *left* model: trihands' left model
//! is the mirror image of the right one once `shapedirs[:, 0, :]` is negated on load (the official
//! `MANO_LEFT`'s sign bug, see [`crate::model::LoadOptions`]), so the left model's joints at the un-mirrored
//! pose are the right model's joints at the estimator's pose mirrored, β included (tested in
//! `tests/left_mirror.rs`).
//!
//! [`EstimatorPose`] holds the estimator's parameters in one camera's frame (`keypoints.jsonl`'s `mano_init`,
//! already un-mirrored for left hands); [`EstimatorPose::rotated`] expresses them in the fit's frame, and
//! [`estimator_start`] builds the IK start from them: global orientation and hand pose as given (the
//! flat-hand convention: the per-joint rotations the model applies; the IK projects them onto its PCA basis
//! when it fits in PCA space), β as given, and the translation that puts the model's wrist on the target's.

use nalgebra::{Rotation3, Vector3};

use crate::error::{ManoError, Result};
use crate::forward::{HandPose, ManoParams};
use crate::ik::IkTarget;
use crate::keypoints::NUM_KEYPOINTS;
use crate::model::{HAND_POSE_DIM, ManoModel, NUM_BETAS};

/// An estimator's MANO parameters of one hand in one frame (no translation: single-view estimators give a
/// weak-perspective or crop camera, not a metric position the fit could use).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EstimatorPose {
    /// Root rotation (axis-angle) in the frame the pose is expressed in.
    pub global_orient: Vector3<f64>,
    /// 45 axis-angle values of joints 1..15 as the model applies them (flat-hand convention).
    pub hand_pose: Vec<f64>,
    /// Shape β.
    pub betas: [f64; NUM_BETAS],
}

impl EstimatorPose {
    /// From the three arrays of a `mano_init` record: 3, 45 and 10 finite values (fewer betas are zero-padded,
    /// as smplx does).
    pub fn new(global_orient: &[f64], hand_pose: &[f64], betas: &[f64]) -> Result<Self> {
        if global_orient.len() != 3 || hand_pose.len() != HAND_POSE_DIM || betas.len() > NUM_BETAS {
            return Err(ManoError::InvalidInput(format!(
                "an estimator pose has 3 global_orient, 45 hand_pose and at most 10 betas values (got {}, {}, {})",
                global_orient.len(),
                hand_pose.len(),
                betas.len()
            )));
        }
        if !global_orient.iter().chain(hand_pose).chain(betas).all(|v| v.is_finite()) {
            return Err(ManoError::InvalidInput("an estimator pose holds a NaN or infinity".into()));
        }
        let mut b = [0.0; NUM_BETAS];
        b[..betas.len()].copy_from_slice(betas);
        Ok(Self {
            global_orient: Vector3::new(global_orient[0], global_orient[1], global_orient[2]),
            hand_pose: hand_pose.to_vec(),
            betas: b,
        })
    }

    /// The same hand expressed in another frame: `frame_from_camera` rotates the pose's frame into it (the root
    /// rotation becomes `frame_from_camera · R`; the finger pose is relative to the root and unchanged).
    pub fn rotated(&self, frame_from_camera: &Rotation3<f64>) -> Self {
        let r = frame_from_camera * Rotation3::new(self.global_orient);
        Self { global_orient: r.scaled_axis(), ..self.clone() }
    }

    /// The pose of the mirrored hand ([`mirror_axis_angle`] on the root and every finger joint).
    pub fn mirrored(&self) -> Self {
        Self {
            global_orient: mirror_axis_angle(&self.global_orient),
            hand_pose: mirror_hand_pose(&self.hand_pose),
            betas: self.betas,
        }
    }
}

/// The axis-angle of the mirror image `M R M` (`M = diag(−1, 1, 1)`) of the rotation `v`: `(x, −y, −z)`.
pub fn mirror_axis_angle(v: &Vector3<f64>) -> Vector3<f64> {
    Vector3::new(v.x, -v.y, -v.z)
}

/// [`mirror_axis_angle`] on every joint of a hand pose (a multiple of 3 values).
pub fn mirror_hand_pose(pose: &[f64]) -> Vec<f64> {
    pose.iter().enumerate().map(|(i, v)| if i % 3 == 0 { *v } else { -v }).collect()
}

/// The IK start from an estimator's pose (already in the target's frame): root, fingers and β as given
/// (`flat_hand_mean = true`), translated so that the model's wrist lands on the target's wrist; without a
/// target wrist, so that the centroid of the valid keypoints matches; with no valid keypoint, no translation.
pub fn estimator_start(model: &ManoModel, pose: &EstimatorPose, target: &IkTarget) -> Result<ManoParams> {
    let mut params = ManoParams {
        global_orient: pose.global_orient,
        hand_pose: HandPose::AxisAngle(pose.hand_pose.clone()),
        betas: pose.betas,
        transl: Vector3::zeros(),
        flat_hand_mean: true,
    };
    let kp = model.forward_keypoints(&params)?;
    let valid: Vec<usize> = (0..NUM_KEYPOINTS).filter(|&i| target.weights[i] > 0.0).collect();
    params.transl = if target.weights[0] > 0.0 {
        target.keypoints[0] - kp[0]
    } else if valid.is_empty() {
        Vector3::zeros()
    } else {
        valid.iter().map(|&i| target.keypoints[i] - kp[i]).sum::<Vector3<f64>>() / valid.len() as f64
    };
    Ok(params)
}

#[cfg(test)]
mod tests {
    use super::*;

    const MODEL: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../fixtures/mano/synthetic_mano_right.npz");

    #[test]
    fn mirroring_is_the_conjugation_by_the_x_reflection() {
        let v = Vector3::new(0.3, -0.7, 1.1);
        let m = nalgebra::Matrix3::from_diagonal(&Vector3::new(-1.0, 1.0, 1.0));
        let expected = m * Rotation3::new(v).into_inner() * m;
        assert!((Rotation3::new(mirror_axis_angle(&v)).into_inner() - expected).amax() < 1e-14);
        assert_eq!(mirror_axis_angle(&mirror_axis_angle(&v)), v);
        assert_eq!(mirror_hand_pose(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]), vec![1.0, -2.0, -3.0, 4.0, -5.0, -6.0]);
    }

    #[test]
    fn the_start_puts_the_wrist_on_the_target_and_rotates_the_root() {
        let model = ManoModel::load(MODEL).unwrap();
        let hand: Vec<f64> = (0..45).map(|i| 0.02 * (i as f64).sin()).collect();
        let pose = EstimatorPose::new(&[0.4, -0.2, 0.9], &hand, &[0.5, -0.3]).unwrap();
        assert_eq!(pose.betas[1], -0.3);
        assert_eq!(pose.betas[2], 0.0);
        let truth = ManoParams {
            global_orient: pose.global_orient,
            hand_pose: HandPose::AxisAngle(hand.clone()),
            betas: pose.betas,
            transl: Vector3::new(0.1, -0.05, 0.6),
            flat_hand_mean: true,
        };
        let mut target = IkTarget::new(model.forward_keypoints(&truth).unwrap());
        let start = estimator_start(&model, &pose, &target).unwrap();
        assert!((start.transl - truth.transl).amax() < 1e-12, "{:?}", start.transl);
        // Without the wrist, the centroid of the other keypoints (the same here: the pose is exact).
        target.weights[0] = 0.0;
        let start = estimator_start(&model, &pose, &target).unwrap();
        assert!((start.transl - truth.transl).amax() < 1e-12);
        // A pose in camera c, rotated into frame f, is the hand rotated by f_from_c.
        let f_from_c = Rotation3::new(Vector3::new(0.0, 1.2, -0.4));
        let r = pose.rotated(&f_from_c);
        let want = f_from_c * Rotation3::new(pose.global_orient);
        assert!((Rotation3::new(r.global_orient).into_inner() - want.into_inner()).amax() < 1e-12);
        assert_eq!(r.hand_pose, pose.hand_pose);
        assert!(EstimatorPose::new(&[0.0; 3], &[0.0; 44], &[]).is_err());
        assert!(EstimatorPose::new(&[f64::NAN, 0.0, 0.0], &[0.0; 45], &[]).is_err());
    }
}
