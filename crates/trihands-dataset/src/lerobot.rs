//! LeRobotDataset v2.1 and v3.0 reading, and v3.0 writing.
//!
//! See `../shared/ref/datasets.md` §1 for the layouts. The reader loads `meta/info.json`, the episodes and
//! tasks metadata and every data parquet into memory ([`LeRobotDataset`]) and validates them as it goes:
//! missing columns, list lengths that differ from `info.json`, nulls, NaN/∞ in float features, timestamps or
//! frame indices that do not increase within an episode, episode indices that are not `0, 1, 2, …` in order,
//! and metadata counts that disagree with the data are all typed [`DatasetError`]s naming the file and row.
//!
//! Video features (`dtype: "video"`) are not in the parquet: the reader keeps their per-episode
//! `from_timestamp`/`to_timestamp` (v3.0) and the mp4 path of each episode; [`crate::video`] decodes the frames
//! (crate feature `video`), and [`LeRobotDataset::decode_video_column`] turns them into an image column. Image features (`dtype: "image"`) come back as the
//! PNG/JPEG bytes stored in the parquet ([`Column::Image`]); [`crate::image`] decodes them.
//!
//! The writer ([`write_v30`]) follows what lerobot 0.4.4 is known to load (§1.8): Snappy parquet, one row
//! group per episode, `fixed_size_list<float>` vectors, no `huggingface` schema metadata, a `tasks.parquet`
//! whose pandas metadata makes the task string the index, a reduced episodes parquet, and a `stats.json`.
//! Video features are not written. The whole dataset is written into a temporary sibling directory and renamed
//! into place, so a failed write leaves nothing behind; an existing output is never overwritten.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_array::builder::{ListBuilder, StringBuilder};
use arrow_array::cast::AsArray;
use arrow_array::types::{Float32Type, Float64Type, Int32Type, Int64Type};
use arrow_array::{
    Array, ArrayRef, BinaryArray, BooleanArray, FixedSizeListArray, Float32Array, Float64Array, Int64Array,
    RecordBatch, StringArray, StructArray,
};
use arrow_schema::{DataType, Field, Fields, Schema};
use parquet::arrow::ArrowWriter;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::basic::Compression;
use parquet::file::properties::WriterProperties;
use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::error::{DatasetError, Result, io_err};
use crate::stats::StatsAccumulator;

/// The five columns every LeRobot dataset has.
pub const DEFAULT_COLUMNS: [&str; 5] = ["timestamp", "frame_index", "episode_index", "index", "task_index"];

/// Dataset format version.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Version {
    /// lerobot 0.3.x: one parquet per episode, JSON Lines metadata.
    V21,
    /// lerobot 0.4.x: many episodes per parquet, parquet metadata.
    V30,
}

/// One entry of `info.json`'s `features`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FeatureInfo {
    /// numpy dtype string, `image`, `video` or `string`.
    pub dtype: String,
    /// Shape (`[N]` for vectors, `[H, W, C]` for images).
    pub shape: Vec<usize>,
    /// Dimension names (list, dict or null).
    #[serde(default)]
    pub names: Value,
    /// Video info (`video.height`, …), present for video features.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub info: Option<Value>,
}

impl FeatureInfo {
    /// Number of scalar values per frame (product of the shape).
    pub fn numel(&self) -> usize {
        // Saturating: an absurd shape gives a count no column matches, never an overflow.
        self.shape.iter().try_fold(1usize, |a, &d| a.checked_mul(d)).unwrap_or(usize::MAX)
    }

    /// A float32 vector feature with names.
    pub fn float32(names: &[String]) -> Self {
        Self { dtype: "float32".into(), shape: vec![names.len()], names: serde_json::json!(names), info: None }
    }
}

/// The fields of `meta/info.json` this crate uses; the whole JSON is kept in `raw`.
#[derive(Clone, Debug, PartialEq)]
pub struct Info {
    /// `codebase_version`.
    pub codebase_version: String,
    /// `robot_type`.
    pub robot_type: Option<String>,
    /// `fps`.
    pub fps: u32,
    /// `total_episodes`.
    pub total_episodes: usize,
    /// `total_frames`.
    pub total_frames: usize,
    /// `chunks_size`.
    pub chunks_size: usize,
    /// `data_path` template.
    pub data_path: String,
    /// `video_path` template.
    pub video_path: Option<String>,
    /// `features` in file order.
    pub features: Vec<(String, FeatureInfo)>,
    /// The whole JSON object.
    pub raw: Value,
}

/// Where an episode's frames of one video feature are.
#[derive(Clone, Debug, PartialEq)]
pub struct VideoSpan {
    /// The mp4 (relative to the dataset root).
    pub path: PathBuf,
    /// Start of the episode inside the mp4, seconds (0 in v2.1).
    pub from_timestamp: f64,
    /// End of the episode inside the mp4, seconds (NaN when unknown, v2.1).
    pub to_timestamp: f64,
}

/// One episode's metadata.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeMeta {
    /// `episode_index`.
    pub index: i64,
    /// Task strings.
    pub tasks: Vec<String>,
    /// Number of frames.
    pub length: usize,
    /// First global row (inclusive) in [`LeRobotDataset::frames`].
    pub from: usize,
    /// End global row (exclusive).
    pub to: usize,
    /// Video spans by feature key.
    pub videos: BTreeMap<String, VideoSpan>,
}

/// An encoded image cell (`struct<bytes, path>`).
#[derive(Clone, Debug, PartialEq)]
pub struct ImageCell {
    /// PNG or JPEG bytes.
    pub bytes: Vec<u8>,
    /// The file name lerobot recorded (may be empty).
    pub path: String,
}

/// A feature column, `dim` values per frame, row-major.
#[derive(Clone, Debug, PartialEq)]
pub enum Column {
    /// `float32` features (vectors, or scalars with `dim == 1`).
    F32 {
        /// Values per frame.
        dim: usize,
        /// `frames · dim` values.
        values: Vec<f32>,
    },
    /// `float64` features.
    F64 {
        /// Values per frame.
        dim: usize,
        /// `frames · dim` values.
        values: Vec<f64>,
    },
    /// Integer features (`int64`, `int32`, …).
    I64 {
        /// Values per frame.
        dim: usize,
        /// `frames · dim` values.
        values: Vec<i64>,
    },
    /// `bool` features.
    Bool {
        /// Values per frame.
        dim: usize,
        /// `frames · dim` values.
        values: Vec<bool>,
    },
    /// `image` features: one encoded image per frame.
    Image(Vec<ImageCell>),
}

impl Column {
    /// Number of frames.
    pub fn len(&self) -> usize {
        match self {
            Self::F32 { dim, values } => values.len() / (*dim).max(1),
            Self::F64 { dim, values } => values.len() / (*dim).max(1),
            Self::I64 { dim, values } => values.len() / (*dim).max(1),
            Self::Bool { dim, values } => values.len() / (*dim).max(1),
            Self::Image(v) => v.len(),
        }
    }

    /// True when there are no frames.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Frame `row` of a float column as `f64`s.
    pub fn row_f64(&self, row: usize) -> Option<Vec<f64>> {
        match self {
            Self::F32 { dim, values } => {
                values.get(row * dim..(row + 1) * dim).map(|s| s.iter().map(|&v| f64::from(v)).collect())
            }
            Self::F64 { dim, values } => values.get(row * dim..(row + 1) * dim).map(<[f64]>::to_vec),
            _ => None,
        }
    }
}

/// All frames of a dataset, in global row order.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct Frames {
    /// `timestamp` (seconds within the episode).
    pub timestamp: Vec<f32>,
    /// `frame_index` within the episode.
    pub frame_index: Vec<i64>,
    /// `episode_index`.
    pub episode_index: Vec<i64>,
    /// Global `index`.
    pub index: Vec<i64>,
    /// `task_index`.
    pub task_index: Vec<i64>,
    /// The other non-video features by key.
    pub columns: BTreeMap<String, Column>,
}

impl Frames {
    /// Number of frames.
    pub fn len(&self) -> usize {
        self.timestamp.len()
    }

