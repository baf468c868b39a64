//! The fit stage's estimator initialisation (`init = "estimator"`, issue 17 item 5): the IK of each hand-frame
//! starts from the single-view estimator's MANO pose that `trihands detect` writes into the take's
//! `keypoints.jsonl`, instead of the rest hand rigidly aligned to the palm.
//!
//! A `keypoints.jsonl` line may carry `"mano_init": {"global_orient": [3], "hand_pose": [45], "betas": [10]}`:
//! axis-angle in that line's camera frame, already un-mirrored for left hands (see
//! [`trihands_mano::estimator`]), the hand pose in the flat-hand convention. For each frame and hand:
//! * **which camera**: the ego camera's line when it has a `mano_init` (the fit's own frame, no camera pose
//!   needed for an ego-frame fit); otherwise the other camera whose line has the highest mean keypoint
//!   confidence (keypoints without a confidence count as 1; ties go to the camera listed first in
//!   `take.json`), since a confident 2-D estimate comes with the more reliable 3-D pose. A camera whose pose
//!   at that frame is unknown (or, for an ego-frame fit, whose ego pose is unknown) is passed over.
//! * **frame**: the root rotation is rotated into the fit's frame with the take's camera poses:
//!   `ego_from_camera = ego_from_world · world_from_camera` for the ego camera frame ([`KeypointFrame`]),
//!   `world_from_camera` for the world frame; the finger pose and β are used as given.
//! * **fallback**: a hand-frame with no usable `mano_init` starts from the rest-pose guess; [`InitCounts`]
//!   counts each case.

use std::collections::BTreeMap;
use std::io::BufRead;
use std::path::Path;

use nalgebra::Rotation3;
use serde::{Deserialize, Serialize};
use trihands_mano::estimator::EstimatorPose;
use trihands_mano::take_fit::KeypointFrame;
use trihands_triangulation::io::read_trihands_take;
use trihands_triangulation::joints::Hand;
use trihands_triangulation::take_parquet::HandFrameRow;

use crate::error::{PipelineError, Result};

/// How the fit stage starts each hand-frame's IK.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FitInit {
    /// The rest hand rigidly aligned to the target's palm (or the previous frame's fit with `warm_start`).
    #[default]
    Rest,
    /// The estimator's MANO pose from the take's `keypoints.jsonl` (`mano_init`), where there is one.
    Estimator,
}

/// Where the starts of one hand came from (estimator initialisation).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct InitCounts {
    /// Rows with joints (the ones the fit may use a start for).
    pub rows: usize,
    /// Started from the ego camera's `mano_init`.
    pub ego_camera: usize,
    /// Started from another camera's `mano_init`, rotated into the fit's frame.
    pub other_camera: usize,
    /// No line of that frame and hand had a `mano_init`: rest-pose start.
    pub missing: usize,
    /// Only cameras whose pose at that frame is unknown had one: rest-pose start.
    pub no_camera_pose: usize,
}

#[derive(Deserialize)]
struct InitLine {
    frame: u64,
    camera: String,
    hand: String,
    #[serde(default)]
    keypoints: Vec<Option<Vec<f64>>>,
    #[serde(default)]
    mano_init: Option<ManoInitRecord>,
}

#[derive(Deserialize)]
struct ManoInitRecord {
    global_orient: Vec<f64>,
    hand_pose: Vec<f64>,
    #[serde(default)]
    betas: Vec<f64>,
}

struct Candidate {
    camera: usize,
    confidence: f64,
    pose: EstimatorPose,
}

