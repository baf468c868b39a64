//! `cargo xtask <task>`: project automation.
//!
//! * `ci` — what `.ci/run` runs: format check, layer check, clippy with `-D warnings`, every test, a build of
//!   the opt-in features that CI can compile but not run (SocketCAN), and the `video` feature of
//!   trihands-dataset (system FFmpeg installed by `scripts/install-video-deps.sh`), linted and tested; and
//!   the checks that trihands-geometry works for other projects (`downstream.rs`: the downstream crate, `cargo
//!   package`, `cargo doc` with `-D warnings`); the CLI checked with the policy's `ndarray` backend.
//! * `backends` — the `ndarray` and `wgpu` backends in full: the CLI checked with both, the policy crate linted
//!   with both, and the cross-backend numerics test `backends` run, wgpu on Mesa's lavapipe installed by
//!   `scripts/install-vulkan-deps.sh`. Not part of `ci`: built cold on 2 cores it takes about 50 minutes
//!   (the wgpu/naga/cubecl stack at opt-level 3), which the CI budget does not hold; warm it is a few minutes.
//! * `bench` — runs the criterion benchmarks and prints a table of figures, then the Python reference
//!   measurements (`fixtures/<area>/bench_reference.py`, with `$TRIHANDS_PYTHON_<AREA>`, `$TRIHANDS_PYTHON` or
//!   `python3`) where Python and their packages are available, then every issue's speed target: measured,
//!   target, ratio, met or not (`--no-run` reports the figures already in target/criterion without
//!   benchmarking again).
//! * `fixtures --check` — regenerates the golden fixtures in a scratch copy where Python has the reference
//!   libraries, and compares them numerically with the committed files.
//! * `check-deps` — fails when a crate depends on a crate above its layer, or `dataset`/`robot` reach burn.
//! * `downstream` — the trihands-geometry-as-a-dependency checks of `ci` on their own.

mod bench;
mod deps;
mod downstream;
mod fixtures;

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context, Result, bail};

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let root = workspace_root();
    match args.first().map(String::as_str) {
        Some("ci") => ci(&root),
        Some("backends") => backends(&root),
        Some("bench") => bench::run(&root, &args[1..]),
        Some("fixtures") => fixtures::run(&root, &args[1..]),
        Some("check-deps") => deps::check(&root),
        Some("downstream") => downstream::check(&root),
        _ => {
            eprintln!(
                "usage: cargo xtask <ci | backends | bench [--quick] [--no-run] [-p CRATE] | fixtures --check | check-deps | downstream>"
            );
            bail!("unknown or missing task")
        }
    }
}

/// The repository root (xtask lives one level below it).
fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().map(Path::to_path_buf).unwrap_or_else(|| PathBuf::from("."))
}

/// Runs a command in `dir`, echoing it, and fails if it fails.
pub(crate) fn run_step(dir: &Path, program: &str, args: &[&str]) -> Result<()> {
    run_step_with_env(dir, program, args, &[])
}

/// [`run_step`] with extra environment variables (echoed before the command).
pub(crate) fn run_step_with_env(dir: &Path, program: &str, args: &[&str], env: &[(&str, &str)]) -> Result<()> {
    let vars: String = env.iter().map(|(k, v)| format!("{k}={v:?} ")).collect();
    eprintln!("\n==> {vars}{program} {}", args.join(" "));
    let status = Command::new(program)
        .args(args)
        .envs(env.iter().copied())
        .current_dir(dir)
        .status()
        .with_context(|| format!("could not start {program}"))?;
    if !status.success() {
        bail!("`{program} {}` failed with {status}", args.join(" "));
    }
    Ok(())
}

