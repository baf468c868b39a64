//! Per-frame, per-hand triangulation with the paper's camera-subset selection (Algorithm 1, stage 3).
//!
//! For every subset of the cameras that contains the ego camera and has at least `min_cameras` cameras,
//! each joint is triangulated by DLT (on undistorted normalised coordinates, [`crate::dlt`]) from the
//! subset's cameras that observe it, and reprojected through the full camera models. A subset is
//! *valid* when at least `min_joint_fraction` (95 %) of the joints meet the per-camera threshold
//! τ_c = `threshold_fraction`·max(H_c, W_c) (0.01). The largest valid subset wins; its joints are refined
//! with the Huber loss ([`crate::refine`]). See the crate docs for how every open point is settled.
//!
//! Speed without changing results: a subset stops being evaluated once it has more failures than the rule
//! allows, joints that failed in earlier subsets are tried first, and the mean error used for tie-breaks is
//! summed per joint in joint order, so the visiting order cannot change which subset wins.

use nalgebra::{Matrix3x4, Point3, Vector2, Vector3};
use serde::{Deserialize, Serialize};
use trihands_geometry::{AnyCamera, CameraModel, Pose};

use crate::dlt::{DltSolver, NormalTerm, triangulate_normal};
use crate::error::{Result, TriangulationError};
use crate::joints::NUM_JOINTS;
use crate::plausibility::{MissingReason, Plausibility};
use crate::refine::{HuberOptions, PixelView, refine_point};

/// Most cameras a rig may have (subsets are enumerated as bit masks: 2^(C−1) of them).
pub const MAX_CAMERAS: usize = 16;

/// 2-D keypoints of one hand in one camera (raw pixels); `None` for a missed or rejected detection.
pub type HandKeypoints = [Option<Vector2<f64>>; NUM_JOINTS];

/// A hand seen by no camera.
pub const NO_KEYPOINTS: HandKeypoints = [None; NUM_JOINTS];

/// How the "≥ 95 % of joints under the threshold" rule counts (cameras.md §6.5, first open point).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum InlierCounting {
    /// A joint passes when its reprojection error is under τ_c in *every* subset camera that observes it;
    /// ≥ 95 % of the joints must pass (default).
    #[default]
    PerJoint,
    /// Every camera of the subset must have ≥ 95 % of the joints it observes under its τ_c.
    PerCamera,
    /// ≥ 95 % of all (camera, joint) observations of the subset must be under τ_c.
    Pooled,
}

/// How subsets of equal size are ranked (cameras.md §6.5, last open point).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TieBreak {
    /// The lowest mean pixel reprojection error over the subset's observations (default); remaining ties go
    /// to the smaller camera-index bit mask.
    #[default]
    LowestMeanError,
    /// The first valid subset in bit-mask order.
    FirstInOrder,
}

/// How the subsets are searched. Both give the same answer.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SubsetSearch {
    /// Largest subsets first; stop after the first size that has a valid subset (default).
    #[default]
    LargestFirst,
    /// Evaluate all 2^(C−1) − 1 subsets (for benchmarking the worst case).
    Exhaustive,
}

/// Parameters of the per-hand triangulation.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SelectionConfig {
    /// τ_c = `threshold_fraction`·max(H_c, W_c), in raw pixels of camera c (default 0.01).
    pub threshold_fraction: f64,
    /// Fraction of joints that must meet the threshold (default 0.95: 20 of 21).
    pub min_joint_fraction: f64,
    /// How the fraction is counted.
    pub counting: InlierCounting,
    /// Whether a joint the subset cannot triangulate (< 2 observing cameras) counts as a failure
    /// (default true: the denominator is always all 21 joints).
    pub untriangulable_joint_fails: bool,
    /// Fewest cameras in a subset, the ego camera included (default 2).
    pub min_cameras: usize,
    /// A camera takes part only if it observes at least this many joints of the hand (default 1).
    pub min_camera_joints: usize,
    /// Ranking of equally large valid subsets.
    pub tie_break: TieBreak,
    /// Search order.
    pub search: SubsetSearch,
    /// Keep joints that failed the threshold in the chosen subset (default false: they are output as missing).
    pub keep_failed_joints: bool,
    /// Run the Huber refinement on the chosen subset (default true).
    pub refine: bool,
    /// Huber options (δ = 2 px by default).
    pub huber: HuberOptions,
    /// DLT solver.
    pub dlt: DltSolver,
    /// Per-joint plausibility checks (issue 15; [`crate::plausibility`]). On by default; [`Self::paper`]
    /// turns them off.
    pub plausibility: Plausibility,
}

