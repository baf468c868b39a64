//! `cargo xtask <task>`: project automation.
//!
//! * `ci` — what `.ci/run` runs: format check, layer check, then the whole workspace with every opt-in feature
//!   CI can build ([`CI_FEATURES`]: the `video` chain on the system FFmpeg, SocketCAN, V4L2, and the policy's
//!   `ndarray` and `wgpu` backends, wgpu on Mesa's lavapipe; the libraries are installed by
//!   `scripts/install-video-deps.sh` and `scripts/install-vulkan-deps.sh`) built and tested in one build, the
//!   default build linted with `-D warnings`, and the checks that trihands-geometry works for
//!   other projects (`downstream.rs`: the downstream crate, `cargo package`, `cargo doc` with `-D warnings`).
//!   `TRIHANDS_CI_TIMINGS=1` adds cargo's `--timings` report to the build steps.
//! * `backends` — only the cross-backend numerics test (`backends`: flex vs ndarray vs wgpu on lavapipe), with
//!   `ci`'s feature set so the two share one build.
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

/// The opt-in features `ci` builds and tests together, as `package/feature`, where the package declares them.
///
/// One feature set for the whole workspace: cargo unifies features per build, so every `-p X --features f` step
/// with its own set rebuilt most of the dependency tree again (`wgpu` alone changes the features of serde,
/// hashbrown, chrono and a dozen more crates that nearly everything depends on). Built once with all of them, the
/// video chain, the SocketCAN/V4L2 code and the ndarray/wgpu backends cost only their own crates.
const CI_FEATURES: &[(&str, &str)] = &[
    ("trihands-cli", "video"),
    ("trihands-cli", "socketcan"),
    ("trihands-cli", "v4l2"),
    ("trihands-cli", "ndarray"),
    ("trihands-cli", "wgpu"),
];

fn ci_features(root: &Path) -> Result<String> {
    let mut features = Vec::new();
    for (package, feature) in CI_FEATURES {
        if deps::package_has_feature(root, package, feature)? {
            features.push(format!("{package}/{feature}"));
        }
    }
    Ok(features.join(","))
}

/// `--timings` on the build steps when `TRIHANDS_CI_TIMINGS` is set (cargo writes `target/cargo-timings/`).
fn timings() -> &'static [&'static str] {
    if std::env::var_os("TRIHANDS_CI_TIMINGS").is_some() { &["--timings"] } else { &[] }
}

fn ci(root: &Path) -> Result<()> {
    let start = std::time::Instant::now();
    run_step(root, "cargo", &["fmt", "--all", "--", "--check"])?;
    deps::check(root)?;
    // System libraries of the features below (idempotent: no apt run when everything is present): FFmpeg for
    // `video`, and Mesa's lavapipe, the CPU Vulkan driver that burn's wgpu backend runs on without a GPU.
    run_step(root, "bash", &["scripts/install-video-deps.sh"])?;
    run_step(root, "bash", &["scripts/install-vulkan-deps.sh"])?;
    // The ONNX Runtime library that trihands-hands loads at run time (pinned wheel from PyPI, sha256-checked,
    // into the ignored `.onnxruntime/`; a no-op when present).
    run_step(root, "bash", &["scripts/install-onnxruntime.sh"])?;
    // Lint the default build, which is what users get. The opt-in features' code is compiled (not linted) by
    // the test build below: a clippy pass with them would check the wgpu/cubecl stack a second time (about 9
    // more minutes on 2 cores).
    run_step(
        root,
        "cargo",
        &[&["clippy", "--workspace", "--all-targets"][..], timings(), &["--", "-D", "warnings"]].concat(),
    )?;
    // Every test with every feature: the mp4 chain (fixture → triangulate → mano fit → build-human →
    // import-robot), the video decoder against the PyAV golden, and the cross-backend numerics (flex vs
    // ndarray vs wgpu on lavapipe: forward, loss, gradients, one step) run here.
    let features = ci_features(root)?;
    let workspace = ["--workspace", "--features", features.as_str()];
    run_step(root, "cargo", &[&["test"][..], &workspace, timings()].concat())?;
    // The mutation suite again with its output shown, so the log carries its trial count per reader
    // (same features as above: nothing is rebuilt; about 10 s).
    run_step(root, "cargo", &[&["test"][..], &workspace, &["--test", "mutation", "--", "--nocapture"]].concat())?;
    // trihands-geometry as other projects use it: core only, packaged, documented without warnings
    // (its doctests and the public-API listing test ran with the workspace tests above).
    downstream::check(root)?;
    eprintln!("\nxtask ci: all steps passed in {:.1} min", start.elapsed().as_secs_f64() / 60.0);
    Ok(())
}

/// The cross-backend numerics test alone, built with `ci`'s features (so a warm `ci` build serves it).
fn backends(root: &Path) -> Result<()> {
    let start = std::time::Instant::now();
    run_step(root, "bash", &["scripts/install-vulkan-deps.sh"])?;
    let features = ci_features(root)?;
    run_step(
        root,
        "cargo",
        &["test", "--workspace", "--features", &features, "--test", "backends", "--", "--nocapture"],
    )?;
    eprintln!("\nxtask backends: all steps passed in {:.1} min", start.elapsed().as_secs_f64() / 60.0);
    Ok(())
}
