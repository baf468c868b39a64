//! Checksums of datasets, training sets and stats shards, the replace rule for dataset outputs, and one
//! writer at a time per output (issue 19).

use std::path::{Path, PathBuf};

use trihands_dataset::DatasetError;
use trihands_dataset::integrity::{
    CHECKSUMS_FILE, DatasetTarget, Verification, inspect_dataset_target, replace_dataset, verify_dataset,
};
use trihands_dataset::lerobot::{LeRobotDataset, write_v30};
use trihands_dataset::stats::{OutlierMode, Scaling, Shard, StatsShard};
use trihands_dataset::trainset::{BuildConfig, RobotImportConfig, TrainSet, import_robot, shard_stats};

fn fixture(name: &str) -> PathBuf {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../fixtures/dataset")).join(name)
}

fn robot_set() -> TrainSet {
    let src = LeRobotDataset::open(&fixture("lerobot-tiny")).unwrap();
    import_robot(&src, &RobotImportConfig::default(), &BuildConfig::default()).unwrap()
}

fn flip_byte(path: &Path, at: usize) {
    let mut b = std::fs::read(path).unwrap();
    let i = at.min(b.len() - 1);
    b[i] ^= 0x10;
    std::fs::write(path, b).unwrap();
}

#[test]
fn a_written_set_lists_every_file_and_verifies() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("robot");
    robot_set().write(&root).unwrap();
    match verify_dataset(&root).unwrap() {
        Verification::Verified { files, bytes } => {
            for f in
                ["data/chunk-000/file-000.parquet", "meta/info.json", "meta/trihands.json", "meta/trihands_stats.json"]
            {
                assert!(files.iter().any(|g| g == f), "{f} not listed in {files:?}");
            }
            assert!(bytes > 0);
        }
        other => panic!("{other:?}"),
    }
    TrainSet::open(&root).unwrap();
    // No lock file or temporary folder is left next to it.
    let names: Vec<String> =
        std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    assert_eq!(names, ["robot"]);
}

#[test]
fn a_flipped_bit_anywhere_is_a_checksum_error_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("robot");
    robot_set().write(&root).unwrap();
    for rel in ["data/chunk-000/file-000.parquet", "meta/trihands_stats.json", "meta/info.json", "meta/tasks.parquet"] {
        let p = root.join(rel);
        let original = std::fs::read(&p).unwrap();
        flip_byte(&p, original.len() / 2);
        for err in [TrainSet::open(&root).unwrap_err(), LeRobotDataset::open(&root).unwrap_err()] {
            match &err {
                DatasetError::Checksum { path, expected, found } => {
                    assert_eq!(path, &p);
                    assert_ne!(expected, found);
                    assert!(err.to_string().contains(rel), "{err}");
                }
                other => panic!("{rel}: {other:?}"),
            }
        }
        std::fs::write(&p, original).unwrap();
    }
    TrainSet::open(&root).unwrap();
}

#[test]
fn added_missing_and_unchecksummed_files() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("robot");
    robot_set().write(&root).unwrap();
    // A file added under data/ is not silently read.
    let extra = root.join("data/chunk-000/file-001.parquet");
    std::fs::copy(root.join("data/chunk-000/file-000.parquet"), &extra).unwrap();
    let err = TrainSet::open(&root).unwrap_err();
    assert!(matches!(&err, DatasetError::Unverified { path, .. } if path == &extra), "{err:?}");
    std::fs::remove_file(&extra).unwrap();
    // A listed file that is gone.
    let stats = root.join("meta/stats.json");
    let kept = std::fs::read(&stats).unwrap();
    std::fs::remove_file(&stats).unwrap();
    assert!(matches!(TrainSet::open(&root), Err(DatasetError::Io { path, .. }) if path == stats));
    std::fs::write(&stats, kept).unwrap();
    // A training set without the manifest (older trihands) is refused; as a plain LeRobot dataset it reads.
    std::fs::remove_file(root.join(CHECKSUMS_FILE)).unwrap();
    let err = TrainSet::open(&root).unwrap_err();
    assert!(matches!(err, DatasetError::Unverified { .. }), "{err:?}");
    assert!(err.to_string().contains("build it again"), "{err}");
    LeRobotDataset::open(&root).unwrap();
    assert_eq!(verify_dataset(&root).unwrap(), Verification::NoManifest);
}

