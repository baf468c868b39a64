//! Acceptance 2: on the synthetic scene with σ = 1 px and ≈10 % gross outliers, the pipeline's MPJPE is at
//! least 2× lower than plain all-camera DLT and lower than aniposelib's `triangulate_ransac` (committed
//! fixture, fixtures/triangulation/accuracy_reference.py). The table itself: `--example accuracy_table`.

use trihands_triangulation::accuracy::{
    ReferenceEstimates, accuracy_scene, all_camera_dlt_estimates, common_mpjpe, gt_checksum, outlier_fraction,
    pipeline_estimates,
};
use trihands_triangulation::pipeline::TakeConfig;

const FIXTURE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../fixtures/triangulation/accuracy_aniposelib.json");

#[test]
fn pipeline_beats_all_camera_dlt_and_aniposelib_ransac() {
    let scene = accuracy_scene().unwrap();
    let reference: ReferenceEstimates = serde_json::from_str(&std::fs::read_to_string(FIXTURE).unwrap()).unwrap();
    assert!(
        (reference.gt_checksum - gt_checksum(&scene)).abs() < 1e-6,
        "the aniposelib fixture was computed on another scene: regenerate it (see fixtures/triangulation/README.md)"
    );
    let outliers = outlier_fraction(&scene, 20.0);
    assert!((0.07..0.13).contains(&outliers), "outlier fraction {outliers}");
    let pipeline = pipeline_estimates(&scene, &TakeConfig::default()).unwrap();
    let dlt = all_camera_dlt_estimates(&scene);
    let ani = reference.estimates();
    let m = common_mpjpe(&scene, &[&pipeline, &dlt, &ani]);
    let (p, d, a) = (m[0].0, m[1].0, m[2].0);
    assert!(m[0].1 >= 1500, "only {} common joints of 1680", m[0].1);
    assert!(p * 2.0 <= d, "pipeline {p} vs all-camera DLT {d}");
    assert!(p < a, "pipeline {p} vs aniposelib ransac {a}");
}
