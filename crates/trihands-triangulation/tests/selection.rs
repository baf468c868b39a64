//! Acceptance 3 (subset selection edge cases), acceptance 4 at take level, and the "never increases the
//! Huber cost" property on whole takes.

use nalgebra::{Isometry3, UnitQuaternion, Vector2, Vector3};
use trihands_triangulation::NUM_JOINTS;
use trihands_triangulation::pipeline::{TakeConfig, mpjpe, triangulate_take};
use trihands_triangulation::select::{
    DropReason, HandKeypoints, HandOutcome, NO_KEYPOINTS, SelectionConfig, triangulate_hand,
};
use trihands_triangulation::synthetic::{SceneConfig, SyntheticTake, generate};
use trihands_triangulation::take::usable_keypoints;

fn scene(frames: usize, noise: f64) -> SyntheticTake {
    generate(&SceneConfig { num_frames: frames, noise_px: noise, miss_prob: 0.0, seed: 11, ..SceneConfig::default() })
        .unwrap()
}

fn hand_inputs(s: &SyntheticTake, f: usize, h: usize) -> Vec<HandKeypoints> {
    let frame = &s.take.frames[f];
    frame.hands[h].as_ref().unwrap().iter().map(|k| usable_keypoints(k, 0.0)).collect()
}

fn estimate(o: &HandOutcome) -> &trihands_triangulation::HandEstimate {
    match o {
        HandOutcome::Estimated(e) => e,
        HandOutcome::Dropped(r) => panic!("dropped: {r:?}"),
    }
}

#[test]
fn clean_scene_uses_all_cameras_and_is_exact() {
    let s = scene(5, 0.0);
    let res = triangulate_take(&s.take, &TakeConfig::default()).unwrap();
    assert_eq!(res.summary.hand_frames_triangulated, 10);
    assert_eq!(res.summary.camera_count_histogram.get(&6), Some(&10));
    let pairs = res.rows.iter().map(|r| (&r.joints_world, &s.ground_truth[r.frame as usize][r.hand.index()]));
    let (err, n) = mpjpe(pairs);
    assert_eq!(n, 10 * NUM_JOINTS);
    assert!(err < 1e-6, "{err}");
    // Ego-frame joints are the world joints seen from the ego camera.
    let r = &res.rows[0];
    let ego_from_world = s.take.ego_from_world(&s.take.frames[0]).unwrap();
    let w = r.joints_world[5].unwrap();
    assert!((ego_from_world * nalgebra::Point3::from(w)).coords.metric_distance(&r.joints_ego[5].unwrap()) < 1e-12);
}

#[test]
fn one_exo_camera_wildly_off_is_left_out() {
    let mut s = scene(6, 1.0);
    // Corrupt cam02's calibration by 4°: its reprojections land ~120 px away, far beyond τ = 38.4 px.
    let cam = &mut s.take.cameras[2];
    let p = cam.world_from_camera.unwrap();
    cam.world_from_camera =
        Some(p * Isometry3::from_parts(Default::default(), UnitQuaternion::from_euler_angles(0.0, 0.07, 0.0)));
    for cfg in [
        SelectionConfig::default(),
        SelectionConfig { search: trihands_triangulation::select::SubsetSearch::Exhaustive, ..Default::default() },
    ] {
        let res = triangulate_take(&s.take, &TakeConfig { selection: cfg, ..Default::default() }).unwrap();
        for r in &res.rows {
            let e = r.estimate().expect("triangulated");
            assert_eq!(e.subset & (1 << 2), 0, "frame {} used the bad camera", r.frame);
            assert_eq!(e.num_cameras(), 5);
            assert!(e.reprojection_px[2].is_nan());
            if cfg.search == trihands_triangulation::select::SubsetSearch::Exhaustive {
                assert_eq!(e.subsets_evaluated, 31);
            }
        }
        let (err, _) =
            mpjpe(res.rows.iter().map(|r| (&r.joints_world, &s.ground_truth[r.frame as usize][r.hand.index()])));
        assert!(err < 0.005, "MPJPE {err}");
    }
}

