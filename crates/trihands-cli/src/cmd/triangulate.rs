//! `trihands triangulate <take-dir | annotation.json | manifest> --out <dir> [--shard i/n]`: multi-view hand
//! triangulation of one take or of every take of a manifest (one path per line), in parallel, skipping takes
//! whose outputs are already complete. Writes `<take>.parquet` and `<take>.summary.json` per take and a
//! `run_summary*.json`. Takes that share an output name are refused before anything runs; a failed take
//! makes the run exit non-zero (see `--keep-going`).

use std::path::PathBuf;

use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};
use trihands_pipeline::config::ConfigFormat;
use trihands_pipeline::triangulate::{RunOptions, Shard, TakeConfig, TakeStatus, takes_in_shard, triangulate};
use trihands_triangulation::io::write_trihands_take;
use trihands_triangulation::select::{InlierCounting, SelectionConfig};
use trihands_triangulation::synthetic::{SceneConfig, generate};

use super::limits::{f64_in, usize_in};

/// How the 95 % rule counts (see the trihands-triangulation crate docs).
#[derive(clap::ValueEnum, Clone, Copy, Debug)]
enum Counting {
    /// A joint passes when it is under the threshold in every subset camera that sees it.
    PerJoint,
    /// Every subset camera has ≥ 95 % of its joints under its threshold.
    PerCamera,
    /// ≥ 95 % of all observations of the subset are under the threshold.
    Pooled,
}

/// Which selection rule (see trihands-triangulation's `plausibility` module).
#[derive(clap::ValueEnum, Clone, Copy, Debug)]
enum Preset {
    /// The paper's rule plus the per-joint plausibility checks (cheirality, depth range, left-out cameras,
    /// bone lengths, velocity): the default.
    Robust,
    /// The paper's rule exactly, every plausibility check off (to reproduce and compare with the paper).
    Paper,
}

/// Arguments of `trihands triangulate`.
#[derive(clap::Args, Debug)]
#[command(after_help = "Exit status: 0 when no take failed. A failed take stops the run (takes not yet started \
are not run) and the exit status is 1, with the failures listed on stderr and in run_summary*.json. With \
--keep-going every take is processed and the exit status is 0 when at least one take is done or was already \
done, 1 when every take failed. A take counts as done on a re-run only when its summary.json and its parquet \
exist and the parquet's row count matches the summary; otherwise it is triangulated again.")]
pub struct TriangulateArgs {
    /// A trihands take directory (take.json + keypoints.jsonl [+ poses.jsonl]), an Ego-Exo4D hand annotation
    /// JSON (…/hand/annotation/<take_uid>.json), or a manifest listing such paths one per line.
    input: Option<PathBuf>,
    /// Output directory.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Process only shard i of n (take k of the manifest belongs to shard k mod n), e.g. `--shard 3/16`.
    #[arg(long)]
    shard: Option<String>,
    /// Keep processing the other takes after a take fails; exit 0 unless every take failed.
    #[arg(long)]
    keep_going: bool,
    /// A config file with the full pipeline configuration (`TakeConfig`, JSON or TOML by extension; every
    /// field optional); the flags below override it.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Print the resolved configuration (every default written out; JSON, or TOML with `--print-config toml`)
    /// and exit.
    #[arg(long, num_args = 0..=1, default_missing_value = "json", value_parser = ["json", "toml"])]
    print_config: Option<String>,
    /// Selection preset: `robust` (default: the paper's rule plus the plausibility checks) or `paper` (the
    /// paper's rule exactly). It sets the plausibility checks of the configuration (after `--config`, before
    /// the flags below).
    #[arg(long, value_enum)]
    preset: Option<Preset>,
    /// Huber scale δ in pixels (finite, > 0, up to 10 000).
    #[arg(long, value_parser = f64_in(0.0, true, 10_000.0))]
    delta_px: Option<f64>,
    /// Longest gap (frames) filled by linear interpolation; 0 disables filling (up to 100 000).
    #[arg(long, value_parser = usize_in(0, 100_000))]
    max_gap: Option<usize>,
    /// Ignore keypoints with a confidence below this (0 to 1).
    #[arg(long, value_parser = f64_in(0.0, false, 1.0))]
    min_confidence: Option<f64>,
    /// Reprojection threshold as a fraction of max(H, W) of each camera (> 0, up to 1).
    #[arg(long, value_parser = f64_in(0.0, true, 1.0))]
    threshold_fraction: Option<f64>,
    /// How the ≥ 95 % of joints rule counts.
    #[arg(long, value_enum)]
    counting: Option<Counting>,
    /// Instead of triangulating, write a synthetic take (Aria ego + 5 exo cameras, two hands) to this directory.
    #[arg(long, value_name = "DIR")]
    make_synthetic: Option<PathBuf>,
    /// Frames of the synthetic take (1 to 100 000).
    #[arg(long, default_value_t = 300, value_parser = usize_in(1, 100_000))]
    synthetic_frames: usize,
}

