//! `trihands policy`: train, run and inspect the cotrained flow-matching policy.
//!
//! `train` and `act --observation` are thin callers of `trihands_pipeline::{train, act}` on training sets
//! and observation files; `train-synthetic` and `act` without an observation use the built-in synthetic
//! imitation task (`trihands_policy::synthetic`), for smoke tests and latency.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use indicatif::{ProgressBar, ProgressStyle};
use trihands_policy::config::{EgoBridgeConfig, PAPER_TOTAL_PARAMS};
use trihands_policy::device::parse_device;
use trihands_policy::synthetic::SyntheticTask;
use trihands_policy::train::{CheckpointTarget, StepLog, inspect_checkpoint_target, step_rng};
use trihands_policy::{Embodiment, Policy, PolicyConfig, PolicyStats, TrainConfig, Trainer, Variant};

use trihands_pipeline::act::{ActConfig, act_on_file};
use trihands_pipeline::config::{ConfigFormat, render};
use trihands_pipeline::presets::{PolicyPreset, VariantName};
use trihands_pipeline::train::{Existing, TrainStageConfig};

use super::limits::{f64_in, usize_in};

/// Upper bound of `--steps`.
const MAX_STEPS: usize = 10_000_000;
/// Upper bound of `--batch` (per embodiment).
const MAX_BATCH: usize = 4096;

/// Arguments of `trihands policy`.
#[derive(clap::Args, Debug)]
pub struct PolicyArgs {
    /// What to do.
    #[command(subcommand)]
    pub command: PolicyCommand,
}

