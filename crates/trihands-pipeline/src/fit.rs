//! Stage: a take's triangulation parquet (`trihands triangulate`) → a MANO fit parquet
//! ([`trihands_mano::take_fit`]): one row per input row (both hands, frame indices and validity flags kept),
//! with the MANO parameters, per-frame fit errors and the tool pose of every fitted hand-frame. Rows the
//! triangulation dropped, rows of a hand without a model and rows with too few joints stay in the output with
//! `valid = false` and the reason. Optionally each hand is refined by one sequence fit
//! ([`trihands_mano::sequence`]: one β per take, temporal smoothness). With `init = "estimator"` the IK starts
//! from the single-view estimator's MANO pose in the take's `keypoints.jsonl` ([`crate::fit_init`]), where
//! there is one.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use trihands_mano::take_fit::{
    FitStart, KeypointFrame, TakeFit, TakeFitOptions, fit_take_with_starts, write_fit_parquet,
};
use trihands_mano::{IkOptions, LoadOptions, ManoModel, SequenceOptions, Side};
use trihands_triangulation::joints::Hand;
use trihands_triangulation::take_parquet::read_take_parquet;

use crate::error::{PipelineError, Result};
pub use crate::fit_init::{FitInit, InitCounts};

/// Which hands of a take are fitted (the other hand's rows stay in the output, marked not fitted).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FitHands {
    /// Both hands (a take with triangulated left-hand frames then needs a left model).
    #[default]
    Both,
    /// The right hand only.
    Right,
    /// The left hand only.
    Left,
}

/// Settings of the fit stage (every field has a default; `trihands mano fit --print-config` writes them).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FitStageConfig {
    /// Which hands are fitted.
    pub hands: FitHands,
    /// Fit the ego-camera joints (tool poses `camera_from_tool`, what `build-human` reads) or the world joints.
    pub frame: KeypointFrame,
    /// Fewest joints present for a hand-frame to be fitted (3 to 21; 6 = the palm the initial guess aligns).
    pub min_joints: usize,
    /// Warm-start each hand frame to frame instead of independent parallel fits.
    pub warm_start: bool,
    /// Where each hand-frame's IK starts: `rest` (the rest hand aligned to the palm) or `estimator` (the
    /// estimator's MANO pose from the take's `keypoints.jsonl`, see [`crate::fit_init`]; needs the take
    /// directory). Hand-frames without one start from the rest pose either way.
    pub init: FitInit,
    /// The per-frame IK (pose space, priors, iterations, tolerances).
    pub ik: IkOptions,
    /// Refine each hand by one sequence fit (shared β, second-difference smoothness); absent (`None`) keeps
    /// the per-frame fits. In a TOML file, a `[sequence]` table (even empty) turns it on with its defaults.
    pub sequence: Option<SequenceOptions>,
}

impl Default for FitStageConfig {
    fn default() -> Self {
        let take = TakeFitOptions::default();
        Self {
            hands: FitHands::Both,
            frame: take.frame,
            min_joints: take.min_joints,
            warm_start: take.warm_start,
            init: FitInit::Rest,
            ik: take.ik,
            sequence: take.sequence,
        }
    }
}

impl FitStageConfig {
    /// The options of [`trihands_mano::take_fit::fit_take`].
    pub fn take_options(&self) -> TakeFitOptions {
        TakeFitOptions {
            ik: self.ik.clone(),
            frame: self.frame,
            min_joints: self.min_joints,
            warm_start: self.warm_start,
            sequence: self.sequence.clone(),
        }
    }
}

/// The MANO model files: the right hand's, and the left hand's (needed when left-hand frames are fitted).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct FitModels {
    /// MANO_RIGHT (.npz or chumpy-free .pkl).
    pub right: PathBuf,
    /// MANO_LEFT, loaded as a left model.
    pub left: Option<PathBuf>,
}

/// What the fit did for one hand.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct HandFitSummary {
    /// The hand.
    pub hand: Hand,
    /// Rows of this hand in the take.
    pub rows: usize,
    /// Rows fitted.
    pub fitted: usize,
    /// Mean keypoint error of the fitted rows (m; 0 when none).
    pub mean_error_m: f64,
    /// Fitted rows whose IK started from the estimator's pose.
    pub estimator_starts: usize,
    /// Fitted rows that started from the rest-pose guess.
    pub rest_starts: usize,
    /// Fitted rows warm-started from the previous frame.
    pub previous_starts: usize,
    /// Fraction of the fitted rows whose IK converged (0 when none).
    pub converged_fraction: f64,
    /// Mean IK iterations of the fitted rows (0 when none).
    pub mean_iterations: f64,
}

/// What [`fit_stage`] wrote.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct FitStageReport {
    /// Take name (the input file's stem).
    pub take: String,
    /// Rows written (= rows of the input).
    pub rows: usize,
    /// The frame the tool poses live in.
    pub frame: KeypointFrame,
    /// Per hand: right, left.
    pub hands: [HandFitSummary; 2],
    /// The initialisation asked for.
    pub init: FitInit,
    /// With `init = estimator`: where each hand's starts came from (right, left).
    pub init_sources: Option<[InitCounts; 2]>,
}