impl Default for SelectionConfig {
    fn default() -> Self {
        Self {
            threshold_fraction: 0.01,
            min_joint_fraction: 0.95,
            counting: InlierCounting::PerJoint,
            untriangulable_joint_fails: true,
            min_cameras: 2,
            min_camera_joints: 1,
            tie_break: TieBreak::LowestMeanError,
            search: SubsetSearch::LargestFirst,
            keep_failed_joints: false,
            refine: true,
            huber: HuberOptions::default(),
            dlt: DltSolver::InverseIteration,
            plausibility: Plausibility::default(),
        }
    }
}

impl SelectionConfig {
    /// The robust configuration (the default): the paper's rule plus every plausibility check.
    pub fn robust() -> Self {
        Self::default()
    }

    /// The paper's rule exactly, without the plausibility checks (for reproducing and comparing with the
    /// paper): the same subsets and joints as before the checks existed.
    pub fn paper() -> Self {
        Self { plausibility: Plausibility::off(), ..Self::default() }
    }

    /// A named preset: `"robust"` (default) or `"paper"`.
    pub fn preset(name: &str) -> Option<Self> {
        match name {
            "robust" | "default" => Some(Self::robust()),
            "paper" => Some(Self::paper()),
            _ => None,
        }
    }

    /// Checks that every value is in range.
    pub fn validate(&self) -> Result<()> {
        self.plausibility.validate()?;
        let bad = |m: String| Err(TriangulationError::InvalidConfig(m));
        if !(self.threshold_fraction > 0.0 && self.threshold_fraction.is_finite()) {
            return bad(format!("threshold_fraction must be > 0, got {}", self.threshold_fraction));
        }
        if !(self.min_joint_fraction > 0.0 && self.min_joint_fraction <= 1.0) {
            return bad(format!("min_joint_fraction must be in (0, 1], got {}", self.min_joint_fraction));
        }
        if self.min_cameras < 2 {
            return bad(format!("min_cameras must be ≥ 2, got {}", self.min_cameras));
        }
        if !(self.huber.delta_px > 0.0 && self.huber.delta_px.is_finite()) {
            return bad(format!("huber.delta_px must be > 0, got {}", self.huber.delta_px));
        }
        Ok(())
    }
}

/// One camera of a frame: its model and, if known for this frame, its world → camera pose.
#[derive(Clone, Copy, Debug)]
pub struct FrameCamera<'a> {
    /// The camera model.
    pub camera: &'a AnyCamera,
    /// World → camera at this frame (`None`: no pose, so the camera cannot be used).
    pub camera_from_world: Option<Pose>,
}

/// Why a hand was not triangulated in a frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DropReason {
    /// The frame has no record for this hand at all.
    NotAnnotated,
    /// The ego camera's pose is unknown at this frame.
    EgoPoseMissing,
    /// The ego camera does not observe the hand (every subset must contain it).
    EgoNotObserved,
    /// Fewer than `min_cameras` cameras observe the hand.
    TooFewCameras,
    /// No subset meets the reprojection rule.
    NoValidSubset,
}

impl DropReason {
    /// Every reason, in summary order.
    pub const ALL: [DropReason; 5] = [
        DropReason::NotAnnotated,
        DropReason::EgoPoseMissing,
        DropReason::EgoNotObserved,
        DropReason::TooFewCameras,
        DropReason::NoValidSubset,
    ];

    /// The snake_case name used in outputs.
    pub fn name(self) -> &'static str {
        match self {
            DropReason::NotAnnotated => "not_annotated",
            DropReason::EgoPoseMissing => "ego_pose_missing",
            DropReason::EgoNotObserved => "ego_not_observed",
            DropReason::TooFewCameras => "too_few_cameras",
            DropReason::NoValidSubset => "no_valid_subset",
        }
    }
}

