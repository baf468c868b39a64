//! The raw Ego-Exo4D take reader: a take assembled from files in the real layouts (gopro_calibs.csv,
//! online_calibration.jsonl / device calibration, closed_loop_trajectory.csv, timesync.csv) and keypoints
//! projected independently of the reader (the ego keypoints through the *raw* calibration, then turned upright
//! with egopose's (x, y) → (H−1−y, x)) triangulates back to the ground truth, and bad inputs are typed errors.

use std::fmt::Write as _;
use std::fs;
use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Point3, Vector2, Vector3};
use trihands_geometry::calib::aria::read_online_calibrations;
use trihands_geometry::calib::fit_to_image_size;
use trihands_geometry::{AnyCamera, CameraModel, ImageSize, KannalaBrandt, Pose};
use trihands_triangulation::egoexo_raw::read_raw_take;
use trihands_triangulation::error::TriangulationError;
use trihands_triangulation::pipeline::{TakeConfig, triangulate_take};
use trihands_triangulation::select::{DropReason, HandOutcome};

const CALIB: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../fixtures/geometry/calib");
const FRAMES: u64 = 12;
/// `takes.json`'s bounds: the take's frames are the timesync.csv data rows `START_IDX + 1 ..= END_IDX − 1`.
const START_IDX: usize = 3;
const END_IDX: usize = START_IDX + FRAMES as usize + 1;
/// The take frame whose RGB time is missing from timesync.csv.
const NO_TIME_FRAME: u64 = 7;
/// cam03's pose holds for frames 0..=4 only.
const CAM03_LAST: u64 = 4;
/// The GoPro row of projectaria_tools' static-calibration test (cameras.md §4.1).
const KB_PINHOLE: [f64; 4] = [1761.276, 1761.276, 1920.0, 1080.0];
const KB_DISTORTION: [f64; 4] = [0.036902, 0.057131, -0.057154, 0.018458];

fn header(file: &str) -> String {
    fs::read_to_string(Path::new(CALIB).join(file)).unwrap().lines().next().unwrap().to_owned()
}

fn look_at(eye: Vector3<f64>, target: Vector3<f64>) -> Pose {
    // world_from_camera with the camera's z axis towards the target and y pointing down.
    Isometry3::face_towards(&Point3::from(eye), &Point3::from(target), &-Vector3::z())
}

fn frame_time_ns(f: i64) -> i64 {
    // 33 ms apart, so every frame time is on the 1 kHz trajectory grid (the reader takes the nearest sample).
    // Negative frames and frames past the take are the capture's rows outside it.
    4_813_520_000 + f * 33_000_000
}

fn head_pose(t_us: i64) -> Pose {
    let s = (t_us - 4_813_520) as f64 * 1e-6;
    look_at(Vector3::new(0.05 * s, -0.45, 1.45 + 0.02 * s), Vector3::new(0.0, 0.0, 1.0))
}

fn joints(f: u64) -> Vec<Vector3<f64>> {
    let c = Vector3::new(0.01 * f as f64, 0.0, 1.0);
    (0..21)
        .map(|j| c + Vector3::new(0.02 * ((j % 5) as f64 - 2.0), 0.015 * ((j / 5) as f64 - 2.0), 0.004 * j as f64))
        .collect()
}

struct Exo {
    name: &'static str,
    world_from_camera: Pose,
    camera: KannalaBrandt,
    range: (i64, i64),
    quality: i32,
}

fn exo_rig() -> Vec<Exo> {
    let [fx, fy, cx, cy] = KB_PINHOLE;
    let kb = KannalaBrandt::new(fx, fy, cx, cy, KB_DISTORTION, ImageSize::new(3840, 2160)).unwrap();
    let target = Vector3::new(0.0, 0.0, 1.0);
    let at = |a: f64| Vector3::new(1.6 * a.cos(), 1.6 * a.sin(), 1.6);
    vec![
        Exo {
            name: "cam01",
            world_from_camera: look_at(at(0.3), target),
            camera: kb.clone(),
            range: (-1, -1),
            quality: 1,
        },
        Exo {
            name: "cam02",
            world_from_camera: look_at(at(1.9), target),
            camera: kb.clone(),
            range: (-1, -1),
            quality: 1,
        },
        Exo {
            name: "cam03",
            world_from_camera: look_at(at(3.4), target),
            camera: kb.clone(),
            range: (0, CAM03_LAST as i64),
            quality: 1,
        },
        // Marked bad: never used, although its keypoints are in the file.
        Exo { name: "cam04", world_from_camera: look_at(at(4.8), target), camera: kb, range: (-1, -1), quality: 0 },
    ]
}

