//! Dataset-scale runs: many takes, sharded, idempotent.
//!
//! Before anything runs, the inputs are checked for takes that share an output name (they would overwrite each
//! other's files): [`TriangulationError::DuplicateTakeName`] names both. A take is skipped as done only when its
//! outputs are complete ([`take_is_complete`]: summary and parquet present, row counts agreeing); otherwise it is
//! triangulated again. A take that fails is recorded in the run summary; with [`RunOptions::keep_going`] the
//! others go on, without it no new take starts after the first failure (those are [`TakeStatus::NotRun`]).
//! [`RunSummary::success`] is the exit rule of `trihands triangulate`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use trihands_geometry::output::OutputLock;

use crate::error::{Result, TriangulationError};
use crate::io::{read_take, summary_path, take_is_complete, write_atomic, write_take_outputs};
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
    /// Skipped: its complete outputs already exist in the output directory.
    Skipped,
    /// Not started: an earlier take failed and the run was not told to keep going.
    NotRun,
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
    /// Number not started because the run stopped at a failure.
    #[serde(default)]
    pub not_run: usize,
    /// Whether the run was told to keep going after failures.
    #[serde(default)]
    pub keep_going: bool,
}

impl RunSummary {
    /// The exit rule: a run succeeds when no take failed; with `keep_going`, also when some takes failed but
    /// at least one take is done or skipped (a run in which every take failed never succeeds).
    pub fn success(&self) -> bool {
        self.failed == 0 || (self.keep_going && self.done + self.skipped > 0)
    }

    /// The failed takes (name and error).
    pub fn failures(&self) -> impl Iterator<Item = (&str, &str)> {
        self.takes.iter().filter_map(|t| match &t.status {
            TakeStatus::Failed { error } => Some((t.name.as_str(), error.as_str())),
            _ => None,
        })
    }
}

/// How a run treats failures.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RunOptions {
    /// Keep processing the other takes after a take fails (otherwise no new take starts after the first
    /// failure).
    pub keep_going: bool,
}

/// Refuses input lists in which two entries have the same output name ([`take_name`]).
pub fn check_unique_names(inputs: &[PathBuf]) -> Result<()> {
    let mut seen: BTreeMap<String, usize> = BTreeMap::new();
    for (k, path) in inputs.iter().enumerate() {
        let name = take_name(path);
        if let Some(&first) = seen.get(&name) {
            return Err(TriangulationError::DuplicateTakeName {
                name,
                first_index: first + 1,
                first: inputs[first].clone(),
                second_index: k + 1,
                second: path.clone(),
            });
        }
        seen.insert(name, k);
    }
    Ok(())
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
/// (e.g. to advance a progress bar). Failing takes do not stop the others (see [`run_takes_with`]).
pub fn run_takes(
    inputs: &[PathBuf],
    out_dir: &Path,
    shard: Option<Shard>,
    cfg: &TakeConfig,
    on_take: &(dyn Fn(&TakeRun) + Sync),
) -> Result<RunSummary> {
    run_takes_with(inputs, out_dir, shard, cfg, RunOptions { keep_going: true }, on_take)
}

/// [`run_takes`] with explicit [`RunOptions`]. Inputs sharing an output name are refused before anything runs
/// (over the whole list, not only this shard, since shards share the output directory).
pub fn run_takes_with(
    inputs: &[PathBuf],
    out_dir: &Path,
    shard: Option<Shard>,
    cfg: &TakeConfig,
    options: RunOptions,
    on_take: &(dyn Fn(&TakeRun) + Sync),
) -> Result<RunSummary> {
    cfg.selection.validate()?;
    check_unique_names(inputs)?;
    std::fs::create_dir_all(out_dir).map_err(|e| TriangulationError::io(out_dir, e))?;
    let file = match shard {
        Some(s) => format!("run_summary.shard-{}-of-{}.json", s.index, s.count),
        None => "run_summary.json".into(),
    };
    let summary_file = out_dir.join(file);
    // One run per output folder and shard at a time; a second one is refused before any take starts.
    let _run_lock = OutputLock::acquire(&summary_file, "run").map_err(|e| TriangulationError::io(out_dir, e))?;
    let mine: Vec<&PathBuf> =
        inputs.iter().enumerate().filter(|(k, _)| shard.is_none_or(|s| s.contains(*k))).map(|(_, p)| p).collect();
    let counter = AtomicUsize::new(0);
    let stop = AtomicBool::new(false);
    let takes: Vec<TakeRun> = mine
        .par_iter()
        .map(|path| {
            let name = take_name(path);
            // Each take's outputs are written by one process at a time (overlapping shards or runs): the
            // other one reports the take failed, naming the holder.
            let lock = if stop.load(Ordering::SeqCst) {
                None
            } else {
                Some(OutputLock::acquire(&out_dir.join(&name), "write"))
            };
            let status = if stop.load(Ordering::SeqCst) {
                TakeStatus::NotRun
            } else if let Some(Err(e)) = &lock {
                if !options.keep_going {
                    stop.store(true, Ordering::SeqCst);
                }
                TakeStatus::Failed { error: format!("{}: {e}", out_dir.join(&name).display()) }
            } else if take_is_complete(out_dir, &name).is_ok() {
                TakeStatus::Skipped
            } else {
                // An incomplete earlier attempt: its summary must not mark the take done while it is redone.
                let stale = summary_path(out_dir, &name);
                let cleared = match std::fs::remove_file(&stale) {
                    Ok(()) => Ok(()),
                    Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
                    Err(e) => Err(TriangulationError::io(&stale, e)),
                };
                match cleared.and_then(|()| process_take(path, out_dir, cfg)) {
                    Ok(s) => s,
                    Err(e) => {
                        if !options.keep_going {
                            stop.store(true, Ordering::SeqCst);
                        }
                        TakeStatus::Failed { error: e.to_string() }
                    }
                }
            };
            drop(lock);
            let run = TakeRun { path: path.to_path_buf(), name, status };
            counter.fetch_add(1, Ordering::Relaxed);
            on_take(&run);
            run
        })
        .collect();
    let mut summary = RunSummary { takes, keep_going: options.keep_going, ..RunSummary::default() };
    for t in &summary.takes {
        match t.status {
            TakeStatus::Done { .. } => summary.done += 1,
            TakeStatus::Skipped => summary.skipped += 1,
            TakeStatus::Failed { .. } => summary.failed += 1,
            TakeStatus::NotRun => summary.not_run += 1,
        }
    }
    let path = summary_file;
    let json = serde_json::to_vec_pretty(&summary).map_err(|e| TriangulationError::parse(&path, "-", e))?;
    write_atomic(&path, &json)?;
    Ok(summary)
}
