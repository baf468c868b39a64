//! `cargo xtask bench`: criterion benchmarks, then a table of every figure, then the Python reference
//! measurements that the issues compare against (OpenCV, aniposelib, PyTorch), when available, then each
//! issue's speed target with the measured figure, the ratio and whether it is met.

use std::collections::BTreeMap;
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
    // `--no-run`: report what target/criterion already holds (e.g. after benchmarking crates one by one).
    if !args.iter().any(|a| a == "--no-run") {
        let refs: Vec<&str> = cargo_args.iter().map(String::as_str).collect();
        run_step(root, "cargo", &refs)?;
    }

    let mut rows = Vec::new();
    collect_criterion(&root.join("target").join("criterion"), &mut rows);
    rows.sort_by(|a, b| a.id.cmp(&b.id));
    println!(
        "\n## Criterion figures (this machine: {} cores)\n",
        std::thread::available_parallelism().map_or(0, |n| n.get())
    );
    println!("| benchmark | mean time | throughput |");
    println!("|---|---|---|");
    for row in &rows {
        println!("| {} | {} | {} |", row.id, format_time(row.mean_ns), row.rate());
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
    let mut references = BTreeMap::new();
    for script in scripts {
        let area =
            script.parent().and_then(|p| p.file_name()).map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        // Reference packages conflict (opencv-contrib-python for aniposelib vs opencv-python-headless), so each
        // area may name its own interpreter: TRIHANDS_PYTHON_GEOMETRY, TRIHANDS_PYTHON_POLICY, …
        let python =
            std::env::var(format!("TRIHANDS_PYTHON_{}", area.to_uppercase())).unwrap_or_else(|_| python.clone());
        match Command::new(&python).arg(&script).current_dir(root).output() {
            Err(e) => println!("- {area}: skipped ({python} not runnable: {e})"),
            Ok(out) => {
                for line in String::from_utf8_lossy(&out.stdout).lines() {
                    match serde_json::from_str::<Value>(line) {
                        Ok(v) if v.get("skipped").is_some() => println!("- {area}: skipped ({})", v["skipped"]),
                        Ok(v) => {
                            println!("- {area}: {} = {} {}", v["name"], v["value"], v["unit"].as_str().unwrap_or(""));
                            if let (Some(name), Some(value)) = (v["name"].as_str(), v["value"].as_f64()) {
                                references.insert(name.to_owned(), value);
                            }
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
    print_targets(&rows, &references);
    Ok(())
}

/// What a figure must reach.
enum Goal {
    /// Mean time at most the reference time (ms) divided by `factor`.
    FasterThan { reference: &'static str, factor: f64 },
    /// Throughput at least `factor` × the reference rate (same unit).
    RateTimes { reference: &'static str, factor: f64 },
    /// Throughput at least this many elements per second.
    RateAtLeast(f64),
    /// Mean time below this many milliseconds.
    TimeBelowMs(f64),
    /// Median time per element (criterion's median over the throughput's elements) below this many
    /// milliseconds.
    MedianPerElementBelowMs(f64),
    /// Throughput at least `factor` × another criterion benchmark's throughput (same unit).
    RateTimesBench { bench: &'static str, factor: f64 },
}

/// The issues' speed targets: (issue, criterion id, goal).
const TARGETS: &[(u32, &str, Goal)] = &[
    (
        2,
        "geometry/remap_opencv_linear",
        Goal::FasterThan {
            reference: "cv2.remap INTER_LINEAR 1408^2x3 -> 1280x720, CV_16SC2 maps, 2thr (median)",
            factor: 1.5,
        },
    ),
    (
        2,
        "geometry/remap_opencv_linear",
        Goal::FasterThan {
            reference: "cv2.remap INTER_LINEAR 1408^2x3 -> 1280x720, CV_32FC1 maps, 2thr (median)",
            factor: 1.5,
        },
    ),
    (3, "triangulation/frames_largest_first_rayon", Goal::RateAtLeast(5_100.0)),
    (
        3,
        "triangulation/dlt_inverse_iteration_rayon",
        Goal::RateTimes { reference: "aniposelib/triangulate_dlt_only", factor: 40.0 },
    ),
    (4, "mano/ik_batch_1024", Goal::RateAtLeast(1_000.0)),
    (4, "mano/ik_batch_1024", Goal::RateTimes { reference: "mano/torch_adam_ik_fps", factor: 1.0 }),
    (20, "mano/sequence_fit_1000", Goal::RateAtLeast(1_000.0)),
    (5, "dataset/chunks_stats", Goal::TimeBelowMs(60_000.0)),
    (5, "dataset/image_pipeline", Goal::RateAtLeast(200.0)),
    (
        6,
        "policy/train_step_tiny",
        Goal::FasterThan { reference: "policy/train_step_tiny/pytorch_best_ms", factor: 1.0 },
    ),
    (6, "policy/act_tiny", Goal::TimeBelowMs(50.0)),
    (16, "robot/collision/segment_demo_replay", Goal::MedianPerElementBelowMs(0.1)),
    (16, "robot/collision/segment_grasp_approach", Goal::MedianPerElementBelowMs(0.1)),
    (16, "robot/collision/segment_worst_random", Goal::MedianPerElementBelowMs(0.1)),
    // The deploy loop on wall time with the demo policy on its thread: the mean over episodes of each
    // episode's p99 lateness of the 200 Hz cycles (the bench prints the worst case and the late-chunk holds).
    (16, "pipeline/deploy_loop_p99_lateness", Goal::TimeBelowMs(2.0)),
    // Streaming loader: 16 + 16 batches from a 1 M-frame 224² set at ≥ 2× the tiny step's rate (its peak
    // memory, ≤ 4 GB, is printed by the bench itself).
    (20, "policy/stream_loader_1m", Goal::RateTimesBench { bench: "policy/train_step_tiny", factor: 2.0 }),
];

fn print_targets(rows: &[Row], references: &BTreeMap<String, f64>) {
    println!("\n## Targets\n");
    println!("| issue | benchmark | measured | target | ratio | met |");
    println!("|---|---|---|---|---|---|");
    for (issue, id, goal) in TARGETS {
        let Some(row) = rows.iter().find(|r| r.id == *id) else {
            println!("| #{issue} | {id} | not run | | | |");
            continue;
        };
        let rate = row.per_second();
        let (target, ratio, met) = match goal {
            Goal::FasterThan { reference, factor } => match references.get(*reference) {
                Some(ms) => {
                    let ratio = ms * 1e6 / row.mean_ns;
                    (format!("≥ {factor}× faster than {reference} ({ms:.2} ms)"), Some(ratio), Some(ratio >= *factor))
                }
                None => (format!("≥ {factor}× faster than {reference} (not measured)"), None, None),
            },
            Goal::RateTimes { reference, factor } => match (references.get(*reference), rate) {
                (Some(theirs), Some(ours)) => {
                    let ratio = ours / theirs;
                    (format!("≥ {factor}× {reference} ({})", human(*theirs)), Some(ratio), Some(ratio >= *factor))
                }
                _ => (format!("≥ {factor}× {reference} (not measured)"), None, None),
            },
            Goal::RateAtLeast(bound) => {
                let ours = rate.unwrap_or(0.0);
                (format!("≥ {}/s", human(*bound)), Some(ours / bound), Some(ours >= *bound))
            }
            Goal::RateTimesBench { bench, factor } => {
                match (rows.iter().find(|r| r.id == *bench).and_then(Row::per_second), rate) {
                    (Some(theirs), Some(ours)) => {
                        let ratio = ours / theirs;
                        (format!("≥ {factor}× {bench} ({}/s)", human(theirs)), Some(ratio), Some(ratio >= *factor))
                    }
                    _ => (format!("≥ {factor}× {bench} (not measured)"), None, None),
                }
            }
            Goal::TimeBelowMs(bound) => {
                let ms = row.mean_ns / 1e6;
                (format!("< {}", format_time(bound * 1e6)), Some(bound / ms), Some(ms < *bound))
            }
            Goal::MedianPerElementBelowMs(bound) => {
                let per = row.throughput.as_ref().map_or(1.0, |(_, n)| n.max(1.0));
                let ms = row.median_ns / per / 1e6;
                (format!("median < {} each", format_time(bound * 1e6)), Some(bound / ms), Some(ms < *bound))
            }
        };
        let measured = match rate {
            Some(r) => format!("{} ({}/s)", format_time(row.mean_ns), human(r)),
            None => format_time(row.mean_ns),
        };
        let ratio = ratio.map_or_else(|| "—".to_owned(), |r| format!("{r:.2}×"));
        let met = match met {
            Some(true) => "yes",
            Some(false) => "**no**",
            None => "not compared (reference not run)",
        };
        println!("| #{issue} | {id} | {measured} | {target} | {ratio} | {met} |");
    }
}

/// One criterion result.
struct Row {
    id: String,
    mean_ns: f64,
    median_ns: f64,
    /// `(kind, amount per iteration)` from the benchmark's throughput.
    throughput: Option<(String, f64)>,
}

impl Row {
    fn per_second(&self) -> Option<f64> {
        self.throughput.as_ref().map(|(_, n)| n / (self.mean_ns * 1e-9))
    }

    fn rate(&self) -> String {
        match (&self.throughput, self.per_second()) {
            (Some((kind, _)), Some(per_sec)) if kind == "Bytes" || kind == "BytesDecimal" => {
                format!("{:.1} MB/s", per_sec / 1e6)
            }
            (Some(_), Some(per_sec)) => format!("{} elements/s", human(per_sec)),
            _ => String::new(),
        }
    }
}

fn collect_criterion(dir: &Path, rows: &mut Vec<Row>) {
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

fn read_row(new_dir: &Path) -> Option<Row> {
    let bench: Value = serde_json::from_str(&std::fs::read_to_string(new_dir.join("benchmark.json")).ok()?).ok()?;
    let est: Value = serde_json::from_str(&std::fs::read_to_string(new_dir.join("estimates.json")).ok()?).ok()?;
    let id = bench["full_id"].as_str()?.to_owned();
    let mean_ns = est["mean"]["point_estimate"].as_f64()?;
    let median_ns = est["median"]["point_estimate"].as_f64()?;
    let throughput = match &bench["throughput"] {
        Value::Object(t) => t.iter().next().and_then(|(kind, n)| Some((kind.clone(), n.as_f64()?))),
        _ => None,
    };
    Some(Row { id, mean_ns, median_ns, throughput })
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
