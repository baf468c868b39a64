//! The human side of the synthetic world: a scripted right hand through the MANO model, a moving head
//! wearing the Aria fisheye, a ring of static exo cameras, and per-view 2-D keypoints with detector-like
//! corruptions, so that the data flows through triangulation and MANO IK exactly like real data.
//!
//! # What [`record_human_demo`] produces
//! * **The hand.** A MANO right hand with seeded shape β (fixed for the demo). Per frame the finger pose
//!   interpolates, in axis-angle, between a fixed open hand (`closure = 0`, fingers nearly straight and
//!   slightly spread) and a fixed power grasp (`closure = 1`, fingers curled towards the palm, thumb
//!   flexed and opposed). Flexion axes come from the model's own rest skeleton (bone direction × palm
//!   normal), so the poses also suit a real MANO file. The global rotation and translation are solved so
//!   that the MANO tool frame (joint 4 frame ∘ [`trihands_mano::tool::MANO_TO_TCP`]) *equals* the
//!   trajectory's tool pose: the tool frame follows the middle proximal phalanx, so as the hand closes,
//!   the palm swings back about the middle knuckle while the tool frame stays on its path.
//! * **The head.** A person stands behind the robot's side of the table, eyes near [`HEAD_POSITION`]; the
//!   head sways and turns slowly (sums of sines with seeded phases, amplitude [`HumanRigConfig::head_sway_m`])
//!   and looks at the workspace around [`WORKSPACE_CENTRE`], drawn partly towards the hand, so the hand
//!   never leaves the fisheye's field of view. The ego camera is the real 1408² Aria RGB Fisheye624
//!   calibration of [`trihands_triangulation::synthetic::ego_camera`], on the head with the usual camera
//!   axes (x right, y down, z forward).
//! * **Exo cameras.** [`HumanRigConfig::num_exo`] static GoPro-like cameras
//!   ([`trihands_triangulation::synthetic::exo_camera`]) on a ring around the workspace, 1.0–1.6 m from
//!   its centre and 0.6–1.0 m above the table, spread over ±140° of azimuth (0 = across the table, +x; the
//!   person is at 180°), each looking at the workspace with a little seeded jitter.
//! * **2-D keypoints** in the [`Take`] format of triangulation (camera 0 = `aria01`, the ego camera with a
//!   per-frame pose; `cam01`… the exo cameras with static poses; frames numbered 0…). Per camera and
//!   keypoint, in this order (the model of [`trihands_triangulation::synthetic`]): projection with
//!   `project_in_image` (outside the image or field of view → missing); with
//!   [`HumanRigConfig::occlusion_misses`], a keypoint hidden behind anything in the scene (a ray cast with
//!   [`crate::render::first_hit`] from the camera centre hits something before it) is missing — or, with
//!   [`HumanRigConfig::occluded_noise_px`], reported as a per-view hand-pose estimator (WiLoR and the
//!   like) reports an occluded joint: always present, with that larger σ and a lower confidence; a random miss
//!   with `miss_prob`; Gaussian pixel noise of σ = `noise_px`; with `outlier_prob` a gross outlier 50–300 px
//!   away in a random direction (dropped if it leaves the image: detectors report pixels inside it); a
//!   confidence drawn from [0.5, 1). Then, per frame and exo camera, with `swap_prob` the detector labels
//!   the right hand as the left: that camera's right-hand entry is empty and its keypoints appear as a
//!   left-hand detection. The left hand is otherwise absent: its record is `None` except in frames with
//!   a swap, where it holds only the mislabelled detections.
//! * **Ego images.** One fisheye render per frame of the frame's scene plus the hand drawn as skin-coloured
//!   capsules (bones between Ego-Exo4D keypoint parents, [`BONE_RADIUS_M`]; a palm across the knuckles;
//!   fingertip spheres), through the ego camera rescaled by [`HumanRigConfig::ego_render_scale`]
//!   ([`trihands_geometry::camera::rescale_fisheye624`]; 1/8 → 176² for the 1408² camera).
//!
//! Everything random is drawn from one ChaCha8 stream seeded by [`HumanRigConfig::seed`] (β, exo
//! placement, head phases, then the corruptions frame by frame), so a demo is a pure function of its
//! inputs. World frame as in [`crate::scene`]: metres, z up, table top z = 0, robot base at the origin.

use nalgebra::{Point3, Rotation3, UnitQuaternion, Vector2, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use image::RgbImage;
use trihands_geometry::camera::rescale_fisheye624;
use trihands_geometry::{AnyCamera, CameraModel, ImageSize, Pose};
use trihands_mano::keypoints::mano_to_egoexo4d;
use trihands_mano::model::{HAND_POSE_DIM, NUM_BETAS};
use trihands_mano::tool::{MIDDLE_PROXIMAL_JOINT, mano_to_tcp_for};
use trihands_mano::{HandPose, ManoModel, ManoParams, NUM_KEYPOINTS, Side};
use trihands_triangulation::joints::JOINT_PARENTS;
use trihands_triangulation::synthetic::{ego_camera, exo_camera, look_at};
use trihands_triangulation::take::{CameraHandKeypoints, Keypoint, Take, TakeCamera, TakeFrame};

use crate::error::{Result, SimError};
use crate::motion::ToolTrajectory;
use crate::render;
use crate::scene::{Body, Material, Rgb8, Scene, Shape};

/// Name of the ego camera in the take (camera index 0).
pub const EGO_CAMERA_NAME: &str = "aria01";
/// The point the person looks at, on the table (world, m).
pub const WORKSPACE_CENTRE: [f64; 3] = [0.3, 0.0, 0.0];
/// The person's eyes when the head is still (world, m): behind the robot base, 0.55 m above the table.
pub const HEAD_POSITION: [f64; 3] = [-0.25, 0.0, 0.55];
/// Radius of the drawn finger bones (m).
pub const BONE_RADIUS_M: f64 = 0.008;
/// Colour of the drawn hand.
pub const SKIN: Rgb8 = [222, 176, 146];

/// How much the gaze is drawn from the workspace centre towards the hand (0 = never, 1 = fixates it).
const GAZE_TO_HAND: f64 = 0.4;
/// Most exo cameras a rig may have (the triangulator's subset search is exponential in the camera count).
const MAX_EXO: usize = 12;

/// Parameters of the human rig and of the keypoint detector it simulates.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct HumanRigConfig {
    /// Static exo cameras (1…12; the take has `num_exo + 1` cameras).
    pub num_exo: usize,
    /// σ of the Gaussian pixel noise, in each camera's full-resolution pixels.
    pub noise_px: f64,
    /// Probability that a visible keypoint is missed.
    pub miss_prob: f64,
    /// Probability that a detected keypoint is a gross outlier (50–300 px off).
    pub outlier_prob: f64,
    /// Probability, per frame and exo camera, that the right hand is labelled as the left.
    pub swap_prob: f64,
    /// Keypoints hidden behind scene objects (tested with [`crate::render::first_hit`]) become misses
    /// (unless `occluded_noise_px` is set).
    pub occlusion_misses: bool,
    /// Detector-like occluded joints: a hidden keypoint is still reported, with Gaussian noise of this σ
    /// (full-resolution pixels) and a confidence in [0.1, 0.5), as per-view estimators predict all 21 joints.
    /// `None`: hidden keypoints are misses (a keypoint detector that only reports what it sees).
    pub occluded_noise_px: Option<f64>,
    /// The ego images are rendered with the ego camera rescaled by this factor (0 < s ≤ 1; 1/8 → 176²).
    pub ego_render_scale: f64,
    /// Amplitude of the head's sway (m); the gaze wanders twice as far on the table, the roll by
    /// 1.5 rad per metre of sway. 0 = a still head.
    pub head_sway_m: f64,
    /// Seed of everything random.
    pub seed: u64,
}

