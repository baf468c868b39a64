//! Every reader under test, with its seeds: committed fixtures (`fixtures/`) and files the crates write.

use std::path::{Path, PathBuf};

use trihands_dataset::stats::{OutlierMode, Scaling, Shard, StatsFile, StatsShard};
use trihands_dataset::trainset::{BuildConfig, RobotImportConfig, TrainSet, import_robot, shard_stats};
use trihands_dataset::{HumanEpisode, LeRobotDataset};
use trihands_geometry::Pose;

use crate::harness::{Format, Reader, Seed};

fn fixtures() -> PathBuf {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../fixtures")).to_path_buf()
}

fn err<E: std::fmt::Debug>(r: Result<impl Sized, E>) -> Result<(), String> {
    r.map(drop).map_err(|e| format!("{e:?}"))
}

fn format_of(path: &Path) -> Format {
    match path.extension().and_then(|e| e.to_str()).unwrap_or("") {
        "json" => Format::Json,
        "jsonl" => Format::Jsonl,
        "csv" => Format::Csv,
        "urdf" | "xml" => Format::Xml,
        "npy" => Format::Npy,
        "pkl" => Format::Pickle,
        _ => Format::Binary,
    }
}

/// The files of a folder seed (videos excepted: no reader here decodes them), formats from extensions.
fn dir_seed(root: &Path) -> Seed {
    let mut files = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).expect("read_dir") {
            let p = e.expect("entry").path();
            if p.is_dir() {
                stack.push(p);
            } else if p.extension().is_none_or(|x| x != "mp4") {
                let rel = p.strip_prefix(root).expect("prefix").to_string_lossy().into_owned();
                files.push((rel, format_of(&p)));
            }
        }
    }
    files.sort_by(|a, b| a.0.cmp(&b.0));
    Seed { path: root.to_path_buf(), files, resign: None }
}

fn file_seed(path: PathBuf) -> Seed {
    let f = format_of(&path);
    Seed::file(path, f)
}

/// Rewrites a dataset's checksum manifest for its current files.
fn resign_dataset(root: &Path) {
    let _ = trihands_dataset::integrity::write_manifest(root);
}

/// Rewrites a stats shard's checksum line for its current body.
fn resign_shard(path: &Path) {
    let Ok(bytes) = std::fs::read(path) else { return };
    let magic = format!("{}\n", trihands_dataset::stats::SHARD_FORMAT);
    let line = magic.len() + "sha256 ".len() + 65;
    if bytes.len() < line || !bytes.starts_with(magic.as_bytes()) {
        return;
    }
    let sum = trihands_geometry::integrity::sha256_hex(&bytes[line..]);
    let mut out = format!("{magic}sha256 {sum}\n").into_bytes();
    out.extend_from_slice(&bytes[line..]);
    let _ = std::fs::write(path, out);
}

/// Rewrites a checkpoint manifest's checksums for the current files (when the manifest still parses).
fn resign_checkpoint(dir: &Path) {
    let mpath = dir.join(trihands_policy::train::MANIFEST_FILE);
    let Ok(text) = std::fs::read_to_string(&mpath) else { return };
    let Ok(mut m) = serde_json::from_str::<serde_json::Value>(&text) else { return };
    let Some(files) = m.get_mut("files").and_then(|f| f.as_object_mut()) else { return };
    for (name, sum) in files.iter_mut() {
        if let Ok(s) = trihands_geometry::integrity::sha256_file(&dir.join(name)) {
            *sum = serde_json::Value::String(s);
        }
    }
    let _ = std::fs::write(&mpath, m.to_string());
}

fn npy_seed(dir: &Path) -> PathBuf {
    let header = "{'descr': '<f8', 'fortran_order': False, 'shape': (3, 4), }";
    let mut h = header.to_string();
    while !(10 + h.len() + 1).is_multiple_of(64) {
        h.push(' ');
    }
    h.push('\n');
    let mut bytes = b"\x93NUMPY\x01\x00".to_vec();
    bytes.extend_from_slice(&(h.len() as u16).to_le_bytes());
    bytes.extend_from_slice(h.as_bytes());
    for i in 0..12 {
        bytes.extend_from_slice(&(i as f64 * 0.5).to_le_bytes());
    }
    let p = dir.join("a.npy");
    std::fs::write(&p, bytes).expect("npy");
    p
}

