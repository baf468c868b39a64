//! `trihands eval report <rollouts.jsonl>...`: the paper's success-rate tables from closed-loop rollout logs
//! (JSON Lines of `trihands_sim::rollout::RolloutRecord`): per split, policy and task the success rate with
//! its Clopper–Pearson and Wilson intervals, the mean over tasks with a Gaussian interval and the pooled rate.

use std::path::PathBuf;

use anyhow::Context;
use trihands_sim::rollout::{SuccessTable, read_rollout_files};

/// Arguments of `trihands eval`.
#[derive(clap::Args, Debug)]
pub struct EvalArgs {
    #[command(subcommand)]
    command: EvalCommand,
}

#[derive(clap::Subcommand, Debug)]
enum EvalCommand {
    /// Print the success-rate tables (Markdown) of one or more rollout logs, pooled.
    Report(ReportArgs),
}

#[derive(clap::Args, Debug)]
struct ReportArgs {
    /// Rollout logs (JSON Lines, one episode per line); their records are pooled.
    #[arg(required = true)]
    rollouts: Vec<PathBuf>,
    /// Two-sided confidence level of every interval, in (0, 1).
    #[arg(long, default_value_t = 0.95, value_parser = confidence_level)]
    confidence: f64,
    /// Also write the table as JSON to this file.
    #[arg(long, value_name = "OUT")]
    json: Option<PathBuf>,
}

fn confidence_level(s: &str) -> Result<f64, String> {
    let v = super::limits::finite(s)?;
    if v > 0.0 && v < 1.0 { Ok(v) } else { Err(format!("{v} is out of range (allowed: strictly between 0 and 1)")) }
}

/// Runs `trihands eval`.
pub fn run(args: &EvalArgs) -> anyhow::Result<()> {
    match &args.command {
        EvalCommand::Report(report) => run_report(report),
    }
}

fn run_report(args: &ReportArgs) -> anyhow::Result<()> {
    let records = read_rollout_files(&args.rollouts)?;
    let table = SuccessTable::from_records(&records, args.confidence)
        .with_context(|| format!("tabulating {} rollout record(s)", records.len()))?;
    if let Some(out) = &args.json {
        super::write_atomic(out, table.to_json()?.as_bytes())?;
    }
    print!("{}", table.to_markdown());
    Ok(())
}