impl Default for HumanRigConfig {
    fn default() -> Self {
        Self {
            num_exo: 4,
            noise_px: 1.0,
            miss_prob: 0.03,
            outlier_prob: 0.03,
            swap_prob: 0.01,
            occlusion_misses: true,
            occluded_noise_px: Some(8.0),
            ego_render_scale: 0.125,
            head_sway_m: 0.03,
            seed: 0,
        }
    }
}

impl HumanRigConfig {
    /// A detector without corruptions: no noise, misses, outliers, swaps or occlusion (for tests).
    pub fn clean(seed: u64) -> Self {
        Self {
            noise_px: 0.0,
            miss_prob: 0.0,
            outlier_prob: 0.0,
            swap_prob: 0.0,
            occlusion_misses: false,
            occluded_noise_px: None,
            seed,
            ..Self::default()
        }
    }

    /// Checks every value's range.
    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(SimError::InvalidConfig(m));
        if !(1..=MAX_EXO).contains(&self.num_exo) {
            return bad(format!("num_exo must be 1..={MAX_EXO}, got {}", self.num_exo));
        }
        if !(self.noise_px.is_finite() && self.noise_px >= 0.0) {
            return bad(format!("noise_px must be finite and ≥ 0, got {}", self.noise_px));
        }
        for (name, p) in
            [("miss_prob", self.miss_prob), ("outlier_prob", self.outlier_prob), ("swap_prob", self.swap_prob)]
        {
            if !(0.0..=1.0).contains(&p) {
                return bad(format!("{name} must be in [0, 1], got {p}"));
            }
        }
        if let Some(sigma) = self.occluded_noise_px
            && !(sigma.is_finite() && sigma >= 0.0)
        {
            return bad(format!("occluded_noise_px must be finite and ≥ 0, got {sigma}"));
        }
        if !(self.ego_render_scale > 0.0 && self.ego_render_scale <= 1.0) {
            return bad(format!("ego_render_scale must be in (0, 1], got {}", self.ego_render_scale));
        }
        if !(0.0..=0.2).contains(&self.head_sway_m) {
            return bad(format!("head_sway_m must be in [0, 0.2] m, got {}", self.head_sway_m));
        }
        Ok(())
    }
}

/// A recorded human demonstration with its ground truth.
#[derive(Debug, Clone)]
pub struct HumanDemo {
    /// The take triangulation reads: `aria01` (ego, index 0, per-frame poses) and `cam01`… (static exo),
    /// right-hand keypoints per frame and camera (Ego-Exo4D order, full-resolution pixels).
    pub take: Take,
    /// Ground-truth right-hand keypoints per frame (world, Ego-Exo4D order, the order triangulation uses).
    pub keypoints_world: Vec<[Vector3<f64>; NUM_KEYPOINTS]>,
    /// The ego camera's camera → world pose per frame.
    pub world_from_head: Vec<Pose>,
    /// The full-resolution ego camera the keypoints are expressed in (1408² Aria RGB Fisheye624).
    pub ego_camera: AnyCamera,
    /// The ego camera rescaled by [`HumanRigConfig::ego_render_scale`], the model of [`Self::ego_images`].
    pub ego_render_camera: AnyCamera,
    /// One ego fisheye render per frame, the hand drawn in.
    pub ego_images: Vec<RgbImage>,
    /// Ground-truth MANO parameters per frame (world frame, axis-angle hand pose, `flat_hand_mean = true`).
    pub mano_params: Vec<ManoParams>,
}

/// Records a scripted human demonstration of `trajectory` in the worlds `scenes` (see the module docs).
///
/// `scenes[f]` is the world at frame `f` (objects already moved by the task logic); it must have the
/// trajectory's length. `model` must be a right-hand model. Errors: [`SimError::InvalidConfig`] for a bad
/// configuration, an empty or inconsistent trajectory (lengths, non-finite poses, closure outside [0, 1],
/// fps 0), mismatching scenes or a left-hand model; MANO and camera errors otherwise.
pub fn record_human_demo(
    model: &ManoModel,
    scenes: &[Scene],
    trajectory: &ToolTrajectory,
    config: &HumanRigConfig,
) -> Result<HumanDemo> {
    record_human_demo_masked(model, scenes, trajectory, config, None)
}

/// The ego camera model the ego images are rendered with: the synthetic Aria-like fisheye rescaled by
/// [`HumanRigConfig::ego_render_scale`] (the model of [`HumanDemo::ego_images`]).
pub fn ego_render_camera(config: &HumanRigConfig) -> Result<AnyCamera> {
    config.validate()?;
    let ego_cam = ego_camera()?;
    let AnyCamera::Fisheye624(fisheye) = &ego_cam else {
        return Err(SimError::InvalidConfig("the synthetic ego camera is not a Fisheye624".into()));
    };
    let size = fisheye.image_size();
    let render_size = ImageSize::new(
        scaled_side(size.width, config.ego_render_scale),
        scaled_side(size.height, config.ego_render_scale),
    );
    Ok(rescale_fisheye624(fisheye, render_size, config.ego_render_scale, [0.0, 0.0])?.into())
}