    /// True when empty.
    pub fn is_empty(&self) -> bool {
        self.timestamp.is_empty()
    }
}

/// A LeRobot dataset held in memory.
#[derive(Clone, Debug, PartialEq)]
pub struct LeRobotDataset {
    /// Where it was read from (empty for datasets built in memory).
    pub root: PathBuf,
    /// Format version.
    pub version: Version,
    /// `meta/info.json`.
    pub info: Info,
    /// Task strings by `task_index`.
    pub tasks: Vec<String>,
    /// Episodes in order.
    pub episodes: Vec<EpisodeMeta>,
    /// All frames.
    pub frames: Frames,
}

// ---------------------------------------------------------------------------------------------------------
// Reading

fn parquet_err(path: &Path) -> impl Fn(parquet::errors::ParquetError) -> DatasetError + '_ {
    move |e| DatasetError::Parquet { path: path.into(), message: e.to_string() }
}

fn arrow_err(path: &Path) -> impl Fn(arrow_schema::ArrowError) -> DatasetError + '_ {
    move |e| DatasetError::Parquet { path: path.into(), message: e.to_string() }
}

fn read_json(path: &Path) -> Result<Value> {
    let text = std::fs::read_to_string(path).map_err(io_err(path))?;
    serde_json::from_str(&text).map_err(|e| DatasetError::Json {
        path: path.into(),
        line: e.line(),
        message: e.to_string(),
    })
}

fn read_jsonl(path: &Path) -> Result<Vec<(usize, Value)>> {
    let text = std::fs::read_to_string(path).map_err(io_err(path))?;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let v = serde_json::from_str(line).map_err(|e| DatasetError::Json {
            path: path.into(),
            line: i + 1,
            message: e.to_string(),
        })?;
        out.push((i + 1, v));
    }
    Ok(out)
}

fn json_field<'a>(v: &'a Value, key: &str, path: &Path, line: usize) -> Result<&'a Value> {
    v.get(key).ok_or_else(|| DatasetError::Json { path: path.into(), line, message: format!("missing field `{key}`") })
}

fn json_usize(v: &Value, key: &str, path: &Path, line: usize) -> Result<usize> {
    json_field(v, key, path, line)?.as_u64().map(|x| x as usize).ok_or_else(|| DatasetError::Json {
        path: path.into(),
        line,
        message: format!("`{key}` is not a non-negative integer"),
    })
}

/// Most values one frame of a non-image feature may declare.
const MAX_FEATURE_VALUES: usize = 1 << 24;

fn parse_info(path: &Path) -> Result<Info> {
    let raw = read_json(path)?;
    let version = json_field(&raw, "codebase_version", path, 1)?.as_str().unwrap_or_default().to_string();
    let features_json = json_field(&raw, "features", path, 1)?.as_object().ok_or_else(|| DatasetError::Json {
        path: path.into(),
        line: 1,
        message: "`features` is not an object".into(),
    })?;
    let mut features = Vec::new();
    for (k, v) in features_json {
        let f: FeatureInfo = serde_json::from_value(v.clone()).map_err(|e| DatasetError::Json {
            path: path.into(),
            line: 1,
            message: format!("feature `{k}`: {e}"),
        })?;
        if !matches!(f.dtype.as_str(), "image" | "video") && f.numel() > MAX_FEATURE_VALUES {
            return Err(DatasetError::Json {
                path: path.into(),
                line: 1,
                message: format!("feature `{k}`: shape {:?} is more than {MAX_FEATURE_VALUES} values a frame", f.shape),
            });
        }
        features.push((k.clone(), f));
    }
    Ok(Info {
        codebase_version: version,
        robot_type: raw.get("robot_type").and_then(Value::as_str).map(str::to_string),
        fps: u32::try_from(json_usize(&raw, "fps", path, 1)?).map_err(|_| DatasetError::Json {
            path: path.into(),
            line: 1,
            message: "`fps` does not fit 32 bits".into(),
        })?,
        total_episodes: json_usize(&raw, "total_episodes", path, 1)?,
        total_frames: json_usize(&raw, "total_frames", path, 1)?,
        chunks_size: raw.get("chunks_size").and_then(Value::as_u64).unwrap_or(1000).max(1) as usize,
        data_path: json_field(&raw, "data_path", path, 1)?.as_str().unwrap_or_default().to_string(),
        video_path: raw.get("video_path").and_then(Value::as_str).map(str::to_string),
        features,
        raw,
    })
}

/// Widest zero padding [`format_template`] applies (`{chunk_index:03d}` is 3).
const MAX_TEMPLATE_WIDTH: usize = 32;

/// Fills a Python-style template such as `data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet`.
pub fn format_template(template: &str, values: &[(&str, &str)], ints: &[(&str, i64)]) -> String {
    let mut out = String::new();
    let mut rest = template;
    while let Some(start) = rest.find('{') {
        out.push_str(&rest[..start]);
        let Some(end) = rest[start..].find('}') else {
            out.push_str(&rest[start..]);
            return out;
        };
        let field = &rest[start + 1..start + end];
        let (name, spec) = field.split_once(':').unwrap_or((field, ""));
        if let Some((_, v)) = values.iter().find(|(k, _)| *k == name) {
            out.push_str(v);
        } else if let Some((_, v)) = ints.iter().find(|(k, _)| *k == name) {
            let width: usize = spec.trim_start_matches('0').trim_end_matches('d').parse().unwrap_or(usize::MAX);
            if width <= MAX_TEMPLATE_WIDTH || spec.is_empty() {
                let width = if spec.is_empty() { 0 } else { width };
                out.push_str(&format!("{v:0width$}"));
            } else {
                // An absurd or unparsable width: the placeholder stays, so the path names no file.
                out.push_str(&rest[start..start + end + 1]);
            }
        } else {
            out.push_str(&rest[start..start + end + 1]);
        }
        rest = &rest[start + end + 1..];
    }
    out.push_str(rest);
    out
}

fn read_batches(path: &Path) -> Result<(Vec<RecordBatch>, usize)> {
    let mut batches = Vec::new();
    let mut rows = 0;
    for b in batch_reader(path, &[])? {
        let b = b.map_err(arrow_err(path))?;
        rows += b.num_rows();
        batches.push(b);
    }
    Ok((batches, rows))
}

/// The record batches of a parquet file, read as they are consumed, without the top-level columns named
/// in `skip` (never read from disk: a training set's image bytes stay in the file).
fn batch_reader(path: &Path, skip: &[&str]) -> Result<parquet::arrow::arrow_reader::ParquetRecordBatchReader> {
    let file = File::open(path).map_err(io_err(path))?;
    let mut builder = ParquetRecordBatchReaderBuilder::try_new(file).map_err(parquet_err(path))?;
    if !skip.is_empty() {
        let keep: Vec<usize> = builder
            .schema()
            .fields()
            .iter()
            .enumerate()
            .filter(|(_, f)| !skip.contains(&f.name().as_str()))
            .map(|(i, _)| i)
            .collect();
        let mask = parquet::arrow::ProjectionMask::roots(builder.parquet_schema(), keep);
        builder = builder.with_projection(mask);
    }
    builder.with_batch_size(8192).build().map_err(parquet_err(path))
}

fn column<'a>(batch: &'a RecordBatch, name: &str, path: &Path) -> Result<&'a ArrayRef> {
    batch.column_by_name(name).ok_or_else(|| DatasetError::MissingColumn { path: path.into(), column: name.into() })
}

fn type_err(path: &Path, name: &str, expected: &str, found: &DataType) -> DatasetError {
    DatasetError::ColumnType {
        path: path.into(),
        column: name.into(),
        expected: expected.into(),
        found: found.to_string(),
    }
}

/// The child array of a list cell (fixed-size, 32- or 64-bit offsets), or `None` for a non-list array.
fn list_cell(array: &ArrayRef, row: usize) -> Option<ArrayRef> {
    if let Some(l) = array.as_fixed_size_list_opt() {
        Some(l.value(row))
    } else if let Some(l) = array.as_list_opt::<i32>() {
        Some(l.value(row))
    } else {
        array.as_list_opt::<i64>().map(|l| l.value(row))
    }
}

