//! The real-data chain through the CLI, stage by stage, as a user types it, on the synthetic world written in
//! the real layouts (`trihands fixture`): a raw Ego-Exo4D take → `triangulate` → `mano fit` → `dataset
//! build-human` (ego video undistorted into the extent-matched pinhole), and a joint-space Piper dataset →
//! `dataset import-robot --joints-key`. With the `video` feature the ego video and the robot head camera are
//! mp4 and the human set stores its frames as a video feature; without it, PNG frame folders and image columns.
//!
//! [`training_sets`] runs the chain and returns the two training sets, for the steps that come after them.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use trihands_dataset::Grasp;
use trihands_dataset::action::{ActionSpace, RotationRepr};
use trihands_dataset::lerobot::{Column, LeRobotDataset};
use trihands_dataset::trainset::{TrainSet, keys};
use trihands_geometry::Pose;
use trihands_mano::take_fit::read_fit_parquet;
use trihands_triangulation::joints::Hand;
use trihands_triangulation::take_parquet::read_take_parquet;

const MODEL: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../fixtures/mano/synthetic_mano_right.npz");

/// The human set's image size and the robot camera it is matched to (the sim rig's 28° head camera).
const IMAGE_SIDE: u32 = 32;
const ROBOT_FOV_DEG: f64 = 28.0;

fn trihands(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_trihands")).args(args).output().expect("the trihands binary runs")
}

fn ok(args: &[&str]) -> String {
    let started = std::time::Instant::now();
    let out = trihands(args);
    assert!(out.status.success(), "{args:?} failed:\n{}", String::from_utf8_lossy(&out.stderr));
    eprintln!("{:.1} s: trihands {}", started.elapsed().as_secs_f64(), args[..2.min(args.len())].join(" "));
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

/// The two training sets the chain produced.
pub struct TrainingSets {
    /// The human training set (from the take).
    pub human: PathBuf,
    /// The robot training set (from the joint-space dataset).
    pub robot: PathBuf,
}

/// Every encoded pose decodes back to itself within 1e-9 (f64), and the stored f32 row is that encoding.
fn check_round_trip(space: &ActionSpace, pose: &Pose, stored: &[f32], what: &str) {
    let encoded = space.encode(pose, Grasp::NoOp);
    let (decoded, _) = space.decode(&encoded).unwrap();
    let dt = (decoded.translation.vector - pose.translation.vector).norm();
    let dr = decoded.rotation.angle_to(&pose.rotation);
    assert!(dt <= 1e-9 && dr <= 1e-9, "{what}: tool pose → action → pose differs by {dt} m, {dr} rad");
    for (k, (a, b)) in encoded.iter().zip(stored).enumerate().take(space.dim() - 1) {
        assert!((a - f64::from(*b)).abs() < 2e-6, "{what}: stored entry {k} is {b}, the pose encodes to {a}");
    }
}

fn f32_row<'a>(ds: &'a LeRobotDataset, key: &str, row: usize) -> &'a [f32] {
    match &ds.frames.columns[key] {
        Column::F32 { dim, values } => &values[row * dim..(row + 1) * dim],
        other => panic!("{key} is {other:?}"),
    }
}

/// Decoded frames of the set's ego images (video feature or image column).
fn ego_frames(set: &mut TrainSet, key: &str) -> Vec<image::RgbImage> {
    if set.dataset.feature(key).is_some_and(|f| f.dtype == "video") {
        set.dataset.decode_video_column(key, 1e-4).expect("the video feature decodes");
    }
    match &set.dataset.frames.columns[key] {
        Column::Image(cells) => cells
            .iter()
            .map(|c| trihands_dataset::image::decode_image(&c.bytes, &c.path).expect("the frame decodes"))
            .collect(),
        other => panic!("{key} is not an image column: {other:?}"),
    }
}

