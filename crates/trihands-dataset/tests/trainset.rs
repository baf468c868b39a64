//! Human and robot training sets: build, write, read back, and the lerobot-tiny robot import.

use std::path::Path;

use nalgebra::{Translation3, UnitQuaternion, Vector3};
use trihands_dataset::action::Grasp;
use trihands_dataset::chunk::{ChunkConfig, ChunkEnd};
use trihands_dataset::lerobot::LeRobotDataset;
use trihands_dataset::trainset::{
    BuildConfig, HumanEpisode, HumanEpisodesFile, RobotImportConfig, TrainSet, build_human, import_robot, keys,
};
use trihands_dataset::{DatasetError, OutlierMode};
use trihands_geometry::Pose;

fn episode(n: usize, phase: f64) -> HumanEpisode {
    let heads: Vec<Pose> = (0..n)
        .map(|t| {
            let s = t as f64 / 30.0 + phase;
            Pose::from_parts(
                Translation3::new(0.1 * s.sin(), 1.6, 0.05 * s),
                UnitQuaternion::from_scaled_axis(Vector3::new(0.1 * s.cos(), 0.3 * s, 0.0)),
            )
        })
        .collect();
    let hands: Vec<Pose> =
        (0..n).map(|t| Pose::translation(0.3 + 0.1 * (t as f64 / 20.0).cos(), 1.2, 0.4 + 0.002 * t as f64)).collect();
    HumanEpisode {
        task: "stir the pot".into(),
        camera_from_tool: heads.iter().zip(&hands).map(|(h, w)| h.inverse() * w).collect(),
        world_from_camera: heads,
        images: None,
    }
}

#[test]
fn human_set_writes_and_reads_back() {
    let cfg = BuildConfig::default();
    let eps = vec![episode(50, 0.0), episode(37, 1.0)];
    let set = build_human(&eps, 30, &cfg, serde_json::json!({"test": true})).unwrap();
    assert_eq!(set.len(), 87);
    let (chunk, pad) = set.chunk(49).unwrap();
    assert_eq!(chunk.len(), 30 * 10);
    assert_eq!(pad.iter().filter(|p| **p).count(), 29);
    assert!(chunk.chunks_exact(10).all(|a| a[9] == 0.0), "humans always no-op");
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("human");
    set.write(&out).unwrap();
    let back = TrainSet::open(&out).unwrap();
    assert_eq!(back.dataset.frames, set.dataset.frames);
    assert_eq!(back.meta, set.meta);
    assert_eq!(back.stats.features["action"].center, set.stats.features["action"].center);
    assert_eq!(back.dataset.tasks, ["stir the pot"]);

    let drop = BuildConfig { chunk: ChunkConfig { end: ChunkEnd::Drop, ..ChunkConfig::default() }, ..cfg };
    let dropped = build_human(&eps, 30, &drop, serde_json::Value::Null).unwrap();
    assert_eq!(dropped.len(), (50 - 29) + (37 - 29));
    assert!(dropped.chunk_steps().len() == dropped.len() * 30 * 10);
}

#[test]
fn human_episodes_json_errors_name_the_frame() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("eps.json");
    let ok = [0.0, 0.0, 0.5, 1.0, 0.0, 0.0, 0.0];
    let file = HumanEpisodesFile {
        fps: 30,
        episodes: vec![trihands_dataset::trainset::HumanEpisodeJson {
            task: "t".into(),
            camera_from_tool: vec![ok, ok, [0.0, 0.0, 0.5, 2.0, 0.0, 0.0, 0.0]],
            world_from_camera: vec![ok; 3],
        }],
    };
    std::fs::write(&path, serde_json::to_string(&file).unwrap()).unwrap();
    match HumanEpisodesFile::load(&path) {
        Err(DatasetError::NonFinite { row, column, .. }) => {
            assert_eq!(row, 2);
            assert!(column.contains("episodes[0].camera_from_tool"));
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn lerobot_tiny_robot_import() {
    let root = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../fixtures/dataset/lerobot-tiny"));
    let src = LeRobotDataset::open(root).unwrap();
    let import = RobotImportConfig { carry: vec!["observation.images.wrist".into()], ..RobotImportConfig::default() };
    let cfg = BuildConfig { outliers: OutlierMode::Drop, ..BuildConfig::default() };
    let set = import_robot(&src, &import, &cfg).unwrap();
    assert_eq!(set.len(), 120);
    // Fixed camera: chunk step k of frame t is the source action of frame t + k (re-orthonormalised, so ~1e-7).
    let action = src.frames.columns.get("action").unwrap();
    for (t, k) in [(0usize, 0usize), (3, 7), (39, 0), (41, 29)] {
        let (chunk, pad) = set.chunk(t).unwrap();
        let ep = src.episodes.iter().find(|e| e.from <= t && t < e.to).unwrap();
        let src_row = (t + k).min(ep.to - 1);
        assert_eq!(pad[k], t + k >= ep.to);
        let want = action.row_f64(src_row).unwrap();
        for d in 0..9 {
            assert!((f64::from(chunk[k * 10 + d]) - want[d]).abs() < 1e-6, "t {t} k {k} d {d}");
        }
        assert!(chunk[k * 10 + 9] == 1.0 || chunk[k * 10 + 9] == -1.0, "robots are open or close");
    }
    // Gripper 0.5 + 0.5 sin t rises over the first 1.5 s: open.
    assert_eq!(Grasp::from_value(f64::from(set.chunk(0).unwrap().0[9])), Grasp::Open);
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("robot");
    set.write(&out).unwrap();
    let back = TrainSet::open(&out).unwrap();
    assert_eq!(back.dataset.frames, set.dataset.frames);
    assert_eq!(back.stats.features["action"].mode, OutlierMode::Drop);
    assert!(back.dataset.frames.columns.contains_key("observation.images.wrist"));
    assert!(back.dataset.frames.columns.contains_key(keys::CHUNK_PAD));
}

#[test]
fn committed_trihands_fixture_is_current() {
    let fixtures = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../fixtures/dataset"));
    let src = LeRobotDataset::open(&fixtures.join("lerobot-tiny")).unwrap();
    let import = RobotImportConfig { carry: vec!["observation.images.wrist".into()], ..RobotImportConfig::default() };
    let fresh = import_robot(&src, &import, &BuildConfig::default()).unwrap();
    let committed = TrainSet::open(&fixtures.join("trihands-robot-tiny")).unwrap();
    assert_eq!(committed.dataset.frames, fresh.dataset.frames);
    assert_eq!(committed.meta.config, fresh.meta.config);
}
