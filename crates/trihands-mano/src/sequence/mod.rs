//! Sequence fit: one MANO fit of a whole take (per hand), as mocap pipelines such as EasyMocap fit sequences.
//!
//! Unknowns: per frame the global orientation (3), hand pose (45 axis-angle or `k` PCA) and translation (3),
//! plus **one shape β for the sequence** (10, optional, [`SequenceOptions::fit_shape`]). Cost:
//!
//! `Σ_t Σ_i w_ti ‖kp_i(x_t, β) − target_ti‖² + w_pose Σ_t ‖hand_t‖² + w_shape ‖β‖² + w_s Σ_t Σ_c D_c (Δ²x_tc)²`
//! (the priors are [`SequenceOptions`]' own, stronger than the per-frame IK's)
//!
//! with `Δ²x_t = x_{t−1} − 2 x_t + x_{t+1}` (the per-frame parameters' second difference, an acceleration per
//! frame²) and `D_c = ‖∂kp/∂x_c‖²` at the rest pose: the squared keypoint displacement a unit change of
//! component `c` causes, so a parameter acceleration is counted as (the diagonal approximation of) the keypoint
//! acceleration it causes, in the same m² units as the keypoint residuals. `w_s` is
//! [`SequenceOptions::smoothness_weight`] (per frame; default [`DEFAULT_SMOOTHNESS_WEIGHT`]).
//!
//! **Gaps**: the frames are given with their take frame indices; a second difference is only formed over three
//! consecutive indices, so the sequence splits into runs at every gap (missing frames are not invented) and the
//! runs of a hand share β. Frames with fewer than 3 valid keypoints inside a run are carried by the smoothness
//! term; their reports say [`FitStatus::TooFewKeypoints`].
//!
//! **Solver**: Levenberg–Marquardt on all unknowns at once. The keypoint Jacobians are the per-frame IK's
//! analytic ones over the 21 keypoints only ([`crate::ik`]; joints linear in β, the five tips through their own
//! blend-shape rows, never the full mesh); the prior and smoothness parts of `JᵀJ` are constant and assembled
//! once. Each linearisation forms every frame's `JᵀJ` and `Jᵀr` in parallel (rayon, faer's dense product) and
//! adds them into the value array of a fixed sparsity pattern. The normal equations
//! `(JᵀJ + λ (diag(JᵀJ) + ε)) δ = −Jᵀr` are block-banded in time (lags ≤ 2) and coupled through β; they are
//! solved by faer's supernodal sparse Cholesky in the pattern's own (banded, β last) order, the symbolic
//! analysis, factor storage and workspace set up once per sequence and reused by every iteration. λ follows
//! Nielsen's gain-ratio rule (`λ ← λ · max(1/3, 1 − (2ρ − 1)³)` on an accepted step, `λ ← νλ`, `ν ← 2ν` on a
//! rejected one), so near the minimum the steps are Gauss–Newton's and a few of them converge.
//!
//! **Stopping**: besides the iteration cap and the step tolerance, an accepted step that lowers the cost by less
//! than `max(relative_cost_tolerance, √(2/N))` of it ends the fit, `N` the number of keypoint residuals: `√(2/N)`
//! is the relative spread of a sum of `N` squared noise residuals, so a smaller decrease is no measurable
//! improvement ([`SequenceOptions::noise_level_tolerance`]). On the bench's 1,000 frames with 5 mm noise the fit
//! stops after 5 iterations at a cost 0.4% above the one 15 iterations reach, with the same acceleration and
//! error against the truth (0.97 mm/frame², 2.63 vs 2.68 mm).
//!
//! **Initialisation**: the per-frame fit (given as `init`; best with β fixed at the mean shape, as
//! [`SequenceSolver::fit_from_per_frame`] and the take fit do it with
//! [`SequenceSolver::initialisation_options`]: 5 iterations with a pose prior of 1e-5, whose finger twist does
//! not wander from frame to frame as the per-frame IK's does at 1e-9 — its initial smoothness cost is 20×
//! lower); β starts at the median of the initial βs and the global orientations are unwrapped (each frame's
//! axis-angle taken as the equivalent one nearest the previous frame's), so no 2π jump enters a second
//! difference.
//!
//! **Cost**: an iteration is one parallel linearisation (per frame a 21-keypoint Jacobian and the upper
//! triangle of its `(m + 10)²` `JᵀJ`) and one numeric factorisation of the band (≈ 7 M stored entries for
//! 1,000 frames of axis-angle pose, ≈ 0.1 s on one core), the larger part; faer's supernodal factorisation
//! works through the band's supernodes in order, and its parallel dense kernels were slower on these small
//! supernodes. `mano/sequence_fit_1000` in the crate's bench times the whole fit (per-frame fits, then this
//! refinement) against its 1,000 frames/s target.