fn keypoint_seeds(dir: &Path) -> Vec<PathBuf> {
    let frame = |f: usize| -> Vec<Option<[f64; 3]>> {
        (0..21).map(|k| (k != 5).then_some([0.01 * k as f64, 0.02 + 0.001 * f as f64, 0.4])).collect()
    };
    let json = serde_json::json!({"order": "ego_exo4d", "frames": (0..4).map(frame).collect::<Vec<_>>()});
    let jp = dir.join("keypoints.json");
    std::fs::write(&jp, json.to_string()).expect("json");
    let mut csv = String::from("frame");
    for k in 0..21 {
        csv.push_str(&format!(",x{k},y{k},z{k}"));
    }
    csv.push('\n');
    for f in 0..4 {
        csv.push_str(&f.to_string());
        for p in frame(f) {
            match p {
                Some([x, y, z]) => csv.push_str(&format!(",{x},{y},{z}")),
                None => csv.push_str(",,,"),
            }
        }
        csv.push('\n');
    }
    let cp = dir.join("keypoints.csv");
    std::fs::write(&cp, csv).expect("csv");
    vec![jp, cp]
}

fn human_episodes_seed(dir: &Path) -> PathBuf {
    let pose = |t: usize| serde_json::json!([0.3 + 0.01 * t as f64, 0.0, 0.5, 1.0, 0.0, 0.0, 0.0]);
    let ep = |n: usize| {
        serde_json::json!({
            "task": "stir",
            "camera_from_tool": (0..n).map(pose).collect::<Vec<_>>(),
            "world_from_camera": (0..n).map(|_| serde_json::json!([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])).collect::<Vec<_>>(),
        })
    };
    let p = dir.join("human_episodes.json");
    std::fs::write(&p, serde_json::json!({"fps": 30, "episodes": [ep(40), ep(33)]}).to_string()).expect("write");
    p
}

fn replay_seed(dir: &Path) -> PathBuf {
    use trihands_robot::executor::{PoseRecord, ReplayFile, StepRecord};
    let step = |k: usize| StepRecord {
        camera_from_tcp: PoseRecord::from_pose(&Pose::translation(0.1 + 0.001 * k as f64, 0.0, 0.4)),
        grasp: trihands_robot::Grasp::NoOp,
    };
    let replay = ReplayFile {
        base_from_camera: PoseRecord::from_pose(&Pose::translation(0.0, 0.0, 0.5)),
        policy_rate_hz: 30.0,
        chunks: vec![(0..8).map(step).collect(), (0..8).map(step).collect()],
    };
    let p = dir.join("replay.json");
    std::fs::write(&p, serde_json::to_string_pretty(&replay).expect("json")).expect("write");
    p
}

fn rollouts_seed(dir: &Path) -> PathBuf {
    use trihands_sim::rollout::{RolloutRecord, write_rollouts};
    let rec = |e: u64| RolloutRecord {
        policy: "cotrained".into(),
        task: "pick".into(),
        environment: if e.is_multiple_of(2) { "train".into() } else { "test".into() },
        episode: e,
        seed: 100 + e,
        success: e.is_multiple_of(3),
        steps: 40 + e,
        reason: (!e.is_multiple_of(3)).then(|| "timeout".into()),
        train_seed: Some(e % 2),
        grasp_offset_m: (!e.is_multiple_of(3)).then_some([0.01 * e as f64, -0.02, 0.0]),
    };
    let p = dir.join("rollouts.jsonl");
    write_rollouts(&p, &(0..6).map(rec).collect::<Vec<_>>()).expect("rollouts");
    p
}

fn take_seed(dir: &Path) -> PathBuf {
    use trihands_triangulation::synthetic::{SceneConfig, generate};
    let take = generate(&SceneConfig { num_frames: 6, num_exo: 3, ..SceneConfig::default() }).expect("take").take;
    let p = dir.join("take-a");
    trihands_triangulation::io::write_trihands_take(&take, &p).expect("write take");
    p
}

fn trainset_seed(dir: &Path) -> (TrainSet, PathBuf) {
    let src = LeRobotDataset::open(&fixtures().join("dataset/lerobot-tiny")).expect("lerobot-tiny");
    let set = import_robot(&src, &RobotImportConfig::default(), &BuildConfig::default()).expect("import");
    let p = dir.join("trainset");
    set.write(&p).expect("write set");
    (set, p)
}

fn checkpoint_seed(dir: &Path) -> PathBuf {
    use trihands_policy::batch::PolicyStats;
    use trihands_policy::{PolicyConfig, TrainConfig, Trainer};
    let c = PolicyConfig::tiny();
    let stats = PolicyStats::identity(&c);
    let t = Trainer::new(c, TrainConfig { steps: 2, batch_size: 2, ..TrainConfig::default() }, stats, &device())
        .expect("trainer");
    let p = dir.join("ckpt");
    t.save_checkpoint(&p).expect("save");
    p
}

