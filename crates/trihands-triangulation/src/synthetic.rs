//! A seeded synthetic multi-view hand scene, for tests, benches and the demo.
//!
//! * World frame z up (as Aria MPS). A person stands at the origin looking along +x; the **ego camera** is an
//!   Aria RGB Fisheye624 (the real 1408×1408 MPS-sample calibration of cameras.md §4.1) on a head that sways
//!   and turns smoothly, aimed at the hands.
//! * `num_exo` **exo cameras** (GoPro-like Kannala–Brandt, 3840×2160, f = 1761 px, the real k of cameras.md
//!   §4.1) on a ring 1.9–2.4 m around the workspace, 1.2–2.0 m high, looking at it.
//! * Two **21-joint hands** (Ego-Exo4D order) with plausible bone lengths; wrists on smooth sum-of-sines
//!   trajectories, wrist orientation and finger flexion varying smoothly.
//! * Corruptions of the 2-D keypoints: Gaussian pixel noise, missed detections, keypoints outside the image,
//!   isolated gross outliers (50–300 px), a second person's hand replacing a hand in an exo camera, and
//!   left/right swaps in an exo camera. The ego camera is never given whole-hand corruptions (it is the
//!   camera the pipeline trusts most), but it gets noise, misses and isolated outliers.
//!
//! Everything is drawn from a ChaCha8 stream seeded by `SceneConfig::seed`.

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector2, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};
use trihands_geometry::{AnyCamera, CameraModel, Fisheye624, ImageSize, KannalaBrandt, Pose};

use crate::error::Result;
use crate::joints::{Hand, NUM_JOINTS};
use crate::take::{CameraHandKeypoints, Keypoint, Take, TakeCamera, TakeFrame};

/// The real Aria RGB calibration at 1408×1408 (MPS sample, cameras.md §4.1), in Aria's parameter order.
pub const ARIA_RGB_1408_PARAMS: [f64; 15] = [
    609.099, 714.494, 705.405, 0.41535, -0.46661, 0.03941, 1.30498, -1.76827, 0.65260, 7.80e-5, 6.02e-4, -1.115e-3,
    6.17e-4, -2.339e-3, 1.661e-3,
];

/// Parameters of a synthetic scene.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SceneConfig {
    /// Frames (30 fps).
    pub num_frames: usize,
    /// Exo cameras (the rig has `num_exo + 1` cameras).
    pub num_exo: usize,
    /// Seed.
    pub seed: u64,
    /// σ of the Gaussian pixel noise.
    pub noise_px: f64,
    /// Probability that a keypoint is missed.
    pub miss_prob: f64,
    /// Probability that a keypoint is a gross outlier (offset 50–300 px in a random direction).
    pub outlier_prob: f64,
    /// Probability, per frame, hand and exo camera, that the detection is another person's hand.
    pub second_person_prob: f64,
    /// Probability, per frame and exo camera, that left and right are swapped.
    pub swap_prob: f64,
    /// Probability, per frame and hand, of a **near-epipolar outlier in a two-view subset** (issue 15), made
    /// on purpose: one exo camera `a` is kept clean except for one joint, whose keypoint is moved along the
    /// epipolar line of the ego observation (to the projection of a point 0.5–20× the true depth on the ego
    /// ray, ≥ 60 px from the truth, plus 0–6 px off the line); every other exo camera gets either a
    /// whole-hand offset of 120–300 px or 3 isolated 60–300 px outliers of that hand, so that only the
    /// two-camera subset {ego, a} passes the paper's rule and its outlier joint reprojects within τ_c.
    /// Drawn from a separate stream, so 0 leaves every other draw of the scene unchanged.
    pub epipolar_outlier_prob: f64,
}

impl Default for SceneConfig {
    fn default() -> Self {
        Self {
            num_frames: 60,
            num_exo: 5,
            seed: 7,
            noise_px: 1.0,
            miss_prob: 0.05,
            outlier_prob: 0.0,
            second_person_prob: 0.0,
            swap_prob: 0.0,
            epipolar_outlier_prob: 0.0,
        }
    }
}

