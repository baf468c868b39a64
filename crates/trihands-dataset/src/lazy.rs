//! Training sets opened without their images: everything but the `image` columns in memory, image cells
//! read from the data parquet on demand.
//!
//! [`LazyTrainSet::open`] verifies the checksum manifest like [`TrainSet::open`], then reads every column
//! except the `image` features (a parquet projection: their bytes are never read) into a [`TrainSet`]
//! whose `frames.columns` lack them. The [`ImageStore`] keeps, per data file, its parquet metadata (footer
//! and page index, read once) and where each row group starts, so a global row maps to (file, row group,
//! row) by two binary searches and nothing per row is stored. [`ImageStore::read`] fetches any set of rows
//! with one parquet read per touched row group, selecting only the wanted rows (with the offset index the
//! reader skips the pages that hold none of them). Memory is the non-image columns (about
//! `4·(H·D + 3D + 12) + H` bytes a frame for a training set) plus the footers, whatever the image size.
//!
//! Errors name the data file and the row (`DatasetError::Parquet` with the file-relative row, or
//! `NullValue` for a missing cell).

use std::fs::File;
use std::path::{Path, PathBuf};

use arrow_array::Array;
use arrow_array::cast::AsArray;
use parquet::arrow::ProjectionMask;
use parquet::arrow::arrow_reader::{
    ArrowReaderMetadata, ArrowReaderOptions, ParquetRecordBatchReaderBuilder, RowSelection,
};
use parquet::file::metadata::PageIndexPolicy;

use crate::error::{DatasetError, Result, io_err};
use crate::lerobot::{ImageCell, LeRobotDataset};
use crate::trainset::TrainSet;

/// A training set whose images stay on disk.
#[derive(Debug)]
pub struct LazyTrainSet {
    /// Everything but the `image` columns (`set.dataset.frames.columns` has no image entries).
    pub set: TrainSet,
    /// The image columns, read on demand.
    pub images: ImageStore,
}

impl LazyTrainSet {
    /// Opens a training set written by [`TrainSet::write`] (v3.0), after verifying every file against its
    /// checksum manifest ([`crate::integrity`]; a set without one is refused), reading no image bytes.
    pub fn open(root: &Path) -> Result<Self> {
        crate::integrity::require_verified(root)?;
        let (dataset, files) = LeRobotDataset::open_v30_without_images(root)?;
        let keys: Vec<String> =
            dataset.info.features.iter().filter(|(_, f)| f.dtype == "image").map(|(k, _)| k.clone()).collect();
        let rows = dataset.frames.len();
        let set = TrainSet::from_opened(root, dataset)?;
        let images = ImageStore::new(files, keys, rows)?;
        Ok(Self { set, images })
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.set.len()
    }

    /// True when empty.
    pub fn is_empty(&self) -> bool {
        self.set.is_empty()
    }
}

/// One data file of an [`ImageStore`].
#[derive(Debug)]
struct DataFile {
    path: PathBuf,
    /// Global row of the file's first row.
    first_row: usize,
    /// File-relative first row of each row group, plus the file's row count at the end.
    group_starts: Vec<usize>,
    metadata: ArrowReaderMetadata,
}

/// Where a global row's cells are.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CellLocation {
    /// The data file.
    pub path: PathBuf,
    /// Row inside the file (0-based).
    pub file_row: usize,
    /// Row group of the file.
    pub row_group: usize,
    /// Row inside the row group.
    pub group_row: usize,
}

/// The `image` columns of a training set's data files, read on demand.
#[derive(Debug)]
pub struct ImageStore {
    files: Vec<DataFile>,
    keys: Vec<String>,
    rows: usize,
}