/// [`record_human_demo`], rendering only the ego pixels where `ego_mask` (row-major over
/// [`ego_render_camera`]'s image) is true and leaving the others black: a caller that only reads part of
/// each fisheye image (an undistortion into a narrower pinhole reads a small central window) gets the
/// same pixels there for a fraction of the ray tracing. `None` renders every pixel. Errors as
/// [`record_human_demo`], and [`SimError::InvalidConfig`] for a mask of the wrong length.
pub fn record_human_demo_masked(
    model: &ManoModel,
    scenes: &[Scene],
    trajectory: &ToolTrajectory,
    config: &HumanRigConfig,
    ego_mask: Option<&[bool]>,
) -> Result<HumanDemo> {
    config.validate()?;
    validate_inputs(model, scenes, trajectory)?;
    let n = trajectory.len();
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);

    // The hand: shape and the two finger poses.
    let betas: [f64; NUM_BETAS] = std::array::from_fn(|_| (rng.random::<f64>() * 2.0 - 1.0) * 0.8);
    let fingers = FingerPoses::new(model, &betas)?;
    let mut mano_params = Vec::with_capacity(n);
    let mut keypoints_world = Vec::with_capacity(n);
    for (tool, &closure) in trajectory.world_from_tool.iter().zip(&trajectory.closure) {
        let params = params_for_tool(model, betas, fingers.at(closure).to_vec(), tool)?;
        keypoints_world.push(mano_to_egoexo4d(&model.forward_keypoints(&params)?));
        mano_params.push(params);
    }

    // The rig.
    let ego_cam = ego_camera()?;
    let ego_render_camera = ego_render_camera(config)?;
    let render_size = ego_render_camera.image_size();
    if let Some(mask) = ego_mask {
        let pixels = render_size.width as usize * render_size.height as usize;
        if mask.len() != pixels {
            return Err(SimError::InvalidConfig(format!(
                "an ego render mask of {} entries for a {}×{} image",
                mask.len(),
                render_size.width,
                render_size.height
            )));
        }
    }
    let exo_cam = exo_camera()?;
    let centre = Vector3::from(WORKSPACE_CENTRE);
    let mut cameras =
        vec![TakeCamera { name: EGO_CAMERA_NAME.into(), camera: ego_cam.clone(), world_from_camera: None }];
    for i in 0..config.num_exo {
        let spread = if config.num_exo == 1 { 0.0 } else { -140.0 + 280.0 * i as f64 / (config.num_exo - 1) as f64 };
        let azimuth = spread.to_radians() + rng.random_range(-0.1..0.1);
        let radius = rng.random_range(1.0..1.6);
        let height = rng.random_range(0.6..1.0);
        let eye = centre + Vector3::new(radius * azimuth.cos(), radius * azimuth.sin(), height);
        let target = centre + Vector3::new(rng.random_range(-0.08..0.08), rng.random_range(-0.08..0.08), 0.08);
        cameras.push(TakeCamera {
            name: format!("cam{:02}", i + 1),
            camera: exo_cam.clone(),
            world_from_camera: Some(look_at(&eye, &target, rng.random_range(-0.05..0.05))),
        });
    }

    // The head.
    let phases: [f64; 7] = std::array::from_fn(|_| rng.random_range(0.0..std::f64::consts::TAU));
    let world_from_head: Vec<Pose> = (0..n)
        .map(|f| {
            head_pose(f as f64 / f64::from(trajectory.fps), &trajectory.world_from_tool[f], config.head_sway_m, &phases)
        })
        .collect();

    // The detections.
    let noise = Normal::new(0.0, config.noise_px).map_err(|e| SimError::InvalidConfig(format!("noise_px: {e}")))?;
    let mut frames = Vec::with_capacity(n);
    for f in 0..n {
        let mut right: Vec<CameraHandKeypoints> = Vec::with_capacity(cameras.len());
        let mut left: Vec<CameraHandKeypoints> = Vec::with_capacity(cameras.len());
        let mut swapped_any = false;
        for (c, cam) in cameras.iter().enumerate() {
            let world_from_cam = cam.world_from_camera.unwrap_or(world_from_head[f]);
            let mut kps: CameraHandKeypoints = [None; NUM_KEYPOINTS];
            for (slot, p) in kps.iter_mut().zip(&keypoints_world[f]) {
                *slot = detect(&cam.camera, &world_from_cam, &scenes[f], p, config, &noise, &mut rng);
            }
            if c != 0 && rng.random_bool(config.swap_prob) {
                swapped_any = true;
                right.push([None; NUM_KEYPOINTS]);
                left.push(kps);
            } else {
                right.push(kps);
                left.push([None; NUM_KEYPOINTS]);
            }
        }
        let mut world_from_camera = vec![None; cameras.len()];
        world_from_camera[0] = Some(world_from_head[f]);
        frames.push(TakeFrame {
            frame: f as u64,
            world_from_camera,
            hands: [Some(right), swapped_any.then_some(left)],
        });
    }
    let take = Take { name: format!("sim-human-{}", config.seed), cameras, ego: 0, frames };

    // The ego images (frames are independent).
    let ego_images: Vec<RgbImage> = (0..n)
        .into_par_iter()
        .map(|f| {
            let mut scene = scenes[f].clone();
            scene.bodies.extend(hand_bodies(&keypoints_world[f]));
            match ego_mask {
                Some(mask) => render::render_masked(&scene, &ego_render_camera, &world_from_head[f], mask),
                None => render::render(&scene, &ego_render_camera, &world_from_head[f]),
            }
        })
        .collect();

    Ok(HumanDemo {
        take,
        keypoints_world,
        world_from_head,
        ego_camera: ego_cam,
        ego_render_camera,
        ego_images,
        mano_params,
    })
}

