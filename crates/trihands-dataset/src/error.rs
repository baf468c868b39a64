//! The crate's typed error.

use std::path::PathBuf;

/// Everything that can go wrong while building, reading or writing trihands datasets.
///
/// File errors carry the file and, where one exists, the row (0-based, within that file).
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// An operating-system IO error on a file or directory.
    #[error("{path}: {source}")]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// A JSON file that does not parse or has the wrong shape.
    #[error("{path}: line {line}: {message}")]
    Json {
        /// The file.
        path: PathBuf,
        /// 1-based line (JSON Lines: the record's line; whole files: serde's line).
        line: usize,
        /// What serde said.
        message: String,
    },
    /// A parquet/arrow error while reading or writing a file.
    #[error("{path}: parquet: {message}")]
    Parquet {
        /// The file.
        path: PathBuf,
        /// The parquet or arrow message.
        message: String,
    },
    /// A column that the format or `info.json` requires is missing.
    #[error("{path}: missing column `{column}`")]
    MissingColumn {
        /// The file.
        path: PathBuf,
        /// The column name.
        column: String,
    },
    /// A column with an Arrow type this reader cannot use for its feature.
    #[error("{path}: column `{column}` has type {found}, expected {expected}")]
    ColumnType {
        /// The file.
        path: PathBuf,
        /// The column name.
        column: String,
        /// The type the feature needs.
        expected: String,
        /// The type found.
        found: String,
    },
    /// A list cell whose length differs from the feature's shape.
    #[error("{path}: row {row}: column `{column}` has {found} values, expected {expected}")]
    WrongLength {
        /// The file.
        path: PathBuf,
        /// Row within the file.
        row: usize,
        /// The column name.
        column: String,
        /// Length from `info.json`.
        expected: usize,
        /// Length found.
        found: usize,
    },
    /// A null where a value is required.
    #[error("{path}: row {row}: column `{column}` is null")]
    NullValue {
        /// The file.
        path: PathBuf,
        /// Row within the file.
        row: usize,
        /// The column name.
        column: String,
    },
    /// A NaN or infinite value in a pose, action or state.
    #[error("{path}: row {row}: column `{column}` holds a non-finite value")]
    NonFinite {
        /// The file (or a logical source name for in-memory inputs).
        path: PathBuf,
        /// Row (frame) index.
        row: usize,
        /// The column or input name.
        column: String,
    },
    /// Timestamps or frame indices that do not increase within an episode.
    #[error("{path}: row {row}: {column} out of order ({previous} then {found})")]
    OutOfOrder {
        /// The file.
        path: PathBuf,
        /// Row within the file.
        row: usize,
        /// `timestamp`, `frame_index` or `index`.
        column: String,
        /// The previous value.
        previous: f64,
        /// The value at `row`.
        found: f64,
    },
    /// Episode indices that are not 0, 1, 2, … in order.
    #[error("{path}: row {row}: episode index {found}, expected {expected} (gap or reordering)")]
    EpisodeGap {
        /// The file.
        path: PathBuf,
        /// Row (or record) where the gap shows.
        row: usize,
        /// The index that should come next.
        expected: i64,
        /// The index found.
        found: i64,
    },
    /// Metadata that contradicts the data (counts, lengths, versions, unknown task indices…).
    #[error("{path}: {message}")]
    Inconsistent {
        /// The file.
        path: PathBuf,
        /// What disagrees.
        message: String,
    },
    /// A dataset version or layout this crate does not read.
    #[error("{path}: unsupported: {message}")]
    Unsupported {
        /// The file.
        path: PathBuf,
        /// What is unsupported.
        message: String,
    },
    /// In-memory inputs that do not fit together (lengths, dimensions, empty inputs, bad settings).
    #[error("invalid input: {0}")]
    InvalidInput(String),
    /// An image that cannot be decoded or encoded.
    #[error("{source_name}: image: {message}")]
    Image {
        /// File name or `row N of column C`.
        source_name: String,
        /// The decoder's message.
        message: String,
    },
    /// An mp4 that FFmpeg cannot open, demux or decode.
    #[error("{path}: video: {message}")]
    Video {
        /// The video file.
        path: PathBuf,
        /// What failed, with FFmpeg's message.
        message: String,
    },
    /// No decoded video frame lies within the tolerance of a query time (lerobot's rule).
    #[error("{path}: no frame within {tolerance} s of {query} s (nearest: {nearest:?} s)")]
    FrameNotFound {
        /// The video file.
        path: PathBuf,
        /// Query time in seconds (`from_timestamp + timestamp`).
        query: f64,
        /// Time of the nearest decoded frame, if any frame was decoded.
        nearest: Option<f64>,
        /// Tolerance in seconds.
        tolerance: f64,
    },
    /// A geometry error (e.g. a degenerate 6D rotation).
    #[error(transparent)]
    Geometry(#[from] trihands_geometry::GeometryError),
    /// An output path that trihands refuses to replace: a symlink, a directory, a device or another
    /// non-regular file (nothing was written).
    #[error("{path}: refusing to write: {reason}")]
    UnsafeOutput {
        /// The output path.
        path: PathBuf,
        /// Why (what the path is).
        reason: String,
    },
    /// A file whose SHA-256 differs from the one its manifest records (the file was changed or damaged
    /// after trihands wrote it).
    #[error(
        "{path}: checksum mismatch (expected sha256 {expected}, found {found}); the file was changed or damaged after trihands wrote it"
    )]
    Checksum {
        /// The file.
        path: PathBuf,
        /// SHA-256 in the manifest.
        expected: String,
        /// SHA-256 of the file now.
        found: String,
    },
    /// A trihands file or folder without the checksums this build requires (written by an older trihands),
    /// or whose checksum manifest is malformed.
    #[error("{path}: {reason}")]
    Unverified {
        /// The file or folder.
        path: PathBuf,
        /// What is missing or wrong.
        reason: String,
    },
    /// The output already exists; trihands never overwrites a dataset.
    #[error("{path}: already exists")]
    AlreadyExists {
        /// The output path.
        path: PathBuf,
    },
}

/// Result alias for this crate.
pub type Result<T> = std::result::Result<T, DatasetError>;

/// Wraps an IO error with its path.
pub(crate) fn io_err(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> DatasetError {
    let path = path.into();
    move |source| DatasetError::Io { path, source }
}
