//! criterion bench of the streaming loader (issue 20) on a 1,000,000-frame human training set of 224²
//! images, with the process's peak memory.
//!
//! * The set is a real LeRobot v3.0 training set on disk, built by `build_human` (2,000 episodes of 500
//!   frames of a smooth synthetic tool trajectory, 6D rotations, `H = 30`, so `D = 10`) and written by
//!   `TrainSet::write_with_images` with ego images drawn from a pool of 64 distinct 224² RGB PNGs (colour
//!   gradients with a disc at a different place in each; frame `r` shows pool image
//!   `(7r + e) mod 64` of episode `e`). A 5,000-frame set built the same way stands in for the robot data.
//!   Both are generated once, by a child process (so generation does not count towards this process's
//!   peak memory), into `<target>/trihands-bench/stream_<frames>/`, and reused.
//! * `policy/stream_loader_1m`: one training step's draws (16 robot + 16 human samples, as
//!   `Trainer::step` draws them from `step_rng`) through [`StreamingSource`] with its default options
//!   (2 workers, 4 steps ahead): the loader's delivery rate, in steps (16 + 16 batches) per second.
//! * `policy/stream_train_step_224`: a real training step of the tiny policy at 224² (its 16-token grid
//!   kept by a patch size of 56) fed by the stream, workers included.
//!
//! It also prints the loader's CPU time per step (all threads, from `/proc/self/task/*/schedstat`), since
//! on the shared 2-core machine wall time mostly measures the other load. At the end it prints the peak
//! resident memory (`VmHWM` of `/proc/self/status`), which covers opening
//! (checksum verification and the index of 1 M samples), the workers and both benches.
//! `TRIHANDS_STREAM_BENCH_FRAMES` changes the human set's size (for a quick look; the figure is at
//! the default 1,000,000).

use std::hint::black_box;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use criterion::{Criterion, Throughput};
use trihands_dataset::image::encode_png;
use trihands_dataset::lerobot::{FeatureInfo, ImageCell};
use trihands_dataset::trainset::{BuildConfig, build_human};
use trihands_dataset::{ActionSpace, DatasetError, HumanEpisode, RotationRepr};
use trihands_policy::burn::prelude::Device;
use trihands_policy::data::SourceConfig;
use trihands_policy::stream::{LoaderOptions, StreamData, StreamingSource};
use trihands_policy::train::step_rng;
use trihands_policy::{DataSource, Embodiment, PolicyConfig, PolicyStats, StepPlan, TrainConfig, Trainer};

const EGO: &str = "observation.images.ego";
const POOL: usize = 64;
const EPISODE: usize = 500;
const ROBOT_FRAMES: usize = 5_000;
const GENERATE: &str = "TRIHANDS_STREAM_BENCH_GENERATE";
const BATCH: usize = 16;

fn pool_image(k: usize) -> image::RgbImage {
    let (cx, cy) = (40.0 + 9.0 * k as f32 % 150.0, 60.0 + 5.0 * k as f32 % 110.0);
    image::RgbImage::from_fn(224, 224, |x, y| {
        let (fx, fy) = (x as f32, y as f32);
        let inside = (fx - cx).powi(2) + (fy - cy).powi(2) < 900.0;
        if inside {
            image::Rgb([230, (40 + 3 * k) as u8, 30])
        } else {
            image::Rgb([(x as usize + 2 * k) as u8 / 2, (y as usize + k) as u8 / 2, ((x + y) / 3) as u8])
        }
    })
}

fn episodes(frames: usize, salt: f64) -> Vec<HumanEpisode> {
    let n = frames.div_ceil(EPISODE);
    (0..n)
        .map(|e| {
            let len = EPISODE.min(frames - e * EPISODE);
            let phase = e as f64 * 0.37 + salt;
            HumanEpisode {
                task: "pick up the cup".into(),
                camera_from_tool: (0..len)
                    .map(|t| {
                        let s = t as f64 / 30.0 + phase;
                        nalgebra::Isometry3::from_parts(
                            nalgebra::Translation3::new(0.2 * s.sin(), 0.1 * (1.3 * s).cos(), 0.45 + 0.05 * s.sin()),
                            nalgebra::UnitQuaternion::from_euler_angles(0.3 * s.sin(), 0.2 * s.cos(), 0.1 * s),
                        )
                    })
                    .collect(),
                world_from_camera: vec![nalgebra::Isometry3::identity(); len],
                images: None,
            }
        })
        .collect()
}

