//! Reading back the per-take parquet that [`crate::io::write_take_outputs`] writes (columns:
//! [`crate::io::parquet_bytes`]), for the stages after triangulation (`trihands mano fit`).
//!
//! Every row is kept, dropped hand-frames included: a row's `status` says whether it holds joints. Rows are
//! numbered from 0 in file order; a corrupt file is a [`TriangulationError::Parse`] naming the file, the row
//! and the column.

use std::fs::File;
use std::path::Path;

use arrow_array::cast::AsArray;
use arrow_array::types::{Float64Type, UInt32Type, UInt64Type};
use arrow_array::{Array, RecordBatch};
use nalgebra::Vector3;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;

use crate::error::{Result, TriangulationError};
use crate::joints::{Hand, NUM_JOINTS};

/// `status` of a row whose joints were triangulated.
pub const STATUS_TRIANGULATED: &str = "triangulated";
/// `status` of a row whose joints were filled by temporal interpolation.
pub const STATUS_INTERPOLATED: &str = "interpolated";

/// One frame and hand of a take's parquet.
#[derive(Clone, Debug, PartialEq)]
pub struct HandFrameRow {
    /// Take frame index.
    pub frame: u64,
    /// Which hand.
    pub hand: Hand,
    /// `triangulated`, `interpolated` or the drop reason.
    pub status: String,
    /// Joints in the world frame (Ego-Exo4D order, metres; `None` = missing).
    pub joints_world: [Option<Vector3<f64>>; NUM_JOINTS],
    /// The same joints in the ego camera frame.
    pub joints_ego: [Option<Vector3<f64>>; NUM_JOINTS],
    /// Bit j: joint j was filled by interpolation.
    pub interpolated_mask: u32,
}

impl HandFrameRow {
    /// Whether the triangulation kept this hand-frame (triangulated or interpolated), i.e. it has joints.
    pub fn has_joints(&self) -> bool {
        self.status == STATUS_TRIANGULATED || self.status == STATUS_INTERPOLATED
    }

    /// Number of joints present.
    pub fn num_joints(&self) -> usize {
        self.joints_ego.iter().filter(|p| p.is_some()).count()
    }
}

/// Reads every row of a take's parquet, in file order.
pub fn read_take_parquet(path: &Path) -> Result<Vec<HandFrameRow>> {
    let file = File::open(path).map_err(|e| TriangulationError::io(path, e))?;
    let whole = |e: &dyn std::fmt::Display| TriangulationError::parse(path, "file", e.to_string());
    let reader =
        ParquetRecordBatchReaderBuilder::try_new(file).map_err(|e| whole(&e))?.build().map_err(|e| whole(&e))?;
    let mut rows = Vec::new();
    for batch in reader {
        let batch = batch.map_err(|e| whole(&e))?;
        read_batch(path, &batch, &mut rows)?;
    }
    Ok(rows)
}

fn read_batch(path: &Path, batch: &RecordBatch, out: &mut Vec<HandFrameRow>) -> Result<()> {
    let row0 = out.len();
    let at = |row: usize, column: &str, what: String| {
        TriangulationError::parse(path, format!("row {} column {column}", row0 + row), what)
    };
    let col = |name: &str| {
        batch
            .column_by_name(name)
            .ok_or_else(|| TriangulationError::parse(path, "schema", format!("no column {name:?}")))
    };
    let type_err = |name: &str, expected: &str| {
        TriangulationError::parse(path, "schema", format!("column {name:?} is not {expected}"))
    };
    let frame = col("frame")?.as_primitive_opt::<UInt64Type>().ok_or_else(|| type_err("frame", "u64"))?;
    let hand = col("hand")?.as_string_opt::<i32>().ok_or_else(|| type_err("hand", "a string"))?;
    let status = col("status")?.as_string_opt::<i32>().ok_or_else(|| type_err("status", "a string"))?;
    let interp = col("interpolated_mask")?
        .as_primitive_opt::<UInt32Type>()
        .ok_or_else(|| type_err("interpolated_mask", "u32"))?;
    let lists = ["joints_world", "joints_ego"].map(|name| {
        col(name)?
            .as_fixed_size_list_opt()
            .filter(|l| l.value_length() as usize == 3 * NUM_JOINTS)
            .ok_or_else(|| type_err(name, "a fixed-size list of 63"))
    });
    let [world, ego] = lists;
    let (world, ego) = (world?, ego?);
    let joints = |list: &arrow_array::FixedSizeListArray, name: &str, row: usize| {
        let cell = list.value(row);
        let values = cell.as_primitive_opt::<Float64Type>().ok_or_else(|| type_err(name, "a list of f64"))?;
        if values.null_count() > 0 {
            return Err(at(row, name, "null value (missing joints are NaN)".into()));
        }
        let v = values.values();
        let mut out = [None; NUM_JOINTS];
        for (j, slot) in out.iter_mut().enumerate() {
            let p = Vector3::new(v[3 * j], v[3 * j + 1], v[3 * j + 2]);
            *slot = match p.iter().filter(|x| x.is_nan()).count() {
                0 if p.iter().all(|x| x.is_finite()) => Some(p),
                3 => None,
                _ => return Err(at(row, name, format!("joint {j} = {p:?} is neither a point nor missing"))),
            };
        }
        Ok(out)
    };
    for row in 0..batch.num_rows() {
        for (name, a) in
            [("frame", frame as &dyn Array), ("hand", hand), ("status", status), ("interpolated_mask", interp)]
        {
            if a.is_null(row) {
                return Err(at(row, name, "null value".into()));
            }
        }
        let hand_name = hand.value(row);
        let side = Hand::parse(hand_name).ok_or_else(|| at(row, "hand", format!("{hand_name:?} is not right/left")))?;
        let r = HandFrameRow {
            frame: frame.value(row),
            hand: side,
            status: status.value(row).to_owned(),
            joints_world: joints(world, "joints_world", row)?,
            joints_ego: joints(ego, "joints_ego", row)?,
            interpolated_mask: interp.value(row),
        };
        if r.joints_world.iter().zip(&r.joints_ego).any(|(a, b)| a.is_some() != b.is_some()) {
            return Err(at(row, "joints_ego", "joints present in one frame and missing in the other".into()));
        }
        if !r.has_joints() && r.num_joints() > 0 {
            return Err(at(row, "status", format!("{:?} but the row has joints", r.status)));
        }
        out.push(r);
    }
    Ok(())
}
