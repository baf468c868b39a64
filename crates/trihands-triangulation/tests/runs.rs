//! Dataset-scale runs (issue 19): duplicate output names are refused before anything runs, failures stop the
//! run unless it keeps going, the exit rule, and resume redoing takes whose outputs are incomplete.

use std::fs;
use std::path::{Path, PathBuf};

use trihands_triangulation::TriangulationError;
use trihands_triangulation::batch::{RunOptions, TakeStatus, run_takes_with};
use trihands_triangulation::io::{parquet_path, summary_path, take_is_complete, write_trihands_take};
use trihands_triangulation::pipeline::TakeConfig;
use trihands_triangulation::synthetic::{SceneConfig, generate};

fn small_take(dir: &Path, name: &str, frames: usize) -> PathBuf {
    let s = generate(&SceneConfig { num_frames: frames, seed: 3, ..SceneConfig::default() }).unwrap();
    let path = dir.join(name);
    write_trihands_take(&s.take, &path).unwrap();
    path
}

fn broken_take(dir: &Path, name: &str) -> PathBuf {
    let t = small_take(dir, name, 2);
    fs::write(t.join("take.json"), "{\"name\": \"bad\", \"ego\": ").unwrap();
    t
}

/// Runs on one rayon thread, so takes run in input order and "the first failure" is well defined.
fn run(inputs: &[PathBuf], out: &Path, keep_going: bool) -> trihands_triangulation::Result<Vec<TakeStatus>> {
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
    pool.install(|| {
        run_takes_with(inputs, out, None, &TakeConfig::default(), RunOptions { keep_going }, &|_| {})
            .map(|s| s.takes.into_iter().map(|t| t.status).collect())
    })
}

#[test]
fn takes_sharing_an_output_name_are_refused_before_anything_runs() {
    let dir = tempfile::tempdir().unwrap();
    fs::create_dir_all(dir.path().join("a")).unwrap();
    fs::create_dir_all(dir.path().join("b")).unwrap();
    let first = small_take(&dir.path().join("a"), "take1", 2);
    small_take(dir.path(), "other", 2);
    let second = small_take(&dir.path().join("b"), "take1", 2);
    let manifest = dir.path().join("manifest.txt");
    fs::write(&manifest, "a/take1\nother\nb/take1\n").unwrap();
    let inputs = trihands_triangulation::io::expand_inputs(&manifest).unwrap();
    let out = dir.path().join("out");
    let err = run(&inputs, &out, true).unwrap_err();
    match &err {
        TriangulationError::DuplicateTakeName { name, first_index, first: f, second_index, second: s } => {
            assert_eq!((name.as_str(), *first_index, *second_index), ("take1", 1, 3));
            assert_eq!((f, s), (&first, &second));
        }
        other => panic!("{other:?}"),
    }
    let msg = err.to_string();
    assert!(msg.contains("a/take1") && msg.contains("b/take1"), "{msg}");
    // Nothing ran: not even the output directory was made.
    assert!(!out.exists());
}

#[test]
fn a_failure_stops_the_run_unless_it_keeps_going() {
    let dir = tempfile::tempdir().unwrap();
    let inputs =
        vec![small_take(dir.path(), "good_a", 2), broken_take(dir.path(), "bad"), small_take(dir.path(), "good_b", 2)];
    let out = dir.path().join("stop");
    let statuses = run(&inputs, &out, false).unwrap();
    assert!(matches!(statuses[0], TakeStatus::Done { .. }), "{statuses:?}");
    assert!(matches!(&statuses[1], TakeStatus::Failed { error } if error.contains("take.json")), "{statuses:?}");
    assert_eq!(statuses[2], TakeStatus::NotRun);
    assert!(!summary_path(&out, "good_b").exists());
    let summary: trihands_triangulation::batch::RunSummary =
        serde_json::from_slice(&fs::read(out.join("run_summary.json")).unwrap()).unwrap();
    assert_eq!((summary.done, summary.failed, summary.not_run), (1, 1, 1));
    assert!(!summary.success());
    assert_eq!(summary.failures().map(|(n, _)| n).collect::<Vec<_>>(), ["bad"]);

    let out = dir.path().join("keep");
    let statuses = run(&inputs, &out, true).unwrap();
    assert!(matches!(statuses[2], TakeStatus::Done { .. }), "{statuses:?}");
    let summary: trihands_triangulation::batch::RunSummary =
        serde_json::from_slice(&fs::read(out.join("run_summary.json")).unwrap()).unwrap();
    assert_eq!((summary.done, summary.failed, summary.not_run), (2, 1, 0));
    assert!(summary.success(), "keep-going with some takes done succeeds");
}

