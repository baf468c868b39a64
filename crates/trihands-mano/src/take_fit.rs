//! MANO fits of a whole triangulated take: the per-take parquet of `trihands triangulate` (both hands, read by
//! [`trihands_triangulation::take_parquet`]) in, one fit parquet out.
//!
//! * **Which rows are fitted**: a row whose triangulation status is `triangulated` or `interpolated`, whose hand
//!   has a model, and with at least [`TakeFitOptions::min_joints`] joints. Every other row is kept in the
//!   output as an invalid row (`valid = false`, `status` says why, NaN parameters), so the output has exactly
//!   the input's rows, in the input's order.
//! * **Frame**: the fit lives in the frame of the keypoints it is given ([`KeypointFrame`]): by default the
//!   ego camera's (`joints_ego`), so the tool poses are `camera_from_tool`, as the policy's actions are.
//! * **Warm start** (optional): frames of one hand are fitted in order, each from the previous fit, restarting
//!   from the rigid initial guess after a gap in the frame indices.
//! * **Estimator starts** (optional, [`fit_take_with_starts`]): a row given an [`EstimatorPose`] (in the fit's
//!   frame) starts from it ([`estimator_start`]) instead of the rigid rest-pose guess, warm start or not; rows
//!   without one start as above. Each fitted row records its start ([`FitStart`]).
//! * **Sequence fit** (optional, [`TakeFitOptions::sequence`]): the per-frame fits of a hand are refined by one
//!   [`crate::sequence`] fit of all its fitted rows: one β for the hand, a second-difference smoothness term,
//!   split into runs wherever a frame index is missing (rows that were not fitted are such gaps). The output
//!   columns are the same; `iterations`, `converged` and `fit_status` are then the sequence's.
//!
//! # Output columns (one row per input row; NaN where `valid` is false)
//! `frame` u64, `hand` ("right"/"left"), `triangulation_status` (the input's `status`), `valid` bool,
//! `status` ("fitted" or why not: `not_triangulated`, `too_few_joints`, `hand_not_fitted`), `num_joints` u8
//! (joints present in the input), `global_orient` ×3, `hand_pose` ×45 (axis-angle of joints 1..15 *as the
//! model applies them*: PCA expanded and `hands_mean` added, so use them with `flat_hand_mean = true`),
//! `betas` ×10, `transl` ×3 (f64 fixed-size lists), `fit_error_m` / `fit_max_error_m` / `initial_error_m`
//! (mean and largest keypoint error after the fit, mean before it, metres), `iterations` u32, `converged`
//! bool, `fit_status` (the IK's stop reason, "" when not fitted), `tool_translation` ×3 and `tool_rotation`
//! ×9 (row-major): `frame_from_tool` of the human tool frame ([`crate::tool`]) in the keypoint frame.
//!
//! File metadata: `trihands.format` = [`FIT_FORMAT`], `trihands.keypoint_frame` (`ego_camera` or `world`),
//! `trihands.take`. A file at the output path is replaced only when it is itself a trihands MANO fit (by that
//! metadata) and a regular file; anything else is refused and left as it is. The write is atomic (temporary
//! file, then rename).

use std::path::Path;
use std::sync::Arc;

use arrow_array::{ArrayRef, BooleanArray, FixedSizeListArray, Float64Array, RecordBatch, StringArray, UInt8Array};
use arrow_array::{UInt32Array, UInt64Array};
use arrow_schema::{DataType, Field, Schema};
use nalgebra::Vector3;
use rayon::prelude::*;
use trihands_geometry::Pose;
use trihands_triangulation::joints::Hand;
use trihands_triangulation::take_parquet::HandFrameRow;

use crate::error::{ManoError, Result};
use crate::estimator::{EstimatorPose, estimator_start};
use crate::forward::{HandPose, ManoParams};
use crate::ik::{FrameFit, IkOptions, IkSolver, IkTarget, initial_guess};
use crate::keypoints::KeypointOrder;
use crate::model::{HAND_POSE_DIM, ManoModel, NUM_BETAS};
use crate::sequence::{SequenceOptions, SequenceSolver};
use crate::tool::{mano_to_tcp_for, tcp_pose};