/// Runs `trihands triangulate`.
pub fn run(args: &TriangulateArgs) -> anyhow::Result<()> {
    if let Some(dir) = &args.make_synthetic {
        let scene = generate(&SceneConfig::noisy_with_outliers(args.synthetic_frames, 7))?;
        write_trihands_take(&scene.take, dir)?;
        println!("wrote synthetic take ({} frames) to {}", args.synthetic_frames, dir.display());
        return Ok(());
    }
    let mut cfg = match &args.config {
        Some(p) => trihands_pipeline::config::load::<TakeConfig>(p)?,
        None => TakeConfig::default(),
    };
    if let Some(p) = args.preset {
        cfg.selection.plausibility = match p {
            Preset::Robust => SelectionConfig::robust().plausibility,
            Preset::Paper => SelectionConfig::paper().plausibility,
        };
    }
    if let Some(d) = args.delta_px {
        cfg.selection.huber.delta_px = d;
    }
    if let Some(g) = args.max_gap {
        cfg.max_gap = g;
    }
    if let Some(c) = args.min_confidence {
        cfg.min_confidence = c;
    }
    if let Some(t) = args.threshold_fraction {
        cfg.selection.threshold_fraction = t;
    }
    if let Some(c) = args.counting {
        cfg.selection.counting = match c {
            Counting::PerJoint => InlierCounting::PerJoint,
            Counting::PerCamera => InlierCounting::PerCamera,
            Counting::Pooled => InlierCounting::Pooled,
        };
    }
    if let Some(format) = &args.print_config {
        let format = ConfigFormat::named(format)?;
        print!("{}", trihands_pipeline::config::render(&cfg, format)?);
        return Ok(());
    }
    let input = args.input.as_ref().context("an input take directory, annotation file or manifest is required")?;
    let out = args.out.as_ref().context("--out <dir> is required")?;
    let shard = args.shard.as_deref().map(Shard::parse).transpose()?;
    let mine = takes_in_shard(input, shard)?;
    let bar =
        if std::env::var_os("SLURM_JOB_ID").is_some() { ProgressBar::hidden() } else { ProgressBar::new(mine as u64) };
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} takes  {elapsed_precise}  {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let options = RunOptions { keep_going: args.keep_going };
    let summary = triangulate(input, out, shard, &cfg, options, &|t| {
        bar.set_message(t.name.clone());
        bar.inc(1);
    })?;
    bar.finish_and_clear();
    for t in &summary.takes {
        match &t.status {
            TakeStatus::Done { hand_frames_in, hand_frames_out } => {
                println!("{}: {hand_frames_out}/{hand_frames_in} hand-frames out", t.name)
            }
            TakeStatus::Skipped => println!("{}: already done, skipped", t.name),
            TakeStatus::Failed { error } => eprintln!("{}: FAILED: {error}", t.name),
            TakeStatus::NotRun => println!("{}: not run (an earlier take failed; --keep-going runs it)", t.name),
        }
    }
    let not_run = if summary.not_run > 0 { format!(", {} not run", summary.not_run) } else { String::new() };
    println!(
        "{} done, {} skipped, {} failed{not_run}; outputs in {}",
        summary.done,
        summary.skipped,
        summary.failed,
        out.display()
    );
    if summary.failed > 0 {
        eprintln!("{} take(s) failed:", summary.failed);
        for (name, error) in summary.failures() {
            eprintln!("  {name}: {error}");
        }
    }
    if !summary.success() {
        let why = if summary.keep_going { "every take failed" } else { "a take failed (--keep-going runs the rest)" };
        anyhow::bail!("{why}; see {}", out.display());
    }
    if summary.failed > 0 {
        eprintln!("continuing past the failures (--keep-going)");
    }
    Ok(())
}
