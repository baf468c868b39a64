//! Per-joint plausibility checks that the paper's subset rule lacks (issue 15).
//!
//! The paper's rule accepts a joint whenever its reprojection error is under τ_c in every camera of the chosen
//! subset. A two-camera subset has no redundancy: an outlier that lies (almost) on the epipolar line of the
//! other view reprojects within τ_c in both views while the point lands centimetres to metres away along the
//! other camera's ray. The checks below catch such joints; each is named, has its thresholds in
//! [`Plausibility`] (a field of [`SelectionConfig`](crate::select::SelectionConfig)) and its own
//! [`MissingReason`] in the diagnostics (`HandEstimate::missing`, `TakeSummary::missing_joints`). A joint that
//! fails a check is output as missing, so the temporal gap filling may interpolate it from its neighbours.
//!
//! Per frame (in [`triangulate_hand`](crate::select::triangulate_hand), on the refined point of the chosen
//! subset; the subset selection itself is unchanged):
//! * **`cheirality`** — the point lies at least `min_depth_m` (2 cm) in front of every subset camera that
//!   observes the joint. (Fisheye models project a point behind the camera onto the pixel of its mirror
//!   image, cameras.md §2.1, so a reprojection test alone cannot see it.)
//! * **`depth_range`** — at most `max_ego_depth_m` (1.5 m: arm's reach, with margin) in front of the ego
//!   camera and at most `max_depth_m` (8 m) in front of any other subset camera.
//! * **`left_out_camera`** — when the subset has at most `left_out.max_subset_cameras` (2) cameras, the
//!   cameras the subset left out still testify. A left-out camera is a *witness* for the hand when it observes
//!   at least `min_witness_joints` (5) of the hand's output joints and at least `min_agreement` (50 %) of them
//!   reproject within its τ_c, i.e. the camera sees the same hand (it was left out for a few bad joints, not
//!   because it sees another hand or is mis-calibrated). A joint whose point reprojects more than
//!   `factor` (3) · τ_c away in a witness is output as missing: with two views the outlier may be in either
//!   subset view or in the witness, and nothing tells which, so the joint is not trusted. Measured on the
//!   issue-15 scenes (docs/triangulation-accuracy.md): this removes the near-epipolar joints that the bone
//!   check misses, at the cost of also removing joints whose witness observation is itself the outlier (they
//!   are usually refilled by gap filling).
//!
//! Per take (in [`triangulate_take`](crate::pipeline::triangulate_take), after all frames, before gap
//! filling; a direct call of `triangulate_hand` does not run them):
//! * **`bone_length`** — every bone (Ego-Exo4D parents) and the three nearly rigid palm spans between
//!   neighbouring finger bases ([`PALM_SPANS`]; they pin a finger base that moved along the sphere of its
//!   bones) are compared with the hand's own per-take estimate, the median of that link's length over the
//!   take's frames (after the per-frame checks). With fewer than
//!   `min_samples` (10) measurements, the prior range `prior_range_m` (0.5–12 cm) is used instead. A bone is
//!   bad when |L − L_ref| > max(`tolerance_fraction` (25 %) · L_ref, `tolerance_m` (8 mm)). Joints are then
//!   removed greedily: the joint with the most bad links minus good links (ties: most bad links, then the
//!   largest deviation) goes first, until no bad link remains, so one wrong joint does not take its good
//!   neighbours with it.
//! * **`velocity`** — a joint whose distance to *every* neighbouring frame that has it (the previous and the
//!   next, at most `max_frame_gap` (3) frames away) exceeds `max_speed_m_s` (3 m/s) · Δt + `slack_m` (2 cm),
//!   with Δt from frame numbers and `fps` (30).
//!
//! The `paper` preset ([`SelectionConfig::paper`](crate::select::SelectionConfig::paper)) turns every check
//! off ([`Plausibility::off`]) and reproduces the paper's rule exactly.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::error::{Result, TriangulationError};
use crate::joints::{JOINT_PARENTS, NUM_JOINTS};

/// Why a joint of a triangulated hand is missing in the output.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MissingReason {
    /// Fewer than two subset cameras observe it (or the DLT failed).
    Untriangulable,
    /// Its reprojection error exceeds τ_c in a subset camera (the paper's rule).
    Reprojection,
    /// Behind, or closer than `min_depth_m` to, a subset camera.
    Cheirality,
    /// Farther than the depth range allows in a subset camera.
    DepthRange,
    /// Reprojects wildly in a witness camera the two-camera subset left out.
    LeftOutCamera,
    /// Its bones disagree with the hand's per-take bone lengths.
    BoneLength,
    /// It moves faster than the velocity limit against both neighbouring frames.
    Velocity,
}

