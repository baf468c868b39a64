//! The streaming loader returns the in-memory loader's batches bit for bit, under any number of workers,
//! surfaces decode errors with file and row, and shuts down cleanly (issue 20).

use std::path::Path;

use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use rand::RngCore;
use trihands_dataset::image::{Augment, encode_png};
use trihands_dataset::lerobot::{Column, FeatureInfo, ImageCell};
use trihands_dataset::trainset::{BuildConfig, build_human};
use trihands_dataset::{ActionSpace, HumanEpisode, RotationRepr, TrainSet};
use trihands_policy::data::{EmbodimentData, SourceConfig, TrainSetSource};
use trihands_policy::stream::{LoaderOptions, StreamData, StreamingSource};
use trihands_policy::train::step_rng;
use trihands_policy::{DataSource, Embodiment, PolicyConfig, PolicyStats, StepPlan, TrainBatch, TrainConfig, Trainer};

use crate::common::dev;

const EGO: &str = "observation.images.ego";
const WRIST: &str = "observation.images.wrist";

/// A pattern image: varied content so a crop or jitter changes it.
fn image(size: u32, a: u8, b: u8) -> Vec<u8> {
    let img = image::RgbImage::from_fn(size, size, |x, y| {
        image::Rgb([a.wrapping_add((x * 13) as u8), b.wrapping_add((y * 7) as u8), ((x * y) as u8) ^ a])
    });
    encode_png(&img).expect("png")
}

/// A human-built training set of `episodes` episodes, ego images of `size`², optionally a wrist column
/// of `wrist`² (so the same builder can stand in for a robot set).
fn write_set(root: &Path, episodes: usize, size: u32, wrist: Option<u32>, salt: u8, corrupt_row: Option<usize>) {
    let eps: Vec<HumanEpisode> = (0..episodes)
        .map(|e| {
            let frames = 33 + 4 * e;
            HumanEpisode {
                task: "pick".into(),
                camera_from_tool: (0..frames)
                    .map(|t| {
                        let x = 0.01 * t as f64 + 0.05 * e as f64 + f64::from(salt) * 1e-3;
                        Isometry3::from_parts(
                            Translation3::new(x, -0.5 * x, 0.5 + 0.1 * x),
                            UnitQuaternion::from_euler_angles(0.2 * x, 0.1, -0.3 * x),
                        )
                    })
                    .collect(),
                world_from_camera: vec![Isometry3::identity(); frames],
                images: Some(
                    (0..frames)
                        .map(|t| ImageCell { bytes: image(size, t as u8, salt ^ e as u8), path: String::new() })
                        .collect(),
                ),
            }
        })
        .collect();
    let cfg = BuildConfig { space: ActionSpace { rotation: RotationRepr::SixD }, ..BuildConfig::default() };
    let mut set: TrainSet = build_human(&eps, 30, &cfg, serde_json::Value::Null).expect("build");
    if let Some(ws) = wrist {
        let n = set.len();
        let cells = (0..n).map(|r| ImageCell { bytes: image(ws, salt, r as u8), path: String::new() }).collect();
        set.dataset.frames.columns.insert(WRIST.into(), Column::Image(cells));
        let info = FeatureInfo {
            dtype: "image".into(),
            shape: vec![ws as usize, ws as usize, 3],
            names: serde_json::json!(["height", "width", "channel"]),
            info: None,
        };
        set.dataset.info.features.insert(0, (WRIST.into(), info));
    }
    if let Some(row) = corrupt_row
        && let Some(Column::Image(cells)) = set.dataset.frames.columns.get_mut(EGO)
    {
        cells[row].bytes = b"not a png".to_vec();
    }
    set.write(root).expect("write");
}

fn config() -> PolicyConfig {
    let mut c = PolicyConfig::tiny();
    c.human.action_dim = 10;
    c.human.proprio_dim = 10;
    c.robot.action_dim = 10;
    c.robot.proprio_dim = 10;
    c.augment = Some(Augment::default());
    c
}

fn human_source() -> SourceConfig {
    SourceConfig { ego_key: EGO.into(), wrist_key: None, gripper_key: None, relative_positions: false }
}

fn robot_source() -> SourceConfig {
    SourceConfig { wrist_key: Some(WRIST.into()), relative_positions: true, ..human_source() }
}

struct Sets {
    _dir: tempfile::TempDir,
    human: std::path::PathBuf,
    robot: std::path::PathBuf,
}

fn sets() -> Sets {
    let dir = tempfile::tempdir().expect("tmp");
    let (human, robot) = (dir.path().join("human"), dir.path().join("robot"));
    write_set(&human, 4, 16, None, 3, None);
    write_set(&robot, 3, 16, Some(8), 9, None);
    Sets { _dir: dir, human, robot }
}

