//! Batched Levenberg–Marquardt inverse kinematics from 21 target keypoints, with analytic Jacobians.
//!
//! Unknowns, in this order: global orientation (3), hand pose (45 axis-angle or `k` PCA coefficients),
//! translation (3, optional), shape β (10, optional). Residuals: `√w_i (kp_i(x) − target_i)` for the 21
//! keypoints ("MANO + tips" order) plus the Gaussian priors `√w_pose · hand_pose` and `√w_shape · β`
//! (zero-mean in the fitted space; with `flat_hand_mean = false` a zero hand pose is `hands_mean`).
//!
//! The Jacobian is exact. A rotation parameter `r_k` (axis-angle of joint k) enters through
//! `exp(r + δ) ≈ exp([J_l(r) δ]×) exp(r)` (`J_l` the SO(3) left Jacobian), so a change of `r_k` turns
//! everything below joint k about the world axis `ω = R^w_parent(k) J_l(r_k) e_c` through the posed joint
//! `o_k`: a posed joint `o_j` below k moves by `ω × (o_j − o_k)`, a skinned vertex by
//! `ω × Σ_{b below k} W_b (y_b − o_k)` with `y_b = R^w_b (v_posed − J_b) + o_b`, and for k ≥ 1 also through
//! the pose blend shapes (`δ(R_k − I) = [J_l(r_k) e_c]× R_k`, pushed through `posedirs` and
//! `Σ_b W_b R^w_b`). Shape enters the rest joints linearly (`𝒥 S`) and the vertices through `S`.
//!
//! Each frame runs Marquardt's damping `(JᵀJ + λ (diag(JᵀJ) + ε)) δ = −Jᵀr`, `λ ← λ/3` after an accepted step
//! and `λ ← 4λ` after a rejected one. Frames are independent and run in parallel with rayon; a sequence can
//! instead be warm-started from the previous frame's solution.

// Index loops mirror the maths (joint / keypoint indices shared across several arrays).
#![allow(clippy::needless_range_loop)]

use nalgebra::{DMatrix, DVector, Matrix3, Vector3};
use rayon::prelude::*;

use crate::error::{ManoError, Result};
use crate::forward::{HandPose, Kinematics, ManoParams};
use crate::keypoints::{KeypointOrder, NUM_KEYPOINTS, to_mano_order};
use crate::metrics::umeyama;
use crate::model::{FINGERTIP_VERTICES, HAND_POSE_DIM, ManoModel, NUM_BETAS, NUM_JOINTS, PARENTS, POSE_FEATURE_DIM};
use trihands_geometry::transform::{hat, so3_left_jacobian};

/// Parametrisation of the fitted hand pose.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PoseSpace {
    /// 45 axis-angle values.
    AxisAngle,
    /// The first `k` PCA components (1 ≤ k ≤ the model's component count).
    Pca(usize),
}

/// Options of the IK solver (in a config file, omitted fields keep their defaults).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IkOptions {
    /// Parametrisation of the hand pose.
    pub pose_space: PoseSpace,
    /// Convention of the fitted `hand_pose` (`true` = HaWoR's flat-hand convention, no `hands_mean`).
    pub flat_hand_mean: bool,
    /// Also fit β (otherwise β stays at the initial estimate).
    pub fit_shape: bool,
    /// Also fit the translation (otherwise it stays at the initial estimate).
    pub fit_translation: bool,
    /// Maximum LM iterations (accepted or rejected steps) per frame.
    pub max_iterations: usize,
    /// Weight of the zero-mean hand-pose prior (per rad² or per PCA unit², in the m² units of the keypoint
    /// residuals). Default 1e-9: 1 rad costs as much as 0.03 mm of keypoint error, so it only decides the
    /// otherwise free finger twist and does not bias the fit measurably; raise it for noisy or partial targets.
    pub pose_prior_weight: f64,
    /// Weight of the zero-mean shape prior.
    pub shape_prior_weight: f64,
    /// Initial damping λ.
    pub initial_lambda: f64,
    /// Converged when the RMS keypoint error falls below this (metres).
    pub error_tolerance: f64,
    /// Converged when an accepted step lowers the cost by less than this fraction.
    pub relative_cost_tolerance: f64,
    /// Converged when the largest entry of an LM step is below this (radians / metres / β units).
    pub step_tolerance: f64,
}