impl MissingReason {
    /// Every reason, in summary order.
    pub const ALL: [MissingReason; 7] = [
        MissingReason::Untriangulable,
        MissingReason::Reprojection,
        MissingReason::Cheirality,
        MissingReason::DepthRange,
        MissingReason::LeftOutCamera,
        MissingReason::BoneLength,
        MissingReason::Velocity,
    ];

    /// The snake_case name used in outputs.
    pub fn name(self) -> &'static str {
        match self {
            MissingReason::Untriangulable => "untriangulable",
            MissingReason::Reprojection => "reprojection",
            MissingReason::Cheirality => "cheirality",
            MissingReason::DepthRange => "depth_range",
            MissingReason::LeftOutCamera => "left_out_camera",
            MissingReason::BoneLength => "bone_length",
            MissingReason::Velocity => "velocity",
        }
    }

    /// Whether the reason comes from one of the plausibility checks (not from the paper's rule).
    pub fn is_plausibility(self) -> bool {
        !matches!(self, MissingReason::Untriangulable | MissingReason::Reprojection)
    }
}

/// The `left_out_camera` check (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct LeftOutCheck {
    /// Applies when the chosen subset has at most this many cameras (default 2).
    pub max_subset_cameras: usize,
    /// A joint is vetoed when its reprojection error in a witness exceeds `factor`·τ_c (default 3).
    pub factor: f64,
    /// A left-out camera is a witness when at least this fraction of the output joints it observes are
    /// within its τ_c (default 0.5) …
    pub min_agreement: f64,
    /// … and it observes at least this many output joints (default 5).
    pub min_witness_joints: usize,
}

impl Default for LeftOutCheck {
    fn default() -> Self {
        Self { max_subset_cameras: 2, factor: 3.0, min_agreement: 0.5, min_witness_joints: 5 }
    }
}

/// The `bone_length` check (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct BoneCheck {
    /// Relative tolerance around the per-take bone length (default 0.25).
    pub tolerance_fraction: f64,
    /// Absolute tolerance floor in metres (default 0.008).
    pub tolerance_m: f64,
    /// Fewest measurements of a bone for a per-take estimate (default 10); below it `prior_range_m` is used.
    pub min_samples: usize,
    /// Plausible bone lengths (metres) when the take has too few measurements (default 0.005–0.12).
    pub prior_range_m: [f64; 2],
}

impl Default for BoneCheck {
    fn default() -> Self {
        Self { tolerance_fraction: 0.25, tolerance_m: 0.008, min_samples: 10, prior_range_m: [0.005, 0.12] }
    }
}

/// The `velocity` check (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct VelocityCheck {
    /// Fastest plausible joint speed (m/s, default 3).
    pub max_speed_m_s: f64,
    /// Allowance for triangulation noise (metres, default 0.02).
    pub slack_m: f64,
    /// Frame rate of the take (default 30).
    pub fps: f64,
    /// Neighbours farther than this many frames are not used (default 3).
    pub max_frame_gap: u64,
}

impl Default for VelocityCheck {
    fn default() -> Self {
        Self { max_speed_m_s: 3.0, slack_m: 0.02, fps: 30.0, max_frame_gap: 3 }
    }
}

/// Thresholds of the plausibility checks; `None` turns a check off.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Plausibility {
    /// `cheirality`: least depth (metres) in every subset camera observing the joint (default 0.02).
    pub min_depth_m: Option<f64>,
    /// `depth_range`: greatest depth (metres) in the ego camera (default 1.5: arm's reach with margin).
    pub max_ego_depth_m: Option<f64>,
    /// `depth_range`: greatest depth (metres) in any other subset camera (default 8).
    pub max_depth_m: Option<f64>,
    /// `left_out_camera` (default on).
    pub left_out: Option<LeftOutCheck>,
    /// `bone_length`, per take (default on).
    pub bones: Option<BoneCheck>,
    /// `velocity`, per take (default on).
    pub velocity: Option<VelocityCheck>,
}

impl Default for Plausibility {
    fn default() -> Self {
        Self {
            min_depth_m: Some(0.02),
            max_ego_depth_m: Some(1.5),
            max_depth_m: Some(8.0),
            left_out: Some(LeftOutCheck::default()),
            bones: Some(BoneCheck::default()),
            velocity: Some(VelocityCheck::default()),
        }
    }
}

