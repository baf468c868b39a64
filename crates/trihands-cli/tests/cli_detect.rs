//! Issue 17, acceptance 2: `trihands detect` → `trihands triangulate` through the binary on a synthetic take's
//! rendered frames (the synthetic scene's hands drawn by the sim's ray caster through every camera, at 1/8 of
//! the calibration's size), with the tiny ONNX models of `fixtures/hands`. Their weights are random, so the
//! numbers mean nothing: the chain runs, the formats parse, and the outputs have the take's frames and cameras.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use nalgebra::Point3;
use trihands_geometry::calib::fit_to_image_size;
use trihands_geometry::{CameraModel, ImageSize};
use trihands_sim::human::{SKIN, hand_bodies};
use trihands_sim::render::render;
use trihands_sim::scene::{Material, Scene, Table};
use trihands_triangulation::io::write_trihands_take;
use trihands_triangulation::synthetic::{SceneConfig, generate};

const RENDER_DIVISOR: u32 = 8;

fn trihands(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_trihands")).args(args).output().expect("the trihands binary runs")
}

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

/// A take directory (take.json, poses.jsonl) with PNG frames per camera under frame_aligned_videos/ and no
/// keypoints.
fn rendered_take(root: &Path, frames: usize) -> PathBuf {
    let scene = generate(&SceneConfig { num_frames: frames, seed: 3, ..SceneConfig::default() }).unwrap();
    let dir = root.join("take");
    write_trihands_take(&scene.take, &dir).unwrap();
    std::fs::remove_file(dir.join("keypoints.jsonl")).unwrap();
    for (f, frame) in scene.take.frames.iter().enumerate() {
        let mut bodies = hand_bodies(&scene.ground_truth[f][0]);
        bodies.extend(hand_bodies(&scene.ground_truth[f][1]));
        let world = Scene {
            table: Table {
                half_extent_m: [0.6, 0.6],
                centre_xy_m: [0.45, 0.0],
                cloth: Material::solid([90, 120, 170]),
                floor: [60, 60, 60],
            },
            bodies,
            light_towards: [0.3, -0.2, 1.0],
            sky: [200, 210, 230],
        };
        for (c, cam) in scene.take.cameras.iter().enumerate() {
            let size = cam.camera.image_size();
            let small = fit_to_image_size(
                &cam.camera,
                ImageSize::new(size.width / RENDER_DIVISOR, size.height / RENDER_DIVISOR),
            )
            .unwrap();
            let pose = frame.world_from_camera[c].or(cam.world_from_camera).unwrap();
            let image = render(&world, &small, &pose);
            // The hands are in view (skin-coloured pixels).
            if f == 0 {
                let wrist = (pose.inverse() * Point3::from(scene.ground_truth[0][0][0])).coords;
                assert!(small.project_in_image(&wrist).is_some(), "{}", cam.name);
                assert!(image.pixels().any(|p| p.0.iter().zip(SKIN).all(|(a, b)| a.abs_diff(b) < 60)));
            }
            let path = dir.join("frame_aligned_videos").join(&cam.name).join(format!("frame_{f:06}.png"));
            std::fs::create_dir_all(path.parent().unwrap()).unwrap();
            image.save(&path).unwrap();
        }
    }
    dir
}

#[test]
fn detect_refuses_missing_models_and_foreign_keypoints() {
    let tmp = tempfile::tempdir().unwrap();
    let take = rendered_take(tmp.path(), 1);
    let missing = tmp.path().join("none.onnx");
    let out = trihands(&["detect", s(&take), "--detector", s(&missing), "--estimator", s(&missing)]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("none.onnx") && err.contains("no such model file"), "{err}");
    // A keypoints.jsonl that trihands detect did not write is refused and left as it is.
    let model = tmp.path().join("m.onnx");
    std::fs::write(&model, b"not a model").unwrap();
    std::fs::write(take.join("keypoints.jsonl"), b"mine\n").unwrap();
    let out = trihands(&["detect", s(&take), "--detector", s(&model), "--estimator", s(&model)]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("did not write"), "{err}");
    assert_eq!(std::fs::read(take.join("keypoints.jsonl")).unwrap(), b"mine\n");
    // --shard needs --out.
    let out = trihands(&["detect", s(&take), "--detector", s(&model), "--estimator", s(&model), "--shard", "0/2"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("--shard needs --out"));
}

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/hands").join(name)
}

/// `trihands detect` on `take` with the tiny models. Random weights rarely clear a real threshold, hence 0;
/// the tiny detector's rows are YOLOv8's (no objectness).
fn detect_tiny(take: &Path, extra: &[&str]) -> Output {
    let (det, est) = (fixture("tiny_detector.onnx"), fixture("tiny_estimator.onnx"));
    let args =
        ["detect", s(take), "--detector", s(&det), "--estimator", s(&est), "--score-threshold", "0", "--no-objectness"];
    trihands(&[&args[..], extra].concat())
}

