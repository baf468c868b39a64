//! Golden tests against the lerobot-written datasets in fixtures/dataset/ (copies of ../shared/data).

use std::path::{Path, PathBuf};

use trihands_dataset::lerobot::{Column, LeRobotDataset, Version, write_v30};

fn fixture(name: &str) -> PathBuf {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../fixtures/dataset")).join(name)
}

/// `pose(t, e)` from datasets.md §0, computed in f64 and stored as f32 (as numpy did).
fn pose(t: f64, e: f64) -> [f32; 10] {
    let a = 0.5 * t + e;
    let b = 0.2 * a;
    [
        0.30 + 0.05 * a.cos(),
        0.05 * a.sin(),
        0.40 + 0.01 * e,
        b.cos(),
        b.sin(),
        0.0,
        -b.sin(),
        b.cos(),
        0.0,
        0.5 + 0.5 * t.sin(),
    ]
    .map(|v| v as f32)
}

fn check_formula(ds: &LeRobotDataset) {
    assert_eq!(ds.episodes.len(), 3);
    assert_eq!(ds.episodes.iter().map(|e| e.length).collect::<Vec<_>>(), [40, 35, 45]);
    assert_eq!(ds.tasks, ["pick up the cup", "open the drawer"]);
    assert_eq!(ds.info.fps, 30);
    assert_eq!(ds.frames.len(), 120);
    let Some(Column::F32 { dim: 10, values: state }) = ds.frames.columns.get("observation.state") else {
        panic!("observation.state missing or not float32[10]");
    };
    let Some(Column::F32 { dim: 10, values: action }) = ds.frames.columns.get("action") else {
        panic!("action missing or not float32[10]");
    };
    let mut max_ulp = 0u32;
    for (e, ep) in ds.episodes.iter().enumerate() {
        assert_eq!(ep.tasks, [if e == 1 { "open the drawer" } else { "pick up the cup" }]);
        for k in 0..ep.length {
            let row = ep.from + k;
            assert_eq!(ds.frames.frame_index[row], k as i64);
            assert_eq!(ds.frames.episode_index[row], e as i64);
            assert_eq!(ds.frames.index[row], row as i64);
            assert_eq!(ds.frames.task_index[row], if e == 1 { 1 } else { 0 });
            assert_eq!(ds.frames.timestamp[row], (k as f64 / 30.0) as f32);
            let s = pose(k as f64 / 30.0, e as f64);
            let a = pose((k + 1) as f64 / 30.0, e as f64);
            for d in 0..10 {
                for (got, want) in [(state[row * 10 + d], s[d]), (action[row * 10 + d], a[d])] {
                    let ulp = (got.to_bits() as i64 - want.to_bits() as i64).unsigned_abs() as u32;
                    max_ulp = max_ulp.max(ulp);
                }
            }
        }
    }
    assert_eq!(max_ulp, 0, "values differ from the formula by up to {max_ulp} ulp");
    let Some(Column::Image(wrist)) = ds.frames.columns.get("observation.images.wrist") else {
        panic!("wrist images missing");
    };
    assert_eq!(wrist.len(), 120);
    let img = trihands_dataset::image::decode_image(&wrist[0].bytes, "wrist 0").unwrap();
    assert_eq!(img.dimensions(), (64, 48));
}

#[test]
fn reads_v30_formula_values_exactly() {
    let ds = LeRobotDataset::open(&fixture("lerobot-tiny")).unwrap();
    assert_eq!(ds.version, Version::V30);
    check_formula(&ds);
    let head = &ds.episodes[1].videos["observation.images.head"];
    assert_eq!(head.path, Path::new("videos/observation.images.head/chunk-000/file-000.mp4"));
    assert!((head.from_timestamp - 40.0 / 30.0).abs() < 1e-9 && (head.to_timestamp - 2.5).abs() < 1e-9);
}

#[test]
fn reads_v21_formula_values_exactly() {
    let ds = LeRobotDataset::open(&fixture("lerobot-tiny-v21")).unwrap();
    assert_eq!(ds.version, Version::V21);
    check_formula(&ds);
    let head = &ds.episodes[2].videos["observation.images.head"];
    assert_eq!(head.path, Path::new("videos/chunk-000/observation.images.head/episode_000002.mp4"));
}

#[test]
fn v21_and_v30_agree() {
    let a = LeRobotDataset::open(&fixture("lerobot-tiny")).unwrap();
    let b = LeRobotDataset::open(&fixture("lerobot-tiny-v21")).unwrap();
    let (mut fa, mut fb) = (a.frames.clone(), b.frames.clone());
    // The wrist PNGs decode to the same pixels; the recorded file names differ (frame-… vs frame_…).
    let (Some(Column::Image(wa)), Some(Column::Image(wb))) =
        (fa.columns.remove("observation.images.wrist"), fb.columns.remove("observation.images.wrist"))
    else {
        panic!("wrist images missing");
    };
    assert_eq!(fa, fb);
    assert_eq!(wa.len(), wb.len());
    for (x, y) in wa.iter().zip(&wb) {
        let ix = trihands_dataset::image::decode_image(&x.bytes, "v3").unwrap();
        let iy = trihands_dataset::image::decode_image(&y.bytes, "v2").unwrap();
        assert_eq!(ix, iy);
    }
}

#[test]
fn v30_write_reads_back_identically() {
    let src = LeRobotDataset::open(&fixture("lerobot-tiny")).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("copy");
    write_v30(&src, &out, &[("meta/extra.json", b"{}".to_vec())]).unwrap();
    let back = LeRobotDataset::open(&out).unwrap();
    assert_eq!(back.frames, src.frames);
    assert_eq!(back.tasks, src.tasks);
    assert_eq!(
        back.episodes.iter().map(|e| (e.index, e.length, e.from, e.to, e.tasks.clone())).collect::<Vec<_>>(),
        src.episodes.iter().map(|e| (e.index, e.length, e.from, e.to, e.tasks.clone())).collect::<Vec<_>>()
    );
    assert!(out.join("meta/extra.json").exists());
    // Never overwrites, and leaves no temporary directory behind.
    assert!(matches!(write_v30(&src, &out, &[]), Err(trihands_dataset::DatasetError::AlreadyExists { .. })));
    let leftovers: Vec<_> =
        std::fs::read_dir(dir.path()).unwrap().filter_map(|e| e.ok()).filter(|e| e.file_name() != "copy").collect();
    assert!(leftovers.is_empty());
}
