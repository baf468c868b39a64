//! The layer check: geometry → hands → triangulation → mano → dataset → policy → robot → sim → pipeline, with the CLI and xtask on
//! top, and no burn below the policy (dataset, robot and sim never reach it, not even transitively).

use std::collections::{BTreeSet, HashMap};
use std::path::Path;
use std::process::Command;

use anyhow::{Context, Result, bail};
use serde_json::Value;

/// Project crates in layer order; a crate may depend only on crates before it.
pub(crate) const LAYERS: [&str; 9] = [
    "trihands-geometry",
    "trihands-hands",
    "trihands-triangulation",
    "trihands-mano",
    "trihands-dataset",
    "trihands-policy",
    "trihands-robot",
    "trihands-sim",
    "trihands-pipeline",
];

/// Crates that must never have burn in their dependency tree.
const BURN_FREE: [&str; 3] = ["trihands-dataset", "trihands-robot", "trihands-sim"];

pub(crate) fn metadata(root: &Path) -> Result<Value> {
    let out = Command::new("cargo")
        .args(["metadata", "--format-version", "1"])
        .current_dir(root)
        .output()
        .context("cargo metadata")?;
    if !out.status.success() {
        bail!("cargo metadata failed: {}", String::from_utf8_lossy(&out.stderr));
    }
    Ok(serde_json::from_slice(&out.stdout)?)
}

/// Whether a workspace package declares a feature.
pub(crate) fn package_has_feature(root: &Path, package: &str, feature: &str) -> Result<bool> {
    let meta = metadata(root)?;
    Ok(meta["packages"]
        .as_array()
        .into_iter()
        .flatten()
        .any(|p| p["name"] == package && p["features"].get(feature).is_some()))
}

pub(crate) fn check(root: &Path) -> Result<()> {
    eprintln!("\n==> check-deps");
    let meta = metadata(root)?;
    let packages = meta["packages"].as_array().context("metadata without packages")?;
    let mut problems = Vec::new();
    let rank: HashMap<&str, usize> = LAYERS.iter().enumerate().map(|(i, n)| (*n, i)).collect();
    for package in packages {
        let Some(name) = package["name"].as_str() else { continue };
        let Some(&own) = rank.get(name) else { continue };
        for dep in package["dependencies"].as_array().into_iter().flatten() {
            let Some(dep_name) = dep["name"].as_str() else { continue };
            if let Some(&other) = rank.get(dep_name)
                && other >= own
            {
                problems.push(format!("{name} (layer {own}) depends on {dep_name} (layer {other})"));
            }
        }
    }
    // Transitive closure over the resolved graph, normal and build edges only.
    let nodes = meta["resolve"]["nodes"].as_array().context("metadata without resolve graph")?;
    let mut edges: HashMap<&str, Vec<&str>> = HashMap::new();
    let mut names: HashMap<&str, &str> = HashMap::new();
    for package in packages {
        if let (Some(id), Some(name)) = (package["id"].as_str(), package["name"].as_str()) {
            names.insert(id, name);
        }
    }
    for node in nodes {
        let Some(id) = node["id"].as_str() else { continue };
        let deps = node["deps"]
            .as_array()
            .into_iter()
            .flatten()
            .filter(|d| {
                d["dep_kinds"].as_array().into_iter().flatten().any(|k| k["kind"].is_null() || k["kind"] == "build")
            })
            .filter_map(|d| d["pkg"].as_str())
            .collect();
        edges.insert(id, deps);
    }
    for crate_name in BURN_FREE {
        let Some((start, _)) = names.iter().find(|(_, n)| **n == crate_name) else { continue };
        let mut seen = BTreeSet::new();
        let mut stack = vec![*start];
        while let Some(id) = stack.pop() {
            if !seen.insert(id) {
                continue;
            }
            if let Some(name) = names.get(id)
                && name.starts_with("burn")
            {
                problems.push(format!("{crate_name} reaches {name} (dataset and robot must never depend on burn)"));
                break;
            }
            stack.extend(edges.get(id).into_iter().flatten());
        }
    }
    if problems.is_empty() {
        eprintln!("layers OK: {}", LAYERS.join(" → "));
        Ok(())
    } else {
        for p in &problems {
            eprintln!("layer violation: {p}");
        }
        bail!("{} layer violation(s)", problems.len())
    }
}