/// Subcommands of `trihands policy`.
#[derive(clap::Subcommand, Debug)]
pub enum PolicyCommand {
    /// Print the parameter breakdown of a configuration.
    Params {
        /// `tiny` or `paper`.
        #[arg(long, default_value = "paper")]
        config: String,
        /// `separate`, `shared`, `cls` or `egobridge`.
        #[arg(long, default_value = "separate")]
        variant: String,
        /// Also estimate the training memory per device (weights, gradients, Adam, weight average,
        /// activations; see `trihands_policy::memory`).
        #[arg(long)]
        memory: bool,
        /// Robot samples per step and device, with --memory.
        #[arg(long, default_value_t = 16)]
        robot_batch: usize,
        /// Human samples per step and device (0: robot-only), with --memory.
        #[arg(long, default_value_t = 16)]
        human_batch: usize,
        /// Precision of weights, gradients and activations, with --memory (Adam's moments stay f32).
        #[arg(long, default_value = "f32", value_parser = ["f32", "bf16"])]
        precision: String,
    },
    /// Train on human and robot training sets (cotraining unless --robot-only) into a run folder: `last/`
    /// (resumable), `best/` (the lowest validation loss on held-out robot episodes), loss.csv, validation.csv,
    /// loss.png. Settings come from --config (JSON or TOML; `--print-config` writes every default) and the
    /// flags below, which override it.
    #[command(
        after_help = "Example:\n  trihands policy train --robot sets/robot --human sets/human --out runs/cotrained --steps 10000\n  trihands policy train --robot demo-out/datasets/robot --human demo-out/datasets/human --wrist-key observation.images.wrist --gripper-key observation.gripper --out runs/demo-sets\n  trihands policy train --print-config > train.json   # edit, then: trihands policy train --config train.json --out runs/a\n\n--out must be absent, empty, or a run this command wrote (replaced only with --force, continued with --resume). A second run with the same --out while one runs is refused."
    )]
    Train(Box<TrainArgs>),
    /// Train on the built-in synthetic imitation task (cotraining unless --robot-only), writing checkpoints.
    ///
    /// --out must be absent, an empty folder, or a trihands checkpoint (replaced only with --force, or when
    /// it is the --resume folder). A file, a symlink, or a folder that is not a trihands checkpoint (or that
    /// holds files trihands did not write) is refused before training starts, and nothing is changed. A
    /// second `policy train` with the same --out while one runs is refused (lock file `.<out>.run.lock`).
    TrainSynthetic {
        /// Checkpoint folder (written atomically with a checksum manifest; also gets loss.csv, validation.csv
        /// and loss.png).
        #[arg(long)]
        out: PathBuf,
        /// Replace an existing trihands checkpoint at --out.
        #[arg(long)]
        force: bool,
        /// `tiny` or `paper`.
        #[arg(long, default_value = "tiny")]
        config: String,
        /// `separate`, `shared`, `cls` or `egobridge`.
        #[arg(long, default_value = "separate")]
        variant: String,
        /// Optimisation steps (1 to 10 000 000).
        #[arg(long, default_value_t = 300, value_parser = usize_in(1, MAX_STEPS))]
        steps: usize,
        /// Minibatch size per embodiment (1 to 4096).
        #[arg(long, default_value_t = 16, value_parser = usize_in(1, MAX_BATCH))]
        batch: usize,
        /// Train on robot data only (the other arm of every comparison).
        #[arg(long)]
        robot_only: bool,
        /// Seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Peak LR of the vision tower (finite, 0 to 1).
        #[arg(long, default_value_t = 3e-5, value_parser = f64_in(0.0, false, 1.0))]
        lr_vision: f64,
        /// Peak LR of the rest (finite, 0 to 1).
        #[arg(long, default_value_t = 3e-4, value_parser = f64_in(0.0, false, 1.0))]
        lr: f64,
        /// Save a checkpoint every this many steps (0: only at the end).
        #[arg(long, default_value_t = 100)]
        ckpt_every: usize,
        /// Validate on held-out synthetic episodes every this many steps (0: never).
        #[arg(long, default_value_t = 50)]
        val_every: usize,
        /// Resume from this checkpoint folder instead of starting fresh.
        #[arg(long)]
        resume: Option<PathBuf>,
        /// `flex` (default), `ndarray`, `wgpu`, `cuda[:N]`.
        #[arg(long, default_value = "flex")]
        device: String,
    },
    /// Sample an action chunk from a checkpoint: for an observation file (--observation: the chunk in robot
    /// units, as JSON), or for a synthetic observation, timed.
    Act {
        /// Observation file (JSON: ego_image, wrist_image, camera_from_tcp, gripper_fraction; see
        /// `trihands_pipeline::act`). Needs a --checkpoint trained by `policy train`.
        #[arg(long, requires = "checkpoint")]
        observation: Option<PathBuf>,
        /// Write the chunk JSON here (default: stdout), with --observation.
        #[arg(long, requires = "observation")]
        chunk_out: Option<PathBuf>,
        /// Robot training set whose normaliser decodes the chunk (index into the run's robot sets).
        #[arg(long, default_value_t = 0)]
        robot_set: usize,
        /// Sample from zero noise (the flow's deterministic sample), with --observation.
        #[arg(long)]
        zero_noise: bool,
        /// Checkpoint folder (omit for a random `--config` model).
        #[arg(long)]
        checkpoint: Option<PathBuf>,
        /// `tiny` or `paper` (without --checkpoint).
        #[arg(long, default_value = "tiny")]
        config: String,
        /// `human` or `robot`.
        #[arg(long, default_value = "robot")]
        embodiment: String,
        /// Seed of the observation and the noise.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Timed repetitions (1 to 100 000).
        #[arg(long, default_value_t = 5, value_parser = usize_in(1, 100_000))]
        repeats: usize,
        /// `flex` (default), `ndarray`, `wgpu`, `cuda[:N]`.
        #[arg(long, default_value = "flex")]
        device: String,
    },
}

fn config_named(name: &str, variant: &str) -> anyhow::Result<PolicyConfig> {
    let c = match name {
        "tiny" => PolicyConfig::tiny(),
        "paper" => PolicyConfig::paper(),
        other => anyhow::bail!("unknown config `{other}` (tiny, paper)"),
    };
    let v = match variant {
        "separate" | "ours" => Variant::Separate,
        "shared" | "pi0" => Variant::SharedHeads,
        "cls" => Variant::ClsToken,
        "egobridge" => Variant::EgoBridge(EgoBridgeConfig::default()),
        other => anyhow::bail!("unknown variant `{other}` (separate, shared, cls, egobridge)"),
    };
    Ok(c.with_variant(v))
}

fn embodiment_named(name: &str) -> anyhow::Result<Embodiment> {
    match name {
        "human" => Ok(Embodiment::Human),
        "robot" => Ok(Embodiment::Robot),
        other => anyhow::bail!("unknown embodiment `{other}` (human, robot)"),
    }
}