impl Plausibility {
    /// Every check off (the paper's rule).
    pub const fn off() -> Self {
        Self {
            min_depth_m: None,
            max_ego_depth_m: None,
            max_depth_m: None,
            left_out: None,
            bones: None,
            velocity: None,
        }
    }

    /// Whether any per-frame check is on.
    pub fn any_per_frame(&self) -> bool {
        self.min_depth_m.is_some()
            || self.max_ego_depth_m.is_some()
            || self.max_depth_m.is_some()
            || self.left_out.is_some()
    }

    /// Checks that every value is in range.
    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(TriangulationError::InvalidConfig(m));
        let pos = |v: Option<f64>| v.is_none_or(|v| v.is_finite() && v > 0.0);
        if !(pos(self.min_depth_m) && pos(self.max_ego_depth_m) && pos(self.max_depth_m)) {
            return bad("plausibility depths must be finite and > 0".into());
        }
        if let Some(l) = &self.left_out
            && !(l.factor.is_finite() && l.factor > 0.0 && (0.0..=1.0).contains(&l.min_agreement))
        {
            return bad(format!("left_out: factor must be > 0 and min_agreement in [0, 1], got {l:?}"));
        }
        if let Some(b) = &self.bones
            && !(b.tolerance_fraction >= 0.0
                && b.tolerance_m >= 0.0
                && b.tolerance_fraction.is_finite()
                && b.tolerance_m.is_finite()
                && b.prior_range_m[0] <= b.prior_range_m[1])
        {
            return bad(format!("bones: tolerances must be finite and ≥ 0 and the prior range ordered, got {b:?}"));
        }
        if let Some(v) = &self.velocity
            && !(v.max_speed_m_s > 0.0 && v.slack_m >= 0.0 && v.fps > 0.0 && v.max_speed_m_s.is_finite())
        {
            return bad(format!("velocity: speed and fps must be > 0 and slack ≥ 0, got {v:?}"));
        }
        Ok(())
    }
}

/// One hand's joints in one frame.
pub type HandJoints = [Option<Vector3<f64>>; NUM_JOINTS];

/// The palm spans between neighbouring finger bases (index–middle, middle–ring, ring–pinky MCP), which are
/// nearly rigid and pin the palm joints that a bone alone would not.
pub const PALM_SPANS: [(usize, usize); 3] = [(5, 9), (9, 13), (13, 17)];

/// Number of links the `bone_length` check compares: the 20 bones and the 3 palm spans.
pub const NUM_LINKS: usize = NUM_JOINTS - 1 + PALM_SPANS.len();

/// The links of the `bone_length` check, in a fixed order: the bones (parent, child) of the Ego-Exo4D
/// skeleton by child joint, then [`PALM_SPANS`].
pub fn links() -> impl Iterator<Item = (usize, usize)> {
    JOINT_PARENTS.iter().enumerate().filter_map(|(c, p)| p.map(|p| (p, c))).chain(PALM_SPANS)
}

/// Per-take link-length reference: for every link (in [`links`] order), the median length over the given
/// frames, or `None` when fewer than `min_samples` frames have both joints.
pub fn bone_reference(frames: &[HandJoints], min_samples: usize) -> [Option<f64>; NUM_LINKS] {
    let mut out = [None; NUM_LINKS];
    let mut lengths = Vec::with_capacity(frames.len());
    for (i, (p, c)) in links().enumerate() {
        lengths.clear();
        lengths.extend(frames.iter().filter_map(|f| Some((f[c]? - f[p]?).norm())));
        if lengths.len() >= min_samples.max(1) {
            lengths.sort_by(f64::total_cmp);
            let n = lengths.len();
            out[i] = Some(if n % 2 == 1 { lengths[n / 2] } else { 0.5 * (lengths[n / 2 - 1] + lengths[n / 2]) });
        }
    }
    out
}