impl ImageStore {
    /// Reads the footer (with the page index when there is one) of each data file, in global row order;
    /// their rows must add up to `rows`.
    fn new(paths: Vec<PathBuf>, keys: Vec<String>, rows: usize) -> Result<Self> {
        let mut files = Vec::with_capacity(paths.len());
        let mut first_row = 0;
        for path in paths {
            let file = File::open(&path).map_err(io_err(&path))?;
            let options = ArrowReaderOptions::new().with_page_index_policy(PageIndexPolicy::Optional);
            let metadata = ArrowReaderMetadata::load(&file, options)
                .map_err(|e| DatasetError::Parquet { path: path.clone(), message: e.to_string() })?;
            let mut group_starts = vec![0];
            for g in metadata.metadata().row_groups() {
                let last = group_starts.last().copied().unwrap_or(0);
                group_starts.push(last + usize::try_from(g.num_rows()).unwrap_or(0));
            }
            let n = group_starts.last().copied().unwrap_or(0);
            for key in &keys {
                if metadata.schema().index_of(key).is_err() {
                    return Err(DatasetError::MissingColumn { path: path.clone(), column: key.clone() });
                }
            }
            files.push(DataFile { path, first_row, group_starts, metadata });
            first_row += n;
        }
        if first_row != rows {
            let path = files.first().map(|f| f.path.clone()).unwrap_or_default();
            return Err(DatasetError::Inconsistent {
                path,
                message: format!("the data files' row groups hold {first_row} rows, the data {rows}"),
            });
        }
        Ok(Self { files, keys, rows })
    }

    /// The `image` features held, in `info.json` order.
    pub fn keys(&self) -> &[String] {
        &self.keys
    }

    /// Number of rows.
    pub fn len(&self) -> usize {
        self.rows
    }

    /// True when there are no rows.
    pub fn is_empty(&self) -> bool {
        self.rows == 0
    }

    fn find(&self, row: usize) -> Option<(usize, usize, usize)> {
        if row >= self.rows {
            return None;
        }
        let f = self.files.partition_point(|d| d.first_row <= row).checked_sub(1)?;
        let d = &self.files[f];
        let file_row = row - d.first_row;
        let g = d.group_starts.partition_point(|&s| s <= file_row).checked_sub(1)?;
        Some((f, g, file_row - d.group_starts[g]))
    }

    /// Where global row `row` is (for messages and tests).
    pub fn locate(&self, row: usize) -> Option<CellLocation> {
        let (f, g, r) = self.find(row)?;
        let d = &self.files[f];
        Some(CellLocation { path: d.path.clone(), file_row: d.group_starts[g] + r, row_group: g, group_row: r })
    }

    /// The cells of feature `key` at the global `rows` (any order, repeats allowed), in the order asked.
    /// Each touched row group is read once, with only the wanted rows selected.
    pub fn read(&self, key: &str, rows: &[usize]) -> Result<Vec<ImageCell>> {
        if !self.keys.iter().any(|k| k == key) {
            let path = self.files.first().map(|f| f.path.clone()).unwrap_or_default();
            return Err(DatasetError::MissingColumn { path, column: key.into() });
        }
        // (file, group, row in group, position in the answer), sorted so each row group is one read.
        let mut wanted = Vec::with_capacity(rows.len());
        for (pos, &row) in rows.iter().enumerate() {
            let (f, g, r) = self.find(row).ok_or_else(|| {
                DatasetError::InvalidInput(format!("{key}: row {row} of a {}-row training set", self.rows))
            })?;
            wanted.push((f, g, r, pos));
        }
        wanted.sort_unstable();
        let mut out: Vec<Option<ImageCell>> = vec![None; rows.len()];
        let mut i = 0;
        while i < wanted.len() {
            let (f, g) = (wanted[i].0, wanted[i].1);
            let end = i + wanted[i..].iter().take_while(|w| w.0 == f && w.1 == g).count();
            let group = &wanted[i..end];
            let mut distinct: Vec<usize> = group.iter().map(|w| w.2).collect();
            distinct.dedup();
            let cells = self.read_group(f, g, key, &distinct)?;
            for w in group {
                let k = distinct
                    .binary_search(&w.2)
                    .map_err(|_| DatasetError::InvalidInput(format!("{key}: row {} lost in its row group", w.2)))?;
                out[w.3] = Some(cells[k].clone());
            }
            i = end;
        }
        out.into_iter()
            .zip(rows)
            .map(|(c, &row)| c.ok_or_else(|| DatasetError::InvalidInput(format!("{key}: row {row} was not read"))))
            .collect()
    }