impl SceneConfig {
    /// The scene of acceptance 2: σ = 1 px and ≈10 % gross outliers in all: 2 % isolated outliers in every
    /// camera, and in the exo cameras 5 % second-person hands and 4 % left/right swaps (per hand-frame), the
    /// detection-level failures the subset rule is designed for. (With ≥ 5 % *isolated* outliers per keypoint
    /// the paper's 95 %-of-joints rule drops most frames by construction.)
    pub fn noisy_with_outliers(num_frames: usize, seed: u64) -> Self {
        Self {
            num_frames,
            seed,
            noise_px: 1.0,
            miss_prob: 0.05,
            outlier_prob: 0.02,
            second_person_prob: 0.05,
            swap_prob: 0.04,
            ..Self::default()
        }
    }

    /// The issue-15 scenes: [`Self::noisy_with_outliers`] on a rig of `num_cameras` (3–6: the ego camera and
    /// `num_cameras − 1` exo cameras) plus near-epipolar outliers in two-view subsets in 10 % of the
    /// hand-frames.
    pub fn epipolar_outliers(num_cameras: usize, num_frames: usize, seed: u64) -> Self {
        Self {
            num_exo: num_cameras.saturating_sub(1).max(1),
            epipolar_outlier_prob: 0.10,
            ..Self::noisy_with_outliers(num_frames, seed)
        }
    }
}

/// A synthetic take and its ground truth.
#[derive(Clone, Debug)]
pub struct SyntheticTake {
    /// The take (cameras, ego poses per frame, corrupted keypoints).
    pub take: Take,
    /// Ground-truth world joints per frame and hand (right = 0, left = 1).
    pub ground_truth: Vec<[[Vector3<f64>; NUM_JOINTS]; 2]>,
    /// The near-epipolar outliers made on purpose: (frame index, hand index, camera index, joint).
    pub epipolar_outliers: Vec<(usize, usize, usize, usize)>,
}

/// Camera → world pose of a camera at `eye` looking at `target` (camera x right, y down, z forward; world z up).
pub fn look_at(eye: &Vector3<f64>, target: &Vector3<f64>, roll: f64) -> Pose {
    let z = (target - eye).normalize();
    let up = Vector3::z();
    let x0 = z.cross(&up);
    let x0 = if x0.norm() < 1e-9 { Vector3::x() } else { x0.normalize() };
    let y0 = z.cross(&x0);
    let (s, c) = roll.sin_cos();
    let x = x0 * c + y0 * s;
    let y = z.cross(&x);
    let r = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
    Isometry3::from_parts(Translation3::from(*eye), UnitQuaternion::from_rotation_matrix(&r))
}

/// Joints of a hand in its own frame (x towards the fingers, y towards the thumb for the right hand, z out of
/// the back of the hand), with finger flexion `flex` (radians per joint) and thumb flexion `thumb_flex`.
pub fn hand_joints_local(hand: Hand, flex: f64, thumb_flex: f64) -> [Vector3<f64>; NUM_JOINTS] {
    let mirror = if hand == Hand::Right { 1.0 } else { -1.0 };
    let mut j = [Vector3::zeros(); NUM_JOINTS];
    // Fingers: base (MCP) position and the three segment lengths.
    let fingers: [(Vector3<f64>, [f64; 3]); 4] = [
        (Vector3::new(0.090, 0.026, 0.0), [0.040, 0.025, 0.020]),
        (Vector3::new(0.094, 0.006, 0.0), [0.045, 0.028, 0.022]),
        (Vector3::new(0.089, -0.013, 0.0), [0.042, 0.026, 0.021]),
        (Vector3::new(0.080, -0.031, 0.0), [0.033, 0.020, 0.018]),
    ];
    for (f, (base, lengths)) in fingers.iter().enumerate() {
        let first = 5 + 4 * f;
        let mut p = *base;
        j[first] = p;
        let mut angle = 0.0;
        for (s, len) in lengths.iter().enumerate() {
            angle += flex * (1.0 + 0.1 * f as f64);
            p += Vector3::new(angle.cos(), 0.0, -angle.sin()) * *len;
            j[first + 1 + s] = p;
        }
    }
    // Thumb: from the CMC joint, pointing forward and sideways, bending towards the palm.
    let mut p = Vector3::new(0.022, 0.022, -0.012);
    j[1] = p;
    let lengths = [0.038, 0.032, 0.026];
    let mut angle = 0.0;
    for (s, len) in lengths.iter().enumerate() {
        angle += thumb_flex;
        let d = Vector3::new(0.62 * angle.cos(), 0.78 * angle.cos(), -angle.sin()).normalize();
        p += d * *len;
        j[2 + s] = p;
    }
    for v in j.iter_mut() {
        v.y *= mirror;
    }
    j
}

