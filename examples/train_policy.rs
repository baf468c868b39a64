//! Stage 5: cotraining. Human and robot training sets → a run folder: `last/` (resumable trainer state),
//! `best/` (the lowest validation loss on held-out robot episodes), `loss.csv`, `validation.csv`, `loss.png`.
//! Equal-size human and robot minibatches, summed flow-matching losses (the demo-sized policy).
//!
//! `cargo run --release -p trihands-examples --example train_policy -- [HUMAN_SET ROBOT_SET OUT_DIR [STEPS]]`
//! (without arguments: the bundled data's two sets, 8 steps, in `example-out/train_policy/`).

use std::path::Path;

use anyhow::{Context, Result, bail};
use trihands_examples::{Stage, Workspace, prepare, train_policy};
use trihands_pipeline::train::TrainReport;

fn run(human: &Path, robot: &Path, out: &Path, steps: usize) -> Result<TrainReport> {
    let report = train_policy(human, robot, out, steps)?;
    let (first, last) = (report.history.first().context("no step ran")?, report.history.last().context("no step")?);
    println!(
        "{}: {steps} steps on {} robot + {} human samples ({} robot samples held out); loss {:.4} → {:.4}",
        out.display(),
        report.samples.0,
        report.samples.1,
        report.validation_samples,
        first.total,
        last.total
    );
    println!("  best/ holds step {} (validation loss {:.4})", report.best.0, report.best.1);
    Ok(report)
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let steps = |s: Option<&String>| s.map_or(Ok(8), |s| s.parse::<usize>().context("STEPS is a number"));
    match args.as_slice() {
        [human, robot, out, rest @ ..] if rest.len() <= 1 => {
            run(Path::new(human), Path::new(robot), Path::new(out), steps(rest.first())?).map(|_| ())
        }
        [] => {
            let ws = Workspace::fresh("train_policy")?;
            prepare(&ws, Stage::Train)?;
            run(&ws.human_set(), &ws.robot_set(), &ws.run(), 8).map(|_| ())
        }
        _ => bail!("usage: train_policy [HUMAN_SET ROBOT_SET OUT_DIR [STEPS]]"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cotrains_on_the_bundled_sets() {
        let tmp = tempfile::tempdir().unwrap();
        let ws = Workspace::new(tmp.path());
        prepare(&ws, Stage::Train).unwrap();
        let report = run(&ws.human_set(), &ws.robot_set(), &ws.run(), 4).unwrap();
        assert_eq!(report.history.len(), 4);
        assert!(report.samples.0 > 0 && report.samples.1 > 0 && report.validation_samples > 0, "{:?}", report.samples);
        assert!(report.history.iter().all(|s| s.total.is_finite()));
        let best = ws.run().join("best");
        assert!(best.join("training_data.json").is_file() && ws.run().join("last").is_dir());
    }
}
