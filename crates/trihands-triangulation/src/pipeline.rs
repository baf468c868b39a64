//! Whole-take triangulation: per frame and hand subset selection + refinement (rayon over frames), then gap
//! filling per joint, then ego-camera coordinates and a summary.

use std::collections::BTreeMap;

use nalgebra::{Point3, Vector3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::Result;
use crate::joints::{Hand, NUM_JOINTS};
use crate::plausibility::{HandJoints, MissingReason, Plausibility, bone_outliers, bone_reference, velocity_outliers};
use crate::select::{
    DropReason, HandEstimate, HandKeypoints, HandOutcome, NO_KEYPOINTS, SelectionConfig, triangulate_hand,
};
use crate::take::{Take, usable_keypoints};
use crate::temporal::{DEFAULT_MAX_GAP, fill_gaps};

/// Parameters of the whole-take pipeline.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct TakeConfig {
    /// Per-frame triangulation and subset selection.
    pub selection: SelectionConfig,
    /// Longest gap (frames) filled by linear interpolation (default 12; 0 disables filling).
    pub max_gap: usize,
    /// Keypoints with a confidence below this are ignored (default 0: keep all; keypoints without a
    /// confidence are always kept).
    pub min_confidence: f64,
}

impl Default for TakeConfig {
    fn default() -> Self {
        Self { selection: SelectionConfig::default(), max_gap: DEFAULT_MAX_GAP, min_confidence: 0.0 }
    }
}

impl TakeConfig {
    /// The paper's rule without the plausibility checks ([`SelectionConfig::paper`]).
    pub fn paper() -> Self {
        Self { selection: SelectionConfig::paper(), ..Self::default() }
    }
}

/// The result for one hand in one frame.
#[derive(Clone, Debug, PartialEq)]
pub struct HandFrameResult {
    /// Frame number.
    pub frame: u64,
    /// Which hand.
    pub hand: Hand,
    /// The per-frame outcome (before gap filling).
    pub outcome: HandOutcome,
    /// World joints after gap filling.
    pub joints_world: [Option<Vector3<f64>>; NUM_JOINTS],
    /// The same joints in the ego camera frame (`None` where the ego pose is unknown).
    pub joints_ego: [Option<Vector3<f64>>; NUM_JOINTS],
    /// Which joints were filled by interpolation.
    pub interpolated: [bool; NUM_JOINTS],
}

impl HandFrameResult {
    /// The estimate, if the frame was triangulated.
    pub fn estimate(&self) -> Option<&HandEstimate> {
        match &self.outcome {
            HandOutcome::Estimated(e) => Some(e),
            HandOutcome::Dropped(_) => None,
        }
    }

    /// Whether any joint was filled by interpolation.
    pub fn is_interpolated(&self) -> bool {
        self.interpolated.iter().any(|b| *b)
    }

    /// Whether any joint is present in the output.
    pub fn has_output(&self) -> bool {
        self.joints_world.iter().any(|j| j.is_some())
    }
}

/// Percentiles of a sample.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Percentiles {
    /// Median.
    pub p50: f64,
    /// 90th percentile.
    pub p90: f64,
    /// 99th percentile.
    pub p99: f64,
    /// Maximum.
    pub max: f64,
}

impl Percentiles {
    /// Nearest-rank percentiles of `values` (NaN are skipped; all zero when empty).
    pub fn of(values: &mut [f64]) -> Self {
        let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
        if v.is_empty() {
            return Self::default();
        }
        v.sort_by(f64::total_cmp);
        let at = |q: f64| v[(((q * v.len() as f64).ceil() as usize).max(1) - 1).min(v.len() - 1)];
        Self { p50: at(0.5), p90: at(0.9), p99: at(0.99), max: v[v.len() - 1] }
    }
}

