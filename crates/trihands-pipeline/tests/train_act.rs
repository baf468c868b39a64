//! The train and act stages on small training sets written to disk: the run folder, checkpoint selection,
//! resume, and chunks decoded into robot units through the same path the policy is trained on.

use std::path::{Path, PathBuf};

use image::{Rgb, RgbImage};
use nalgebra::{Translation3, UnitQuaternion};
use trihands_dataset::action::{ActionSpace, RotationRepr};
use trihands_dataset::image::encode_png;
use trihands_dataset::lerobot::ImageCell;
use trihands_dataset::trainset::build_human;
use trihands_dataset::{BuildConfig, HumanEpisode, OutlierMode, TrainSet};
use trihands_geometry::Pose;
use trihands_pipeline::act::{ActConfig, Actor, RobotFrame, act_on_file, decode_chunk};
use trihands_pipeline::train::{BEST_DIR, Existing, HUMAN_EGO_KEY, LAST_DIR, RUN_FILE, TrainStageConfig, train};
use trihands_policy::data::{EmbodimentData, SourceConfig};
use trihands_policy::{Embodiment, Policy};

/// A training set of `episodes` episodes of 40 frames: the tool circles under a still camera; each frame's
/// 32² image shows a square at the tool's position.
fn write_set(dir: &Path, episodes: usize, seed: u64) -> PathBuf {
    let eps: Vec<HumanEpisode> = (0..episodes)
        .map(|e| {
            let n = 40;
            let phase = e as f64 * 0.7 + seed as f64;
            let poses: Vec<Pose> = (0..n)
                .map(|t| {
                    let a = phase + t as f64 * 0.05;
                    Pose::from_parts(
                        Translation3::new(0.05 * a.cos(), 0.04 * a.sin(), 0.4 + 0.01 * (t as f64 / 10.0)),
                        UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.1 * a.sin(), a),
                    )
                })
                .collect();
            let images = poses
                .iter()
                .map(|p| {
                    let mut img = RgbImage::from_pixel(32, 32, Rgb([40, 40, 40]));
                    let cx = (16.0 + 200.0 * p.translation.x) as i64;
                    let cy = (16.0 + 200.0 * p.translation.y) as i64;
                    for y in (cy - 2).max(0)..(cy + 2).min(32) {
                        for x in (cx - 2).max(0)..(cx + 2).min(32) {
                            img.put_pixel(x as u32, y as u32, Rgb([230, 60, 30]));
                        }
                    }
                    ImageCell { bytes: encode_png(&img).unwrap(), path: String::new() }
                })
                .collect();
            HumanEpisode {
                task: "circle".into(),
                camera_from_tool: poses,
                world_from_camera: vec![Pose::identity(); n],
                images: Some(images),
            }
        })
        .collect();
    // Drop mode: the kept samples lie inside the percentile range, so normalising clips nothing and the
    // decoded chunks must equal the stored actions exactly (up to f32).
    let cfg = BuildConfig {
        space: ActionSpace { rotation: RotationRepr::SixD },
        outliers: OutlierMode::Drop,
        ..BuildConfig::default()
    };
    let set = build_human(&eps, 30, &cfg, serde_json::json!({"source": "pipeline test"})).unwrap();
    let path = dir.join(format!("set-{seed}"));
    set.write(&path).unwrap();
    path
}

/// Columns of the test sets when they stand in for robot data (no wrist camera, no gripper column).
fn plain_source() -> SourceConfig {
    SourceConfig { ego_key: HUMAN_EGO_KEY.into(), wrist_key: None, gripper_key: None, relative_positions: true }
}

fn config(robot: Vec<PathBuf>, human: Vec<PathBuf>, steps: usize) -> TrainStageConfig {
    let mut c = TrainStageConfig { robot, human, robot_source: plain_source(), ..TrainStageConfig::default() };
    c.train.steps = steps;
    c.train.warmup_steps = 1;
    c.train.batch_size = 4;
    c.validation.every_nth_episode = 3;
    c.validation.every_steps = 2;
    c.checkpoint_every = 2;
    c
}