#[test]
fn a_run_in_which_every_take_failed_never_succeeds() {
    let dir = tempfile::tempdir().unwrap();
    let inputs = vec![broken_take(dir.path(), "bad1"), broken_take(dir.path(), "bad2")];
    for keep_going in [false, true] {
        let out = dir.path().join(format!("out-{keep_going}"));
        let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
        let summary = pool
            .install(|| run_takes_with(&inputs, &out, None, &TakeConfig::default(), RunOptions { keep_going }, &|_| {}))
            .unwrap();
        assert!(!summary.success(), "keep_going = {keep_going}: {summary:?}");
        assert_eq!(summary.failed, if keep_going { 2 } else { 1 });
    }
}

#[test]
fn resume_redoes_takes_whose_parquet_is_missing_or_does_not_match_the_summary() {
    let dir = tempfile::tempdir().unwrap();
    let inputs =
        vec![small_take(dir.path(), "t1", 3), small_take(dir.path(), "t2", 3), small_take(dir.path(), "t3", 3)];
    let out = dir.path().join("out");
    let first = run(&inputs, &out, false).unwrap();
    assert!(first.iter().all(|s| matches!(s, TakeStatus::Done { .. })), "{first:?}");
    assert!(take_is_complete(&out, "t1").is_ok());
    // t1: parquet gone; t2: parquet of another take (wrong row count); t3 untouched.
    fs::remove_file(parquet_path(&out, "t1")).unwrap();
    let short_out = dir.path().join("short_out");
    run(&[small_take(dir.path(), "short", 1)], &short_out, false).unwrap();
    fs::copy(parquet_path(&short_out, "short"), parquet_path(&out, "t2")).unwrap();
    let why = take_is_complete(&out, "t2").unwrap_err();
    assert!(why.contains("2 rows") && why.contains("6 hand-frames"), "{why}");
    let again = run(&inputs, &out, false).unwrap();
    assert!(matches!(again[0], TakeStatus::Done { .. }), "{again:?}");
    assert!(matches!(again[1], TakeStatus::Done { .. }), "{again:?}");
    assert_eq!(again[2], TakeStatus::Skipped);
    for name in ["t1", "t2", "t3"] {
        take_is_complete(&out, name).unwrap();
    }
}

#[test]
fn concurrent_runs_on_one_output_one_wins() {
    use trihands_geometry::output::OutputLock;
    let dir = tempfile::tempdir().unwrap();
    let takes = vec![small_take(dir.path(), "t1", 2), small_take(dir.path(), "t2", 2)];
    let out = dir.path().join("out");
    // Another process runs on the same output and shard: refused before any take starts.
    let run_lock = OutputLock::acquire(&out.join("run_summary.json"), "run").unwrap();
    let err = run(&takes, &out, true).unwrap_err();
    assert!(err.to_string().contains("another trihands process"), "{err}");
    assert!(!parquet_path(&out, "t1").exists());
    drop(run_lock);
    // Another run (say, an overlapping shard) is writing take t1: this run reports it failed, does t2.
    let take_lock = OutputLock::acquire(&out.join("t1"), "write").unwrap();
    let statuses = run(&takes, &out, true).unwrap();
    match &statuses[0] {
        TakeStatus::Failed { error } => assert!(error.contains("another trihands process"), "{error}"),
        other => panic!("{other:?}"),
    }
    assert!(matches!(statuses[1], TakeStatus::Done { .. }), "{statuses:?}");
    drop(take_lock);
    // Two runs at once in threads: every take is done exactly once between them, and no lock file is left.
    let results: Vec<_> = std::thread::scope(|s| {
        let a = s.spawn(|| run(&takes, &out, true));
        let b = s.spawn(|| run(&takes, &out, true));
        vec![a.join().unwrap(), b.join().unwrap()]
    });
    assert!(results.iter().any(|r| r.is_ok()), "{results:?}");
    assert!(take_is_complete(&out, "t1").is_ok() && take_is_complete(&out, "t2").is_ok());
    let locks: Vec<String> = fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".lock"))
        .collect();
    assert!(locks.is_empty(), "{locks:?}");
}