// Index loops mirror the block structure of the normal equations.
#![allow(clippy::needless_range_loop)]

mod normal;
pub mod synthetic;

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::matmul::triangular::BlockStructure;
use faer::sparse::SparseColMatRef;
use faer::sparse::linalg::cholesky::{SymmetricOrdering, factorize_symbolic_cholesky};
use nalgebra::{DVector, Vector3};
use rayon::prelude::*;

use crate::error::{ManoError, Result};
use crate::forward::ManoParams;
use crate::ik::{DAMPING_FLOOR, FitReport, FitStatus, FrameFit, IkOptions, IkSolver, IkTarget, MIN_LAMBDA, Work};
use crate::model::{ManoModel, NUM_BETAS};
use normal::Pattern;

/// Default [`SequenceOptions::smoothness_weight`]: tuned on [`synthetic`] motion (sinusoids up to 1 Hz at
/// 30 fps) with 5 mm keypoint noise, where it lowers the mean joint acceleration 5–8× and the root-aligned MPJPE
/// by about a quarter against the per-frame fit (`sequence_fit_smooths_noisy_sequences` in this module's
/// tests); 100 already smooths real motion away (MPJPE worse than per frame).
pub const DEFAULT_SMOOTHNESS_WEIGHT: f64 = 30.0;

/// Options of the sequence fit (the per-frame parametrisation and priors come from [`IkOptions`]).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SequenceOptions {
    /// Weight `w_s` of the second-difference term (≥ 0; 0 fits the frames independently but with one β).
    pub smoothness_weight: f64,
    /// Fit the shared β (otherwise it stays at the median of the initial βs).
    pub fit_shape: bool,
    /// Weight of the zero-mean hand-pose prior per frame (per rad² or PCA unit², m² units). Default 1e-6 (1 rad
    /// costs as much as 1 mm on one keypoint): it pins the finger twist that no keypoint sees, which would
    /// otherwise drift along the whole sequence.
    pub pose_prior_weight: f64,
    /// Weight of the zero-mean prior on the shared β (per β unit²). Default 1e-3: one β for many frames is
    /// well determined where the keypoints see it, and the prior stops it drifting where they do not.
    pub shape_prior_weight: f64,
    /// Maximum LM iterations (accepted or rejected steps) for the whole sequence.
    pub max_iterations: usize,
    /// Initial damping λ.
    pub initial_lambda: f64,
    /// Converged when an accepted step lowers the cost by less than this fraction.
    pub relative_cost_tolerance: f64,
    /// Converged when the largest entry of an LM step is below this (radians / metres / β units).
    pub step_tolerance: f64,
    /// Also converged when an accepted step lowers the cost by less than `√(2/N)` of it, `N` the number of
    /// keypoint residuals (3 per valid keypoint): the relative spread of a sum of `N` squared noise residuals,
    /// below which a decrease is no measurable improvement (0.56% for 1,000 frames of 21 keypoints). Default on;
    /// off, only [`Self::relative_cost_tolerance`] applies.
    pub noise_level_tolerance: bool,
    /// LM iterations of each per-frame fit that initialises the sequence
    /// ([`SequenceSolver::initialisation_options`]): they only have to bring each frame near the sequence's
    /// minimum, which the sequence fit then reaches.
    pub init_iterations: usize,
    /// Hand-pose prior of those per-frame fits. Default 1e-5, ten times the sequence's own: the finger twist,
    /// which no single frame's keypoints see, otherwise wanders from frame to frame (≈ 3 rad RMS at the
    /// per-frame IK's 1e-9), and the sequence fit spends its iterations smoothing it back.
    pub init_pose_prior_weight: f64,
}

impl Default for SequenceOptions {
    fn default() -> Self {
        Self {
            smoothness_weight: DEFAULT_SMOOTHNESS_WEIGHT,
            fit_shape: true,
            pose_prior_weight: 1e-6,
            shape_prior_weight: 1e-3,
            max_iterations: 30,
            initial_lambda: 1e-3,
            relative_cost_tolerance: 1e-4,
            step_tolerance: 1e-9,
            noise_level_tolerance: true,
            init_iterations: 5,
            init_pose_prior_weight: 1e-5,
        }
    }
}