/// `trihands.format` of a fit parquet.
pub const FIT_FORMAT: &str = "trihands-mano-fit/1";

/// Which of the triangulated joints the fit uses.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum KeypointFrame {
    /// `joints_ego`: the ego camera frame (tool poses are `camera_from_tool`).
    #[default]
    EgoCamera,
    /// `joints_world` (tool poses are `world_from_tool`).
    World,
}

impl KeypointFrame {
    /// The name written into the file metadata.
    pub fn name(self) -> &'static str {
        match self {
            KeypointFrame::EgoCamera => "ego_camera",
            KeypointFrame::World => "world",
        }
    }
}

/// Options of [`fit_take`].
#[derive(Clone, Debug, PartialEq)]
pub struct TakeFitOptions {
    /// IK options (shared by both hands).
    pub ik: IkOptions,
    /// Which joints are fitted.
    pub frame: KeypointFrame,
    /// Fewest joints present for a row to be fitted (3..=21; default 6, the palm the initial guess aligns).
    pub min_joints: usize,
    /// Warm-start each hand frame to frame instead of independent parallel fits.
    pub warm_start: bool,
    /// Refine each hand's per-frame fits by a sequence fit (shared β, temporal smoothness); `None` keeps them.
    pub sequence: Option<SequenceOptions>,
}

impl Default for TakeFitOptions {
    fn default() -> Self {
        Self {
            ik: IkOptions::default(),
            frame: KeypointFrame::EgoCamera,
            min_joints: 6,
            warm_start: false,
            sequence: None,
        }
    }
}

/// Why a row was not fitted.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SkipReason {
    /// The triangulation dropped the hand-frame (its status is a drop reason).
    NotTriangulated,
    /// Fewer than `min_joints` joints.
    TooFewJoints,
    /// No model was given for this hand.
    HandNotFitted,
}

impl SkipReason {
    /// The `status` written for it.
    pub fn name(self) -> &'static str {
        match self {
            SkipReason::NotTriangulated => "not_triangulated",
            SkipReason::TooFewJoints => "too_few_joints",
            SkipReason::HandNotFitted => "hand_not_fitted",
        }
    }
}

/// Where a fitted row's IK started.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FitStart {
    /// The rest hand rigidly aligned to the target's palm ([`initial_guess`]).
    Rest,
    /// The previous frame's fit (warm start).
    Previous,
    /// The estimator's pose ([`estimator_start`]).
    Estimator,
}

/// A fitted row.
#[derive(Clone, Debug, PartialEq)]
pub struct FittedHand {
    /// The IK result.
    pub fit: FrameFit,
    /// Where the per-frame IK started.
    pub start: FitStart,
    /// The 45 hand-pose values as the model applies them (see the module docs).
    pub hand_pose: [f64; HAND_POSE_DIM],
    /// `frame_from_tool` in the keypoint frame.
    pub tool: Pose,
}

/// One output row.
#[derive(Clone, Debug, PartialEq)]
pub struct HandFrameFit {
    /// Take frame index.
    pub frame: u64,
    /// Which hand.
    pub hand: Hand,
    /// The input row's triangulation status.
    pub triangulation_status: String,
    /// Joints present in the input.
    pub num_joints: usize,
    /// The fit, or why there is none.
    pub outcome: std::result::Result<FittedHand, SkipReason>,
}

/// The fit of a take.
#[derive(Clone, Debug, PartialEq)]
pub struct TakeFit {
    /// Take name (written to the metadata).
    pub take: String,
    /// The frame the fit lives in.
    pub frame: KeypointFrame,
    /// One row per input row, same order.
    pub rows: Vec<HandFrameFit>,
}

