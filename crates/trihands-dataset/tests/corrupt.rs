//! Corrupt or inconsistent inputs give typed errors naming the file and row; failed writes leave nothing.

use std::path::{Path, PathBuf};

use trihands_dataset::DatasetError;
use trihands_dataset::lerobot::{Column, LeRobotDataset, write_v30};

fn tiny() -> LeRobotDataset {
    LeRobotDataset::open(Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../fixtures/dataset/lerobot-tiny")))
        .unwrap()
}

/// Writes a (corrupted) dataset without validation and returns (tempdir, root, data file).
/// A written dataset without its checksum manifest (as a foreign LeRobot dataset comes), so that the
/// corruptions below reach the parsers instead of the checksum check (tested on its own below).
fn written(ds: &LeRobotDataset) -> (tempfile::TempDir, PathBuf, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    write_v30(ds, &root, &[]).unwrap();
    std::fs::remove_file(root.join(trihands_dataset::integrity::CHECKSUMS_FILE)).unwrap();
    let data = root.join("data/chunk-000/file-000.parquet");
    (dir, root, data)
}

#[test]
fn a_changed_file_of_a_checksummed_dataset_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    write_v30(&tiny(), &root, &[]).unwrap();
    let info = root.join("meta/info.json");
    let text = std::fs::read_to_string(&info).unwrap().replace("\"total_frames\": 120", "\"total_frames\": 121");
    std::fs::write(&info, text).unwrap();
    match LeRobotDataset::open(&root) {
        Err(DatasetError::Checksum { path, .. }) => assert_eq!(path, info),
        other => panic!("{other:?}"),
    }
}

fn state_values(ds: &mut LeRobotDataset) -> &mut Vec<f32> {
    match ds.frames.columns.get_mut("observation.state") {
        Some(Column::F32 { values, .. }) => values,
        _ => panic!("no state"),
    }
}