/// Typed numeric sink for [`read_numeric`].
enum Sink<'a> {
    F32(&'a mut Vec<f32>),
    F64(&'a mut Vec<f64>),
    I64(&'a mut Vec<i64>),
    Bool(&'a mut Vec<bool>),
}

/// Appends `dim` values per row of `array` (a scalar column when `dim == 1` and not a list) to `sink`,
/// checking lengths, nulls and finiteness. `row0` is the file row of the batch's first row.
fn read_numeric(array: &ArrayRef, dim: usize, sink: Sink<'_>, path: &Path, name: &str, row0: usize) -> Result<()> {
    let is_list = matches!(array.data_type(), DataType::FixedSizeList(..) | DataType::List(_) | DataType::LargeList(_));
    let mut sink = sink;
    let mut push_array = |a: &dyn Array, row: usize| -> Result<()> {
        if a.null_count() > 0 {
            return Err(DatasetError::NullValue { path: path.into(), row, column: name.into() });
        }
        let non_finite = || DatasetError::NonFinite { path: path.into(), row, column: name.into() };
        match &mut sink {
            Sink::F32(out) => {
                if let Some(p) = a.as_primitive_opt::<Float32Type>() {
                    if p.values().iter().any(|v| !v.is_finite()) {
                        return Err(non_finite());
                    }
                    out.extend_from_slice(p.values());
                } else if let Some(p) = a.as_primitive_opt::<Float64Type>() {
                    if p.values().iter().any(|v| !v.is_finite()) {
                        return Err(non_finite());
                    }
                    out.extend(p.values().iter().map(|&v| v as f32));
                } else {
                    return Err(type_err(path, name, "float", a.data_type()));
                }
            }
            Sink::F64(out) => {
                if let Some(p) = a.as_primitive_opt::<Float64Type>() {
                    if p.values().iter().any(|v| !v.is_finite()) {
                        return Err(non_finite());
                    }
                    out.extend_from_slice(p.values());
                } else if let Some(p) = a.as_primitive_opt::<Float32Type>() {
                    if p.values().iter().any(|v| !v.is_finite()) {
                        return Err(non_finite());
                    }
                    out.extend(p.values().iter().map(|&v| f64::from(v)));
                } else {
                    return Err(type_err(path, name, "double", a.data_type()));
                }
            }
            Sink::I64(out) => {
                if let Some(p) = a.as_primitive_opt::<Int64Type>() {
                    out.extend_from_slice(p.values());
                } else if let Some(p) = a.as_primitive_opt::<Int32Type>() {
                    out.extend(p.values().iter().map(|&v| i64::from(v)));
                } else {
                    return Err(type_err(path, name, "int64", a.data_type()));
                }
            }
            Sink::Bool(out) => {
                let b = a.as_boolean_opt().ok_or_else(|| type_err(path, name, "bool", a.data_type()))?;
                out.extend(b.iter().map(|v| v.unwrap_or(false)));
            }
        }
        Ok(())
    };
    if is_list {
        for i in 0..array.len() {
            let row = row0 + i;
            if array.is_null(i) {
                return Err(DatasetError::NullValue { path: path.into(), row, column: name.into() });
            }
            let cell = list_cell(array, i).ok_or_else(|| type_err(path, name, "list", array.data_type()))?;
            if cell.len() != dim {
                return Err(DatasetError::WrongLength {
                    path: path.into(),
                    row,
                    column: name.into(),
                    expected: dim,
                    found: cell.len(),
                });
            }
            push_array(cell.as_ref(), row)?;
        }
        Ok(())
    } else if dim == 1 {
        // Scalar column: check per row to report the right row on errors.
        if array.null_count() > 0 {
            let row = (0..array.len()).find(|&i| array.is_null(i)).unwrap_or(0);
            return Err(DatasetError::NullValue { path: path.into(), row: row0 + row, column: name.into() });
        }
        match push_array(array.as_ref(), row0) {
            Err(DatasetError::NonFinite { .. }) => {
                let row = first_non_finite(array).unwrap_or(0);
                Err(DatasetError::NonFinite { path: path.into(), row: row0 + row, column: name.into() })
            }
            other => other,
        }
    } else {
        Err(type_err(path, name, &format!("list of {dim}"), array.data_type()))
    }
}

fn first_non_finite(array: &ArrayRef) -> Option<usize> {
    if let Some(p) = array.as_primitive_opt::<Float32Type>() {
        p.values().iter().position(|v| !v.is_finite())
    } else {
        array.as_primitive_opt::<Float64Type>().and_then(|p| p.values().iter().position(|v| !v.is_finite()))
    }
}

fn read_images(array: &ArrayRef, out: &mut Vec<ImageCell>, path: &Path, name: &str, row0: usize) -> Result<()> {
    let s = array.as_struct_opt().ok_or_else(|| type_err(path, name, "struct<bytes, path>", array.data_type()))?;
    let bytes = s
        .column_by_name("bytes")
        .ok_or_else(|| DatasetError::MissingColumn { path: path.into(), column: format!("{name}.bytes") })?;
    let paths = s.column_by_name("path");
    for i in 0..s.len() {
        let row = row0 + i;
        if s.is_null(i) || bytes.is_null(i) {
            return Err(DatasetError::NullValue { path: path.into(), row, column: name.into() });
        }
        let b: Vec<u8> = if let Some(b) = bytes.as_binary_opt::<i32>() {
            b.value(i).to_vec()
        } else if let Some(b) = bytes.as_binary_opt::<i64>() {
            b.value(i).to_vec()
        } else {
            return Err(type_err(path, name, "binary", bytes.data_type()));
        };
        let p = paths
            .and_then(|p| {
                if p.is_null(i) {
                    None
                } else if let Some(s) = p.as_string_opt::<i32>() {
                    Some(s.value(i).to_string())
                } else {
                    p.as_string_opt::<i64>().map(|s| s.value(i).to_string())
                }
            })
            .unwrap_or_default();
        out.push(ImageCell { bytes: b, path: p });
    }
    Ok(())
}

fn int_scalar(batch: &RecordBatch, name: &str, path: &Path, row0: usize) -> Result<Vec<i64>> {
    let mut v = Vec::new();
    read_numeric(column(batch, name, path)?, 1, Sink::I64(&mut v), path, name, row0)?;
    Ok(v)
}

fn float_scalar(batch: &RecordBatch, name: &str, path: &Path, row0: usize) -> Result<Vec<f64>> {
    let mut v = Vec::new();
    read_numeric(column(batch, name, path)?, 1, Sink::F64(&mut v), path, name, row0)?;
    Ok(v)
}

fn string_cell(array: &ArrayRef, i: usize) -> Option<String> {
    if array.is_null(i) {
        return None;
    }
    if let Some(s) = array.as_string_opt::<i32>() {
        Some(s.value(i).to_string())
    } else {
        array.as_string_opt::<i64>().map(|s| s.value(i).to_string())
    }
}

fn string_list(batch: &RecordBatch, name: &str, path: &Path, row0: usize) -> Result<Vec<Vec<String>>> {
    let array = column(batch, name, path)?;
    let mut out = Vec::new();
    for i in 0..array.len() {
        let cell = list_cell(array, i).ok_or_else(|| type_err(path, name, "list<string>", array.data_type()))?;
        let mut v = Vec::new();
        for j in 0..cell.len() {
            v.push(string_cell(&cell, j).ok_or_else(|| DatasetError::NullValue {
                path: path.into(),
                row: row0 + i,
                column: name.into(),
            })?);
        }
        out.push(v);
    }
    Ok(out)
}

/// Per-feature reading plan.
enum Plan {
    F32(usize),
    F64(usize),
    I64(usize),
    Bool(usize),
    Image,
}

fn plan_for(f: &FeatureInfo) -> Option<Plan> {
    let n = f.numel();
    match f.dtype.as_str() {
        "float32" | "float16" => Some(Plan::F32(n)),
        "float64" => Some(Plan::F64(n)),
        "int64" | "int32" | "int16" | "int8" | "uint8" | "uint16" | "uint32" => Some(Plan::I64(n)),
        "bool" => Some(Plan::Bool(n)),
        "image" => Some(Plan::Image),
        _ => None,
    }
}

/// Running validation state across data files.
struct Validator {
    next_episode: i64,
    current_episode: Option<i64>,
    last_timestamp: f32,
    last_frame: i64,
    last_index: Option<i64>,
}

impl Validator {
    fn check(&mut self, path: &Path, row: usize, ep: i64, frame: i64, ts: f32, index: i64) -> Result<()> {
        if self.current_episode != Some(ep) {
            if ep != self.next_episode {
                return Err(DatasetError::EpisodeGap {
                    path: path.into(),
                    row,
                    expected: self.next_episode,
                    found: ep,
                });
            }
            self.current_episode = Some(ep);
            self.next_episode = ep + 1;
        } else {
            if ts.is_nan() || ts <= self.last_timestamp {
                return Err(DatasetError::OutOfOrder {
                    path: path.into(),
                    row,
                    column: "timestamp".into(),
                    previous: f64::from(self.last_timestamp),
                    found: f64::from(ts),
                });
            }
            if frame != self.last_frame + 1 {
                return Err(DatasetError::OutOfOrder {
                    path: path.into(),
                    row,
                    column: "frame_index".into(),
                    previous: self.last_frame as f64,
                    found: frame as f64,
                });
            }
        }
        if let Some(last) = self.last_index
            && index != last + 1
        {
            return Err(DatasetError::OutOfOrder {
                path: path.into(),
                row,
                column: "index".into(),
                previous: last as f64,
                found: index as f64,
            });
        }
        self.last_index = Some(index);
        self.last_timestamp = ts;
        self.last_frame = frame;
        Ok(())
    }
}

/// What [`read_data_file`] loads besides the default columns.
#[derive(Clone, Copy)]
struct DataPlan {
    /// Read `image` features (false: leave them in the file, for [`crate::lazy`]).
    images: bool,
    /// Frames of the whole dataset (`info.json`): columns are reserved to this size up front, so a large
    /// dataset does not briefly hold a doubled vector while it grows.
    total_frames: usize,
}

fn read_data_file(
    path: &Path,
    features: &[(String, FeatureInfo)],
    frames: &mut Frames,
    validator: &mut Validator,
    plan: DataPlan,
) -> Result<()> {
    let skip: Vec<&str> = if plan.images {
        Vec::new()
    } else {
        features.iter().filter(|(_, f)| f.dtype == "image").map(|(k, _)| k.as_str()).collect()
    };
    // Batch by batch: only one batch of arrow data exists beside the growing columns.
    let mut row0 = 0;
    for batch in batch_reader(path, &skip)? {
        let batch = &batch.map_err(arrow_err(path))?;
        let ts = float_scalar(batch, "timestamp", path, row0)?;
        let frame = int_scalar(batch, "frame_index", path, row0)?;
        let ep = int_scalar(batch, "episode_index", path, row0)?;
        let index = int_scalar(batch, "index", path, row0)?;
        let task = int_scalar(batch, "task_index", path, row0)?;
        for i in 0..batch.num_rows() {
            validator.check(path, row0 + i, ep[i], frame[i], ts[i] as f32, index[i])?;
        }
        frames.timestamp.extend(ts.iter().map(|&t| t as f32));
        frames.frame_index.extend(frame);
        frames.episode_index.extend(ep);
        frames.index.extend(index);
        frames.task_index.extend(task);
        for (name, f) in features {
            if DEFAULT_COLUMNS.contains(&name.as_str()) {
                continue;
            }
            let Some(kind) = plan_for(f) else { continue };
            if skip.contains(&name.as_str()) {
                continue;
            }
            let array = column(batch, name, path)?;
            let n = plan.total_frames;
            // `info.json` is not trusted: a reservation that cannot be made is skipped (the vector grows).
            fn reserved<T>(n: usize) -> Vec<T> {
                let mut v = Vec::new();
                let _ = v.try_reserve_exact(n);
                v
            }
            let entry = frames.columns.entry(name.clone()).or_insert_with(|| match kind {
                Plan::F32(dim) => Column::F32 { dim, values: reserved(n.saturating_mul(dim)) },
                Plan::F64(dim) => Column::F64 { dim, values: reserved(n.saturating_mul(dim)) },
                Plan::I64(dim) => Column::I64 { dim, values: reserved(n.saturating_mul(dim)) },
                Plan::Bool(dim) => Column::Bool { dim, values: reserved(n.saturating_mul(dim)) },
                Plan::Image => Column::Image(reserved(n)),
            });
            match entry {
                Column::F32 { dim, values } => read_numeric(array, *dim, Sink::F32(values), path, name, row0)?,
                Column::F64 { dim, values } => read_numeric(array, *dim, Sink::F64(values), path, name, row0)?,
                Column::I64 { dim, values } => read_numeric(array, *dim, Sink::I64(values), path, name, row0)?,
                Column::Bool { dim, values } => read_numeric(array, *dim, Sink::Bool(values), path, name, row0)?,
                Column::Image(cells) => read_images(array, cells, path, name, row0)?,
            }
        }
        row0 += batch.num_rows();
    }
    Ok(())
}

fn read_tasks_v30(path: &Path) -> Result<Vec<String>> {
    let (batches, _) = read_batches(path)?;
    let mut pairs = Vec::new();
    let mut row0 = 0;
    for b in &batches {
        let idx = int_scalar(b, "task_index", path, row0)?;
        let names = b
            .column_by_name("__index_level_0__")
            .or_else(|| b.column_by_name("task"))
            .ok_or_else(|| DatasetError::MissingColumn { path: path.into(), column: "__index_level_0__".into() })?;
        for (i, ti) in idx.iter().enumerate() {
            let s = string_cell(names, i).ok_or_else(|| DatasetError::NullValue {
                path: path.into(),
                row: row0 + i,
                column: "task".into(),
            })?;
            pairs.push((*ti, s, row0 + i));
        }
        row0 += b.num_rows();
    }
    tasks_from_pairs(path, pairs)
}

fn tasks_from_pairs(path: &Path, mut pairs: Vec<(i64, String, usize)>) -> Result<Vec<String>> {
    pairs.sort_by_key(|p| p.0);
    let mut tasks = Vec::new();
    for (k, (ti, s, row)) in pairs.into_iter().enumerate() {
        if ti != k as i64 {
            return Err(DatasetError::Inconsistent {
                path: path.into(),
                message: format!("row {row}: task indices are not 0..n (found {ti} at position {k})"),
            });
        }
        tasks.push(s);
    }
    Ok(tasks)
}

/// Per-video-key columns of an episodes batch: key, chunk, file, from, to.
type VideoColumns = (String, Vec<i64>, Vec<i64>, Vec<f64>, Vec<f64>);

struct V30Episode {
    meta: EpisodeMeta,
    data_file: (i64, i64),
}

fn read_episodes_v30(root: &Path, info: &Info) -> Result<Vec<V30Episode>> {
    let dir = root.join("meta/episodes");
    let mut files = Vec::new();
    let mut chunks: Vec<PathBuf> =
        std::fs::read_dir(&dir).map_err(io_err(&dir))?.filter_map(|e| e.ok().map(|e| e.path())).collect();
    chunks.sort();
    for c in chunks {
        let mut fs: Vec<PathBuf> = std::fs::read_dir(&c)
            .map_err(io_err(&c))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|e| e == "parquet"))
            .collect();
        fs.sort();
        files.extend(fs);
    }
    let video_keys: Vec<&String> = info.features.iter().filter(|(_, f)| f.dtype == "video").map(|(k, _)| k).collect();
    let mut out = Vec::new();
    for path in &files {
        let (batches, _) = read_batches(path)?;
        let mut row0 = 0;
        for b in &batches {
            let idx = int_scalar(b, "episode_index", path, row0)?;
            let tasks = string_list(b, "tasks", path, row0)?;
            let length = int_scalar(b, "length", path, row0)?;
            let chunk = int_scalar(b, "data/chunk_index", path, row0)?;
            let file = int_scalar(b, "data/file_index", path, row0)?;
            let from = int_scalar(b, "dataset_from_index", path, row0)?;
            let to = int_scalar(b, "dataset_to_index", path, row0)?;
            let mut videos: Vec<VideoColumns> = Vec::new();
            for key in &video_keys {
                let p = |s: &str| format!("videos/{key}/{s}");
                videos.push((
                    (*key).clone(),
                    int_scalar(b, &p("chunk_index"), path, row0)?,
                    int_scalar(b, &p("file_index"), path, row0)?,
                    float_scalar(b, &p("from_timestamp"), path, row0)?,
                    float_scalar(b, &p("to_timestamp"), path, row0)?,
                ));
            }
            for i in 0..b.num_rows() {
                let row = row0 + i;
                let bad =
                    |m: String| DatasetError::Inconsistent { path: path.clone(), message: format!("row {row}: {m}") };
                if length[i] < 0 || from[i] < 0 || to[i] - from[i] != length[i] {
                    return Err(bad(format!(
                        "length {} does not match dataset_from_index {} .. dataset_to_index {}",
                        length[i], from[i], to[i]
                    )));
                }
                let mut vmap = BTreeMap::new();
                for (key, vc, vf, vfrom, vto) in &videos {
                    let template = info.video_path.clone().unwrap_or_default();
                    let rel = format_template(
                        &template,
                        &[("video_key", key.as_str())],
                        &[("chunk_index", vc[i]), ("file_index", vf[i])],
                    );
                    vmap.insert(
                        key.clone(),
                        VideoSpan { path: rel.into(), from_timestamp: vfrom[i], to_timestamp: vto[i] },
                    );
                }
                out.push(V30Episode {
                    meta: EpisodeMeta {
                        index: idx[i],
                        tasks: tasks[i].clone(),
                        length: length[i] as usize,
                        from: from[i] as usize,
                        to: to[i] as usize,
                        videos: vmap,
                    },
                    data_file: (chunk[i], file[i]),
                });
            }
            row0 += b.num_rows();
        }
    }
    for (k, e) in out.iter().enumerate() {
        if e.meta.index != k as i64 {
            let path = files.first().cloned().unwrap_or(dir.clone());
            return Err(DatasetError::EpisodeGap { path, row: k, expected: k as i64, found: e.meta.index });
        }
    }
    Ok(out)
}

fn check_against_meta(
    root: &Path,
    info: &Info,
    tasks: &[String],
    episodes: &[EpisodeMeta],
    frames: &Frames,
) -> Result<()> {
    let data_dir = root.join("data");
    let mut offset = 0;
    for e in episodes {
        let rows = frames.episode_index.iter().skip(offset).take_while(|&&x| x == e.index).count();
        if rows != e.length || e.from != offset {
            return Err(DatasetError::Inconsistent {
                path: data_dir.clone(),
                message: format!(
                    "episode {} has {rows} frames from row {offset} in the data, metadata says {} from {}",
                    e.index, e.length, e.from
                ),
            });
        }
        offset += rows;
    }
    if offset != frames.len() {
        return Err(DatasetError::Inconsistent {
            path: data_dir.clone(),
            message: format!("{} frames in the data but episodes cover {offset}", frames.len()),
        });
    }
    let info_path = root.join("meta/info.json");
    if info.total_frames != frames.len() || info.total_episodes != episodes.len() {
        return Err(DatasetError::Inconsistent {
            path: info_path,
            message: format!(
                "info.json says {} episodes / {} frames, found {} / {}",
                info.total_episodes,
                info.total_frames,
                episodes.len(),
                frames.len()
            ),
        });
    }
    if let Some(row) = frames.task_index.iter().position(|&t| t < 0 || t as usize >= tasks.len()) {
        return Err(DatasetError::Inconsistent {
            path: data_dir,
            message: format!("global row {row}: task_index {} but {} tasks", frames.task_index[row], tasks.len()),
        });
    }
    Ok(())
}

impl LeRobotDataset {
    /// Opens a v3.0 or v2.1 dataset (the version comes from `meta/info.json`). A dataset written by
    /// trihands is first verified against its `meta/trihands_checksums.json`; one without it (foreign, or an
    /// older trihands) is read unverified ([`crate::integrity`]).
    pub fn open(root: &Path) -> Result<Self> {
        crate::integrity::verify_dataset(root)?;
        Self::open_unverified(root)
    }

    /// [`Self::open`] without the checksum check (for callers that verified already).
    pub(crate) fn open_unverified(root: &Path) -> Result<Self> {
        let info_path = root.join("meta/info.json");
        let info = parse_info(&info_path)?;
        match info.codebase_version.as_str() {
            "v3.0" => Self::open_v30(root, info, true).map(|(ds, _)| ds),
            "v2.1" | "v2.0" => Self::open_v21(root, info),
            other => Err(DatasetError::Unsupported { path: info_path, message: format!("codebase_version {other:?}") }),
        }
    }

    /// A v3.0 dataset without its `image` columns (they stay in the data files), and the data files in
    /// row order (for [`crate::lazy`]). Not verified against a checksum manifest.
    pub(crate) fn open_v30_without_images(root: &Path) -> Result<(Self, Vec<PathBuf>)> {
        let info_path = root.join("meta/info.json");
        let info = parse_info(&info_path)?;
        if info.codebase_version != "v3.0" {
            return Err(DatasetError::Unsupported {
                path: info_path,
                message: format!("codebase_version {:?} (reading images on demand needs v3.0)", info.codebase_version),
            });
        }
        Self::open_v30(root, info, false)
    }

    fn open_v30(root: &Path, info: Info, images: bool) -> Result<(Self, Vec<PathBuf>)> {
        let tasks = read_tasks_v30(&root.join("meta/tasks.parquet"))?;
        let eps = read_episodes_v30(root, &info)?;
        let mut files: Vec<(i64, i64)> = Vec::new();
        for e in &eps {
            if !files.contains(&e.data_file) {
                files.push(e.data_file);
            }
        }
        let mut frames = Frames::default();
        let mut validator =
            Validator { next_episode: 0, current_episode: None, last_timestamp: 0.0, last_frame: 0, last_index: None };
        let plan = DataPlan { images, total_frames: info.total_frames };
        let mut paths = Vec::new();
        for (c, f) in files {
            let rel = format_template(&info.data_path, &[], &[("chunk_index", c), ("file_index", f)]);
            let path = root.join(rel);
            read_data_file(&path, &info.features, &mut frames, &mut validator, plan)?;
            paths.push(path);
        }
        let episodes: Vec<EpisodeMeta> = eps.into_iter().map(|e| e.meta).collect();
        check_against_meta(root, &info, &tasks, &episodes, &frames)?;
        Ok((Self { root: root.into(), version: Version::V30, info, tasks, episodes, frames }, paths))
    }

    fn open_v21(root: &Path, info: Info) -> Result<Self> {
        let tasks_path = root.join("meta/tasks.jsonl");
        let mut pairs = Vec::new();
        for (line, v) in read_jsonl(&tasks_path)? {
            let ti = json_usize(&v, "task_index", &tasks_path, line)? as i64;
            let s = json_field(&v, "task", &tasks_path, line)?.as_str().unwrap_or_default().to_string();
            pairs.push((ti, s, line));
        }
        let tasks = tasks_from_pairs(&tasks_path, pairs)?;
        let eps_path = root.join("meta/episodes.jsonl");
        let video_keys: Vec<String> =
            info.features.iter().filter(|(_, f)| f.dtype == "video").map(|(k, _)| k.clone()).collect();
        let mut episodes = Vec::new();
        let mut offset = 0;
        for (k, (line, v)) in read_jsonl(&eps_path)?.into_iter().enumerate() {
            let index = json_usize(&v, "episode_index", &eps_path, line)? as i64;
            if index != k as i64 {
                return Err(DatasetError::EpisodeGap {
                    path: eps_path,
                    row: line - 1,
                    expected: k as i64,
                    found: index,
                });
            }
            let length = json_usize(&v, "length", &eps_path, line)?;
            let ep_tasks = json_field(&v, "tasks", &eps_path, line)?
                .as_array()
                .map(|a| a.iter().filter_map(|t| t.as_str().map(str::to_string)).collect())
                .unwrap_or_default();
            let chunk = index / info.chunks_size as i64;
            let mut videos = BTreeMap::new();
            for key in &video_keys {
                let rel = format_template(
                    info.video_path.as_deref().unwrap_or_default(),
                    &[("video_key", key.as_str())],
                    &[("episode_chunk", chunk), ("episode_index", index)],
                );
                videos.insert(key.clone(), VideoSpan { path: rel.into(), from_timestamp: 0.0, to_timestamp: f64::NAN });
            }
            episodes.push(EpisodeMeta { index, tasks: ep_tasks, length, from: offset, to: offset + length, videos });
            offset += length;
        }
        let mut frames = Frames::default();
        let mut validator =
            Validator { next_episode: 0, current_episode: None, last_timestamp: 0.0, last_frame: 0, last_index: None };
        for e in &episodes {
            let chunk = e.index / info.chunks_size as i64;
            let rel = format_template(&info.data_path, &[], &[("episode_chunk", chunk), ("episode_index", e.index)]);
            let plan = DataPlan { images: true, total_frames: info.total_frames };
            read_data_file(&root.join(rel), &info.features, &mut frames, &mut validator, plan)?;
        }
        check_against_meta(root, &info, &tasks, &episodes, &frames)?;
        Ok(Self { root: root.into(), version: Version::V21, info, tasks, episodes, frames })
    }

    /// The float feature `key` of global row `row`.
    pub fn row_f64(&self, key: &str, row: usize) -> Option<Vec<f64>> {
        self.frames.columns.get(key).and_then(|c| c.row_f64(row))
    }

    /// The rows `from..to` of episode `e`.
    pub fn episode_rows(&self, e: usize) -> Option<std::ops::Range<usize>> {
        self.episodes.get(e).map(|m| m.from..m.to)
    }

    /// The feature spec of `key`.
    pub fn feature(&self, key: &str) -> Option<&FeatureInfo> {
        self.info.features.iter().find(|(k, _)| k == key).map(|(_, f)| f)
    }
}

// ---------------------------------------------------------------------------------------------------------
// Building and writing

/// Assembles a dataset in memory from per-episode columns, computing timestamps and indices.
#[derive(Clone, Debug)]
pub struct DatasetBuilder {
    fps: u32,
    robot_type: Option<String>,
    features: Vec<(String, FeatureInfo)>,
    tasks: Vec<String>,
    episodes: Vec<EpisodeMeta>,
    frames: Frames,
}

impl DatasetBuilder {
    /// A builder for a dataset at `fps` with the given non-default features (float32/float64/int64/bool
    /// vectors or `image`).
    pub fn new(fps: u32, robot_type: Option<&str>, features: Vec<(String, FeatureInfo)>) -> Result<Self> {
        if fps == 0 {
            return Err(DatasetError::InvalidInput("fps must be positive".into()));
        }
        let mut columns = BTreeMap::new();
        for (k, f) in &features {
            if DEFAULT_COLUMNS.contains(&k.as_str()) {
                return Err(DatasetError::InvalidInput(format!("`{k}` is a default column")));
            }
            let col = match plan_for(f) {
                Some(Plan::F32(dim)) => Column::F32 { dim, values: Vec::new() },
                Some(Plan::F64(dim)) => Column::F64 { dim, values: Vec::new() },
                Some(Plan::I64(dim)) => Column::I64 { dim, values: Vec::new() },
                Some(Plan::Bool(dim)) => Column::Bool { dim, values: Vec::new() },
                Some(Plan::Image) => Column::Image(Vec::new()),
                None => {
                    return Err(DatasetError::InvalidInput(format!("feature `{k}`: dtype {} not writable", f.dtype)));
                }
            };
            columns.insert(k.clone(), col);
        }
        Ok(Self {
            fps,
            robot_type: robot_type.map(str::to_string),
            features,
            tasks: Vec::new(),
            episodes: Vec::new(),
            frames: Frames { columns, ..Frames::default() },
        })
    }

    /// Adds one episode of `length` frames with task `task`; `columns` must hold every feature with
    /// `length · dim` values (images: `length` cells).
    pub fn add_episode(&mut self, task: &str, length: usize, mut columns: BTreeMap<String, Column>) -> Result<()> {
        if length == 0 {
            return Err(DatasetError::InvalidInput("empty episode".into()));
        }
        for (k, existing) in &self.frames.columns {
            let c = columns.get(k).ok_or_else(|| DatasetError::InvalidInput(format!("episode lacks feature `{k}`")))?;
            let same_kind = std::mem::discriminant(c) == std::mem::discriminant(existing);
            let dims_ok = match (c, existing) {
                (Column::F32 { dim: a, .. }, Column::F32 { dim: b, .. })
                | (Column::F64 { dim: a, .. }, Column::F64 { dim: b, .. })
                | (Column::I64 { dim: a, .. }, Column::I64 { dim: b, .. })
                | (Column::Bool { dim: a, .. }, Column::Bool { dim: b, .. }) => a == b,
                _ => true,
            };
            if !same_kind || !dims_ok || c.len() != length {
                return Err(DatasetError::InvalidInput(format!(
                    "feature `{k}`: {} frames or wrong type/dimension for a {length}-frame episode",
                    c.len()
                )));
            }
            if let Column::F32 { values, .. } = c
                && let Some(i) = values.iter().position(|v| !v.is_finite())
            {
                return Err(DatasetError::NonFinite { path: k.into(), row: i / c_dim(c), column: k.clone() });
            }
        }
        let task_index = match self.tasks.iter().position(|t| t == task) {
            Some(i) => i,
            None => {
                self.tasks.push(task.to_string());
                self.tasks.len() - 1
            }
        };
        let ep = self.episodes.len() as i64;
        let from = self.frames.len();
        for f in 0..length {
            self.frames.timestamp.push(f as f32 / self.fps as f32);
            self.frames.frame_index.push(f as i64);
            self.frames.episode_index.push(ep);
            self.frames.index.push((from + f) as i64);
            self.frames.task_index.push(task_index as i64);
        }
        for (k, existing) in self.frames.columns.iter_mut() {
            if let Some(c) = columns.remove(k) {
                append_column(existing, c);
            }
        }
        self.episodes.push(EpisodeMeta {
            index: ep,
            tasks: vec![task.to_string()],
            length,
            from,
            to: from + length,
            videos: BTreeMap::new(),
        });
        Ok(())
    }

    /// The finished in-memory dataset (v3.0, not yet written).
    pub fn finish(self) -> LeRobotDataset {
        let mut features = self.features;
        let scalar = |dtype: &str| FeatureInfo { dtype: dtype.into(), shape: vec![1], names: Value::Null, info: None };
        features.push(("timestamp".into(), scalar("float32")));
        for k in ["frame_index", "episode_index", "index", "task_index"] {
            features.push((k.into(), scalar("int64")));
        }
        let info = Info {
            codebase_version: "v3.0".into(),
            robot_type: self.robot_type,
            fps: self.fps,
            total_episodes: self.episodes.len(),
            total_frames: self.frames.len(),
            chunks_size: 1000,
            data_path: V30_DATA_PATH.into(),
            video_path: None,
            features,
            raw: Value::Null,
        };
        LeRobotDataset {
            root: PathBuf::new(),
            version: Version::V30,
            info,
            tasks: self.tasks,
            episodes: self.episodes,
            frames: self.frames,
        }
    }
}

fn c_dim(c: &Column) -> usize {
    match c {
        Column::F32 { dim, .. } | Column::F64 { dim, .. } | Column::I64 { dim, .. } | Column::Bool { dim, .. } => {
            (*dim).max(1)
        }
        Column::Image(_) => 1,
    }
}

fn append_column(dst: &mut Column, src: Column) {
    match (dst, src) {
        (Column::F32 { values: a, .. }, Column::F32 { values: b, .. }) => a.extend(b),
        (Column::F64 { values: a, .. }, Column::F64 { values: b, .. }) => a.extend(b),
        (Column::I64 { values: a, .. }, Column::I64 { values: b, .. }) => a.extend(b),
        (Column::Bool { values: a, .. }, Column::Bool { values: b, .. }) => a.extend(b),
        (Column::Image(a), Column::Image(b)) => a.extend(b),
        _ => {}
    }
}

/// The v3.0 data path template.
pub const V30_DATA_PATH: &str = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet";

fn list_field(dt: DataType) -> Arc<Field> {
    Arc::new(Field::new_list_field(dt, true))
}

fn slice_column(col: &Column, from: usize, to: usize) -> Result<(DataType, ArrayRef)> {
    let fixed = |dim: usize, child: ArrayRef, dt: DataType| -> Result<(DataType, ArrayRef)> {
        let field = list_field(dt);
        let arr = FixedSizeListArray::try_new(field.clone(), dim as i32, child, None)
            .map_err(|e| DatasetError::InvalidInput(e.to_string()))?;
        Ok((DataType::FixedSizeList(field, dim as i32), Arc::new(arr)))
    };
    match col {
        Column::F32 { dim, values } => {
            let v = values.get(from * dim..to * dim).unwrap_or_default().to_vec();
            fixed(*dim, Arc::new(Float32Array::from(v)), DataType::Float32)
        }
        Column::F64 { dim, values } => {
            let v = values.get(from * dim..to * dim).unwrap_or_default().to_vec();
            fixed(*dim, Arc::new(Float64Array::from(v)), DataType::Float64)
        }
        Column::I64 { dim, values } => {
            let v = values.get(from * dim..to * dim).unwrap_or_default().to_vec();
            fixed(*dim, Arc::new(Int64Array::from(v)), DataType::Int64)
        }
        Column::Bool { dim, values } => {
            let v = values.get(from * dim..to * dim).unwrap_or_default().to_vec();
            fixed(*dim, Arc::new(BooleanArray::from(v)), DataType::Boolean)
        }
        Column::Image(cells) => {
            let cells = cells.get(from..to).unwrap_or_default();
            let bytes = BinaryArray::from_vec(cells.iter().map(|c| c.bytes.as_slice()).collect());
            let paths = StringArray::from(cells.iter().map(|c| c.path.as_str()).collect::<Vec<_>>());
            let fields = Fields::from(vec![
                Field::new("bytes", DataType::Binary, true),
                Field::new("path", DataType::Utf8, true),
            ]);
            let arr = StructArray::try_new(
                fields.clone(),
                vec![Arc::new(bytes) as ArrayRef, Arc::new(paths) as ArrayRef],
                None,
            )
            .map_err(|e| DatasetError::InvalidInput(e.to_string()))?;
            Ok((DataType::Struct(fields), Arc::new(arr)))
        }
    }
}

fn write_parquet(path: &Path, schema: Arc<Schema>, batches: &[RecordBatch]) -> Result<()> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(io_err(dir))?;
    }
    let file = File::create(path).map_err(io_err(path))?;
    let props = WriterProperties::builder().set_compression(Compression::SNAPPY).build();
    let mut w = ArrowWriter::try_new(file, schema, Some(props)).map_err(parquet_err(path))?;
    for b in batches {
        w.write(b).map_err(parquet_err(path))?;
        w.flush().map_err(parquet_err(path))?;
    }
    w.close().map_err(parquet_err(path))?;
    Ok(())
}

