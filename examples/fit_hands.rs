//! Stage 2: the take's 3-D joints → MANO per hand-frame (per-frame IK, then one sequence fit per hand: a shared
//! shape β and temporal smoothness) and the human tool frame's pose in the ego camera, as a fit parquet.
//!
//! `cargo run -p trihands-examples --example fit_hands -- [TAKE.parquet OUT.parquet]`
//! (the bundled synthetic MANO model; without arguments: the bundled take, in `example-out/fit_hands/`).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use trihands_examples::{Stage, Workspace, fit_hands, prepare};
use trihands_mano::take_fit::read_fit_parquet;

/// Fits the take; returns (rows, rows with a tool pose).
fn run(triangulated: &Path, out: &Path) -> Result<(usize, usize)> {
    let report = fit_hands(triangulated, out)?;
    println!(
        "{} → {} ({} rows, tool poses in the {} frame)",
        triangulated.display(),
        out.display(),
        report.rows,
        report.frame.name()
    );
    for h in report.hands.iter().filter(|h| h.fitted > 0) {
        println!(
            "  {}: {} of {} fitted, mean keypoint error {:.2} mm",
            h.hand.name(),
            h.fitted,
            h.rows,
            h.mean_error_m * 1e3
        );
    }
    // What the next stage reads: one row per input row, a tool pose where the fit is valid.
    let (rows, _) = read_fit_parquet(out)?;
    let tools = rows.iter().filter(|r| r.tool.is_some()).count();
    let first = rows.iter().find_map(|r| r.tool.map(|t| (r.frame, t))).context("no fitted frame")?;
    println!(
        "  {tools} tool poses; frame {}: tool at {:.3?} m in the ego camera",
        first.0,
        first.1.translation.vector.as_slice()
    );
    Ok((rows.len(), tools))
}

fn main() -> Result<()> {
    let args: Vec<PathBuf> = std::env::args_os().skip(1).map(PathBuf::from).collect();
    match args.as_slice() {
        [triangulated, out] => run(triangulated, out).map(|_| ()),
        [] => {
            let ws = Workspace::fresh("fit_hands")?;
            let bundled = prepare(&ws, Stage::Fit)?;
            run(&bundled.triangulated.context("prepare triangulates")?, &ws.fit()).map(|_| ())
        }
        _ => bail!("usage: fit_hands [TAKE.parquet OUT.parquet]"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fits_the_bundled_take() {
        let tmp = tempfile::tempdir().unwrap();
        let ws = Workspace::new(tmp.path());
        let tri = prepare(&ws, Stage::Fit).unwrap().triangulated.unwrap();
        let in_rows = trihands_triangulation::take_parquet::read_take_parquet(&tri).unwrap();
        let (rows, tools) = run(&tri, &ws.fit()).unwrap();
        assert_eq!(rows, in_rows.len(), "every input row is kept");
        let triangulated = in_rows.iter().filter(|r| r.has_joints()).count();
        assert!(tools >= triangulated * 9 / 10, "{tools} tool poses of {triangulated} triangulated rows");
    }
}