/// Writes a training set of `frames` frames with 224² ego images from the pool at `out`.
fn generate_set(out: &Path, frames: usize, salt: f64) -> Result<(), DatasetError> {
    let cfg = BuildConfig { space: ActionSpace { rotation: RotationRepr::SixD }, ..BuildConfig::default() };
    let mut set = build_human(&episodes(frames, salt), 30, &cfg, serde_json::json!({"bench": "stream_loader"}))?;
    let info = FeatureInfo {
        dtype: "image".into(),
        shape: vec![224, 224, 3],
        names: serde_json::json!(["height", "width", "channel"]),
        info: None,
    };
    set.dataset.info.features.insert(0, (EGO.into(), info));
    let pool = (0..POOL).map(|k| encode_png(&pool_image(k))).collect::<Result<Vec<_>, _>>()?;
    set.write_with_images(out, &|_, row| {
        let k = (7 * row + row / EPISODE) % POOL;
        Ok(ImageCell { bytes: pool[k].clone(), path: String::new() })
    })
}

fn generate(dir: &Path, frames: usize) -> Result<(), DatasetError> {
    std::fs::create_dir_all(dir).map_err(|e| DatasetError::InvalidInput(format!("{}: {e}", dir.display())))?;
    let t = Instant::now();
    generate_set(&dir.join("robot"), ROBOT_FRAMES, 100.0)?;
    generate_set(&dir.join("human"), frames, 0.0)?;
    eprintln!("generated {frames} + {ROBOT_FRAMES} frames in {:.0} s", t.elapsed().as_secs_f64());
    Ok(())
}

fn target_dir() -> PathBuf {
    if let Ok(t) = std::env::var("CARGO_TARGET_DIR") {
        return PathBuf::from(t);
    }
    // <target>/<profile>/deps/<bench>
    std::env::current_exe()
        .ok()
        .and_then(|p| p.parent().and_then(Path::parent).and_then(Path::parent).map(Path::to_path_buf))
        .unwrap_or_else(|| PathBuf::from("target"))
}

fn kib(field: &str) -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with(field))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

/// CPU time of every thread of this process, in nanoseconds (`None` without `/proc`).
fn process_cpu_ns() -> Option<u64> {
    let mut total = 0u64;
    for task in std::fs::read_dir("/proc/self/task").ok()?.flatten() {
        let s = std::fs::read_to_string(task.path().join("schedstat")).ok()?;
        total += s.split_whitespace().next()?.parse::<u64>().ok()?;
    }
    Some(total)
}

fn config() -> PolicyConfig {
    let mut c = PolicyConfig::tiny();
    c.vision.image_size = 224;
    c.vision.patch_size = 56;
    c.wrist_image_size = 112;
    for d in [&mut c.human, &mut c.robot] {
        d.action_dim = 10;
        d.proprio_dim = 10;
    }
    c
}