impl TakeFit {
    /// The fitted rows.
    pub fn fitted(&self) -> impl Iterator<Item = (&HandFrameFit, &FittedHand)> {
        self.rows.iter().filter_map(|r| r.outcome.as_ref().ok().map(|f| (r, f)))
    }
}

/// The model for each hand (right = index 0, left = 1); `None` leaves that hand's rows unfitted.
pub type HandModels<'a> = [Option<&'a ManoModel>; 2];

/// Fits every fittable row of a take (see the module docs), each from the rest-pose guess (or warm-started).
pub fn fit_take(take: &str, rows: &[HandFrameRow], models: HandModels<'_>, opts: &TakeFitOptions) -> Result<TakeFit> {
    fit_take_with_starts(take, rows, models, opts, &vec![None; rows.len()])
}

/// [`fit_take`] with an estimator's pose for some rows: `starts[i]` (in the fit's frame, [`TakeFitOptions::frame`])
/// is row `i`'s IK start; rows with `None` start from the rest-pose guess or the previous frame.
pub fn fit_take_with_starts(
    take: &str,
    rows: &[HandFrameRow],
    models: HandModels<'_>,
    opts: &TakeFitOptions,
    starts: &[Option<EstimatorPose>],
) -> Result<TakeFit> {
    if starts.len() != rows.len() {
        return Err(ManoError::InvalidInput(format!("{} estimator starts for {} rows", starts.len(), rows.len())));
    }
    if !(3..=21).contains(&opts.min_joints) {
        return Err(ManoError::InvalidInput(format!("min_joints {} is not in 3..=21", opts.min_joints)));
    }
    let skips: Vec<Option<SkipReason>> = rows
        .iter()
        .map(|r| {
            if !r.has_joints() {
                Some(SkipReason::NotTriangulated)
            } else if models[r.hand.index()].is_none() {
                Some(SkipReason::HandNotFitted)
            } else if r.num_joints() < opts.min_joints {
                Some(SkipReason::TooFewJoints)
            } else {
                None
            }
        })
        .collect();
    let mut fitted: Vec<Option<FittedHand>> = vec![None; rows.len()];
    for hand in Hand::BOTH {
        let Some(model) = models[hand.index()] else { continue };
        // Row indices to fit, in frame order (the parquet is frame-major already; sort to be safe).
        let mut todo: Vec<usize> = (0..rows.len()).filter(|&i| rows[i].hand == hand && skips[i].is_none()).collect();
        todo.sort_by_key(|&i| rows[i].frame);
        let targets: Vec<IkTarget> = todo
            .iter()
            .map(|&i| {
                let joints = match opts.frame {
                    KeypointFrame::EgoCamera => &rows[i].joints_ego,
                    KeypointFrame::World => &rows[i].joints_world,
                };
                IkTarget::from_points(joints, KeypointOrder::EgoExo4d)
            })
            .collect();
        // Before a sequence fit, the per-frame fits are its initialisation (β at the mean shape, a few iterations
        // with a firmer pose prior: `SequenceSolver::initialisation_options`); the sequence fits one β for the hand.
        let sequence_solver =
            opts.sequence.as_ref().map(|seq| SequenceSolver::new(model, &opts.ik, seq.clone())).transpose()?;
        let per_frame_ik = match &sequence_solver {
            Some(seq) => seq.initialisation_options(),
            None => opts.ik.clone(),
        };
        let solver = IkSolver::new(model, per_frame_ik)?;
        let rest_or_estimator = |k: usize, t: &IkTarget| -> Result<(ManoParams, FitStart)> {
            Ok(match &starts[todo[k]] {
                Some(pose) => (estimator_start(model, pose, t)?, FitStart::Estimator),
                None => (initial_guess(model, t, opts.ik.flat_hand_mean)?, FitStart::Rest),
            })
        };
        let (fits, used): (Vec<FrameFit>, Vec<FitStart>) = if opts.warm_start {
            let mut fits: Vec<FrameFit> = Vec::with_capacity(targets.len());
            let mut used = Vec::with_capacity(targets.len());
            for (k, t) in targets.iter().enumerate() {
                let contiguous = k > 0 && rows[todo[k]].frame == rows[todo[k - 1]].frame + 1;
                let (init, start) = match fits.last() {
                    Some(prev) if contiguous && starts[todo[k]].is_none() => (prev.params.clone(), FitStart::Previous),
                    _ => rest_or_estimator(k, t)?,
                };
                fits.push(solver.fit_frame(t, &init)?);
                used.push(start);
            }
            (fits, used)
        } else {
            targets
                .par_iter()
                .enumerate()
                .map(|(k, t)| {
                    let (init, start) = rest_or_estimator(k, t)?;
                    Ok((solver.fit_frame(t, &init)?, start))
                })
                .collect::<Result<Vec<_>>>()?
                .into_iter()
                .unzip()
        };
        let fits = match &sequence_solver {
            Some(seq) if !fits.is_empty() => {
                let frames: Vec<u64> = todo.iter().map(|&i| rows[i].frame).collect();
                let init: Vec<ManoParams> = fits.iter().map(|f| f.params.clone()).collect();
                seq.fit(&frames, &targets, &init)?.frames
            }
            _ => fits,
        };
        let fixed = mano_to_tcp_for(model.side);
        for ((&i, fit), start) in todo.iter().zip(fits).zip(used) {
            let hand_pose = fit.params.full_hand_pose(model)?;
            let tool = tcp_pose(model, &fit.params, &fixed)?;
            fitted[i] = Some(FittedHand { fit, start, hand_pose, tool });
        }
    }
    let out = rows
        .iter()
        .zip(skips)
        .zip(fitted)
        .map(|((r, skip), fit)| HandFrameFit {
            frame: r.frame,
            hand: r.hand,
            triangulation_status: r.status.clone(),
            num_joints: r.num_joints(),
            // Every row without a skip reason was fitted above.
            outcome: fit.ok_or(skip.unwrap_or(SkipReason::HandNotFitted)),
        })
        .collect();
    Ok(TakeFit { take: take.to_owned(), frame: opts.frame, rows: out })
}