/// What can go wrong in a sequence fit.
#[derive(Debug, thiserror::Error)]
pub enum SequenceError {
    /// The options are out of range.
    #[error("sequence fit options: {0}")]
    Options(String),
    /// No frames.
    #[error("a sequence fit needs at least one frame")]
    Empty,
    /// `frames`, `targets` and `init` differ in length.
    #[error("{frames} frame indices, {targets} targets and {inits} initial estimates")]
    LengthMismatch {
        /// Frame indices given.
        frames: usize,
        /// Targets given.
        targets: usize,
        /// Initial estimates given.
        inits: usize,
    },
    /// The frame indices are not strictly increasing.
    #[error("frame index {frame} (entry {index}) does not follow {previous}: frames must be strictly increasing")]
    FrameOrder {
        /// Position in the input.
        index: usize,
        /// The previous frame index.
        previous: u64,
        /// The offending frame index.
        frame: u64,
    },
    /// A target has a negative or non-finite weight, or a non-finite valid point.
    #[error("frame {frame}: target weights must be finite and ≥ 0, valid points finite")]
    InvalidTarget {
        /// The frame index.
        frame: u64,
    },
    /// The sparse factorisation could not be set up (allocation or index overflow).
    #[error("sparse Cholesky of {unknowns} unknowns: {reason}")]
    Factorization {
        /// Size of the system.
        unknowns: usize,
        /// faer's error.
        reason: String,
    },
}

/// How the sequence's iterations went.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SequenceReport {
    /// Frames fitted.
    pub frames: usize,
    /// Runs of consecutive frame indices (smoothness does not cross a gap).
    pub runs: usize,
    /// Unknowns of the joint problem.
    pub unknowns: usize,
    /// LM iterations (accepted + rejected steps).
    pub iterations: usize,
    /// Accepted steps.
    pub accepted_steps: usize,
    /// Numeric factorisations of the normal equations (one per iteration but for those a non-positive pivot
    /// refused), the bulk of the cost.
    pub factorizations: usize,
    /// Why it stopped.
    pub status: FitStatus,
    /// Stopped on a tolerance or a stall at a minimum rather than on the iteration cap.
    pub converged: bool,
    /// Cost at the initial estimate.
    pub initial_cost: f64,
    /// Final cost (all terms).
    pub cost: f64,
    /// Final keypoint part of the cost.
    pub data_cost: f64,
    /// Final smoothness part of the cost.
    pub smoothness_cost: f64,
}

/// The fit of a sequence.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SequenceFit {
    /// One per input frame, same order: parameters (with the shared β) and per-frame errors; the reports'
    /// iteration counts and status are the sequence's, `initial_mean_error` is the initial estimate's error.
    pub frames: Vec<FrameFit>,
    /// The shared shape.
    pub betas: [f64; NUM_BETAS],
    /// The sequence's convergence report.
    pub report: SequenceReport,
}

/// A sequence solver bound to one model and one set of options.
#[derive(Debug, Clone)]
pub struct SequenceSolver<'a> {
    opts: SequenceOptions,
    ik: IkOptions,
    /// Evaluates keypoints and Jacobians over (orient, hand, transl, β).
    eval: IkSolver<'a>,
    /// Unknowns per frame.
    m: usize,
    /// `w_s D_c` per frame component.
    smooth: Vec<f64>,
}

/// The state of the unknowns.
#[derive(Clone)]
struct State {
    /// `F × m` frame unknowns.
    x: Vec<f64>,
    betas: [f64; NUM_BETAS],
}

