//! Acceptance 6 (malformed inputs → typed errors naming file and record; failing takes do not stop others),
//! the trihands take format round trip, parquet outputs, idempotent sharded runs and the Ego-Exo4D reader.

use std::fs;
use std::path::{Path, PathBuf};

use arrow_array::{Array, StringArray, UInt64Array};
use nalgebra::Point3;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use serde_json::json;
use trihands_geometry::CameraModel;
use trihands_triangulation::TriangulationError;
use trihands_triangulation::batch::{Shard, TakeStatus, run_takes};
use trihands_triangulation::io::{read_egoexo_hand_annotation, read_take, read_trihands_take, write_trihands_take};
use trihands_triangulation::joints::JOINT_NAMES;
use trihands_triangulation::pipeline::{TakeConfig, mpjpe, triangulate_take};
use trihands_triangulation::synthetic::{SceneConfig, generate};

fn small_take(dir: &Path, name: &str, frames: usize) -> PathBuf {
    let s = generate(&SceneConfig { num_frames: frames, seed: 3, ..SceneConfig::default() }).unwrap();
    let path = dir.join(name);
    write_trihands_take(&s.take, &path).unwrap();
    path
}

#[test]
fn take_directory_round_trips() {
    let dir = tempfile::tempdir().unwrap();
    let s = generate(&SceneConfig { num_frames: 4, seed: 3, ..SceneConfig::default() }).unwrap();
    write_trihands_take(&s.take, &dir.path().join("t")).unwrap();
    let back = read_trihands_take(&dir.path().join("t")).unwrap();
    assert_eq!(back.cameras.len(), s.take.cameras.len());
    assert_eq!(back.frames.len(), 4);
    // serde_json parses floats to within an ulp or so (no `float_roundtrip` feature).
    for (ha, hb) in back.frames[2].hands.iter().zip(&s.take.frames[2].hands) {
        for (ca, cb) in ha.as_ref().unwrap().iter().zip(hb.as_ref().unwrap()) {
            for (a, b) in ca.iter().zip(cb) {
                assert_eq!(a.is_some(), b.is_some());
                if let (Some(a), Some(b)) = (a, b) {
                    assert!(
                        (a.pixel - b.pixel).norm() < 1e-9
                            && (a.confidence.unwrap() - b.confidence.unwrap()).abs() < 1e-12
                    );
                }
            }
        }
    }
    let a = triangulate_take(&s.take, &TakeConfig::default()).unwrap();
    let b = triangulate_take(&back, &TakeConfig::default()).unwrap();
    for (ra, rb) in a.rows.iter().zip(&b.rows) {
        for (pa, pb) in ra.joints_world.iter().zip(&rb.joints_world) {
            assert!((pa.unwrap() - pb.unwrap()).norm() < 1e-9);
        }
    }
}