/// Runs the chain under `root` with its checks and returns the training sets.
pub fn training_sets(root: &Path) -> TrainingSets {
    let video = cfg!(feature = "video");
    let fx = root.join("fixture");
    let mut args = vec!["fixture", "--out", s(&fx), "--human-frames", "60", "--robot-episodes", "2"];
    if !video {
        args.push("--frames");
    }
    ok(&args);
    let layout: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(fx.join("real_layout.json")).unwrap()).unwrap();
    let frames = layout["human_frames"].as_u64().unwrap() as usize;
    assert_eq!(frames, 60);
    let take = fx.join("human_take");
    let ego = fx.join(layout["ego_video"].as_str().unwrap());
    assert_eq!(ego.is_file(), video, "{}", ego.display());

    // triangulate: one parquet, both hands' rows, the right hand triangulated in most frames.
    let tri_dir = root.join("tri");
    ok(&["triangulate", s(&take), "--out", s(&tri_dir)]);
    let tri = std::fs::read_dir(&tri_dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.extension().is_some_and(|e| e == "parquet"))
        .expect("a triangulation parquet");
    let rows = read_take_parquet(&tri).unwrap();
    let right: Vec<_> = rows.iter().filter(|r| r.hand == Hand::Right).collect();
    assert_eq!(right.len(), frames, "one right-hand row per take frame");
    let triangulated = right.iter().filter(|r| r.num_joints() == 21).count();
    assert!(triangulated >= frames * 9 / 10, "{triangulated} of {frames} right-hand frames fully triangulated");

    // mano fit: one row per triangulated row, valid where triangulated, tool poses in the ego camera.
    let fit = root.join("fit.parquet");
    ok(&["mano", "fit", s(&tri), "--model", MODEL, "--left-model", MODEL, "--out", s(&fit)]);
    let (fit_rows, frame) = read_fit_parquet(&fit).unwrap();
    assert_eq!((fit_rows.len(), frame.as_str()), (rows.len(), "ego_camera"));
    let tools: Vec<(u64, Pose)> =
        fit_rows.iter().filter(|r| r.hand == Hand::Right).filter_map(|r| r.tool.map(|t| (r.frame, t))).collect();
    assert!(tools.len() >= triangulated, "{} fitted of {triangulated}", tools.len());

    // build-human: a config with the sim robot camera, the policy's 32², short episodes allowed.
    let config = root.join("human.json");
    let images = if video { "video" } else { "png" };
    std::fs::write(
        &config,
        serde_json::json!({
            "image_width": IMAGE_SIDE, "image_height": IMAGE_SIDE, "min_episode_frames": 10, "task": "pick up the cube",
            "robot_camera": {"field_of_view": {"horizontal_deg": ROBOT_FOV_DEG, "vertical_deg": ROBOT_FOV_DEG}},
        })
        .to_string(),
    )
    .unwrap();
    let printed = ok(&["dataset", "build-human", "--print-config", "--config", s(&config)]);
    assert!(printed.contains("\"image_width\": 32") && printed.contains("interpolation"), "{printed}");
    let human = root.join("human_set");
    let ego_flag = if video { "--ego-video" } else { "--ego-frames" };
    let text = ok(&[
        "dataset",
        "build-human",
        "--poses",
        s(&fit),
        "--take",
        s(&take),
        ego_flag,
        s(&ego),
        "--joints",
        s(&tri),
        "--images",
        images,
        "--config",
        s(&config),
        "--out",
        s(&human),
    ]);
    assert!(text.contains("z_human"), "{text}");
    if !video {
        // A missing frame is an error naming the file and the frame; nothing is written.
        let frames_copy = root.join("frames_copy");
        std::fs::create_dir_all(&frames_copy).unwrap();
        for entry in std::fs::read_dir(&ego).unwrap() {
            let p = entry.unwrap().path();
            std::fs::copy(&p, frames_copy.join(p.file_name().unwrap())).unwrap();
        }
        std::fs::remove_file(frames_copy.join("frame_000030.png")).unwrap();
        let broken = root.join("broken_set");
        let out = trihands(&[
            "dataset",
            "build-human",
            "--poses",
            s(&fit),
            "--take",
            s(&take),
            "--ego-frames",
            s(&frames_copy),
            "--config",
            s(&config),
            "--out",
            s(&broken),
        ]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && err.contains("frame_000030.png") && err.contains("frame 30"), "{err}");
        assert!(!broken.exists());
    }
    let mut set = TrainSet::open(&human).unwrap();
    assert!(!set.is_empty());
    let episode_frames: usize = set.dataset.episodes.iter().map(|e| e.length).sum();
    assert_eq!(episode_frames, set.len(), "pad mode keeps every frame as a sample");
    assert!(set.len() >= tools.len() * 8 / 10, "{} samples of {} fitted frames", set.len(), tools.len());
    let alignment = &set.meta.source["scale_alignment"];
    let z_h = alignment["z_human_m"].as_f64().unwrap();
    let z_r = alignment["z_robot_m"].as_f64().unwrap();
    assert_eq!(alignment["depth_source"], "wrist");
    // The sim's head looks down at the workspace from about 0.6 m; the wrist is 0.3–0.9 m away.
    assert!((0.3..0.9).contains(&z_h), "z_human {z_h}");
    assert!((z_r - z_h * alignment["depth_scale"].as_f64().unwrap()).abs() < 1e-12 && (z_r - z_h).abs() < 1e-9);
    // Images: one 32² extent-matched frame per sample, not black.
    let key = "observation.images.ego";
    assert_eq!(set.dataset.feature(key).map(|f| f.dtype.as_str()), Some(if video { "video" } else { "image" }));
    let imgs = ego_frames(&mut set, key);
    assert_eq!(imgs.len(), set.len());
    assert!(imgs.iter().all(|i| i.dimensions() == (IMAGE_SIDE, IMAGE_SIDE)));
    assert!(imgs.iter().all(|i| i.as_raw().iter().any(|&v| v > 30)), "an image is black");
    // Tool pose → action → decoded pose: every sample's state is a fitted tool pose, its first action the same.
    let space = ActionSpace { rotation: RotationRepr::SixD };
    assert_eq!(set.meta.config.space, space);
    for i in 0..set.len() {
        let state = f32_row(&set.dataset, keys::STATE, i);
        let action = f32_row(&set.dataset, keys::ACTION, i);
        let (_, pose) = tools
            .iter()
            .min_by(|a, b| {
                let d = |p: &Pose| {
                    (p.translation.vector.map(|v| v as f32) - nalgebra::Vector3::new(state[0], state[1], state[2]))
                        .norm()
                };
                d(&a.1).total_cmp(&d(&b.1))
            })
            .unwrap();
        check_round_trip(&space, pose, state, &format!("human sample {i} state"));
        check_round_trip(&space, pose, action, &format!("human sample {i} action"));
    }

    // import-robot: joint space → camera-frame TCP by FK, the head camera carried (decoded from mp4).
    let robot = root.join("robot_set");
    let src = fx.join(layout["robot"].as_str().unwrap());
    let bfc = fx.join(layout["base_from_camera"].as_str().unwrap());
    let source = LeRobotDataset::open(&src).unwrap();
    let head = "observation.images.head";
    assert_eq!(source.feature(head).map(|f| f.dtype.as_str()), Some(if video { "video" } else { "image" }));
    ok(&[
        "dataset",
        "import-robot",
        "--input",
        s(&src),
        "--out",
        s(&robot),
        "--joints-key",
        "action",
        "--joint-state-key",
        "observation.state",
        "--base-from-camera",
        s(&bfc),
        "--zero",
        "v1-6-3",
        "--carry",
        head,
    ]);
    let mut robot_set = TrainSet::open(&robot).unwrap();
    assert_eq!(robot_set.len(), layout["robot_frames"].as_u64().unwrap() as usize);
    assert_eq!(robot_set.dataset.episodes.len(), 2);
    let heads = ego_frames(&mut robot_set, head);
    assert_eq!(heads.len(), robot_set.len());
    let model = trihands_robot::ArmModel::piper(trihands_robot::ZeroConvention::V1_6_3)
        .unwrap()
        .with_flange_from_tcp(Pose::translation(0.0, 0.0, trihands_robot::kinematics::DEFAULT_TCP_OFFSET_M));
    let base_from_camera: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&bfc).unwrap()).unwrap();
    let t: Vec<f64> = serde_json::from_value(base_from_camera["translation"].clone()).unwrap();
    let q: Vec<f64> = serde_json::from_value(base_from_camera["rotation_xyzw"].clone()).unwrap();
    let camera_from_base = Pose::from_parts(
        nalgebra::Translation3::new(t[0], t[1], t[2]),
        nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q[3], q[0], q[1], q[2])),
    )
    .inverse();
    for i in 0..robot_set.len() {
        let joints = f32_row(&source, "observation.state", i);
        let q: [f64; 6] = std::array::from_fn(|k| f64::from(joints[k]));
        let pose = camera_from_base * model.base_from_tcp(&q);
        check_round_trip(
            &space,
            &pose,
            f32_row(&robot_set.dataset, keys::STATE, i),
            &format!("robot sample {i} state"),
        );
    }
    TrainingSets { human, robot }
}