/// The estimator starts of a take's rows (`rows` from its triangulation parquet, `take_dir` the trihands take
/// directory it was triangulated from), in the fit's `frame`: one entry per row (`None`: rest-pose start), and
/// the counts per hand (right, left). Errors name the file and line.
pub fn estimator_starts(
    take_dir: &Path,
    rows: &[HandFrameRow],
    frame: KeypointFrame,
) -> Result<(Vec<Option<EstimatorPose>>, [InitCounts; 2])> {
    let take = read_trihands_take(take_dir)?;
    let path = take_dir.join("keypoints.jsonl");
    let file = std::fs::File::open(&path).map_err(|e| PipelineError::io(&path, e))?;
    let mut found: BTreeMap<(u64, usize), Vec<Candidate>> = BTreeMap::new();
    for (i, line) in std::io::BufReader::new(file).lines().enumerate() {
        let bad = |m: String| PipelineError::input(&path, format!("line {}: {m}", i + 1));
        let line = line.map_err(|e| PipelineError::io(&path, e))?;
        if line.trim().is_empty() {
            continue;
        }
        let rec: InitLine = serde_json::from_str(&line).map_err(|e| bad(e.to_string()))?;
        let Some(init) = rec.mano_init else { continue };
        let hand = Hand::parse(&rec.hand).ok_or_else(|| bad(format!("unknown hand {:?}", rec.hand)))?;
        let camera = take.camera_index(&rec.camera).ok_or_else(|| bad(format!("unknown camera {:?}", rec.camera)))?;
        let pose = EstimatorPose::new(&init.global_orient, &init.hand_pose, &init.betas)
            .map_err(|e| bad(format!("mano_init: {e}")))?;
        let conf: Vec<f64> = rec
            .keypoints
            .iter()
            .flatten()
            .map(|k| k.get(2).copied().unwrap_or(1.0))
            .filter(|c| c.is_finite())
            .collect();
        let confidence = if conf.is_empty() { 0.0 } else { conf.iter().sum::<f64>() / conf.len() as f64 };
        found.entry((rec.frame, hand.index())).or_default().push(Candidate { camera, confidence, pose });
    }
    let frame_index: BTreeMap<u64, usize> = take.frames.iter().enumerate().map(|(i, f)| (f.frame, i)).collect();
    let mut counts = [InitCounts::default(); 2];
    let mut starts = Vec::with_capacity(rows.len());
    for row in rows {
        if !row.has_joints() {
            starts.push(None);
            continue;
        }
        let c = &mut counts[row.hand.index()];
        c.rows += 1;
        let Some(mut cands) = found.remove(&(row.frame, row.hand.index())) else {
            c.missing += 1;
            starts.push(None);
            continue;
        };
        // Ego first, then by confidence (descending), then take order: a stable sort keeps the file's order
        // only among equal keys, so the camera index is part of the key.
        cands.sort_by(|a, b| {
            (b.camera == take.ego)
                .cmp(&(a.camera == take.ego))
                .then(b.confidence.total_cmp(&a.confidence))
                .then(a.camera.cmp(&b.camera))
        });
        let take_frame = frame_index.get(&row.frame).map(|&i| &take.frames[i]);
        let rig = take_frame.map(|f| take.frame_cameras(f));
        let ego_from_world = take_frame.and_then(|f| take.ego_from_world(f));
        let fit_from_camera = |camera: usize| -> Option<Rotation3<f64>> {
            if camera == take.ego && frame == KeypointFrame::EgoCamera {
                return Some(Rotation3::identity());
            }
            let world_from_camera = rig.as_ref()?.get(camera)?.camera_from_world?.inverse();
            Some(match frame {
                KeypointFrame::World => world_from_camera.rotation.to_rotation_matrix(),
                KeypointFrame::EgoCamera => (ego_from_world? * world_from_camera).rotation.to_rotation_matrix(),
            })
        };
        let chosen = cands.iter().find_map(|cand| fit_from_camera(cand.camera).map(|r| (cand, r)));
        match chosen {
            Some((cand, r)) => {
                if cand.camera == take.ego {
                    c.ego_camera += 1;
                } else {
                    c.other_camera += 1;
                }
                starts.push(Some(cand.pose.rotated(&r)));
            }
            None => {
                c.no_camera_pose += 1;
                starts.push(None);
            }
        }
    }
    Ok((starts, counts))
}
