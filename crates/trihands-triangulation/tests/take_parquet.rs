//! The per-take parquet read back: every row as written (dropped rows included), and corrupt files are typed
//! errors naming the file, the row and the column.

use std::fs;
use std::path::Path;
use std::sync::Arc;

use arrow_array::{ArrayRef, Float64Array, RecordBatch, StringArray};
use parquet::arrow::ArrowWriter;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use trihands_triangulation::error::TriangulationError;
use trihands_triangulation::io::{parquet_path, write_take_outputs};
use trihands_triangulation::pipeline::{TakeConfig, triangulate_take};
use trihands_triangulation::synthetic::{SceneConfig, generate};
use trihands_triangulation::take_parquet::read_take_parquet;

fn batch_of(path: &Path) -> RecordBatch {
    let reader = ParquetRecordBatchReaderBuilder::try_new(fs::File::open(path).unwrap()).unwrap().build().unwrap();
    let batches: Vec<_> = reader.map(|b| b.unwrap()).collect();
    assert_eq!(batches.len(), 1);
    batches.into_iter().next().unwrap()
}

fn write_batch(path: &Path, batch: &RecordBatch) {
    let mut w = ArrowWriter::try_new(fs::File::create(path).unwrap(), batch.schema(), None).unwrap();
    w.write(batch).unwrap();
    w.close().unwrap();
}

fn with_column(batch: &RecordBatch, name: &str, column: ArrayRef) -> RecordBatch {
    let i = batch.schema().index_of(name).unwrap();
    let mut columns = batch.columns().to_vec();
    columns[i] = column;
    RecordBatch::try_new(batch.schema(), columns).unwrap()
}

#[test]
fn the_take_parquet_reads_back_row_for_row() {
    let scene = generate(&SceneConfig::noisy_with_outliers(20, 3)).unwrap();
    let result = triangulate_take(&scene.take, &TakeConfig::default()).unwrap();
    let dir = tempfile::tempdir().unwrap();
    write_take_outputs(&result, dir.path()).unwrap();
    let rows = read_take_parquet(&parquet_path(dir.path(), &result.summary.take)).unwrap();
    assert_eq!(rows.len(), result.rows.len());
    let mut dropped = 0;
    for (got, r) in rows.iter().zip(&result.rows) {
        assert_eq!((got.frame, got.hand), (r.frame, r.hand));
        assert_eq!(got.joints_world, r.joints_world, "frame {}", r.frame);
        assert_eq!(got.joints_ego, r.joints_ego, "frame {}", r.frame);
        let filled = r.interpolated.iter().enumerate().fold(0u32, |m, (j, b)| m | (u32::from(*b) << j));
        assert_eq!(got.interpolated_mask, filled);
        assert_eq!(got.has_joints(), r.estimate().is_some() || r.is_interpolated(), "frame {}", r.frame);
        dropped += usize::from(!got.has_joints());
    }
    assert!(dropped > 0, "the scene drops some hand-frames, and they are kept as rows");
}

#[test]
fn corrupt_take_parquets_name_the_file_row_and_column() {
    let scene = generate(&SceneConfig { num_frames: 4, ..SceneConfig::default() }).unwrap();
    let result = triangulate_take(&scene.take, &TakeConfig::default()).unwrap();
    let dir = tempfile::tempdir().unwrap();
    write_take_outputs(&result, dir.path()).unwrap();
    let good = parquet_path(dir.path(), &result.summary.take);
    let batch = batch_of(&good);
    let n = batch.num_rows();
    let bad = dir.path().join("bad.parquet");
    let record = |e: TriangulationError| match e {
        TriangulationError::Parse { path, record, .. } => {
            assert_eq!(path, bad);
            record
        }
        other => panic!("{other}"),
    };

    // A hand that is neither right nor left, on row 5.
    let hands: Vec<&str> = (0..n)
        .map(|i| {
            if i == 5 {
                "middle"
            } else if i % 2 == 0 {
                "right"
            } else {
                "left"
            }
        })
        .collect();
    write_batch(&bad, &with_column(&batch, "hand", Arc::new(StringArray::from(hands))));
    assert_eq!(record(read_take_parquet(&bad).unwrap_err()), "row 5 column hand");

    // A joint with one NaN coordinate (neither a point nor missing), on row 2.
    let ego = batch.column_by_name("joints_ego").unwrap().clone();
    let list = arrow_array::cast::AsArray::as_fixed_size_list(&ego);
    let mut values: Vec<f64> = (0..n)
        .flat_map(|r| {
            let cell = list.value(r);
            arrow_array::cast::AsArray::as_primitive::<arrow_array::types::Float64Type>(&cell).values().to_vec()
        })
        .collect();
    values[2 * 63 + 4] = f64::NAN;
    let field = Arc::new(arrow_schema::Field::new("item", arrow_schema::DataType::Float64, true));
    let broken =
        arrow_array::FixedSizeListArray::try_new(field, 63, Arc::new(Float64Array::from(values)), None).unwrap();
    write_batch(&bad, &with_column(&batch, "joints_ego", Arc::new(broken)));
    assert_eq!(record(read_take_parquet(&bad).unwrap_err()), "row 2 column joints_ego");

    // A column missing, and a file that is not parquet at all.
    let schema = batch.schema();
    let keep: Vec<usize> = (0..schema.fields().len()).filter(|&i| schema.field(i).name() != "status").collect();
    write_batch(&bad, &batch.project(&keep).unwrap());
    assert_eq!(record(read_take_parquet(&bad).unwrap_err()), "schema");
    let bytes = fs::read(&good).unwrap();
    fs::write(&bad, &bytes[..bytes.len() / 2]).unwrap();
    assert_eq!(record(read_take_parquet(&bad).unwrap_err()), "file");
}