/// Summary of one take.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TakeSummary {
    /// Take name.
    pub take: String,
    /// Frames in the input.
    pub frames_in: usize,
    /// Hand-frames in the input (frames × 2).
    pub hand_frames_in: usize,
    /// Hand-frames triangulated by a valid subset.
    pub hand_frames_triangulated: usize,
    /// Hand-frames filled by interpolation (dropped, but inside a short gap).
    pub hand_frames_interpolated: usize,
    /// Hand-frames with output joints (triangulated + interpolated).
    pub hand_frames_out: usize,
    /// Dropped hand-frames by reason (before gap filling).
    pub dropped: BTreeMap<String, usize>,
    /// Number of triangulated hand-frames by the size of the chosen subset.
    pub camera_count_histogram: BTreeMap<usize, usize>,
    /// Per-camera mean reprojection errors (px) of the triangulated hand-frames, over all cameras used.
    pub reprojection_px: Percentiles,
    /// Huber cost summed over the take, at the DLT start and after refinement.
    pub huber_cost_dlt: f64,
    /// Huber cost after refinement.
    pub huber_cost_refined: f64,
    /// Missing joints of the triangulated hand-frames by reason (before gap filling; the plausibility
    /// checks' reasons included).
    #[serde(default)]
    pub missing_joints: BTreeMap<String, usize>,
}

/// All results of one take.
#[derive(Clone, Debug, PartialEq)]
pub struct TakeResult {
    /// Camera names in index order (the bit order of the subset masks).
    pub camera_names: Vec<String>,
    /// One row per frame and hand, frame-major, right hand first.
    pub rows: Vec<HandFrameResult>,
    /// The summary.
    pub summary: TakeSummary,
}

/// Triangulates a take (see the module docs).
pub fn triangulate_take(take: &Take, cfg: &TakeConfig) -> Result<TakeResult> {
    cfg.selection.validate()?;
    let per_frame: Vec<[HandOutcome; 2]> = take
        .frames
        .par_iter()
        .map(|frame| {
            let cams = take.frame_cameras(frame);
            let mut out =
                [HandOutcome::Dropped(DropReason::NotAnnotated), HandOutcome::Dropped(DropReason::NotAnnotated)];
            for hand in Hand::BOTH {
                let Some(obs) = &frame.hands[hand.index()] else { continue };
                let mut kps: Vec<HandKeypoints> = vec![NO_KEYPOINTS; cams.len()];
                for (slot, kp) in kps.iter_mut().zip(obs) {
                    *slot = usable_keypoints(kp, cfg.min_confidence);
                }
                out[hand.index()] = triangulate_hand(&cams, take.ego, &kps, &cfg.selection)?;
            }
            Ok(out)
        })
        .collect::<Result<_>>()?;
    let frames: Vec<u64> = take.frames.iter().map(|f| f.frame).collect();
    let mut per_frame = per_frame;
    take_level_checks(&frames, &mut per_frame, &cfg.selection.plausibility);
    let mut rows = Vec::with_capacity(2 * frames.len());
    let mut summary = TakeSummary {
        take: take.name.clone(),
        frames_in: frames.len(),
        hand_frames_in: 2 * frames.len(),
        ..TakeSummary::default()
    };
    let mut tracks: [Vec<[Option<Vector3<f64>>; NUM_JOINTS]>; 2] = [Vec::new(), Vec::new()];
    for outcomes in &per_frame {
        for hand in Hand::BOTH {
            let joints = match &outcomes[hand.index()] {
                HandOutcome::Estimated(e) => e.joints,
                HandOutcome::Dropped(_) => [None; NUM_JOINTS],
            };
            tracks[hand.index()].push(joints);
        }
    }
    let mut filled: [Vec<[bool; NUM_JOINTS]>; 2] =
        [vec![[false; NUM_JOINTS]; frames.len()], vec![[false; NUM_JOINTS]; frames.len()]];
    if cfg.max_gap > 0 {
        for h in 0..2 {
            for j in 0..NUM_JOINTS {
                let mut track: Vec<Option<Vector3<f64>>> = tracks[h].iter().map(|f| f[j]).collect();
                let flags = fill_gaps(&frames, &mut track, cfg.max_gap);
                for (i, (p, fl)) in track.into_iter().zip(flags).enumerate() {
                    tracks[h][i][j] = p;
                    filled[h][i][j] = fl;
                }
            }
        }
    }
    let mut reproj = Vec::new();
    for (i, frame) in take.frames.iter().enumerate() {
        let ego_from_world = take.ego_from_world(frame);
        for hand in Hand::BOTH {
            let h = hand.index();
            let outcome = per_frame[i][h].clone();
            let joints_world = tracks[h][i];
            let mut joints_ego = [None; NUM_JOINTS];
            if let Some(pose) = ego_from_world {
                for (e, w) in joints_ego.iter_mut().zip(&joints_world) {
                    *e = w.map(|p| (pose * Point3::from(p)).coords);
                }
            }
            match &outcome {
                HandOutcome::Estimated(e) => {
                    summary.hand_frames_triangulated += 1;
                    *summary.camera_count_histogram.entry(e.num_cameras()).or_default() += 1;
                    reproj.extend(e.reprojection_px.iter().copied().filter(|v| v.is_finite()));
                    summary.huber_cost_dlt += e.dlt_cost;
                    summary.huber_cost_refined += e.refined_cost;
                    for r in e.missing.iter().flatten() {
                        *summary.missing_joints.entry(r.name().to_string()).or_default() += 1;
                    }
                }
                HandOutcome::Dropped(r) => *summary.dropped.entry(r.name().to_string()).or_default() += 1,
            }
            let row = HandFrameResult {
                frame: frame.frame,
                hand,
                outcome,
                joints_world,
                joints_ego,
                interpolated: filled[h][i],
            };
            if row.estimate().is_none() && row.is_interpolated() {
                summary.hand_frames_interpolated += 1;
            }
            if row.has_output() {
                summary.hand_frames_out += 1;
            }
            rows.push(row);
        }
    }
    summary.reprojection_px = Percentiles::of(&mut reproj);
    Ok(TakeResult { camera_names: take.cameras.iter().map(|c| c.name.clone()).collect(), rows, summary })
}