/// Supplies the cells of `image` features that a dataset does not hold in memory (feature key, global
/// row): [`write_v30_with_images`] asks for them one episode at a time.
pub type ImageFetch<'a> = &'a dyn Fn(&str, usize) -> Result<ImageCell>;

fn write_data_parquet(ds: &LeRobotDataset, path: &Path, fetch: Option<ImageFetch<'_>>) -> Result<()> {
    let keys: Vec<&String> = ds
        .info
        .features
        .iter()
        .filter(|(k, f)| {
            !DEFAULT_COLUMNS.contains(&k.as_str())
                && (ds.frames.columns.contains_key(k) || (fetch.is_some() && f.dtype == "image"))
        })
        .map(|(k, _)| k)
        .collect();
    if ds.episodes.is_empty() {
        return Err(DatasetError::InvalidInput("dataset has no episodes".into()));
    }
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(io_err(dir))?;
    }
    // One row group per episode, written as it is built: only one episode's arrays exist at a time.
    let mut writer: Option<(ArrowWriter<File>, Arc<Schema>)> = None;
    for e in &ds.episodes {
        let (from, to) = (e.from, e.to);
        let mut fields = Vec::new();
        let mut arrays: Vec<ArrayRef> = Vec::new();
        for k in &keys {
            let (dt, arr) = match (ds.frames.columns.get(*k), fetch) {
                (Some(col), _) => slice_column(col, from, to)?,
                (None, Some(fetch)) => {
                    let cells = (from..to).map(|row| fetch(k, row)).collect::<Result<Vec<_>>>()?;
                    let n = cells.len();
                    slice_column(&Column::Image(cells), 0, n)?
                }
                (None, None) => continue,
            };
            fields.push(Field::new(k.as_str(), dt, true));
            arrays.push(arr);
        }
        let sl = |v: &[i64]| -> ArrayRef { Arc::new(Int64Array::from(v.get(from..to).unwrap_or_default().to_vec())) };
        fields.push(Field::new("timestamp", DataType::Float32, true));
        arrays.push(Arc::new(Float32Array::from(ds.frames.timestamp.get(from..to).unwrap_or_default().to_vec())));
        for (name, v) in [
            ("frame_index", &ds.frames.frame_index),
            ("episode_index", &ds.frames.episode_index),
            ("index", &ds.frames.index),
            ("task_index", &ds.frames.task_index),
        ] {
            fields.push(Field::new(name, DataType::Int64, true));
            arrays.push(sl(v));
        }
        let (w, schema) = match writer.as_mut() {
            Some(w) => w,
            None => {
                let file = File::create(path).map_err(io_err(path))?;
                // Pages of at most 64 rows / 256 KB (checked every 64 rows), so that reading one row on
                // demand ([`crate::lazy`], with the offset index) decompresses a few rows, not an episode.
                let props = WriterProperties::builder()
                    .set_compression(Compression::SNAPPY)
                    .set_write_batch_size(64)
                    .set_data_page_row_count_limit(64)
                    .set_data_page_size_limit(256 * 1024)
                    .build();
                let schema = Arc::new(Schema::new(fields));
                let w = ArrowWriter::try_new(file, schema.clone(), Some(props)).map_err(parquet_err(path))?;
                writer.insert((w, schema))
            }
        };
        let batch = RecordBatch::try_new(schema.clone(), arrays).map_err(arrow_err(path))?;
        w.write(&batch).map_err(parquet_err(path))?;
        w.flush().map_err(parquet_err(path))?;
    }
    if let Some((w, _)) = writer {
        w.close().map_err(parquet_err(path))?;
    }
    Ok(())
}