/// Writes gopro_calibs.csv; `quality: false` leaves the `quality` column out (projectaria-tools' test layout).
fn write_gopro(dir: &Path, exo: &[Exo], quality: bool) {
    let full = header("gopro_calibs.csv");
    let mut s = if quality { full } else { full.strip_suffix(",quality").expect("quality is the last column").into() };
    s.push('\n');
    for e in exo {
        let t = e.world_from_camera.translation.vector;
        let q = e.world_from_camera.rotation.quaternion();
        let [fx, fy, cx, cy] = KB_PINHOLE;
        let k = KB_DISTORTION;
        write!(
            s,
            "{},g,{},{},{},{},{},{},{},3840,2160,KANNALABRANDTK3,{fx},{fy},{cx},{cy},{},{},{},{},{},{}",
            e.name, t.x, t.y, t.z, q.i, q.j, q.k, q.w, k[0], k[1], k[2], k[3], e.range.0, e.range.1
        )
        .unwrap();
        if quality {
            write!(s, ",{}", e.quality).unwrap();
        }
        s.push('\n');
    }
    fs::write(dir.join("trajectory/gopro_calibs.csv"), s).unwrap();
}

/// world_from_device so that the RGB camera looks at the hands: head_pose · device_from_camera⁻¹.
fn device_pose(t_us: i64, device_from_camera: &Pose) -> Pose {
    head_pose(t_us) * device_from_camera.inverse()
}

fn write_trajectory(dir: &Path, device_from_camera: &Pose) {
    let mut s = header("closed_loop_trajectory.csv") + "\n";
    let columns = s.trim_end().split(',').count();
    assert_eq!(columns, 20, "the fixture's trajectory layout");
    // 1 kHz over the capture's rows around the take too, so a reader one row off finds (wrong) poses.
    let (t0, t1) = (frame_time_ns(-(START_IDX as i64) - 1) / 1000 - 2_000, frame_time_ns(FRAMES as i64 + 3) / 1000);
    for t in (t0..t1).step_by(1000) {
        let p = device_pose(t, device_from_camera);
        let (v, q) = (p.translation.vector, p.rotation.quaternion());
        writeln!(s, "g,{t},-1,{},{},{},{},{},{},{},0,0,0,0,0,0,0,0,-9.81,1", v.x, v.y, v.z, q.i, q.j, q.k, q.w)
            .unwrap();
    }
    fs::write(dir.join("trajectory/closed_loop_trajectory.csv"), s).unwrap();
}

/// The capture's timesync.csv: data row r is take frame r − START_IDX − 1 (the Ego-Exo4D docs' take timing), with
/// rows of the capture before and after the take.
fn write_timesync(dir: &Path) {
    let mut s = String::from("aria01_214-1_capture_timestamp_ns,cam01_pts,cam01_frame_number\n");
    for row in 0..END_IDX + 3 {
        let f = row as i64 - START_IDX as i64 - 1;
        let t = if f == NO_TIME_FRAME as i64 { String::new() } else { frame_time_ns(f).to_string() };
        writeln!(s, "{t},{},{row}", row * 512).unwrap();
    }
    fs::write(dir.join("timesync.csv"), s).unwrap();
}

/// Raw RGB pixel → the upright frame's pixel (egopose's conversion, H = 1408).
fn upright(px: Vector2<f64>) -> Vector2<f64> {
    Vector2::new(1408.0 - 1.0 - px.y, px.x)
}

