//! The real-data stages through the CLI, as a user types them: `triangulate` → per-take parquet →
//! `mano fit` reading that parquet (both hands, every row kept, invalid rows marked), and `dataset import-robot`
//! on a joint-space Piper dataset.

use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use trihands_mano::take_fit::read_fit_parquet;
use trihands_mano::tool::{mano_to_tcp_for, tcp_pose};
use trihands_mano::{IkTarget, KeypointOrder, LoadOptions, ManoModel, Side};
use trihands_triangulation::joints::Hand;
use trihands_triangulation::take_parquet::read_take_parquet;

const MODEL: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../fixtures/mano/synthetic_mano_right.npz");

fn trihands(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_trihands")).args(args).output().expect("the trihands binary runs")
}

fn ok(args: &[&str]) -> String {
    let out = trihands(args);
    assert!(out.status.success(), "{args:?} failed:\n{}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn failure(args: &[&str]) -> String {
    let out = trihands(args);
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(!out.status.success(), "{args:?} should fail:\n{text}");
    assert!(!text.contains("panicked"), "{args:?} panicked:\n{text}");
    text
}

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

/// Frames from which the ego camera saw nothing: the triangulation drops them (the ego camera is required, and
/// gaps at the end of a take are not filled).
const EGO_LOST_FROM: u64 = 20;

/// A synthetic take (noisy keypoints with outliers; the ego detections of its last frames removed) triangulated by
/// the CLI.
fn triangulated(root: &Path) -> PathBuf {
    let take = root.join("take");
    ok(&["triangulate", "--make-synthetic", s(&take), "--synthetic-frames", "24"]);
    let lines = fs::read_to_string(take.join("keypoints.jsonl")).unwrap();
    let kept: Vec<&str> = lines
        .lines()
        .filter(|l| {
            let v: serde_json::Value = serde_json::from_str(l).unwrap();
            !(v["camera"] == "aria01" && v["frame"].as_u64().unwrap() >= EGO_LOST_FROM)
        })
        .collect();
    assert!(kept.len() < lines.lines().count());
    fs::write(take.join("keypoints.jsonl"), kept.join("\n") + "\n").unwrap();
    let out = root.join("tri");
    ok(&["triangulate", s(&take), "--out", s(&out)]);
    let parquets: Vec<PathBuf> = fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "parquet"))
        .collect();
    assert_eq!(parquets.len(), 1, "{parquets:?}");
    parquets[0].clone()
}