    /// The cells of `key` at the ascending, distinct rows `group_rows` of row group `g` of file `f`.
    fn read_group(&self, f: usize, g: usize, key: &str, group_rows: &[usize]) -> Result<Vec<ImageCell>> {
        let d = &self.files[f];
        let path = &d.path;
        let perr = |e: &dyn std::fmt::Display| DatasetError::Parquet {
            path: path.clone(),
            message: format!(
                "column `{key}`, rows {}..{} of row group {g}: {e}",
                d.group_starts[g] + group_rows.first().copied().unwrap_or(0),
                d.group_starts[g] + group_rows.last().copied().unwrap_or(0) + 1
            ),
        };
        let group_len = d.group_starts[g + 1] - d.group_starts[g];
        let column = d.metadata.schema().index_of(key).map_err(|e| perr(&e))?;
        let file = File::open(path).map_err(io_err(path))?;
        let builder = ParquetRecordBatchReaderBuilder::new_with_metadata(file, d.metadata.clone());
        let mask = ProjectionMask::roots(builder.parquet_schema(), [column]);
        let selection = RowSelection::from_consecutive_ranges(group_rows.iter().map(|&r| r..r + 1), group_len);
        let reader = builder
            .with_projection(mask)
            .with_row_groups(vec![g])
            .with_row_selection(selection)
            .with_batch_size(group_rows.len().max(1))
            .build()
            .map_err(|e| perr(&e))?;
        let mut out = Vec::with_capacity(group_rows.len());
        for batch in reader {
            let batch = batch.map_err(|e| perr(&e))?;
            let array = batch.column(0);
            let s = array.as_struct_opt().ok_or_else(|| perr(&"not a struct<bytes, path> column"))?;
            let bytes = s.column_by_name("bytes").ok_or_else(|| perr(&"no `bytes` field"))?;
            let names = s.column_by_name("path");
            for i in 0..s.len() {
                let file_row = d.group_starts[g] + group_rows.get(out.len()).copied().unwrap_or(0);
                if s.is_null(i) || bytes.is_null(i) {
                    return Err(DatasetError::NullValue { path: path.clone(), row: file_row, column: key.into() });
                }
                let b = if let Some(b) = bytes.as_binary_opt::<i32>() {
                    b.value(i).to_vec()
                } else if let Some(b) = bytes.as_binary_opt::<i64>() {
                    b.value(i).to_vec()
                } else {
                    return Err(perr(&format!("`bytes` is {}, not binary", bytes.data_type())));
                };
                let name = names
                    .filter(|p| !p.is_null(i))
                    .and_then(|p| {
                        p.as_string_opt::<i32>()
                            .map(|s| s.value(i).to_string())
                            .or_else(|| p.as_string_opt::<i64>().map(|s| s.value(i).to_string()))
                    })
                    .unwrap_or_default();
                out.push(ImageCell { bytes: b, path: name });
            }
        }
        if out.len() != group_rows.len() {
            return Err(perr(&format!("{} rows read, {} selected", out.len(), group_rows.len())));
        }
        Ok(out)
    }