fn keypoint_line(frame: u64, camera: &str, pixels: &[Option<Vector2<f64>>]) -> String {
    let kps: Vec<_> = pixels.iter().map(|p| p.map(|p| vec![p.x, p.y, 0.9])).collect();
    serde_json::json!({"frame": frame, "camera": camera, "hand": "right", "keypoints": kps}).to_string()
}

fn write_keypoints(dir: &Path, exo: &[Exo], raw_rgb: &AnyCamera, device_from_camera: &Pose) {
    let mut s = String::new();
    for f in 0..FRAMES {
        let pts = joints(f);
        let world_from_ego = device_pose(frame_time_ns(f as i64) / 1000, device_from_camera) * device_from_camera;
        let ego: Vec<_> = pts
            .iter()
            .map(|x| raw_rgb.project(&(world_from_ego.inverse() * Point3::from(*x)).coords).map(upright))
            .collect();
        assert!(ego.iter().all(|p| p.is_some()), "ego sees every joint");
        writeln!(s, "{}", keypoint_line(f, "aria01", &ego)).unwrap();
        for e in exo {
            let mut px: Vec<_> = pts
                .iter()
                .map(|x| e.camera.project(&(e.world_from_camera.inverse() * Point3::from(*x)).coords))
                .collect();
            if e.name == "cam01" {
                // cam01's keypoints come from half-resolution frames: u' = ½(u + ½) − ½.
                px = px.into_iter().map(|p| p.map(|p| p.map(|u| 0.5 * (u + 0.5) - 0.5))).collect();
            }
            assert!(px.iter().all(|p| p.is_some()), "{} sees every joint", e.name);
            writeln!(s, "{}", keypoint_line(f, e.name, &px)).unwrap();
        }
    }
    fs::write(dir.join("keypoints.jsonl"), s).unwrap();
}

fn spec(extra: &str) -> String {
    format!(
        r#"{{"name": "synthetic_raw", "timesync": "timesync.csv", "timesync_start_idx": {START_IDX},
            "timesync_end_idx": {END_IDX}, "image_sizes": {{"cam01": [1920, 1080]}}{extra}}}"#
    )
}

/// Writes the take; returns its directory.
fn raw_take(root: &Path) -> PathBuf {
    let dir = root.join("take");
    fs::create_dir_all(dir.join("trajectory")).unwrap();
    fs::copy(Path::new(CALIB).join("online_calibration.jsonl"), dir.join("trajectory/online_calibration.jsonl"))
        .unwrap();
    let lines = read_online_calibrations(&dir.join("trajectory/online_calibration.jsonl")).unwrap();
    let rgb = lines[0].camera("camera-rgb").unwrap().clone();
    let raw_rgb = fit_to_image_size(&rgb.camera, ImageSize::new(1408, 1408)).unwrap();
    let exo = exo_rig();
    write_gopro(&dir, &exo, true);
    write_trajectory(&dir, &rgb.device_from_camera);
    write_timesync(&dir);
    write_keypoints(&dir, &exo, &raw_rgb, &rgb.device_from_camera);
    fs::write(dir.join("egoexo_take.json"), spec("")).unwrap();
    dir
}

#[test]
fn raw_take_triangulates_back_to_the_ground_truth() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = raw_take(tmp.path());
    let take = read_raw_take(&dir).unwrap();
    let names: Vec<_> = take.cameras.iter().map(|c| c.name.as_str()).collect();
    assert_eq!(names, ["aria01", "cam01", "cam02", "cam03"], "the bad-quality cam04 is left out");
    assert_eq!(take.cameras[0].camera.image_size(), ImageSize::new(1408, 1408));
    assert_eq!(take.cameras[1].camera.image_size(), ImageSize::new(1920, 1080));
    assert_eq!(take.frames.len(), FRAMES as usize);

    let result = triangulate_take(&take, &TakeConfig::default()).unwrap();
    let mut checked = 0;
    for row in result.rows.iter().filter(|r| r.hand.index() == 0) {
        if row.frame == NO_TIME_FRAME {
            assert_eq!(row.outcome, HandOutcome::Dropped(DropReason::EgoPoseMissing));
            continue;
        }
        let est = row.estimate().unwrap_or_else(|| panic!("frame {} dropped: {:?}", row.frame, row.outcome));
        // Bits: aria01 = 0, cam01 = 1, cam02 = 2, cam03 = 3 (posed for frames ≤ CAM03_LAST only).
        let expected = if row.frame <= CAM03_LAST { 0b1111 } else { 0b0111 };
        assert_eq!(est.subset, expected, "frame {}", row.frame);
        for (j, (got, truth)) in est.joints.iter().zip(joints(row.frame)).enumerate() {
            let err = (got.unwrap() - truth).norm();
            assert!(err < 1e-6, "frame {} joint {j}: {err:e} m", row.frame);
        }
        checked += 1;
    }
    assert_eq!(checked, FRAMES as usize - 1);
}