/// Parquet bytes of a fit (columns: see the module docs).
pub fn fit_parquet_bytes(fit: &TakeFit) -> std::result::Result<Vec<u8>, String> {
    let n = fit.rows.len();
    let mut frame = Vec::with_capacity(n);
    let (mut hand, mut tri, mut valid, mut status, mut joints) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let (mut orient, mut pose, mut betas, mut transl) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let (mut err, mut max_err, mut init_err, mut iters, mut conv, mut fit_status) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let (mut tool_t, mut tool_r) = (Vec::new(), Vec::new());
    let nan = |v: &mut Vec<f64>, k: usize| v.extend(std::iter::repeat_n(f64::NAN, k));
    for r in &fit.rows {
        frame.push(r.frame);
        hand.push(r.hand.name());
        tri.push(r.triangulation_status.as_str());
        joints.push(u8::try_from(r.num_joints).map_err(|e| e.to_string())?);
        match &r.outcome {
            Ok(f) => {
                let p = &f.fit.params;
                valid.push(true);
                status.push("fitted");
                orient.extend(p.global_orient.iter());
                pose.extend_from_slice(&f.hand_pose);
                betas.extend_from_slice(&p.betas);
                transl.extend(p.transl.iter());
                err.push(f.fit.report.mean_error);
                max_err.push(f.fit.report.max_error);
                init_err.push(f.fit.report.initial_mean_error);
                iters.push(u32::try_from(f.fit.report.iterations).unwrap_or(u32::MAX));
                conv.push(f.fit.report.converged);
                fit_status.push(
                    serde_json::to_value(f.fit.report.status)
                        .ok()
                        .and_then(|v| v.as_str().map(str::to_owned))
                        .unwrap_or_default(),
                );
                tool_t.extend(f.tool.translation.vector.iter());
                let m = f.tool.rotation.to_rotation_matrix().into_inner();
                tool_r.extend((0..9).map(|k| m[(k / 3, k % 3)]));
            }
            Err(reason) => {
                valid.push(false);
                status.push(reason.name());
                nan(&mut orient, 3);
                nan(&mut pose, HAND_POSE_DIM);
                nan(&mut betas, NUM_BETAS);
                nan(&mut transl, 3);
                err.push(f64::NAN);
                max_err.push(f64::NAN);
                init_err.push(f64::NAN);
                iters.push(0);
                conv.push(false);
                fit_status.push(String::new());
                nan(&mut tool_t, 3);
                nan(&mut tool_r, 9);
            }
        }
    }
    let item = || Arc::new(Field::new("item", DataType::Float64, true));
    let list = |k: usize| DataType::FixedSizeList(item(), k as i32);
    let fixed = |values: Vec<f64>, k: usize| -> std::result::Result<ArrayRef, String> {
        Ok(Arc::new(
            FixedSizeListArray::try_new(item(), k as i32, Arc::new(Float64Array::from(values)), None)
                .map_err(|e| e.to_string())?,
        ))
    };
    let fields = vec![
        Field::new("frame", DataType::UInt64, false),
        Field::new("hand", DataType::Utf8, false),
        Field::new("triangulation_status", DataType::Utf8, false),
        Field::new("valid", DataType::Boolean, false),
        Field::new("status", DataType::Utf8, false),
        Field::new("num_joints", DataType::UInt8, false),
        Field::new("global_orient", list(3), false),
        Field::new("hand_pose", list(HAND_POSE_DIM), false),
        Field::new("betas", list(NUM_BETAS), false),
        Field::new("transl", list(3), false),
        Field::new("fit_error_m", DataType::Float64, false),
        Field::new("fit_max_error_m", DataType::Float64, false),
        Field::new("initial_error_m", DataType::Float64, false),
        Field::new("iterations", DataType::UInt32, false),
        Field::new("converged", DataType::Boolean, false),
        Field::new("fit_status", DataType::Utf8, false),
        Field::new("tool_translation", list(3), false),
        Field::new("tool_rotation", list(9), false),
    ];
    let metadata = [
        ("trihands.format".to_owned(), FIT_FORMAT.to_owned()),
        ("trihands.keypoint_frame".to_owned(), fit.frame.name().to_owned()),
        ("trihands.take".to_owned(), fit.take.clone()),
    ];
    let schema = Arc::new(Schema::new(fields).with_metadata(std::collections::HashMap::from(metadata.clone())));
    let columns: Vec<ArrayRef> = vec![
        Arc::new(UInt64Array::from(frame)),
        Arc::new(StringArray::from(hand)),
        Arc::new(StringArray::from(tri)),
        Arc::new(BooleanArray::from(valid)),
        Arc::new(StringArray::from(status)),
        Arc::new(UInt8Array::from(joints)),
        fixed(orient, 3)?,
        fixed(pose, HAND_POSE_DIM)?,
        fixed(betas, NUM_BETAS)?,
        fixed(transl, 3)?,
        Arc::new(Float64Array::from(err)),
        Arc::new(Float64Array::from(max_err)),
        Arc::new(Float64Array::from(init_err)),
        Arc::new(UInt32Array::from(iters)),
        Arc::new(BooleanArray::from(conv)),
        Arc::new(StringArray::from(fit_status)),
        fixed(tool_t, 3)?,
        fixed(tool_r, 9)?,
    ];
    let batch = RecordBatch::try_new(schema.clone(), columns).map_err(|e| e.to_string())?;
    // In the file's key-value metadata too (the schema's is only inside the serialised arrow schema).
    let kv = metadata.iter().map(|(k, v)| parquet::file::metadata::KeyValue::new(k.clone(), v.clone())).collect();
    let props = parquet::file::properties::WriterProperties::builder()
        .set_compression(parquet::basic::Compression::SNAPPY)
        .set_key_value_metadata(Some(kv))
        .build();
    let mut buf = Vec::new();
    let mut w = parquet::arrow::ArrowWriter::try_new(&mut buf, schema, Some(props)).map_err(|e| e.to_string())?;
    w.write(&batch).map_err(|e| e.to_string())?;
    w.close().map_err(|e| e.to_string())?;
    Ok(buf)
}

