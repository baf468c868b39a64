//! Readers never panic on damaged files, and every error names the file: random cuts and byte edits of
//! the valid fixtures.

use std::path::{Path, PathBuf};

use proptest::prelude::*;
use trihands_geometry::GeometryError;
use trihands_geometry::calib::aria::{read_device_calibration, read_online_calibrations};
use trihands_geometry::calib::gopro::read_gopro_calibs;
use trihands_geometry::calib::trajectory::ClosedLoopTrajectory;
use trihands_geometry::error::Result;

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/geometry/calib").join(name)
}

type Reader = fn(&Path) -> Result<()>;

const FILES: [(&str, Reader); 4] = [
    ("gopro_calibs.csv", |p| read_gopro_calibs(p).map(drop)),
    ("online_calibration.jsonl", |p| read_online_calibrations(p).map(drop)),
    ("device_calibration.json", |p| read_device_calibration(p).map(drop)),
    ("closed_loop_trajectory.csv", |p| ClosedLoopTrajectory::read(p).map(drop)),
];

/// mode 0: delete `len` bytes at `start`; 1: replace them by `byte`; 2: insert `byte` at `start`.
fn damage(text: &[u8], start: f64, len: usize, byte: u8, mode: u8) -> Vec<u8> {
    let at = (((text.len() as f64) * start) as usize).min(text.len());
    let end = if mode == 2 { at } else { (at + len).min(text.len()) };
    let mut out = text[..at].to_vec();
    if mode != 0 {
        out.push(byte);
    }
    out.extend_from_slice(&text[end..]);
    out
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]
    #[test]
    fn damaged_files_give_errors_not_panics(
        which in 0usize..4,
        start in 0.0f64..1.0,
        len in 0usize..40,
        byte in prop::sample::select(b",.-e{}[]\"\n0x:".to_vec()),
        mode in 0u8..3,
    ) {
        let (name, read) = FILES[which];
        let text = std::fs::read(fixture(name)).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(name);
        std::fs::write(&path, damage(&text, start, len, byte, mode)).unwrap();
        if let Err(e) = read(&path) {
            let message = e.to_string();
            prop_assert!(message.contains(name), "{message}");
            let located = matches!(e, GeometryError::Parse { .. } | GeometryError::InRecord { .. });
            prop_assert!(located, "{e:?}");
        }
    }
}