#[test]
fn mano_fit_reads_the_triangulation_parquet_and_keeps_every_row() {
    let root = tempfile::tempdir().expect("tmp");
    let take = triangulated(root.path());
    let input = read_take_parquet(&take).expect("the take parquet reads");
    let fit_path = root.path().join("fit/take.fit.parquet");
    let text = ok(&["mano", "fit", s(&take), "--model", MODEL, "--left-model", MODEL, "--out", s(&fit_path)]);
    assert!(text.contains("hand-frames fitted"), "{text}");
    let (rows, frame) = read_fit_parquet(&fit_path).expect("the fit reads");
    assert_eq!(frame, "ego_camera");

    // One output row per input row, same order; valid exactly where the triangulation kept ≥ 6 joints.
    assert_eq!(rows.len(), input.len());
    let right = ManoModel::load(MODEL).unwrap();
    let left = ManoModel::load_with(MODEL, LoadOptions { side: Some(Side::Left), ..LoadOptions::default() }).unwrap();
    let (mut valid, mut invalid, mut errors) = ([0; 2], 0, Vec::new());
    for (r, f) in input.iter().zip(&rows) {
        assert_eq!((f.frame, f.hand, f.triangulation_status.as_str()), (r.frame, r.hand, r.status.as_str()));
        assert_eq!(usize::from(f.num_joints), r.num_joints());
        let expect_valid = r.has_joints() && r.num_joints() >= 6;
        assert_eq!(f.params.is_some(), expect_valid, "frame {} {:?}: {}", r.frame, r.hand, f.status);
        let Some(params) = &f.params else {
            assert!(f.fit_error_m.is_nan() && f.tool.is_none());
            assert_eq!(f.status, if r.has_joints() { "too_few_joints" } else { "not_triangulated" });
            invalid += 1;
            continue;
        };
        valid[r.hand.index()] += 1;
        assert_eq!(f.status, "fitted");
        // The stored fit error is the error of the stored parameters against the input's ego-frame joints, and
        // the tool pose is the stored parameters' tool frame.
        let model = if r.hand == Hand::Right { &right } else { &left };
        let target = IkTarget::from_points(&r.joints_ego, KeypointOrder::EgoExo4d);
        let kp = model.forward_keypoints(params).unwrap();
        let used: Vec<f64> =
            (0..21).filter(|&k| target.weights[k] > 0.0).map(|k| (kp[k] - target.keypoints[k]).norm()).collect();
        let recomputed = used.iter().sum::<f64>() / used.len() as f64;
        assert!((recomputed - f.fit_error_m).abs() < 1e-9, "{recomputed} vs {}", f.fit_error_m);
        let tool = tcp_pose(model, params, &mano_to_tcp_for(model.side)).unwrap();
        let t = f.tool.unwrap();
        assert!((tool.translation.vector - t.translation.vector).norm() < 1e-9);
        assert!(tool.rotation.angle_to(&t.rotation) < 1e-9);
        errors.push(f.fit_error_m);
    }
    assert!(valid[0] > 0 && valid[1] > 0, "valid {valid:?}");
    assert!(invalid >= 2 * (24 - EGO_LOST_FROM as usize), "invalid {invalid}");
    let mean_mm = errors.iter().sum::<f64>() / errors.len() as f64 * 1e3;
    let worst_mm = errors.iter().copied().fold(0.0, f64::max) * 1e3;
    eprintln!("mano fit of the triangulated take: mean {mean_mm:.2} mm, worst {worst_mm:.2} mm");
    assert!(mean_mm < FIT_MEAN_MM && worst_mm < FIT_WORST_MM, "mean {mean_mm} mm, worst {worst_mm} mm");

    // A re-run replaces the fit trihands wrote; nothing is left behind.
    ok(&["mano", "fit", s(&take), "--model", MODEL, "--left-model", MODEL, "--out", s(&fit_path)]);
    let leftovers: Vec<_> = fs::read_dir(fit_path.parent().unwrap())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('.'))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
    // --hands right keeps the left rows, marked not fitted.
    let right_only = root.path().join("right.parquet");
    ok(&["mano", "fit", s(&take), "--model", MODEL, "--hands", "right", "--out", s(&right_only)]);
    let (rows, _) = read_fit_parquet(&right_only).unwrap();
    assert_eq!(rows.len(), input.len());
    assert!(rows.iter().filter(|r| r.hand == Hand::Left).all(|r| r.params.is_none()));
    assert!(rows.iter().filter(|r| r.hand == Hand::Left && r.triangulation_status == "triangulated").count() > 0);
    assert!(
        rows.iter()
            .filter(|r| r.hand == Hand::Left && r.triangulation_status == "triangulated")
            .all(|r| r.status == "hand_not_fitted")
    );
}

/// Bounds of the fit error on the synthetic take: its skeleton is not a MANO hand, so the fit is not exact
/// (measured: mean 6.2 mm, worst 7.1 mm).
const FIT_MEAN_MM: f64 = 8.0;
const FIT_WORST_MM: f64 = 12.0;

#[test]
fn mano_fit_of_a_take_refuses_what_it_must_not_touch_and_names_corrupt_files() {
    let root = tempfile::tempdir().expect("tmp");
    let take = triangulated(root.path());
    // Left-hand frames without a left model: an error that says what to pass, nothing written.
    let out = root.path().join("fit.parquet");
    let text = failure(&["mano", "fit", s(&take), "--model", MODEL, "--out", s(&out)]);
    assert!(text.contains("--left-model") && text.contains("--hands right"), "{text}");
    assert!(!out.exists());
    // A file trihands did not write (here: another parquet, and a text file) is not replaced.
    for (name, bytes) in [("other.parquet", fs::read(&take).unwrap()), ("notes.parquet", b"mine".to_vec())] {
        let foreign = root.path().join(name);
        fs::write(&foreign, &bytes).unwrap();
        let text = failure(&["mano", "fit", s(&take), "--model", MODEL, "--hands", "right", "--out", s(&foreign)]);
        assert!(text.contains("refusing to write") && text.contains(name), "{text}");
        assert_eq!(fs::read(&foreign).unwrap(), bytes, "{name} is untouched");
    }
    // A corrupt take parquet: the error names the file.
    let broken = root.path().join("broken.parquet");
    let bytes = fs::read(&take).unwrap();
    fs::write(&broken, &bytes[..bytes.len() / 2]).unwrap();
    let text = failure(&["mano", "fit", s(&broken), "--model", MODEL, "--hands", "right", "--out", s(&out)]);
    assert!(text.contains("broken.parquet"), "{text}");
    assert!(!out.exists());
    // The options are documented.
    let help = ok(&["mano", "fit", "--help"]);
    for flag in ["--left-model", "--hands", "--frame", "--min-joints", "valid = false"] {
        assert!(help.contains(flag), "{flag} missing from --help:\n{help}");
    }
}

