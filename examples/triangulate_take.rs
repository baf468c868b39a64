//! Stage 1 of the real-data chain: a raw Ego-Exo4D take (calibrations, head trajectory, timesync, per-view 2-D
//! detector keypoints) → 3-D hand joints per frame, `<take>.parquet`, with validity flags and the camera
//! subset every joint came from.
//!
//! `cargo run -p trihands-examples --example triangulate_take -- [TAKE_DIR OUT_DIR]`
//! (without arguments: the bundled take, written to `example-out/triangulate_take/`).

use std::path::{Path, PathBuf};

use anyhow::{Result, bail};
use trihands_examples::{Stage, Workspace, prepare, triangulate};
use trihands_triangulation::joints::Hand;
use trihands_triangulation::take_parquet::read_take_parquet;

/// Per hand: rows, rows with joints, rows with all 21.
fn run(take: &Path, out: &Path) -> Result<[(Hand, usize, usize, usize); 2]> {
    let parquet = triangulate(take, out)?;
    let rows = read_take_parquet(&parquet)?;
    let counts = Hand::BOTH.map(|hand| {
        let mine: Vec<_> = rows.iter().filter(|r| r.hand == hand).collect();
        let with = mine.iter().filter(|r| r.has_joints()).count();
        let full = mine.iter().filter(|r| r.num_joints() == 21).count();
        (hand, mine.len(), with, full)
    });
    println!("{} → {}", take.display(), parquet.display());
    for (hand, all, with, full) in counts {
        println!("  {}: {with} of {all} frames triangulated, {full} with all 21 joints", hand.name());
    }
    Ok(counts)
}

fn main() -> Result<()> {
    let args: Vec<PathBuf> = std::env::args_os().skip(1).map(PathBuf::from).collect();
    match args.as_slice() {
        [take, out] => run(take, out).map(|_| ()),
        [] => {
            let ws = Workspace::fresh("triangulate_take")?;
            let bundled = prepare(&ws, Stage::Triangulate)?;
            run(&bundled.layout.take, &ws.triangulated()).map(|_| ())
        }
        _ => bail!("usage: triangulate_take [TAKE_DIR OUT_DIR]"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn triangulates_the_bundled_take() {
        let tmp = tempfile::tempdir().unwrap();
        let ws = Workspace::new(tmp.path());
        let bundled = prepare(&ws, Stage::Triangulate).unwrap();
        let [(_, rows, with, full), _] = run(&bundled.layout.take, &ws.triangulated()).unwrap();
        assert_eq!(rows, bundled.layout.human_frames, "one right-hand row per take frame");
        assert!(full >= rows * 9 / 10 && with >= full, "{full} of {rows} right-hand frames complete");
    }
}
