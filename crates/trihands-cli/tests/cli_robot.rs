//! `trihands robot limits` (read, set and reset joint limits and speeds on the simulated arm, never
//! without confirmation) and `trihands robot calibrate-hand-eye` (pairs file in, pose file out).

use std::fs;
use std::io::Write;
use std::path::Path;
use std::process::{Command, Output, Stdio};

use nalgebra::{Translation3, UnitQuaternion, Vector3};
use trihands_geometry::Pose;
use trihands_robot::{ArmModel, ZeroConvention};

/// Runs trihands with `stdin` as its standard input (closed when empty).
fn trihands(args: &[&str], stdin: &str) -> Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_trihands"))
        .args(args)
        .env("RUST_BACKTRACE", "0")
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the trihands binary runs");
    if let Some(mut input) = child.stdin.take() {
        input.write_all(stdin.as_bytes()).expect("stdin");
    }
    child.wait_with_output().expect("trihands finishes")
}

fn text(out: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr))
}

fn ok(args: &[&str], stdin: &str) -> String {
    let out = trihands(args, stdin);
    assert!(out.status.success(), "{args:?} failed:\n{}", text(&out));
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn failure(args: &[&str], stdin: &str) -> String {
    let out = trihands(args, stdin);
    let t = text(&out);
    assert!(!out.status.success(), "{args:?} should fail:\n{t}");
    assert!(!t.contains("panicked"), "{args:?} panicked:\n{t}");
    t
}

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

#[test]
fn limits_are_shown_and_set_only_when_confirmed() {
    let show = ok(&["robot", "limits", "show"], "");
    assert!(show.contains("J2         0.0       179.9"), "{show}");
    assert!(show.contains("collision levels"), "{show}");
    let set =
        ["robot", "limits", "set", "--joint", "2", "--min-deg", "5", "--max-deg", "120", "--max-speed-raw", "200"];
    // No --yes and no "yes" typed: refused, nothing written.
    for answer in ["", "no\n", "y\n"] {
        let t = failure(&set, answer);
        assert!(t.contains("nothing was written") && !t.contains("written; the arm now reports"), "{t}");
    }
    let typed = ok(&set, "yes\n");
    assert!(typed.contains("J2         5.0       120.0      200"), "{typed}");
    let mut with_yes = set.to_vec();
    with_yes.push("--yes");
    let flagged = ok(&with_yes, "");
    assert!(
        flagged.contains("written; the arm now reports") && flagged.contains("J2         5.0       120.0"),
        "{flagged}"
    );
    // Checked before anything is read or written.
    let t = failure(&["robot", "limits", "set", "--joint", "1", "--max-deg", "200", "--yes"], "");
    assert!(t.contains("outside the SDK joint range"), "{t}");
    let t = failure(&["robot", "limits", "set", "--joint", "1", "--yes"], "");
    assert!(t.contains("nothing to change"), "{t}");
    let t = failure(&["robot", "limits", "set", "--joint", "7", "--max-deg", "10", "--yes"], "");
    assert!(t.contains("--joint"), "{t}");
    let reset = ok(&["robot", "limits", "reset", "--yes"], "");
    assert!(reset.contains("reset; the arm now reports"), "{reset}");
    assert!(failure(&["robot", "limits", "reset"], "").contains("nothing was written"));
}

fn pose(axis: [f64; 3], angle: f64, t: [f64; 3]) -> Pose {
    let axis = nalgebra::Unit::new_normalize(Vector3::from(axis));
    Pose::from_parts(Translation3::new(t[0], t[1], t[2]), UnitQuaternion::from_axis_angle(&axis, angle))
}

fn pose_json(p: &Pose) -> serde_json::Value {
    let t = p.translation.vector;
    let q = p.rotation.coords;
    serde_json::json!({"translation": [t.x, t.y, t.z], "rotation_xyzw": [q.x, q.y, q.z, q.w]})
}

#[test]
fn hand_eye_from_joint_angles_writes_a_pose_file() {
    let dir = tempfile::tempdir().expect("tmp");
    let arm = ArmModel::piper(ZeroConvention::V1_6_3).expect("model");
    // A static camera looking at the arm, a board on the gripper; exact detections.
    let base_from_camera = pose([-0.3, 1.0, 0.2], 2.2, [0.7, 0.3, 0.5]);
    let gripper_from_target = pose([1.0, 0.2, -0.4], 0.5, [0.0, 0.02, 0.08]);
    let joints = [
        [0.0, 1.2, -1.0, 0.0, 0.5, 0.0],
        [0.4, 1.0, -0.9, 0.6, -0.4, 0.8],
        [-0.5, 1.4, -1.3, -0.7, 0.6, -0.9],
        [0.2, 0.8, -0.6, 1.0, 0.9, 0.3],
        [-0.3, 1.1, -1.2, 0.3, -0.8, -0.5],
    ];
    let pairs: Vec<serde_json::Value> = joints
        .iter()
        .map(|q| {
            let c = base_from_camera.inverse() * arm.base_from_flange(q) * gripper_from_target;
            serde_json::json!({"joints_rad": q, "camera_from_target": pose_json(&c)})
        })
        .collect();
    let file = dir.path().join("pairs.json");
    fs::write(&file, serde_json::json!({ "pairs": pairs }).to_string()).expect("write");
    let out = dir.path().join("base_from_camera.json");
    let base = ["robot", "calibrate-hand-eye", "--pairs", s(&file), "--mode", "eye-to-hand"];
    for method in ["tsai", "park"] {
        let mut args = base.to_vec();
        args.extend(["--method", method, "--zero", "v1-6-3", "--out", s(&out), "--force"]);
        let printed = ok(&args, "");
        assert!(printed.contains("RMS: rotation 0.0000 deg, translation 0.000 mm over 5 pairs"), "{printed}");
        // The file is what `dataset import-robot --base-from-camera` reads.
        let got = trihands_pipeline::pose_file::read_pose(&out).expect("pose file");
        let err = (got.to_homogeneous() - base_from_camera.to_homogeneous()).amax();
        assert!(err < 1e-9, "{method}: {err:e}");
    }
    // Joint angles need the zero convention; the error names the file and pair.
    let mut args = base.to_vec();
    args.extend(["--method", "park"]);
    let t = failure(&args, "");
    assert!(t.contains("pair 0") && t.contains("--zero") && t.contains("pairs.json"), "{t}");
    // Without --force an existing pose file stays; a file that is not a pose file is never replaced.
    let mut args = base.to_vec();
    args.extend(["--method", "park", "--zero", "v1-6-3", "--out", s(&out)]);
    assert!(failure(&args, "").contains("--force"));
    let notes = dir.path().join("notes.json");
    fs::write(&notes, b"{\"mine\": true}").expect("write");
    let mut args = base.to_vec();
    args.extend(["--method", "park", "--zero", "v1-6-3", "--out", s(&notes), "--force"]);
    assert!(failure(&args, "").contains("not a pose file"));
    assert_eq!(fs::read(&notes).expect("read"), b"{\"mine\": true}");
}

#[test]
fn hand_eye_refuses_bad_pairs_files() {
    let dir = tempfile::tempdir().expect("tmp");
    let cam = pose_json(&pose([0.0, 0.0, 1.0], 0.1, [0.0, 0.0, 0.5]));
    let write = |name: &str, v: serde_json::Value| {
        let p = dir.path().join(name);
        fs::write(&p, v.to_string()).expect("write");
        p
    };
    let run = |p: &Path| {
        failure(&["robot", "calibrate-hand-eye", "--pairs", s(p), "--mode", "eye-in-hand", "--method", "tsai"], "")
    };
    // Rotations about one axis only (J1 turning): degenerate.
    let grippers: Vec<serde_json::Value> = (0..5)
        .map(|k| {
            let g = pose_json(&pose([0.0, 0.0, 1.0], 0.3 * f64::from(k), [0.3, 0.0, 0.3]));
            serde_json::json!({"base_from_gripper": g, "camera_from_target": cam})
        })
        .collect();
    assert!(run(&write("one_axis.json", serde_json::json!({ "pairs": grippers }))).contains("degenerate"));
    let two = serde_json::json!({"pairs": [
        {"base_from_gripper": cam, "camera_from_target": cam},
        {"base_from_gripper": cam, "camera_from_target": cam}]});
    assert!(run(&write("two.json", two)).contains("at least 3 pairs"));
    let both = serde_json::json!({"pairs": [{"joints_rad": [0, 0, 0, 0, 0, 0], "base_from_gripper": cam,
        "camera_from_target": cam}]});
    assert!(run(&write("both.json", both)).contains("exactly one of"));
    let scaled = serde_json::json!({"pairs": [{"base_from_gripper": {"translation": [0, 0, 0],
        "rotation_xyzw": [0, 0, 0, 2]}, "camera_from_target": cam}]});
    let t = run(&write("scaled.json", scaled));
    assert!(t.contains("pair 0") && t.contains("unit quaternion"), "{t}");
}

/// `robot run --oracle --can sim`: the scripted expert through the deploy loop completes the task; Ctrl-C
/// (SIGINT) ends the run cleanly after the current step with what was done logged; wrong inputs are refused.
#[test]
fn robot_run_replays_the_oracle_and_stops_cleanly_on_ctrl_c() {
    let tmp = tempfile::tempdir().unwrap();
    let log = tmp.path().join("oracle.jsonl");
    let said =
        ok(&["robot", "run", "--oracle", "--can", "sim", "--task", "pull", "--max-steps", "240", "--log", s(&log)], "");
    assert!(said.contains("1 of 1 episodes succeeded"), "{said}");
    let line = fs::read_to_string(&log).unwrap();
    assert!(line.contains("\"success\":true") && line.contains("\"task\":\"pull\""), "{line}");

    // Ctrl-C during the first of three episodes.
    let stopped = tmp.path().join("stopped.jsonl");
    let child = Command::new(env!("CARGO_BIN_EXE_trihands"))
        .args([
            "robot",
            "run",
            "--oracle",
            "--can",
            "sim",
            "--episodes",
            "3",
            "--max-steps",
            "600",
            "--log",
            s(&stopped),
        ])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(std::time::Duration::from_millis(1500));
    let kill = Command::new("kill").args(["-INT", &child.id().to_string()]).status().unwrap();
    assert!(kill.success());
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "{}", text(&out));
    assert!(text(&out).contains("stopped by the operator"), "{}", text(&out));
    let records = fs::read_to_string(&stopped).unwrap();
    assert_eq!(records.lines().count(), 1, "the run ends with the stopped episode:\n{records}");

    let err = failure(&["robot", "run", "--oracle", "--can", "can0"], "");
    assert!(err.contains("runs from a terminal"), "{err}");
    let err = failure(&["robot", "run", "--oracle", "--can", "sim", "--camera", "head=frames:x"], "");
    assert!(err.contains("`ego` and `wrist`"), "{err}");
    let err = failure(&["robot", "run", "--oracle", "--can", "sim", "--task", "stack"], "");
    assert!(err.contains("pick or pull"), "{err}");
    let err = failure(&["robot", "run", "--can", "sim"], "");
    assert!(err.contains("--checkpoint"), "{err}");
    fs::write(tmp.path().join("taken"), "").unwrap();
    let err = failure(&["robot", "run", "--oracle", "--can", "sim", "--log", s(&tmp.path().join("taken"))], "");
    assert!(err.contains("exists"), "{err}");
}
