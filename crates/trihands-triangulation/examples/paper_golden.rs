//! Writes fixtures/triangulation/paper_selections.json: the selections (chosen subset or drop reason per
//! hand-frame) and, per hand-frame, which joints are output (a bit mask) and a weighted sum of their
//! coordinates ([`joints_checksum`]), for takes read from the directories given on
//! the command line, under the paper's rule. It was run on the code before the plausibility checks existed
//! (issue 15), with `TakeConfig::default()` of that code, to pin "today's selections"; the `paper` preset
//! must reproduce them exactly (tests/plausibility.rs). It uses only APIs that predate the checks.
//!
//! `cargo run --release -p trihands-triangulation --example paper_golden -- OUT.json NAME=TAKE_DIR …`

use trihands_triangulation::io::read_trihands_take;
use trihands_triangulation::pipeline::{TakeConfig, triangulate_take};
use trihands_triangulation::select::HandOutcome;

/// Which joints of a row are output (bit j = joint j) and Σ_j (j+1)·(x + 2y + 3z) over them: compared with a
/// tolerance, since the last bits of a float result may differ between builds (feature unification).
pub fn joints_checksum(r: &trihands_triangulation::pipeline::HandFrameResult) -> (u32, f64) {
    let (mut mask, mut sum) = (0u32, 0.0);
    for (j, p) in r.joints_world.iter().enumerate() {
        if let Some(p) = p {
            mask |= 1 << j;
            sum += (j + 1) as f64 * (p.x + 2.0 * p.y + 3.0 * p.z);
        }
    }
    (mask, sum)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let out = args.first().ok_or("usage: OUT.json NAME=DIR …")?;
    let cfg = TakeConfig::default();
    let mut takes = serde_json::Map::new();
    for spec in args.iter().skip(1).filter(|a| a.contains('=')) {
        let (name, dir) = spec.split_once('=').ok_or("NAME=DIR")?;
        let take = read_trihands_take(std::path::Path::new(dir))?;
        let res = triangulate_take(&take, &cfg)?;
        let selections: Vec<String> = res
            .rows
            .iter()
            .map(|r| match &r.outcome {
                HandOutcome::Estimated(e) => format!("{}", e.subset),
                HandOutcome::Dropped(d) => d.name().to_string(),
            })
            .collect();
        takes.insert(
            name.to_string(),
            serde_json::json!({
                "selections": selections,
                "joint_masks": res.rows.iter().map(|r| joints_checksum(r).0).collect::<Vec<_>>(),
                "joint_sums": res.rows.iter().map(|r| joints_checksum(r).1).collect::<Vec<_>>(),
            }),
        );
        println!("{name}: {} rows", res.rows.len());
    }
    std::fs::write(out, serde_json::to_string_pretty(&serde_json::Value::Object(takes))? + "\n")?;
    Ok(())
}
