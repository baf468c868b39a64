//! End-to-end tests of `trihands calib show` and `trihands undistort` on the calibration fixtures and on
//! small generated PNGs.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use image::{Rgb, RgbImage};
use serde_json::Value;

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/geometry/calib").join(name)
}

fn trihands(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_trihands")).args(args).output().expect("the trihands binary runs")
}

fn ok(args: &[&str]) -> String {
    let out = trihands(args);
    assert!(out.status.success(), "{args:?} failed:\n{}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout).expect("utf-8 output")
}

fn failure(args: &[&str]) -> String {
    let out = trihands(args);
    assert!(!out.status.success(), "{args:?} should fail");
    String::from_utf8_lossy(&out.stderr).into_owned()
}

fn path_str(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

/// A smooth colour ramp (red along x, green along y) with a blue checker, so that geometry errors show.
fn ramp(w: u32, h: u32) -> RgbImage {
    RgbImage::from_fn(w, h, |x, y| {
        Rgb([
            (f64::from(x) * 255.0 / f64::from(w - 1)).round() as u8,
            (f64::from(y) * 255.0 / f64::from(h - 1)).round() as u8,
            if (x / 16 + y / 16) % 2 == 0 { 40 } else { 200 },
        ])
    })
}

#[test]
fn calib_show_prints_every_kind() {
    let gopro = ok(&["calib", "show", path_str(&fixture("gopro_calibs.csv"))]);
    assert!(gopro.contains("cam01  kannala_brandt  3840x2160"), "{gopro}");
    assert!(gopro.contains("cam04  kannala_brandt  2160x3840"), "{gopro}");
    assert!(gopro.contains("world_from_camera") && gopro.contains("field of view  118."), "{gopro}");

    let online = ok(&["calib", "show", path_str(&fixture("online_calibration.jsonl"))]);
    assert!(online.contains("3 online calibrations"), "{online}");
    assert!(online.contains("camera-rgb  fisheye624  1408x1408") && online.contains("device_from_camera"), "{online}");

    let device = ok(&["calib", "show", path_str(&fixture("device_calibration.json"))]);
    assert!(device.contains("camera-et-left  kannala_brandt  640x480"), "{device}");
    assert!(device.contains("camera-rgb  fisheye624  2880x2880"), "{device}");

    let traj = ok(&["calib", "show", path_str(&fixture("closed_loop_trajectory.csv"))]);
    assert!(traj.contains("20 samples") && traj.contains("1000.0 Hz"), "{traj}");
}

#[test]
fn calib_show_json() {
    let doc: Value =
        serde_json::from_str(&ok(&["calib", "show", "--json", path_str(&fixture("gopro_calibs.csv"))])).unwrap();
    assert_eq!(doc["kind"], "gopro_csv");
    let cams = doc["cameras"].as_array().unwrap();
    assert_eq!(cams.len(), 4);
    assert_eq!(cams[0]["label"], "cam01");
    assert_eq!(cams[0]["model"], "kannala_brandt");
    assert_eq!((cams[0]["width"].as_u64(), cams[0]["height"].as_u64()), (Some(3840), Some(2160)));
    let h = cams[0]["fov_deg"]["horizontal"].as_f64().unwrap();
    assert!((h - 118.0).abs() < 1.0, "{h}");
    assert_eq!(cams[0]["pose"]["name"], "world_from_camera");
    assert_eq!(cams[0]["pose"]["translation"][0].as_f64(), Some(1.691723));
    assert_eq!(cams[2]["quality"], 0);

    let doc: Value =
        serde_json::from_str(&ok(&["calib", "show", "--json", path_str(&fixture("online_calibration.jsonl"))]))
            .unwrap();
    assert_eq!(doc["records"], 3);
    assert_eq!(doc["cameras"][2]["intrinsics"]["model"], "fisheye624");
    assert_eq!(doc["cameras"][2]["serial_number"], "0450577b73c11b3a0100");

    let doc: Value =
        serde_json::from_str(&ok(&["calib", "show", "--json", path_str(&fixture("closed_loop_trajectory.csv"))]))
            .unwrap();
    assert_eq!(doc["trajectory"]["samples"], 20);
    assert!((doc["trajectory"]["rate_hz"].as_f64().unwrap() - 1000.0).abs() < 1e-6);
}

#[test]
fn calib_show_errors_name_file_and_line() {
    let err = failure(&["calib", "show", path_str(&fixture("gopro_calibs_unknown_model.csv"))]);
    assert!(err.contains("gopro_calibs_unknown_model.csv:3:") && err.contains("OPENCV_PINHOLE"), "{err}");
    let err = failure(&["calib", "show", path_str(&fixture("online_calibration_truncated.jsonl"))]);
    assert!(err.contains("online_calibration_truncated.jsonl:2:"), "{err}");
    let err = failure(&["calib", "show", path_str(&fixture("closed_loop_trajectory_unsorted.csv"))]);
    assert!(err.contains("closed_loop_trajectory_unsorted.csv:7:"), "{err}");
}

#[test]
fn undistort_one_gopro_frame() {
    let dir = tempfile::tempdir().unwrap();
    // cam01 is calibrated at 3840x2160; a 480x270 frame is the same lens at 1/8 scale.
    let input = dir.path().join("frame.png");
    ramp(480, 270).save(&input).unwrap();
    let calib = fixture("gopro_calibs.csv");
    for interp in ["opencv", "bilinear", "nearest"] {
        let output = dir.path().join(format!("out_{interp}.png"));
        let args = ["undistort", "--calib", path_str(&calib), "--camera", "cam01", "--fov", "90", "--size", "320x240"];
        ok(&[&args[..], &["--interp", interp, path_str(&input), path_str(&output)]].concat());
        let out = image::open(&output).unwrap().to_rgb8();
        assert_eq!(out.dimensions(), (320, 240));
        // The optical axis lands on the principal point (1920.5/8 − 0.5, 1080.5/8 − 0.5) of the ramp.
        let centre = out.get_pixel(160, 120);
        let expected = [239.5625 * 255.0 / 479.0, 134.5625 * 255.0 / 269.0];
        assert!((f64::from(centre[0]) - expected[0]).abs() < 3.0, "{interp}: {centre:?}");
        assert!((f64::from(centre[1]) - expected[1]).abs() < 3.0, "{interp}: {centre:?}");
    }
    // No temporary files are left behind.
    let names: Vec<String> =
        std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).collect();
    assert!(names.iter().all(|n| !n.starts_with('.')), "{names:?}");
}

#[test]
fn undistort_a_directory() {
    let dir = tempfile::tempdir().unwrap();
    let frames = dir.path().join("frames");
    std::fs::create_dir(&frames).unwrap();
    for i in 0..3 {
        let mut img = ramp(480, 270);
        img.put_pixel(i, 0, Rgb([255, 255, 255]));
        img.save(frames.join(format!("{i:06}.png"))).unwrap();
    }
    std::fs::write(frames.join("notes.txt"), "not an image").unwrap();
    let out_dir = dir.path().join("undistorted");
    let calib = fixture("gopro_calibs.csv");
    ok(&[
        "undistort",
        "--calib",
        path_str(&calib),
        "--camera",
        "cam01",
        "--fov",
        "70",
        "--fov-axis",
        "vertical",
        "--size",
        "200x150",
        path_str(&frames),
        path_str(&out_dir),
    ]);
    let mut names: Vec<String> =
        std::fs::read_dir(&out_dir).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).collect();
    names.sort();
    assert_eq!(names, ["000000.png", "000001.png", "000002.png"]);
    for n in &names {
        assert_eq!(image::image_dimensions(out_dir.join(n)).unwrap(), (200, 150));
    }
}