impl<'a> SequenceSolver<'a> {
    /// Checks the options. `ik` gives the pose space, hand-mean convention and priors; it must fit the
    /// translation (a sequence fit without it has no use for the smoothness of the root).
    pub fn new(model: &'a ManoModel, ik: &IkOptions, opts: SequenceOptions) -> Result<Self> {
        let bad = |s: &str| ManoError::from(SequenceError::Options(s.to_owned()));
        if !ik.fit_translation {
            return Err(bad("the sequence fit needs fit_translation"));
        }
        if !(opts.smoothness_weight.is_finite() && opts.smoothness_weight >= 0.0) {
            return Err(bad("smoothness_weight must be finite and ≥ 0"));
        }
        if !(opts.initial_lambda.is_finite() && opts.initial_lambda > 0.0) || opts.max_iterations == 0 {
            return Err(bad("initial_lambda must be > 0 and max_iterations ≥ 1"));
        }
        let weights = [
            opts.relative_cost_tolerance,
            opts.step_tolerance,
            opts.pose_prior_weight,
            opts.shape_prior_weight,
            opts.init_pose_prior_weight,
        ];
        if !weights.iter().all(|t| t.is_finite() && *t >= 0.0) {
            return Err(bad("tolerances and prior weights must be finite and ≥ 0"));
        }
        let eval = IkSolver::new(model, IkOptions { fit_shape: true, fit_translation: true, ..ik.clone() })?;
        let m = 3 + eval.layout.hand + 3;
        // D_c: squared column norms of the keypoint Jacobian at the rest pose (mean shape).
        let rest = ManoParams { flat_hand_mean: ik.flat_hand_mean, ..ManoParams::rest() };
        let (x, base) = eval.pack(&rest)?;
        let p = eval.unpack(&x, &base);
        let mut work = Work::new(eval.layout.n);
        let target = IkTarget::new([Vector3::zeros(); crate::keypoints::NUM_KEYPOINTS]);
        eval.evaluate(&x, &p, &target, &mut work, true);
        let smooth = (0..m).map(|c| opts.smoothness_weight * work.jac.column(c).norm_squared()).collect();
        Ok(Self { opts, ik: ik.clone(), eval, m, smooth })
    }

    /// The sequence options in use.
    pub fn options(&self) -> &SequenceOptions {
        &self.opts
    }

    /// The per-frame IK options of the fits that initialise a sequence: the solver's pose space and convention,
    /// β fixed (free per-frame shapes overfit the noise, 61 unknowns for 63 residuals, and trade off against pose
    /// and translation), [`SequenceOptions::init_iterations`] and [`SequenceOptions::init_pose_prior_weight`].
    pub fn initialisation_options(&self) -> IkOptions {
        IkOptions {
            fit_shape: false,
            max_iterations: self.opts.init_iterations.max(1),
            pose_prior_weight: self.opts.init_pose_prior_weight,
            ..self.ik.clone()
        }
    }