/// The per-take plausibility checks (`bone_length`, then `velocity`; [`crate::plausibility`]) on the
/// per-frame outcomes, in place. The estimates' `reprojection_px` keep their per-frame values.
fn take_level_checks(frames: &[u64], per_frame: &mut [[HandOutcome; 2]], plaus: &Plausibility) {
    let remove = |e: &mut HandEstimate, j: usize, reason: MissingReason| {
        e.joints[j] = None;
        e.missing[j] = Some(reason);
    };
    for h in 0..2 {
        if let Some(check) = &plaus.bones {
            let hands: Vec<HandJoints> = per_frame
                .iter()
                .filter_map(|o| match &o[h] {
                    HandOutcome::Estimated(e) => Some(e.joints),
                    HandOutcome::Dropped(_) => None,
                })
                .collect();
            let reference = bone_reference(&hands, check.min_samples);
            for o in per_frame.iter_mut() {
                if let HandOutcome::Estimated(e) = &mut o[h] {
                    let out = bone_outliers(&e.joints, &reference, check);
                    for j in (0..NUM_JOINTS).filter(|j| out & (1 << j) != 0) {
                        remove(e, j, MissingReason::BoneLength);
                    }
                }
            }
        }
        if let Some(check) = &plaus.velocity {
            for j in 0..NUM_JOINTS {
                let track: Vec<Option<Vector3<f64>>> = per_frame
                    .iter()
                    .map(|o| match &o[h] {
                        HandOutcome::Estimated(e) => e.joints[j],
                        HandOutcome::Dropped(_) => None,
                    })
                    .collect();
                let out = velocity_outliers(frames, &track, check);
                for (o, bad) in per_frame.iter_mut().zip(out) {
                    if let (true, HandOutcome::Estimated(e)) = (bad, &mut o[h]) {
                        remove(e, j, MissingReason::Velocity);
                    }
                }
            }
        }
    }
}

/// Mean per-joint position error (MPJPE, metres) of estimated joints against ground truth, and how many
/// joints entered the mean.
pub fn mpjpe<'a>(
    pairs: impl IntoIterator<Item = (&'a [Option<Vector3<f64>>; NUM_JOINTS], &'a [Vector3<f64>; NUM_JOINTS])>,
) -> (f64, usize) {
    let (mut s, mut n) = (0.0, 0usize);
    for (est, gt) in pairs {
        for (e, g) in est.iter().zip(gt) {
            if let Some(e) = e {
                s += (e - g).norm();
                n += 1;
            }
        }
    }
    (if n > 0 { s / n as f64 } else { f64::NAN }, n)
}