#[test]
fn missing_ego_camera_drops_the_frame() {
    let s = scene(1, 1.0);
    let cams = s.take.frame_cameras(&s.take.frames[0]);
    let mut kps = hand_inputs(&s, 0, 0);
    kps[0] = NO_KEYPOINTS;
    let cfg = SelectionConfig::default();
    assert_eq!(triangulate_hand(&cams, 0, &kps, &cfg).unwrap(), HandOutcome::Dropped(DropReason::EgoNotObserved));
    // An ego camera without a pose at this frame.
    let mut no_pose = cams.clone();
    no_pose[0].camera_from_world = None;
    let kps = hand_inputs(&s, 0, 0);
    assert_eq!(triangulate_hand(&no_pose, 0, &kps, &cfg).unwrap(), HandOutcome::Dropped(DropReason::EgoPoseMissing));
    // Only the ego camera sees the hand.
    let mut only_ego = vec![NO_KEYPOINTS; cams.len()];
    only_ego[0] = kps[0];
    assert_eq!(triangulate_hand(&cams, 0, &only_ego, &cfg).unwrap(), HandOutcome::Dropped(DropReason::TooFewCameras));
    // In a take the frame is dropped with the reason in the summary.
    let mut take = s.take.clone();
    if let Some(h) = take.frames[0].hands[1].as_mut() {
        h[0] = [None; NUM_JOINTS];
    }
    let res = triangulate_take(&take, &TakeConfig::default()).unwrap();
    assert_eq!(res.summary.dropped.get("ego_not_observed"), Some(&1));
    assert!(res.rows[1].joints_world.iter().all(|j| j.is_none()));
}

#[test]
fn only_two_cameras_see_the_hand() {
    let s = scene(1, 1.0);
    let cams = s.take.frame_cameras(&s.take.frames[0]);
    let all = hand_inputs(&s, 0, 1);
    let mut kps = vec![NO_KEYPOINTS; cams.len()];
    kps[0] = all[0];
    kps[3] = all[3];
    let out = triangulate_hand(&cams, 0, &kps, &SelectionConfig::default()).unwrap();
    let e = estimate(&out);
    assert_eq!(e.subset, 0b1001);
    assert_eq!(e.subsets_evaluated, 1);
    let gt = &s.ground_truth[0][1];
    for (j, p) in e.joints.iter().enumerate() {
        assert!((p.expect("joint") - gt[j]).norm() < 0.02, "joint {j}");
    }
    assert!(e.refined_cost <= e.dlt_cost);
}

#[test]
fn nan_keypoints_are_missed_detections() {
    let s = scene(1, 1.0);
    let cams = s.take.frame_cameras(&s.take.frames[0]);
    let mut kps = hand_inputs(&s, 0, 0);
    kps[1] = [Some(Vector2::new(f64::NAN, f64::NAN)); NUM_JOINTS];
    kps[2][4] = Some(Vector2::new(f64::NAN, 3.0));
    kps[3][7] = Some(Vector2::new(f64::INFINITY, 3.0));
    let out = triangulate_hand(&cams, 0, &kps, &SelectionConfig::default()).unwrap();
    let e = estimate(&out);
    assert_eq!(e.subset & 0b10, 0, "the all-NaN camera is not a candidate");
    assert_eq!(e.num_cameras(), 5);
    assert!(e.joints.iter().all(|j| j.is_some_and(|p| p.iter().all(|v| v.is_finite()))));
    // All-NaN everywhere: dropped, no panic.
    let nan = vec![[Some(Vector2::new(f64::NAN, 0.0)); NUM_JOINTS]; cams.len()];
    assert_eq!(
        triangulate_hand(&cams, 0, &nan, &SelectionConfig::default()).unwrap(),
        HandOutcome::Dropped(DropReason::EgoNotObserved)
    );
    // NaN confidences are rejected by the confidence filter.
    let mut kp = s.take.frames[0].hands[0].as_ref().unwrap()[0];
    if let Some(k) = kp[0].as_mut() {
        k.confidence = Some(f64::NAN);
    }
    assert!(usable_keypoints(&kp, 0.0)[0].is_none());
}