/// `dataset import-robot` on a joint-space Piper dataset (6 joints + gripper per frame, as lerobot's Piper
/// recorders write it) recorded by the simulator's scripted expert: forward kinematics with a
/// `base_from_camera` file gives the training set. (The 1e-9 m FK check is the unit test in
/// `cmd::joint_space`; this is the command a user types.)
#[test]
fn import_robot_turns_joint_space_recordings_into_camera_frame_tcp() {
    use std::collections::BTreeMap;
    use trihands_dataset::lerobot::{Column, DatasetBuilder, FeatureInfo, write_v30};
    use trihands_sim::motion::MotionStyle;
    use trihands_sim::robot::{EpisodeConfig, RigConfig, RobotRig, ScriptedExpert, run_episode};
    use trihands_sim::task::{EnvSpec, Split, TaskKind};

    let rig = RobotRig::new(&RigConfig::default()).unwrap();
    let spec = EnvSpec { task: TaskKind::ALL[0], split: Split::Train, seed: 5 };
    let config = EpisodeConfig::demonstration();
    let outcome = run_episode(&rig, spec, &mut ScriptedExpert::new(MotionStyle::robot_expert(), 30), &config).unwrap();
    let names: Vec<String> = (1..=6).map(|i| format!("joint_{i}.pos")).chain(["gripper.pos".to_string()]).collect();
    let feature = FeatureInfo::float32(&names);
    let features = vec![("action".to_string(), feature.clone()), ("observation.state".to_string(), feature)];
    let mut builder = DatasetBuilder::new(30, Some("piper"), features).unwrap();
    let row = |q: &[f64; 6], g: f64| q.iter().map(|&v| v as f32).chain([g as f32]).collect::<Vec<f32>>();
    let action = outcome.frames.iter().flat_map(|f| row(&f.action_joints, f.action_gripper_m)).collect();
    let state = outcome.frames.iter().flat_map(|f| row(&f.observation.joints, f.observation.gripper_m)).collect();
    let cols = BTreeMap::from([
        ("action".to_string(), Column::F32 { dim: 7, values: action }),
        ("observation.state".to_string(), Column::F32 { dim: 7, values: state }),
    ]);
    builder.add_episode("pick up the cube", outcome.frames.len(), cols).unwrap();
    let root = tempfile::tempdir().unwrap();
    let src = root.path().join("piper_joints");
    write_v30(&builder.finish(), &src, &[]).unwrap();
    let t = rig.world_from_ego.translation.vector;
    let q = rig.world_from_ego.rotation.coords;
    let bfc = root.path().join("base_from_camera.json");
    fs::write(
        &bfc,
        serde_json::json!({"translation": [t.x, t.y, t.z], "rotation_xyzw": [q.x, q.y, q.z, q.w]}).to_string(),
    )
    .unwrap();

    let out = root.path().join("robot_set");
    let joint_args = ["--joints-key", "action", "--joint-state-key", "observation.state", "--zero", "v1-6-3"];
    let mut args = vec!["dataset", "import-robot", "--input", s(&src), "--out", s(&out), "--base-from-camera", s(&bfc)];
    args.extend(joint_args);
    ok(&args);
    let set = trihands_dataset::trainset::TrainSet::open(&out).unwrap();
    assert!(!set.is_empty());
    assert_eq!(set.meta.source["pose_key"], "action.tcp");
    assert_eq!(set.meta.source["state_key"], "observation.state.tcp");
    // The pose-space fallback on the same dataset is refused: `action` holds 7 joint values, not a TCP pose.
    let text = failure(&["dataset", "import-robot", "--input", s(&src), "--out", s(&root.path().join("x"))]);
    assert!(text.contains("action") && text.contains("10"), "{text}");
    // --joints-key needs the camera's pose and the zero convention.
    let text = failure(&[
        "dataset",
        "import-robot",
        "--input",
        s(&src),
        "--out",
        s(&root.path().join("z")),
        "--joints-key",
        "action",
    ]);
    assert!(text.contains("--base-from-camera") && text.contains("--zero"), "{text}");
    let help = ok(&["dataset", "import-robot", "--help"]);
    assert!(help.contains("--joints-key") && help.contains("rotation_xyzw"), "{help}");
}