#[test]
fn the_real_layout_runs_through_every_real_data_stage() {
    let root = tempfile::tempdir().expect("tmp");
    let started = std::time::Instant::now();
    let sets = training_sets(root.path());
    eprintln!("chain: {:.1} s", started.elapsed().as_secs_f64());
    for p in [&sets.human, &sets.robot] {
        assert!(TrainSet::open(p).is_ok(), "{}", p.display());
    }

    // policy train: both sets, from a config file (every other robot episode held out to select `best/`).
    let config = root.path().join("train.json");
    std::fs::write(&config, r#"{"validation": {"every_nth_episode": 2, "every_steps": 3}, "checkpoint_every": 3}"#)
        .unwrap();
    let printed = ok(&["policy", "train", "--config", s(&config), "--print-config", "toml"]);
    assert!(printed.contains("every_nth_episode = 2") && printed.contains("[train]"), "{printed}");
    let run = root.path().join("run");
    let (robot, human) = (s(&sets.robot), s(&sets.human));
    let args = ["policy", "train", "--config", s(&config), "--robot", robot, "--human", human, "--out", s(&run)];
    let said = ok(&[&args[..], &["--steps", "6", "--batch", "4"]].concat());
    assert!(said.contains("best/ holds step"), "{said}");
    let run_file: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("trihands_run.json")).unwrap()).unwrap();
    assert_eq!(run_file["format"], "trihands-train-run");
    let (best_step, best_loss) = (run_file["best"][0].as_u64().unwrap(), run_file["best"][1].as_f64().unwrap());
    assert!([3, 6].contains(&best_step) && best_loss.is_finite(), "{run_file}");
    let validation = std::fs::read_to_string(run.join("validation.csv")).unwrap();
    assert_eq!(validation.lines().count(), 3, "a header and steps 3 and 6:\n{validation}");
    for f in ["last/trihands_checkpoint.json", "best/training_data.json", "loss.csv", "loss.png"] {
        assert!(run.join(f).is_file(), "{f}");
    }
    // A second run into it is refused; --resume of a finished run has nothing left to do.
    let refused = String::from_utf8_lossy(&trihands(&[&args[..], &["--steps", "6"]].concat()).stderr).into_owned();
    assert!(refused.contains("already holds a training run"), "{refused}");
    ok(&[&args[..], &["--resume"]].concat());

    // policy act: the robot set's first frame as the observation → one chunk in robot units.
    let mut robot_set = TrainSet::open(&sets.robot).unwrap();
    let head = ego_frames(&mut robot_set, "observation.images.head");
    let obs_dir = root.path().join("obs");
    std::fs::create_dir_all(&obs_dir).unwrap();
    head[0].save(obs_dir.join("ego.png")).unwrap();
    let state = f32_row(&robot_set.dataset, keys::STATE, 0);
    let space = ActionSpace { rotation: RotationRepr::SixD };
    let v: Vec<f64> = state.iter().map(|&x| f64::from(x)).collect();
    let (tcp, _) = space.decode(&v).unwrap();
    let (t, q) = (tcp.translation.vector, tcp.rotation.coords);
    let obs = obs_dir.join("obs.json");
    std::fs::write(
        &obs,
        serde_json::json!({"ego_image": "ego.png",
            "camera_from_tcp": {"translation": [t.x, t.y, t.z], "rotation_xyzw": [q.x, q.y, q.z, q.w]}})
        .to_string(),
    )
    .unwrap();
    let chunk_path = root.path().join("chunk.json");
    ok(&["policy", "act", "--checkpoint", s(&run), "--observation", s(&obs), "--chunk-out", s(&chunk_path)]);
    let chunk: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&chunk_path).unwrap()).unwrap();
    let steps = chunk["steps"].as_array().unwrap();
    assert_eq!(steps.len(), 30);
    assert_eq!(steps.iter().filter(|s| s["executed"] == true).count(), 25, "the demo preset executes 25");
    for step in steps {
        let p: Vec<f64> = serde_json::from_value(step["camera_from_tcp"]["translation"].clone()).unwrap();
        assert!(p.iter().all(|x| x.is_finite()) && (p[2] - t.z).abs() < 2.0, "{step}");
        assert!(["open", "close", "noop"].contains(&step["grasp"].as_str().unwrap()));
    }
}