#[test]
fn missing_column() {
    let mut ds = tiny();
    ds.frames.columns.remove("action");
    let (_d, root, data) = written(&ds);
    match LeRobotDataset::open(&root) {
        Err(DatasetError::MissingColumn { path, column }) => {
            assert_eq!(path, data);
            assert_eq!(column, "action");
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn wrong_list_length() {
    let mut ds = tiny();
    let Some(Column::F32 { dim, values }) = ds.frames.columns.get_mut("action") else { panic!() };
    *dim = 9;
    values.truncate(120 * 9);
    let (_d, root, data) = written(&ds);
    match LeRobotDataset::open(&root) {
        Err(DatasetError::WrongLength { path, row, column, expected, found }) => {
            assert_eq!((path, row, column.as_str(), expected, found), (data, 0, "action", 10, 9));
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn timestamps_out_of_order() {
    let mut ds = tiny();
    ds.frames.timestamp[45] = ds.frames.timestamp[43];
    let (_d, root, data) = written(&ds);
    match LeRobotDataset::open(&root) {
        Err(DatasetError::OutOfOrder { path, row, column, .. }) => {
            assert_eq!((path, row, column.as_str()), (data, 45, "timestamp"));
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn episode_index_gap() {
    let mut ds = tiny();
    for e in &mut ds.frames.episode_index[40..75] {
        *e = 2;
    }
    let (_d, root, data) = written(&ds);
    match LeRobotDataset::open(&root) {
        Err(DatasetError::EpisodeGap { path, row, expected, found }) => {
            assert_eq!((path, row, expected, found), (data, 40, 1, 2));
        }
        other => panic!("{other:?}"),
    }
}

/// Rewrites the data parquet with one NaN in `observation.state` (the trihands writer refuses NaN).
fn inject_nan(data: &Path, row: usize, d: usize) {
    use arrow_array::cast::AsArray;
    use arrow_array::types::Float32Type;
    use arrow_array::{Array, ArrayRef, FixedSizeListArray, Float32Array, RecordBatch};
    use std::sync::Arc;
    let file = std::fs::File::open(data).unwrap();
    let reader = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(file).unwrap().build().unwrap();
    let batches: Vec<RecordBatch> = reader.map(|b| b.unwrap()).collect();
    let schema = batches[0].schema();
    let mut out = Vec::new();
    let mut offset = 0;
    for b in batches {
        let idx = schema.index_of("observation.state").unwrap();
        let list = b.column(idx).as_fixed_size_list();
        let mut vals: Vec<f32> = list.values().as_primitive::<Float32Type>().values().to_vec();
        if (offset..offset + b.num_rows()).contains(&row) {
            vals[(row - offset) * 10 + d] = f32::NAN;
        }
        let field = match list.data_type() {
            arrow_schema::DataType::FixedSizeList(f, _) => f.clone(),
            _ => unreachable!(),
        };
        let new = FixedSizeListArray::try_new(field, 10, Arc::new(Float32Array::from(vals)), None).unwrap();
        let mut cols: Vec<ArrayRef> = b.columns().to_vec();
        cols[idx] = Arc::new(new);
        offset += b.num_rows();
        out.push(RecordBatch::try_new(schema.clone(), cols).unwrap());
    }
    let file = std::fs::File::create(data).unwrap();
    let mut w = parquet::arrow::ArrowWriter::try_new(file, schema, None).unwrap();
    for b in &out {
        w.write(b).unwrap();
    }
    w.close().unwrap();
}

#[test]
fn nan_pose() {
    let ds = tiny();
    let (_d, root, data) = written(&ds);
    inject_nan(&data, 77, 4);
    match LeRobotDataset::open(&root) {
        Err(DatasetError::NonFinite { path, row, column }) => {
            assert_eq!((path, row, column.as_str()), (data, 77, "observation.state"));
        }
        other => panic!("{other:?}"),
    }
    // The writer refuses NaN too, and leaves nothing behind.
    let mut bad = tiny();
    state_values(&mut bad)[77 * 10 + 4] = f32::NAN;
    let dir = tempfile::tempdir().unwrap();
    match write_v30(&bad, &dir.path().join("x"), &[]) {
        Err(DatasetError::NonFinite { row, column, .. }) => {
            assert_eq!((row, column.as_str()), (77, "observation.state"))
        }
        other => panic!("{other:?}"),
    }
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
}

#[test]
fn metadata_disagreeing_with_data() {
    let ds = tiny();
    let (_d, root, _) = written(&ds);
    let info = root.join("meta/info.json");
    let text = std::fs::read_to_string(&info).unwrap().replace("\"total_frames\": 120", "\"total_frames\": 121");
    std::fs::write(&info, text).unwrap();
    match LeRobotDataset::open(&root) {
        Err(DatasetError::Inconsistent { path, .. }) => assert_eq!(path, info),
        other => panic!("{other:?}"),
    }
    std::fs::write(&info, "{ not json").unwrap();
    assert!(matches!(LeRobotDataset::open(&root), Err(DatasetError::Json { .. })));
}

#[test]
fn truncated_parquet_and_missing_files() {
    let ds = tiny();
    let (_d, root, data) = written(&ds);
    let bytes = std::fs::read(&data).unwrap();
    std::fs::write(&data, &bytes[..bytes.len() / 2]).unwrap();
    match LeRobotDataset::open(&root) {
        Err(DatasetError::Parquet { path, .. }) => assert_eq!(path, data),
        other => panic!("{other:?}"),
    }
    std::fs::remove_file(&data).unwrap();
    assert!(matches!(LeRobotDataset::open(&root), Err(DatasetError::Io { path, .. }) if path == data));
}

#[test]
fn v21_episode_gap_in_jsonl() {
    let src = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../fixtures/dataset/lerobot-tiny-v21"));
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("v21");
    for rel in ["meta", "data/chunk-000"] {
        std::fs::create_dir_all(root.join(rel)).unwrap();
    }
    for rel in [
        "meta/info.json",
        "meta/tasks.jsonl",
        "data/chunk-000/episode_000000.parquet",
        "data/chunk-000/episode_000001.parquet",
        "data/chunk-000/episode_000002.parquet",
    ] {
        std::fs::copy(src.join(rel), root.join(rel)).unwrap();
    }
    let eps = std::fs::read_to_string(src.join("meta/episodes.jsonl"))
        .unwrap()
        .replace("\"episode_index\": 1", "\"episode_index\": 5");
    std::fs::write(root.join("meta/episodes.jsonl"), eps).unwrap();
    match LeRobotDataset::open(&root) {
        Err(DatasetError::EpisodeGap { path, row, expected, found }) => {
            assert_eq!((path, row, expected, found), (root.join("meta/episodes.jsonl"), 1, 1, 5));
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn failed_write_leaves_nothing() {
    let mut ds = tiny();
    // A column shorter than the frames: the write fails part-way (after other files were written).
    state_values(&mut ds).truncate(500);
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("broken");
    assert!(write_v30(&ds, &out, &[]).is_err());
    assert!(!out.exists());
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0, "temporary files left behind");
}