/// Projects 21 world points into a camera at `world_from_camera`; `None` for points outside the image or
/// the model's field of view (for report overlays).
pub fn reproject(
    camera: &dyn CameraModel,
    world_from_camera: &Pose,
    points_world: &[Vector3<f64>; NUM_KEYPOINTS],
) -> [Option<Vector2<f64>>; NUM_KEYPOINTS] {
    let camera_from_world = world_from_camera.inverse();
    std::array::from_fn(|k| camera.project_in_image(&(camera_from_world * Point3::from(points_world[k])).coords))
}

/// MANO parameters of a hand with shape `betas` and axis-angle finger pose `hand_pose` (45 values,
/// `flat_hand_mean = true`) whose tool frame (joint 4 frame ∘ the side's fixed TCP rotation) is exactly
/// `world_from_tool`.
///
/// MANO's root rotation `R_0` acts about the wrist joint `J_0(β)`, not the origin, and the joint-4 frame
/// carries its own rotation: `R_0 · R_4 · R_fixed = R_tool` gives `R_0`, and the joint-4 origin
/// `J_0 + R_0 (J_4 − J_0) + t = p_tool` gives the translation `t`.
pub fn params_for_tool(
    model: &ManoModel,
    betas: [f64; NUM_BETAS],
    hand_pose: Vec<f64>,
    world_from_tool: &Pose,
) -> Result<ManoParams> {
    let mut params = ManoParams {
        global_orient: Vector3::zeros(),
        hand_pose: HandPose::AxisAngle(hand_pose),
        betas,
        transl: Vector3::zeros(),
        flat_hand_mean: true,
    };
    let pose = params.full_pose(model)?;
    let r4 = Rotation3::new(pose[MIDDLE_PROXIMAL_JOINT]);
    let fixed = mano_to_tcp_for(model.side);
    let r0 = world_from_tool.rotation.to_rotation_matrix() * fixed.inverse() * r4.inverse();
    // Through the quaternion: its axis-angle (atan2) stays accurate near 0 and π, unlike acos of the trace.
    params.global_orient = UnitQuaternion::from_rotation_matrix(&r0).scaled_axis();
    // The translation uses the rotation forward kinematics will rebuild from the axis-angle.
    let r0 = Rotation3::new(params.global_orient);
    let j = model.rest_joints(&betas);
    params.transl = world_from_tool.translation.vector - (j[0] + r0 * (j[MIDDLE_PROXIMAL_JOINT] - j[0]));
    Ok(params)
}

/// The drawn hand: capsules along the bones of the Ego-Exo4D skeleton, a palm across the knuckles and
/// spheres at the fingertips, in skin colour (world-frame geometry, identity body poses).
pub fn hand_bodies(keypoints_world: &[Vector3<f64>; NUM_KEYPOINTS]) -> Vec<Body> {
    let skin = Material::solid(SKIN);
    let capsule = |name: String, a: &Vector3<f64>, b: &Vector3<f64>, radius: f64| Body {
        name,
        shape: Shape::Capsule { a: (*a).into(), b: (*b).into(), radius },
        world_from_body: Pose::identity(),
        material: skin,
    };
    let k = keypoints_world;
    let mut bodies = Vec::with_capacity(32);
    for (j, parent) in JOINT_PARENTS.iter().enumerate() {
        if let Some(p) = parent {
            bodies.push(capsule(format!("hand_bone_{j:02}"), &k[*p], &k[j], BONE_RADIUS_M));
        }
    }
    // Knuckle line index → middle → ring → pinky (Ego-Exo4D 5, 9, 13, 17), slightly thicker: the palm.
    for (i, w) in [5, 9, 13, 17].windows(2).enumerate() {
        bodies.push(capsule(format!("hand_palm_{i}"), &k[w[0]], &k[w[1]], 1.25 * BONE_RADIUS_M));
    }
    for tip in [4, 8, 12, 16, 20] {
        bodies.push(Body {
            name: format!("hand_tip_{tip:02}"),
            shape: Shape::Sphere { radius: BONE_RADIUS_M },
            world_from_body: Pose::translation(k[tip].x, k[tip].y, k[tip].z),
            material: skin,
        });
    }
    bodies
}

/// One detector output for one keypoint in one camera (see the module docs for the order of the steps).
fn detect(
    camera: &AnyCamera,
    world_from_camera: &Pose,
    scene: &Scene,
    point_world: &Vector3<f64>,
    config: &HumanRigConfig,
    noise: &Normal<f64>,
    rng: &mut ChaCha8Rng,
) -> Option<Keypoint> {
    let pc = world_from_camera.inverse() * Point3::from(*point_world);
    let pixel = camera.project_in_image(&pc.coords)?;
    let hidden = config.occlusion_misses && occluded(scene, world_from_camera, point_world);
    if hidden {
        let sigma = config.occluded_noise_px?;
        let dx: f64 = rand_distr::StandardNormal.sample(rng);
        let dy: f64 = rand_distr::StandardNormal.sample(rng);
        let pixel = pixel + Vector2::new(dx, dy) * sigma;
        let confidence = rng.random_range(0.1..0.5);
        return camera.image_size().contains(&pixel).then_some(Keypoint { pixel, confidence: Some(confidence) });
    }
    if rng.random_bool(config.miss_prob) {
        return None;
    }
    let mut pixel = pixel + Vector2::new(noise.sample(rng), noise.sample(rng));
    if rng.random_bool(config.outlier_prob) {
        let a: f64 = rng.random_range(0.0..std::f64::consts::TAU);
        pixel += Vector2::new(a.cos(), a.sin()) * rng.random_range(50.0..300.0);
    }
    let confidence = rng.random_range(0.5..1.0);
    camera.image_size().contains(&pixel).then_some(Keypoint { pixel, confidence: Some(confidence) })
}

/// Whether anything in the scene lies on the segment from the camera centre to the point.
fn occluded(scene: &Scene, world_from_camera: &Pose, point_world: &Vector3<f64>) -> bool {
    // Ignore hits within a millimetre of the point itself (a keypoint on an object's surface is visible).
    const SURFACE_TOLERANCE_M: f64 = 1e-3;
    let origin = Point3::from(world_from_camera.translation.vector);
    let ray = point_world - origin.coords;
    let distance = ray.norm();
    if distance < 1e-9 {
        return false;
    }
    render::first_hit(scene, &origin, &(ray / distance)).is_some_and(|h| h.distance < distance - SURFACE_TOLERANCE_M)
}