    /// Fits a sequence: `frames` are the take frame indices (strictly increasing; gaps split runs), `targets`
    /// each frame's keypoints and `init` its initial estimate (normally the per-frame fit).
    pub fn fit(&self, frames: &[u64], targets: &[IkTarget], init: &[ManoParams]) -> Result<SequenceFit> {
        let n_frames = frames.len();
        if targets.len() != n_frames || init.len() != n_frames {
            return Err(
                SequenceError::LengthMismatch { frames: n_frames, targets: targets.len(), inits: init.len() }.into()
            );
        }
        if n_frames == 0 {
            return Err(SequenceError::Empty.into());
        }
        for i in 1..n_frames {
            if frames[i] <= frames[i - 1] {
                return Err(SequenceError::FrameOrder { index: i, previous: frames[i - 1], frame: frames[i] }.into());
            }
        }
        for (t, &f) in targets.iter().zip(frames) {
            let bad_weight = t.weights.iter().any(|w| !w.is_finite() || *w < 0.0);
            let bad_point =
                t.keypoints.iter().zip(&t.weights).any(|(p, w)| *w > 0.0 && !p.iter().all(|x| x.is_finite()));
            if bad_weight || bad_point {
                return Err(SequenceError::InvalidTarget { frame: f }.into());
            }
        }
        let mut state = self.initial_state(init)?;
        let linked: Vec<bool> = (0..n_frames)
            .map(|u| u + 2 < n_frames && frames[u + 1] == frames[u] + 1 && frames[u + 2] == frames[u] + 2)
            .collect();
        let runs = 1 + (1..n_frames).filter(|&i| frames[i] != frames[i - 1] + 1).count();
        let nb = if self.opts.fit_shape { NUM_BETAS } else { 0 };
        let pattern = Pattern::new(self.m, nb, &linked);
        let unknowns = pattern.dim();
        let factor_error = |reason: String| ManoError::from(SequenceError::Factorization { unknowns, reason });
        // The pattern is already banded in time (β last), which is the ordering a band wants; AMD finds no better.
        let symbolic = factorize_symbolic_cholesky(
            pattern.symbolic(),
            faer::Side::Upper,
            SymmetricOrdering::Identity,
            Default::default(),
        )
        .map_err(|e| factor_error(format!("{e:?}")))?;
        let par = faer::Par::Seq;
        let mut l_values = vec![0.0; symbolic.len_val()];
        let mut scratch = MemBuffer::try_new(
            symbolic
                .factorize_numeric_llt_scratch::<f64>(par, Default::default())
                .or(symbolic.solve_in_place_scratch::<f64>(1, par)),
        )
        .map_err(|e| factor_error(format!("{e:?}")))?;

        let mut normal = Normal::new(self, &pattern, &linked);
        let mut cost = self.linearise_into(&pattern, &linked, &state, targets, &mut normal);
        let initial_cost = cost;
        // A decrease below the cost's own sampling spread at the noise level is no measurable improvement: Σr²
        // over N noise residuals has a relative standard deviation of √(2/N).
        let residuals = 3 * targets.iter().map(|t| t.weights.iter().filter(|w| **w > 0.0).count()).sum::<usize>();
        let cost_tolerance = if self.opts.noise_level_tolerance && residuals > 0 {
            self.opts.relative_cost_tolerance.max((2.0 / residuals as f64).sqrt())
        } else {
            self.opts.relative_cost_tolerance
        };
        let mut lambda = self.opts.initial_lambda;
        // Nielsen's schedule: λ follows the gain ratio ρ of each step, ν doubles on consecutive rejections.
        let mut nu = 2.0;
        let mut status = FitStatus::MaxIterations;
        let (mut iterations, mut accepted, mut factorizations) = (0usize, 0usize, 0usize);
        let mut damped = vec![0.0; pattern.nnz()];
        let mut step = vec![0.0; unknowns];
        while iterations < self.opts.max_iterations {
            iterations += 1;
            damped.copy_from_slice(&normal.values);
            for j in 0..unknowns {
                let d = pattern.diagonal(j);
                damped[d] += lambda * (normal.values[d] + DAMPING_FLOOR);
            }
            let matrix = SparseColMatRef::new(pattern.symbolic(), &damped);
            // The only failure is a non-positive pivot: damp harder.
            let Ok(llt) = symbolic.factorize_numeric_llt(
                &mut l_values,
                matrix,
                faer::Side::Upper,
                Default::default(),
                par,
                MemStack::new(&mut scratch),
                Default::default(),
            ) else {
                lambda *= nu;
                nu *= 2.0;
                if lambda > 1e12 {
                    status = FitStatus::Stalled;
                    break;
                }
                continue;
            };
            factorizations += 1;
            for (s, g) in step.iter_mut().zip(&normal.grad) {
                *s = -g;
            }
            llt.solve_in_place_with_conj(
                faer::Conj::No,
                faer::MatMut::from_column_major_slice_mut(&mut step, unknowns, 1),
                par,
                MemStack::new(&mut scratch),
            );
            if step.iter().fold(0.0f64, |a, s| a.max(s.abs())) < self.opts.step_tolerance {
                status = FitStatus::StepTolerance;
                break;
            }
            let mut trial = state.clone();
            for (x, s) in trial.x.iter_mut().zip(&step) {
                *x += s;
            }
            for l in 0..nb {
                trial.betas[l] += step[n_frames * self.m + l];
            }
            let trial_cost = self.cost(&linked, &trial, targets).total();
            // Decrease of Σr² the Gauss–Newton model predicts: δᵀ(λ D δ − g), with (H + λ D) δ = −g.
            let predicted = (0..unknowns)
                .map(|j| {
                    let d = pattern.diagonal(j);
                    step[j] * (lambda * (normal.values[d] + DAMPING_FLOOR) * step[j] - normal.grad[j])
                })
                .sum::<f64>();
            if trial_cost.is_finite() && trial_cost < cost {
                let rho = (cost - trial_cost) / predicted.max(f64::MIN_POSITIVE);
                let rel = (cost - trial_cost) / cost.max(f64::MIN_POSITIVE);
                state = trial;
                accepted += 1;
                lambda = (lambda * (1.0 - (2.0 * rho - 1.0).powi(3)).max(1.0 / 3.0)).max(MIN_LAMBDA);
                nu = 2.0;
                if rel < cost_tolerance {
                    status = FitStatus::CostTolerance;
                    break;
                }
                cost = self.linearise_into(&pattern, &linked, &state, targets, &mut normal);
            } else {
                lambda *= nu;
                nu *= 2.0;
                if lambda > 1e12 {
                    status = FitStatus::Stalled;
                    break;
                }
            }
        }
        let parts = self.cost(&linked, &state, targets);
        let report = SequenceReport {
            frames: n_frames,
            runs,
            unknowns,
            iterations,
            accepted_steps: accepted,
            factorizations,
            status,
            converged: status != FitStatus::MaxIterations,
            initial_cost,
            cost: parts.total(),
            data_cost: parts.data,
            smoothness_cost: parts.smoothness,
        };
        let fits = (0..n_frames)
            .into_par_iter()
            .map(|u| {
                let params = self.params(&state, u);
                let (mean_error, max_error) = self.eval.errors(&params, &targets[u]);
                let (initial_mean_error, _) = self.eval.errors(&init[u], &targets[u]);
                let valid = targets[u].weights.iter().filter(|w| **w > 0.0).count();
                let frame_status = if valid < 3 { FitStatus::TooFewKeypoints } else { status };
                let mut work = Work::new(self.eval.layout.n);
                let frame_cost = self.frame_cost(&state, u, &targets[u], &mut work);
                let fit_report = FitReport {
                    iterations,
                    accepted_steps: accepted,
                    converged: frame_status != FitStatus::MaxIterations && frame_status != FitStatus::TooFewKeypoints,
                    status: frame_status,
                    initial_mean_error,
                    mean_error,
                    max_error,
                    cost: frame_cost,
                };
                FrameFit { params, report: fit_report }
            })
            .collect();
        Ok(SequenceFit { frames: fits, betas: state.betas, report })
    }