/// Runs `trihands policy`.
pub fn run(args: &PolicyArgs) -> anyhow::Result<()> {
    match &args.command {
        PolicyCommand::Params { config, variant, memory, robot_batch, human_batch, precision } => {
            let c = config_named(config, variant)?;
            let b = c.param_breakdown();
            println!("vision tower (SigLIP)   {:>15}", b.vision_tower);
            println!("projector               {:>15}", b.projector);
            println!("cls pooling             {:>15}", b.cls_pool);
            println!("backbone (3 experts)    {:>15}", b.backbone);
            println!("action-time MLP         {:>15}", b.time_mlp);
            println!("embodiment heads        {:>15}", b.heads);
            println!("total                   {:>15}", b.total());
            if config == "paper" {
                println!(
                    "paper's stated total    {PAPER_TOTAL_PARAMS:>15} (difference {})",
                    PAPER_TOTAL_PARAMS as i64 - b.total() as i64
                );
            }
            if *memory {
                print_memory(&c, *robot_batch, *human_batch, precision);
            }
            Ok(())
        }
        PolicyCommand::Train(a) => train_sets(a),
        PolicyCommand::TrainSynthetic {
            out,
            force,
            config,
            variant,
            steps,
            batch,
            robot_only,
            seed,
            lr_vision,
            lr,
            ckpt_every,
            val_every,
            resume,
            device,
        } => {
            // One training run per --out at a time: a second one is refused here, before any work.
            let _run_lock = trihands_geometry::output::OutputLock::acquire(out, "run")
                .with_context(|| format!("--out {}", out.display()))?;
            check_out(out, resume.as_deref(), *force)?;
            let dev = parse_device(device)?;
            let mut trainer = match resume {
                Some(dir) => Trainer::resume(dir, &dev).with_context(|| format!("resuming from {}", dir.display()))?,
                None => {
                    let c = config_named(config, variant)?;
                    let task = SyntheticTask::new(&c)?;
                    let stats = synthetic_stats(&c, &task)?;
                    let t = TrainConfig {
                        steps: *steps,
                        batch_size: *batch,
                        lr_vision: *lr_vision,
                        lr_rest: *lr,
                        warmup_steps: (*steps / 10).max(1),
                        seed: *seed,
                        cotrain: !robot_only,
                        ..TrainConfig::default()
                    };
                    Trainer::new(c, t, stats, &dev)?
                }
            };
            let mut task = SyntheticTask::new(&trainer.config)?;
            let val: Vec<_> = [Embodiment::Human, Embodiment::Robot]
                .into_iter()
                .map(|e| task.batch(e, 32, &mut step_rng(trainer.train.seed ^ 0xA11CE, e.index())))
                .collect();
            let total = trainer.train.steps;
            let pb = ProgressBar::new(total as u64);
            pb.set_style(ProgressStyle::with_template("{bar:40} {pos}/{len} {msg} [{elapsed_precise}<{eta_precise}]")?);
            pb.set_position(trainer.step as u64);
            let mut val_log = String::from("step,human,robot\n");
            while trainer.step < total {
                let l = trainer.step(&mut task)?;
                pb.set_message(format!(
                    "robot {:.4} human {}",
                    l.robot,
                    l.human.map_or("-".into(), |h| format!("{h:.4}"))
                ));
                pb.inc(1);
                if *val_every > 0 && trainer.step % val_every == 0 {
                    let vh = trainer.validate(&val[..1], 1)?;
                    let vr = trainer.validate(&val[1..], 1)?;
                    val_log.push_str(&format!("{},{vh},{vr}\n", trainer.step));
                    pb.println(format!("step {}: validation loss human {vh:.4} robot {vr:.4}", trainer.step));
                }
                if *ckpt_every > 0 && trainer.step % ckpt_every == 0 {
                    trainer.save_checkpoint(out)?;
                }
            }
            pb.finish();
            trainer.save_checkpoint(out)?;
            trainer.write_loss_csv(&out.join("loss.csv"))?;
            trihands_policy::train::write_atomic(&out.join("validation.csv"), val_log.as_bytes())?;
            plot_losses(&trainer.history, &out.join("loss.png"))?;
            println!("checkpoint, loss.csv, validation.csv and loss.png in {}", out.display());
            Ok(())
        }
        PolicyCommand::Act {
            observation: Some(obs),
            chunk_out,
            checkpoint: Some(checkpoint),
            robot_set,
            zero_noise,
            seed,
            device,
            ..
        } => {
            let config =
                ActConfig { robot_set: *robot_set, seed: *seed, zero_noise: *zero_noise, device: device.clone() };
            let chunk = act_on_file(checkpoint, obs, &config)?;
            let text = serde_json::to_string_pretty(&chunk)? + "\n";
            match chunk_out {
                Some(path) => {
                    super::write_atomic(path, text.as_bytes())?;
                    eprintln!(
                        "{} steps ({} executed) written to {}",
                        chunk.steps.len(),
                        chunk.steps.iter().filter(|s| s.executed).count(),
                        path.display()
                    );
                }
                None => print!("{text}"),
            }
            Ok(())
        }
        PolicyCommand::Act { checkpoint, config, embodiment, seed, repeats, device, .. } => {
            let dev = parse_device(device)?;
            let policy = match checkpoint {
                Some(dir) => Policy::load(dir, &dev)?,
                None => Policy::random(&config_named(config, "separate")?, *seed, &dev)?,
            };
            let e = embodiment_named(embodiment)?;
            let task = SyntheticTask::new(policy.config())?;
            let obs = task.batch(e, 1, &mut step_rng(*seed, 0)).obs;
            let mut chunk = policy.act_seeded(&obs, *seed)?; // warm-up
            let mut times = Vec::new();
            for _ in 0..(*repeats).max(1) {
                let t0 = Instant::now();
                chunk = policy.act_seeded(&obs, *seed)?;
                times.push(t0.elapsed().as_secs_f64() * 1e3);
            }
            times.sort_by(f64::total_cmp);
            for (k, step) in chunk.actions.chunks(chunk.dim).enumerate() {
                let mark = if k < chunk.execute { "*" } else { " " };
                println!("{mark}{k:3} {step:?}");
            }
            println!(
                "median latency {:.2} ms over {} runs ({} Euler steps, * = executed)",
                times[times.len() / 2],
                times.len(),
                policy.config().flow.num_steps
            );
            Ok(())
        }
    }
}

