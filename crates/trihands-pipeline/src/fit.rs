//! Stage: a take's triangulation parquet (`trihands triangulate`) → a MANO fit parquet
//! ([`trihands_mano::take_fit`]): one row per input row (both hands, frame indices and validity flags kept),
//! with the MANO parameters, per-frame fit errors and the tool pose of every fitted hand-frame. Rows the
//! triangulation dropped, rows of a hand without a model and rows with too few joints stay in the output with
//! `valid = false` and the reason. Optionally each hand is refined by one sequence fit
//! ([`trihands_mano::sequence`]: one β per take, temporal smoothness).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use trihands_mano::take_fit::{KeypointFrame, TakeFit, TakeFitOptions, fit_take, write_fit_parquet};
use trihands_mano::{IkOptions, LoadOptions, ManoModel, SequenceOptions, Side};
use trihands_triangulation::joints::Hand;
use trihands_triangulation::take_parquet::read_take_parquet;

use crate::error::{PipelineError, Result};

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
            ik: take.ik,
            sequence: take.sequence,
        }
    }
}

impl FitStageConfig {
    /// The options of [`fit_take`].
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
}

/// Fits the take at `input` (a triangulation parquet) and writes the fit parquet `out` atomically; an existing
/// `out` is replaced only when it is a MANO fit trihands wrote.
pub fn fit_stage(input: &Path, models: &FitModels, config: &FitStageConfig, out: &Path) -> Result<FitStageReport> {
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
    let fit = fit_take_file(input, models, config)?;
    write_fit_parquet(out, &fit)?;
    Ok(report(&fit))
}

/// Fits the take at `input` in memory (what [`fit_stage`] writes).
pub fn fit_take_file(input: &Path, models: &FitModels, config: &FitStageConfig) -> Result<TakeFit> {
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
    let take = input.file_stem().map_or_else(|| "take".into(), |s| s.to_string_lossy().into_owned());
    Ok(fit_take(&take, &rows, [right.as_ref(), left.as_ref()], &config.take_options())?)
}

/// Per-hand counts and errors of a take fit.
pub fn report(fit: &TakeFit) -> FitStageReport {
    let hand = |hand: Hand| {
        let errors: Vec<f64> =
            fit.fitted().filter(|(r, _)| r.hand == hand).map(|(_, f)| f.fit.report.mean_error).collect();
        HandFitSummary {
            hand,
            rows: fit.rows.iter().filter(|r| r.hand == hand).count(),
            fitted: errors.len(),
            // (An empty sum is −0.0.)
            mean_error_m: if errors.is_empty() { 0.0 } else { errors.iter().sum::<f64>() / errors.len() as f64 },
        }
    };
    FitStageReport {
        take: fit.take.clone(),
        rows: fit.rows.len(),
        frame: fit.frame,
        hands: [hand(Hand::Right), hand(Hand::Left)],
    }
}