impl Default for IkOptions {
    fn default() -> Self {
        Self {
            pose_space: PoseSpace::AxisAngle,
            flat_hand_mean: true,
            fit_shape: false,
            fit_translation: true,
            max_iterations: 50,
            pose_prior_weight: 1e-9,
            shape_prior_weight: 1e-8,
            initial_lambda: 1e-3,
            error_tolerance: 1e-6,
            relative_cost_tolerance: 1e-6,
            step_tolerance: 1e-10,
        }
    }
}

/// Target keypoints of one frame, "MANO + tips" order, with per-keypoint weights (0 = missing).
#[derive(Debug, Clone, PartialEq)]
pub struct IkTarget {
    /// Target positions (metres). Entries with weight 0 are ignored.
    pub keypoints: [Vector3<f64>; NUM_KEYPOINTS],
    /// Non-negative weights; 0 marks an invalid / missing keypoint.
    pub weights: [f64; NUM_KEYPOINTS],
}

impl IkTarget {
    /// All keypoints valid with weight 1.
    pub fn new(keypoints: [Vector3<f64>; NUM_KEYPOINTS]) -> Self {
        Self { keypoints, weights: [1.0; NUM_KEYPOINTS] }
    }

    /// From keypoints in any order, `None` (or non-finite) entries marked invalid.
    pub fn from_points(points: &[Option<Vector3<f64>>; NUM_KEYPOINTS], order: KeypointOrder) -> Self {
        let pts = to_mano_order(points, order);
        let mut t = Self { keypoints: [Vector3::zeros(); NUM_KEYPOINTS], weights: [0.0; NUM_KEYPOINTS] };
        for (i, p) in pts.iter().enumerate() {
            if let Some(p) = p
                && p.iter().all(|x| x.is_finite())
            {
                t.keypoints[i] = *p;
                t.weights[i] = 1.0;
            }
        }
        t
    }

    fn num_valid(&self) -> usize {
        self.weights.iter().filter(|w| **w > 0.0).count()
    }
}

/// Why a frame's iterations stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FitStatus {
    /// RMS keypoint error below `error_tolerance`.
    ErrorTolerance,
    /// Relative cost decrease below `relative_cost_tolerance`.
    CostTolerance,
    /// LM step below `step_tolerance`.
    StepTolerance,
    /// No step could lower the cost any more (λ grew past 1e12): a (local) minimum.
    Stalled,
    /// `max_iterations` reached.
    MaxIterations,
    /// Fewer than 3 valid keypoints: the initial estimate is returned.
    TooFewKeypoints,
}

/// Per-frame convergence report.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FitReport {
    /// LM iterations used (accepted + rejected steps).
    pub iterations: usize,
    /// Accepted steps.
    pub accepted_steps: usize,
    /// Whether the frame stopped on a tolerance (or a stall at a minimum) rather than on the iteration cap.
    pub converged: bool,
    /// Why it stopped.
    pub status: FitStatus,
    /// Mean keypoint error of the initial estimate (valid keypoints, metres).
    pub initial_mean_error: f64,
    /// Mean keypoint error after the fit (metres).
    pub mean_error: f64,
    /// Largest keypoint error after the fit (metres).
    pub max_error: f64,
    /// Final value of the objective (weighted squared residuals + priors).
    pub cost: f64,
}

/// One fitted frame.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FrameFit {
    /// The fitted parameters (in the options' pose space and hand-mean convention).
    pub params: ManoParams,
    /// Convergence report.
    pub report: FitReport,
}

/// Statistics over a batch of fits.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BatchSummary {
    /// Number of frames.
    pub frames: usize,
    /// Fraction of frames that converged.
    pub converged_fraction: f64,
    /// Mean iterations per frame.
    pub mean_iterations: f64,
    /// Mean of the per-frame initial mean keypoint errors (metres).
    pub mean_initial_error: f64,
    /// Mean of the per-frame final mean keypoint errors (metres).
    pub mean_error: f64,
    /// Median of the per-frame final mean keypoint errors (metres).
    pub median_error: f64,
    /// 99th percentile of the per-frame final mean keypoint errors (metres).
    pub p99_error: f64,
    /// Largest per-frame final mean keypoint error (metres).
    pub max_error: f64,
}

