//! The accuracy comparison of acceptance 2: the pipeline, plain all-camera DLT, and aniposelib's
//! `triangulate_ransac` (from a committed fixture) on the same synthetic scene (σ = 1 px, ≈ 10 % gross
//! outliers). Used by the `accuracy_table` example and the accuracy test.

use nalgebra::{Point3, Vector3};
use serde::{Deserialize, Serialize};
use trihands_geometry::CameraModel;

use crate::error::Result;
use crate::joints::NUM_JOINTS;
use crate::pipeline::{TakeConfig, triangulate_take};
use crate::select::{HandKeypoints, NO_KEYPOINTS, triangulate_all_cameras};
use crate::synthetic::{SceneConfig, SyntheticTake, generate};
use crate::take::usable_keypoints;

/// Frames of the accuracy scene.
pub const ACCURACY_FRAMES: usize = 40;
/// Seed of the accuracy scene.
pub const ACCURACY_SEED: u64 = 2026;

/// The accuracy scene.
pub fn accuracy_scene() -> Result<SyntheticTake> {
    generate(&SceneConfig::noisy_with_outliers(ACCURACY_FRAMES, ACCURACY_SEED))
}

/// Per frame and hand (right, left) estimated joints.
pub type Estimates = Vec<[[Option<Vector3<f64>>; NUM_JOINTS]; 2]>;

/// aniposelib's result on the accuracy scene, as committed in `fixtures/triangulation/accuracy_aniposelib.json`.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ReferenceEstimates {
    /// Sum of all ground-truth coordinates of the scene the reference was computed on (detects drift).
    pub gt_checksum: f64,
    /// Per frame, hand and joint: `[x, y, z]` or null.
    pub points: Vec<[Vec<Option<[f64; 3]>>; 2]>,
    /// Seconds aniposelib took.
    pub seconds: f64,
}

impl ReferenceEstimates {
    /// The estimates in this crate's layout.
    pub fn estimates(&self) -> Estimates {
        self.points
            .iter()
            .map(|hands| {
                let mut out = [[None; NUM_JOINTS]; 2];
                for (h, joints) in hands.iter().enumerate() {
                    for (j, p) in joints.iter().enumerate().take(NUM_JOINTS) {
                        out[h][j] = p.map(Vector3::from);
                    }
                }
                out
            })
            .collect()
    }
}

/// Sum of the ground-truth coordinates.
pub fn gt_checksum(s: &SyntheticTake) -> f64 {
    s.ground_truth.iter().flatten().flatten().map(|p| p.x + p.y + p.z).sum()
}

/// The pipeline's estimates.
pub fn pipeline_estimates(s: &SyntheticTake, cfg: &TakeConfig) -> Result<Estimates> {
    let res = triangulate_take(&s.take, cfg)?;
    let mut out = vec![[[None; NUM_JOINTS]; 2]; s.take.frames.len()];
    for (i, pair) in res.rows.chunks(2).enumerate() {
        for r in pair {
            if let Some(slot) = out.get_mut(i) {
                slot[r.hand.index()] = r.joints_world;
            }
        }
    }
    Ok(out)
}

/// Plain DLT with every camera that observes a joint.
pub fn all_camera_dlt_estimates(s: &SyntheticTake) -> Estimates {
    s.take
        .frames
        .iter()
        .map(|frame| {
            let cams = s.take.frame_cameras(frame);
            let mut out = [[None; NUM_JOINTS]; 2];
            for (h, slot) in out.iter_mut().enumerate() {
                let Some(obs) = &frame.hands[h] else { continue };
                let kps: Vec<HandKeypoints> = obs.iter().map(|k| usable_keypoints(k, 0.0)).collect();
                let kps = if kps.len() == cams.len() { kps } else { vec![NO_KEYPOINTS; cams.len()] };
                *slot = triangulate_all_cameras(&cams, &kps, crate::dlt::DltSolver::InverseIteration);
            }
            out
        })
        .collect()
}

/// Fraction of observations more than `px` pixels from the projection of the truth (the gross-outlier rate).
pub fn outlier_fraction(s: &SyntheticTake, px: f64) -> f64 {
    let (mut bad, mut all) = (0usize, 0usize);
    for (f, frame) in s.take.frames.iter().enumerate() {
        let cams = s.take.frame_cameras(frame);
        for h in 0..2 {
            let Some(obs) = &frame.hands[h] else { continue };
            for (c, kp) in obs.iter().enumerate() {
                let (Some(fc), Some(gt)) = (cams.get(c), s.ground_truth.get(f)) else { continue };
                let Some(pose) = fc.camera_from_world else { continue };
                for (j, k) in kp.iter().enumerate() {
                    let Some(k) = k else { continue };
                    all += 1;
                    let proj = fc.camera.project(&(pose * Point3::from(gt[h][j])).coords);
                    if proj.is_none_or(|p| (p - k.pixel).norm() > px) {
                        bad += 1;
                    }
                }
            }
        }
    }
    if all == 0 { 0.0 } else { bad as f64 / all as f64 }
}

