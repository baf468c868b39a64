//! Human and robot training sets: build, write, read back, and the lerobot-tiny robot import.

use std::path::Path;

use nalgebra::{Translation3, UnitQuaternion, Vector3};
use trihands_dataset::action::Grasp;
use trihands_dataset::chunk::{ChunkConfig, ChunkEnd};
use trihands_dataset::lerobot::LeRobotDataset;
use trihands_dataset::trainset::{
    BuildConfig, HumanEpisode, HumanEpisodesFile, ReachGuard, RobotImportConfig, TrainSet, build_human,
    build_human_guarded, import_robot, keys, refuse_out_of_reach,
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

/// 101 frames of a static camera, x = 1 mm · t except two planted outliers (frame 17 at +5 m, frame 60 at
/// −5 m), y and z constant. With 101 values numpy's q01/q99 are exactly the 2nd smallest and 2nd largest x,
/// so the values outside `[q01, q99]` are exactly the two planted ones.
fn outlier_episode() -> HumanEpisode {
    let x = |t: usize| match t {
        17 => 5.0,
        60 => -5.0,
        _ => 0.001 * t as f64,
    };
    HumanEpisode {
        task: "reach".into(),
        camera_from_tool: (0..101).map(|t| Pose::translation(x(t), 0.2, 0.5)).collect(),
        world_from_camera: vec![Pose::identity(); 101],
        images: None,
    }
}

#[test]
fn drop_mode_excludes_exactly_the_outliers() {
    use trihands_dataset::sampler::{BalancedSampler, Embodiment, Sampler, UniformSampler};
    let one = ChunkConfig { horizon: 1, ..ChunkConfig::default() };
    let clip_cfg = BuildConfig { chunk: one, outliers: OutlierMode::Clip, ..BuildConfig::default() };
    let drop_cfg = BuildConfig { outliers: OutlierMode::Drop, ..clip_cfg };
    let clip = build_human(&[outlier_episode()], 30, &clip_cfg, serde_json::Value::Null).unwrap();
    let drop = build_human(&[outlier_episode()], 30, &drop_cfg, serde_json::Value::Null).unwrap();
    let stats = &drop.normalizer().unwrap().stats;
    assert_eq!((stats.q01[0], stats.q99[0]), (f64::from(0.0f32), f64::from(0.1f32)));

    let kept_clip = clip.sample_filter().unwrap();
    assert_eq!(kept_clip.kept, (0..101).collect::<Vec<_>>());
    assert!(kept_clip.dropped.is_empty());
    let f = drop.sample_filter().unwrap();
    assert_eq!(f.dropped, [17, 60]);
    assert_eq!(f.kept.len(), 99);
    assert_eq!(f.summary(), "drop: kept 99 of 101 samples, dropped 2 outside [q01, q99]");

    // The filter survives a write and read back, and samplers never draw a dropped sample.
    let dir = tempfile::tempdir().unwrap();
    drop.write(&dir.path().join("h")).unwrap();
    let back = TrainSet::open(&dir.path().join("h")).unwrap();
    assert_eq!(back.sample_filter().unwrap(), f);
    let mut s = BalancedSampler::from_filters(&f, &kept_clip, 8, 8, 3).unwrap();
    let mut u = UniformSampler::with_indices(f.kept.clone(), Vec::new(), 16, 3).unwrap();
    let mut human_draws = Vec::new();
    for _ in 0..99 {
        human_draws.extend(s.next_batch().into_iter().filter(|x| x.embodiment == Embodiment::Human).map(|x| x.index));
        assert!(u.next_batch().iter().all(|x| !f.dropped.contains(&x.index)));
    }
    human_draws.sort_unstable();
    human_draws.dedup();
    assert_eq!(human_draws, f.kept, "8 epochs over the kept samples visit each, and only them");
}

#[test]
fn drop_mode_drops_every_chunk_that_reaches_an_outlier() {
    // Horizon 30: sample s covers frames s..s+29 (padded at the end); the stats count every non-padded
    // step, 2595 here. The +5 at frame 17 is in 18 chunks (under 1 % of the steps), so it lies above q99 and
    // samples 0..=17 are dropped. The −5 at frame 60 is in 30 chunks (over 1 %), so it *is* q01 and kept:
    // dropping is decided per step, as the percentiles are.
    let cfg = BuildConfig { outliers: OutlierMode::Drop, ..BuildConfig::default() };
    let set = build_human(&[outlier_episode()], 30, &cfg, serde_json::Value::Null).unwrap();
    let f = set.sample_filter().unwrap();
    let norm = set.normalizer().unwrap();
    assert_eq!(norm.stats.count, 2595);
    assert_eq!(norm.lower[0], -5.0);
    assert!(norm.upper[0] < 5.0);
    for s in 0..=17 {
        assert!(f.dropped.contains(&s), "sample {s}");
    }
    for i in 0..set.len() {
        let (chunk, pad) = set.chunk(i).unwrap();
        let outside = chunk.chunks_exact(10).zip(pad).any(|(step, &p)| {
            !p && (0..3).any(|d| {
                let v = f64::from(step[d]);
                v < norm.lower[d] || v > norm.upper[d]
            })
        });
        assert_eq!(f.dropped.contains(&i), outside, "sample {i}");
    }
    assert_eq!(f.kept.len() + f.dropped.len(), 101);
}

#[test]
fn reach_guard_reports_and_by_flag_refuses_far_tools() {
    let mut eps = vec![episode(50, 0.0), episode(37, 1.0)];
    // Frame 20 of episode 0: a bad joint put the tool 10 m from the head.
    eps[0].camera_from_tool[20] = Pose::translation(0.0, 0.0, 10.0);
    let cfg = BuildConfig::default();
    let report_only = ReachGuard::default();
    let (kept, report) = build_human_guarded(&eps, 30, &cfg, serde_json::Value::Null, &report_only).unwrap();
    assert_eq!((report.frames, report.implausible_frames, report.episodes_affected), (87, 1, 1));
    assert_eq!(report.examples, vec![(0, 20, 10.0)]);
    assert!(!report.refused);
    assert_eq!(kept.len(), 87);
    assert_eq!(kept.meta.source["reach_guard"]["implausible_frames"], 1);
    // Refused: the frame is cut out; episode 0 becomes two episodes (20 + 29 frames).
    let refuse = ReachGuard { refuse: true, ..ReachGuard::default() };
    let (set, report) = build_human_guarded(&eps, 30, &cfg, serde_json::Value::Null, &refuse).unwrap();
    assert!(report.refused);
    assert_eq!(set.len(), 86);
    assert_eq!(set.dataset.episodes.len(), 3);
    // The 10 m pose no longer sets the normalisation range.
    let far = kept.normalizer().unwrap();
    let near = set.normalizer().unwrap();
    assert!(format!("{far:?}") != format!("{near:?}"));
    let pieces = refuse_out_of_reach(&eps, &refuse);
    assert_eq!(pieces.iter().map(|e| e.camera_from_tool.len()).collect::<Vec<_>>(), vec![20, 29, 37]);
}