impl BatchSummary {
    /// Summarises a batch (all zeros for an empty one).
    pub fn new(fits: &[FrameFit]) -> Self {
        let n = fits.len();
        if n == 0 {
            return Self {
                frames: 0,
                converged_fraction: 0.0,
                mean_iterations: 0.0,
                mean_initial_error: 0.0,
                mean_error: 0.0,
                median_error: 0.0,
                p99_error: 0.0,
                max_error: 0.0,
            };
        }
        let nf = n as f64;
        let mut errs: Vec<f64> = fits.iter().map(|f| f.report.mean_error).collect();
        errs.sort_by(f64::total_cmp);
        let pct = |q: f64| errs[((q * (nf - 1.0)).round() as usize).min(n - 1)];
        Self {
            frames: n,
            converged_fraction: fits.iter().filter(|f| f.report.converged).count() as f64 / nf,
            mean_iterations: fits.iter().map(|f| f.report.iterations as f64).sum::<f64>() / nf,
            mean_initial_error: fits.iter().map(|f| f.report.initial_mean_error).sum::<f64>() / nf,
            mean_error: errs.iter().sum::<f64>() / nf,
            median_error: pct(0.5),
            p99_error: pct(0.99),
            max_error: errs[n - 1],
        }
    }

    /// Fraction of frames whose final mean keypoint error is below `threshold` (metres).
    pub fn fraction_below(fits: &[FrameFit], threshold: f64) -> f64 {
        if fits.is_empty() {
            return 0.0;
        }
        fits.iter().filter(|f| f.report.mean_error < threshold).count() as f64 / fits.len() as f64
    }
}

/// `ε` of the Marquardt damping `λ (diag(JᵀJ) + ε)`: damps directions without data curvature (finger twist).
pub(crate) const DAMPING_FLOOR: f64 = 1e-4;
/// Smallest λ: keeps at least `MIN_LAMBDA · ε` of damping on the null space, so Gauss–Newton steps never run
/// off along finger twist; data directions (diag ≈ 1e-3 … 1e-2) are damped by only 1e-4 relative.
pub(crate) const MIN_LAMBDA: f64 = 1e-4;

/// Whether joint `j` is `k` or below it in the kinematic tree.
const fn below(k: usize, j: usize) -> bool {
    let mut x = j;
    loop {
        if x == k {
            return true;
        }
        if x == 0 {
            return false;
        }
        x = PARENTS[x];
    }
}

/// Column layout of the unknown vector.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Layout {
    pub(crate) hand: usize,
    pub(crate) transl: Option<usize>,
    pub(crate) betas: Option<usize>,
    pub(crate) n: usize,
}

impl Layout {
    fn new(opts: &IkOptions) -> Self {
        let hand = match opts.pose_space {
            PoseSpace::AxisAngle => HAND_POSE_DIM,
            PoseSpace::Pca(k) => k,
        };
        let mut n = 3 + hand;
        let transl = opts.fit_translation.then(|| {
            n += 3;
            n - 3
        });
        let betas = opts.fit_shape.then(|| {
            n += NUM_BETAS;
            n - NUM_BETAS
        });
        Self { hand, transl, betas, n }
    }
}

/// Per-thread buffers.
pub(crate) struct Work {
    pub(crate) jac: DMatrix<f64>,
    jac48: DMatrix<f64>,
    pub(crate) res: DVector<f64>,
}

impl Work {
    pub(crate) fn new(n: usize) -> Self {
        Self {
            jac: DMatrix::zeros(3 * NUM_KEYPOINTS, n),
            jac48: DMatrix::zeros(3 * NUM_KEYPOINTS, 3 * NUM_JOINTS),
            res: DVector::zeros(3 * NUM_KEYPOINTS),
        }
    }
}

/// A solver bound to one model and one set of options.
#[derive(Debug, Clone)]
pub struct IkSolver<'a> {
    model: &'a ManoModel,
    opts: IkOptions,
    pub(crate) layout: Layout,
}

impl<'a> IkSolver<'a> {
    /// Checks the options against the model.
    pub fn new(model: &'a ManoModel, opts: IkOptions) -> Result<Self> {
        if let PoseSpace::Pca(k) = opts.pose_space
            && (k == 0 || k > model.num_pca_components())
        {
            return Err(ManoError::InvalidInput(format!(
                "PCA pose space with {k} components; the model has {}",
                model.num_pca_components()
            )));
        }
        let finite = [opts.pose_prior_weight, opts.shape_prior_weight, opts.initial_lambda]
            .iter()
            .all(|w| w.is_finite() && *w >= 0.0);
        if !finite || opts.initial_lambda <= 0.0 {
            return Err(ManoError::InvalidInput("prior weights must be ≥ 0 and initial_lambda > 0".into()));
        }
        let layout = Layout::new(&opts);
        Ok(Self { model, opts, layout })
    }