fn device() -> trihands_policy::burn::prelude::Device {
    trihands_policy::device::parse_device("flex").expect("flex device")
}

/// Every reader and its seeds (written into `dir`).
pub fn all(dir: &Path) -> Vec<Reader> {
    let fx = fixtures();
    let calib = fx.join("geometry/calib");
    let (set, set_dir) = trainset_seed(dir);
    let shard_path = dir.join("whole.shard");
    shard_stats(&set, Shard::WHOLE, OutlierMode::Drop, Scaling::MeanCentred)
        .expect("shard")
        .save(&shard_path)
        .expect("save shard");
    let stats_json = dir.join("stats.json");
    set.stats.save(&stats_json).expect("stats json");
    let manifest = dir.join("takes.txt");
    std::fs::write(&manifest, "# takes\ntake-a\n\nsub/take-b  # second\n").expect("manifest");
    let take = take_seed(dir);
    let ckpt = checkpoint_seed(dir);
    let pickles: Vec<Seed> = ["tiny_py2.pkl", "tiny_py3_p2.pkl", "tiny_py3_p4.pkl", "chumpy_model.pkl"]
        .iter()
        .map(|f| file_seed(fx.join("mano/pickles").join(f)))
        .collect();
    vec![
        Reader {
            name: "calib: gopro_calibs.csv",
            seeds: vec![file_seed(calib.join("gopro_calibs.csv")), file_seed(calib.join("gopro_calibs_mps_test.csv"))],
            trials: 300,
            read: Box::new(|p| err(trihands_geometry::calib::gopro::read_gopro_calibs(p))),
        },
        Reader {
            name: "calib: online_calibration.jsonl",
            seeds: vec![
                file_seed(calib.join("online_calibration.jsonl")),
                file_seed(calib.join("online_calibration_v1_0.jsonl")),
                file_seed(calib.join("online_calibration_legacy.jsonl")),
            ],
            trials: 300,
            read: Box::new(|p| err(trihands_geometry::calib::aria::read_online_calibrations(p))),
        },
        Reader {
            name: "calib: device calibration json",
            seeds: vec![file_seed(calib.join("device_calibration.json"))],
            trials: 300,
            read: Box::new(|p| err(trihands_geometry::calib::aria::read_device_calibration(p))),
        },
        Reader {
            name: "calib: trajectory csv",
            seeds: vec![
                file_seed(calib.join("closed_loop_trajectory.csv")),
                file_seed(calib.join("closed_loop_trajectory_ecef.csv")),
            ],
            trials: 300,
            read: Box::new(|p| err(trihands_geometry::calib::ClosedLoopTrajectory::read(p))),
        },
        Reader {
            name: "calib: detect and read",
            seeds: vec![
                file_seed(calib.join("gopro_calibs.csv")),
                file_seed(calib.join("online_calibration.jsonl")),
                file_seed(calib.join("device_calibration.json")),
                file_seed(calib.join("closed_loop_trajectory.csv")),
            ],
            trials: 200,
            read: Box::new(|p| err(trihands_geometry::calib::read_calibration_file(p))),
        },
        Reader {
            name: "take: dir + triangulation",
            seeds: vec![dir_seed(&take)],
            trials: 200,
            read: Box::new(|p| {
                let take = trihands_triangulation::io::read_take(p).map_err(|e| e.to_string())?;
                let cfg = trihands_triangulation::pipeline::TakeConfig::default();
                err(trihands_triangulation::pipeline::triangulate_take(&take, &cfg))
            }),
        },
        Reader {
            name: "take: manifest",
            seeds: vec![Seed::file(manifest, Format::Text)],
            trials: 100,
            read: Box::new(|p| err(trihands_triangulation::io::expand_inputs(p))),
        },
        Reader {
            name: "mano: keypoints json/csv",
            seeds: keypoint_seeds(dir).into_iter().map(file_seed).collect(),
            trials: 300,
            read: Box::new(|p| err(trihands_mano::io::read_keypoints(p))),
        },
        Reader {
            name: "mano: npy",
            seeds: vec![file_seed(npy_seed(dir))],
            trials: 300,
            read: Box::new(|p| err(trihands_mano::npz::parse_npy(&std::fs::read(p).map_err(|e| e.to_string())?))),
        },
        Reader {
            name: "mano: npz",
            seeds: vec![Seed::file(fx.join("mano/synthetic_mano_right.npz"), Format::Binary)],
            trials: 150,
            read: Box::new(|p| err(trihands_mano::npz::read_npz(p))),
        },
        Reader {
            name: "mano: pickle",
            seeds: pickles,
            trials: 300,
            read: Box::new(|p| err(trihands_mano::pickle::unpickle(&std::fs::read(p).map_err(|e| e.to_string())?))),
        },
        Reader {
            name: "mano: model npz/pkl",
            seeds: vec![
                Seed::file(fx.join("mano/synthetic_mano_right.npz"), Format::Binary),
                file_seed(fx.join("mano/pickles/chumpy_model.pkl")),
            ],
            trials: 60,
            read: Box::new(|p| err(trihands_mano::ManoModel::load(p))),
        },
        Reader {
            name: "lerobot v3.0 (foreign)",
            seeds: vec![dir_seed(&fx.join("dataset/lerobot-tiny"))],
            trials: 150,
            read: Box::new(|p| err(LeRobotDataset::open(p))),
        },
        Reader {
            name: "lerobot v2.1 (foreign)",
            seeds: vec![dir_seed(&fx.join("dataset/lerobot-tiny-v21"))],
            trials: 150,
            read: Box::new(|p| err(LeRobotDataset::open(p))),
        },
        Reader {
            name: "trainset (checksummed)",
            seeds: vec![dir_seed(&set_dir), dir_seed(&set_dir).resigned(resign_dataset)],
            trials: 150,
            read: Box::new(|p| {
                let set = TrainSet::open(p).map_err(|e| e.to_string())?;
                set.sample_filter().map_err(|e| e.to_string())?;
                let _ = set.chunk_steps();
                Ok(())
            }),
        },
        Reader {
            name: "stats shard",
            seeds: vec![
                Seed::file(shard_path.clone(), Format::Binary),
                Seed::file(shard_path.clone(), Format::Binary).resigned(resign_shard),
            ],
            trials: 300,
            read: Box::new(|p| {
                let s = StatsShard::load(p).map_err(|e| e.to_string())?;
                err(trihands_dataset::stats::merge_shards(&[s]))
            }),
        },
        Reader {
            name: "stats json",
            seeds: vec![file_seed(stats_json)],
            trials: 300,
            read: Box::new(|p| err(StatsFile::load(p))),
        },
        Reader {
            name: "dataset: human episodes json",
            seeds: vec![file_seed(human_episodes_seed(dir))],
            trials: 200,
            read: Box::new(|p| {
                let (fps, eps): (u32, Vec<HumanEpisode>) =
                    trihands_dataset::trainset::HumanEpisodesFile::load(p).map_err(|e| e.to_string())?;
                let cfg = BuildConfig::default();
                err(trihands_dataset::trainset::build_human(&eps, fps, &cfg, serde_json::Value::Null))
            }),
        },
        Reader {
            name: "checkpoint: Policy::load",
            seeds: vec![dir_seed(&ckpt), dir_seed(&ckpt).resigned(resign_checkpoint)],
            trials: 60,
            read: Box::new(|p| err(trihands_policy::Policy::load(p, &device()))),
        },
        Reader {
            name: "checkpoint: Trainer::resume",
            seeds: vec![dir_seed(&ckpt).resigned(resign_checkpoint)],
            trials: 40,
            read: Box::new(|p| err(trihands_policy::Trainer::resume(p, &device()))),
        },
        Reader {
            name: "robot: replay / chunk file",
            seeds: vec![file_seed(replay_seed(dir))],
            trials: 300,
            read: Box::new(|p| {
                err(trihands_robot::driver::load_replay(p, &trihands_robot::driver::ReplayLimits::default()))
            }),
        },
        Reader {
            name: "sim: rollout log",
            seeds: vec![file_seed(rollouts_seed(dir))],
            trials: 300,
            read: Box::new(|p| {
                let recs = trihands_sim::rollout::read_rollouts(p).map_err(|e| e.to_string())?;
                err(trihands_sim::rollout::SuccessTable::from_records(&recs, 0.95))
            }),
        },
        Reader {
            name: "robot: URDF",
            seeds: vec![file_seed(fx.join("robot/urdf/piper_ros_moveit_humble/piper_description.urdf"))],
            trials: 150,
            read: Box::new(|p| err(trihands_robot::ArmModel::from_urdf_file(p, "base_link", "link6"))),
        },
    ]
}