fn in_memory(s: &Sets, c: &PolicyConfig) -> TrainSetSource {
    let h = TrainSet::open(&s.human).expect("human");
    let r = TrainSet::open(&s.robot).expect("robot");
    TrainSetSource {
        human: Some(EmbodimentData::from_trainset(&h, Embodiment::Human, &human_source(), c).expect("human data")),
        robot: EmbodimentData::from_trainset(&r, Embodiment::Robot, &robot_source(), c).expect("robot data"),
        augment: c.augment,
    }
}

fn streaming(s: &Sets, c: &PolicyConfig, options: LoaderOptions) -> StreamingSource {
    let h = StreamData::open(&s.human, Embodiment::Human, &human_source(), c).expect("human stream");
    let r = StreamData::open(&s.robot, Embodiment::Robot, &robot_source(), c).expect("robot stream");
    StreamingSource::new(Some(h), r, c.augment, options).expect("source")
}

fn bits(b: &TrainBatch) -> Vec<u32> {
    let w = b.obs.wrist.as_ref().map(|w| w.data.as_slice()).unwrap_or_default();
    [b.obs.ego.data.as_slice(), w, &b.obs.proprio, &b.actions, &b.pad].concat().iter().map(|v| v.to_bits()).collect()
}

#[test]
fn streamed_batches_equal_in_memory_batches_bit_for_bit_with_any_worker_count() {
    let s = sets();
    let c = config();
    let mut mem = in_memory(&s, &c);
    let (seed, bs, steps) = (11, 5, 6);
    for workers in [0, 1, 3] {
        let mut stream = streaming(&s, &c, LoaderOptions { workers, prefetch_steps: 2 });
        for step in 0..steps {
            let plan = StepPlan { seed, step, batch_size: bs, cotrain: true, steps };
            stream.begin_step(&plan).expect("plan");
            let (mut r1, mut r2) = (step_rng(seed, step), step_rng(seed, step));
            for e in [Embodiment::Robot, Embodiment::Human] {
                let a = mem.sample(e, bs, &mut r1).expect("in memory");
                let b = stream.sample(e, bs, &mut r2).expect("streamed");
                assert_eq!(a.obs.embodiment, b.obs.embodiment);
                assert_eq!(a.obs.wrist.is_some(), e == Embodiment::Robot);
                assert_eq!(a.obs.wrist_valid, b.obs.wrist_valid);
                assert_eq!(bits(&a), bits(&b), "step {step} {e:?} with {workers} workers");
            }
            // Both took the same draws from the step's RNG (the flow noise that follows is the same).
            assert_eq!(r1.next_u64(), r2.next_u64());
        }
        let st = stream.stats();
        if workers == 0 {
            assert_eq!((st.prefetched, st.inline), (0, 2 * steps as u64));
        } else {
            assert_eq!((st.prefetched, st.inline), (2 * steps as u64, 0), "every draw was predicted");
        }
    }
    // The comparison covered augmentation: without it the same draw gives other images, the same targets.
    let mut plain = c.clone();
    plain.augment = None;
    let mut bare = streaming(&s, &plain, LoaderOptions { workers: 0, prefetch_steps: 1 });
    let mut stream = streaming(&s, &c, LoaderOptions { workers: 0, prefetch_steps: 1 });
    let a = bare.sample(Embodiment::Human, bs, &mut step_rng(seed, 0)).expect("plain");
    let b = stream.sample(Embodiment::Human, bs, &mut step_rng(seed, 0)).expect("augmented");
    assert_ne!(a.obs.ego.data, b.obs.ego.data);
    assert_eq!((a.actions, a.pad, a.obs.proprio), (b.actions, b.pad, b.obs.proprio));
}

#[test]
fn unpredicted_draws_are_loaded_inline_and_still_equal() {
    let s = sets();
    let c = config();
    let mut mem = in_memory(&s, &c);
    let mut stream = streaming(&s, &c, LoaderOptions { workers: 2, prefetch_steps: 3 });
    // Announced with another batch size than drawn: nothing matches, every batch is loaded inline.
    stream.begin_step(&StepPlan { seed: 1, step: 0, batch_size: 4, cotrain: true, steps: 10 }).expect("plan");
    let (mut r1, mut r2) = (step_rng(2, 0), step_rng(2, 0));
    let a = mem.sample(Embodiment::Human, 3, &mut r1).expect("mem");
    let b = stream.sample(Embodiment::Human, 3, &mut r2).expect("stream");
    assert_eq!(bits(&a), bits(&b));
    assert_eq!(stream.stats().inline, 1);
}

#[test]
fn a_trainer_fed_by_the_stream_trains_exactly_as_in_memory() {
    let s = sets();
    let c = config();
    let t = TrainConfig { steps: 3, batch_size: 3, seed: 5, ..TrainConfig::default() };
    let stats = PolicyStats::identity(&c);
    let mut a = Trainer::new(c.clone(), t.clone(), stats.clone(), &dev()).expect("trainer");
    let mut b = Trainer::new(c.clone(), t, stats, &dev()).expect("trainer");
    let mut mem = in_memory(&s, &c);
    let mut stream = streaming(&s, &c, LoaderOptions { workers: 2, prefetch_steps: 2 });
    for _ in 0..3 {
        let la = a.step(&mut mem).expect("mem step");
        let lb = b.step(&mut stream).expect("stream step");
        assert_eq!(la, lb);
    }
    assert_eq!(stream.stats().prefetched, 6);
}