#[test]
fn a_run_selects_resumes_and_decodes_chunks_in_robot_units() {
    let tmp = tempfile::tempdir().unwrap();
    let robot = write_set(tmp.path(), 6, 1);
    let human = write_set(tmp.path(), 3, 2);
    let out = tmp.path().join("run");
    let cfg = config(vec![robot.clone()], vec![human.clone()], 4);

    let mut seen = Vec::new();
    let report = train(&cfg, &out, Existing::Refuse, &mut |p| seen.push((p.step, p.validation.is_some()))).unwrap();
    assert_eq!(seen.iter().map(|s| s.0).collect::<Vec<_>>(), vec![1, 2, 3, 4]);
    assert_eq!(seen.iter().filter(|s| s.1).count(), 2, "validated at steps 2 and 4");
    assert!(report.samples.0 > 0 && report.samples.1 > 0 && report.validation_samples > 0);
    assert!(report.best.1.is_finite() && [2, 4].contains(&report.best.0));
    for f in [RUN_FILE, LAST_DIR, BEST_DIR, "loss.csv", "validation.csv"] {
        assert!(out.join(f).exists(), "{f} missing");
    }

    // A second run into the same folder is refused; resuming continues from `last/` to the new step count
    // saved... the saved config's steps: resume does not retrain what is done.
    let err = train(&cfg, &out, Existing::Refuse, &mut |_| {}).unwrap_err().to_string();
    assert!(err.contains("already holds a training run"), "{err}");
    let mut resumed = Vec::new();
    train(&cfg, &out, Existing::Resume, &mut |p| resumed.push(p.step)).unwrap();
    assert!(resumed.is_empty(), "a finished run has nothing left to do: {resumed:?}");
    let err = train(&cfg, &tmp.path().join("nothing"), Existing::Resume, &mut |_| {}).unwrap_err().to_string();
    assert!(err.contains("no run to resume"), "{err}");

    // The checkpoint carries both sets' columns and normalisers.
    let policy = Policy::load(&out.join(BEST_DIR), &trihands_policy::device::parse_device("flex").unwrap()).unwrap();
    let data = policy.data.clone().expect("training data in the checkpoint");
    assert_eq!((data.robot.len(), data.human.len()), (1, 1));
    assert_eq!(data.robot[0].samples, report.samples.0);

    // Oracle through the decoding path: a stored training chunk, normalised exactly as the policy trains on
    // it, decodes back to the set's raw camera-frame actions.
    let set = TrainSet::open(&robot).unwrap();
    let all = EmbodimentData::from_trainset(&set, Embodiment::Robot, &plain_source(), policy.config()).unwrap();
    let space = set.meta.config.space;
    let mut worst = 0.0f64;
    for i in (0..all.len).step_by(7) {
        let (chunk, pad, proprio) = all.sample(i).unwrap();
        let steps = decode_chunk(&data.robot[0], chunk, proprio).unwrap();
        let row = all.rows[i];
        let (raw, _) = set.chunk(row).unwrap();
        for (k, (step, real)) in steps.iter().zip(pad).enumerate() {
            if *real == 0.0 {
                continue;
            }
            let v: Vec<f64> = raw[k * space.dim()..(k + 1) * space.dim()].iter().map(|&x| f64::from(x)).collect();
            let (pose, _) = space.decode(&v).unwrap();
            worst = worst.max((step.camera_from_tcp.to_homogeneous() - pose.to_homogeneous()).amax());
        }
    }
    assert!(worst < 1e-5, "decoded chunks differ from the stored actions by {worst}");

    // `act` on an observation file: one chunk of the policy's horizon, the configured steps marked executed.
    let obs_dir = tmp.path().join("obs");
    std::fs::create_dir_all(&obs_dir).unwrap();
    RgbImage::from_pixel(32, 32, Rgb([40, 40, 40])).save(obs_dir.join("ego.png")).unwrap();
    let obs = obs_dir.join("obs.json");
    std::fs::write(
        &obs,
        r#"{"ego_image": "ego.png", "camera_from_tcp": {"translation": [0.02, 0.0, 0.41], "rotation_xyzw": [1.0, 0.0, 0.0, 0.0]}}"#,
    )
    .unwrap();
    let chunk = act_on_file(&out, &obs, &ActConfig::default()).unwrap();
    assert_eq!(chunk.steps.len(), policy.config().horizon);
    assert_eq!(chunk.steps.iter().filter(|s| s.executed).count(), policy.config().execute);
    for s in &chunk.steps {
        let p = s.camera_from_tcp.pose().unwrap();
        assert!(p.translation.vector.norm() < 5.0, "a decoded step far outside the data: {p:?}");
    }
    // Zero noise is deterministic.
    let zero = ActConfig { zero_noise: true, ..ActConfig::default() };
    assert_eq!(act_on_file(&out, &obs, &zero).unwrap(), act_on_file(&out, &obs, &zero).unwrap());

    // Wrong image sizes and a missing robot set are clear errors.
    let mut actor = Actor::load(&out, ActConfig::default()).unwrap();
    let frame = RobotFrame {
        ego: RgbImage::new(64, 48),
        wrist: None,
        camera_from_tcp: Pose::identity(),
        gripper_fraction: None,
    };
    let err = actor.act(&frame).unwrap_err().to_string();
    assert!(err.contains("64×48") && err.contains("32²"), "{err}");
    let err = Actor::load(&out, ActConfig { robot_set: 3, ..ActConfig::default() }).err().unwrap().to_string();
    assert!(err.contains("no set 3"), "{err}");
}

