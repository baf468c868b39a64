//! Parameters and the forward pass (shape blend, joint regression, pose blend, forward kinematics, LBS).
//!
//! The math is exactly smplx 0.1.28's `lbs.lbs` (see the crate docs), in `f64`.

// Index loops mirror the maths (joint / keypoint indices shared across several arrays).
#![allow(clippy::needless_range_loop)]

use nalgebra::{Matrix3, Rotation3, Vector3};

use crate::error::{ManoError, Result};
use crate::keypoints::NUM_KEYPOINTS;
use crate::model::{FINGERTIP_VERTICES, HAND_POSE_DIM, ManoModel, NUM_BETAS, NUM_JOINTS, PARENTS, POSE_FEATURE_DIM};
use trihands_geometry::Pose;
use trihands_geometry::transform::pose_from_parts;

/// The hand (finger) pose, joints 1..15.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(tag = "kind", content = "values", rename_all = "snake_case")]
pub enum HandPose {
    /// 45 axis-angle values (joints 1..15 in MANO order, 3 each).
    AxisAngle(Vec<f64>),
    /// `k ≤ 45` PCA coefficients: `hand_pose45 = c · hands_components[:k]`.
    Pca(Vec<f64>),
}

/// MANO parameters of one hand in one frame.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ManoParams {
    /// Root (wrist) rotation, axis-angle. The root rotates about the wrist joint `J_0(β)`, not the origin.
    pub global_orient: Vector3<f64>,
    /// Finger pose.
    pub hand_pose: HandPose,
    /// Shape coefficients β.
    pub betas: [f64; NUM_BETAS],
    /// Translation added to every vertex and joint after skinning.
    pub transl: Vector3<f64>,
    /// `true`: the full finger pose is `hand_pose` (HaWoR / manopth convention). `false`: `hands_mean` is
    /// added (smplx's default).
    pub flat_hand_mean: bool,
}

impl Default for ManoParams {
    fn default() -> Self {
        Self::rest()
    }
}

impl ManoParams {
    /// The flat rest pose: zero rotations, mean shape, no translation, `flat_hand_mean = true`.
    pub fn rest() -> Self {
        Self {
            global_orient: Vector3::zeros(),
            hand_pose: HandPose::AxisAngle(vec![0.0; HAND_POSE_DIM]),
            betas: [0.0; NUM_BETAS],
            transl: Vector3::zeros(),
            flat_hand_mean: true,
        }
    }

    /// The 45 axis-angle values of joints 1..15 *as the model sees them* (PCA expanded, mean added if
    /// `flat_hand_mean` is false).
    pub fn full_hand_pose(&self, model: &ManoModel) -> Result<[f64; HAND_POSE_DIM]> {
        let mut out = [0.0; HAND_POSE_DIM];
        match &self.hand_pose {
            HandPose::AxisAngle(v) => {
                if v.len() != HAND_POSE_DIM {
                    return Err(ManoError::InvalidInput(format!(
                        "axis-angle hand_pose has {} values, expected 45",
                        v.len()
                    )));
                }
                out.copy_from_slice(v);
            }
            HandPose::Pca(c) => {
                let k = model.num_pca_components();
                if c.len() > k {
                    return Err(ManoError::InvalidInput(format!(
                        "{} PCA coefficients, the model has {k} components",
                        c.len()
                    )));
                }
                for (m, cm) in c.iter().enumerate() {
                    let row = &model.hands_components[m * HAND_POSE_DIM..(m + 1) * HAND_POSE_DIM];
                    for (o, r) in out.iter_mut().zip(row) {
                        *o += cm * r;
                    }
                }
            }
        }
        if !self.flat_hand_mean {
            for (o, m) in out.iter_mut().zip(&model.hands_mean) {
                *o += m;
            }
        }
        let finite = out.iter().all(|x| x.is_finite())
            && self.global_orient.iter().all(|x| x.is_finite())
            && self.transl.iter().all(|x| x.is_finite())
            && self.betas.iter().all(|x| x.is_finite());
        if !finite {
            return Err(ManoError::InvalidInput("MANO parameters hold a NaN or infinity".into()));
        }
        Ok(out)
    }