#[test]
fn malformed_inputs_give_typed_errors_naming_file_and_record() {
    let dir = tempfile::tempdir().unwrap();
    // Truncated JSON line.
    let t = small_take(dir.path(), "truncated", 2);
    let kp = t.join("keypoints.jsonl");
    let text = fs::read_to_string(&kp).unwrap();
    let mut lines: Vec<&str> = text.lines().collect();
    let cut = &lines[3][..lines[3].len() / 2].to_string();
    lines[3] = cut;
    fs::write(&kp, lines.join("\n")).unwrap();
    match read_take(&t) {
        Err(e @ TriangulationError::Parse { .. }) => {
            let m = e.to_string();
            assert!(m.contains("keypoints.jsonl") && m.contains("line 4"), "{m}");
        }
        other => panic!("expected a parse error, got {other:?}"),
    }
    // Unknown camera name.
    let t = small_take(dir.path(), "unknown", 2);
    let kp = t.join("keypoints.jsonl");
    fs::write(&kp, fs::read_to_string(&kp).unwrap().replacen("\"cam03\"", "\"cam09\"", 1)).unwrap();
    match read_take(&t) {
        Err(TriangulationError::UnknownCamera { path, camera, record }) => {
            assert!(path.ends_with("keypoints.jsonl") && camera == "cam09" && record.starts_with("line "));
        }
        other => panic!("expected UnknownCamera, got {other:?}"),
    }
    // Mismatched frame counts: the ego poses lack a frame that has keypoints.
    let t = small_take(dir.path(), "mismatch", 3);
    let poses = t.join("poses.jsonl");
    let text = fs::read_to_string(&poses).unwrap();
    fs::write(&poses, text.lines().skip(1).collect::<Vec<_>>().join("\n")).unwrap();
    match read_take(&t) {
        Err(e @ TriangulationError::FrameCountMismatch { expected: 3, found: 2, .. }) => {
            assert!(e.to_string().contains("poses.jsonl"));
        }
        other => panic!("expected FrameCountMismatch, got {other:?}"),
    }
    // Calibration missing a camera (the ego camera named in take.json is not among the cameras).
    let t = small_take(dir.path(), "nocalib", 2);
    let tj = t.join("take.json");
    fs::write(&tj, fs::read_to_string(&tj).unwrap().replacen("\"ego\": \"aria01\"", "\"ego\": \"aria02\"", 1)).unwrap();
    assert!(matches!(read_take(&t), Err(TriangulationError::MissingCalibration { camera, .. }) if camera == "aria02"));
    // Wrong number of keypoints.
    let t = small_take(dir.path(), "short", 2);
    let kp = t.join("keypoints.jsonl");
    fs::write(&kp, r#"{"frame": 0, "camera": "cam01", "hand": "right", "keypoints": [[1.0, 2.0]]}"#).unwrap();
    assert!(matches!(read_take(&t), Err(TriangulationError::Parse { .. })));
}

#[test]
fn runs_are_sharded_idempotent_and_survive_failing_takes() {
    let dir = tempfile::tempdir().unwrap();
    let good_a = small_take(dir.path(), "good_a", 3);
    let good_b = small_take(dir.path(), "good_b", 3);
    let bad = small_take(dir.path(), "bad", 2);
    fs::write(bad.join("take.json"), "{\"name\": \"bad\", \"ego\": ").unwrap();
    let manifest = dir.path().join("manifest.txt");
    fs::write(&manifest, "# takes\ngood_a\nbad\ngood_b\n").unwrap();
    let inputs = trihands_triangulation::io::expand_inputs(&manifest).unwrap();
    assert_eq!(inputs, vec![good_a.clone(), bad.clone(), good_b.clone()]);
    let out = dir.path().join("out");
    let cfg = TakeConfig::default();
    // Shard 1/2 takes only the middle take (index 1).
    let s1 = run_takes(&inputs, &out, Some(Shard::parse("1/2").unwrap()), &cfg, &|_| {}).unwrap();
    assert_eq!((s1.done, s1.failed, s1.takes.len()), (0, 1, 1));
    assert!(out.join("run_summary.shard-1-of-2.json").is_file());
    match &s1.takes[0].status {
        TakeStatus::Failed { error } => assert!(error.contains("take.json"), "{error}"),
        other => panic!("{other:?}"),
    }
    let all = run_takes(&inputs, &out, None, &cfg, &|_| {}).unwrap();
    assert_eq!((all.done, all.failed, all.skipped), (2, 1, 0));
    let again = run_takes(&inputs, &out, None, &cfg, &|_| {}).unwrap();
    assert_eq!((again.done, again.failed, again.skipped), (0, 1, 2));
    // No temporary files are left behind.
    assert!(fs::read_dir(&out).unwrap().all(|e| !e.unwrap().file_name().to_string_lossy().starts_with('.')));
    // The parquet file holds one row per frame and hand.
    let file = fs::File::open(out.join("good_a.parquet")).unwrap();
    let reader = ParquetRecordBatchReaderBuilder::try_new(file).unwrap().build().unwrap();
    let batches: Vec<_> = reader.map(|b| b.unwrap()).collect();
    let rows: usize = batches.iter().map(|b| b.num_rows()).sum();
    assert_eq!(rows, 6);
    let b = &batches[0];
    let frames = b.column_by_name("frame").unwrap().as_any().downcast_ref::<UInt64Array>().unwrap();
    assert_eq!(frames.value(2), 1);
    let status = b.column_by_name("status").unwrap().as_any().downcast_ref::<StringArray>().unwrap();
    assert_eq!(status.value(0), "triangulated");
    assert_eq!(b.num_columns(), 14);
    let summary: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(out.join("good_a.summary.json")).unwrap()).unwrap();
    assert_eq!(summary["hand_frames_in"], 6);
    assert_eq!(summary["take"], "good_a");
    assert!(Shard::parse("2/2").is_err() && Shard::parse("x").is_err());
}