/// MPJPE (metres) and count over the joints that **every** method estimated.
pub fn common_mpjpe(s: &SyntheticTake, methods: &[&Estimates]) -> Vec<(f64, usize)> {
    let mut sums = vec![(0.0, 0usize); methods.len()];
    for (f, gt) in s.ground_truth.iter().enumerate() {
        for h in 0..2 {
            for j in 0..NUM_JOINTS {
                let ests: Vec<Option<Vector3<f64>>> = methods
                    .iter()
                    .map(|m| m.get(f).and_then(|x| x[h][j]).filter(|p| p.iter().all(|v| v.is_finite())))
                    .collect();
                if ests.iter().all(|e| e.is_some()) {
                    for (k, e) in ests.iter().enumerate() {
                        if let Some(e) = e {
                            sums[k].0 += (e - gt[h][j]).norm();
                            sums[k].1 += 1;
                        }
                    }
                }
            }
        }
    }
    sums.into_iter().map(|(s, n)| (if n > 0 { s / n as f64 } else { f64::NAN }, n)).collect()
}

/// MPJPE (metres) and count over each method's own estimates.
pub fn own_mpjpe(s: &SyntheticTake, est: &Estimates) -> (f64, usize) {
    crate::pipeline::mpjpe(est.iter().zip(&s.ground_truth).flat_map(|(e, g)| e.iter().zip(g.iter())))
}

/// Rig sizes of the issue-15 scenes (cameras, the ego camera included).
pub const RIG_SIZES: [usize; 4] = [3, 4, 5, 6];
/// Frames of each issue-15 scene.
pub const RIG_FRAMES: usize = 90;
/// Seed of the issue-15 scene of rig size `n` is `RIG_SEED + n`.
pub const RIG_SEED: u64 = 1500;

/// The issue-15 scene of a rig of `num_cameras` cameras: σ = 1 px, ≈ 10 % gross outliers, and near-epipolar
/// outliers in two-view subsets on purpose ([`SceneConfig::epipolar_outliers`]).
pub fn rig_scene(num_cameras: usize) -> Result<SyntheticTake> {
    generate(&SceneConfig::epipolar_outliers(num_cameras, RIG_FRAMES, RIG_SEED + num_cameras as u64))
}

/// The committed aniposelib fixture of rig size `n`, relative to the repository root.
pub fn rig_fixture_path(num_cameras: usize) -> String {
    format!("fixtures/triangulation/rig{num_cameras}_aniposelib.json")
}

/// Error statistics (metres) of one method.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ErrorStats {
    /// Joints that entered.
    pub n: usize,
    /// Mean (MPJPE).
    pub mean: f64,
    /// Median.
    pub median: f64,
    /// 99th percentile (nearest rank).
    pub p99: f64,
    /// Maximum.
    pub max: f64,
}

impl ErrorStats {
    /// Statistics of a sample of errors (NaN when empty).
    pub fn of(errors: &[f64]) -> Self {
        if errors.is_empty() {
            return Self { n: 0, mean: f64::NAN, median: f64::NAN, p99: f64::NAN, max: f64::NAN };
        }
        let mut v = errors.to_vec();
        let p = crate::pipeline::Percentiles::of(&mut v);
        Self {
            n: errors.len(),
            mean: errors.iter().sum::<f64>() / errors.len() as f64,
            median: p.p50,
            p99: p.p99,
            max: p.max,
        }
    }
}

/// Per-joint errors (metres) of a method's own estimates.
pub fn own_errors(s: &SyntheticTake, est: &Estimates) -> Vec<f64> {
    let mut out = Vec::new();
    for (e, g) in est.iter().zip(&s.ground_truth) {
        for h in 0..2 {
            for j in 0..NUM_JOINTS {
                if let Some(p) = e[h][j].filter(|p| p.iter().all(|v| v.is_finite())) {
                    out.push((p - g[h][j]).norm());
                }
            }
        }
    }
    out
}

/// Per-joint errors (metres) of each method over the joints that **every** method estimated.
pub fn common_errors(s: &SyntheticTake, methods: &[&Estimates]) -> Vec<Vec<f64>> {
    let mut out = vec![Vec::new(); methods.len()];
    for (f, gt) in s.ground_truth.iter().enumerate() {
        for h in 0..2 {
            for j in 0..NUM_JOINTS {
                let ests: Vec<Option<Vector3<f64>>> = methods
                    .iter()
                    .map(|m| m.get(f).and_then(|x| x[h][j]).filter(|p| p.iter().all(|v| v.is_finite())))
                    .collect();
                if ests.iter().all(|e| e.is_some()) {
                    for (k, e) in ests.iter().enumerate() {
                        if let Some(e) = e {
                            out[k].push((e - gt[h][j]).norm());
                        }
                    }
                }
            }
        }
    }
    out
}

/// Which joints of a row are output (bit j = joint j) and Σ_j (j+1)·(x + 2y + 3z) over them, the checksum
/// `fixtures/triangulation/paper_selections.json` pins per hand-frame (`examples/paper_golden.rs` computes the
/// same). Compare the sums with a tolerance: the last bits of a float result may differ between builds.
pub fn joints_checksum(r: &crate::pipeline::HandFrameResult) -> (u32, f64) {
    let (mut mask, mut sum) = (0u32, 0.0);
    for (j, p) in r.joints_world.iter().enumerate() {
        if let Some(p) = p {
            mask |= 1 << j;
            sum += (j + 1) as f64 * (p.x + 2.0 * p.y + 3.0 * p.z);
        }
    }
    (mask, sum)
}
