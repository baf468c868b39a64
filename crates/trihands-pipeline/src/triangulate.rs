//! Stage: raw Ego-Exo4D takes (or trihands take folders, or Ego-Exo4D annotation files; a manifest lists
//! many) → per-take triangulation parquet and summaries, `run_summary*.json`. The stage config is
//! [`TakeConfig`] (selection rule, Huber scale, gap filling, confidence floor), in a config file like every
//! stage's ([`crate::config`]).

use std::path::Path;

use trihands_triangulation::batch::run_takes_with;
pub use trihands_triangulation::batch::{RunOptions, RunSummary, Shard, TakeRun, TakeStatus};
use trihands_triangulation::io::expand_inputs;
pub use trihands_triangulation::pipeline::TakeConfig;

use crate::error::Result;

/// Triangulates every take `input` names (a take, or a manifest listing one path per line) into `out`,
/// skipping takes whose outputs are complete; `on_take` is told each finished take (from worker threads).
pub fn triangulate(
    input: &Path,
    out: &Path,
    shard: Option<Shard>,
    config: &TakeConfig,
    options: RunOptions,
    on_take: &(dyn Fn(&TakeRun) + Sync),
) -> Result<RunSummary> {
    let inputs = expand_inputs(input)?;
    Ok(run_takes_with(&inputs, out, shard, config, options, on_take)?)
}

/// How many of the takes `input` names fall in `shard` (for a progress bar's length).
pub fn takes_in_shard(input: &Path, shard: Option<Shard>) -> Result<usize> {
    let inputs = expand_inputs(input)?;
    Ok((0..inputs.len()).filter(|k| shard.is_none_or(|s| s.contains(*k))).count())
}