    /// The options in use.
    pub fn options(&self) -> &IkOptions {
        &self.opts
    }

    /// The model it fits.
    pub(crate) fn model(&self) -> &'a ManoModel {
        self.model
    }

    /// Converts parameters into the solver's unknown vector (projecting onto the PCA basis if needed).
    pub(crate) fn pack(&self, p: &ManoParams) -> Result<(DVector<f64>, ManoParams)> {
        let mut x = DVector::zeros(self.layout.n);
        x.fixed_rows_mut::<3>(0).copy_from(&p.global_orient);
        match (self.opts.pose_space, &p.hand_pose) {
            (PoseSpace::Pca(k), HandPose::Pca(c)) if p.flat_hand_mean == self.opts.flat_hand_mean && c.len() <= k => {
                for (i, v) in c.iter().enumerate() {
                    x[3 + i] = *v;
                }
            }
            (PoseSpace::AxisAngle, _) => {
                let q = p.to_axis_angle(self.model, self.opts.flat_hand_mean)?;
                if let HandPose::AxisAngle(v) = &q.hand_pose {
                    for (i, a) in v.iter().enumerate() {
                        x[3 + i] = *a;
                    }
                }
            }
            (PoseSpace::Pca(k), _) => {
                // Least-squares projection of the axis-angle pose onto the first k components.
                let q = p.to_axis_angle(self.model, self.opts.flat_hand_mean)?;
                let HandPose::AxisAngle(v) = &q.hand_pose else {
                    return Err(ManoError::InvalidInput("could not expand the hand pose".into()));
                };
                let c = DMatrix::from_row_slice(k, HAND_POSE_DIM, &self.model.hands_components[..k * HAND_POSE_DIM]);
                let rhs = &c * DVector::from_column_slice(v);
                let gram = &c * c.transpose();
                let sol = gram
                    .cholesky()
                    .map(|ch| ch.solve(&rhs))
                    .ok_or_else(|| ManoError::InvalidInput("the PCA components are linearly dependent".into()))?;
                for i in 0..k {
                    x[3 + i] = sol[i];
                }
            }
        }
        if let Some(o) = self.layout.transl {
            x.fixed_rows_mut::<3>(o).copy_from(&p.transl);
        }
        if let Some(o) = self.layout.betas {
            for l in 0..NUM_BETAS {
                x[o + l] = p.betas[l];
            }
        }
        Ok((x, p.clone()))
    }

    /// Converts an unknown vector back to parameters (fixed parts from `base`).
    pub(crate) fn unpack(&self, x: &DVector<f64>, base: &ManoParams) -> ManoParams {
        let hand: Vec<f64> = x.rows(3, self.layout.hand).iter().copied().collect();
        ManoParams {
            global_orient: x.fixed_rows::<3>(0).into_owned(),
            hand_pose: match self.opts.pose_space {
                PoseSpace::AxisAngle => HandPose::AxisAngle(hand),
                PoseSpace::Pca(_) => HandPose::Pca(hand),
            },
            betas: match self.layout.betas {
                Some(o) => std::array::from_fn(|l| x[o + l]),
                None => base.betas,
            },
            transl: match self.layout.transl {
                Some(o) => x.fixed_rows::<3>(o).into_owned(),
                None => base.transl,
            },
            flat_hand_mean: self.opts.flat_hand_mean,
        }
    }

    /// Residuals (and optionally the Jacobian) at `p`; returns the cost including priors.
    pub(crate) fn evaluate(
        &self,
        x: &DVector<f64>,
        p: &ManoParams,
        target: &IkTarget,
        w: &mut Work,
        want_jac: bool,
    ) -> f64 {
        let model = self.model;
        // Full pose (the parameters were validated in `fit_frame`).
        let Ok(pose) = p.full_pose(model) else {
            return f64::INFINITY;
        };
        let kin = Kinematics::new(model, &pose, &p.betas);
        let t = p.transl;
        let mut y = [[Vector3::zeros(); NUM_JOINTS]; 5];
        let mut tips = [Vector3::zeros(); 5];
        let mut vposed = [Vector3::zeros(); 5];
        for (k, &v) in FINGERTIP_VERTICES.iter().enumerate() {
            vposed[k] = kin.v_posed(model, &p.betas, v);
            for (b, &wt) in model.weights[v].iter().enumerate() {
                if wt != 0.0 {
                    y[k][b] = kin.world[b] * (vposed[k] - kin.rest[b]) + kin.posed[b];
                    tips[k] += wt * y[k][b];
                }
            }
        }
        let sw: [f64; NUM_KEYPOINTS] = std::array::from_fn(|i| target.weights[i].max(0.0).sqrt());
        let mut cost = 0.0;
        for i in 0..NUM_KEYPOINTS {
            let kp = if i < NUM_JOINTS { kin.posed[i] + t } else { tips[i - NUM_JOINTS] + t };
            let r = (kp - target.keypoints[i]) * sw[i];
            w.res.fixed_rows_mut::<3>(3 * i).copy_from(&r);
            cost += r.norm_squared();
        }
        let hand = x.rows(3, self.layout.hand);
        cost += self.opts.pose_prior_weight * hand.norm_squared();
        if let Some(o) = self.layout.betas {
            cost += self.opts.shape_prior_weight * x.rows(o, NUM_BETAS).norm_squared();
        }
        if !want_jac {
            return cost;
        }

        // d keypoints / d (16 × axis-angle) into jac48.
        let j48 = &mut w.jac48;
        j48.fill(0.0);
        // Per tip: blended rotation M = Σ_b W_b R^w_b, and subtree sums S_k = Σ_{b ≤ k} W_b y_b, s_k.
        let mut m_tip = [Matrix3::zeros(); 5];
        let mut sub_y = [[Vector3::zeros(); NUM_JOINTS]; 5];
        let mut sub_w = [[0.0; NUM_JOINTS]; 5];
        for (k, &v) in FINGERTIP_VERTICES.iter().enumerate() {
            for (b, &wt) in model.weights[v].iter().enumerate() {
                if wt != 0.0 {
                    m_tip[k] += wt * kin.world[b];
                    sub_y[k][b] = wt * y[k][b];
                    sub_w[k][b] = wt;
                }
            }
            for b in (1..NUM_JOINTS).rev() {
                let (yb, wb) = (sub_y[k][b], sub_w[k][b]);
                sub_y[k][PARENTS[b]] += yb;
                sub_w[k][PARENTS[b]] += wb;
            }
        }
        for jk in 0..NUM_JOINTS {
            let jl = so3_left_jacobian(&pose[jk]);
            let parent_rot = if jk == 0 { Matrix3::identity() } else { kin.world[PARENTS[jk]] };
            let ok = kin.posed[jk];
            for c in 0..3 {
                let w_loc: Vector3<f64> = jl.column(c).into_owned();
                let omega = parent_rot * w_loc;
                let col = 3 * jk + c;
                for j in jk + 1..NUM_JOINTS {
                    if below(jk, j) {
                        let d = omega.cross(&(kin.posed[j] - ok)) * sw[j];
                        j48.fixed_view_mut::<3, 1>(3 * j, col).copy_from(&d);
                    }
                }
                // Pose-blend change of (R_jk − I), row-major, if jk ≥ 1.
                let dfeat = (jk >= 1).then(|| hat(&w_loc) * kin.local[jk]);
                for (k, &v) in FINGERTIP_VERTICES.iter().enumerate() {
                    let mut d = omega.cross(&(sub_y[k][jk] - sub_w[k][jk] * ok));
                    if let Some(df) = &dfeat {
                        let base = v * 3 * POSE_FEATURE_DIM + 9 * (jk - 1);
                        let mut dv = Vector3::zeros();
                        for cc in 0..3 {
                            let row = &model.posedirs[base + cc * POSE_FEATURE_DIM..base + cc * POSE_FEATURE_DIM + 9];
                            let mut s = 0.0;
                            for r in 0..3 {
                                for q in 0..3 {
                                    s += row[3 * r + q] * df[(r, q)];
                                }
                            }
                            dv[cc] = s;
                        }
                        d += m_tip[k] * dv;
                    }
                    let i = NUM_JOINTS + k;
                    j48.fixed_view_mut::<3, 1>(3 * i, col).copy_from(&(d * sw[i]));
                }
            }
        }
        // Assemble the solver Jacobian.
        let jac = &mut w.jac;
        jac.fill(0.0);
        jac.columns_mut(0, 3).copy_from(&j48.columns(0, 3));
        match self.opts.pose_space {
            PoseSpace::AxisAngle => jac.columns_mut(3, HAND_POSE_DIM).copy_from(&j48.columns(3, HAND_POSE_DIM)),
            PoseSpace::Pca(k) => {
                let comps = DMatrix::from_row_slice(k, HAND_POSE_DIM, &model.hands_components[..k * HAND_POSE_DIM]);
                let mapped = j48.columns(3, HAND_POSE_DIM) * comps.transpose();
                jac.columns_mut(3, k).copy_from(&mapped);
            }
        }
        if let Some(o) = self.layout.transl {
            for i in 0..NUM_KEYPOINTS {
                for c in 0..3 {
                    jac[(3 * i + c, o + c)] = sw[i];
                }
            }
        }
        if let Some(o) = self.layout.betas {
            for l in 0..NUM_BETAS {
                // d posed joints / d β_l
                let mut dpos = [Vector3::zeros(); NUM_JOINTS];
                let dj: [Vector3<f64>; NUM_JOINTS] = std::array::from_fn(|j| model.j_shapedirs[j][l]);
                dpos[0] = dj[0];
                for j in 1..NUM_JOINTS {
                    let pj = PARENTS[j];
                    dpos[j] = dpos[pj] + kin.world[pj] * (dj[j] - dj[pj]);
                }
                for j in 0..NUM_JOINTS {
                    jac.fixed_view_mut::<3, 1>(3 * j, o + l).copy_from(&(dpos[j] * sw[j]));
                }
                for (k, &v) in FINGERTIP_VERTICES.iter().enumerate() {
                    let s = model.shapedir(v, l);
                    let mut d = Vector3::zeros();
                    for (b, &wt) in model.weights[v].iter().enumerate() {
                        if wt != 0.0 {
                            d += wt * (kin.world[b] * (s - dj[b]) + dpos[b]);
                        }
                    }
                    let i = NUM_JOINTS + k;
                    jac.fixed_view_mut::<3, 1>(3 * i, o + l).copy_from(&(d * sw[i]));
                }
            }
        }
        cost
    }

    /// Mean and max keypoint error (valid keypoints) of parameters against a target.
    pub(crate) fn errors(&self, p: &ManoParams, target: &IkTarget) -> (f64, f64) {
        let Ok(kp) = self.model.forward_keypoints(p) else {
            return (f64::INFINITY, f64::INFINITY);
        };
        let (mut sum, mut max, mut n) = (0.0, 0.0f64, 0usize);
        for i in 0..NUM_KEYPOINTS {
            if target.weights[i] > 0.0 {
                let e = (kp[i] - target.keypoints[i]).norm();
                sum += e;
                max = max.max(e);
                n += 1;
            }
        }
        (if n == 0 { 0.0 } else { sum / n as f64 }, max)
    }

    /// Fits one frame from an initial estimate.
    pub fn fit_frame(&self, target: &IkTarget, init: &ManoParams) -> Result<FrameFit> {
        if target.weights.iter().any(|w| !w.is_finite() || *w < 0.0)
            || target.keypoints.iter().zip(&target.weights).any(|(p, w)| *w > 0.0 && !p.iter().all(|x| x.is_finite()))
        {
            return Err(ManoError::InvalidInput("target weights must be finite and ≥ 0, valid points finite".into()));
        }
        let (mut x, base) = self.pack(init)?;
        let mut p = self.unpack(&x, &base);
        p.full_pose(self.model)?;
        let (init_mean, _) = self.errors(&p, target);
        let mut w = Work::new(self.layout.n);
        if target.num_valid() < 3 {
            let (mean_error, max_error) = self.errors(&p, target);
            let cost = self.evaluate(&x, &p, target, &mut w, false);
            let report = FitReport {
                iterations: 0,
                accepted_steps: 0,
                converged: false,
                status: FitStatus::TooFewKeypoints,
                initial_mean_error: init_mean,
                mean_error,
                max_error,
                cost,
            };
            return Ok(FrameFit { params: p, report });
        }
        let n = self.layout.n;
        let n_valid = target.num_valid() as f64;
        let mut cost = self.evaluate(&x, &p, target, &mut w, true);
        let mut lambda = self.opts.initial_lambda;
        let mut status = FitStatus::MaxIterations;
        let (mut iterations, mut accepted) = (0usize, 0usize);
        let mut jtj = w.jac.transpose() * &w.jac;
        let mut g = w.jac.transpose() * &w.res;
        let add_priors = |jtj: &mut DMatrix<f64>, g: &mut DVector<f64>, x: &DVector<f64>| {
            for i in 3..3 + self.layout.hand {
                jtj[(i, i)] += self.opts.pose_prior_weight;
                g[i] += self.opts.pose_prior_weight * x[i];
            }
            if let Some(o) = self.layout.betas {
                for i in o..o + NUM_BETAS {
                    jtj[(i, i)] += self.opts.shape_prior_weight;
                    g[i] += self.opts.shape_prior_weight * x[i];
                }
            }
        };
        add_priors(&mut jtj, &mut g, &x);
        while iterations < self.opts.max_iterations {
            let keypoint_rms = (w.res.norm_squared() / (3.0 * n_valid)).sqrt();
            if keypoint_rms < self.opts.error_tolerance {
                status = FitStatus::ErrorTolerance;
                break;
            }
            iterations += 1;
            let mut a = jtj.clone();
            for i in 0..n {
                a[(i, i)] += lambda * (jtj[(i, i)] + DAMPING_FLOOR);
            }
            let Some(chol) = a.cholesky() else {
                lambda *= 4.0;
                continue;
            };
            let delta = chol.solve(&(-&g));
            if delta.amax() < self.opts.step_tolerance {
                status = FitStatus::StepTolerance;
                break;
            }
            let x_new = &x + &delta;
            let p_new = self.unpack(&x_new, &base);
            let mut trial = Work { jac: DMatrix::zeros(0, 0), jac48: DMatrix::zeros(0, 0), res: w.res.clone() };
            let cost_new = self.evaluate(&x_new, &p_new, target, &mut trial, false);
            if cost_new.is_finite() && cost_new < cost {
                let rel = (cost - cost_new) / cost.max(f64::MIN_POSITIVE);
                x = x_new;
                p = p_new;
                accepted += 1;
                lambda = (lambda / 3.0).max(MIN_LAMBDA);
                cost = self.evaluate(&x, &p, target, &mut w, true);
                jtj = w.jac.transpose() * &w.jac;
                g = w.jac.transpose() * &w.res;
                add_priors(&mut jtj, &mut g, &x);
                if rel < self.opts.relative_cost_tolerance {
                    status = FitStatus::CostTolerance;
                    break;
                }
            } else {
                lambda *= 4.0;
                if lambda > 1e12 {
                    status = FitStatus::Stalled;
                    break;
                }
            }
        }
        if status == FitStatus::MaxIterations {
            let keypoint_rms = (w.res.norm_squared() / (3.0 * n_valid)).sqrt();
            if keypoint_rms < self.opts.error_tolerance {
                status = FitStatus::ErrorTolerance;
            }
        }
        let (mean_error, max_error) = self.errors(&p, target);
        let report = FitReport {
            iterations,
            accepted_steps: accepted,
            converged: status != FitStatus::MaxIterations,
            status,
            initial_mean_error: init_mean,
            mean_error,
            max_error,
            cost,
        };
        Ok(FrameFit { params: p, report })
    }

    /// Fits independent frames in parallel (rayon), each from its own initial estimate.
    pub fn fit_batch(&self, targets: &[IkTarget], inits: &[ManoParams]) -> Result<Vec<FrameFit>> {
        if targets.len() != inits.len() {
            return Err(ManoError::InvalidInput(format!(
                "{} targets but {} initial estimates",
                targets.len(),
                inits.len()
            )));
        }
        targets.par_iter().zip(inits.par_iter()).map(|(t, i)| self.fit_frame(t, i)).collect()
    }

    /// Fits a sequence in order, warm-starting each frame from the previous frame's solution (the first
    /// frame starts from `first`). `on_frame` is called after every frame (for progress bars).
    pub fn fit_sequence(
        &self,
        targets: &[IkTarget],
        first: &ManoParams,
        mut on_frame: impl FnMut(usize),
    ) -> Result<Vec<FrameFit>> {
        let mut out: Vec<FrameFit> = Vec::with_capacity(targets.len());
        for (i, t) in targets.iter().enumerate() {
            let init = out.last().map_or_else(|| first.clone(), |f| f.params.clone());
            out.push(self.fit_frame(t, &init)?);
            on_frame(i);
        }
        Ok(out)
    }
}