#[test]
fn foreign_lerobot_datasets_have_no_manifest_and_still_import() {
    for name in ["lerobot-tiny", "lerobot-tiny-v21"] {
        assert_eq!(verify_dataset(&fixture(name)).unwrap(), Verification::NoManifest, "{name}");
        let src = LeRobotDataset::open(&fixture(name)).unwrap();
        import_robot(&src, &RobotImportConfig::default(), &BuildConfig::default()).unwrap();
    }
}

#[test]
fn a_malformed_manifest_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("robot");
    robot_set().write(&root).unwrap();
    let m = root.join(CHECKSUMS_FILE);
    let good = std::fs::read_to_string(&m).unwrap();
    for bad in [
        good.replace("meta/info.json", "../../etc/passwd"),
        good.replace("\"version\": 1", "\"version\": 9"),
        good.replacen("\": \"", "\": \"zz", 3),
        "{".into(),
    ] {
        std::fs::write(&m, &bad).unwrap();
        assert!(TrainSet::open(&root).is_err(), "{bad}");
    }
}

#[test]
fn stats_shards_carry_a_checksum() {
    let dir = tempfile::tempdir().unwrap();
    let set = robot_set();
    let shard = shard_stats(&set, Shard::WHOLE, OutlierMode::Clip, Scaling::MeanCentred).unwrap();
    let p = dir.path().join("s.shard");
    shard.save(&p).unwrap();
    assert_eq!(StatsShard::load(&p).unwrap(), shard);
    let bytes = std::fs::read(&p).unwrap();
    assert!(bytes.starts_with(b"trihands-stats-shard/2\nsha256 "));
    // A flip in the header JSON or in the accumulator values.
    for at in [110, bytes.len() - 3] {
        let mut b = bytes.clone();
        b[at] ^= 1;
        std::fs::write(&p, &b).unwrap();
        match StatsShard::load(&p) {
            Err(e @ DatasetError::Checksum { .. }) => assert!(e.to_string().contains("s.shard"), "{e}"),
            other => panic!("flip at {at}: {other:?}"),
        }
    }
    // A shard of an older trihands (no checksum) is refused with a hint.
    let old = [b"trihands-stats-shard/1\n".as_slice(), &bytes[95..]].concat();
    std::fs::write(&p, old).unwrap();
    let err = StatsShard::load(&p).unwrap_err();
    assert!(matches!(err, DatasetError::Unverified { .. }) && err.to_string().contains("again"), "{err}");
}

