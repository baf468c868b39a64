//! `trihands dataset verify` and one writer per output (issue 19): checksums of training sets, checkpoints
//! and stats shards are checked and a mismatch names the file; a second writer to an output that another
//! process holds gets an error.

use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn trihands(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_trihands")).args(args).output().expect("the trihands binary runs")
}

fn text(out: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr))
}

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

fn fixture(rel: &str) -> PathBuf {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../fixtures")).join(rel)
}

fn verify(path: &Path) -> (Option<i32>, String) {
    let out = trihands(&["dataset", "verify", s(path)]);
    let t = text(&out);
    assert!(!t.contains("panicked"), "{t}");
    (out.status.code(), t)
}

fn flip(path: &Path) -> Vec<u8> {
    let original = fs::read(path).unwrap();
    let mut b = original.clone();
    let i = b.len() / 2;
    b[i] ^= 0x01;
    fs::write(path, b).unwrap();
    original
}

#[test]
fn dataset_verify_checks_sets_checkpoints_and_shards() {
    let dir = tempfile::tempdir().unwrap();
    let set = dir.path().join("robot");
    let out = trihands(&["dataset", "import-robot", "--input", s(&fixture("dataset/lerobot-tiny")), "--out", s(&set)]);
    assert!(out.status.success(), "{}", text(&out));
    let (code, t) = verify(&set);
    assert_eq!(code, Some(0), "{t}");
    assert!(t.contains("ok  data/chunk-000/file-000.parquet") && t.contains("verified:"), "{t}");
    // A flipped bit in the data: exit 1, the file named.
    let data = set.join("data/chunk-000/file-000.parquet");
    let original = flip(&data);
    let (code, t) = verify(&set);
    assert_eq!(code, Some(1), "{t}");
    assert!(t.contains("file-000.parquet") && t.contains("checksum mismatch"), "{t}");
    fs::write(&data, original).unwrap();
    // A foreign LeRobot dataset: it reads, nothing to verify (exit 2).
    let (code, t) = verify(&fixture("dataset/lerobot-tiny"));
    assert_eq!(code, Some(2), "{t}");
    assert!(t.contains("not verified"), "{t}");
    // Stats shard: verified, then a flip is caught; the stats JSON has no checksum of its own.
    let shard = dir.path().join("s0.shard");
    let out = trihands(&["dataset", "stats", s(&set), "--shard", "0/1", "--out", s(&shard)]);
    assert!(out.status.success(), "{}", text(&out));
    assert_eq!(verify(&shard).0, Some(0));
    flip(&shard);
    let (code, t) = verify(&shard);
    assert_eq!(code, Some(1), "{t}");
    assert!(t.contains("s0.shard"), "{t}");
    assert_eq!(verify(&set.join("meta/trihands_stats.json")).0, Some(2));
    // Something else entirely.
    let (code, t) = verify(dir.path());
    assert_eq!(code, Some(1), "{t}");
    assert!(t.contains("nothing was verified"), "{t}");
}

#[test]
fn dataset_verify_checks_a_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let ck = dir.path().join("ck");
    let out = trihands(&[
        "policy",
        "train-synthetic",
        "--steps",
        "1",
        "--batch",
        "2",
        "--ckpt-every",
        "0",
        "--val-every",
        "0",
        "--out",
        s(&ck),
    ]);
    assert!(out.status.success(), "{}", text(&out));
    let (code, t) = verify(&ck);
    assert_eq!(code, Some(0), "{t}");
    assert!(t.contains("ok  model.bpk") && t.contains("trihands checkpoint"), "{t}");
    flip(&ck.join("model.bpk"));
    let (code, t) = verify(&ck);
    assert_eq!(code, Some(1), "{t}");
    assert!(t.contains("model.bpk") && t.contains("checksum mismatch"), "{t}");
}

#[test]
fn a_second_writer_is_refused_while_another_process_holds_the_output() {
    let dir = tempfile::tempdir().unwrap();
    // This process plays the first writer; the trihands child is the second one.
    let ck = dir.path().join("ck");
    let held = trihands_geometry::output::OutputLock::acquire(&ck, "run").unwrap();
    let out = trihands(&[
        "policy",
        "train-synthetic",
        "--steps",
        "1",
        "--batch",
        "2",
        "--ckpt-every",
        "0",
        "--val-every",
        "0",
        "--out",
        s(&ck),
    ]);
    let t = text(&out);
    assert!(!out.status.success(), "{t}");
    assert!(t.contains("another trihands process") && t.contains(&format!("pid {}", std::process::id())), "{t}");
    assert!(!ck.exists(), "nothing was written");
    drop(held);

    let set = dir.path().join("set");
    let held = trihands_geometry::output::OutputLock::acquire(&set, "write").unwrap();
    let out = trihands(&["dataset", "import-robot", "--input", s(&fixture("dataset/lerobot-tiny")), "--out", s(&set)]);
    assert!(!out.status.success() && text(&out).contains("another trihands process"), "{}", text(&out));
    drop(held);
    let out = trihands(&["dataset", "import-robot", "--input", s(&fixture("dataset/lerobot-tiny")), "--out", s(&set)]);
    assert!(out.status.success(), "{}", text(&out));

    // A killed writer's lock file does not block the next one (the OS lock died with it).
    let mut child = Command::new("sleep").arg("30").spawn().unwrap();
    fs::write(dir.path().join(".ck.run.lock"), format!("{}\n", child.id())).unwrap();
    child.kill().unwrap();
    child.wait().unwrap();
    let out = trihands(&[
        "policy",
        "train-synthetic",
        "--steps",
        "1",
        "--batch",
        "2",
        "--ckpt-every",
        "0",
        "--val-every",
        "0",
        "--out",
        s(&ck),
    ]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(!dir.path().join(".ck.run.lock").exists(), "released on exit");
}