/// `mano fit --sequence` on the triangulated take: the same rows and columns as the per-frame fit, one β per
/// hand, stored errors that are the stored parameters' errors, and a smoother tool trajectory.
#[test]
fn mano_fit_sequence_shares_beta_and_smooths_the_tool_path() {
    let root = tempfile::tempdir().expect("tmp");
    let take = triangulated(root.path());
    let input = read_take_parquet(&take).expect("the take parquet reads");
    let per_frame = root.path().join("per_frame.parquet");
    let sequence = root.path().join("sequence.parquet");
    let both = ["--model", MODEL, "--left-model", MODEL, "--fit-shape"];
    ok(&[&["mano", "fit", s(&take)][..], &both, &["--out", s(&per_frame)]].concat());
    let text =
        ok(&[&["mano", "fit", s(&take)][..], &both, &["--sequence", "--smoothness", "100", "--out", s(&sequence)]]
            .concat());
    assert!(text.contains("hand-frames fitted"), "{text}");
    let (pf, _) = read_fit_parquet(&per_frame).unwrap();
    let (sq, frame) = read_fit_parquet(&sequence).unwrap();
    assert_eq!(frame, "ego_camera");
    assert_eq!(sq.len(), input.len());
    let right = ManoModel::load(MODEL).unwrap();
    let left = ManoModel::load_with(MODEL, LoadOptions { side: Some(Side::Left), ..LoadOptions::default() }).unwrap();
    let mut acceleration = [0.0; 2];
    for hand in Hand::BOTH {
        let model = if hand == Hand::Right { &right } else { &left };
        let rows: Vec<(usize, _)> =
            sq.iter().enumerate().filter(|(_, r)| r.hand == hand && r.params.is_some()).collect();
        assert!(rows.len() > 10, "{hand:?}: {} fitted rows", rows.len());
        let betas = rows[0].1.params.as_ref().unwrap().betas;
        for (i, r) in &rows {
            let params = r.params.as_ref().unwrap();
            assert_eq!(params.betas, betas, "{hand:?} frame {}: one β per hand", r.frame);
            assert!(pf[*i].params.is_some(), "the same rows are fitted");
            let target = IkTarget::from_points(&input[*i].joints_ego, KeypointOrder::EgoExo4d);
            let kp = model.forward_keypoints(params).unwrap();
            let used: Vec<f64> =
                (0..21).filter(|&k| target.weights[k] > 0.0).map(|k| (kp[k] - target.keypoints[k]).norm()).collect();
            let recomputed = used.iter().sum::<f64>() / used.len() as f64;
            assert!((recomputed - r.fit_error_m).abs() < 1e-9, "{recomputed} vs {}", r.fit_error_m);
            assert!(r.fit_error_m < FIT_WORST_MM * 1e-3, "frame {}: {} m", r.frame, r.fit_error_m);
        }
        // Mean second difference of the tool translation over consecutive fitted frames: per-frame / sequence.
        let accel = |fit: &[trihands_mano::take_fit::FitRow]| {
            let path: Vec<(u64, nalgebra::Vector3<f64>)> =
                rows.iter().map(|(i, _)| (fit[*i].frame, fit[*i].tool.unwrap().translation.vector)).collect();
            let d2: Vec<f64> = path
                .windows(3)
                .filter(|w| w[1].0 == w[0].0 + 1 && w[2].0 == w[1].0 + 1)
                .map(|w| (w[0].1 - 2.0 * w[1].1 + w[2].1).norm())
                .collect();
            d2.iter().sum::<f64>() / d2.len() as f64
        };
        acceleration[hand.index()] = accel(&pf) / accel(&sq);
    }
    eprintln!("mano fit --sequence: tool acceleration per-frame / sequence = {acceleration:?}");
    assert!(acceleration.iter().all(|r| *r > 1.5), "{acceleration:?}");
    // --smoothness needs --sequence, and both are documented.
    failure(&["mano", "fit", s(&take), "--model", MODEL, "--smoothness", "3", "--out", s(&sequence)]);
    let help = ok(&["mano", "fit", "--help"]);
    assert!(help.contains("--sequence") && help.contains("--smoothness"), "{help}");
}