fn write_tasks_parquet(tasks: &[String], path: &Path) -> Result<()> {
    let pandas = serde_json::json!({
        "index_columns": ["__index_level_0__"],
        "column_indexes": [{"name": null, "field_name": null, "pandas_type": "unicode", "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64", "metadata": null},
            {"name": null, "field_name": "__index_level_0__", "pandas_type": "unicode", "numpy_type": "object", "metadata": null}
        ],
        "attributes": {},
        "creator": {"library": "trihands", "version": env!("CARGO_PKG_VERSION")},
        "pandas_version": "2.2.3"
    });
    let mut md = HashMap::new();
    md.insert("pandas".to_string(), pandas.to_string());
    let schema = Arc::new(Schema::new_with_metadata(
        vec![Field::new("task_index", DataType::Int64, true), Field::new("__index_level_0__", DataType::Utf8, true)],
        md,
    ));
    let idx = Int64Array::from((0..tasks.len() as i64).collect::<Vec<_>>());
    let names = StringArray::from(tasks.iter().map(String::as_str).collect::<Vec<_>>());
    let batch = RecordBatch::try_new(schema.clone(), vec![Arc::new(idx) as ArrayRef, Arc::new(names) as ArrayRef])
        .map_err(arrow_err(path))?;
    write_parquet(path, schema, &[batch])
}