#[test]
fn detect_then_triangulate_with_the_tiny_onnx_models() {
    let tmp = tempfile::tempdir().unwrap();
    let frames = 3;
    let take = rendered_take(tmp.path(), frames);
    let cameras: Vec<String> = {
        let json: serde_json::Value = serde_json::from_slice(&std::fs::read(take.join("take.json")).unwrap()).unwrap();
        json["cameras"].as_array().unwrap().iter().map(|c| c["name"].as_str().unwrap().to_owned()).collect()
    };
    let detect = || detect_tiny(&take, &[]);
    let out = detect();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = std::fs::read_to_string(take.join("keypoints.jsonl")).unwrap();
    let lines: Vec<serde_json::Value> = text.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert!(!lines.is_empty());
    let mut seen_frames = std::collections::BTreeSet::new();
    for line in &lines {
        let frame = line["frame"].as_u64().unwrap() as usize;
        assert!(frame < frames, "{line}");
        seen_frames.insert(frame);
        assert!(cameras.iter().any(|c| c == line["camera"].as_str().unwrap()), "{line}");
        assert!(["left", "right"].contains(&line["hand"].as_str().unwrap()));
        assert_eq!(line["keypoints"].as_array().unwrap().len(), 21);
        let init = &line["mano_init"];
        assert_eq!(init["global_orient"].as_array().unwrap().len(), 3);
        assert_eq!(init["hand_pose"].as_array().unwrap().len(), 45);
        assert_eq!(init["betas"].as_array().unwrap().len(), 10);
        assert_eq!(line["box"].as_array().unwrap().len(), 4);
    }
    assert_eq!(seen_frames.len(), frames, "every frame has detections at threshold 0");
    assert!(take.join("keypoints.detect.json").is_file());

    // triangulate reads the file (the extra fields ignored) and writes a take parquet over the same frames.
    let tri = tmp.path().join("tri");
    let out = trihands(&["triangulate", s(&take), "--out", s(&tri)]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let parquet = std::fs::read_dir(&tri)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.extension().is_some_and(|e| e == "parquet"))
        .expect("a triangulation parquet");
    let rows = trihands_triangulation::take_parquet::read_take_parquet(&parquet).unwrap();
    assert!(!rows.is_empty());
    assert!(rows.iter().all(|r| (r.frame as usize) < frames));

    // Running again replaces what detect wrote (its manifest matches).
    let again = detect();
    assert!(again.status.success(), "{}", String::from_utf8_lossy(&again.stderr));
    assert_eq!(std::fs::read_to_string(take.join("keypoints.jsonl")).unwrap(), text, "deterministic");
}

/// The same chain from mp4 videos (one per camera, encoded from the rendered frames): detect decodes them
/// through the dataset crate's `video` feature, and the lines are the frames' lines.
#[cfg(feature = "video")]
#[test]
fn detect_reads_mp4_videos() {
    let tmp = tempfile::tempdir().unwrap();
    let frames = 3;
    let take = rendered_take(tmp.path(), frames);
    let root = take.join("frame_aligned_videos");
    let mut cameras = Vec::new();
    for entry in std::fs::read_dir(&root).unwrap() {
        let folder = entry.unwrap().path();
        let mut files: Vec<PathBuf> = std::fs::read_dir(&folder).unwrap().map(|e| e.unwrap().path()).collect();
        files.sort();
        let images: Vec<image::RgbImage> = files.iter().map(|f| image::open(f).unwrap().to_rgb8()).collect();
        assert_eq!(images.len(), frames);
        let name = folder.file_name().unwrap().to_str().unwrap().to_owned();
        trihands_dataset::video_write::encode_mp4(&images, 30, &root.join(format!("{name}.mp4"))).unwrap();
        std::fs::remove_dir_all(&folder).unwrap();
        cameras.push(name);
    }
    let out = detect_tiny(&take, &["--fps", "30"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = std::fs::read_to_string(take.join("keypoints.jsonl")).unwrap();
    let mut seen = std::collections::BTreeSet::new();
    for line in text.lines() {
        let v: serde_json::Value = serde_json::from_str(line).unwrap();
        let camera = v["camera"].as_str().unwrap().to_owned();
        assert!(cameras.contains(&camera), "{camera}");
        seen.insert((v["frame"].as_u64().unwrap() as usize, camera));
    }
    assert_eq!(seen.len(), frames * cameras.len(), "every frame of every video has lines");
}