/// An initial estimate with no prior information: the rest hand (mean shape), rigidly aligned (rotation +
/// translation) to the target's palm keypoints (wrist and the five finger bases) by Procrustes. Falls back
/// to all valid keypoints, and to the rest pose translated onto the target centroid if fewer than 3 are valid.
pub fn initial_guess(model: &ManoModel, target: &IkTarget, flat_hand_mean: bool) -> Result<ManoParams> {
    let rest = ManoParams { flat_hand_mean, ..ManoParams::rest() };
    let rest = if flat_hand_mean { rest } else { rest.to_axis_angle(model, false)? };
    let kp = model.forward_keypoints(&rest)?;
    let palm = [0usize, 1, 4, 7, 10, 13];
    let mut ids: Vec<usize> = palm.iter().copied().filter(|&i| target.weights[i] > 0.0).collect();
    if ids.len() < 4 {
        ids = (0..NUM_KEYPOINTS).filter(|&i| target.weights[i] > 0.0).collect();
    }
    if ids.is_empty() {
        return Ok(rest);
    }
    let src: Vec<Vector3<f64>> = ids.iter().map(|&i| kp[i]).collect();
    let dst: Vec<Vector3<f64>> = ids.iter().map(|&i| target.keypoints[i]).collect();
    let j0 = kp[0] - rest.transl;
    if ids.len() < 3 {
        let shift =
            dst.iter().sum::<Vector3<f64>>() / dst.len() as f64 - src.iter().sum::<Vector3<f64>>() / src.len() as f64;
        return Ok(ManoParams { transl: rest.transl + shift, ..rest });
    }
    let sim = umeyama(&src, &dst, false)?;
    let rot = nalgebra::Rotation3::from_matrix_unchecked(sim.rotation);
    // x' = R x + τ with the root rotating about J_0: t = R J_0 + τ − J_0.
    let transl = sim.rotation * j0 + sim.translation - j0;
    Ok(ManoParams { global_orient: rot.scaled_axis(), transl, ..rest })
}

