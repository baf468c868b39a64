//! What `trihands` promises about your files (issue 19): `policy train --out` never destroys what trihands
//! did not write, `triangulate` exits non-zero when takes fail and refuses duplicate take names, `robot replay`
//! checks its file before bring-up, and command-line numbers are range-checked.

use std::fs;
use std::path::Path;
use std::process::{Command, Output};

fn trihands(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_trihands")).args(args).output().expect("the trihands binary runs")
}

fn ok(args: &[&str]) -> String {
    let out = trihands(args);
    assert!(out.status.success(), "{args:?} failed:\n{}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Runs a command that must fail; returns stdout + stderr.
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

fn hidden(dir: &Path) -> Vec<String> {
    fs::read_dir(dir)
        .expect("read dir")
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('.'))
        .collect()
}

const TRAIN: [&str; 10] =
    ["policy", "train-synthetic", "--steps", "1", "--batch", "2", "--ckpt-every", "0", "--val-every", "0"];

fn train(out: &Path, extra: &[&str]) -> Output {
    let mut args: Vec<&str> = TRAIN.to_vec();
    args.extend(["--out", s(out)]);
    args.extend(extra);
    trihands(&args)
}

#[test]
fn policy_train_never_destroys_what_trihands_did_not_write() {
    let root = tempfile::tempdir().expect("tmp");
    // A folder of the user's: refused, untouched.
    let user = root.path().join("results");
    fs::create_dir(&user).expect("mkdir");
    fs::write(user.join("thesis.tex"), b"mine").expect("write");
    for extra in [&[][..], &["--force"][..]] {
        let out = train(&user, extra);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && err.contains("not a trihands checkpoint"), "{err}");
        assert_eq!(fs::read(user.join("thesis.tex")).expect("kept"), b"mine");
        assert_eq!(fs::read_dir(&user).expect("dir").count(), 1);
    }
    // A file: refused, not moved aside.
    let file = root.path().join("weights.bin");
    fs::write(&file, b"a file").expect("write");
    let out = train(&file, &["--force"]);
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("is a file"));
    assert_eq!(fs::read(&file).expect("kept"), b"a file");
    assert_eq!(hidden(root.path()), Vec::<String>::new());

    // A trihands checkpoint: written with its manifest; replaced only with --force.
    let ck = root.path().join("ck");
    let out = train(&ck, &[]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    for f in ["trihands_checkpoint.json", "model.bpk", "config.json", "loss.csv", "validation.csv", "loss.png"] {
        assert!(ck.join(f).is_file(), "{f}");
    }
    let out = train(&ck, &[]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("--force"), "{err}");
    let out = train(&ck, &["--force"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    // Continuing the run in its own folder needs no --force.
    let out = train(&ck, &["--resume", s(&ck)]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    // A checkpoint holding someone else's file is not replaced, even with --force.
    fs::write(ck.join("notes.md"), b"mine").expect("write");
    let out = train(&ck, &["--force"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("notes.md"), "{err}");
    assert!(ck.join("notes.md").is_file());
    assert_eq!(hidden(root.path()), Vec::<String>::new());

    // A flipped byte in the weights is caught by `policy act`, naming the file.
    fs::remove_file(ck.join("notes.md")).expect("rm");
    let w = ck.join("model.bpk");
    let mut bytes = fs::read(&w).expect("read");
    let k = bytes.len() / 3;
    bytes[k] ^= 0x10;
    fs::write(&w, bytes).expect("write");
    let err = failure(&["policy", "act", "--checkpoint", s(&ck), "--repeats", "1"]);
    assert!(err.contains("model.bpk") && err.contains("checksum mismatch"), "{err}");
}

#[test]
fn triangulate_exit_codes_and_duplicate_names() {
    let root = tempfile::tempdir().expect("tmp");
    let good = root.path().join("good");
    ok(&["triangulate", "--make-synthetic", s(&good), "--synthetic-frames", "3"]);
    let bad = root.path().join("bad");
    ok(&["triangulate", "--make-synthetic", s(&bad), "--synthetic-frames", "3"]);
    fs::write(bad.join("take.json"), b"{ not json").expect("corrupt");
    let bad2 = root.path().join("bad2");
    fs::create_dir(&bad2).expect("mkdir");
    fs::write(bad2.join("take.json"), b"[]").expect("corrupt");

    // Every take failed: non-zero, with or without --keep-going.
    let all_bad = root.path().join("all_bad.txt");
    fs::write(&all_bad, "bad\nbad2\n").expect("write");
    let o1 = root.path().join("o1");
    for extra in [&[][..], &["--keep-going"][..]] {
        let mut args = vec!["triangulate", s(&all_bad), "--out", s(&o1)];
        args.extend(extra);
        let text = failure(&args);
        assert!(text.contains("failed") && text.contains("bad:"), "{text}");
    }
    // One failed: non-zero without --keep-going; zero with it, the failure still reported.
    let mixed = root.path().join("mixed.txt");
    fs::write(&mixed, "bad\ngood\n").expect("write");
    let text = failure(&["triangulate", s(&mixed), "--out", s(&root.path().join("o2"))]);
    assert!(text.contains("--keep-going"), "{text}");
    let out = trihands(&["triangulate", s(&mixed), "--out", s(&root.path().join("o3")), "--keep-going"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(err.contains("1 take(s) failed") && err.contains("bad:"), "{err}");
    assert!(root.path().join("o3/good.parquet").is_file());
    // Duplicate output names: refused before anything runs.
    fs::create_dir(root.path().join("x")).expect("mkdir");
    ok(&["triangulate", "--make-synthetic", s(&root.path().join("x/good")), "--synthetic-frames", "2"]);
    let dup = root.path().join("dup.txt");
    fs::write(&dup, "good\nx/good\n").expect("write");
    let o4 = root.path().join("o4");
    let text = failure(&["triangulate", s(&dup), "--out", s(&o4)]);
    assert!(text.contains("share the output name") && text.contains("x/good"), "{text}");
    assert!(!o4.exists());
    // The rule is documented.
    let help = ok(&["triangulate", "--help"]);
    assert!(help.contains("--keep-going") && help.contains("every take failed"), "{help}");
}

#[test]
fn robot_replay_checks_the_file_before_bring_up() {
    let root = tempfile::tempdir().expect("tmp");
    let demo = root.path().join("demo.json");
    ok(&["robot", "replay", "--zero", "v1-6-3", "--demo-seconds", "1", "--write-demo", s(&demo)]);
    let text = fs::read_to_string(&demo).expect("demo");
    let mut v: serde_json::Value = serde_json::from_str(&text).expect("json");
    v["policy_rate_hz"] = serde_json::json!(0.0);
    let bad = root.path().join("rate0.json");
    fs::write(&bad, serde_json::to_string(&v).expect("json")).expect("write");
    let out = failure(&["robot", "replay", "--zero", "v1-6-3", "--file", s(&bad)]);
    assert!(out.contains("policy_rate_hz 0") && out.contains("rate0.json"), "{out}");
    assert!(!out.contains("bring-up:"), "refused before the arm was brought up:\n{out}");
    let run = ok(&["robot", "replay", "--zero", "v1-6-3", "--file", s(&demo)]);
    assert!(run.contains("bring-up:"), "{run}");
}

#[test]
fn command_line_numbers_are_range_checked() {
    let root = tempfile::tempdir().expect("tmp");
    let out = root.path().join("o");
    let o = s(&out);
    let cases: Vec<(Vec<&str>, &str)> = vec![
        // integers: zero and absurd sizes
        (vec!["policy", "train-synthetic", "--out", o, "--batch", "0"], "--batch"),
        (vec!["policy", "train-synthetic", "--out", o, "--batch", "100000000"], "--batch"),
        (vec!["policy", "train-synthetic", "--out", o, "--steps", "0"], "--steps"),
        (vec!["policy", "act", "--repeats", "0"], "--repeats"),
        (vec!["triangulate", "--make-synthetic", o, "--synthetic-frames", "1000000000"], "--synthetic-frames"),
        (vec!["triangulate", "x", "--out", o, "--max-gap", "99999999999"], "--max-gap"),
        (vec!["dataset", "plot-marginals", "--human", o, "--robot", o, "--out", o, "--bins", "0"], "--bins"),
        (vec!["mano", "fit", o, "--model", o, "--out", o, "--pca", "46"], "--pca"),
        // image sizes
        (vec!["undistort", "--calib", o, "--camera", "c", "--fov", "90", "--size", "100000x100000", o, o], "--size"),
        (vec!["undistort", "--calib", o, "--camera", "c", "--fov", "90", "--size", "0x10", o, o], "--size"),
        // floats: NaN, infinities, out of range
        (vec!["policy", "train-synthetic", "--out", o, "--lr", "NaN"], "--lr"),
        (vec!["undistort", "--calib", o, "--camera", "c", "--fov", "0", "--size", "10x10", o, o], "--fov"),
        (vec!["robot", "replay", "--zero", "v1-6-3", "--demo-seconds", "1e9"], "--demo-seconds"),
        (vec!["robot", "fk", "--zero", "v1-6-3", "--joints", "0,0,0,0,0,inf"], "--joints"),
        (vec!["robot", "fk", "--zero", "v1-6-3", "--tcp-offset", "1e300", "--joints", "0,0,0,0,0,0"], "--tcp-offset"),
        (vec!["triangulate", "x", "--out", o, "--delta-px=-1"], "--delta-px"),
        (vec!["eval", "report", o, "--confidence", "1.5"], "--confidence"),
    ];
    for (args, flag) in cases {
        let text = failure(&args);
        assert!(text.contains("invalid value") && text.contains(flag), "{args:?}:\n{text}");
        assert!(!out.exists(), "{args:?} wrote something");
    }
}