fn write_episodes_parquet(ds: &LeRobotDataset, path: &Path) -> Result<()> {
    let n = ds.episodes.len();
    let mut tasks = ListBuilder::new(StringBuilder::new());
    for e in &ds.episodes {
        for t in &e.tasks {
            tasks.values().append_value(t);
        }
        tasks.append(true);
    }
    let ints = |f: &dyn Fn(&EpisodeMeta) -> i64| -> ArrayRef {
        Arc::new(Int64Array::from(ds.episodes.iter().map(f).collect::<Vec<_>>()))
    };
    let zeros = || -> ArrayRef { Arc::new(Int64Array::from(vec![0i64; n])) };
    let columns: Vec<(&str, ArrayRef)> = vec![
        ("episode_index", ints(&|e| e.index)),
        ("tasks", Arc::new(tasks.finish())),
        ("length", ints(&|e| e.length as i64)),
        ("data/chunk_index", zeros()),
        ("data/file_index", zeros()),
        ("dataset_from_index", ints(&|e| e.from as i64)),
        ("dataset_to_index", ints(&|e| e.to as i64)),
        ("meta/episodes/chunk_index", zeros()),
        ("meta/episodes/file_index", zeros()),
    ];
    let fields: Vec<Field> = columns.iter().map(|(k, a)| Field::new(*k, a.data_type().clone(), true)).collect();
    let schema = Arc::new(Schema::new(fields));
    let batch =
        RecordBatch::try_new(schema.clone(), columns.into_iter().map(|(_, a)| a).collect()).map_err(arrow_err(path))?;
    write_parquet(path, schema, &[batch])
}