#[test]
fn dataset_outputs_replace_only_trihands_datasets() {
    let dir = tempfile::tempdir().unwrap();
    let set = robot_set();
    let out = dir.path().join("set");
    assert_eq!(inspect_dataset_target(&out).unwrap(), DatasetTarget::Absent);
    std::fs::create_dir(&out).unwrap();
    assert_eq!(inspect_dataset_target(&out).unwrap(), DatasetTarget::EmptyDir);
    replace_dataset(&out, |p| set.write(p)).unwrap();
    assert_eq!(inspect_dataset_target(&out).unwrap(), DatasetTarget::Dataset);
    // Replacing a trihands dataset works and leaves nothing hidden behind.
    replace_dataset(&out, |p| set.write(p)).unwrap();
    TrainSet::open(&out).unwrap();
    let names: Vec<String> =
        std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    assert_eq!(names, ["set"]);
    // A failed write puts the previous one back.
    let err = replace_dataset(&out, |_| Err(DatasetError::InvalidInput("boom".into()))).unwrap_err();
    assert!(err.to_string().contains("boom"));
    TrainSet::open(&out).unwrap();
    // A user's file inside it: refused, nothing changed.
    let notes = out.join("notes.txt");
    std::fs::write(&notes, b"mine").unwrap();
    let err = replace_dataset(&out, |p| set.write(p)).unwrap_err();
    assert!(matches!(err, DatasetError::UnsafeOutput { .. }) && err.to_string().contains("notes.txt"), "{err}");
    assert_eq!(std::fs::read(&notes).unwrap(), b"mine");
    std::fs::remove_file(&notes).unwrap();
    // A folder of someone else's, a foreign LeRobot dataset, a file, a symlink: refused.
    let user = dir.path().join("user");
    std::fs::create_dir(&user).unwrap();
    std::fs::write(user.join("thesis.tex"), b"x").unwrap();
    let file = dir.path().join("file");
    std::fs::write(&file, b"x").unwrap();
    let foreign = dir.path().join("foreign");
    let src = LeRobotDataset::open(&fixture("lerobot-tiny")).unwrap();
    write_v30(&src, &foreign, &[]).unwrap();
    std::fs::remove_file(foreign.join(CHECKSUMS_FILE)).unwrap();
    // A committed foreign dataset is only inspected (replace_dataset would put its lock file beside it).
    assert!(matches!(inspect_dataset_target(&fixture("lerobot-tiny")), Err(DatasetError::UnsafeOutput { .. })));
    let mut refused = vec![user.clone(), file.clone(), foreign.clone()];
    #[cfg(unix)]
    {
        let link = dir.path().join("link");
        std::os::unix::fs::symlink(&out, &link).unwrap();
        refused.push(link);
    }
    for p in refused {
        let err = inspect_dataset_target(&p).unwrap_err();
        assert!(matches!(err, DatasetError::UnsafeOutput { .. }), "{}: {err:?}", p.display());
        assert!(replace_dataset(&p, |q| set.write(q)).is_err());
    }
    assert!(user.join("thesis.tex").exists() && file.exists() && foreign.join("meta/info.json").exists());
}

#[test]
fn a_second_writer_to_the_same_output_gets_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("set");
    let set = robot_set();
    // Another writer holds the output (the lock write_v30 takes).
    let held = trihands_geometry::output::OutputLock::acquire(&out, "write").unwrap();
    let err = std::thread::scope(|s| s.spawn(|| set.write(&out).unwrap_err()).join().unwrap());
    assert!(err.to_string().contains("another trihands process"), "{err}");
    assert!(!out.exists());
    drop(held);
    // Two threads racing: exactly one writes it; the other gets an error (locked, or it already exists).
    let results: Vec<_> = std::thread::scope(|s| {
        let a = s.spawn(|| set.write(&out));
        let b = s.spawn(|| set.write(&out));
        vec![a.join().unwrap(), b.join().unwrap()]
    });
    assert_eq!(results.iter().filter(|r| r.is_ok()).count(), 1, "{results:?}");
    TrainSet::open(&out).unwrap();
}

/// Found by the mutation suite: absurd declared shapes and template widths in `info.json` panicked.
#[test]
fn absurd_info_json_values_are_errors() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("tiny");
    let src = fixture("lerobot-tiny");
    for rel in ["meta/info.json", "meta/stats.json", "meta/tasks.parquet", "meta/episodes/chunk-000/file-000.parquet"] {
        std::fs::create_dir_all(root.join(rel).parent().unwrap()).unwrap();
        std::fs::copy(src.join(rel), root.join(rel)).unwrap();
    }
    std::fs::create_dir_all(root.join("data/chunk-000")).unwrap();
    std::fs::copy(src.join("data/chunk-000/file-000.parquet"), root.join("data/chunk-000/file-000.parquet")).unwrap();
    let info_path = root.join("meta/info.json");
    let info: serde_json::Value = serde_json::from_slice(&std::fs::read(&info_path).unwrap()).unwrap();
    let mut shape = info.clone();
    shape["features"]["observation.state"]["shape"] = serde_json::json!([u64::MAX, 2]);
    let mut width = info.clone();
    width["data_path"] = serde_json::json!("data/chunk-{chunk_index:04294967296d}/file-{file_index:03d}.parquet");
    let mut fps = info.clone();
    fps["fps"] = serde_json::json!(4294967296u64);
    for bad in [shape, width, fps] {
        std::fs::write(&info_path, bad.to_string()).unwrap();
        assert!(LeRobotDataset::open(&root).is_err(), "{bad}");
    }
    std::fs::write(&info_path, info.to_string()).unwrap();
    LeRobotDataset::open(&root).unwrap();
}
