//! `trihands policy`: train, run and inspect the cotrained flow-matching policy.
//!
//! Until the dataset → policy glue lands, `train` and `act` use the built-in synthetic
//! imitation task (`trihands_policy::synthetic`).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use indicatif::{ProgressBar, ProgressStyle};
use trihands_policy::config::{EgoBridgeConfig, PAPER_TOTAL_PARAMS};
use trihands_policy::device::parse_device;
use trihands_policy::synthetic::SyntheticTask;
use trihands_policy::train::{CheckpointTarget, StepLog, inspect_checkpoint_target, step_rng};
use trihands_policy::{Embodiment, Policy, PolicyConfig, PolicyStats, TrainConfig, Trainer, Variant};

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
    },
    /// Train on the synthetic task (cotraining unless --robot-only), writing checkpoints.
    ///
    /// --out must be absent, an empty folder, or a trihands checkpoint (replaced only with --force, or when
    /// it is the --resume folder). A file, a symlink, or a folder that is not a trihands checkpoint (or that
    /// holds files trihands did not write) is refused before training starts, and nothing is changed. A
    /// second `policy train` with the same --out while one runs is refused (lock file `.<out>.run.lock`).
    Train {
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
    /// Sample an action chunk from a checkpoint for a synthetic observation and time it.
    Act {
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
        PolicyCommand::Params { config, variant } => {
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
            Ok(())
        }
        PolicyCommand::Train {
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
        PolicyCommand::Act { checkpoint, config, embodiment, seed, repeats, device } => {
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