/// lerobot-style `stats.json` (min, max, mean, std, count, q01…q99) for the float vector features.
pub fn lerobot_stats_json(ds: &LeRobotDataset) -> Result<Value> {
    let mut out = serde_json::Map::new();
    for (key, col) in &ds.frames.columns {
        let dim = match col {
            Column::F32 { dim, .. } | Column::F64 { dim, .. } => *dim,
            _ => continue,
        };
        if ds.frames.is_empty() {
            continue;
        }
        let mut acc = StatsAccumulator::new(dim);
        for row in 0..ds.frames.len() {
            if let Some(v) = col.row_f64(row) {
                if v.iter().any(|x| !x.is_finite()) {
                    return Err(DatasetError::NonFinite { path: key.into(), row, column: key.clone() });
                }
                acc.push(&v)?;
            }
        }
        let s = acc.finish(&[])?;
        out.insert(
            key.clone(),
            serde_json::json!({
                "min": s.min, "max": s.max, "mean": s.mean, "std": s.std, "count": [s.count],
                "q01": s.q01, "q10": s.q10, "q50": s.q50, "q90": s.q90, "q99": s.q99,
            }),
        );
    }
    Ok(Value::Object(out))
}

fn info_json(ds: &LeRobotDataset) -> Value {
    let mut features = serde_json::Map::new();
    for (k, f) in &ds.info.features {
        if f.dtype == "video" {
            continue;
        }
        features.insert(k.clone(), serde_json::to_value(f).unwrap_or(Value::Null));
    }
    let n = ds.episodes.len();
    serde_json::json!({
        "codebase_version": "v3.0",
        "robot_type": ds.info.robot_type,
        "total_episodes": n,
        "total_frames": ds.frames.len(),
        "total_tasks": ds.tasks.len(),
        "chunks_size": 1000,
        "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 200,
        "fps": ds.info.fps,
        "splits": {"train": format!("0:{n}")},
        "data_path": V30_DATA_PATH,
        "video_path": null,
        "features": features,
    })
}