#[test]
fn egoexo4d_hand_annotations_are_read_and_triangulated() {
    // An Ego-Exo4D-shaped take: 2-D annotations on undistorted (pinhole) views, camera poses per frame for the
    // Aria camera (egopose loader layout) and static for the exo cameras.
    let s = generate(&SceneConfig { num_frames: 3, seed: 9, noise_px: 0.0, miss_prob: 0.0, ..SceneConfig::default() })
        .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let split = dir.path().join("train");
    fs::create_dir_all(split.join("hand/annotation")).unwrap();
    fs::create_dir_all(split.join("camera_pose")).unwrap();
    let names = ["aria01", "cam01", "cam02", "cam03"];
    let k = |c: usize| if c == 0 { (150.0, 255.5, 255.5) } else { (900.0, 959.5, 539.5) };
    let mut pose_doc = serde_json::Map::new();
    for (c, name) in names.iter().enumerate() {
        let (f, cx, cy) = k(c);
        let ext = |p: &nalgebra::Isometry3<f64>| {
            let m = p.inverse().to_homogeneous();
            json!((0..3).map(|r| (0..4).map(|q| m[(r, q)]).collect::<Vec<_>>()).collect::<Vec<_>>())
        };
        let extr = if c == 0 {
            let per: serde_json::Map<String, serde_json::Value> =
                s.take.frames.iter().map(|fr| (fr.frame.to_string(), ext(&fr.world_from_camera[0].unwrap()))).collect();
            serde_json::Value::Object(per)
        } else {
            ext(&s.take.cameras[c].world_from_camera.unwrap())
        };
        pose_doc.insert(
            name.to_string(),
            json!({"camera_intrinsics": [[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]], "camera_extrinsics": extr}),
        );
    }
    let mut ann = serde_json::Map::new();
    for (i, fr) in s.take.frames.iter().enumerate() {
        let mut a2d = serde_json::Map::new();
        for (c, name) in names.iter().enumerate() {
            let world_from_cam = fr.world_from_camera[c].or(s.take.cameras[c].world_from_camera).unwrap();
            let (f, cx, cy) = k(c);
            let cam = trihands_geometry::Pinhole::new(
                f,
                f,
                cx,
                cy,
                trihands_geometry::ImageSize::new(2 * (cx as u32 + 1), 2 * (cy as u32 + 1)),
            )
            .unwrap();
            let mut joints = serde_json::Map::new();
            for (h, hand) in ["right", "left"].iter().enumerate() {
                for (j, jn) in JOINT_NAMES.iter().enumerate() {
                    let pc = world_from_cam.inverse() * Point3::from(s.ground_truth[i][h][j]);
                    if let Some(px) = cam.project(&pc.coords) {
                        joints.insert(format!("{hand}_{jn}"), json!({"x": px.x, "y": px.y, "placement": "manual"}));
                    }
                }
            }
            a2d.insert(if c == 0 { "aria".to_string() } else { name.to_string() }, serde_json::Value::Object(joints));
        }
        ann.insert(fr.frame.to_string(), json!([{"annotation2D": a2d, "annotation3D": {}, "metadata": {}}]));
    }
    let ann_path = split.join("hand/annotation/take-uid-1.json");
    fs::write(&ann_path, serde_json::to_string(&ann).unwrap()).unwrap();
    fs::write(split.join("camera_pose/take-uid-1.json"), serde_json::to_string(&pose_doc).unwrap()).unwrap();
    let take = read_take(&ann_path).unwrap();
    assert_eq!(take.name, "take-uid-1");
    assert_eq!(take.cameras.len(), 4);
    assert_eq!(take.cameras[0].camera.image_size().width, 512);
    let res = triangulate_take(&take, &TakeConfig::default()).unwrap();
    assert_eq!(res.summary.hand_frames_triangulated, 6);
    let (err, n) = mpjpe(res.rows.iter().map(|r| (&r.joints_world, &s.ground_truth[r.frame as usize][r.hand.index()])));
    assert!(n == 6 * 21 && err < 1e-6, "{err} over {n}");
    // Truncated annotation file and an unknown camera key.
    fs::write(&ann_path, "{\"0\": [{\"annotation2D\": ").unwrap();
    let e = read_egoexo_hand_annotation(&ann_path, &split.join("camera_pose/take-uid-1.json")).unwrap_err();
    assert!(matches!(e, TriangulationError::Parse { .. }) && e.to_string().contains("take-uid-1.json"));
    fs::write(&ann_path, r#"{"0": [{"annotation2D": {"cam77": {"right_wrist": {"x": 1, "y": 2}}}}]}"#).unwrap();
    let e = read_take(&ann_path).unwrap_err();
    assert!(
        matches!(&e, TriangulationError::UnknownCamera { camera, record, .. } if camera == "cam77" && record == "frame 0"),
        "{e}"
    );
}