fn ci(root: &Path) -> Result<()> {
    let start = std::time::Instant::now();
    run_step(root, "cargo", &["fmt", "--all", "--", "--check"])?;
    deps::check(root)?;
    run_step(root, "cargo", &["clippy", "--workspace", "--all-targets", "--", "-D", "warnings"])?;
    run_step(root, "cargo", &["test", "--workspace"])?;
    // The mutation suite again with its output shown, so the log carries its trial count per reader
    // (same features as above: nothing is rebuilt; about 10 s).
    run_step(root, "cargo", &["test", "--workspace", "--test", "mutation", "--", "--nocapture"])?;
    // trihands-geometry as other projects use it: core only, packaged, documented without warnings
    // (its doctests and the public-API listing test ran with the workspace tests above).
    downstream::check(root)?;
    if deps::package_has_feature(root, "trihands-robot", "socketcan")? {
        run_step(root, "cargo", &["check", "-p", "trihands-robot", "--features", "socketcan"])?;
    }
    // The V4L2 camera source only has to build here (pure Rust, no system libraries; CI has no camera).
    if deps::package_has_feature(root, "trihands-robot", "v4l2")? {
        run_step(root, "cargo", &["check", "-p", "trihands-robot", "--features", "v4l2"])?;
    }
    // The optional video decoder builds against the system FFmpeg; the script installs it (idempotent, no apt
    // run when everything is present), then the feature is linted and its tests run against the PyAV golden.
    if deps::package_has_feature(root, "trihands-dataset", "video")? {
        run_step(root, "bash", &["scripts/install-video-deps.sh"])?;
        let video = ["-p", "trihands-dataset", "--features", "video"];
        run_step(root, "cargo", &[&["clippy"][..], &video, &["--all-targets", "--", "-D", "warnings"]].concat())?;
        run_step(root, "cargo", &[&["test"][..], &video].concat())?;
    }
    // The real-data chain with mp4 videos (fixture → triangulate → mano fit → build-human → import-robot); the
    // frames-folder path of the same test runs in the workspace tests above.
    if deps::package_has_feature(root, "trihands-cli", "video")? {
        run_step(root, "bash", &["scripts/install-video-deps.sh"])?;
        run_step(root, "cargo", &["test", "-p", "trihands-cli", "--features", "video", "--test", "cli_chain"])?;
    }
    // The policy's ndarray backend (`--device ndarray`; pure Rust, about a minute); wgpu is `cargo xtask backends`.
    if deps::package_has_feature(root, "trihands-cli", "ndarray")? {
        run_step(root, "cargo", &["check", "-p", "trihands-cli", "--features", "ndarray"])?;
    }
    eprintln!("\nxtask ci: all steps passed in {:.1} min", start.elapsed().as_secs_f64() / 60.0);
    Ok(())
}

/// The policy's `ndarray` and `wgpu` backends in full (see the module docs for why this is not in `ci`).
fn backends(root: &Path) -> Result<()> {
    let start = std::time::Instant::now();
    // The policy's other backends (`--device ndarray|wgpu`; flex is the default, tested by `ci`). CUDA is not
    // built here: its build downloads an LLVM bundle (see the README). One feature set, `ndarray,wgpu`, serves
    // the CLI check, the lint and the test, so burn's backend crates are checked once and built once.
    if deps::package_has_feature(root, "trihands-cli", "ndarray")?
        && deps::package_has_feature(root, "trihands-cli", "wgpu")?
    {
        run_step(root, "cargo", &["check", "-p", "trihands-cli", "--features", "ndarray,wgpu"])?;
    }
    // Cross-backend numerics (forward, loss, gradients, one step: flex vs ndarray vs wgpu). Without a GPU, wgpu
    // runs on Mesa's lavapipe, which the script installs (idempotent, no apt run when present).
    if deps::package_has_feature(root, "trihands-policy", "ndarray")?
        && deps::package_has_feature(root, "trihands-policy", "wgpu")?
    {
        let backends = ["-p", "trihands-policy", "--features", "ndarray,wgpu"];
        run_step(root, "cargo", &[&["clippy"][..], &backends, &["--all-targets", "--", "-D", "warnings"]].concat())?;
        run_step(root, "bash", &["scripts/install-vulkan-deps.sh"])?;
        run_step(root, "cargo", &[&["test"][..], &backends, &["--test", "backends", "--", "--nocapture"]].concat())?;
    }
    eprintln!("\nxtask backends: all steps passed in {:.1} min", start.elapsed().as_secs_f64() / 60.0);
    Ok(())
}