#[cfg(test)]
mod tests {
    use super::*;

    const MODEL: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../fixtures/mano/synthetic_mano_right.npz");

    /// The analytic Jacobian matches central finite differences for every parametrisation.
    #[test]
    fn analytic_jacobian_matches_finite_differences() {
        let model = ManoModel::load(MODEL).unwrap();
        for (space, flat) in [(PoseSpace::AxisAngle, true), (PoseSpace::AxisAngle, false), (PoseSpace::Pca(10), false)]
        {
            let opts = IkOptions { pose_space: space, flat_hand_mean: flat, fit_shape: true, ..IkOptions::default() };
            let solver = IkSolver::new(&model, opts).unwrap();
            let n = solver.layout.n;
            let mut x = DVector::from_fn(n, |i, _| 0.3 * ((i as f64 * 1.7).sin()));
            x[n - 10] = 1.0;
            let base = ManoParams::rest();
            let target = IkTarget::new([Vector3::zeros(); NUM_KEYPOINTS]);
            let mut w = Work::new(n);
            let p = solver.unpack(&x, &base);
            solver.evaluate(&x, &p, &target, &mut w, true);
            let analytic = w.jac.clone();
            let h = 1e-6;
            let mut worst = 0.0f64;
            for c in 0..n {
                let mut xp = x.clone();
                xp[c] += h;
                let mut xm = x.clone();
                xm[c] -= h;
                let mut wp = Work::new(n);
                let mut wm = Work::new(n);
                solver.evaluate(&xp, &solver.unpack(&xp, &base), &target, &mut wp, false);
                solver.evaluate(&xm, &solver.unpack(&xm, &base), &target, &mut wm, false);
                let fd = (&wp.res - &wm.res) / (2.0 * h);
                let e = (fd - analytic.column(c)).amax();
                worst = worst.max(e);
                assert!(e < 1e-7, "{space:?} column {c}: error {e}");
            }
            assert!(worst < 1e-7);
        }
    }
}