/// The ego camera pose at time `t` (s): sway about [`HEAD_POSITION`], gaze between [`WORKSPACE_CENTRE`]
/// and the hand, with a little roll; slow (0.07–0.17 Hz) so the motion is smooth at any frame rate.
fn head_pose(t: f64, world_from_tool: &Pose, sway_m: f64, phases: &[f64; 7]) -> Pose {
    let wave = |i: usize, amplitude: f64, hz: f64| amplitude * (std::f64::consts::TAU * hz * t + phases[i]).sin();
    let eye = Vector3::from(HEAD_POSITION)
        + Vector3::new(wave(0, sway_m, 0.13), wave(1, 1.3 * sway_m, 0.09), wave(2, 0.5 * sway_m, 0.17));
    let hand = world_from_tool.translation.vector;
    let target = Vector3::from(WORKSPACE_CENTRE) * (1.0 - GAZE_TO_HAND)
        + hand * GAZE_TO_HAND
        + Vector3::new(wave(3, 2.0 * sway_m, 0.11), wave(4, 2.0 * sway_m, 0.07), wave(5, sway_m, 0.15));
    look_at(&eye, &target, wave(6, 1.5 * sway_m, 0.1))
}

fn scaled_side(side: u32, scale: f64) -> u32 {
    ((f64::from(side) * scale).round() as u32).max(1)
}

fn validate_inputs(model: &ManoModel, scenes: &[Scene], trajectory: &ToolTrajectory) -> Result<()> {
    let bad = |m: String| Err(SimError::InvalidConfig(m));
    if model.side != Side::Right {
        return bad("the human demo drives a right hand: pass a right-hand MANO model".into());
    }
    let n = trajectory.len();
    if n == 0 {
        return bad("the trajectory has no frames".into());
    }
    if trajectory.fps == 0 {
        return bad("the trajectory's fps is 0".into());
    }
    if trajectory.closure.len() != n || trajectory.grasp.len() != n {
        return bad(format!(
            "trajectory has {n} poses but {} closures and {} grasp commands",
            trajectory.closure.len(),
            trajectory.grasp.len()
        ));
    }
    if scenes.len() != n {
        return bad(format!("{} scenes for a trajectory of {n} frames", scenes.len()));
    }
    if let Some(f) = trajectory.world_from_tool.iter().position(|p| {
        !(p.translation.vector.iter().all(|v| v.is_finite()) && p.rotation.coords.iter().all(|v| v.is_finite()))
    }) {
        return bad(format!("tool pose of frame {f} is not finite"));
    }
    if let Some(f) = trajectory.closure.iter().position(|c| !(0.0..=1.0).contains(c)) {
        return bad(format!("closure of frame {f} is {}, expected [0, 1]", trajectory.closure[f]));
    }
    Ok(())
}

/// MANO joint chains (proximal, middle, distal joint) of the index, middle, pinky, ring fingers and the
/// thumb, with the "MANO + tips" index of each tip.
const CHAINS: [([usize; 3], usize); 5] =
    [([1, 2, 3], 17), ([4, 5, 6], 18), ([7, 8, 9], 20), ([10, 11, 12], 19), ([13, 14, 15], 16)];
/// Flexion (rad) of the proximal, middle and distal joints of the long fingers (index, middle, pinky,
/// ring) in the open hand and the power grasp. The middle finger's knuckle bends least: the tool frame
/// follows its proximal phalanx, so that bend is what the palm swings back by.
const OPEN_FLEX: [[f64; 3]; 4] = [[0.10, 0.12, 0.06], [0.08, 0.12, 0.06], [0.14, 0.14, 0.08], [0.12, 0.12, 0.06]];
const GRASP_FLEX: [[f64; 3]; 4] = [[0.85, 1.30, 0.75], [0.70, 1.40, 0.80], [1.00, 1.35, 0.80], [0.90, 1.40, 0.80]];
/// Spread (rad, + towards the thumb) of the long fingers at the knuckle, on top of the model's rest splay;
/// in the grasp the pinky and ring close in on the middle finger.
const OPEN_SPREAD: [f64; 4] = [0.06, 0.0, -0.04, -0.03];
const GRASP_SPREAD: [f64; 4] = [0.0, 0.0, 0.12, 0.04];
/// Thumb: flexion of its three joints towards the palm, and opposition (towards the index) at its base.
const THUMB_OPEN_FLEX: [f64; 3] = [0.0, 0.08, 0.08];
const THUMB_GRASP_FLEX: [f64; 3] = [0.45, 0.55, 0.65];
const THUMB_OPEN_OPPOSITION: f64 = -0.10;
const THUMB_GRASP_OPPOSITION: f64 = 0.35;

/// The open hand and the power grasp as 45 axis-angle values (joints 1…15, `flat_hand_mean = true`).
struct FingerPoses {
    open: [f64; HAND_POSE_DIM],
    grasp: [f64; HAND_POSE_DIM],
}

