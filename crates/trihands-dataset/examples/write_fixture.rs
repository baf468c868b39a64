//! Writes fixtures/dataset/trihands-robot-tiny: lerobot-tiny imported as a trihands robot training set, the
//! dataset that fixtures/dataset/check_lerobot_load.py loads in lerobot 0.4.4.
//!
//! `cargo run -p trihands-dataset --example write_fixture` (fails if the output exists; delete it first).

use std::path::Path;

use trihands_dataset::lerobot::LeRobotDataset;
use trihands_dataset::trainset::{BuildConfig, RobotImportConfig, import_robot};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let fixtures = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../fixtures/dataset"));
    let src = LeRobotDataset::open(&fixtures.join("lerobot-tiny"))?;
    let import = RobotImportConfig { carry: vec!["observation.images.wrist".into()], ..RobotImportConfig::default() };
    let set = import_robot(&src, &import, &BuildConfig::default())?;
    let out = fixtures.join("trihands-robot-tiny");
    set.write(&out)?;
    println!("wrote {} ({} frames)", out.display(), set.len());
    Ok(())
}