#[test]
fn take_frames_are_the_timesync_rows_strictly_between_the_bounds() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = raw_take(tmp.path());
    let take = read_raw_take(&dir).unwrap();
    assert_eq!(take.frames.len(), END_IDX - START_IDX - 1);
    // Frame f's ego pose is the head pose at row START_IDX + 1 + f's time. One row off is 33 ms of head motion
    // (1.7 mm here), far above the tolerance.
    for f in [0, 1, CAM03_LAST, FRAMES - 1] {
        let got = take.frames[f as usize].world_from_camera[0].unwrap_or_else(|| panic!("frame {f} has no ego pose"));
        let truth = head_pose(frame_time_ns(f as i64) / 1000);
        let err = (got.translation.vector - truth.translation.vector).norm();
        assert!(err < 1e-9, "frame {f}: ego centre {err:e} m off");
    }
    assert!(take.frames[NO_TIME_FRAME as usize].world_from_camera[0].is_none());

    // The row at timesync_end_idx belongs to the next take: a keypoint on it is past the take.
    let mut kp = fs::read_to_string(dir.join("keypoints.jsonl")).unwrap();
    kp.push_str(&keypoint_line(FRAMES, "cam02", &[None; 21]));
    kp.push('\n');
    fs::write(dir.join("keypoints.jsonl"), &kp).unwrap();
    assert!(matches!(read_raw_take(&dir).unwrap_err(), TriangulationError::FrameCountMismatch { .. }));
    // Without the end bound every later row is the take's.
    fs::write(dir.join("egoexo_take.json"), spec("").replace(&format!(r#""timesync_end_idx": {END_IDX}, "#), ""))
        .unwrap();
    assert_eq!(read_raw_take(&dir).unwrap().frames.len(), FRAMES as usize + 1);
}

#[test]
fn exo_rows_are_dropped_only_when_rated_not_good() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = raw_take(tmp.path());
    let names =
        |dir: &Path| -> Vec<String> { read_raw_take(dir).unwrap().cameras.iter().map(|c| c.name.clone()).collect() };
    // No quality column: nothing is rated, so the default filter keeps every camera, and all of them triangulate.
    let mut exo = exo_rig();
    write_gopro(&dir, &exo, false);
    assert_eq!(names(&dir), ["aria01", "cam01", "cam02", "cam03", "cam04"]);
    let take = read_raw_take(&dir).unwrap();
    let result = triangulate_take(&take, &TakeConfig::default()).unwrap();
    let est = result.rows.iter().find(|r| r.frame == 0 && r.hand.index() == 0).and_then(|r| r.estimate()).unwrap();
    assert_eq!(est.subset, 0b11111, "cam04 (bit 4) is used");
    // A written −1 (unknown) is the calibration's verdict: left out, like the 0 of the default rig.
    exo[3].quality = -1;
    write_gopro(&dir, &exo, true);
    assert_eq!(names(&dir), ["aria01", "cam01", "cam02", "cam03"]);
    // "any" keeps it.
    fs::write(dir.join("egoexo_take.json"), spec(r#", "exo_quality": "any""#)).unwrap();
    assert_eq!(names(&dir), ["aria01", "cam01", "cam02", "cam03", "cam04"]);
}

#[test]
fn raw_orientation_and_factory_calibration_are_read() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = raw_take(tmp.path());
    // The factory device calibration (2880², rescaled to 1408²) in raw orientation.
    fs::copy(Path::new(CALIB).join("device_calibration.json"), dir.join("device.json")).unwrap();
    fs::write(dir.join("egoexo_take.json"), spec(r#", "aria_calibration": "device.json", "ego_orientation": "raw""#))
        .unwrap();
    let take = read_raw_take(&dir).unwrap();
    assert_eq!(take.cameras[0].camera.image_size(), ImageSize::new(1408, 1408));
    assert!(matches!(take.cameras[0].camera, AnyCamera::Fisheye624(_)));
    assert!(take.frames[0].world_from_camera[0].is_some());
}

#[test]
fn bad_raw_takes_are_typed_errors_naming_the_file() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = raw_take(tmp.path());
    let named = |e: TriangulationError, file: &str| {
        let msg = e.to_string();
        assert!(msg.contains(file), "{msg}");
        e
    };
    // No timesync path in the spec.
    fs::write(dir.join("egoexo_take.json"), r#"{"name": "x"}"#).unwrap();
    assert!(matches!(named(read_raw_take(&dir).unwrap_err(), "egoexo_take.json"), TriangulationError::Parse { .. }));
    // No timesync_start_idx: there is no safe default.
    fs::write(dir.join("egoexo_take.json"), r#"{"name": "x", "timesync": "timesync.csv"}"#).unwrap();
    assert!(matches!(named(read_raw_take(&dir).unwrap_err(), "egoexo_take.json"), TriangulationError::Parse { .. }));
    // An end bound not after the start, and one past the file's rows.
    let with_end = |end: usize| {
        spec("").replace(&format!(r#""timesync_end_idx": {END_IDX}"#), &format!(r#""timesync_end_idx": {end}"#))
    };
    fs::write(dir.join("egoexo_take.json"), with_end(START_IDX)).unwrap();
    assert!(matches!(named(read_raw_take(&dir).unwrap_err(), "egoexo_take.json"), TriangulationError::Parse { .. }));
    fs::write(dir.join("egoexo_take.json"), with_end(END_IDX + 10)).unwrap();
    assert!(matches!(
        named(read_raw_take(&dir).unwrap_err(), "timesync.csv"),
        TriangulationError::FrameCountMismatch { .. }
    ));
    // A timesync column that does not exist.
    fs::write(dir.join("egoexo_take.json"), spec(r#", "timesync_column": "aria02_214-1_capture_timestamp_ns""#))
        .unwrap();
    assert!(matches!(named(read_raw_take(&dir).unwrap_err(), "timesync.csv"), TriangulationError::Parse { .. }));
    // Keypoints beyond the take's timesync rows.
    fs::write(dir.join("egoexo_take.json"), spec("")).unwrap();
    let mut kp = fs::read_to_string(dir.join("keypoints.jsonl")).unwrap();
    let extra = keypoint_line(40, "cam02", &[None; 21]);
    kp.push_str(&extra);
    kp.push('\n');
    fs::write(dir.join("keypoints.jsonl"), &kp).unwrap();
    assert!(matches!(
        named(read_raw_take(&dir).unwrap_err(), "timesync.csv"),
        TriangulationError::FrameCountMismatch { .. }
    ));
    // A camera that no calibration has.
    fs::write(dir.join("keypoints.jsonl"), kp.replace(&extra, &keypoint_line(2, "cam09", &[None; 21]))).unwrap();
    assert!(matches!(
        named(read_raw_take(&dir).unwrap_err(), "keypoints.jsonl"),
        TriangulationError::UnknownCamera { .. }
    ));
    // A truncated trajectory row.
    fs::write(dir.join("keypoints.jsonl"), kp.replace(&extra, "")).unwrap();
    let traj = dir.join("trajectory/closed_loop_trajectory.csv");
    let text = fs::read_to_string(&traj).unwrap();
    let cut = text.len() - 30;
    fs::write(&traj, &text[..cut]).unwrap();
    assert!(read_raw_take(&dir).unwrap_err().to_string().contains("closed_loop_trajectory.csv"));
}
