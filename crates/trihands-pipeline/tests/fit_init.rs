//! Issue 17, acceptance 4, through the fit stage: a synthetic take (an ego camera moving through the world, three
//! static exo cameras, noise-free projections of MANO keypoints) is triangulated, and `mano fit` runs with
//! `init = rest` and `init = estimator` on it. The take's `keypoints.jsonl` carries `mano_init` = the truth
//! perturbed as the mano crate's `estimator_start_against_the_rest_pose_start` does (root σ 0.1 rad, fingers
//! σ 0.15 rad, mean β): on the ego camera's line for most frames, only on the exo cameras' lines (in their
//! frames) for some, on none for a few.

use std::path::Path;

use nalgebra::{Rotation3, Vector2, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde_json::{Value, json};
use trihands_geometry::{AnyCamera, CameraModel, ImageSize, Pinhole, Pose};
use trihands_mano::keypoints::mano_to_egoexo4d;
use trihands_mano::take_fit::{FitStart, TakeFit};
use trihands_mano::{HandPose, ManoModel, ManoParams};
use trihands_pipeline::fit::{
    FitHands, FitInit, FitModels, FitStageConfig, FitStageReport, fit_stage_with_take, fit_take_file_with_take,
};
use trihands_triangulation::io::{parquet_path, read_trihands_take, write_take_outputs, write_trihands_take};
use trihands_triangulation::pipeline::{TakeConfig, triangulate_take};
use trihands_triangulation::synthetic::look_at;
use trihands_triangulation::take::{Keypoint, Take, TakeCamera, TakeFrame};

const MODEL: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../fixtures/mano/synthetic_mano_right.npz");
const FRAMES: u64 = 120;
/// Frames `EGO_INIT..EXO_INIT` carry `mano_init` on the ego line, `EXO_INIT..NO_INIT` only on exo lines.
const EXO_INIT: u64 = 100;
const NO_INIT: u64 = 114;

fn gauss(rng: &mut ChaCha8Rng, s: f64) -> f64 {
    Normal::new(0.0, s).unwrap().sample(rng)
}

fn world_from_ego(frame: u64) -> Pose {
    let t = frame as f64 * 0.02;
    look_at(&Vector3::new(0.05 * t.sin(), 0.03 * t, 1.5), &Vector3::new(0.6, 0.1 * t.cos(), 1.0), 0.1 * t)
}

struct Synthetic {
    dir: tempfile::TempDir,
    /// The estimator's pose of each frame, in the ego camera frame.
    estimator: Vec<ManoParams>,
}

fn make_take(model: &ManoModel) -> Synthetic {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let ego: AnyCamera = Pinhole::new(500.0, 500.0, 959.5, 719.5, ImageSize::new(1920, 1440)).unwrap().into();
    let exo: AnyCamera = Pinhole::new(1000.0, 1000.0, 959.5, 539.5, ImageSize::new(1920, 1080)).unwrap().into();
    let centre = world_from_ego(0) * nalgebra::Point3::new(0.0, 0.0, 0.5);
    let centre = centre.coords;
    let exo_poses = [
        look_at(&(centre + Vector3::new(1.2, 0.8, 0.6)), &centre, 0.0),
        look_at(&(centre + Vector3::new(-0.3, 1.4, 0.5)), &centre, 0.2),
        look_at(&(centre + Vector3::new(0.4, -1.3, 0.8)), &centre, -0.1),
    ];
    let mut cameras = vec![TakeCamera { name: "aria01".into(), camera: ego, world_from_camera: None }];
    for (i, p) in exo_poses.iter().enumerate() {
        cameras.push(TakeCamera { name: format!("cam0{}", i + 1), camera: exo.clone(), world_from_camera: Some(*p) });
    }
    let mut frames = Vec::new();
    let mut estimator = Vec::new();
    for f in 0..FRAMES {
        // The mano crate's IK cases: random root, fingers, position ~0.5 m in front of the ego camera; β = mean.
        let truth = ManoParams {
            global_orient: Vector3::from_fn(|_, _| gauss(&mut rng, 0.8)),
            hand_pose: HandPose::AxisAngle((0..45).map(|_| gauss(&mut rng, 0.3)).collect()),
            betas: [0.0; 10],
            transl: Vector3::new(gauss(&mut rng, 0.1), gauss(&mut rng, 0.1), 0.5 + gauss(&mut rng, 0.1)),
            flat_hand_mean: true,
        };
        let HandPose::AxisAngle(hp) = &truth.hand_pose else { unreachable!() };
        estimator.push(ManoParams {
            global_orient: truth.global_orient + Vector3::from_fn(|_, _| gauss(&mut rng, 0.1)),
            hand_pose: HandPose::AxisAngle(hp.iter().map(|v| v + gauss(&mut rng, 0.15)).collect()),
            ..truth.clone()
        });
        let w_from_e = world_from_ego(f);
        let world: Vec<Vector3<f64>> = mano_to_egoexo4d(&model.forward_keypoints(&truth).unwrap())
            .iter()
            .map(|p| (w_from_e * nalgebra::Point3::from(*p)).coords)
            .collect();
        let per_cam = cameras
            .iter()
            .map(|c| {
                let camera_from_world = c.world_from_camera.unwrap_or(w_from_e).inverse();
                std::array::from_fn(|j| {
                    let p = camera_from_world * nalgebra::Point3::from(world[j]);
                    c.camera
                        .project(&p.coords)
                        .filter(|px: &Vector2<f64>| c.camera.image_size().contains(px))
                        .map(|pixel| Keypoint { pixel, confidence: Some(0.9) })
                })
            })
            .collect();
        frames.push(TakeFrame {
            frame: f,
            world_from_camera: vec![Some(w_from_e), None, None, None],
            hands: [Some(per_cam), None],
        });
    }
    let take = Take { name: "estinit".into(), cameras, ego: 0, frames };
    let dir = tempfile::tempdir().unwrap();
    write_trihands_take(&take, dir.path()).unwrap();
    add_mano_init(dir.path(), &take, &estimator);
    Synthetic { dir, estimator }
}

fn mano_init(orient: &Vector3<f64>, hand: &[f64]) -> Value {
    json!({"global_orient": [orient.x, orient.y, orient.z], "hand_pose": hand, "betas": vec![0.0; 10]})
}

/// Writes `mano_init` into the take's keypoint lines: the ego line of frames `< EXO_INIT`; for frames in
/// `EXO_INIT..NO_INIT`, cam02 (more confident keypoints, the right pose in its own frame) and cam01 (a pose
/// rotated by 90°, which must not be chosen); nothing after.
fn add_mano_init(dir: &Path, take: &Take, estimator: &[ManoParams]) {
    let path = dir.join("keypoints.jsonl");
    let text = std::fs::read_to_string(&path).unwrap();
    let mut out = String::new();
    for line in text.lines() {
        let mut v: Value = serde_json::from_str(line).unwrap();
        let frame = v["frame"].as_u64().unwrap();
        let camera = take.camera_index(v["camera"].as_str().unwrap()).unwrap();
        let est = &estimator[frame as usize];
        let HandPose::AxisAngle(hp) = &est.hand_pose else { unreachable!() };
        let root = Rotation3::new(est.global_orient);
        let in_camera = |c: usize| {
            let world_from_c = take.cameras[c].world_from_camera.unwrap();
            let c_from_ego = (world_from_c.inverse() * world_from_ego(frame)).rotation.to_rotation_matrix();
            (c_from_ego * root).scaled_axis()
        };
        match (frame, camera) {
            (f, 0) if f < EXO_INIT => v["mano_init"] = mano_init(&est.global_orient, hp),
            (f, 2) if (EXO_INIT..NO_INIT).contains(&f) => {
                v["mano_init"] = mano_init(&in_camera(2), hp);
                for k in v["keypoints"].as_array_mut().unwrap().iter_mut().filter(|k| !k.is_null()) {
                    k[2] = json!(0.95);
                }
            }
            (f, 1) if (EXO_INIT..NO_INIT).contains(&f) => {
                let wrong = Rotation3::from_axis_angle(&Vector3::x_axis(), std::f64::consts::FRAC_PI_2);
                v["mano_init"] = mano_init(&(wrong * Rotation3::new(in_camera(1))).scaled_axis(), hp);
            }
            _ => {}
        }
        out.push_str(&v.to_string());
        out.push('\n');
    }
    std::fs::write(&path, out).unwrap();
}

fn mean(v: impl Iterator<Item = f64>) -> f64 {
    let v: Vec<f64> = v.collect();
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

#[test]
fn estimator_start_through_the_fit_stage_against_the_rest_start() {
    let model = ManoModel::load(MODEL).unwrap();
    let synthetic = make_take(&model);
    let take_dir = synthetic.dir.path();
    let take = read_trihands_take(take_dir).unwrap();
    let result = triangulate_take(&take, &TakeConfig::paper()).unwrap();
    let out = tempfile::tempdir().unwrap();
    write_take_outputs(&result, out.path()).unwrap();
    let parquet = parquet_path(out.path(), "estinit");
    let models = FitModels { right: MODEL.into(), left: None };
    let config = |init| FitStageConfig { hands: FitHands::Right, init, ..FitStageConfig::default() };

    // `init = estimator` without the take directory is a configuration error, not a silent rest start.
    assert!(fit_take_file_with_take(&parquet, &models, &config(FitInit::Estimator), None).is_err());

    let run = |init| -> (FitStageReport, TakeFit) {
        let report =
            fit_stage_with_take(&parquet, &models, &config(init), Some(take_dir), &out.path().join("fit.parquet"))
                .unwrap();
        let (fit, _) = fit_take_file_with_take(&parquet, &models, &config(init), Some(take_dir)).unwrap();
        (report, fit)
    };
    let (rest, rest_fit) = run(FitInit::Rest);
    let (est, est_fit) = run(FitInit::Estimator);
    let (r, e) = (&rest.hands[0], &est.hands[0]);
    let below = |fit: &TakeFit| {
        let errs: Vec<f64> = fit.fitted().map(|(_, f)| f.fit.report.mean_error).collect();
        errs.iter().filter(|x| **x < 1e-4).count() as f64 / errs.len() as f64
    };
    let initial = |fit: &TakeFit, frames: std::ops::Range<u64>| {
        mean(fit.fitted().filter(|(row, _)| frames.contains(&row.frame)).map(|(_, f)| f.fit.report.initial_mean_error))
    };
    eprintln!(
        "fit stage, {} frames — init = rest: converged {:.3}, below 0.1 mm {:.3}, {:.1} iterations, mean error {:.4} mm, \
         start error {:.2} mm; init = estimator: converged {:.3}, below 0.1 mm {:.3}, {:.1} iterations, mean error \
         {:.4} mm, start error {:.2} mm (ego-camera starts {:.2} mm, exo-camera starts {:.2} mm); starts: {} estimator, \
         {} rest, sources {:?}",
        e.fitted,
        r.converged_fraction,
        below(&rest_fit),
        r.mean_iterations,
        r.mean_error_m * 1e3,
        initial(&rest_fit, 0..FRAMES) * 1e3,
        e.converged_fraction,
        below(&est_fit),
        e.mean_iterations,
        e.mean_error_m * 1e3,
        initial(&est_fit, 0..FRAMES) * 1e3,
        initial(&est_fit, 0..EXO_INIT) * 1e3,
        initial(&est_fit, EXO_INIT..NO_INIT) * 1e3,
        e.estimator_starts,
        e.rest_starts,
        est.init_sources,
    );

    // Every frame triangulates (noise-free views), and each start is the one asked for.
    assert_eq!((r.fitted, e.fitted), (FRAMES as usize, FRAMES as usize));
    assert_eq!((r.rest_starts, r.estimator_starts), (FRAMES as usize, 0));
    assert_eq!(rest.init_sources, None);
    let sources = est.init_sources.unwrap()[0];
    assert_eq!(
        (sources.rows, sources.ego_camera, sources.other_camera, sources.missing, sources.no_camera_pose),
        (FRAMES as usize, EXO_INIT as usize, (NO_INIT - EXO_INIT) as usize, (FRAMES - NO_INIT) as usize, 0)
    );
    assert_eq!((e.estimator_starts, e.rest_starts), (NO_INIT as usize, (FRAMES - NO_INIT) as usize));
    for (row, f) in est_fit.fitted() {
        assert_eq!(f.start == FitStart::Estimator, row.frame < NO_INIT, "frame {}", row.frame);
    }
    // The start is the estimator's pose in the ego frame with the wrist on the target: exo-camera poses were
    // rotated back correctly (and the confident, right camera chosen), so they start as close as ego ones.
    let (ego_start, exo_start) = (initial(&est_fit, 0..EXO_INIT), initial(&est_fit, EXO_INIT..NO_INIT));
    assert!(exo_start < 1.5 * ego_start + 2e-3, "exo-camera starts {exo_start} m vs ego-camera starts {ego_start} m");
    // The rotation path exactly: an exo-camera start's root rotation is the estimator's (ego-frame) one.
    let rows = trihands_triangulation::take_parquet::read_take_parquet(&parquet).unwrap();
    let (starts, _) = trihands_pipeline::fit_init::estimator_starts(
        take_dir,
        &rows,
        trihands_mano::take_fit::KeypointFrame::EgoCamera,
    )
    .unwrap();
    for (row, start) in rows.iter().zip(&starts) {
        let want = &synthetic.estimator[row.frame as usize];
        match start {
            Some(s) => {
                let gap = (Rotation3::new(s.global_orient).into_inner()
                    - Rotation3::new(want.global_orient).into_inner())
                .amax();
                assert!(gap < 1e-9, "frame {}: root matrix off by {gap}", row.frame);
                let HandPose::AxisAngle(hp) = &want.hand_pose else { unreachable!() };
                // (serde_json's default float parser may differ from the written value in the last bit.)
                assert!(s.hand_pose.iter().zip(hp).all(|(a, b)| (a - b).abs() < 1e-12), "frame {}", row.frame);
            }
            // (The left hand is not in the take: its rows have no joints and no start.)
            None => assert!(row.frame >= NO_INIT || !row.has_joints(), "frame {} has no start", row.frame),
        }
    }
    // Not worse than the rest start: convergence, accuracy, iterations.
    assert!(
        e.converged_fraction >= r.converged_fraction,
        "converged {} vs {}",
        e.converged_fraction,
        r.converged_fraction
    );
    assert!(below(&est_fit) >= below(&rest_fit));
    assert!(e.mean_error_m <= r.mean_error_m, "mean error {} vs {}", e.mean_error_m, r.mean_error_m);
    assert!(e.mean_iterations <= r.mean_iterations, "iterations {} vs {}", e.mean_iterations, r.mean_iterations);
}
