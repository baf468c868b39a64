//! The whole real-data chain, stage by stage, on the bundled data (the synthetic world in the layouts of real
//! data): raw Ego-Exo4D take → triangulation → MANO fit → human training set; joint-space Piper dataset →
//! robot training set; both → a cotrained checkpoint → an action chunk for one robot observation. Each stage
//! reads only the files the one before wrote, as `trihands` on the command line does (the README's
//! "Real data" section types the same chain).
//!
//! `cargo run --release -p trihands-examples --example real_data_chain -- [OUT_DIR [STEPS]]`
//! (default `example-out/real_data_chain`, 8 training steps).

use anyhow::{Context, Result, bail};
use trihands_examples::{
    Workspace, act_on_observation, build_human_set, fit_hands, import_robot_set, observation_from_robot_set,
    train_policy, triangulate, write_fixture,
};
use trihands_pipeline::act::ChunkFile;

fn run(ws: &Workspace, steps: usize) -> Result<ChunkFile> {
    let layout = write_fixture(ws)?;
    println!("bundled data → {}", ws.fixture().display());

    let tri = triangulate(&layout.take, &ws.triangulated())?;
    println!("1 triangulate      → {}", tri.display());

    let fit = fit_hands(&tri, &ws.fit())?;
    let [right, _] = &fit.hands;
    println!(
        "2 fit hands        → {}: right hand {} of {} frames, {:.2} mm",
        ws.fit().display(),
        right.fitted,
        right.rows,
        right.mean_error_m * 1e3
    );

    let human = build_human_set(&ws.fit(), &layout, &tri, &ws.human_set())?;
    println!(
        "3 build human set  → {}: {} samples, z_robot {:.3} m",
        ws.human_set().display(),
        human.samples,
        human.scale_alignment.z_robot_m
    );

    let robot = import_robot_set(&layout.robot, &layout.base_from_camera, &ws.robot_set())?;
    println!("4 import robot set → {}: {} samples", ws.robot_set().display(), robot.samples);

    let run = train_policy(&ws.human_set(), &ws.robot_set(), &ws.run(), steps)?;
    let last = run.history.last().context("no training step")?;
    println!(
        "5 train policy     → {}: {steps} steps, loss {:.4}, best/ = step {}",
        ws.run().display(),
        last.total,
        run.best.0
    );

    observation_from_robot_set(&ws.robot_set(), 0, &ws.observation())?;
    let chunk = act_on_observation(&ws.run(), &ws.observation())?;
    let executed = chunk.steps.iter().filter(|s| s.executed).count();
    println!(
        "6 act              → {} steps ({executed} executed) from {}",
        chunk.steps.len(),
        ws.observation().display()
    );
    Ok(chunk)
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (ws, steps) = match args.as_slice() {
        [] => (Workspace::fresh("real_data_chain")?, 8),
        [out] => (Workspace::new(out), 8),
        [out, steps] => (Workspace::new(out), steps.parse().context("STEPS is a number")?),
        _ => bail!("usage: real_data_chain [OUT_DIR [STEPS]]"),
    };
    run(&ws, steps).map(|_| ())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_bundled_data_runs_through_the_whole_chain() {
        let tmp = tempfile::tempdir().unwrap();
        let chunk = run(&Workspace::new(tmp.path()), 4).unwrap();
        assert_eq!(chunk.steps.len(), 30);
    }
}