/// Refuses `--out` before any work when saving there would destroy something (see `policy train --help`).
fn check_out(out: &Path, resume: Option<&Path>, force: bool) -> anyhow::Result<()> {
    let target = inspect_checkpoint_target(out).context("--out")?;
    let same = |a: &Path, b: &Path| matches!((a.canonicalize(), b.canonicalize()), (Ok(x), Ok(y)) if x == y);
    if target == CheckpointTarget::Checkpoint && !force && !resume.is_some_and(|r| same(r, out)) {
        bail!(
            "--out {} is already a trihands checkpoint; pass --force to replace it, or --resume it to continue it",
            out.display()
        );
    }
    Ok(())
}

fn synthetic_stats(c: &PolicyConfig, task: &SyntheticTask) -> anyhow::Result<PolicyStats> {
    let batches: Vec<_> = [Embodiment::Human, Embodiment::Robot]
        .into_iter()
        .map(|e| task.batch(e, 512, &mut step_rng(12345, e.index())))
        .collect();
    Ok(PolicyStats {
        human: PolicyStats::from_batches(&batches, c, Embodiment::Human)?,
        robot: PolicyStats::from_batches(&batches, c, Embodiment::Robot)?,
    })
}

/// A log-scale loss curve per embodiment (robot red, human blue), written atomically.
fn plot_losses(history: &[StepLog], path: &Path) -> anyhow::Result<()> {
    let (w, h) = (640u32, 360u32);
    let mut img = image::RgbImage::from_pixel(w, h, image::Rgb([255, 255, 255]));
    let series: Vec<(Vec<f64>, [u8; 3])> = vec![
        (history.iter().map(|l| l.robot).collect(), [200, 30, 30]),
        (history.iter().filter_map(|l| l.human).collect(), [30, 60, 200]),
    ];
    let vals: Vec<f64> = series.iter().flat_map(|(s, _)| s.iter().copied()).filter(|v| *v > 0.0).collect();
    if vals.is_empty() {
        return Ok(());
    }
    let lo = vals.iter().copied().fold(f64::INFINITY, f64::min).ln();
    let hi = vals.iter().copied().fold(f64::NEG_INFINITY, f64::max).ln().max(lo + 1e-6);
    let n = history.len().max(2);
    for (s, color) in &series {
        for (i, v) in s.iter().enumerate() {
            if *v <= 0.0 {
                continue;
            }
            let x = (i as f64 / (n - 1) as f64 * f64::from(w - 1)) as u32;
            let y = ((1.0 - (v.ln() - lo) / (hi - lo)) * f64::from(h - 1)) as u32;
            for dy in 0..2 {
                if let Some(p) = img.get_pixel_mut_checked(x.min(w - 1), (y + dy).min(h - 1)) {
                    *p = image::Rgb(*color);
                }
            }
        }
    }
    let mut png = std::io::Cursor::new(Vec::new());
    img.write_to(&mut png, image::ImageFormat::Png).with_context(|| format!("encoding {}", path.display()))?;
    super::write_atomic(path, png.get_ref())
}

