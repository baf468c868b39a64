//! `cargo xtask fixtures --check`: re-runs every `fixtures/**/gen*.py` in a scratch copy of the
//! tree (so the committed files are never touched) and compares what it writes with the committed files —
//! JSON numerically (relative 1e-9), everything else byte for byte. Areas whose Python packages are missing
//! are reported as skipped, which is the normal case in CI (CI compares against the committed files in
//! the Rust tests instead).

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context, Result, bail};
use serde_json::Value;

pub(crate) fn run(root: &Path, args: &[String]) -> Result<()> {
    if !args.iter().any(|a| a == "--check") {
        bail!("usage: cargo xtask fixtures --check");
    }
    let python = std::env::var("TRIHANDS_PYTHON").unwrap_or_else(|_| "python3".to_owned());
    let mut areas = Vec::new();
    let mut stack = vec![root.join("fixtures")];
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir)?.flatten() {
            let path = entry.path();
            if path.is_dir() && !path.file_name().is_some_and(|n| n.to_string_lossy().starts_with('.')) {
                areas.push(path.clone());
                stack.push(path);
            }
        }
    }
    areas.sort();
    let mut failures = 0;
    for area in areas {
        let name = area.strip_prefix(root.join("fixtures")).unwrap_or(&area).display().to_string();
        let mut generators: Vec<PathBuf> = std::fs::read_dir(&area)?
            .flatten()
            .map(|e| e.path())
            .filter(|p| {
                p.file_name().is_some_and(|n| {
                    let n = n.to_string_lossy();
                    n.starts_with("gen") && n.ends_with(".py")
                })
            })
            .collect();
        generators.sort();
        for generator in generators {
            match check_generator(root, &area, &generator, &python)? {
                Outcome::Same(n) => println!("{name}/{}: {n} files identical", file_name(&generator)),
                Outcome::Skipped(why) => println!("{name}/{}: skipped ({why})", file_name(&generator)),
                Outcome::Different(diffs) => {
                    failures += 1;
                    println!("{name}/{}: {} file(s) differ:", file_name(&generator), diffs.len());
                    for d in diffs {
                        println!("  {d}");
                    }
                }
            }
        }
    }
    if failures > 0 {
        bail!("{failures} generator(s) produced different fixtures");
    }
    Ok(())
}

enum Outcome {
    Same(usize),
    Skipped(String),
    Different(Vec<String>),
}

fn file_name(p: &Path) -> String {
    p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default()
}

fn check_generator(root: &Path, area: &Path, generator: &Path, python: &str) -> Result<Outcome> {
    // Scratch layout: <tmp>/repo/fixtures/<area> (a copy) and <tmp>/shared → the real shared folder, so
    // generators that resolve `<repo>/../shared` keep working.
    let scratch = tempfile::tempdir()?;
    let repo = scratch.path().join("repo");
    let copy = repo.join(area.strip_prefix(root).context("fixture folder outside the repository")?);
    copy_dir(area, &copy)?;
    if let Some(shared) = root.parent().map(|p| p.join("shared")).filter(|p| p.exists()) {
        symlink_dir(&shared, &scratch.path().join("shared"))?;
    }
    symlink_dir(&root.join("crates"), &repo.join("crates"))?;
    let before = snapshot(&copy)?;
    let out = Command::new(python)
        .arg(copy.join(generator.file_name().context("generator without name")?))
        .current_dir(&copy)
        .output();
    let out = match out {
        Err(e) => return Ok(Outcome::Skipped(format!("{python} not runnable: {e}"))),
        Ok(o) => o,
    };
    if !out.status.success() {
        let err = String::from_utf8_lossy(&out.stderr);
        let last = err.lines().last().unwrap_or("").to_owned();
        if err.contains("ModuleNotFoundError") || err.contains("ImportError") {
            return Ok(Outcome::Skipped(last));
        }
        return Ok(Outcome::Different(vec![format!("generator failed: {last}")]));
    }
    let mut diffs = Vec::new();
    let mut compared = 0;
    for (rel, modified_before) in &before {
        let modified_after = std::fs::metadata(copy.join(rel)).and_then(|m| m.modified()).ok();
        if modified_after.as_ref() == Some(modified_before) {
            continue; // an input the generator reads, or a file it does not produce
        }
        let regenerated = std::fs::read(copy.join(rel)).unwrap_or_default();
        let committed = std::fs::read(area.join(rel)).unwrap_or_default();
        compared += 1;
        if !same_content(rel, &committed, &regenerated) {
            diffs.push(rel.display().to_string());
        }
    }
    if compared == 0 && diffs.is_empty() {
        return Ok(Outcome::Skipped("the generator rewrote none of the committed files".to_owned()));
    }
    Ok(if diffs.is_empty() { Outcome::Same(compared) } else { Outcome::Different(diffs) })
}

fn same_content(rel: &Path, a: &[u8], b: &[u8]) -> bool {
    if a == b {
        return true;
    }
    if rel.extension().is_some_and(|e| e == "json")
        && let (Ok(x), Ok(y)) = (serde_json::from_slice::<Value>(a), serde_json::from_slice::<Value>(b))
    {
        return json_close(&x, &y);
    }
    false
}

fn json_close(a: &Value, b: &Value) -> bool {
    match (a, b) {
        (Value::Number(x), Value::Number(y)) => {
            let (x, y) = (x.as_f64().unwrap_or(f64::NAN), y.as_f64().unwrap_or(f64::NAN));
            x == y || (x - y).abs() <= 1e-9 * x.abs().max(y.abs()).max(1e-300)
        }
        (Value::Array(x), Value::Array(y)) => x.len() == y.len() && x.iter().zip(y).all(|(p, q)| json_close(p, q)),
        (Value::Object(x), Value::Object(y)) => {
            x.len() == y.len() && x.iter().all(|(k, v)| y.get(k).is_some_and(|w| json_close(v, w)))
        }
        _ => a == b,
    }
}

/// Relative paths and modification times of every data file under `dir` (generators overwrite these).
fn snapshot(dir: &Path) -> Result<Vec<(PathBuf, std::time::SystemTime)>> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for entry in std::fs::read_dir(&d)?.flatten() {
            let p = entry.path();
            if p.is_dir() {
                stack.push(p);
            } else if !p.extension().is_some_and(|e| e == "py" || e == "md" || e == "txt") {
                let modified = entry.metadata()?.modified()?;
                out.push((p.strip_prefix(dir)?.to_path_buf(), modified));
            }
        }
    }
    out.sort();
    Ok(out)
}

fn copy_dir(from: &Path, to: &Path) -> Result<()> {
    std::fs::create_dir_all(to)?;
    for entry in std::fs::read_dir(from)?.flatten() {
        let target = to.join(entry.file_name());
        if entry.path().is_dir() {
            copy_dir(&entry.path(), &target)?;
        } else {
            std::fs::copy(entry.path(), &target)?;
        }
    }
    Ok(())
}

#[cfg(unix)]
fn symlink_dir(from: &Path, to: &Path) -> Result<()> {
    if let Some(parent) = to.parent() {
        std::fs::create_dir_all(parent)?;
    }
    std::os::unix::fs::symlink(from, to).with_context(|| format!("symlink {}", to.display()))
}

#[cfg(not(unix))]
fn symlink_dir(from: &Path, to: &Path) -> Result<()> {
    copy_dir(from, to)
}
