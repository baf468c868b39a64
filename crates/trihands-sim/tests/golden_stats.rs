//! `trihands_sim::stats` against scipy (fixtures/sim/stats_golden.json, made by fixtures/sim/gen_stats.py):
//! Clopper–Pearson and Wilson intervals for every k of n ∈ {15, 60, 90} to 1e-9, normal critical values and
//! Gaussian intervals of the mean to 1e-12.

use serde::Deserialize;
use trihands_sim::stats::{clopper_pearson, gaussian_mean_interval, two_sided_z, wilson};

#[derive(Deserialize)]
struct Golden {
    scipy: String,
    confidence: f64,
    proportions: Vec<Proportion>,
    z: Vec<Critical>,
    means: Vec<Mean>,
}

#[derive(Deserialize)]
struct Proportion {
    k: u64,
    n: u64,
    estimate: f64,
    exact: [f64; 2],
    wilson: [f64; 2],
}

#[derive(Deserialize)]
struct Critical {
    confidence: f64,
    z: f64,
}

#[derive(Deserialize)]
struct Mean {
    values: Vec<f64>,
    confidence: f64,
    mean: f64,
    interval: [f64; 2],
}

fn golden() -> Golden {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../fixtures/sim/stats_golden.json");
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{path}: {e}"));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{path}: {e}"))
}

fn close(what: &str, got: f64, want: f64, tol: f64) {
    assert!((got - want).abs() <= tol, "{what}: got {got:.17}, scipy {want:.17} (diff {:.3e})", (got - want).abs());
}

#[test]
fn clopper_pearson_and_wilson_match_scipy_for_every_k() {
    let g = golden();
    assert!(!g.scipy.is_empty());
    for n in [15, 60, 90] {
        let count = g.proportions.iter().filter(|p| p.n == n).count() as u64;
        assert_eq!(count, n + 1, "golden cases for n = {n}");
    }
    let mut worst = 0.0_f64;
    for p in &g.proportions {
        let cp = clopper_pearson(p.k, p.n, g.confidence).unwrap();
        let w = wilson(p.k, p.n, g.confidence).unwrap();
        let label = format!("{}/{}", p.k, p.n);
        close(&format!("{label} estimate"), cp.estimate, p.estimate, 1e-15);
        close(&format!("{label} exact lower"), cp.lower, p.exact[0], 1e-9);
        close(&format!("{label} exact upper"), cp.upper, p.exact[1], 1e-9);
        close(&format!("{label} wilson lower"), w.lower, p.wilson[0], 1e-9);
        close(&format!("{label} wilson upper"), w.upper, p.wilson[1], 1e-9);
        worst = worst.max((cp.lower - p.exact[0]).abs()).max((cp.upper - p.exact[1]).abs());
    }
    eprintln!("worst Clopper–Pearson difference to scipy {} : {worst:.2e}", g.scipy);
}

#[test]
fn normal_critical_values_match_scipy() {
    for c in golden().z {
        close(&format!("z({})", c.confidence), two_sided_z(c.confidence).unwrap(), c.z, 1e-12);
    }
}

#[test]
fn gaussian_mean_intervals_match_scipy() {
    for m in golden().means {
        let ci = gaussian_mean_interval(&m.values, m.confidence).unwrap();
        let label = format!("{:?} at {}", m.values, m.confidence);
        close(&format!("{label} mean"), ci.estimate, m.mean, 1e-12);
        close(&format!("{label} lower"), ci.lower, m.interval[0], 1e-12);
        close(&format!("{label} upper"), ci.upper, m.interval[1], 1e-12);
    }
}