/// Arguments of `trihands policy train`.
#[derive(clap::Args, Debug)]
pub struct TrainArgs {
    /// Run folder (see above).
    #[arg(long, required_unless_present = "print_config")]
    out: Option<PathBuf>,
    /// Stage config file (JSON, or TOML by extension); the flags below override it.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Print the resolved config (every default written out; JSON, or TOML with --print-config toml) and exit.
    #[arg(long, num_args = 0..=1, default_missing_value = "json", value_parser = ["json", "toml"])]
    print_config: Option<String>,
    /// Robot training set (repeatable; replaces the config's list).
    #[arg(long)]
    robot: Vec<PathBuf>,
    /// Human training set (repeatable; replaces the config's list).
    #[arg(long)]
    human: Vec<PathBuf>,
    /// Train on robot data only (the other arm of every comparison).
    #[arg(long)]
    robot_only: bool,
    /// Image feature of the robot sets' ego camera (default `observation.images.head`).
    #[arg(long)]
    ego_key: Option<String>,
    /// Image feature of the robot sets' wrist camera (the demo's sets: `observation.images.wrist`); none by
    /// default.
    #[arg(long)]
    wrist_key: Option<String>,
    /// One-value feature with the robot's gripper opening as a fraction (the demo's sets:
    /// `observation.gripper`); none by default.
    #[arg(long)]
    gripper_key: Option<String>,
    /// Policy architecture: `demo` (32² images), `tiny` (224²) or `paper`.
    #[arg(long, value_parser = ["demo", "tiny", "paper"])]
    preset: Option<String>,
    /// `separate`, `shared`, `cls` or `egobridge`.
    #[arg(long, value_parser = ["separate", "shared", "cls", "egobridge"])]
    variant: Option<String>,
    /// Optimisation steps (1 to 10 000 000).
    #[arg(long, value_parser = usize_in(1, MAX_STEPS))]
    steps: Option<usize>,
    /// Minibatch size per embodiment (1 to 4096).
    #[arg(long, value_parser = usize_in(1, MAX_BATCH))]
    batch: Option<usize>,
    /// Seed.
    #[arg(long)]
    seed: Option<u64>,
    /// `flex` (default), `ndarray`, `wgpu`, `cuda[:N]`.
    #[arg(long)]
    device: Option<String>,
    /// Data-parallel training over these devices, comma-separated (e.g. `cuda:0,cuda:1`): each step's
    /// minibatches are split into equal shares and the gradients reduced onto --device (burn's multi-device
    /// reduction); the batch size must be a multiple of their number.
    #[arg(long, value_delimiter = ',', value_name = "DEVICES")]
    data_parallel: Vec<String>,
    /// Stream images from disk (worker threads, bounded prefetch queue) instead of decoding every image into
    /// memory first: for sets larger than memory. One set per embodiment.
    #[arg(long)]
    stream: bool,
    /// Worker threads of the streaming loader.
    #[arg(long, requires = "stream")]
    loader_workers: Option<usize>,
    /// Start the vision tower from an HF SigLIP `model.safetensors` (its shapes must match the policy's tower).
    #[arg(long, value_name = "FILE")]
    init_vision: Option<PathBuf>,
    /// Replace a previous run at --out.
    #[arg(long, conflicts_with = "resume")]
    force: bool,
    /// Continue the run at --out from its `last/` checkpoint, with the config it was started with.
    #[arg(long)]
    resume: bool,
}

fn parse_named<T: serde::de::DeserializeOwned>(name: &str) -> anyhow::Result<T> {
    Ok(serde_json::from_value(serde_json::Value::String(name.into()))?)
}

