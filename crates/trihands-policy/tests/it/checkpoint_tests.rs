//! Checkpoints never destroy what trihands did not write, and corrupt files are caught on load (issue 19).

use std::fs;
use std::path::Path;

use trihands_policy::batch::PolicyStats;
use trihands_policy::train::{
    CheckpointTarget, MANIFEST_FILE, OPTIM_FILE, WEIGHTS_FILE, inspect_checkpoint_target, write_atomic,
};
use trihands_policy::{Policy, PolicyConfig, PolicyError, TrainConfig, Trainer};

use crate::common::dev;

fn trainer() -> Trainer {
    let c = PolicyConfig::tiny();
    let stats = PolicyStats::identity(&c);
    Trainer::new(c, TrainConfig { steps: 2, batch_size: 2, ..TrainConfig::default() }, stats, &dev()).expect("trainer")
}

/// Hidden temporary or old folders and files left next to `dir`'s contents.
fn hidden(dir: &Path) -> Vec<String> {
    fs::read_dir(dir)
        .expect("read dir")
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains(".tmp-") || n.contains(".old-"))
        .collect()
}

#[test]
fn save_refuses_what_is_not_a_trihands_checkpoint_and_keeps_it() {
    let t = trainer();
    let root = tempfile::tempdir().expect("tmp");
    // A folder of the user's.
    let user = root.path().join("results");
    fs::create_dir(&user).expect("mkdir");
    fs::write(user.join("notes.txt"), b"mine").expect("write");
    let err = t.save_checkpoint(&user).expect_err("a user folder is refused");
    assert!(matches!(&err, PolicyError::OutputRefused { path, .. } if path == &user), "{err}");
    assert!(err.to_string().contains("not a trihands checkpoint"), "{err}");
    assert_eq!(fs::read(user.join("notes.txt")).expect("kept"), b"mine");
    // A file.
    let file = root.path().join("model");
    fs::write(&file, b"a file").expect("write");
    let err = t.save_checkpoint(&file).expect_err("a file is refused");
    assert!(err.to_string().contains("is a file"), "{err}");
    assert_eq!(fs::read(&file).expect("kept"), b"a file");
    // A checkpoint that also holds a file trihands did not write.
    let ck = root.path().join("ck");
    t.save_checkpoint(&ck).expect("save");
    assert_eq!(inspect_checkpoint_target(&ck).expect("inspect"), CheckpointTarget::Checkpoint);
    fs::write(ck.join("loss.csv"), b"step\n").expect("auxiliary files are fine");
    t.save_checkpoint(&ck).expect("replace a checkpoint");
    fs::write(ck.join("my-plot.svg"), b"<svg/>").expect("write");
    let err = t.save_checkpoint(&ck).expect_err("a foreign file blocks the replace");
    assert!(err.to_string().contains("my-plot.svg"), "{err}");
    assert!(ck.join("my-plot.svg").is_file() && ck.join(MANIFEST_FILE).is_file());
    // An empty folder is used as is.
    let empty = root.path().join("empty");
    fs::create_dir(&empty).expect("mkdir");
    t.save_checkpoint(&empty).expect("an empty folder is fine");
    assert!(empty.join(MANIFEST_FILE).is_file());
    assert_eq!(hidden(root.path()), Vec::<String>::new());
}

#[cfg(unix)]
#[test]
fn save_refuses_a_symlinked_output() {
    let t = trainer();
    let root = tempfile::tempdir().expect("tmp");
    let real = root.path().join("real");
    t.save_checkpoint(&real).expect("save");
    let link = root.path().join("link");
    std::os::unix::fs::symlink(&real, &link).expect("symlink");
    let err = t.save_checkpoint(&link).expect_err("a symlink is refused");
    assert!(err.to_string().contains("symbolic link"), "{err}");
    assert!(fs::symlink_metadata(&link).expect("link").file_type().is_symlink());
}

#[test]
fn a_flipped_byte_is_caught_on_load_and_resume_naming_the_file() {
    let t = trainer();
    let root = tempfile::tempdir().expect("tmp");
    let ck = root.path().join("ck");
    t.save_checkpoint(&ck).expect("save");
    Policy::load(&ck, &dev()).expect("an intact checkpoint loads");
    Trainer::resume(&ck, &dev()).expect("and resumes");
    let w = ck.join(WEIGHTS_FILE);
    let mut bytes = fs::read(&w).expect("read");
    let k = bytes.len() / 2;
    bytes[k] ^= 0x01;
    fs::write(&w, &bytes).expect("write");
    for err in
        [Policy::load(&ck, &dev()).map(|_| ()).unwrap_err(), Trainer::resume(&ck, &dev()).map(|_| ()).unwrap_err()]
    {
        assert!(matches!(&err, PolicyError::Checksum { path, .. } if path == &w), "{err}");
        assert!(err.to_string().contains("model.bpk"), "{err}");
    }
    // The optimizer state is checked by resume (Policy::load does not read it).
    bytes[k] ^= 0x01;
    fs::write(&w, &bytes).expect("restore");
    let o = ck.join(OPTIM_FILE);
    let mut ob = fs::read(&o).expect("read");
    ob[0] ^= 0x80;
    fs::write(&o, &ob).expect("write");
    Policy::load(&ck, &dev()).expect("weights intact");
    let err = Trainer::resume(&ck, &dev()).map(|_| ()).unwrap_err();
    assert!(err.to_string().contains("optim.bpk"), "{err}");
    // No manifest: not a checkpoint.
    fs::remove_file(ck.join(MANIFEST_FILE)).expect("rm");
    let err = Policy::load(&ck, &dev()).map(|_| ()).unwrap_err();
    assert!(matches!(err, PolicyError::NotACheckpoint { .. }), "{err}");
}

#[test]
fn write_atomic_refuses_directories_and_links() {
    let root = tempfile::tempdir().expect("tmp");
    let d = root.path().join("loss.csv");
    fs::create_dir(&d).expect("mkdir");
    let err = write_atomic(&d, b"x").expect_err("a directory is refused");
    assert!(matches!(err, PolicyError::OutputRefused { .. }), "{err}");
    #[cfg(unix)]
    {
        let target = root.path().join("precious");
        fs::write(&target, b"keep").expect("write");
        let link = root.path().join("validation.csv");
        std::os::unix::fs::symlink(&target, &link).expect("symlink");
        let err = write_atomic(&link, b"x").expect_err("a symlink is refused");
        assert!(err.to_string().contains("symbolic link"), "{err}");
        assert_eq!(fs::read(&target).expect("kept"), b"keep");
    }
    assert_eq!(hidden(root.path()), Vec::<String>::new());
}

#[test]
fn a_zero_batch_is_a_config_error_not_a_panic() {
    let c = PolicyConfig::tiny();
    let stats = PolicyStats::identity(&c);
    let r = Trainer::new(c, TrainConfig { batch_size: 0, ..TrainConfig::default() }, stats, &dev());
    assert!(matches!(r, Err(PolicyError::Config(m)) if m.contains("batch_size")));
}