impl FingerPoses {
    /// Builds both poses from the rest skeleton of shape `betas`: each finger bends about (bone direction ×
    /// palm normal) and spreads about (bone direction × thumb side); the palm normal and thumb side are the
    /// TCP x and y axes in MANO axes.
    fn new(model: &ManoModel, betas: &[f64; NUM_BETAS]) -> Result<Self> {
        let rest = ManoParams { betas: *betas, ..ManoParams::rest() };
        let kp = model.forward_keypoints(&rest)?;
        let fixed = mano_to_tcp_for(model.side);
        let palm = fixed * Vector3::x();
        let thumb_side = fixed * Vector3::y();
        let direction = |chain: usize| {
            let ([base, ..], tip) = CHAINS[chain];
            (kp[tip] - kp[base]).normalize()
        };
        // The axis about which a positive rotation turns `d` towards `towards` (its part orthogonal to `d`).
        let axis = |d: &Vector3<f64>, towards: &Vector3<f64>| {
            let perp = towards - d * d.dot(towards);
            d.cross(&perp).try_normalize(1e-9).unwrap_or_else(Vector3::z)
        };
        let mut open = [0.0; HAND_POSE_DIM];
        let mut grasp = [0.0; HAND_POSE_DIM];
        // Joint j ≥ 1 holds values 3(j−1)…3j of the 45.
        let set = |out: &mut [f64; HAND_POSE_DIM], joint: usize, r: Rotation3<f64>| {
            out[3 * (joint - 1)..3 * joint].copy_from_slice(r.scaled_axis().as_slice());
        };
        for finger in 0..4 {
            let d = direction(finger);
            let flex = axis(&d, &palm);
            let spread = axis(&d, &thumb_side);
            let (joints, _) = CHAINS[finger];
            for (out, angles, abduction) in [
                (&mut open, OPEN_FLEX[finger], OPEN_SPREAD[finger]),
                (&mut grasp, GRASP_FLEX[finger], GRASP_SPREAD[finger]),
            ] {
                for (s, &joint) in joints.iter().enumerate() {
                    let bend = Rotation3::from_axis_angle(&nalgebra::Unit::new_unchecked(flex), angles[s]);
                    // Abduction about the metacarpal, then flexion about the abducted axis.
                    let r = if s == 0 {
                        Rotation3::from_axis_angle(&nalgebra::Unit::new_unchecked(spread), abduction) * bend
                    } else {
                        bend
                    };
                    set(out, joint, r);
                }
            }
        }
        let d = direction(4);
        let flex = nalgebra::Unit::new_unchecked(axis(&d, &palm));
        let oppose = nalgebra::Unit::new_unchecked(axis(&d, &direction(0)));
        let (joints, _) = CHAINS[4];
        for (out, angles, opposition) in [
            (&mut open, THUMB_OPEN_FLEX, THUMB_OPEN_OPPOSITION),
            (&mut grasp, THUMB_GRASP_FLEX, THUMB_GRASP_OPPOSITION),
        ] {
            for (s, &joint) in joints.iter().enumerate() {
                let bend = Rotation3::from_axis_angle(&flex, angles[s]);
                let r = if s == 0 { Rotation3::from_axis_angle(&oppose, opposition) * bend } else { bend };
                set(out, joint, r);
            }
        }
        Ok(Self { open, grasp })
    }