    /// The full 16-joint axis-angle pose (root first).
    pub fn full_pose(&self, model: &ManoModel) -> Result<[Vector3<f64>; NUM_JOINTS]> {
        let hand = self.full_hand_pose(model)?;
        let mut pose = [Vector3::zeros(); NUM_JOINTS];
        pose[0] = self.global_orient;
        for j in 1..NUM_JOINTS {
            pose[j] = Vector3::new(hand[3 * (j - 1)], hand[3 * (j - 1) + 1], hand[3 * (j - 1) + 2]);
        }
        Ok(pose)
    }

    /// The same hand expressed with an axis-angle `hand_pose` in the requested `flat_hand_mean` convention
    /// (converting between the conventions adds or removes `hands_mean`; PCA is expanded).
    pub fn to_axis_angle(&self, model: &ManoModel, flat_hand_mean: bool) -> Result<Self> {
        let mut hand = self.full_hand_pose(model)?;
        if !flat_hand_mean {
            for (o, m) in hand.iter_mut().zip(&model.hands_mean) {
                *o -= m;
            }
        }
        Ok(Self { hand_pose: HandPose::AxisAngle(hand.to_vec()), flat_hand_mean, ..self.clone() })
    }
}

/// Result of a full forward pass. Positions are in the parameters' frame (metres).
#[derive(Debug, Clone)]
pub struct ManoOutput {
    /// All 778 posed vertices.
    pub vertices: Vec<Vector3<f64>>,
    /// The 16 posed joints (MANO order).
    pub joints: [Vector3<f64>; NUM_JOINTS],
    /// 21 keypoints in "MANO + tips" order: the 16 joints, then the smplx fingertip vertices
    /// (thumb, index, middle, ring, pinky).
    pub keypoints: [Vector3<f64>; NUM_KEYPOINTS],
    /// Global frame of every joint: `frame_from_joint`, rotation `R_0 ⋯ R_j` (including joint j's own
    /// rotation), origin at the posed joint (translation included).
    pub joint_frames: [Pose; NUM_JOINTS],
}

/// Rodrigues' formula, exact (`a = ‖r‖`); the identity for `r = 0`.
#[inline]
pub(crate) fn rodrigues(r: &Vector3<f64>) -> Matrix3<f64> {
    Rotation3::new(*r).into_inner()
}

/// Per-frame kinematic state shared by the forward pass and the IK Jacobian.
#[derive(Debug, Clone)]
pub(crate) struct Kinematics {
    /// Local rotation of every joint.
    pub(crate) local: [Matrix3<f64>; NUM_JOINTS],
    /// World rotation `R_0 ⋯ R_j`.
    pub(crate) world: [Matrix3<f64>; NUM_JOINTS],
    /// Rest joints `J(β)`.
    pub(crate) rest: [Vector3<f64>; NUM_JOINTS],
    /// Posed joints *without* translation.
    pub(crate) posed: [Vector3<f64>; NUM_JOINTS],
    /// Pose feature `vec(R_j − I)` for j = 1..15.
    pub(crate) feature: [f64; POSE_FEATURE_DIM],
}

impl Kinematics {
    pub(crate) fn new(model: &ManoModel, pose: &[Vector3<f64>; NUM_JOINTS], betas: &[f64; NUM_BETAS]) -> Self {
        let rest = model.rest_joints(betas);
        let mut local = [Matrix3::identity(); NUM_JOINTS];
        for (l, r) in local.iter_mut().zip(pose) {
            *l = rodrigues(r);
        }
        let mut world = [Matrix3::identity(); NUM_JOINTS];
        let mut posed = [Vector3::zeros(); NUM_JOINTS];
        world[0] = local[0];
        posed[0] = rest[0];
        for j in 1..NUM_JOINTS {
            let p = PARENTS[j];
            world[j] = world[p] * local[j];
            posed[j] = posed[p] + world[p] * (rest[j] - rest[p]);
        }
        let mut feature = [0.0; POSE_FEATURE_DIM];
        for j in 1..NUM_JOINTS {
            let m = local[j] - Matrix3::identity();
            for r in 0..3 {
                for c in 0..3 {
                    feature[9 * (j - 1) + 3 * r + c] = m[(r, c)];
                }
            }
        }
        Self { local, world, rest, posed, feature }
    }

