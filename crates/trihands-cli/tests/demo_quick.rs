//! End to end: `trihands demo --quick` runs every stage and writes well-formed outputs whose reported
//! numbers can be recomputed from the logs.

use std::path::Path;
use std::process::Command;

use trihands_dataset::{LeRobotDataset, TrainSet};
use trihands_sim::rollout::{SuccessTable, read_rollouts};

fn non_empty(path: &Path) {
    let len = std::fs::metadata(path).unwrap_or_else(|e| panic!("{}: {e}", path.display())).len();
    assert!(len > 0, "{} is empty", path.display());
}

fn png(path: &Path) -> image::RgbImage {
    non_empty(path);
    image::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display())).to_rgb8()
}

#[test]
fn quick_demo_runs_every_stage() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("demo");
    let status = Command::new(env!("CARGO_BIN_EXE_trihands"))
        .args(["demo", "--quick", "--out"])
        .arg(&out)
        .status()
        .expect("running trihands demo");
    assert!(status.success(), "trihands demo --quick failed");

    // Geometry.
    for f in ["human_fisheye.png", "human_extent_matched.png", "human_pinhole_100deg.png", "robot_at_matched_depth.png"]
    {
        png(&out.join("geometry").join(f));
    }
    // Robot demonstrations: a LeRobot v3.0 dataset with both tasks, and the imported training set.
    let demos = LeRobotDataset::open(&out.join("robot/demos")).unwrap();
    assert_eq!(demos.info.codebase_version, "v3.0");
    assert_eq!(demos.tasks.len(), 2);
    assert!(demos.frames.len() > 100);
    let robot = TrainSet::open(&out.join("datasets/robot")).unwrap();
    assert_eq!(robot.len(), demos.frames.len());
    assert!(robot.dataset.frames.columns.contains_key("observation.images.head"));
    // Human: triangulation and MANO numbers, and the human training set with images.
    let human_summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("human/summary.json")).unwrap()).unwrap();
    assert!(human_summary["triangulated"].as_u64().unwrap() > 0);
    for v in human_summary["mpjpe_mm"].as_array().unwrap() {
        let mm = v.as_f64().unwrap();
        assert!(mm > 0.0 && mm < 20.0, "MPJPE {mm} mm");
    }
    let human = TrainSet::open(&out.join("datasets/human")).unwrap();
    assert!(!human.is_empty());
    assert!(human.dataset.frames.columns.contains_key("observation.images.ego"));
    assert_eq!(png(&out.join("human/example_extent_matched.png")).width(), 32 * 8);
    png(&out.join("human/example_fisheye_reprojected_hand.png"));
    png(&out.join("datasets/marginals.png"));
    // Policies: checkpoints and loss logs with one row per step.
    for name in ["cotrained", "robot-only"] {
        let ckpt = out.join("policies").join(name);
        for f in ["config.json", "stats.json", "model.bpk", "loss.csv", "validation.csv"] {
            non_empty(&ckpt.join(f));
        }
        let rows = std::fs::read_to_string(ckpt.join("loss.csv")).unwrap().lines().count();
        assert_eq!(rows, 120 + 1, "{name}: loss.csv rows");
    }
    png(&out.join("policies/loss.png"));
    // Evaluation: every episode logged; the report's table is recomputable from the log.
    let records = read_rollouts(out.join("eval/rollouts.jsonl")).unwrap();
    // Per arm and task: 3 unseen, 2 new training-palette layouts, 2 of the demonstrations' own layouts.
    assert_eq!(records.len(), 2 * 2 * (3 + 2 + 2));
    assert_eq!(records.iter().filter(|r| r.environment == "seen").count(), 2 * 2 * 2);
    let table = SuccessTable::from_records(&records, 0.95).unwrap();
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(report.contains(&table.to_markdown()), "report table differs from the one recomputed from the log");
    for section in
        ["## 1.", "## 2.", "## 3.", "## 4.", "## 5.", "## Results", "What this run shows", "Action-path oracle"]
    {
        assert!(report.contains(section), "report lacks {section}");
    }
    png(&out.join("eval/success.png"));
    // One example strip per arm, task and outcome that occurred: three ego frames side by side.
    for r in &records {
        let outcome = if r.success { "success" } else { "failure" };
        let strip = png(&out.join("eval").join(format!("{}_{}_{outcome}.png", r.policy, r.task)));
        assert_eq!((strip.width(), strip.height()), (3 * 32 * 8 + 2 * 6, 32 * 8));
    }

    // A stage runs on its own from the files the earlier stages wrote, with identical results (the
    // evaluation is seeded and the policies are read back from their checkpoints).
    let status = Command::new(env!("CARGO_BIN_EXE_trihands"))
        .args(["demo", "--quick", "--stage", "eval", "--out"])
        .arg(&out)
        .status()
        .expect("running trihands demo --stage eval");
    assert!(status.success(), "trihands demo --stage eval failed");
    let again = read_rollouts(out.join("eval/rollouts.jsonl")).unwrap();
    assert_eq!(again, records, "re-running the evaluation from the checkpoints changed its results");
    assert!(std::fs::read_to_string(out.join("report-eval.md")).unwrap().contains("## Results"));

    // Deploy: the demo's checkpoint closes the loop on the simulated arm in wall time (inference on its own
    // thread), logs its episodes for `eval report` and records them as a LeRobot v3.0 dataset.
    let (rec, log) = (dir.path().join("rollouts"), dir.path().join("robot_run.jsonl"));
    let run = Command::new(env!("CARGO_BIN_EXE_trihands"))
        .args([
            "robot",
            "run",
            "--can",
            "sim",
            "--episodes",
            "2",
            "--max-steps",
            "40",
            "--task",
            "pull",
            "--checkpoint",
        ])
        .arg(out.join("policies/cotrained"))
        .arg("--record")
        .arg(&rec)
        .arg("--log")
        .arg(&log)
        .output()
        .expect("running trihands robot run");
    let said = String::from_utf8_lossy(&run.stdout);
    assert!(run.status.success(), "robot run failed:\n{said}\n{}", String::from_utf8_lossy(&run.stderr));
    assert_eq!(said.matches("200 Hz loop p99 lateness").count(), 2, "{said}");
    let logged = read_rollouts(&log).unwrap();
    assert_eq!(logged.len(), 2);
    assert!(logged.iter().all(|r| r.task == "pull" && r.environment == "test" && r.steps > 0 && r.steps <= 40));
    let rollouts = LeRobotDataset::open(&rec).unwrap();
    assert_eq!((rollouts.info.codebase_version.as_str(), rollouts.episodes.len()), ("v3.0", 2));
    assert_eq!(rollouts.frames.len() as u64, logged.iter().map(|r| r.steps).sum::<u64>());
    for key in ["action", "observation.state", "observation.images.head", "action.joints", "next.success"] {
        assert!(rollouts.feature(key).is_some(), "rollouts lack {key}");
    }
    let report = Command::new(env!("CARGO_BIN_EXE_trihands")).args(["eval", "report"]).arg(&log).output().unwrap();
    assert!(report.status.success() && String::from_utf8_lossy(&report.stdout).contains("| policy |"));

    // The real-camera path (capture threads, resizing to the policy's input) with replayed frames.
    let frames = dir.path().join("frames");
    std::fs::create_dir_all(&frames).unwrap();
    for k in 0..3u8 {
        image::RgbImage::from_pixel(64, 48, image::Rgb([40 * k, 90, 160]))
            .save(frames.join(format!("frame_00000{k}.png")))
            .unwrap();
    }
    let spec = format!("frames:{}", frames.display());
    let run = Command::new(env!("CARGO_BIN_EXE_trihands"))
        .args(["robot", "run", "--can", "sim", "--max-steps", "30", "--checkpoint"])
        .arg(out.join("policies/cotrained"))
        .args(["--camera", &format!("ego={spec}"), "--camera", &format!("wrist={spec}")])
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success() && said.contains("ended after 30 steps"),
        "{said}{}",
        String::from_utf8_lossy(&run.stderr)
    );
}