/// The `trihands.format` of an existing parquet file, if it has one.
fn parquet_format(path: &Path) -> Option<String> {
    use parquet::file::reader::{FileReader, SerializedFileReader};
    let reader = SerializedFileReader::new(std::fs::File::open(path).ok()?).ok()?;
    let kv = reader.metadata().file_metadata().key_value_metadata()?;
    kv.iter().find(|e| e.key == "trihands.format").and_then(|e| e.value.clone())
}

/// Writes a fit parquet atomically. An existing file at `path` is replaced only if it is a regular file that is
/// itself a trihands MANO fit; anything else is refused ([`ManoError::UnsafeOutput`]) and not touched.
pub fn write_fit_parquet(path: &Path, fit: &TakeFit) -> Result<()> {
    if path.exists() || path.is_symlink() {
        let regular = std::fs::symlink_metadata(path).is_ok_and(|m| m.file_type().is_file());
        if regular && parquet_format(path).as_deref() != Some(FIT_FORMAT) {
            return Err(ManoError::UnsafeOutput {
                path: path.to_owned(),
                reason: "it exists and is not a MANO fit trihands wrote (no trihands.format metadata); nothing was \
                         changed"
                    .into(),
            });
        }
    }
    let bytes = fit_parquet_bytes(fit).map_err(|message| ManoError::Parquet { path: path.to_owned(), message })?;
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|source| ManoError::Io { path: dir.to_owned(), source })?;
    }
    // Refuses symlinks, directories and special files; temporary file then rename.
    trihands_triangulation::io::write_atomic(path, &bytes).map_err(|e| match e {
        trihands_triangulation::TriangulationError::UnsafeOutput { path, reason } => {
            ManoError::UnsafeOutput { path, reason }
        }
        other => ManoError::Take(other),
    })
}