#[test]
fn bad_configs_and_foreign_folders_are_refused_before_training() {
    let tmp = tempfile::tempdir().unwrap();
    let none = config(Vec::new(), Vec::new(), 2);
    let err = train(&none, &tmp.path().join("a"), Existing::Refuse, &mut |_| {}).unwrap_err().to_string();
    assert!(err.contains("no robot training set"), "{err}");
    let no_human = config(vec![tmp.path().join("r")], Vec::new(), 2);
    let err = train(&no_human, &tmp.path().join("a"), Existing::Refuse, &mut |_| {}).unwrap_err().to_string();
    assert!(err.contains("human training set"), "{err}");

    // A folder with someone else's files is never touched, even with Replace.
    let foreign = tmp.path().join("foreign");
    std::fs::create_dir_all(&foreign).unwrap();
    std::fs::write(foreign.join("notes.txt"), "mine").unwrap();
    let robot = write_set(tmp.path(), 3, 5);
    let mut robot_only = config(vec![robot], Vec::new(), 2);
    robot_only.train.cotrain = false;
    for existing in [Existing::Refuse, Existing::Replace] {
        let err = train(&robot_only, &foreign, existing, &mut |_| {}).unwrap_err().to_string();
        assert!(err.contains("not a trihands training run"), "{err}");
    }
    assert_eq!(std::fs::read_to_string(foreign.join("notes.txt")).unwrap(), "mine");

    // A missing training set names its path.
    let missing = config(vec![tmp.path().join("no-such-set")], Vec::new(), 2);
    let err = train(
        &TrainStageConfig {
            train: trihands_policy::TrainConfig { cotrain: false, ..missing.train.clone() },
            ..missing
        },
        &tmp.path().join("b"),
        Existing::Refuse,
        &mut |_| {},
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("no-such-set"), "{err}");
}