    /// Per-frame fits from the rigid initial guess (independent, in parallel, with
    /// [`Self::initialisation_options`]), then the sequence fit from them. Returns both: the per-frame fits are
    /// the initialisation (a few iterations with a firmer pose prior), not the per-frame IK run to convergence.
    pub fn fit_from_per_frame(&self, frames: &[u64], targets: &[IkTarget]) -> Result<(Vec<FrameFit>, SequenceFit)> {
        let per_frame_solver = IkSolver::new(self.eval_model(), self.initialisation_options())?;
        // Every frame from the rigid guess: warm starts from the previous frame carry a frame's wrong local
        // minimum into the next ones, which the refinement does not undo (the smoothing test fails with them).
        let per_frame: Vec<FrameFit> = targets
            .par_iter()
            .map(|t| {
                let init = crate::ik::initial_guess(self.eval_model(), t, self.ik.flat_hand_mean)?;
                per_frame_solver.fit_frame(t, &init)
            })
            .collect::<Result<_>>()?;
        let init: Vec<ManoParams> = per_frame.iter().map(|f| f.params.clone()).collect();
        let sequence = self.fit(frames, targets, &init)?;
        Ok((per_frame, sequence))
    }

    fn eval_model(&self) -> &'a ManoModel {
        self.eval.model()
    }

    /// Packs the initial estimates (mean β, unwrapped global orientation).
    fn initial_state(&self, init: &[ManoParams]) -> Result<State> {
        let m = self.m;
        let mut x = vec![0.0; init.len() * m];
        // β: the per-component median of the initial βs (robust to a few frames with a wild shape).
        let betas: [f64; NUM_BETAS] = std::array::from_fn(|l| {
            let mut v: Vec<f64> = init.iter().map(|p| p.betas[l]).collect();
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        });
        for (u, p) in init.iter().enumerate() {
            let (v, _) = self.eval.pack(p)?;
            if !v.iter().all(|a| a.is_finite()) {
                return Err(ManoError::InvalidInput(format!("initial estimate {u} is not finite")));
            }
            x[u * m..(u + 1) * m].copy_from_slice(&v.as_slice()[..m]);
            if u > 0 {
                let prev = Vector3::new(x[(u - 1) * m], x[(u - 1) * m + 1], x[(u - 1) * m + 2]);
                let r = Vector3::new(x[u * m], x[u * m + 1], x[u * m + 2]);
                let nearest = unwrap_rotation(&r, &prev);
                x[u * m..u * m + 3].copy_from_slice(nearest.as_slice());
            }
        }
        Ok(State { x, betas })
    }

    /// Frame `u`'s full unknown vector for the evaluator (orient, hand, transl, β).
    fn frame_vector(&self, state: &State, u: usize) -> DVector<f64> {
        let m = self.m;
        DVector::from_iterator(
            m + NUM_BETAS,
            state.x[u * m..(u + 1) * m].iter().copied().chain(state.betas.iter().copied()),
        )
    }

    /// Frame `u`'s parameters.
    fn params(&self, state: &State, u: usize) -> ManoParams {
        let v = self.frame_vector(state, u);
        self.eval.unpack(&v, &ManoParams::rest())
    }

    /// Frame `u`'s keypoint cost (residuals left in `work.res`).
    fn frame_cost(&self, state: &State, u: usize, target: &IkTarget, work: &mut Work) -> f64 {
        let v = self.frame_vector(state, u);
        let p = self.eval.unpack(&v, &ManoParams::rest());
        if self.eval.evaluate(&v, &p, target, work, false).is_finite() {
            work.res.norm_squared()
        } else {
            f64::INFINITY
        }
    }

    /// The cost's parts at a state.
    fn cost(&self, linked: &[bool], state: &State, targets: &[IkTarget]) -> CostParts {
        let data = (0..targets.len())
            .into_par_iter()
            .map_init(|| Work::new(self.eval.layout.n), |work, u| self.frame_cost(state, u, &targets[u], work))
            .sum();
        let mut parts = CostParts { data, prior: self.prior_cost(state), smoothness: 0.0 };
        self.smoothness(linked, state, |_, _, s| parts.smoothness += s * s);
        parts
    }

    /// Pose prior over all frames plus the shape prior.
    fn prior_cost(&self, state: &State) -> f64 {
        let hand = self.eval.layout.hand;
        let pose: f64 = state.x.chunks(self.m).map(|f| f[3..3 + hand].iter().map(|a| a * a).sum::<f64>()).sum();
        let shape = if self.opts.fit_shape { state.betas.iter().map(|b| b * b).sum::<f64>() } else { 0.0 };
        self.opts.pose_prior_weight * pose + self.opts.shape_prior_weight * shape
    }

    /// Calls `f(u, c, s)` for every smoothness residual `s = √(w_s D_c) Δ²x` centred on frame `u + 1`.
    fn smoothness(&self, linked: &[bool], state: &State, mut f: impl FnMut(usize, usize, f64)) {
        let m = self.m;
        for u in (0..linked.len()).filter(|&u| linked[u]) {
            for c in 0..m {
                let d2 = state.x[u * m + c] - 2.0 * state.x[(u + 1) * m + c] + state.x[(u + 2) * m + c];
                f(u, c, self.smooth[c].sqrt() * d2);
            }
        }
    }

    /// `JᵀJ` (upper triangle, in the pattern's value order), `Jᵀr` and the cost at a state (tests).
    #[cfg(test)]
    fn linearise(
        &self,
        pattern: &Pattern,
        linked: &[bool],
        state: &State,
        targets: &[IkTarget],
    ) -> (Vec<f64>, Vec<f64>, f64) {
        let mut normal = Normal::new(self, pattern, linked);
        let cost = self.linearise_into(pattern, linked, state, targets, &mut normal);
        (normal.values, normal.grad, cost)
    }

    /// Fills `normal` with `JᵀJ`, `Jᵀr` at a state; returns the cost.
    fn linearise_into(
        &self,
        pattern: &Pattern,
        linked: &[bool],
        state: &State,
        targets: &[IkTarget],
        normal: &mut Normal,
    ) -> f64 {
        let n = self.eval.layout.n;
        normal.blocks.par_iter_mut().enumerate().for_each_init(
            || Work::new(n),
            |work, (u, block)| {
                let v = self.frame_vector(state, u);
                let p = self.eval.unpack(&v, &ManoParams::rest());
                let finite = self.eval.evaluate(&v, &p, &targets[u], work, true).is_finite();
                block.cost = if finite { work.res.norm_squared() } else { f64::INFINITY };
                let jac = faer::MatRef::from_column_major_slice(work.jac.as_slice(), work.jac.nrows(), n);
                // Only the upper triangle is read (`Pattern::add_frame`): half the product.
                faer::linalg::matmul::triangular::matmul(
                    faer::MatMut::from_column_major_slice_mut(&mut block.jtj, n, n),
                    BlockStructure::TriangularUpper,
                    faer::Accum::Replace,
                    jac.transpose(),
                    BlockStructure::Rectangular,
                    jac,
                    BlockStructure::Rectangular,
                    1.0,
                    faer::Par::Seq,
                );
                for (c, g) in block.jtr.iter_mut().enumerate() {
                    *g = work.jac.column(c).dot(&work.res);
                }
            },
        );
        let Normal { constant, values, grad, blocks } = normal;
        values.copy_from_slice(constant);
        grad.fill(0.0);
        let mut data = 0.0;
        for (u, block) in blocks.iter().enumerate() {
            pattern.add_frame(values, grad, u, n, &block.jtj, &block.jtr);
            data += block.cost;
        }
        // Priors and smoothness: their JᵀJ is in `constant`, their gradient is linear in the state.
        let (m, hand, n_frames) = (self.m, self.eval.layout.hand, targets.len());
        for u in 0..n_frames {
            for c in 3..3 + hand {
                grad[u * m + c] += self.opts.pose_prior_weight * state.x[u * m + c];
            }
        }
        if self.opts.fit_shape {
            for l in 0..NUM_BETAS {
                grad[n_frames * m + l] += self.opts.shape_prior_weight * state.betas[l];
            }
        }
        let mut smoothness = 0.0;
        self.smoothness(linked, state, |u, c, s| {
            smoothness += s * s;
            let sd = self.smooth[c].sqrt();
            for (a, k) in SECOND_DIFFERENCE.iter().enumerate() {
                grad[(u + a) * m + c] += sd * k * s;
            }
        });
        data + self.prior_cost(state) + smoothness
    }

    /// The state-independent part of `JᵀJ`: the priors' and the smoothness term's.
    fn constant_hessian(&self, pattern: &Pattern, linked: &[bool]) -> Vec<f64> {
        let mut values = vec![0.0; pattern.nnz()];
        let (hand, n_frames) = (self.eval.layout.hand, linked.len());
        for u in 0..n_frames {
            for c in 3..3 + hand {
                pattern.add_diagonal(&mut values, u, c, self.opts.pose_prior_weight);
            }
        }
        if self.opts.fit_shape {
            for l in 0..NUM_BETAS {
                pattern.add_shared_diagonal(&mut values, l, self.opts.shape_prior_weight);
            }
        }
        let k = SECOND_DIFFERENCE;
        for u in (0..n_frames).filter(|&u| linked[u]) {
            for c in 0..self.m {
                for a in 0..3 {
                    pattern.add_diagonal(&mut values, u + a, c, self.smooth[c] * k[a] * k[a]);
                    for b in 0..a {
                        pattern.add_lagged(&mut values, u + a, a - b, c, self.smooth[c] * k[a] * k[b]);
                    }
                }
            }
        }
        values
    }
}