fn write_tree(ds: &LeRobotDataset, dir: &Path, extra: &[(&str, Vec<u8>)], fetch: Option<ImageFetch<'_>>) -> Result<()> {
    write_data_parquet(ds, &dir.join("data/chunk-000/file-000.parquet"), fetch)?;
    write_episodes_parquet(ds, &dir.join("meta/episodes/chunk-000/file-000.parquet"))?;
    write_tasks_parquet(&ds.tasks, &dir.join("meta/tasks.parquet"))?;
    let info = serde_json::to_string_pretty(&info_json(ds)).map_err(|e| DatasetError::InvalidInput(e.to_string()))?;
    let info_path = dir.join("meta/info.json");
    std::fs::write(&info_path, info).map_err(io_err(&info_path))?;
    let stats = serde_json::to_string_pretty(&lerobot_stats_json(ds)?)
        .map_err(|e| DatasetError::InvalidInput(e.to_string()))?;
    let stats_path = dir.join("meta/stats.json");
    std::fs::write(&stats_path, stats).map_err(io_err(&stats_path))?;
    for (rel, bytes) in extra {
        let p = dir.join(rel);
        if let Some(parent) = p.parent() {
            std::fs::create_dir_all(parent).map_err(io_err(parent))?;
        }
        std::fs::write(&p, bytes).map_err(io_err(&p))?;
    }
    Ok(())
}

/// Writes `ds` as a LeRobot v3.0 dataset at `out` (which must not exist), atomically. `extra` files (paths
/// relative to the dataset root, e.g. `meta/trihands.json`) are written alongside. Episodes must be
/// `0..n` with contiguous rows (as [`DatasetBuilder`] and [`LeRobotDataset::open`] produce). The SHA-256
/// of every file goes into `meta/trihands_checksums.json`, written last ([`crate::integrity`]). A second
/// writer to the same `out` while this one runs gets an error ([`trihands_geometry::output::OutputLock`]).
pub fn write_v30(ds: &LeRobotDataset, out: &Path, extra: &[(&str, Vec<u8>)]) -> Result<()> {
    write_v30_inner(ds, out, extra, None)
}

/// [`write_v30`] for a dataset too large to hold its images: every `image` feature of `ds.info.features`
/// that `ds.frames.columns` lacks is written from `fetch` (asked one episode at a time, so only one
/// episode's cells are in memory). Everything else is as [`write_v30`].
pub fn write_v30_with_images(
    ds: &LeRobotDataset,
    out: &Path,
    extra: &[(&str, Vec<u8>)],
    fetch: ImageFetch<'_>,
) -> Result<()> {
    write_v30_inner(ds, out, extra, Some(fetch))
}

fn write_v30_inner(
    ds: &LeRobotDataset,
    out: &Path,
    extra: &[(&str, Vec<u8>)],
    fetch: Option<ImageFetch<'_>>,
) -> Result<()> {
    // One writer at a time per output; a concurrent one gets an error naming the holder.
    let _lock = trihands_geometry::output::OutputLock::acquire(out, "write").map_err(io_err(out))?;
    if out.exists() {
        return Err(DatasetError::AlreadyExists { path: out.into() });
    }
    if ds.episodes.is_empty() {
        return Err(DatasetError::InvalidInput("cannot write a dataset without episodes".into()));
    }
    let mut offset = 0;
    for (k, e) in ds.episodes.iter().enumerate() {
        if e.index != k as i64 || e.from != offset || e.to < e.from {
            return Err(DatasetError::InvalidInput(format!("episode {k} is not contiguous")));
        }
        offset = e.to;
    }
    if offset != ds.frames.len() {
        return Err(DatasetError::InvalidInput("episodes do not cover all frames".into()));
    }
    if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).map_err(io_err(parent))?;
    }
    let tmp = crate::io_util::temp_sibling(out)?;
    std::fs::create_dir_all(&tmp).map_err(io_err(&tmp))?;
    let result = write_tree(ds, &tmp, extra, fetch)
        .and_then(|()| crate::integrity::write_manifest(&tmp).map(drop))
        .and_then(|()| std::fs::rename(&tmp, out).map_err(io_err(out)));
    if result.is_err() {
        let _ = std::fs::remove_dir_all(&tmp);
    }
    result
}