fn smooth(t: f64, a: f64, f: f64, phase: f64) -> f64 {
    a * (std::f64::consts::TAU * f * t + phase).sin()
}

/// The ego camera model of the synthetic rig.
pub fn ego_camera() -> Result<AnyCamera> {
    // Aria's default RGB validity (1.0 rad, radius 1415 px at 2880²) rescaled to 1408².
    Ok(Fisheye624::new(ARIA_RGB_1408_PARAMS, ImageSize::new(1408, 1408), 1.0, Some(1415.0 * 1408.0 / 2880.0))?.into())
}

/// The exo camera model of the synthetic rig.
pub fn exo_camera() -> Result<AnyCamera> {
    Ok(KannalaBrandt::new(
        1761.276,
        1761.276,
        1919.5,
        1079.5,
        [0.036902, 0.057131, -0.057154, 0.018458],
        ImageSize::new(3840, 2160),
    )?
    .into())
}

/// Generates a synthetic take.
pub fn generate(cfg: &SceneConfig) -> Result<SyntheticTake> {
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let ego_cam = ego_camera()?;
    let exo_cam = exo_camera()?;
    let workspace = Vector3::new(0.45, 0.0, 1.1);
    let mut cameras = vec![TakeCamera { name: "aria01".into(), camera: ego_cam, world_from_camera: None }];
    let n_exo = cfg.num_exo.max(1);
    for i in 0..n_exo {
        let az = (-110.0 + 220.0 * i as f64 / (n_exo.max(2) - 1) as f64).to_radians() + rng.random_range(-0.1..0.1);
        let radius = rng.random_range(1.9..2.4);
        let height = rng.random_range(1.2..2.0);
        let eye = workspace + Vector3::new(radius * az.cos(), radius * az.sin(), height - workspace.z);
        let target = workspace + Vector3::new(rng.random_range(-0.1..0.1), rng.random_range(-0.1..0.1), 0.0);
        cameras.push(TakeCamera {
            name: format!("cam{:02}", i + 1),
            camera: exo_cam.clone(),
            world_from_camera: Some(look_at(&eye, &target, rng.random_range(-0.05..0.05))),
        });
    }
    let phases: Vec<f64> = (0..24).map(|_| rng.random_range(0.0..std::f64::consts::TAU)).collect();
    let noise =
        Normal::new(0.0, cfg.noise_px.max(0.0)).map_err(|e| crate::TriangulationError::InvalidConfig(e.to_string()))?;
    let mut frames = Vec::with_capacity(cfg.num_frames);
    let mut ground_truth = Vec::with_capacity(cfg.num_frames);
    let mut erng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x15_0e91_9015);
    let mut epipolar = Vec::new();
    for f in 0..cfg.num_frames {
        let t = f as f64 / 30.0;
        // Head: sways and turns slowly.
        let head = Vector3::new(
            smooth(t, 0.03, 0.2, phases[0]),
            smooth(t, 0.04, 0.15, phases[1]),
            1.62 + smooth(t, 0.02, 0.3, phases[2]),
        );
        let look = workspace + Vector3::new(smooth(t, 0.05, 0.25, phases[3]), smooth(t, 0.08, 0.2, phases[4]), -0.02);
        let ego_pose = look_at(&head, &look, smooth(t, 0.08, 0.1, phases[5]));
        let mut gt = [[Vector3::zeros(); NUM_JOINTS]; 2];
        let mut second = [[Vector3::zeros(); NUM_JOINTS]; 2];
        for hand in Hand::BOTH {
            let h = hand.index();
            let side = if hand == Hand::Right { -1.0 } else { 1.0 };
            let o = 6 + 9 * h;
            let wrist = workspace
                + Vector3::new(
                    -0.08 + smooth(t, 0.08, 0.35, phases[o]),
                    side * 0.16 + smooth(t, 0.07, 0.28, phases[o + 1]),
                    smooth(t, 0.06, 0.4, phases[o + 2]),
                );
            let rot = UnitQuaternion::from_euler_angles(
                side * 0.3 + smooth(t, 0.4, 0.3, phases[o + 3]),
                -0.3 + smooth(t, 0.3, 0.25, phases[o + 4]),
                smooth(t, 0.5, 0.2, phases[o + 5]),
            );
            let flex = 0.35 + smooth(t, 0.3, 0.5, phases[o + 6]);
            let thumb = 0.25 + smooth(t, 0.2, 0.45, phases[o + 7]);
            let local = hand_joints_local(hand, flex, thumb);
            for (k, p) in local.iter().enumerate() {
                gt[h][k] = wrist + rot * p;
                second[h][k] = gt[h][k] + Vector3::new(0.55, -side * 0.45, 0.05);
            }
        }
        let mut world_from_camera = vec![None; cameras.len()];
        world_from_camera[0] = Some(ego_pose);
        let mut hands: [Vec<CameraHandKeypoints>; 2] = [Vec::new(), Vec::new()];
        for (c, cam) in cameras.iter().enumerate() {
            let Some(world_from_cam) = world_from_camera[c].or(cam.world_from_camera) else { continue };
            let cam_from_world = world_from_cam.inverse();
            let is_exo = c != 0;
            let mut per_hand = [[None; NUM_JOINTS]; 2];
            for hand in Hand::BOTH {
                let h = hand.index();
                let source =
                    if is_exo && rng.random_bool(cfg.second_person_prob.clamp(0.0, 1.0)) { &second[h] } else { &gt[h] };
                for (k, p) in source.iter().enumerate() {
                    let pc = cam_from_world * Point3::from(*p);
                    let Some(px) = cam.camera.project_in_image(&pc.coords) else { continue };
                    if rng.random_bool(cfg.miss_prob.clamp(0.0, 1.0)) {
                        continue;
                    }
                    let mut px = px + Vector2::new(noise.sample(&mut rng), noise.sample(&mut rng));
                    if rng.random_bool(cfg.outlier_prob.clamp(0.0, 1.0)) {
                        let a: f64 = rng.random_range(0.0..std::f64::consts::TAU);
                        px += Vector2::new(a.cos(), a.sin()) * rng.random_range(50.0..300.0);
                    }
                    per_hand[h][k] = Some(Keypoint { pixel: px, confidence: Some(rng.random_range(0.5..1.0)) });
                }
            }
            if is_exo && rng.random_bool(cfg.swap_prob.clamp(0.0, 1.0)) {
                per_hand.swap(0, 1);
            }
            let [r, l] = per_hand;
            hands[0].push(r);
            hands[1].push(l);
        }
        if cfg.epipolar_outlier_prob > 0.0 {
            for h in 0..2 {
                if erng.random_bool(cfg.epipolar_outlier_prob.clamp(0.0, 1.0))
                    && let Some((c, j)) = near_epipolar_outlier(&mut erng, &cameras, &ego_pose, &gt[h], &mut hands[h])
                {
                    epipolar.push((f, h, c, j));
                }
            }
        }
        let [r, l] = hands;
        frames.push(TakeFrame { frame: f as u64, world_from_camera, hands: [Some(r), Some(l)] });
        ground_truth.push(gt);
    }
    Ok(SyntheticTake {
        take: Take { name: format!("synthetic-{}", cfg.seed), cameras, ego: 0, frames },
        ground_truth,
        epipolar_outliers: epipolar,
    })
}