/// Fits the take at `input` (a triangulation parquet) and writes the fit parquet `out` atomically; an existing
/// `out` is replaced only when it is a MANO fit trihands wrote. `init = estimator` needs the take directory:
/// [`fit_stage_with_take`].
pub fn fit_stage(input: &Path, models: &FitModels, config: &FitStageConfig, out: &Path) -> Result<FitStageReport> {
    fit_stage_with_take(input, models, config, None, out)
}

/// [`fit_stage`] with the trihands take directory the parquet was triangulated from (`take.json`, `poses.jsonl`,
/// `keypoints.jsonl`), where `init = estimator` reads the estimator's poses.
pub fn fit_stage_with_take(
    input: &Path,
    models: &FitModels,
    config: &FitStageConfig,
    take_dir: Option<&Path>,
    out: &Path,
) -> Result<FitStageReport> {
    // The output is checked before the fit, which is the expensive part.
    if !out.extension().is_some_and(|e| e.eq_ignore_ascii_case("parquet")) {
        return Err(PipelineError::InvalidConfig(format!(
            "the fit of a take is parquet: name the output <file>.parquet (got {})",
            out.display()
        )));
    }
    if out == input {
        return Err(PipelineError::InvalidConfig(format!("the output {} is the input take", out.display())));
    }
    let (fit, sources) = fit_take_file_with_take(input, models, config, take_dir)?;
    write_fit_parquet(out, &fit)?;
    let mut report = report(&fit);
    report.init = config.init;
    report.init_sources = sources;
    Ok(report)
}

/// Fits the take at `input` in memory (what [`fit_stage`] writes).
pub fn fit_take_file(input: &Path, models: &FitModels, config: &FitStageConfig) -> Result<TakeFit> {
    Ok(fit_take_file_with_take(input, models, config, None)?.0)
}

/// [`fit_take_file`] with the take directory (for `init = estimator`), and where the estimator starts came
/// from.
pub fn fit_take_file_with_take(
    input: &Path,
    models: &FitModels,
    config: &FitStageConfig,
    take_dir: Option<&Path>,
) -> Result<(TakeFit, Option<[InitCounts; 2]>)> {
    if config.init == FitInit::Estimator && take_dir.is_none() {
        return Err(PipelineError::InvalidConfig(
            "init = estimator reads the estimator's MANO poses from the take's keypoints.jsonl: give the take \
             directory (trihands mano fit --take DIR)"
                .into(),
        ));
    }
    let rows = read_take_parquet(input)?;
    let load = |path: &Path, side: Side| {
        ManoModel::load_with(path, LoadOptions { side: Some(side), ..LoadOptions::default() })
    };
    let right = if config.hands != FitHands::Left { Some(load(&models.right, Side::Right)?) } else { None };
    let left = match (config.hands, &models.left) {
        (FitHands::Right, _) => None,
        (_, Some(path)) => Some(load(path, Side::Left)?),
        (FitHands::Left, None) => {
            return Err(PipelineError::InvalidConfig("fitting the left hand needs a left MANO model".into()));
        }
        (FitHands::Both, None) => {
            let left_rows = rows.iter().filter(|r| r.hand == Hand::Left && r.has_joints()).count();
            if left_rows > 0 {
                return Err(PipelineError::Input {
                    path: input.into(),
                    message: format!(
                        "{left_rows} triangulated left-hand frames: give a left MANO model, or fit the right \
                         hand only to keep them unfitted"
                    ),
                });
            }
            None
        }
    };
    let (starts, sources) = match (config.init, take_dir) {
        (FitInit::Estimator, Some(dir)) => {
            let (starts, counts) = crate::fit_init::estimator_starts(dir, &rows, config.frame)?;
            (starts, Some(counts))
        }
        _ => (vec![None; rows.len()], None),
    };
    let take = input.file_stem().map_or_else(|| "take".into(), |s| s.to_string_lossy().into_owned());
    let models = [right.as_ref(), left.as_ref()];
    Ok((fit_take_with_starts(&take, &rows, models, &config.take_options(), &starts)?, sources))
}

/// Per-hand counts and errors of a take fit.
pub fn report(fit: &TakeFit) -> FitStageReport {
    let hand = |hand: Hand| {
        let fitted: Vec<_> = fit.fitted().filter(|(r, _)| r.hand == hand).map(|(_, f)| f).collect();
        let mean = |v: &dyn Fn(&trihands_mano::take_fit::FittedHand) -> f64| {
            // (An empty sum is −0.0.)
            if fitted.is_empty() { 0.0 } else { fitted.iter().map(|&f| v(f)).sum::<f64>() / fitted.len() as f64 }
        };
        let starts = |s: FitStart| fitted.iter().filter(|f| f.start == s).count();
        HandFitSummary {
            hand,
            rows: fit.rows.iter().filter(|r| r.hand == hand).count(),
            fitted: fitted.len(),
            mean_error_m: mean(&|f| f.fit.report.mean_error),
            estimator_starts: starts(FitStart::Estimator),
            rest_starts: starts(FitStart::Rest),
            previous_starts: starts(FitStart::Previous),
            converged_fraction: mean(&|f| f64::from(u8::from(f.fit.report.converged))),
            mean_iterations: mean(&|f| f.fit.report.iterations as f64),
        }
    };
    FitStageReport {
        take: fit.take.clone(),
        rows: fit.rows.len(),
        frame: fit.frame,
        hands: [hand(Hand::Right), hand(Hand::Left)],
        init: FitInit::Rest,
        init_sources: None,
    }
}
