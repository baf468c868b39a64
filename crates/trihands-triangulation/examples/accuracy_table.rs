//! Acceptance 2's accuracy table: pipeline vs all-camera DLT vs aniposelib `triangulate_ransac` (from
//! fixtures/triangulation/accuracy_aniposelib.json) on the synthetic scene with σ = 1 px and ≈10 % outliers.
//!
//! `cargo run -p trihands-triangulation --example accuracy_table` prints the table;
//! `… -- --export DIR` writes the scene as a trihands take (DIR/take) plus DIR/ground_truth.json for
//! fixtures/triangulation/accuracy_reference.py.

use std::path::PathBuf;

use trihands_triangulation::accuracy::{
    ReferenceEstimates, accuracy_scene, all_camera_dlt_estimates, common_mpjpe, gt_checksum, outlier_fraction,
    own_mpjpe, pipeline_estimates,
};
use trihands_triangulation::pipeline::TakeConfig;

fn main() -> anyhow_free::Result {
    let args: Vec<String> = std::env::args().collect();
    let scene = accuracy_scene()?;
    if let Some(i) = args.iter().position(|a| a == "--export") {
        let dir = PathBuf::from(args.get(i + 1).ok_or("--export needs a directory")?);
        trihands_triangulation::io::write_trihands_take(&scene.take, &dir.join("take"))?;
        let gt: Vec<Vec<Vec<[f64; 3]>>> = scene
            .ground_truth
            .iter()
            .map(|f| f.iter().map(|h| h.iter().map(|p| [p.x, p.y, p.z]).collect()).collect())
            .collect();
        let doc = serde_json::json!({"gt_checksum": gt_checksum(&scene), "ground_truth": gt});
        std::fs::write(dir.join("ground_truth.json"), serde_json::to_vec(&doc)?)?;
        println!("exported to {}", dir.display());
        return Ok(());
    }
    let t0 = std::time::Instant::now();
    let pipeline = pipeline_estimates(&scene, &TakeConfig::default())?;
    let t_pipe = t0.elapsed().as_secs_f64();
    let dlt = all_camera_dlt_estimates(&scene);
    let fixture = concat!(env!("CARGO_MANIFEST_DIR"), "/../../fixtures/triangulation/accuracy_aniposelib.json");
    let reference: Option<ReferenceEstimates> =
        std::fs::read_to_string(fixture).ok().and_then(|t| serde_json::from_str(&t).ok());
    println!(
        "scene: {} frames x 2 hands x 21 joints, 6 cameras, noise 1 px, gross-outlier observations (> 20 px off): {:.1} %",
        scene.take.frames.len(),
        100.0 * outlier_fraction(&scene, 20.0)
    );
    println!("| method | MPJPE own (mm) | joints | MPJPE common (mm) | time (s) |");
    println!("|---|---|---|---|---|");
    let mut methods =
        vec![("trihands pipeline (subset + Huber)", &pipeline, t_pipe), ("all-camera DLT", &dlt, f64::NAN)];
    let ref_est = reference.as_ref().map(|r| r.estimates());
    if let (Some(r), Some(e)) = (&reference, &ref_est) {
        if (r.gt_checksum - gt_checksum(&scene)).abs() > 1e-6 {
            println!("(warning: the aniposelib fixture was computed on a different scene; regenerate it)");
        }
        methods.push(("aniposelib triangulate_ransac", e, r.seconds));
    }
    let all: Vec<_> = methods.iter().map(|m| m.1).collect();
    let common = common_mpjpe(&scene, &all);
    for ((name, est, t), (c, _)) in methods.iter().zip(&common) {
        let (own, n) = own_mpjpe(&scene, est);
        println!("| {name} | {:.2} | {n} | {:.2} | {t:.2} |", own * 1e3, c * 1e3);
    }
    println!("common joints: {}", common.first().map_or(0, |c| c.1));
    Ok(())
}

mod anyhow_free {
    pub type Result = std::result::Result<(), Box<dyn std::error::Error>>;
}