#[test]
fn a_corrupt_image_is_a_typed_error_naming_file_and_row_and_the_workers_stop() {
    let dir = tempfile::tempdir().expect("tmp");
    let root = dir.path().join("bad");
    write_set(&root, 2, 16, None, 1, Some(40));
    let c = config();
    let data = StreamData::open(&root, Embodiment::Human, &human_source(), &c).expect("opening reads no image");
    let i = data.sample_of_row(40).expect("kept");
    let err = data.batch(&[0, i]).expect_err("row 40 does not decode");
    let msg = err.to_string();
    assert!(matches!(err, trihands_policy::PolicyError::Dataset(_)), "{msg}");
    assert!(msg.contains("file-000.parquet row 40"), "{msg}");
    assert!(data.batch(&[0, 1]).is_ok());
    // Through the workers: every human sample of an all-bad set fails; the error reaches the caller.
    let all_bad = dir.path().join("all_bad");
    write_set(&all_bad, 1, 16, None, 2, None);
    let mut set = TrainSet::open(&all_bad).expect("open");
    if let Some(Column::Image(cells)) = set.dataset.frames.columns.get_mut(EGO) {
        cells.iter_mut().for_each(|c| c.bytes = vec![0x89, b'P', b'N', b'G']);
    }
    let worse = dir.path().join("worse");
    set.write(&worse).expect("write");
    let h = StreamData::open(&worse, Embodiment::Human, &human_source(), &c).expect("open");
    let r = StreamData::open(&root, Embodiment::Robot, &human_source(), &c).expect("open");
    let mut src = StreamingSource::new(Some(h), r, None, LoaderOptions { workers: 2, prefetch_steps: 4 }).expect("src");
    src.begin_step(&StepPlan { seed: 0, step: 0, batch_size: 2, cotrain: true, steps: 100 }).expect("plan");
    let mut rng = step_rng(0, 0);
    let _ = src.sample(Embodiment::Robot, 2, &mut rng);
    let err = src.sample(Embodiment::Human, 2, &mut rng).expect_err("bad images");
    assert!(err.to_string().contains("worse/data/chunk-000/file-000.parquet row"), "{err}");
    assert_eq!(src.stats().prefetched, 2);
    // Dropping it with jobs still queued returns (workers joined, no hang).
    drop(src);
}

#[test]
fn dropping_the_source_with_a_full_queue_joins_its_workers() {
    let s = sets();
    let c = config();
    for _ in 0..3 {
        let mut src = streaming(&s, &c, LoaderOptions { workers: 3, prefetch_steps: 8 });
        src.begin_step(&StepPlan { seed: 4, step: 0, batch_size: 8, cotrain: true, steps: 1000 }).expect("plan");
        let mut rng = step_rng(4, 0);
        src.sample(Embodiment::Robot, 8, &mut rng).expect("first batch");
        drop(src);
    }
    assert!(
        StreamingSource::new(None, streaming_robot(&s, &c), None, LoaderOptions { workers: 1, prefetch_steps: 0 })
            .is_err()
    );
}

fn streaming_robot(s: &Sets, c: &PolicyConfig) -> StreamData {
    StreamData::open(&s.robot, Embodiment::Robot, &robot_source(), c).expect("robot")
}

#[test]
fn streamed_data_checks_the_set_like_the_in_memory_loader() {
    let s = sets();
    let c = config();
    let mut small = c.clone();
    small.human.action_dim = 4;
    assert!(StreamData::open(&s.human, Embodiment::Human, &human_source(), &small).is_err());
    let nowrist = SourceConfig { wrist_key: Some(WRIST.into()), ..human_source() };
    let err = StreamData::open(&s.human, Embodiment::Human, &nowrist, &c).expect_err("no wrist column");
    assert!(err.to_string().contains(WRIST), "{err}");
    let h = StreamData::open(&s.human, Embodiment::Human, &human_source(), &c).expect("open");
    let mem =
        EmbodimentData::from_trainset(&TrainSet::open(&s.human).expect("open"), Embodiment::Human, &human_source(), &c)
            .expect("mem");
    assert_eq!((h.len(), h.rows.clone(), h.dropped), (mem.len, mem.rows.clone(), mem.dropped));
    let odd = h.filter_rows(|r| r % 2 == 1);
    let odd_mem = mem.filter_rows(|r| r % 2 == 1);
    assert_eq!(bits(&odd.batch(&[0, 2, 1]).expect("b")), bits(&odd_mem.batch(&[0, 2, 1]).expect("b")));
    assert!(h.batch(&[h.len()]).is_err());
}