    /// The unposed (shape + pose blend) position of vertex `v`.
    #[inline]
    pub(crate) fn v_posed(&self, model: &ManoModel, betas: &[f64; NUM_BETAS], v: usize) -> Vector3<f64> {
        let mut p = model.v_template[v];
        for (l, b) in betas.iter().enumerate() {
            if *b != 0.0 {
                p += model.shapedir(v, l) * *b;
            }
        }
        let base = v * 3 * POSE_FEATURE_DIM;
        for c in 0..3 {
            let row = &model.posedirs[base + c * POSE_FEATURE_DIM..base + (c + 1) * POSE_FEATURE_DIM];
            p[c] += row.iter().zip(&self.feature).map(|(a, b)| a * b).sum::<f64>();
        }
        p
    }

    /// LBS of one unposed vertex (no translation).
    #[inline]
    pub(crate) fn skin(&self, model: &ManoModel, v: usize, v_posed: &Vector3<f64>) -> Vector3<f64> {
        let mut out = Vector3::zeros();
        for (b, &w) in model.weights[v].iter().enumerate() {
            if w != 0.0 {
                out += w * (self.world[b] * (v_posed - self.rest[b]) + self.posed[b]);
            }
        }
        out
    }
}

impl ManoModel {
    /// Full forward pass: all vertices, joints, 21 keypoints and joint frames.
    pub fn forward(&self, params: &ManoParams) -> Result<ManoOutput> {
        let pose = params.full_pose(self)?;
        let kin = Kinematics::new(self, &pose, &params.betas);
        let t = params.transl;
        let vertices: Vec<Vector3<f64>> =
            (0..self.v_template.len()).map(|v| kin.skin(self, v, &kin.v_posed(self, &params.betas, v)) + t).collect();
        let mut joints = [Vector3::zeros(); NUM_JOINTS];
        let mut joint_frames = [Pose::identity(); NUM_JOINTS];
        for j in 0..NUM_JOINTS {
            joints[j] = kin.posed[j] + t;
            joint_frames[j] = pose_from_parts(&Rotation3::from_matrix_unchecked(kin.world[j]), &joints[j]);
        }
        let mut keypoints = [Vector3::zeros(); NUM_KEYPOINTS];
        keypoints[..NUM_JOINTS].copy_from_slice(&joints);
        for (k, &v) in FINGERTIP_VERTICES.iter().enumerate() {
            keypoints[NUM_JOINTS + k] = vertices[v];
        }
        Ok(ManoOutput { vertices, joints, keypoints, joint_frames })
    }

    /// The 21 keypoints only ("MANO + tips" order), skinning just the five fingertip vertices.
    pub fn forward_keypoints(&self, params: &ManoParams) -> Result<[Vector3<f64>; NUM_KEYPOINTS]> {
        let pose = params.full_pose(self)?;
        let kin = Kinematics::new(self, &pose, &params.betas);
        let mut keypoints = [Vector3::zeros(); NUM_KEYPOINTS];
        for j in 0..NUM_JOINTS {
            keypoints[j] = kin.posed[j] + params.transl;
        }
        for (k, &v) in FINGERTIP_VERTICES.iter().enumerate() {
            keypoints[NUM_JOINTS + k] = kin.skin(self, v, &kin.v_posed(self, &params.betas, v)) + params.transl;
        }
        Ok(keypoints)
    }

    /// Global joint frames only (see [`ManoOutput::joint_frames`]).
    pub fn joint_frames(&self, params: &ManoParams) -> Result<[Pose; NUM_JOINTS]> {
        let pose = params.full_pose(self)?;
        let kin = Kinematics::new(self, &pose, &params.betas);
        let mut frames = [Pose::identity(); NUM_JOINTS];
        for j in 0..NUM_JOINTS {
            frames[j] =
                pose_from_parts(&Rotation3::from_matrix_unchecked(kin.world[j]), &(kin.posed[j] + params.transl));
        }
        Ok(frames)
    }
}