#[test]
fn every_default_is_written_out_and_read_back() {
    use trihands_pipeline::config::{ConfigFormat, parse, render};
    let c = TrainStageConfig::default();
    for format in [ConfigFormat::Json, ConfigFormat::Toml] {
        let text = render(&c, format).unwrap();
        let back: TrainStageConfig = parse(&text, format).unwrap();
        assert_eq!(back, c, "{format:?}");
    }
    let partial: TrainStageConfig = parse(r#"{"train": {"steps": 7}}"#, ConfigFormat::Json).unwrap();
    assert_eq!(partial.train.steps, 7);
    assert_eq!(partial.train.batch_size, c.train.batch_size);
    let err = parse::<TrainStageConfig>(r#"{"trian": {}}"#, ConfigFormat::Json).unwrap_err();
    assert!(err.contains("unknown field `trian`"), "{err}");
}

#[test]
fn the_streaming_loader_trains_the_same_run_as_the_in_memory_one() {
    let tmp = tempfile::tempdir().unwrap();
    let robot = write_set(tmp.path(), 6, 3);
    let human = write_set(tmp.path(), 3, 4);
    let memory = config(vec![robot.clone()], vec![human.clone()], 3);
    let mut streamed = memory.clone();
    streamed.loader.streaming = true;
    let a = train(&memory, &tmp.path().join("memory"), Existing::Refuse, &mut |_| {}).unwrap();
    let b = train(&streamed, &tmp.path().join("streamed"), Existing::Refuse, &mut |_| {}).unwrap();
    assert_eq!(a.history, b.history, "same draws, same batches, same steps");
    assert_eq!((a.samples, a.validation_samples, a.best), (b.samples, b.validation_samples, b.best));

    // Streaming takes one set per embodiment.
    let mut two = streamed.clone();
    two.robot.push(robot);
    let err = train(&two, &tmp.path().join("two"), Existing::Refuse, &mut |_| {}).unwrap_err().to_string();
    assert!(err.contains("one training set per embodiment"), "{err}");
}

#[test]
fn a_data_parallel_run_trains_the_one_device_run_and_refuses_unequal_shares() {
    let tmp = tempfile::tempdir().unwrap();
    let robot = write_set(tmp.path(), 6, 7);
    let human = write_set(tmp.path(), 3, 8);
    let one = config(vec![robot], vec![human], 3);
    let mut two = one.clone();
    two.data_parallel = vec!["flex".into(), "flex".into()];
    let a = train(&one, &tmp.path().join("one"), Existing::Refuse, &mut |_| {}).unwrap();
    let b = train(&two, &tmp.path().join("two"), Existing::Refuse, &mut |_| {}).unwrap();
    assert_eq!(a.history.len(), b.history.len());
    // The same function of the same draws; only the f32 summation order differs between the shares.
    for (x, y) in a.history.iter().zip(&b.history) {
        assert!(
            (x.total - y.total).abs() <= 1e-5 * x.total.abs().max(1.0),
            "step {}: {} vs {}",
            x.step,
            x.total,
            y.total
        );
        assert!((x.grad_norm - y.grad_norm).abs() <= 1e-4 * x.grad_norm.max(1e-6), "step {}", x.step);
    }
    // The saved config keeps the devices, so a resumed run splits its batches the same way.
    let saved = std::fs::read_to_string(tmp.path().join("two").join(RUN_FILE)).unwrap();
    assert!(saved.contains("data_parallel"), "{saved}");

    let mut three = one.clone();
    three.data_parallel = vec!["flex".into(); 3];
    let err = train(&three, &tmp.path().join("three"), Existing::Refuse, &mut |_| {}).unwrap_err().to_string();
    assert!(err.contains("not a multiple of the 3 data-parallel devices"), "{err}");
    let mut unknown = one;
    unknown.data_parallel = vec!["flex".into(), "tpu".into()];
    let err = train(&unknown, &tmp.path().join("unknown"), Existing::Refuse, &mut |_| {}).unwrap_err().to_string();
    assert!(err.contains("tpu"), "{err}");
}