/// The config a `policy train` command line resolves to.
fn resolve_train_config(a: &TrainArgs) -> anyhow::Result<TrainStageConfig> {
    let mut c: TrainStageConfig = match &a.config {
        Some(path) => trihands_pipeline::config::load(path)?,
        None => TrainStageConfig::default(),
    };
    if !a.robot.is_empty() {
        c.robot = a.robot.clone();
    }
    if !a.human.is_empty() {
        c.human = a.human.clone();
    }
    if a.robot_only {
        c.train.cotrain = false;
    }
    if let Some(k) = &a.ego_key {
        c.robot_source.ego_key = k.clone();
    }
    if let Some(k) = &a.wrist_key {
        c.robot_source.wrist_key = Some(k.clone());
    }
    if let Some(k) = &a.gripper_key {
        c.robot_source.gripper_key = Some(k.clone());
    }
    if let Some(p) = &a.preset {
        c.preset = parse_named::<PolicyPreset>(p)?;
    }
    if let Some(v) = &a.variant {
        c.variant = parse_named::<VariantName>(v)?;
    }
    if let Some(s) = a.steps {
        c.train.steps = s;
        c.train.warmup_steps = c.train.warmup_steps.min((s / 10).max(1));
    }
    if let Some(b) = a.batch {
        c.train.batch_size = b;
    }
    if let Some(s) = a.seed {
        c.train.seed = s;
    }
    if let Some(d) = &a.device {
        c.device = d.clone();
    }
    if !a.data_parallel.is_empty() {
        c.data_parallel = a.data_parallel.clone();
    }
    if a.stream {
        c.loader.streaming = true;
    }
    if let Some(w) = a.loader_workers {
        c.loader.workers = w;
    }
    if let Some(f) = &a.init_vision {
        c.train.init_vision = Some(f.clone());
    }
    Ok(c)
}

fn train_sets(a: &TrainArgs) -> anyhow::Result<()> {
    let config = resolve_train_config(a)?;
    if let Some(format) = &a.print_config {
        let format = ConfigFormat::named(format)?;
        print!("{}", render(&config, format)?);
        return Ok(());
    }
    let out = a.out.as_deref().context("--out is required")?;
    let existing = if a.resume {
        Existing::Resume
    } else if a.force {
        Existing::Replace
    } else {
        Existing::Refuse
    };
    let pb = ProgressBar::new(config.train.steps as u64);
    pb.set_style(ProgressStyle::with_template("{bar:40} {pos}/{len} {msg} [{elapsed_precise}<{eta_precise}]")?);
    let report = trihands_pipeline::train::train(&config, out, existing, &mut |p| {
        pb.set_length(p.total as u64);
        pb.set_position(p.step as u64);
        pb.set_message(format!(
            "robot {:.4} human {}",
            p.log.robot,
            p.log.human.map_or("-".into(), |h| format!("{h:.4}"))
        ));
        if let Some(v) = p.validation {
            pb.println(format!("step {}: validation loss {v:.4}", p.step));
        }
    })?;
    pb.finish_and_clear();
    plot_losses(&report.history, &out.join("loss.png"))?;
    let (step, loss) = report.best;
    println!(
        "trained on {} robot and {} human samples ({} robot samples held out); best/ holds step {step}{}; \
         last/ resumes; loss.csv, validation.csv and loss.png in {}",
        report.samples.0,
        report.samples.1,
        report.validation_samples,
        if loss.is_finite() {
            format!(" (validation loss {loss:.4})")
        } else {
            " (no validation: the final weights)".into()
        },
        out.display()
    );
    Ok(())
}

fn print_memory(c: &PolicyConfig, robot_batch: usize, human_batch: usize, precision: &str) {
    use trihands_policy::memory::{MemorySetting, Precision, estimate};
    let p = if precision == "bf16" { Precision::Bf16 } else { Precision::F32 };
    let setting = MemorySetting { robot_batch, human_batch, weights: p, activations: p, ema: true };
    let e = estimate(c, &setting);
    let gib = |b: u64| b as f64 / (1u64 << 30) as f64;
    println!("\ntraining memory per device, batch {robot_batch} robot + {human_batch} human, {precision}:");
    println!("weights                 {:>12.2} GiB", gib(e.weight_bytes));
    println!("gradients               {:>12.2} GiB", gib(e.gradient_bytes));
    println!("Adam moments (f32)      {:>12.2} GiB", gib(e.optimizer_bytes));
    println!("weight average          {:>12.2} GiB", gib(e.ema_bytes));
    println!("activations, robot      {:>12.2} GiB", gib(e.robot_activation_bytes));
    println!("activations, human      {:>12.2} GiB", gib(e.human_activation_bytes));
    println!("total                   {:>12.2} GiB", gib(e.total_bytes()));
    for card in [24u64, 40, 80] {
        let fits = e.total_bytes() <= card << 30;
        println!("fits a {card} GB card:       {}", if fits { "yes" } else { "no" });
    }
    println!(
        "(an estimate of what an unfused implementation keeps for the backward pass; see trihands_policy::memory)"
    );
}