fn main() {
    let frames: usize =
        std::env::var("TRIHANDS_STREAM_BENCH_FRAMES").ok().and_then(|v| v.parse().ok()).unwrap_or(1_000_000);
    if let Ok(dir) = std::env::var(GENERATE) {
        if let Err(e) = generate(Path::new(&dir), frames) {
            eprintln!("generation failed: {e}");
            std::process::exit(1);
        }
        return;
    }
    let dir = target_dir().join("trihands-bench").join(format!("stream_{frames}"));
    if !dir.join("human/meta/trihands_checksums.json").is_file() {
        let _ = std::fs::remove_dir_all(&dir);
        let exe = std::env::current_exe().expect("bench executable");
        let status = Command::new(exe).env(GENERATE, &dir).status().expect("generator");
        assert!(status.success(), "generating {} failed", dir.display());
    }
    let c = config();
    let source = SourceConfig { ego_key: EGO.into(), wrist_key: None, gripper_key: None, relative_positions: false };
    let t = Instant::now();
    let human = StreamData::open(&dir.join("human"), Embodiment::Human, &source, &c).expect("human set");
    let robot = StreamData::open(&dir.join("robot"), Embodiment::Robot, &source, &c).expect("robot set");
    println!(
        "opened {} human + {} robot samples (checksums verified) in {:.1} s; RSS now {} MB",
        human.len(),
        robot.len(),
        t.elapsed().as_secs_f64(),
        kib("VmRSS:").unwrap_or(0) / 1024
    );
    let options = LoaderOptions::default();
    let mut src = StreamingSource::new(Some(human), robot, None, options).expect("source");

    // No plots: the HTML report's PDF backend needs system fonts the CI machines lack.
    let mut crit = Criterion::default().configure_from_args().without_plots();
    let mut g = crit.benchmark_group("policy");
    g.sample_size(10).measurement_time(Duration::from_secs(20)).warm_up_time(Duration::from_secs(3));
    g.throughput(Throughput::Elements(1));
    let seed = 7;
    let mut step = 0usize;
    g.bench_function("stream_loader_1m", |b| {
        b.iter(|| {
            let plan = StepPlan { seed, step, batch_size: BATCH, cotrain: true, steps: usize::MAX };
            src.begin_step(&plan).expect("plan");
            let mut rng = step_rng(seed, step);
            let r = src.sample(Embodiment::Robot, BATCH, &mut rng).expect("robot batch");
            let h = src.sample(Embodiment::Human, BATCH, &mut rng).expect("human batch");
            step += 1;
            black_box((r.obs.ego.data.len(), h.obs.ego.data.len()))
        })
    });
    println!("loader: {:?} over {step} steps", src.stats());
    // CPU time of the whole process (workers included) per step: on the shared machine wall time mostly
    // measures the other load; CPU time / 2 is the wall time two free cores would need.
    let (n, cpu0, wall0) = (200, process_cpu_ns(), Instant::now());
    for _ in 0..n {
        let plan = StepPlan { seed, step, batch_size: BATCH, cotrain: true, steps: usize::MAX };
        src.begin_step(&plan).expect("plan");
        let mut rng = step_rng(seed, step);
        black_box(src.sample(Embodiment::Robot, BATCH, &mut rng).expect("robot batch"));
        black_box(src.sample(Embodiment::Human, BATCH, &mut rng).expect("human batch"));
        step += 1;
    }
    if let (Some(a), Some(b)) = (cpu0, process_cpu_ns()) {
        let cpu_ms = (b - a) as f64 / 1e6 / n as f64;
        println!(
            "loader CPU time per 16 + 16 step: {cpu_ms:.1} ms (all threads; wall {:.1} ms): {:.1} steps/s on 2 free cores",
            wall0.elapsed().as_secs_f64() * 1e3 / n as f64,
            2e3 / cpu_ms
        );
    }
    let train = TrainConfig { steps: 1_000_000, batch_size: BATCH, seed: 1, ..TrainConfig::default() };
    let mut trainer = Trainer::new(c.clone(), train, PolicyStats::identity(&c), &Device::flex()).expect("trainer");
    // A fresh source: the trainer's own seed and steps.
    let human = src.data(Embodiment::Human).expect("human").clone();
    let robot = src.data(Embodiment::Robot).expect("robot").clone();
    drop(src);
    let mut src = StreamingSource::new(Some(human), robot, None, options).expect("source");
    g.bench_function("stream_train_step_224", |b| {
        b.iter(|| black_box(trainer.step(&mut src).map(|l| l.total).expect("step")))
    });
    g.finish();
    println!("train: {:?} over {} steps", src.stats(), trainer.step);
    drop(src);
    crit.final_summary();
    let hwm = kib("VmHWM:").unwrap_or(0);
    println!(
        "max RSS (VmHWM) of the bench process: {:.2} GB ({} MB) for a {frames}-frame human set of 224² PNGs; bound 4 GB: {}",
        hwm as f64 / 1024.0 / 1024.0,
        hwm / 1024,
        if hwm <= 4 * 1024 * 1024 { "met" } else { "NOT met" }
    );
}
