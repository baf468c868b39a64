//! Issue 15's accuracy table: per rig size (3–6 cameras), the pipeline (default = robust, and `paper`),
//! all-camera DLT and aniposelib `triangulate_ransac` (from fixtures/triangulation/rig<N>_aniposelib.json),
//! on the synthetic scenes with near-epipolar outliers in two-view subsets.
//!
//! `cargo run --release -p trihands-triangulation --example rig_accuracy` prints the table;
//! `… -- --export DIR` writes each scene as DIR/rig<N>/take + DIR/rig<N>/ground_truth.json for
//! fixtures/triangulation/accuracy_reference.py.

use std::path::PathBuf;

use trihands_triangulation::accuracy::{
    ErrorStats, RIG_SIZES, ReferenceEstimates, all_camera_dlt_estimates, common_errors, gt_checksum, own_errors,
    pipeline_estimates, rig_fixture_path, rig_scene,
};
use trihands_triangulation::pipeline::{TakeConfig, triangulate_take};

type Res = std::result::Result<(), Box<dyn std::error::Error>>;

fn main() -> Res {
    let args: Vec<String> = std::env::args().collect();
    let root = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../.."));
    if let Some(i) = args.iter().position(|a| a == "--export") {
        let dir = PathBuf::from(args.get(i + 1).ok_or("--export needs a directory")?);
        for n in RIG_SIZES {
            let scene = rig_scene(n)?;
            let d = dir.join(format!("rig{n}"));
            trihands_triangulation::io::write_trihands_take(&scene.take, &d.join("take"))?;
            let gt: Vec<Vec<Vec<[f64; 3]>>> = scene
                .ground_truth
                .iter()
                .map(|f| f.iter().map(|h| h.iter().map(|p| [p.x, p.y, p.z]).collect()).collect())
                .collect();
            let doc = serde_json::json!({"gt_checksum": gt_checksum(&scene), "ground_truth": gt});
            std::fs::write(d.join("ground_truth.json"), serde_json::to_vec(&doc)?)?;
            println!("exported rig {n} to {}", d.display());
        }
        return Ok(());
    }
    let row = |name: &str, s: &ErrorStats| {
        println!(
            "| {name} | {} | {:.2} | {:.2} | {:.2} | {:.1} |",
            s.n,
            s.mean * 1e3,
            s.median * 1e3,
            s.p99 * 1e3,
            s.max * 1e3
        )
    };
    for n in RIG_SIZES {
        let scene = rig_scene(n)?;
        let robust = pipeline_estimates(&scene, &TakeConfig::default())?;
        let paper = pipeline_estimates(&scene, &TakeConfig::paper())?;
        let dlt = all_camera_dlt_estimates(&scene);
        let reference: Option<ReferenceEstimates> = std::fs::read_to_string(root.join(rig_fixture_path(n)))
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok())
            .filter(|r: &ReferenceEstimates| (r.gt_checksum - gt_checksum(&scene)).abs() < 1e-6);
        let ransac = reference.as_ref().map(|r| r.estimates());
        let res = triangulate_take(&scene.take, &TakeConfig::default())?;
        if args.iter().any(|a| a == "--worst") {
            // Output joints more than 1 cm from the truth, with what made them.
            for r in &res.rows {
                let f = r.frame as usize;
                for (j, p) in r.joints_world.iter().enumerate() {
                    let Some(p) = p else { continue };
                    let err = (p - scene.ground_truth[f][r.hand.index()][j]).norm();
                    if err > 0.01 {
                        let made: Vec<_> =
                            scene.epipolar_outliers.iter().filter(|o| o.0 == f && o.1 == r.hand.index()).collect();
                        let frame = &scene.take.frames[f];
                        let cams = scene.take.frame_cameras(frame);
                        for (c, fc) in cams.iter().enumerate() {
                            use trihands_geometry::CameraModel;
                            let kp = frame.hands[r.hand.index()].as_ref().and_then(|v| v[c][j]);
                            let pose = fc.camera_from_world.ok_or("pose")?;
                            let gt = scene.ground_truth[f][r.hand.index()][j];
                            let truth = fc.camera.project(&(pose * nalgebra::Point3::from(gt)).coords);
                            let est = fc.camera.project(&(pose * nalgebra::Point3::from(*p)).coords);
                            let d = |a: Option<nalgebra::Vector2<f64>>| {
                                a.zip(kp.map(|k| k.pixel)).map(|(a, b)| (a - b).norm())
                            };
                            println!(
                                "  camera {c}: keypoint-truth {:?} px, keypoint-estimate {:?} px",
                                d(truth),
                                d(est)
                            );
                        }
                        println!(
                            "rig {n} frame {f} hand {} joint {j}: {:.1} mm, interpolated {}, subset {:?}, epipolar {made:?}",
                            r.hand.index(),
                            err * 1e3,
                            r.interpolated[j],
                            r.estimate().map(|e| e.subset),
                        );
                    }
                }
            }
        }
        println!(
            "\n### {n} cameras ({} frames × 2 hands; {} near-epipolar outliers made; missing joints by reason: {:?})\n",
            scene.take.frames.len(),
            scene.epipolar_outliers.len(),
            res.summary.missing_joints
        );
        println!("| method | joints | mean (mm) | median (mm) | p99 (mm) | max (mm) |");
        println!("|---|---|---|---|---|---|");
        let mut methods: Vec<(&str, &_)> =
            vec![("trihands default (robust)", &robust), ("trihands `paper`", &paper), ("all-camera DLT", &dlt)];
        if let Some(r) = &ransac {
            methods.push(("aniposelib triangulate_ransac", r));
        } else {
            println!("(no valid aniposelib fixture {})", rig_fixture_path(n));
        }
        for (name, est) in &methods {
            row(&format!("{name}, own joints"), &ErrorStats::of(&own_errors(&scene, est)));
        }
        let all: Vec<_> = methods.iter().map(|m| m.1).collect();
        for ((name, _), errs) in methods.iter().zip(common_errors(&scene, &all)) {
            row(&format!("{name}, common joints"), &ErrorStats::of(&errs));
        }
    }
    Ok(())
}