fn random_offset(rng: &mut ChaCha8Rng, lo: f64, hi: f64) -> Vector2<f64> {
    let a: f64 = rng.random_range(0.0..std::f64::consts::TAU);
    Vector2::new(a.cos(), a.sin()) * rng.random_range(lo..hi)
}

/// Makes one near-epipolar outlier in a two-view subset (see [`SceneConfig::epipolar_outlier_prob`]);
/// `per_camera[c]` are the hand's keypoints in camera `c` (0 = ego). Returns (camera, joint) when made.
fn near_epipolar_outlier(
    rng: &mut ChaCha8Rng,
    cameras: &[TakeCamera],
    ego_pose: &Pose,
    gt: &[Vector3<f64>; NUM_JOINTS],
    per_camera: &mut [CameraHandKeypoints],
) -> Option<(usize, usize)> {
    let n = cameras.len().min(per_camera.len());
    if n < 2 {
        return None;
    }
    let a = rng.random_range(1..n);
    for b in (1..n).filter(|&b| b != a) {
        if rng.random_bool(0.5) {
            let shift = random_offset(rng, 120.0, 300.0);
            for k in per_camera[b].iter_mut().flatten() {
                k.pixel += shift;
            }
        } else {
            for _ in 0..3 {
                let j = rng.random_range(0..NUM_JOINTS);
                if let Some(k) = per_camera[b][j].as_mut() {
                    k.pixel += random_offset(rng, 60.0, 300.0);
                }
            }
        }
    }
    let world_from_a = cameras[a].world_from_camera?;
    let a_from_world = world_from_a.inverse();
    let ego_from_world = ego_pose.inverse();
    let start = rng.random_range(0..NUM_JOINTS);
    for j in (0..NUM_JOINTS).map(|k| (start + k) % NUM_JOINTS) {
        let (Some(ego_kp), Some(_)) = (per_camera[0][j], per_camera[a][j]) else { continue };
        let Some(ray) = cameras[0].camera.normalized(&ego_kp.pixel) else { continue };
        let depth = (ego_from_world * Point3::from(gt[j])).z;
        let truth_px = cameras[a].camera.project(&(a_from_world * Point3::from(gt[j])).coords)?;
        for _ in 0..10 {
            let s = rng.random_range(0.5f64.ln()..20f64.ln()).exp();
            let p_ego = Point3::new(ray.x, ray.y, 1.0) * (depth * s);
            let p_a = a_from_world * (ego_pose * p_ego);
            let Some(px) = cameras[a].camera.project_in_image(&p_a.coords) else { continue };
            if p_a.z <= 0.0 || (px - truth_px).norm() < 60.0 {
                continue;
            }
            let off = random_offset(rng, 0.0, 6.0);
            if let Some(k) = per_camera[a][j].as_mut() {
                k.pixel = px + off;
            }
            return Some((a, j));
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scene_is_seeded_and_hands_are_visible() {
        let cfg = SceneConfig { num_frames: 20, ..SceneConfig::default() };
        let a = generate(&cfg).unwrap();
        let b = generate(&cfg).unwrap();
        assert_eq!(a.take, b.take);
        assert_eq!(a.take.cameras.len(), 6);
        // Every camera sees most joints of both hands.
        for frame in &a.take.frames {
            for hand in frame.hands.iter().flatten() {
                for (c, kp) in hand.iter().enumerate() {
                    let seen = kp.iter().filter(|k| k.is_some()).count();
                    assert!(seen >= 14, "camera {c} sees only {seen} joints");
                }
            }
        }
        // Bone lengths are hand-like (0.5–10 cm).
        for gt in &a.ground_truth {
            for hand in gt {
                for (j, p) in crate::joints::JOINT_PARENTS.iter().enumerate() {
                    if let Some(p) = p {
                        let l = (hand[j] - hand[*p]).norm();
                        assert!((0.005..0.10).contains(&l), "bone {p}->{j} {l}");
                    }
                }
            }
        }
    }
}