#[test]
fn upright_rotation_turns_the_output_clockwise() {
    let dir = tempfile::tempdir().unwrap();
    // The factory RGB calibration is for 2880²; 704² frames get the VRS rescale (0.25, offset 32).
    let input = dir.path().join("raw.png");
    ramp(704, 704).save(&input).unwrap();
    let calib = fixture("device_calibration.json");
    let common =
        ["undistort", "--calib", path_str(&calib), "--camera", "camera-rgb", "--fov", "100", "--size", "256x256"];
    let raw = dir.path().join("raw_out.png");
    let upright = dir.path().join("upright_out.png");
    ok(&[&common[..], &[path_str(&input), path_str(&raw)]].concat());
    ok(&[&common[..], &["--rotate-upright", path_str(&input), path_str(&upright)]].concat());
    let raw = image::open(&raw).unwrap().to_rgb8();
    let upright = image::open(&upright).unwrap().to_rgb8();
    // upright(u', v') = raw(v', W−1−u') for a square centred target.
    let mut total = 0u64;
    for (u, v, px) in upright.enumerate_pixels() {
        let other = raw.get_pixel(v, 255 - u);
        total += px.0.iter().zip(other.0).map(|(a, b)| u64::from(a.abs_diff(b))).sum::<u64>();
    }
    let mean = total as f64 / (256.0 * 256.0 * 3.0);
    assert!(mean < 0.5, "mean difference {mean}");
    assert_ne!(raw, upright);
}

#[test]
fn undistort_reports_bad_requests() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("frame.png");
    ramp(480, 270).save(&input).unwrap();
    let out = dir.path().join("out.png");
    let gopro = fixture("gopro_calibs.csv");
    let err = failure(&[
        "undistort",
        "--calib",
        path_str(&gopro),
        "--camera",
        "cam09",
        "--fov",
        "90",
        "--size",
        "64x64",
        path_str(&input),
        path_str(&out),
    ]);
    assert!(err.contains("cam09") && err.contains("cam01, cam02, cam03, cam04"), "{err}");
    // 480x480 is not a uniform scale of 3840x2160.
    let square = dir.path().join("square.png");
    ramp(480, 480).save(&square).unwrap();
    let err = failure(&[
        "undistort",
        "--calib",
        path_str(&gopro),
        "--camera",
        "cam01",
        "--fov",
        "90",
        "--size",
        "64x64",
        path_str(&square),
        path_str(&out),
    ]);
    assert!(err.contains("uniform scale"), "{err}");
    let err = failure(&[
        "undistort",
        "--calib",
        path_str(&gopro),
        "--camera",
        "cam01",
        "--fov",
        "90",
        "--size",
        "64",
        path_str(&input),
        path_str(&out),
    ]);
    assert!(err.contains("WxH"), "{err}");
    assert!(!out.exists());
}