/// A triangulated hand.
#[derive(Clone, Debug, PartialEq)]
pub struct HandEstimate {
    /// Joints in the world frame; `None` where a joint could not be triangulated or failed the threshold
    /// (unless `keep_failed_joints`).
    pub joints: [Option<Vector3<f64>>; NUM_JOINTS],
    /// The chosen subset as a bit mask over the frame's camera indices.
    pub subset: u32,
    /// Mean pixel reprojection error of the output joints, per camera of the frame (NaN outside the subset or
    /// where the camera observes no output joint).
    pub reprojection_px: Vec<f64>,
    /// Joints that met the threshold in the chosen subset.
    pub inlier_joints: usize,
    /// Sum over joints of the Huber cost at the DLT start.
    pub dlt_cost: f64,
    /// Sum over joints of the Huber cost after refinement (≤ `dlt_cost`).
    pub refined_cost: f64,
    /// Subsets evaluated.
    pub subsets_evaluated: usize,
    /// Why each missing joint is missing (`None` for the output joints).
    pub missing: [Option<MissingReason>; NUM_JOINTS],
}

impl HandEstimate {
    /// Number of cameras in the chosen subset.
    pub fn num_cameras(&self) -> usize {
        self.subset.count_ones() as usize
    }
}

/// Result for one hand in one frame.
#[allow(clippy::large_enum_variant)] // Estimated is the common case; boxing it would cost an allocation per hand.
#[derive(Clone, Debug, PartialEq)]
pub enum HandOutcome {
    /// Triangulated.
    Estimated(HandEstimate),
    /// Dropped, with the reason.
    Dropped(DropReason),
}

struct PreparedCamera<'a> {
    index: usize,
    camera: &'a AnyCamera,
    pose: Pose,
    projection: Matrix3x4<f64>,
    threshold: f64,
    pixels: [Option<Vector2<f64>>; NUM_JOINTS],
    terms: [Option<NormalTerm>; NUM_JOINTS],
}

struct Candidate {
    mask: u32,
    valid: bool,
    mean_error: f64,
    points: [Option<Vector3<f64>>; NUM_JOINTS],
    pass: [bool; NUM_JOINTS],
}

#[allow(clippy::needless_range_loop)] // several per-joint arrays are indexed together
fn prepare<'a>(
    index: usize,
    fc: &FrameCamera<'a>,
    keypoints: &HandKeypoints,
    cfg: &SelectionConfig,
) -> Option<PreparedCamera<'a>> {
    let pose = fc.camera_from_world?;
    let m = pose.to_homogeneous();
    let projection: Matrix3x4<f64> = m.fixed_view::<3, 4>(0, 0).into_owned();
    let mut pixels = [None; NUM_JOINTS];
    let mut terms = [None; NUM_JOINTS];
    let mut count = 0;
    for j in 0..NUM_JOINTS {
        let Some(px) = keypoints[j].filter(|p| p.x.is_finite() && p.y.is_finite()) else { continue };
        let Some(n) = fc.camera.normalized(&px) else { continue };
        pixels[j] = Some(px);
        terms[j] = Some(NormalTerm::new(&projection, &n));
        count += 1;
    }
    if count < cfg.min_camera_joints.max(1) {
        return None;
    }
    let threshold = cfg.threshold_fraction * f64::from(fc.camera.image_size().max_side());
    Some(PreparedCamera { index, camera: fc.camera, pose, projection, threshold, pixels, terms })
}

fn required(fraction: f64, n: usize) -> usize {
    ((fraction * n as f64) - 1e-9).ceil().max(0.0) as usize
}

/// How many failures a subset may have before it is invalid, per counting rule: the denominators are known
/// before any DLT runs (they depend only on which subset cameras observe each joint), so a subset can be
/// rejected at the first failure over budget. Only valid subsets are ever chosen, so stopping early on the
/// others changes no result.
struct FailureBudget {
    joints: usize,
    observations: usize,
    cameras: [usize; MAX_CAMERAS],
}

fn allowed(fraction: f64, den: usize) -> usize {
    den - required(fraction, den).min(den)
}