/// Coefficients of the second difference `x_u − 2 x_{u+1} + x_{u+2}`.
const SECOND_DIFFERENCE: [f64; 3] = [1.0, -2.0, 1.0];

/// One frame's `JᵀJ` (`n × n`, column-major, over its unknowns and β), `Jᵀr` and keypoint cost.
struct FrameBlock {
    cost: f64,
    jtj: Vec<f64>,
    jtr: Vec<f64>,
}

/// The normal equations' buffers, reused by every iteration.
struct Normal {
    /// The priors' and smoothness term's `JᵀJ` (state-independent).
    constant: Vec<f64>,
    values: Vec<f64>,
    grad: Vec<f64>,
    blocks: Vec<FrameBlock>,
}

impl Normal {
    fn new(solver: &SequenceSolver<'_>, pattern: &Pattern, linked: &[bool]) -> Self {
        let n = solver.eval.layout.n;
        let blocks =
            (0..linked.len()).map(|_| FrameBlock { cost: 0.0, jtj: vec![0.0; n * n], jtr: vec![0.0; n] }).collect();
        Self {
            constant: solver.constant_hessian(pattern, linked),
            values: vec![0.0; pattern.nnz()],
            grad: vec![0.0; pattern.dim()],
            blocks,
        }
    }
}

/// The cost's parts.
struct CostParts {
    data: f64,
    prior: f64,
    smoothness: f64,
}

impl CostParts {
    fn total(&self) -> f64 {
        self.data + self.prior + self.smoothness
    }
}

/// The axis-angle vector of the same rotation as `r` nearest to `prev` (`r`, or `r` with its angle shifted by
/// ±2π along its axis).
fn unwrap_rotation(r: &Vector3<f64>, prev: &Vector3<f64>) -> Vector3<f64> {
    let theta = r.norm();
    if theta < 1e-12 {
        return *r;
    }
    let tau = std::f64::consts::TAU;
    [*r, r * ((theta - tau) / theta), r * ((theta + tau) / theta)]
        .into_iter()
        .min_by(|a, b| (a - prev).norm_squared().total_cmp(&(b - prev).norm_squared()))
        .unwrap_or(*r)
}

#[cfg(test)]
mod tests;