    /// The finger pose at `closure` ∈ [0, 1]: linear in axis-angle between the open hand and the grasp.
    fn at(&self, closure: f64) -> [f64; HAND_POSE_DIM] {
        std::array::from_fn(|i| self.open[i] + closure * (self.grasp[i] - self.open[i]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::{Table, Texture};
    use nalgebra::{Matrix3, Translation3};
    use trihands_dataset::Grasp;
    use trihands_geometry::transform::pose_distance;
    use trihands_mano::LoadOptions;
    use trihands_mano::tool::{mano_to_tcp, tcp_pose};
    use trihands_triangulation::{Hand, TakeConfig, pipeline, triangulate_take};

    fn model_path() -> std::path::PathBuf {
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/mano/synthetic_mano_right.npz")
    }

    fn model() -> ManoModel {
        ManoModel::load(model_path()).unwrap()
    }

    fn cube(name: &str, centre: Vector3<f64>, half: f64) -> Body {
        Body {
            name: name.into(),
            shape: Shape::Cuboid { half_extents: [half; 3] },
            world_from_body: Pose::translation(centre.x, centre.y, centre.z),
            material: Material::solid([200, 40, 40]),
        }
    }

    fn scene() -> Scene {
        Scene {
            table: Table {
                half_extent_m: [0.5, 0.6],
                centre_xy_m: [0.3, 0.0],
                cloth: Material {
                    colour: [90, 120, 170],
                    texture: Texture::Checker { tile_m: 0.05, other: [70, 95, 140] },
                },
                floor: [60, 60, 60],
            },
            bodies: vec![cube("cube", Vector3::new(0.45, -0.2, 0.025), 0.025)],
            light_towards: [0.3, -0.2, 1.0],
            sky: [200, 210, 230],
        }
    }

    /// Tool frame: approach (z) pointing down and forward, palm (x) facing −y, moving in a straight line.
    fn trajectory(n: usize) -> ToolTrajectory {
        let z = Vector3::new(0.4, 0.0, -1.0).normalize();
        let x = Vector3::new(0.0, -1.0, 0.0);
        let y = z.cross(&x);
        let r =
            UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z])));
        let (a, b) = (Vector3::new(0.25, -0.1, 0.16), Vector3::new(0.40, 0.1, 0.12));
        let s = |f: usize| f as f64 / (n.max(2) - 1) as f64;
        ToolTrajectory {
            fps: 30,
            world_from_tool: (0..n).map(|f| Pose::from_parts(Translation3::from(a + (b - a) * s(f)), r)).collect(),
            closure: (0..n).map(s).collect(),
            grasp: vec![Grasp::NoOp; n],
        }
    }

    fn record(n: usize, config: &HumanRigConfig) -> HumanDemo {
        record_human_demo(&model(), &vec![scene(); n], &trajectory(n), config).unwrap()
    }

    #[test]
    fn human_tool_frame_is_exact() {
        let model = model();
        let fingers = FingerPoses::new(&model, &[0.3; NUM_BETAS]).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut targets =
            vec![Pose::identity(), Pose::from_parts(Translation3::new(0.3, -0.1, 0.2), UnitQuaternion::identity())];
        // Rotations near π, where a trace-based axis-angle would lose precision.
        targets.push(Pose::from_parts(
            Translation3::new(0.1, 0.2, 0.3),
            UnitQuaternion::from_scaled_axis(Vector3::new(1.0, 2.0, -0.5).normalize() * (std::f64::consts::PI - 1e-7)),
        ));
        for _ in 0..20 {
            let axis =
                Vector3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
            let t = Vector3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(0.0..1.0));
            targets.push(Pose::from_parts(Translation3::from(t), UnitQuaternion::from_scaled_axis(axis * 3.0)));
        }
        for (i, target) in targets.iter().enumerate() {
            let closure = (i % 5) as f64 / 4.0;
            let params = params_for_tool(&model, [0.3; NUM_BETAS], fingers.at(closure).to_vec(), target).unwrap();
            let tool = tcp_pose(&model, &params, &mano_to_tcp()).unwrap();
            let (dr, dt) = pose_distance(&tool, target);
            assert!(dt < 1e-9 && dr < 1e-9, "target {i}: {dt} m, {dr} rad");
            // The joint frames agree with the full forward pass, and joint 4 is the tool origin.
            let kp = model.forward_keypoints(&params).unwrap();
            assert!((kp[MIDDLE_PROXIMAL_JOINT] - target.translation.vector).norm() < 1e-9);
        }
        // And through a whole demo: every frame's ground truth sits on the trajectory.
        let demo = record(4, &HumanRigConfig { ego_render_scale: 1.0 / 32.0, ..HumanRigConfig::clean(1) });
        let traj = trajectory(4);
        let tools = trihands_mano::tool::tcp_poses(&model, &demo.mano_params).unwrap();
        for (f, (got, want)) in tools.iter().zip(&traj.world_from_tool).enumerate() {
            let (dr, dt) = pose_distance(got, want);
            assert!(dt < 1e-9 && dr < 1e-9, "frame {f}: {dt} m, {dr} rad");
            // Ego-Exo4D middle_1 is MANO joint 4, the tool origin.
            assert!((demo.keypoints_world[f][9] - want.translation.vector).norm() < 1e-9);
        }
    }

    #[test]
    fn human_grasp_curls_fingers_towards_the_palm() {
        let model = model();
        let fingers = FingerPoses::new(&model, &[0.0; NUM_BETAS]).unwrap();
        let tcp = |closure: f64| {
            let p = params_for_tool(&model, [0.0; NUM_BETAS], fingers.at(closure).to_vec(), &Pose::identity()).unwrap();
            model.forward_keypoints(&p).unwrap()
        };
        let (open, closed) = (tcp(0.0), tcp(1.0));
        // Keypoints are in the tool frame: x out of the palm, z towards the fingertips. Open, the fingers lie
        // in the palm's plane; closed, every tip has moved at least 2 cm out of the palm, and the index,
        // middle and ring tips (the pinky splays sideways in the model) have come back along z.
        for tip in [17, 18, 19, 20] {
            assert!(open[tip].x.abs() < 0.02, "open tip {tip} at {:?}", open[tip]);
            assert!(closed[tip].x - open[tip].x > 0.02, "tip {tip}: {:?} → {:?}", open[tip], closed[tip]);
        }
        for tip in [17, 18, 19] {
            assert!(open[tip].z > 0.05, "open tip {tip} at {:?}", open[tip]);
            assert!(closed[tip].z < open[tip].z - 0.02, "tip {tip}: {:?} → {:?}", open[tip], closed[tip]);
        }
        // Half closure lies between the two.
        let half = tcp(0.5);
        assert!(half[18].x > open[18].x && half[18].x < closed[18].x);
    }

    #[test]
    fn human_take_triangulates_to_ground_truth() {
        let n = 20;
        let demo = record(n, &HumanRigConfig { ego_render_scale: 1.0 / 32.0, ..HumanRigConfig::default() });
        assert_eq!(demo.take.cameras.len(), 5);
        assert_eq!(demo.take.cameras[0].name, "aria01");
        assert_eq!(demo.take.cameras[4].name, "cam04");
        assert_eq!(demo.take.frames.len(), n);
        let result = triangulate_take(&demo.take, &TakeConfig::default()).unwrap();
        let pairs = result
            .rows
            .iter()
            .filter(|row| row.hand == Hand::Right)
            .map(|row| (&row.joints_world, &demo.keypoints_world[row.frame as usize]));
        let (mpjpe, joints) = pipeline::mpjpe(pairs);
        assert!(joints >= 21 * n * 8 / 10, "only {joints} joints triangulated");
        assert!(mpjpe < 0.01, "MPJPE {mpjpe} m");
        // No left hand except mislabelled detections; none of them triangulates (the ego never swaps).
        for row in result.rows.iter().filter(|r| r.hand == Hand::Left) {
            assert!(!row.has_output());
        }
    }

    #[test]
    fn a_masked_ego_render_has_the_full_render_s_pixels_inside_the_mask_and_black_outside() {
        let config = HumanRigConfig { ego_render_scale: 1.0 / 16.0, ..HumanRigConfig::clean(2) };
        let camera = ego_render_camera(&config).unwrap();
        let size = camera.image_size();
        let (w, h) = (size.width as usize, size.height as usize);
        // A central window, as an undistortion into a narrow pinhole reads.
        let mask: Vec<bool> =
            (0..w * h).map(|i| (i % w).abs_diff(w / 2) < w / 5 && (i / w).abs_diff(h / 2) < h / 4).collect();
        let full = record(3, &config);
        let masked =
            record_human_demo_masked(&model(), &vec![scene(); 3], &trajectory(3), &config, Some(&mask)).unwrap();
        assert_eq!(full.ego_render_camera.image_size(), size);
        let mut lit = 0;
        for (a, b) in full.ego_images.iter().zip(&masked.ego_images) {
            for (i, (pa, pb)) in a.pixels().zip(b.pixels()).enumerate() {
                if mask[i] {
                    assert_eq!(pa, pb, "pixel {i}");
                    lit += usize::from(pa.0 != [0, 0, 0]);
                } else {
                    assert_eq!(pb.0, [0, 0, 0], "pixel {i} outside the mask");
                }
            }
        }
        assert!(lit > 0, "the window shows the scene");
        // Everything else is the same recording.
        assert_eq!(full.keypoints_world, masked.keypoints_world);
        assert!(
            record_human_demo_masked(&model(), &vec![scene(); 3], &trajectory(3), &config, Some(&mask[1..])).is_err()
        );
    }

    #[test]
    fn human_hand_stays_in_every_view() {
        let demo =
            record(30, &HumanRigConfig { head_sway_m: 0.06, ego_render_scale: 1.0 / 32.0, ..HumanRigConfig::clean(5) });
        for frame in &demo.take.frames {
            assert!(frame.hands[1].is_none());
            for (c, kps) in frame.hands[0].as_ref().unwrap().iter().enumerate() {
                let seen = kps.iter().flatten().count();
                assert!(seen == NUM_KEYPOINTS, "frame {} camera {c} sees {seen}", frame.frame);
            }
        }
        // The head moves, smoothly.
        let steps: Vec<f64> = demo
            .world_from_head
            .windows(2)
            .map(|w| (w[1].translation.vector - w[0].translation.vector).norm())
            .collect();
        assert!(steps.iter().any(|s| *s > 1e-5));
        assert!(steps.iter().all(|s| *s < 0.01));
    }

    #[test]
    fn human_images_show_the_hand() {
        let demo = record(3, &HumanRigConfig::clean(2));
        assert_eq!(demo.ego_images.len(), 3);
        assert_eq!(demo.ego_render_camera.image_size(), ImageSize::new(176, 176));
        assert_eq!(demo.ego_camera.image_size(), ImageSize::new(1408, 1408));
        for (f, img) in demo.ego_images.iter().enumerate() {
            assert_eq!(img.dimensions(), (176, 176));
            // Where the hand's knuckle projects, the image differs from a render of the scene alone.
            let bare = render::render(&scene(), &demo.ego_render_camera, &demo.world_from_head[f]);
            let px = reproject(&demo.ego_render_camera, &demo.world_from_head[f], &demo.keypoints_world[f]);
            let knuckle = px[9].expect("the knuckle projects into the ego image");
            let (u, v) = (knuckle.x.round() as u32, knuckle.y.round() as u32);
            assert_ne!(img.get_pixel(u, v), bare.get_pixel(u, v), "frame {f}");
            let changed = img.pixels().zip(bare.pixels()).filter(|(a, b)| a != b).count();
            assert!(changed > 40, "frame {f}: {changed} pixels show the hand");
        }
        // The full-resolution and rendered keypoints agree up to the scale.
        let full = reproject(&demo.ego_camera, &demo.world_from_head[0], &demo.keypoints_world[0]);
        let small = reproject(&demo.ego_render_camera, &demo.world_from_head[0], &demo.keypoints_world[0]);
        let (a, b) = (full[9].unwrap(), small[9].unwrap());
        assert!(((a + Vector2::repeat(0.5)) / 8.0 - (b + Vector2::repeat(0.5))).norm() < 1e-6);
    }

    #[test]
    fn human_demo_is_seeded() {
        let config = HumanRigConfig { ego_render_scale: 1.0 / 16.0, ..HumanRigConfig::default() };
        let a = record(4, &config);
        let b = record(4, &config);
        assert_eq!(a.take, b.take);
        assert_eq!(a.ego_images, b.ego_images);
        assert_eq!(a.mano_params, b.mano_params);
        let c = record(4, &HumanRigConfig { seed: 9, ..config });
        assert_ne!(a.take, c.take);
        assert_ne!(a.mano_params[0].betas, c.mano_params[0].betas);
    }

    #[test]
    fn human_occlusion_makes_misses() {
        let n = 3;
        let config =
            HumanRigConfig { occlusion_misses: true, ego_render_scale: 1.0 / 32.0, ..HumanRigConfig::clean(4) };
        let clear = record(n, &config);
        let seen = |demo: &HumanDemo, cam: usize, f: usize| {
            demo.take.frames[f].hands[0].as_ref().unwrap()[cam].iter().flatten().count()
        };
        // A large cube floating halfway between exo camera 1 and the hand's first position.
        let eye = clear.take.cameras[1].world_from_camera.unwrap().translation.vector;
        let mut blocked = scene();
        blocked.bodies.push(cube("blocker", (eye + clear.keypoints_world[0][9]) / 2.0, 0.09));
        let scenes = vec![blocked; n];
        let occluded = record_human_demo(&model(), &scenes, &trajectory(n), &config).unwrap();
        let unchecked =
            record_human_demo(&model(), &scenes, &trajectory(n), &HumanRigConfig { occlusion_misses: false, ..config })
                .unwrap();
        for f in 0..n {
            assert_eq!(seen(&clear, 1, f), NUM_KEYPOINTS);
            assert_eq!(seen(&unchecked, 1, f), NUM_KEYPOINTS);
        }
        assert!(seen(&occluded, 1, 0) <= 3, "camera 1 still sees {} keypoints", seen(&occluded, 1, 0));
        // The ego camera is not behind the cube.
        assert_eq!(seen(&occluded, 0, 0), NUM_KEYPOINTS);
        // A detector-like estimator reports the hidden joints too, with lower confidence and larger error.
        let estimator = HumanRigConfig { occluded_noise_px: Some(8.0), ..config };
        let all = record_human_demo(&model(), &scenes, &trajectory(n), &estimator).unwrap();
        assert_eq!(seen(&all, 1, 0), NUM_KEYPOINTS);
        let cam = &all.take.frames[0].hands[0].as_ref().unwrap()[1];
        let low = cam.iter().flatten().filter(|k| k.confidence.is_some_and(|c| c < 0.5)).count();
        assert!(low >= NUM_KEYPOINTS - 3, "{low} low-confidence keypoints");
        let clean = &clear.take.frames[0].hands[0].as_ref().unwrap()[1];
        let err: f64 =
            cam.iter().zip(clean).filter_map(|(a, b)| Some((a.as_ref()?.pixel - b.as_ref()?.pixel).norm())).sum();
        assert!(err > 0.0);
    }

    #[test]
    fn human_bad_input_is_an_error() {
        let model = model();
        let traj = trajectory(4);
        let config = HumanRigConfig::default();
        let err = |r: Result<HumanDemo>| matches!(r, Err(SimError::InvalidConfig(_)));
        assert!(err(record_human_demo(&model, &vec![scene(); 3], &traj, &config)));
        let mut short = traj.clone();
        short.closure.pop();
        assert!(err(record_human_demo(&model, &vec![scene(); 4], &short, &config)));
        let mut wide = traj.clone();
        wide.closure[1] = 1.5;
        assert!(err(record_human_demo(&model, &vec![scene(); 4], &wide, &config)));
        let empty = ToolTrajectory { fps: 30, world_from_tool: vec![], closure: vec![], grasp: vec![] };
        assert!(err(record_human_demo(&model, &[], &empty, &config)));
        for bad in [
            HumanRigConfig { miss_prob: 1.5, ..config },
            HumanRigConfig { num_exo: 0, ..config },
            HumanRigConfig { noise_px: f64::NAN, ..config },
            HumanRigConfig { ego_render_scale: 0.0, ..config },
        ] {
            assert!(err(record_human_demo(&model, &vec![scene(); 4], &traj, &bad)), "{bad:?}");
        }
        let left = ManoModel::load_with(model_path(), LoadOptions { side: Some(Side::Left), ..LoadOptions::default() })
            .unwrap();
        assert!(err(record_human_demo(&left, &vec![scene(); 4], &traj, &config)));
    }
}
