//! Stage 6: a trained checkpoint acts. One observation file (the head camera image and the measured TCP pose
//! in that camera's frame) → a 30-step action chunk in robot units: camera-frame TCP targets, grasp commands,
//! and which steps run before the next policy call. The deploy loop calls the same `Actor`.
//!
//! `cargo run --release -p trihands-examples --example act_on_observation -- [RUN_OR_CHECKPOINT OBS.json]`
//! (without arguments: a short run on the bundled data and its first robot frame, in
//! `example-out/act_on_observation/`).

use std::path::{Path, PathBuf};

use anyhow::{Result, bail};
use trihands_examples::{Stage, Workspace, act_on_observation, prepare};
use trihands_pipeline::act::ChunkFile;

fn run(checkpoint: &Path, observation: &Path) -> Result<ChunkFile> {
    let chunk = act_on_observation(checkpoint, observation)?;
    let executed = chunk.steps.iter().filter(|s| s.executed).count();
    println!(
        "{} acting on {}: {} steps, the first {executed} executed",
        chunk.checkpoint,
        observation.display(),
        chunk.steps.len()
    );
    for (k, step) in chunk.steps.iter().enumerate().step_by(10) {
        let pose = step.camera_from_tcp.pose().map_err(anyhow::Error::msg)?;
        println!(
            "  step {k:2}: TCP at {:.3?} m in the camera frame, grasp {}",
            pose.translation.vector.as_slice(),
            step.grasp
        );
    }
    Ok(chunk)
}

fn main() -> Result<()> {
    let args: Vec<PathBuf> = std::env::args_os().skip(1).map(PathBuf::from).collect();
    match args.as_slice() {
        [checkpoint, observation] => run(checkpoint, observation).map(|_| ()),
        [] => {
            let ws = Workspace::fresh("act_on_observation")?;
            prepare(&ws, Stage::Act)?;
            run(&ws.run(), &ws.observation()).map(|_| ())
        }
        _ => bail!("usage: act_on_observation [RUN_OR_CHECKPOINT OBS.json]"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn acts_on_a_bundled_observation() {
        let tmp = tempfile::tempdir().unwrap();
        let ws = Workspace::new(tmp.path());
        prepare(&ws, Stage::Act).unwrap();
        let chunk = run(&ws.run(), &ws.observation()).unwrap();
        assert_eq!(chunk.steps.len(), 30);
        assert!(chunk.steps[0].executed && !chunk.steps[29].executed);
        for s in &chunk.steps {
            let pose = s.camera_from_tcp.pose().unwrap();
            assert!(pose.translation.vector.iter().all(|x| x.is_finite()) && pose.translation.vector.norm() < 5.0);
        }
        // The deterministic sample: the same checkpoint and observation give the same chunk.
        assert_eq!(run(&ws.run(), &ws.observation()).unwrap(), chunk);
    }
}
