//! Dataset-scale runs: many takes, sharded, idempotent; a take that fails is recorded and the others go on.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::{Result, TriangulationError};
use crate::io::{read_take, summary_path, write_atomic, write_take_outputs};
use crate::pipeline::{TakeConfig, triangulate_take};

/// A shard `index` of `count`: take k of the input list belongs to shard k mod count.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    /// This shard (0-based).
    pub index: usize,
    /// Number of shards.
    pub count: usize,
}

impl Shard {
    /// Parses `"i/n"` with 0 ≤ i < n.
    pub fn parse(s: &str) -> Result<Shard> {
        let bad = || TriangulationError::InvalidConfig(format!("shard must be i/n with 0 ≤ i < n, got {s:?}"));
        let (i, n) = s.split_once('/').ok_or_else(bad)?;
        let (index, count) = (i.trim().parse().map_err(|_| bad())?, n.trim().parse().map_err(|_| bad())?);
        if count == 0 || index >= count {
            return Err(bad());
        }
        Ok(Shard { index, count })
    }

    /// Whether take number `k` belongs to this shard.
    pub fn contains(&self, k: usize) -> bool {
        k % self.count == self.index
    }
}

/// What happened to one take.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "status")]
pub enum TakeStatus {
    /// Triangulated and written.
    Done {
        /// Hand-frames in.
        hand_frames_in: usize,
        /// Hand-frames with output joints.
        hand_frames_out: usize,
    },
    /// Skipped: its summary already exists in the output directory.
    Skipped,
    /// Failed with this error.
    Failed {
        /// The error message (names the file and record).
        error: String,
    },
}

/// One take of a run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TakeRun {
    /// Input path.
    pub path: PathBuf,
    /// Output name (file stem).
    pub name: String,
    /// Outcome.
    #[serde(flatten)]
    pub status: TakeStatus,
}

/// Summary of a run over many takes.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct RunSummary {
    /// Takes of this shard, in input order.
    pub takes: Vec<TakeRun>,
    /// Number done now.
    pub done: usize,
    /// Number skipped (already done).
    pub skipped: usize,
    /// Number failed.
    pub failed: usize,
}

/// The output name of a take path: the directory name, or the file stem of an annotation JSON.
pub fn take_name(path: &Path) -> String {
    let name = if path.is_dir() { path.file_name() } else { path.file_stem() };
    name.map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "take".into())
}

/// Processes one take: read, triangulate, write. The take is named after its path.
pub fn process_take(path: &Path, out_dir: &Path, cfg: &TakeConfig) -> Result<TakeStatus> {
    let name = take_name(path);
    let mut take = read_take(path)?;
    take.name = name;
    let result = triangulate_take(&take, cfg)?;
    write_take_outputs(&result, out_dir)?;
    Ok(TakeStatus::Done {
        hand_frames_in: result.summary.hand_frames_in,
        hand_frames_out: result.summary.hand_frames_out,
    })
}

/// Runs every take of `shard` (all takes when `None`) in parallel, skipping those already done, and writes
/// `run_summary.json` (`run_summary.shard-i-of-n.json` when sharded). `on_take` is called after each take
/// (e.g. to advance a progress bar).
pub fn run_takes(
    inputs: &[PathBuf],
    out_dir: &Path,
    shard: Option<Shard>,
    cfg: &TakeConfig,
    on_take: &(dyn Fn(&TakeRun) + Sync),
) -> Result<RunSummary> {
    cfg.selection.validate()?;
    std::fs::create_dir_all(out_dir).map_err(|e| TriangulationError::io(out_dir, e))?;
    let mine: Vec<&PathBuf> =
        inputs.iter().enumerate().filter(|(k, _)| shard.is_none_or(|s| s.contains(*k))).map(|(_, p)| p).collect();
    let counter = AtomicUsize::new(0);
    let takes: Vec<TakeRun> = mine
        .par_iter()
        .map(|path| {
            let name = take_name(path);
            let status = if summary_path(out_dir, &name).is_file() {
                TakeStatus::Skipped
            } else {
                match process_take(path, out_dir, cfg) {
                    Ok(s) => s,
                    Err(e) => TakeStatus::Failed { error: e.to_string() },
                }
            };
            let run = TakeRun { path: path.to_path_buf(), name, status };
            counter.fetch_add(1, Ordering::Relaxed);
            on_take(&run);
            run
        })
        .collect();
    let mut summary = RunSummary { takes, ..RunSummary::default() };
    for t in &summary.takes {
        match t.status {
            TakeStatus::Done { .. } => summary.done += 1,
            TakeStatus::Skipped => summary.skipped += 1,
            TakeStatus::Failed { .. } => summary.failed += 1,
        }
    }
    let file = match shard {
        Some(s) => format!("run_summary.shard-{}-of-{}.json", s.index, s.count),
        None => "run_summary.json".into(),
    };
    let path = out_dir.join(file);
    let json = serde_json::to_vec_pretty(&summary).map_err(|e| TriangulationError::parse(&path, "-", e))?;
    write_atomic(&path, &json)?;
    Ok(summary)
}
