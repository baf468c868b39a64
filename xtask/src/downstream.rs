//! The CI checks that trihands-geometry works as a dependency of other projects:
//! * `examples/downstream/` (outside the workspace, `default-features = false`) builds and passes its tests,
//!   and its dependency tree holds none of the optional dependencies;
//! * trihands-geometry packages and its package builds on its own; the other crates package (`cargo package`);
//! * the API documentation builds without warnings (broken intra-doc links, bad code blocks).
//!
//! The doctests and the public-API listing (`crates/trihands-geometry/tests/public_api.rs`) run with the
//! workspace tests.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use anyhow::{Context, Result, bail};

use crate::{run_step, run_step_with_env};

const MANIFEST: &str = "examples/downstream/Cargo.toml";

/// What the core of trihands-geometry must build without.
const OPTIONAL_DEPENDENCIES: [&str; 6] = ["serde", "serde_json", "csv", "image", "rayon", "sha2"];

pub(crate) fn check(root: &Path) -> Result<()> {
    let target = target_dir(root).join("downstream");
    let target = target.to_str().context("target directory is not UTF-8")?;
    timed("downstream crate tests", || {
        run_step(root, "cargo", &["test", "--manifest-path", MANIFEST, "--locked", "--target-dir", target])
    })?;
    timed("downstream dependency tree", || core_tree_is_lean(root))?;
    timed("MSRV", || msrv(root, target))?;
    // Verifying compiles the packaged crate (about a minute of dependency builds the first time), which
    // proves that the published sources build on their own, outside the workspace.
    timed("cargo package trihands-geometry", || {
        run_step(root, "cargo", &["package", "-p", "trihands-geometry", "--allow-dirty"])
    })?;
    // The other crates depend on unpublished workspace crates: cargo packages them in dependency order against
    // a local overlay of the ones packaged before. Not verified (that would build burn and arrow again);
    // offline, from the index cache the workspace build filled (online it spends minutes on index updates).
    timed("cargo package --workspace", || {
        let args = [
            "package",
            "--workspace",
            "--exclude",
            "trihands-examples",
            "--exclude",
            "xtask",
            "--no-verify",
            "--allow-dirty",
        ];
        // A machine whose index cache lacks an entry the packaging resolves needs the registry once.
        run_step(root, "cargo", &[&args[..], &["--offline"]].concat()).or_else(|e| {
            eprintln!("offline packaging failed ({e:#}); again with the registry");
            run_step(root, "cargo", &args)
        })
    })?;
    timed("cargo doc -D warnings", || {
        run_step_with_env(root, "cargo", &["doc", "--no-deps", "--workspace"], &[("RUSTDOCFLAGS", "-D warnings")])
    })?;
    Ok(())
}

/// The declared `rust-version` builds the core: nothing to do when it is the toolchain in use (the builds above
/// are the check), otherwise the downstream crate is checked with that toolchain (installed with rustup).
fn msrv(root: &Path, target: &str) -> Result<()> {
    let meta = crate::deps::metadata(root)?;
    let declared = meta["packages"]
        .as_array()
        .into_iter()
        .flatten()
        .find(|p| p["name"] == "trihands-geometry")
        .and_then(|p| p["rust_version"].as_str())
        .context("trihands-geometry declares no rust-version")?
        .to_owned();
    let out = Command::new("rustc").arg("--version").output().context("rustc --version")?;
    let version = String::from_utf8_lossy(&out.stdout).split_whitespace().nth(1).unwrap_or_default().to_owned();
    let minor = |v: &str| v.split('.').take(2).collect::<Vec<_>>().join(".");
    if minor(&version) == minor(&declared) {
        eprintln!("\n==> MSRV {declared} is the toolchain in use (rustc {version}): the builds above check it");
        return Ok(());
    }
    let toolchain = format!("+{declared}");
    let target = format!("{target}-msrv");
    run_step(root, "cargo", &[&toolchain, "check", "--manifest-path", MANIFEST, "--locked", "--target-dir", &target])
        .with_context(|| format!("MSRV check (install the toolchain with `rustup toolchain install {declared}`)"))
}

/// `$CARGO_TARGET_DIR`, or the workspace's `target/`.
fn target_dir(root: &Path) -> PathBuf {
    match std::env::var_os("CARGO_TARGET_DIR") {
        Some(dir) => root.join(dir),
        None => root.join("target"),
    }
}

fn core_tree_is_lean(root: &Path) -> Result<()> {
    eprintln!("\n==> cargo tree --manifest-path {MANIFEST} -e normal --prefix none");
    let out = Command::new("cargo")
        .args(["tree", "--manifest-path", MANIFEST, "--locked", "-e", "normal", "--prefix", "none"])
        .current_dir(root)
        .output()
        .context("cargo tree")?;
    if !out.status.success() {
        bail!("cargo tree failed: {}", String::from_utf8_lossy(&out.stderr));
    }
    let tree = String::from_utf8_lossy(&out.stdout);
    let found: Vec<&str> = OPTIONAL_DEPENDENCIES
        .iter()
        .copied()
        .filter(|dep| tree.lines().any(|line| line.split_whitespace().next() == Some(dep)))
        .collect();
    if !found.is_empty() {
        bail!("trihands-geometry without default features still depends on {}", found.join(", "));
    }
    let crates: std::collections::BTreeSet<&str> = tree.lines().filter(|l| !l.trim().is_empty()).collect();
    eprintln!("core dependency tree: {} crates, none of {}", crates.len(), OPTIONAL_DEPENDENCIES.join(", "));
    Ok(())
}

/// Runs a step and prints how long it took (the CI log keeps each check's cost visible).
fn timed(name: &str, step: impl FnOnce() -> Result<()>) -> Result<()> {
    let start = Instant::now();
    step()?;
    eprintln!("{name}: {:.1} s", start.elapsed().as_secs_f64());
    Ok(())
}