    /// A human-readable name of global row `row`'s cell of `key`: `file.parquet row N (column K)`, what
    /// decoding errors should carry.
    pub fn cell_name(&self, key: &str, row: usize) -> String {
        match self.locate(row) {
            Some(l) => format!("{} row {} (column {key}, sample {row})", l.path.display(), l.file_row),
            None => format!("row {row} (column {key})"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lerobot::Column;
    use crate::trainset::{BuildConfig, build_human};
    use crate::{HumanEpisode, image::encode_png};
    use nalgebra::{Isometry3, Translation3, UnitQuaternion};

    fn episode(frames: usize, shade: u8) -> HumanEpisode {
        HumanEpisode {
            task: "pick".into(),
            camera_from_tool: (0..frames)
                .map(|t| {
                    let x = 0.01 * t as f64 + f64::from(shade) * 1e-3;
                    Isometry3::from_parts(Translation3::new(x, -x, 0.5), UnitQuaternion::identity())
                })
                .collect(),
            world_from_camera: vec![Isometry3::identity(); frames],
            images: Some(
                (0..frames)
                    .map(|t| {
                        let img = image::RgbImage::from_pixel(4, 4, image::Rgb([t as u8, shade, 7]));
                        ImageCell { bytes: encode_png(&img).expect("png"), path: format!("{shade}-{t}.png") }
                    })
                    .collect(),
            ),
        }
    }

    #[test]
    fn lazy_cells_equal_the_in_memory_cells_in_any_order() {
        let dir = tempfile::tempdir().expect("tmp");
        let root = dir.path().join("set");
        let eps: Vec<HumanEpisode> = (0..4).map(|e| episode(35 + e, 10 * e as u8)).collect();
        let set = build_human(&eps, 30, &BuildConfig::default(), serde_json::Value::Null).expect("build");
        set.write(&root).expect("write");
        let full = TrainSet::open(&root).expect("open");
        let lazy = LazyTrainSet::open(&root).expect("lazy");
        let key = "observation.images.ego";
        assert!(!lazy.set.dataset.frames.columns.contains_key(key));
        assert_eq!(lazy.images.keys(), [key.to_string()]);
        assert_eq!(lazy.len(), full.len());
        let Some(Column::Image(cells)) = full.dataset.frames.columns.get(key) else { panic!("no image column") };
        // The other columns are the same.
        let mut without = full.dataset.frames.columns.clone();
        without.remove(key);
        assert_eq!(without, lazy.set.dataset.frames.columns);
        // Rows across row groups (one per episode), repeated and unordered.
        let rows = [140, 0, 36, 36, 1, 139, 72, 0];
        let read = lazy.images.read(key, &rows).expect("read");
        for (c, &r) in read.iter().zip(&rows) {
            assert_eq!(c, &cells[r]);
        }
        let all: Vec<usize> = (0..full.len()).rev().collect();
        let read = lazy.images.read(key, &all).expect("read all");
        assert!(read.iter().zip(&all).all(|(c, &r)| c == &cells[r]));
        // Second episode starts in the second row group.
        let l = lazy.images.locate(35).expect("locate");
        assert_eq!((l.row_group, l.group_row, l.file_row), (1, 0, 35));
        assert!(lazy.images.cell_name(key, 35).contains("file-000.parquet row 35"));
        assert!(lazy.images.read(key, &[full.len()]).is_err());
        assert!(lazy.images.read("observation.images.wrist", &[0]).is_err());
    }

    #[test]
    fn images_fetched_at_write_time_read_back_equal() {
        let dir = tempfile::tempdir().expect("tmp");
        let eps: Vec<HumanEpisode> = (0..2).map(|e| episode(33, e as u8)).collect();
        let full = build_human(&eps, 30, &BuildConfig::default(), serde_json::Value::Null).expect("build");
        let key = "observation.images.ego";
        let Some(Column::Image(cells)) = full.dataset.frames.columns.get(key).cloned() else { panic!("no images") };
        let mut bare = full.clone();
        bare.dataset.frames.columns.remove(key);
        let out = dir.path().join("fetched");
        bare.write_with_images(&out, &|k, row| {
            assert_eq!(k, key);
            Ok(cells[row].clone())
        })
        .expect("write");
        let back = TrainSet::open(&out).expect("open");
        assert_eq!(back.dataset.frames.columns, full.dataset.frames.columns);
        // A failing fetch leaves nothing behind.
        let failed = dir.path().join("failed");
        let err = bare
            .write_with_images(&failed, &|_, row| Err(DatasetError::InvalidInput(format!("no image {row}"))))
            .expect_err("fetch fails");
        assert!(err.to_string().contains("no image 0"), "{err}");
        assert!(!failed.exists());
    }
}