/// The joints the `bone_length` check removes from one hand-frame (greedy, see the module docs).
pub fn bone_outliers(joints: &HandJoints, reference: &[Option<f64>; NUM_LINKS], check: &BoneCheck) -> u32 {
    // Deviation beyond tolerance of link `i` between joints `p` and `c`, 0 when within.
    let excess = |present: u32, i: usize, p: usize, c: usize| -> Option<f64> {
        if present & (1 << c) == 0 || present & (1 << p) == 0 {
            return None;
        }
        let l = (joints[c]? - joints[p]?).norm();
        let dev = match reference[i] {
            Some(r) => (l - r).abs() - (check.tolerance_fraction * r).max(check.tolerance_m),
            None => (check.prior_range_m[0] - l).max(l - check.prior_range_m[1]),
        };
        Some(dev.max(0.0))
    };
    let mut present: u32 = 0;
    for (j, p) in joints.iter().enumerate() {
        if p.is_some() {
            present |= 1 << j;
        }
    }
    let mut removed = 0u32;
    loop {
        let mut bad = [0i32; NUM_JOINTS];
        let mut good = [0i32; NUM_JOINTS];
        let mut dev = [0.0f64; NUM_JOINTS];
        for (i, (p, c)) in links().enumerate() {
            let Some(e) = excess(present, i, p, c) else { continue };
            for j in [p, c] {
                if e > 0.0 {
                    bad[j] += 1;
                    dev[j] += e;
                } else {
                    good[j] += 1;
                }
            }
        }
        let worst = (0..NUM_JOINTS).filter(|&j| bad[j] > 0).max_by(|&a, &b| {
            (bad[a] - good[a], bad[a]).cmp(&(bad[b] - good[b], bad[b])).then(dev[a].total_cmp(&dev[b]))
        });
        let Some(j) = worst else { break };
        present &= !(1 << j);
        removed |= 1 << j;
    }
    removed
}

/// The `velocity` check on one joint's track: `frames[i]` is the frame number of `track[i]` (increasing);
/// returns which entries it removes.
pub fn velocity_outliers(frames: &[u64], track: &[Option<Vector3<f64>>], check: &VelocityCheck) -> Vec<bool> {
    let n = track.len().min(frames.len());
    let mut out = vec![false; track.len()];
    let limit = |df: u64| check.max_speed_m_s * df as f64 / check.fps + check.slack_m;
    let mut prev: Option<usize> = None;
    for i in 0..n {
        let Some(p) = track[i] else { continue };
        let next = (i + 1..n).find(|&k| track[k].is_some());
        let mut neighbours = 0;
        let mut far = 0;
        for k in [prev, next].into_iter().flatten() {
            let df = frames[i].abs_diff(frames[k]);
            if df == 0 || df > check.max_frame_gap {
                continue;
            }
            let Some(q) = track[k] else { continue };
            neighbours += 1;
            if (p - q).norm() > limit(df) {
                far += 1;
            }
        }
        out[i] = neighbours > 0 && far == neighbours;
        prev = Some(i);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::joints::Hand;
    use crate::synthetic::hand_joints_local;

    fn hand() -> HandJoints {
        hand_joints_local(Hand::Right, 0.3, 0.2).map(Some)
    }

    #[test]
    fn one_wrong_joint_is_removed_alone() {
        let good = hand();
        let reference = bone_reference(&vec![good; 12], 10);
        let check = BoneCheck::default();
        assert_eq!(bone_outliers(&good, &reference, &check), 0);
        for j in [0, 4, 7, 13] {
            let mut h = good;
            h[j] = h[j].map(|p| p + Vector3::new(0.0, 0.0, 0.2));
            assert_eq!(bone_outliers(&h, &reference, &check), 1 << j, "joint {j}");
        }
        // Without a per-take estimate the prior range catches a joint metres away.
        let none = [None; NUM_LINKS];
        let mut h = good;
        h[8] = h[8].map(|p| p + Vector3::new(3.0, 0.0, 0.0));
        assert_eq!(bone_outliers(&h, &none, &check), 1 << 8);
    }

    #[test]
    fn velocity_flags_the_jump_not_its_neighbours() {
        let frames: Vec<u64> = (0..6).collect();
        let mut track: Vec<Option<Vector3<f64>>> =
            (0..6).map(|i| Some(Vector3::new(0.01 * i as f64, 0.0, 0.0))).collect();
        track[3] = Some(Vector3::new(0.5, 0.0, 0.0));
        track[0] = Some(Vector3::new(-1.0, 0.0, 0.0));
        let out = velocity_outliers(&frames, &track, &VelocityCheck::default());
        assert_eq!(out, vec![true, false, false, true, false, false]);
        // A lone frame with no neighbour within the gap is kept.
        let out = velocity_outliers(&[0, 10], &[Some(Vector3::zeros()), Some(Vector3::x())], &VelocityCheck::default());
        assert_eq!(out, vec![false, false]);
    }
}
