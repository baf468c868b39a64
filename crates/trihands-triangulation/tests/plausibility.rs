//! Issue 15: the plausibility checks on the synthetic scenes with near-epipolar outliers in two-view subsets
//! (rigs of 3–6 cameras), and the `paper` preset reproducing the selections of the code before the checks.

use std::collections::BTreeMap;

use trihands_triangulation::accuracy::{
    RIG_SIZES, ReferenceEstimates, accuracy_scene, all_camera_dlt_estimates, common_errors, gt_checksum,
    joints_checksum, own_errors, pipeline_estimates, rig_fixture_path, rig_scene,
};
use trihands_triangulation::io::{read_trihands_take, write_trihands_take};
use trihands_triangulation::pipeline::{TakeConfig, triangulate_take};
use trihands_triangulation::select::{HandOutcome, SelectionConfig};
use trihands_triangulation::synthetic::SyntheticTake;

const ROOT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../..");

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

#[test]
fn robust_default_beats_dlt_and_ransac_with_no_joint_over_5_cm_per_rig_size() {
    let mut reasons: BTreeMap<String, usize> = BTreeMap::new();
    for n in RIG_SIZES {
        let scene = rig_scene(n).unwrap();
        assert_eq!(scene.take.cameras.len(), n);
        assert!(scene.epipolar_outliers.len() >= 10, "rig {n}: {} outliers made", scene.epipolar_outliers.len());
        let fixture = std::fs::read_to_string(format!("{ROOT}/{}", rig_fixture_path(n))).unwrap();
        let reference: ReferenceEstimates = serde_json::from_str(&fixture).unwrap();
        assert!(
            (reference.gt_checksum - gt_checksum(&scene)).abs() < 1e-6,
            "rig {n}: the aniposelib fixture was computed on another scene (fixtures/triangulation/README.md)"
        );
        let robust = pipeline_estimates(&scene, &TakeConfig::default()).unwrap();
        let dlt = all_camera_dlt_estimates(&scene);
        let ransac = reference.estimates();
        let common = common_errors(&scene, &[&robust, &dlt, &ransac]);
        let (p, d, r) = (mean(&common[0]), mean(&common[1]), mean(&common[2]));
        assert!(common[0].len() >= 3500, "rig {n}: only {} common joints", common[0].len());
        assert!(p * 2.0 <= d, "rig {n}: pipeline {p} vs all-camera DLT {d}");
        assert!(p <= r, "rig {n}: pipeline {p} vs aniposelib ransac {r}");
        let own = own_errors(&scene, &robust);
        assert!(mean(&own) <= mean(&own_errors(&scene, &ransac)), "rig {n}: own-joint MPJPE");
        let worst = own.iter().copied().fold(0.0, f64::max);
        assert!(worst <= 0.05, "rig {n}: an output joint is {worst} m from the truth");
        // The paper's rule lets the near-epipolar joints through: the scenes do test the checks.
        let paper = own_errors(&scene, &pipeline_estimates(&scene, &TakeConfig::paper()).unwrap());
        assert!(paper.iter().any(|e| *e > 0.05), "rig {n}: the paper rule had no catastrophic joint");
        for (k, v) in triangulate_take(&scene.take, &TakeConfig::default()).unwrap().summary.missing_joints {
            *reasons.entry(k).or_default() += v;
        }
    }
    for reason in ["depth_range", "left_out_camera", "bone_length"] {
        assert!(reasons.get(reason).is_some_and(|v| *v > 0), "no joint dropped for {reason}: {reasons:?}");
    }
}

fn round_trip(s: &SyntheticTake) -> trihands_triangulation::Take {
    let dir = tempfile::tempdir().unwrap();
    write_trihands_take(&s.take, dir.path()).unwrap();
    read_trihands_take(dir.path()).unwrap()
}

fn selections(res: &trihands_triangulation::TakeResult) -> Vec<String> {
    res.rows
        .iter()
        .map(|r| match &r.outcome {
            HandOutcome::Estimated(e) => format!("{}", e.subset),
            HandOutcome::Dropped(d) => d.name().to_string(),
        })
        .collect()
}

#[test]
fn paper_preset_reproduces_the_selections_before_the_checks() {
    let golden: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(format!("{ROOT}/fixtures/triangulation/paper_selections.json")).unwrap(),
    )
    .unwrap();
    let mut scenes = vec![("accuracy".to_string(), accuracy_scene().unwrap())];
    scenes.extend(RIG_SIZES.iter().map(|&n| (format!("rig{n}"), rig_scene(n).unwrap())));
    assert_eq!(SelectionConfig::preset("paper"), Some(SelectionConfig::paper()));
    for (name, scene) in &scenes {
        let take = round_trip(scene);
        let want = &golden[name.as_str()];
        let want_sel: Vec<String> = serde_json::from_value(want["selections"].clone()).unwrap();
        let paper = triangulate_take(&take, &TakeConfig::paper()).unwrap();
        assert_eq!(selections(&paper), want_sel, "{name}: paper selections");
        // Exact output joints; coordinates within 1e-6 of the weighted sum (≈ 10 nm a joint): the refinement
        // amplifies last-bit float differences between builds (feature unification) to ~1e-11 m.
        let masks: Vec<u32> = serde_json::from_value(want["joint_masks"].clone()).unwrap();
        let sums: Vec<f64> = serde_json::from_value(want["joint_sums"].clone()).unwrap();
        assert_eq!(masks.len(), paper.rows.len());
        for ((r, m), s) in paper.rows.iter().zip(&masks).zip(&sums) {
            let (mask, sum) = joints_checksum(r);
            assert_eq!(mask, *m, "{name} frame {} hand {:?}: output joints", r.frame, r.hand);
            assert!((sum - s).abs() < 1e-6, "{name} frame {} hand {:?}: joints moved ({sum} vs {s})", r.frame, r.hand);
        }
        assert!(paper.summary.missing_joints.keys().all(|k| k == "reprojection" || k == "untriangulable"));
        // The robust default chooses the same subsets (its checks act on the chosen subset's joints).
        let robust = triangulate_take(&take, &TakeConfig::default()).unwrap();
        assert_eq!(selections(&robust), want_sel, "{name}: robust selections");
    }
}