#[test]
fn counting_rules_and_validation() {
    let s = scene(2, 1.0);
    for counting in [
        trihands_triangulation::select::InlierCounting::PerJoint,
        trihands_triangulation::select::InlierCounting::PerCamera,
        trihands_triangulation::select::InlierCounting::Pooled,
    ] {
        let cfg = SelectionConfig { counting, ..Default::default() };
        let res = triangulate_take(&s.take, &TakeConfig { selection: cfg, ..Default::default() }).unwrap();
        assert_eq!(res.summary.hand_frames_triangulated, 4, "{counting:?}");
    }
    let bad = SelectionConfig { min_joint_fraction: 1.5, ..Default::default() };
    assert!(triangulate_take(&s.take, &TakeConfig { selection: bad, ..Default::default() }).is_err());
    let cams = s.take.frame_cameras(&s.take.frames[0]);
    assert!(triangulate_hand(&cams, 9, &vec![NO_KEYPOINTS; cams.len()], &SelectionConfig::default()).is_err());
    assert!(triangulate_hand(&cams, 0, &[NO_KEYPOINTS], &SelectionConfig::default()).is_err());
}

#[test]
fn gaps_of_1_12_13_frames_in_a_take() {
    let s = scene(70, 0.5);
    let mut take = s.take.clone();
    // Remove the right hand's ego observations on frame 10 (gap 1), 20..32 (gap 12), 40..53 (gap 13).
    let gaps = [(10usize, 1usize), (20, 12), (40, 13)];
    for &(start, len) in &gaps {
        for f in start..start + len {
            if let Some(h) = take.frames[f].hands[0].as_mut() {
                h[0] = [None; NUM_JOINTS];
            }
        }
    }
    let res = triangulate_take(&take, &TakeConfig::default()).unwrap();
    let right: Vec<_> = res.rows.iter().filter(|r| r.hand.index() == 0).collect();
    for (f, r) in right.iter().enumerate() {
        let in_gap = |g: (usize, usize)| (g.0..g.0 + g.1).contains(&f);
        if in_gap(gaps[0]) || in_gap(gaps[1]) {
            assert!(r.estimate().is_none() && r.interpolated.iter().all(|b| *b), "frame {f} should be interpolated");
            let gt = &s.ground_truth[f][0];
            for (j, p) in r.joints_world.iter().enumerate() {
                assert!((p.expect("filled") - gt[j]).norm() < 0.03, "frame {f} joint {j}");
            }
        } else if in_gap(gaps[2]) {
            assert!(
                r.joints_world.iter().all(|p| p.is_none()) && !r.is_interpolated(),
                "frame {f} should stay missing"
            );
        } else {
            assert!(r.estimate().is_some() && !r.is_interpolated(), "frame {f}");
        }
    }
    assert_eq!(res.summary.hand_frames_interpolated, 13);
    assert_eq!(res.summary.dropped.get("ego_not_observed"), Some(&26));
    assert_eq!(res.summary.hand_frames_out, 140 - 13);
    // Interpolated joints also get ego-frame coordinates (the ego pose is known at every frame).
    assert!(right[10].joints_ego.iter().all(|p| p.is_some()));
}

#[test]
fn refinement_never_increases_cost_on_corrupted_takes() {
    let s = generate(&SceneConfig::noisy_with_outliers(12, 5)).unwrap();
    let res = triangulate_take(&s.take, &TakeConfig::default()).unwrap();
    let mut n = 0;
    for r in &res.rows {
        if let Some(e) = r.estimate() {
            assert!(e.refined_cost <= e.dlt_cost + 1e-12, "frame {}: {} > {}", r.frame, e.refined_cost, e.dlt_cost);
            n += 1;
        }
    }
    assert!(n >= 20, "only {n} hand-frames triangulated");
    assert!(res.summary.huber_cost_refined < res.summary.huber_cost_dlt);
    let _ = Vector3::<f64>::zeros();
}
