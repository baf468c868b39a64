//! The subset search (early rejection, failed-joints-first order) against a plain reference that evaluates
//! every joint of every subset and applies the rule as written: same chosen subset, inlier count and points
//! (refinement off) for every counting rule, on noisy takes with outliers and missed detections.

use nalgebra::{Matrix3x4, Vector2, Vector3};
use trihands_geometry::CameraModel;
use trihands_triangulation::NUM_JOINTS;
use trihands_triangulation::dlt::{DltSolver, triangulate};
use trihands_triangulation::select::{
    DropReason, FrameCamera, HandKeypoints, HandOutcome, InlierCounting, SelectionConfig, SubsetSearch,
    triangulate_hand,
};
use trihands_triangulation::synthetic::{SceneConfig, generate};
use trihands_triangulation::take::usable_keypoints;

struct RefChoice {
    /// Bit mask over the frame's camera indices.
    subset: u32,
    inliers: usize,
    points: [Option<Vector3<f64>>; NUM_JOINTS],
}

/// The rule as written, evaluated in full for every subset (ego at `cameras[0]`).
fn reference(cams: &[FrameCamera<'_>], kps: &[HandKeypoints], cfg: &SelectionConfig) -> Option<RefChoice> {
    // Candidate cameras: a pose and ≥ 1 observed joint; the ego camera must be one.
    let usable: Vec<usize> = (0..cams.len())
        .filter(|&c| {
            cams[c].camera_from_world.is_some()
                && kps[c].iter().flatten().any(|p| cams[c].camera.normalized(p).is_some())
        })
        .collect();
    if usable.first() != Some(&0) || usable.len() < 2 {
        return None;
    }
    let need = |n: usize| ((cfg.min_joint_fraction * n as f64) - 1e-9).ceil() as usize;
    let mut best: Option<(usize, f64, u32, RefChoice)> = None;
    let others = &usable[1..];
    for bits in 1u32..(1 << others.len()) {
        let members: Vec<usize> =
            std::iter::once(0).chain((0..others.len()).filter(|i| bits & (1 << i) != 0).map(|i| others[i])).collect();
        let mask: u32 = members.iter().map(|&c| 1u32 << c).sum();
        let (mut joint_pass, mut joint_den, mut obs_pass, mut obs_den) = (0, 0, 0, 0);
        let mut cam_pass = vec![0usize; cams.len()];
        let mut cam_den = vec![0usize; cams.len()];
        let (mut err_sum, mut err_n) = (0.0, 0usize);
        let mut points = [None; NUM_JOINTS];
        let mut pass = [false; NUM_JOINTS];
        for j in 0..NUM_JOINTS {
            let seen: Vec<usize> = members
                .iter()
                .copied()
                .filter(|&c| kps[c][j].is_some_and(|p| cams[c].camera.normalized(&p).is_some()))
                .collect();
            if seen.len() < 2 && !cfg.untriangulable_joint_fails {
                continue;
            }
            joint_den += 1;
            let ps: Vec<Matrix3x4<f64>> = seen
                .iter()
                .map(|&c| cams[c].camera_from_world.unwrap().to_homogeneous().fixed_view::<3, 4>(0, 0).into_owned())
                .collect();
            let xs: Vec<Vector2<f64>> =
                seen.iter().map(|&c| cams[c].camera.normalized(&kps[c][j].unwrap()).unwrap()).collect();
            let x = if seen.len() >= 2 { triangulate(&ps, &xs, DltSolver::InverseIteration) } else { None };
            let mut all_ok = x.is_some();
            for &c in &seen {
                cam_den[c] += 1;
                obs_den += 1;
                let Some(x) = x else { continue };
                let pc = cams[c].camera_from_world.unwrap() * nalgebra::Point3::from(x);
                let err =
                    cams[c].camera.project(&pc.coords).map_or(f64::INFINITY, |px| (px - kps[c][j].unwrap()).norm());
                let tau = cfg.threshold_fraction * f64::from(cams[c].camera.image_size().max_side());
                if err <= tau {
                    cam_pass[c] += 1;
                    obs_pass += 1;
                } else {
                    all_ok = false;
                }
                err_sum += if err.is_finite() { err } else { 1e6 };
                err_n += 1;
            }
            points[j] = x;
            pass[j] = all_ok;
            joint_pass += usize::from(all_ok);
        }
        let valid = match cfg.counting {
            InlierCounting::PerJoint => joint_den > 0 && joint_pass >= need(joint_den),
            InlierCounting::Pooled => obs_den > 0 && obs_pass >= need(obs_den),
            InlierCounting::PerCamera => members.iter().all(|&c| cam_den[c] > 0 && cam_pass[c] >= need(cam_den[c])),
        };
        if !valid {
            continue;
        }
        let mean = err_sum / err_n as f64;
        let better = best.as_ref().is_none_or(|(size, m, bm, _)| {
            members.len() > *size
                || (members.len() == *size && (mean < *m - 1e-12 || ((mean - m).abs() <= 1e-12 && mask < *bm)))
        });
        if better {
            let inliers = pass.iter().filter(|p| **p).count();
            let out = points.map(|p| p);
            let points = std::array::from_fn(|j| if pass[j] { out[j] } else { None });
            best = Some((members.len(), mean, mask, RefChoice { subset: mask, inliers, points }));
        }
    }
    best.map(|(_, _, _, c)| c)
}

#[test]
fn early_rejection_matches_the_plain_rule() {
    let scene = generate(&SceneConfig::noisy_with_outliers(60, 5)).unwrap();
    let take = &scene.take;
    let mut compared = 0;
    for counting in [InlierCounting::PerJoint, InlierCounting::PerCamera, InlierCounting::Pooled] {
        for untriangulable_joint_fails in [true, false] {
            for search in [SubsetSearch::LargestFirst, SubsetSearch::Exhaustive] {
                let cfg = SelectionConfig {
                    counting,
                    untriangulable_joint_fails,
                    search,
                    refine: false,
                    // The reference implements the paper's rule; the plausibility checks are off.
                    ..SelectionConfig::paper()
                };
                for f in &take.frames {
                    let cams = take.frame_cameras(f);
                    for hand in f.hands.iter().flatten() {
                        let kps: Vec<HandKeypoints> = hand.iter().map(|k| usable_keypoints(k, 0.0)).collect();
                        let got = triangulate_hand(&cams, take.ego, &kps, &cfg).unwrap();
                        match (reference(&cams, &kps, &cfg), got) {
                            (None, HandOutcome::Dropped(r)) => assert_ne!(r, DropReason::NotAnnotated),
                            (Some(want), HandOutcome::Estimated(e)) => {
                                assert_eq!(e.subset, want.subset, "{counting:?} frame {}", f.frame);
                                assert_eq!(e.inlier_joints, want.inliers, "{counting:?} frame {}", f.frame);
                                for (a, b) in e.joints.iter().zip(&want.points) {
                                    match (a, b) {
                                        (Some(a), Some(b)) => assert!((a - b).norm() < 1e-9),
                                        (None, None) => {}
                                        _ => panic!("{counting:?} frame {}: joint presence differs", f.frame),
                                    }
                                }
                                compared += 1;
                            }
                            (want, got) => panic!(
                                "{counting:?} frame {}: reference {:?} vs {got:?}",
                                f.frame,
                                want.map(|w| w.subset)
                            ),
                        }
                    }
                }
            }
        }
    }
    assert!(compared > 500, "only {compared} estimates compared");
}