/// One row of a fit parquet, as read back by [`read_fit_parquet`].
#[derive(Clone, Debug, PartialEq)]
pub struct FitRow {
    /// Take frame index.
    pub frame: u64,
    /// Which hand.
    pub hand: Hand,
    /// The triangulation's status of the input row.
    pub triangulation_status: String,
    /// `"fitted"` or why not.
    pub status: String,
    /// Joints present in the input.
    pub num_joints: u8,
    /// The parameters of a valid row (axis-angle, `flat_hand_mean = true`); `None` for an invalid one.
    pub params: Option<ManoParams>,
    /// Mean keypoint error after the fit (metres; NaN when invalid).
    pub fit_error_m: f64,
    /// `frame_from_tool` of a valid row.
    pub tool: Option<Pose>,
}

/// A fit parquet's rows and its keypoint frame (`trihands.keypoint_frame`). Errors name the file and the row.
pub fn read_fit_parquet(path: &Path) -> Result<(Vec<FitRow>, String)> {
    use arrow_array::cast::AsArray;
    use arrow_array::types::{Float64Type, UInt8Type, UInt64Type};
    use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;

    let bad = |record: usize, reason: String| ManoError::KeypointFile { path: path.to_owned(), record, reason };
    if parquet_format(path).as_deref() != Some(FIT_FORMAT) {
        return Err(bad(0, format!("not a trihands MANO fit (no trihands.format = {FIT_FORMAT})")));
    }
    let file = std::fs::File::open(path).map_err(|source| ManoError::Io { path: path.to_owned(), source })?;
    let builder = ParquetRecordBatchReaderBuilder::try_new(file).map_err(|e| bad(0, e.to_string()))?;
    let frame_name = builder.schema().metadata().get("trihands.keypoint_frame").cloned().unwrap_or_default();
    let mut out = Vec::new();
    for batch in builder.build().map_err(|e| bad(0, e.to_string()))? {
        let batch = batch.map_err(|e| bad(0, e.to_string()))?;
        let col = |name: &str| batch.column_by_name(name).ok_or_else(|| bad(0, format!("no column {name:?}")));
        let ty = |name: &str| bad(0, format!("column {name:?} has the wrong type"));
        let frame = col("frame")?.as_primitive_opt::<UInt64Type>().ok_or_else(|| ty("frame"))?;
        let hand = col("hand")?.as_string_opt::<i32>().ok_or_else(|| ty("hand"))?;
        let tri = col("triangulation_status")?.as_string_opt::<i32>().ok_or_else(|| ty("triangulation_status"))?;
        let status = col("status")?.as_string_opt::<i32>().ok_or_else(|| ty("status"))?;
        let valid = col("valid")?.as_boolean_opt().ok_or_else(|| ty("valid"))?;
        let joints = col("num_joints")?.as_primitive_opt::<UInt8Type>().ok_or_else(|| ty("num_joints"))?;
        let err = col("fit_error_m")?.as_primitive_opt::<Float64Type>().ok_or_else(|| ty("fit_error_m"))?;
        let lists: Vec<_> = ["global_orient", "hand_pose", "betas", "transl", "tool_translation", "tool_rotation"]
            .iter()
            .map(|name| col(name)?.as_fixed_size_list_opt().ok_or_else(|| ty(name)))
            .collect::<Result<_>>()?;
        for row in 0..batch.num_rows() {
            let record = out.len();
            // 1-based in the error, like the keypoint files.
            let cell = |k: usize| -> Result<Vec<f64>> {
                let v = lists[k].value(row);
                let p = v.as_primitive_opt::<Float64Type>().ok_or_else(|| bad(record + 1, "list of f64".into()))?;
                Ok(p.values().to_vec())
            };
            let side = Hand::parse(hand.value(row))
                .ok_or_else(|| bad(record + 1, format!("hand {:?} is not right/left", hand.value(row))))?;
            let (params, tool) = if valid.value(row) {
                let (o, hp, b, t, tt, tr) = (cell(0)?, cell(1)?, cell(2)?, cell(3)?, cell(4)?, cell(5)?);
                let all = [&o, &hp, &b, &t, &tt, &tr];
                if all.iter().any(|v| v.iter().any(|x| !x.is_finite())) {
                    return Err(bad(record + 1, "a valid row holds a NaN or infinity".into()));
                }
                let betas: [f64; NUM_BETAS] =
                    b.as_slice().try_into().map_err(|_| bad(record + 1, "betas: wrong length".into()))?;
                let params = ManoParams {
                    global_orient: Vector3::new(o[0], o[1], o[2]),
                    hand_pose: HandPose::AxisAngle(hp),
                    betas,
                    transl: Vector3::new(t[0], t[1], t[2]),
                    flat_hand_mean: true,
                };
                let m = nalgebra::Matrix3::from_row_slice(&tr);
                let rotation = nalgebra::UnitQuaternion::from_matrix(&m);
                if (rotation.to_rotation_matrix().into_inner() - m).amax() > 1e-6 {
                    return Err(bad(record + 1, "tool_rotation is not a rotation".into()));
                }
                let tool = Pose::from_parts(nalgebra::Translation3::new(tt[0], tt[1], tt[2]), rotation);
                (Some(params), Some(tool))
            } else {
                (None, None)
            };
            out.push(FitRow {
                frame: frame.value(row),
                hand: side,
                triangulation_status: tri.value(row).to_owned(),
                status: status.value(row).to_owned(),
                num_joints: joints.value(row),
                params,
                fit_error_m: err.value(row),
                tool,
            });
        }
    }
    Ok((out, frame_name))
}
