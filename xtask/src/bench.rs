//! `cargo xtask bench`: criterion benchmarks, then a table of every figure, then the Python reference
//! measurements that the issues compare against (OpenCV, aniposelib, PyTorch), when available.

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::Result;
use serde_json::Value;

use crate::run_step;

pub(crate) fn run(root: &Path, args: &[String]) -> Result<()> {
    let quick = args.iter().any(|a| a == "--quick");
    let mut cargo_args: Vec<String> = vec!["bench".into()];
    let mut packages = Vec::new();
    let mut it = args.iter();
    while let Some(a) = it.next() {
        if a == "-p"
            && let Some(p) = it.next()
        {
            packages.push(p.clone());
        }
    }
    if packages.is_empty() {
        cargo_args.push("--workspace".into());
    }
    for p in &packages {
        cargo_args.extend(["-p".into(), p.clone()]);
    }
    cargo_args.push("--benches".into());
    if quick {
        cargo_args.extend(["--".into(), "--quick".into()]);
    }
    let refs: Vec<&str> = cargo_args.iter().map(String::as_str).collect();
    run_step(root, "cargo", &refs)?;

    let mut rows = Vec::new();
    collect_criterion(&root.join("target").join("criterion"), &mut rows);
    rows.sort();
    println!(
        "\n## Criterion figures (this machine: {} cores)\n",
        std::thread::available_parallelism().map_or(0, |n| n.get())
    );
    println!("| benchmark | mean time | throughput |");
    println!("|---|---|---|");
    for (id, time, rate) in &rows {
        println!("| {id} | {time} | {rate} |");
    }

    println!("\n## Python reference measurements\n");
    let python = std::env::var("TRIHANDS_PYTHON").unwrap_or_else(|_| "python3".to_owned());
    let mut scripts: Vec<PathBuf> = std::fs::read_dir(root.join("fixtures"))
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.path().join("bench_reference.py"))
        .filter(|p| p.is_file())
        .collect();
    scripts.sort();
    if scripts.is_empty() {
        println!("(no fixtures/*/bench_reference.py)");
    }
    for script in scripts {
        let area =
            script.parent().and_then(|p| p.file_name()).map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        match Command::new(&python).arg(&script).current_dir(root).output() {
            Err(e) => println!("- {area}: skipped ({python} not runnable: {e})"),
            Ok(out) => {
                for line in String::from_utf8_lossy(&out.stdout).lines() {
                    match serde_json::from_str::<Value>(line) {
                        Ok(v) if v.get("skipped").is_some() => println!("- {area}: skipped ({})", v["skipped"]),
                        Ok(v) => {
                            println!("- {area}: {} = {} {}", v["name"], v["value"], v["unit"].as_str().unwrap_or(""))
                        }
                        Err(_) => {}
                    }
                }
                if !out.status.success() {
                    println!(
                        "- {area}: script failed: {}",
                        String::from_utf8_lossy(&out.stderr).lines().last().unwrap_or("")
                    );
                }
            }
        }
    }
    Ok(())
}

fn collect_criterion(dir: &Path, rows: &mut Vec<(String, String, String)>) {
    let Ok(entries) = std::fs::read_dir(dir) else { return };
    for entry in entries.flatten() {
        let path = entry.path();
        if !path.is_dir() {
            continue;
        }
        if path.file_name().is_some_and(|n| n == "new") {
            if let Some(row) = read_row(&path) {
                rows.push(row);
            }
        } else if path.file_name().is_some_and(|n| n != "base" && n != "change" && n != "report") {
            collect_criterion(&path, rows);
        }
    }
}

fn read_row(new_dir: &Path) -> Option<(String, String, String)> {
    let bench: Value = serde_json::from_str(&std::fs::read_to_string(new_dir.join("benchmark.json")).ok()?).ok()?;
    let est: Value = serde_json::from_str(&std::fs::read_to_string(new_dir.join("estimates.json")).ok()?).ok()?;
    let id = bench["full_id"].as_str()?.to_owned();
    let mean_ns = est["mean"]["point_estimate"].as_f64()?;
    let rate = match &bench["throughput"] {
        Value::Object(t) => t.iter().next().and_then(|(kind, n)| {
            let per_sec = n.as_f64()? / (mean_ns * 1e-9);
            Some(match kind.as_str() {
                "Bytes" | "BytesDecimal" => format!("{:.1} MB/s", per_sec / 1e6),
                _ => format!("{} elements/s", human(per_sec)),
            })
        }),
        _ => None,
    }
    .unwrap_or_default();
    Some((id, format_time(mean_ns), rate))
}

fn format_time(ns: f64) -> String {
    if ns < 1e3 {
        format!("{ns:.1} ns")
    } else if ns < 1e6 {
        format!("{:.2} µs", ns / 1e3)
    } else if ns < 1e9 {
        format!("{:.2} ms", ns / 1e6)
    } else {
        format!("{:.2} s", ns / 1e9)
    }
}

fn human(x: f64) -> String {
    if x >= 1e6 {
        format!("{:.2} M", x / 1e6)
    } else if x >= 1e3 {
        format!("{:.1} k", x / 1e3)
    } else {
        format!("{x:.1}")
    }
}
