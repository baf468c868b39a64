//! What `trihands` promises about your files (issue 19): `triangulate` exits non-zero when takes fail and
//! refuses duplicate take names.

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