/// The budget of `mask`, or `None` when the rule already fails (an empty denominator).
fn failure_budget(
    cams: &[PreparedCamera<'_>],
    mask: u32,
    observed: &[u32; NUM_JOINTS],
    cfg: &SelectionConfig,
) -> Option<FailureBudget> {
    let f = cfg.min_joint_fraction;
    let (mut joints, mut observations) = (0usize, 0usize);
    let mut cameras = [0usize; MAX_CAMERAS];
    for obs in observed {
        let seen = obs & mask;
        let n = seen.count_ones() as usize;
        if n < 2 && !cfg.untriangulable_joint_fails {
            continue;
        }
        joints += 1;
        observations += n;
        if cfg.counting == InlierCounting::PerCamera {
            for (k, c) in cameras.iter_mut().enumerate().take(cams.len()) {
                *c += usize::from(seen & (1 << k) != 0);
            }
        }
    }
    let budget = match cfg.counting {
        InlierCounting::PerJoint if joints == 0 => return None,
        InlierCounting::Pooled if observations == 0 => return None,
        InlierCounting::PerJoint => {
            FailureBudget { joints: allowed(f, joints), observations: usize::MAX, cameras: [usize::MAX; MAX_CAMERAS] }
        }
        InlierCounting::Pooled => FailureBudget {
            joints: usize::MAX,
            observations: allowed(f, observations),
            cameras: [usize::MAX; MAX_CAMERAS],
        },
        InlierCounting::PerCamera => {
            let mut out = [usize::MAX; MAX_CAMERAS];
            for k in (0..cams.len()).filter(|&k| mask & (1 << k) != 0) {
                if cameras[k] == 0 {
                    return None;
                }
                out[k] = allowed(f, cameras[k]);
            }
            FailureBudget { joints: usize::MAX, observations: usize::MAX, cameras: out }
        }
    };
    Some(budget)
}

fn invalid(mask: u32) -> Candidate {
    Candidate { mask, valid: false, mean_error: f64::INFINITY, points: [None; NUM_JOINTS], pass: [false; NUM_JOINTS] }
}

/// Triangulates every joint of subset `mask` and applies the reprojection rule, stopping as soon as the
/// subset is known to be invalid. Joints are visited in `order` (those that failed in earlier subsets of the
/// hand first, so an invalid subset is caught after few DLTs); the joints found failing are added to
/// `failed`. The order cannot change a result: validity is a count, and the mean error is summed per joint
/// in joint order.
#[allow(clippy::needless_range_loop)]
fn evaluate(
    cams: &[PreparedCamera<'_>],
    mask: u32,
    observed: &[u32; NUM_JOINTS],
    order: &[usize; NUM_JOINTS],
    failed: &mut u32,
    cfg: &SelectionConfig,
) -> Candidate {
    let Some(mut budget) = failure_budget(cams, mask, observed, cfg) else { return invalid(mask) };
    let mut points = [None; NUM_JOINTS];
    let mut pass = [false; NUM_JOINTS];
    let mut joint_err = [0.0; NUM_JOINTS];
    let mut err_n = 0usize;
    // Spends one failure of a budget; false once it is overdrawn.
    let spend = |left: &mut usize| match left.checked_sub(1) {
        Some(l) => {
            *left = l;
            true
        }
        None => false,
    };
    for &j in order {
        let seen = observed[j] & mask;
        let n = seen.count_ones();
        if n < 2 && !cfg.untriangulable_joint_fails {
            continue;
        }
        let point = if n >= 2 {
            let mut m = nalgebra::Matrix4::zeros();
            for k in 0..cams.len() {
                if seen & (1 << k) != 0
                    && let Some(t) = &cams[k].terms[j]
                {
                    m += t.0;
                }
            }
            triangulate_normal(&m, cfg.dlt)
        } else {
            None
        };
        let Some(x) = point else {
            // Every observation of an untriangulable joint fails.
            *failed |= 1 << j;
            let mut ok = spend(&mut budget.joints);
            for k in 0..cams.len() {
                if seen & (1 << k) != 0 {
                    ok &= spend(&mut budget.observations) && spend(&mut budget.cameras[k]);
                }
            }
            if !ok {
                return invalid(mask);
            }
            continue;
        };
        points[j] = Some(x);
        let mut all_ok = true;
        let xh = x.push(1.0);
        for k in 0..cams.len() {
            if seen & (1 << k) == 0 {
                continue;
            }
            let c = &cams[k];
            let Some(obs) = c.pixels[j] else { continue };
            let err = c.camera.project(&(c.projection * xh)).map_or(f64::INFINITY, |px| (px - obs).norm());
            if err <= c.threshold {
                joint_err[j] += err;
            } else {
                all_ok = false;
                *failed |= 1 << j;
                if !(spend(&mut budget.observations) && spend(&mut budget.cameras[k])) {
                    return invalid(mask);
                }
                joint_err[j] += if err.is_finite() { err } else { 1e6 };
            }
            err_n += 1;
        }
        if !all_ok && !spend(&mut budget.joints) {
            return invalid(mask);
        }
        pass[j] = all_ok;
    }
    let mean_error = if err_n > 0 { joint_err.iter().sum::<f64>() / err_n as f64 } else { f64::INFINITY };
    Candidate { mask, valid: true, mean_error, points, pass }
}

/// Moves the joints in `failed` to the front of `order`, keeping the relative order of both groups.
fn failed_first(order: &mut [usize; NUM_JOINTS], failed: u32) {
    let mut out = [0usize; NUM_JOINTS];
    let mut n = 0;
    for want_failed in [true, false] {
        for &j in order.iter() {
            if (failed & (1 << j) != 0) == want_failed {
                out[n] = j;
                n += 1;
            }
        }
    }
    *order = out;
}

fn better(a: &Candidate, b: &Candidate, tie: TieBreak) -> bool {
    let (sa, sb) = (a.mask.count_ones(), b.mask.count_ones());
    if sa != sb {
        return sa > sb;
    }
    match tie {
        TieBreak::LowestMeanError => a.mean_error < b.mean_error || (a.mean_error == b.mean_error && a.mask < b.mask),
        TieBreak::FirstInOrder => a.mask < b.mask,
    }
}

/// Triangulates one hand in one frame. `cameras[ego]` is the ego camera; `keypoints[c]` are the hand's
/// 2-D keypoints in camera `c` (same length as `cameras`).
pub fn triangulate_hand(
    cameras: &[FrameCamera<'_>],
    ego: usize,
    keypoints: &[HandKeypoints],
    cfg: &SelectionConfig,
) -> Result<HandOutcome> {
    if cameras.len() != keypoints.len() {
        return Err(TriangulationError::InvalidInput(format!(
            "{} cameras but keypoints for {}",
            cameras.len(),
            keypoints.len()
        )));
    }
    if cameras.len() > MAX_CAMERAS || ego >= cameras.len() {
        return Err(TriangulationError::InvalidInput(format!(
            "rig of {} cameras (at most {MAX_CAMERAS}) with ego index {ego}",
            cameras.len()
        )));
    }
    let Some(ego_fc) = cameras.get(ego) else {
        return Err(TriangulationError::InvalidInput(format!("no ego camera {ego}")));
    };
    if ego_fc.camera_from_world.is_none() {
        return Ok(HandOutcome::Dropped(DropReason::EgoPoseMissing));
    }
    // Prepared cameras, the ego camera first (bit 0 of the local masks).
    let mut prepared: Vec<PreparedCamera<'_>> = Vec::with_capacity(cameras.len());
    let Some(ego_cam) = prepare(ego, ego_fc, &keypoints[ego], cfg) else {
        return Ok(HandOutcome::Dropped(DropReason::EgoNotObserved));
    };
    prepared.push(ego_cam);
    for (i, (fc, kp)) in cameras.iter().zip(keypoints).enumerate() {
        if i != ego
            && let Some(p) = prepare(i, fc, kp, cfg)
        {
            prepared.push(p);
        }
    }
    let n = prepared.len();
    if n < cfg.min_cameras {
        return Ok(HandOutcome::Dropped(DropReason::TooFewCameras));
    }
    // Per joint, the (local) cameras that observe it.
    let mut observed = [0u32; NUM_JOINTS];
    for (k, c) in prepared.iter().enumerate() {
        for (j, o) in observed.iter_mut().enumerate() {
            if c.terms[j].is_some() {
                *o |= 1 << k;
            }
        }
    }
    let mut best: Option<Candidate> = None;
    let mut evaluated = 0;
    let mut order: [usize; NUM_JOINTS] = std::array::from_fn(|j| j);
    'sizes: for size in (cfg.min_cameras..=n).rev() {
        for rest in 0u32..(1 << (n - 1)) {
            let mask = (rest << 1) | 1;
            if mask.count_ones() as usize != size {
                continue;
            }
            let mut failed = 0;
            let cand = evaluate(&prepared, mask, &observed, &order, &mut failed, cfg);
            if failed != 0 {
                failed_first(&mut order, failed);
            }
            evaluated += 1;
            if cand.valid && best.as_ref().is_none_or(|b| better(&cand, b, cfg.tie_break)) {
                best = Some(cand);
            }
        }
        if best.is_some() && cfg.search == SubsetSearch::LargestFirst {
            break 'sizes;
        }
    }
    let Some(best) = best else {
        return Ok(HandOutcome::Dropped(DropReason::NoValidSubset));
    };
    Ok(HandOutcome::Estimated(finish(&prepared, cameras.len(), &best, evaluated, cfg)))
}

#[allow(clippy::needless_range_loop)]
fn finish(
    prepared: &[PreparedCamera<'_>],
    num_cameras: usize,
    best: &Candidate,
    evaluated: usize,
    cfg: &SelectionConfig,
) -> HandEstimate {
    let members: Vec<&PreparedCamera<'_>> =
        (0..prepared.len()).filter(|&k| best.mask & (1 << k) != 0).filter_map(|k| prepared.get(k)).collect();
    let mut joints = [None; NUM_JOINTS];
    let mut missing = [None; NUM_JOINTS];
    let (mut dlt_cost, mut refined_cost) = (0.0, 0.0);
    let mut views: Vec<PixelView<'_>> = Vec::with_capacity(members.len());
    let plaus = &cfg.plausibility;
    for j in 0..NUM_JOINTS {
        let Some(start) = best.points[j] else {
            missing[j] = Some(MissingReason::Untriangulable);
            continue;
        };
        if !best.pass[j] && !cfg.keep_failed_joints {
            missing[j] = Some(MissingReason::Reprojection);
            continue;
        }
        views.clear();
        for c in &members {
            if let Some(px) = c.pixels[j] {
                views.push(PixelView { camera: c.camera, camera_from_world: &c.pose, pixel: px });
            }
        }
        let point = if cfg.refine {
            let r = refine_point(&views, &start, &cfg.huber);
            if r.initial_cost.is_finite() {
                dlt_cost += r.initial_cost;
                refined_cost += r.final_cost;
            }
            r.point
        } else {
            let c = crate::refine::huber_cost(&views, &start, cfg.huber.delta_px);
            if c.is_finite() {
                dlt_cost += c;
                refined_cost += c;
            }
            start
        };
        if let Some(reason) = depth_check(&members, j, &point, plaus) {
            missing[j] = Some(reason);
            continue;
        }
        joints[j] = Some(point);
    }
    if let Some(check) = &plaus.left_out
        && members.len() <= check.max_subset_cameras
    {
        left_out_veto(prepared, best.mask, &mut joints, &mut missing, check);
    }
    let mut reprojection_px = vec![f64::NAN; num_cameras];
    let mut subset = 0u32;
    for c in &members {
        subset |= 1 << c.index;
        let (mut s, mut k) = (0.0, 0usize);
        for j in 0..NUM_JOINTS {
            if let (Some(x), Some(obs)) = (joints[j], c.pixels[j]) {
                let pc = c.pose * Point3::from(x);
                if let Some(px) = c.camera.project(&pc.coords) {
                    s += (px - obs).norm();
                    k += 1;
                }
            }
        }
        if k > 0
            && let Some(slot) = reprojection_px.get_mut(c.index)
        {
            *slot = s / k as f64;
        }
    }
    HandEstimate {
        joints,
        subset,
        reprojection_px,
        inlier_joints: best.pass.iter().filter(|p| **p).count(),
        dlt_cost,
        refined_cost,
        subsets_evaluated: evaluated,
        missing,
    }
}

/// The `cheirality` and `depth_range` checks of one joint in the subset cameras that observe it (bit 0 of
/// the local masks, `prepared[0]`, is the ego camera).
fn depth_check(
    members: &[&PreparedCamera<'_>],
    j: usize,
    point: &Vector3<f64>,
    plaus: &Plausibility,
) -> Option<MissingReason> {
    if plaus.min_depth_m.is_none() && plaus.max_depth_m.is_none() && plaus.max_ego_depth_m.is_none() {
        return None;
    }
    let x = Point3::from(*point);
    for (k, c) in members.iter().enumerate() {
        if c.pixels[j].is_none() {
            continue;
        }
        let z = (c.pose * x).z;
        if plaus.min_depth_m.is_some_and(|d| z.is_nan() || z < d) {
            return Some(MissingReason::Cheirality);
        }
        // Every subset contains the ego camera, and members keep the local order: members[0] is the ego camera.
        let max = if k == 0 { plaus.max_ego_depth_m } else { plaus.max_depth_m };
        if max.is_some_and(|d| z > d) {
            return Some(MissingReason::DepthRange);
        }
    }
    None
}

/// The `left_out_camera` check: the cameras outside `mask` that see the same hand veto the joints that
/// reproject far from their observations (see [`crate::plausibility`]).
fn left_out_veto(
    prepared: &[PreparedCamera<'_>],
    mask: u32,
    joints: &mut [Option<Vector3<f64>>; NUM_JOINTS],
    missing: &mut [Option<MissingReason>; NUM_JOINTS],
    check: &crate::plausibility::LeftOutCheck,
) {
    let mut veto = 0u32;
    for (k, c) in prepared.iter().enumerate() {
        if mask & (1 << k) != 0 {
            continue;
        }
        let mut err = [f64::NAN; NUM_JOINTS];
        let (mut seen, mut agree) = (0usize, 0usize);
        for j in 0..NUM_JOINTS {
            let (Some(x), Some(obs)) = (joints[j], c.pixels[j]) else { continue };
            let pc = c.pose * Point3::from(x);
            let e = if pc.z > 0.0 {
                c.camera.project(&pc.coords).map_or(f64::INFINITY, |px| (px - obs).norm())
            } else {
                f64::INFINITY
            };
            err[j] = e;
            seen += 1;
            agree += usize::from(e <= c.threshold);
        }
        if seen < check.min_witness_joints.max(1) || (agree as f64) < check.min_agreement * seen as f64 {
            continue;
        }
        for (j, e) in err.iter().enumerate() {
            if *e > check.factor * c.threshold {
                veto |= 1 << j;
            }
        }
    }
    for j in 0..NUM_JOINTS {
        if veto & (1 << j) != 0 {
            joints[j] = None;
            missing[j] = Some(MissingReason::LeftOutCamera);
        }
    }
}

/// All-camera DLT of one hand without selection or refinement (the baseline of acceptance 2): every camera
/// with a pose and an observation of a joint takes part.
pub fn triangulate_all_cameras(
    cameras: &[FrameCamera<'_>],
    keypoints: &[HandKeypoints],
    solver: DltSolver,
) -> [Option<Vector3<f64>>; NUM_JOINTS] {
    let mut out = [None; NUM_JOINTS];
    let cfg = SelectionConfig { min_camera_joints: 1, ..SelectionConfig::default() };
    let prepared: Vec<_> =
        cameras.iter().zip(keypoints).enumerate().filter_map(|(i, (fc, kp))| prepare(i, fc, kp, &cfg)).collect();
    for (j, slot) in out.iter_mut().enumerate() {
        let mut m = nalgebra::Matrix4::zeros();
        let mut n = 0;
        for c in &prepared {
            if let Some(t) = &c.terms[j] {
                m += t.0;
                n += 1;
            }
        }
        if n >= 2 {
            *slot = triangulate_normal(&m, solver);
        }
    }
    out
}
