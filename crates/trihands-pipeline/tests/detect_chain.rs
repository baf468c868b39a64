//! Issue 17, acceptance 3: detect → triangulate with models whose output is the synthetic world's true
//! keypoints plus Gaussian noise of σ px (test doubles at the runtime's interface, `HandDetector` /
//! `HandEstimator`), against the triangulation crate's own figure for the same σ.
//!
//! The doubles know the scene: the detector reads the frame and camera from the image's first pixel (the
//! test's frames carry them there), boxes the true joints as projected in that image, and queues what the
//! estimator needs; the estimator rebuilds the library's crop, projects the true joints through the real
//! camera (calibration pixels), adds the noise there and maps the noisy pixels into crop pixels with the
//! crop's inverse, so that the library's uncrop brings them back. The frames are rendered at 1/8 of the
//! calibration's size (Ego-Exo4D's downscaled videos), so the calibration-fitting path is in the chain too.
//! The estimator also reports a known hand orientation the way an estimator would (in the crop's virtual
//! camera, mirrored for left hands), which `mano_init` must turn back into the camera's frame.

use std::collections::VecDeque;
use std::sync::{Arc, Mutex};

use image::{Rgb, RgbImage};
use nalgebra::{Matrix3, Point3, Rotation3, Vector2, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use trihands_geometry::calib::fit_to_image_size;
use trihands_geometry::{AnyCamera, CameraModel, ImageSize, Pose};
use trihands_hands::runtime::{Crop, HandDetector, HandEstimate, HandEstimator};
use trihands_hands::{BoundingBox, Chirality, CropConfig, Detection, HandsError};
use trihands_pipeline::detect::{
    DetectConfig, FrameSource, KeypointRecord, check_replaceable, detect_take, records_to_jsonl, write_keypoints,
};
use trihands_pipeline::{PipelineError, detect::DetectManifest};
use trihands_triangulation::io::{TakeCameras, read_trihands_take, write_trihands_take};
use trihands_triangulation::joints::{Hand, NUM_JOINTS};
use trihands_triangulation::pipeline::{TakeConfig, mpjpe, triangulate_take};
use trihands_triangulation::synthetic::{SceneConfig, SyntheticTake, generate};
use trihands_triangulation::take::{CameraHandKeypoints, Keypoint, Take};

/// Frames are this fraction of the calibration's size.
const RENDER_DIVISOR: u32 = 8;

/// What the doubles know: the scene's cameras, poses and true joints, and the noise.
struct World {
    take: Take,
    truth: Vec<[[Vector3<f64>; NUM_JOINTS]; 2]>,
    sigma: f64,
    seed: u64,
}

impl World {
    fn camera_from_world(&self, frame: usize, camera: usize) -> Pose {
        let f = &self.take.frames[frame];
        f.world_from_camera[camera]
            .or(self.take.cameras[camera].world_from_camera)
            .expect("every camera has a pose")
            .inverse()
    }

    /// The true joints in the camera's frame.
    fn joints_in_camera(&self, frame: usize, camera: usize, hand: Hand) -> [Vector3<f64>; NUM_JOINTS] {
        let t = self.camera_from_world(frame, camera);
        self.truth[frame][hand.index()].map(|p| (t * Point3::from(p)).coords)
    }

    /// The noisy keypoint (calibration pixels) of a joint: the same draw whoever asks.
    fn noisy_pixel(&self, frame: usize, camera: usize, hand: Hand, joint: usize) -> Option<Vector2<f64>> {
        let p = self.joints_in_camera(frame, camera, hand)[joint];
        let px = self.take.cameras[camera].camera.project(&p)?;
        let key = self.seed.wrapping_mul(1_000_003)
            ^ ((frame as u64) << 20)
            ^ ((camera as u64) << 12)
            ^ ((hand.index() as u64) << 8)
            ^ joint as u64;
        let mut rng = ChaCha8Rng::seed_from_u64(key);
        let n = Normal::new(0.0, self.sigma).expect("σ ≥ 0");
        Some(px + Vector2::new(n.sample(&mut rng), n.sample(&mut rng)))
    }

    /// A hand frame from the true joints (x: wrist → middle_1, in the palm plane with index_1 and pinky_1), in
    /// the camera's frame: the orientation the estimator double reports.
    fn hand_orientation(&self, frame: usize, camera: usize, hand: Hand) -> Rotation3<f64> {
        let j = self.joints_in_camera(frame, camera, hand);
        let x = (j[9] - j[0]).normalize();
        let across = j[5] - j[17];
        let z = x.cross(&across).normalize();
        let y = z.cross(&x);
        Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]))
    }

    fn frame_camera(&self, camera: usize, size: ImageSize) -> AnyCamera {
        fit_to_image_size(&self.take.cameras[camera].camera, size).expect("a uniform scale")
    }
}

/// What the detector double hands to its estimator, per detection in order.
struct Pending {
    frame: usize,
    camera: usize,
    hand: Hand,
    frame_camera: AnyCamera,
    detection: Detection,
}

struct TruthDetector {
    world: Arc<World>,
    queue: Arc<Mutex<VecDeque<Pending>>>,
}

impl HandDetector for TruthDetector {
    fn detect(&mut self, image: &RgbImage) -> trihands_hands::Result<Vec<Detection>> {
        let [lo, hi, c] = image.get_pixel(0, 0).0;
        let (frame, camera) = (usize::from(lo) | (usize::from(hi) << 8), usize::from(c));
        let size = ImageSize::new(image.width(), image.height());
        let frame_camera = self.world.frame_camera(camera, size);
        let mut queue = self.queue.lock().unwrap();
        queue.clear();
        let mut out = Vec::new();
        for hand in Hand::BOTH {
            let px: Vec<Vector2<f64>> = self
                .world
                .joints_in_camera(frame, camera, hand)
                .iter()
                .filter_map(|p| frame_camera.project_in_image(p))
                .collect();
            if px.len() < NUM_JOINTS / 2 {
                continue;
            }
            let (x0, x1) = px.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| (a.min(p.x), b.max(p.x)));
            let (y0, y1) = px.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| (a.min(p.y), b.max(p.y)));
            let bbox = BoundingBox::new(x0 - 1.0, y0 - 1.0, x1 + 1.0, y1 + 1.0)?;
            let class = if hand == Hand::Left { 0 } else { 1 };
            let detection = Detection { bbox, score: if hand == Hand::Right { 0.9 } else { 0.8 }, class };
            queue.push_back(Pending { frame, camera, hand, frame_camera: frame_camera.clone(), detection });
            out.push(detection);
        }
        Ok(out)
    }
}

struct TruthEstimator {
    world: Arc<World>,
    queue: Arc<Mutex<VecDeque<Pending>>>,
    crop: CropConfig,
}

impl HandEstimator for TruthEstimator {
    fn input_size(&self) -> u32 {
        self.crop.size
    }

    fn estimate(&mut self, crop_image: &RgbImage) -> trihands_hands::Result<HandEstimate> {
        let p = self.queue.lock().unwrap().pop_front().ok_or_else(|| HandsError::Runtime("no pending crop".into()))?;
        if crop_image.dimensions() != (self.crop.size, self.crop.size) {
            return Err(HandsError::InvalidImage(format!("crop {:?}", crop_image.dimensions())));
        }
        let chirality = if p.hand == Hand::Left { Chirality::Left } else { Chirality::Right };
        let crop = Crop::for_camera(&p.frame_camera, &p.detection, chirality, &self.crop)?;
        let calib = &self.world.take.cameras[p.camera].camera;
        let mut joints_2d = Vec::with_capacity(NUM_JOINTS);
        for j in 0..NUM_JOINTS {
            let noisy = self.world.noisy_pixel(p.frame, p.camera, p.hand, j).expect("projects");
            let ray = calib.unproject(&noisy).expect("in the valid field of view");
            let q = match &crop {
                Crop::Rectified(c) => c.point_to_crop(&ray).expect("in front of the crop"),
                Crop::Affine(c) => c.image_to_crop(&p.frame_camera.project(&ray).expect("projects")),
            };
            joints_2d.push(q);
        }
        // The orientation as an estimator reports it: in the crop's camera, mirrored for left hands.
        let r_cam = self.world.hand_orientation(p.frame, p.camera, p.hand);
        let mut r = match &crop {
            Crop::Rectified(c) => c.camera_from_virtual.inverse() * r_cam,
            Crop::Affine(_) => r_cam,
        };
        if chirality == Chirality::Left {
            let m = Matrix3::from_diagonal(&Vector3::new(-1.0, 1.0, 1.0));
            r = Rotation3::from_matrix_unchecked(m * r.matrix() * m);
        }
        let g = r.scaled_axis();
        Ok(HandEstimate {
            joints_2d,
            global_orient: vec![g.x, g.y, g.z],
            hand_pose: vec![0.0; 45],
            betas: vec![0.0; 10],
        })
    }
}

/// Black frames at 1/8 of each calibration's size, the frame and camera in the first pixel.
struct MarkedFrames {
    sizes: Vec<ImageSize>,
    frames: u64,
}

impl FrameSource for MarkedFrames {
    fn num_cameras(&self) -> usize {
        self.sizes.len()
    }
    fn frames_in(
        &self,
        camera: usize,
        lo: u64,
        hi: u64,
        keep: &dyn Fn(u64) -> bool,
    ) -> trihands_pipeline::Result<Vec<(u64, RgbImage)>> {
        let s = self.sizes[camera];
        Ok((lo..hi.min(self.frames))
            .filter(|f| keep(*f))
            .map(|f| {
                let mut img = RgbImage::new(s.width, s.height);
                img.put_pixel(0, 0, Rgb([(f & 255) as u8, (f >> 8) as u8, camera as u8]));
                (f, img)
            })
            .collect())
    }
    fn end_hint(&self, _camera: usize) -> Option<u64> {
        Some(self.frames)
    }
}

fn world(seed: u64, sigma: f64, frames: usize) -> (Arc<World>, SyntheticTake) {
    let cfg = SceneConfig { num_frames: frames, noise_px: sigma, miss_prob: 0.0, seed, ..SceneConfig::default() };
    let scene = generate(&cfg).unwrap();
    let w = World { take: scene.take.clone(), truth: scene.ground_truth.clone(), sigma, seed };
    (Arc::new(w), scene)
}

fn run_detect(w: &Arc<World>, shard: Option<trihands_triangulation::batch::Shard>) -> Vec<KeypointRecord> {
    let cams = TakeCameras { name: w.take.name.clone(), ego: w.take.ego, cameras: w.take.cameras.clone() };
    let sizes = cams
        .cameras
        .iter()
        .map(|c| {
            let s = c.camera.image_size();
            ImageSize::new(s.width / RENDER_DIVISOR, s.height / RENDER_DIVISOR)
        })
        .collect();
    let source = MarkedFrames { sizes, frames: w.truth.len() as u64 };
    let config = DetectConfig { batch_frames: 4, ..DetectConfig::default() };
    let crop = CropConfig { size: 256, ..config.crop };
    let make = || {
        let queue = Arc::new(Mutex::new(VecDeque::new()));
        Ok::<_, PipelineError>((
            TruthDetector { world: w.clone(), queue: queue.clone() },
            TruthEstimator { world: w.clone(), queue, crop },
        ))
    };
    let (records, summary) = detect_take(&cams, &source, shard, &config, make, &|_| {}).unwrap();
    assert_eq!(summary.skipped_crops, 0);
    records
}

/// The take with `lines` as its keypoints, triangulated; MPJPE (mm) against the truth.
fn triangulated_mpjpe(scene: &SyntheticTake, keypoints: &Take) -> (f64, usize) {
    let res = triangulate_take(keypoints, &TakeConfig::default()).unwrap();
    let (err, n) =
        mpjpe(res.rows.iter().map(|r| (&r.joints_world, &scene.ground_truth[r.frame as usize][r.hand.index()])));
    (err * 1000.0, n)
}

/// The same noise added directly to the true keypoints (no detector, crop or estimator).
fn direct_take(w: &World) -> Take {
    let mut take = w.take.clone();
    for (f, frame) in take.frames.iter_mut().enumerate() {
        for hand in Hand::BOTH {
            let per_cam: Vec<CameraHandKeypoints> = (0..take.cameras.len())
                .map(|c| {
                    std::array::from_fn(|j| {
                        w.noisy_pixel(f, c, hand, j).map(|pixel| Keypoint { pixel, confidence: Some(0.9) })
                    })
                })
                .collect();
            frame.hands[hand.index()] = Some(per_cam);
        }
    }
    take
}

#[test]
fn the_chain_with_true_keypoints_plus_noise_matches_triangulation_on_the_same_noise() {
    let frames = 16;
    let mut table = Vec::new();
    for (seed, sigma) in [(1u64, 1.0), (2, 1.0), (3, 2.0)] {
        let (w, scene) = world(seed, sigma, frames);
        let records = run_detect(&w, None);
        // Every camera sees both hands in every frame of this scene: one line each, ordered.
        assert_eq!(records.len(), frames * w.take.cameras.len() * 2);
        let keys: Vec<_> =
            records.iter().map(|r| (r.frame, w.take.camera_index(&r.camera).unwrap(), r.hand.index())).collect();
        assert!(keys.windows(2).all(|p| p[0] < p[1]), "ordered by frame, camera, hand");
        // mano_init: the estimator's orientation back in the camera's frame (un-mirrored, un-rotated).
        for r in &records {
            let c = w.take.camera_index(&r.camera).unwrap();
            let init = r.mano_init.as_ref().expect("mano_init");
            let got = Rotation3::new(Vector3::from(init.global_orient));
            let want = w.hand_orientation(r.frame as usize, c, r.hand);
            // Matrix distance: `angle_to` is NaN for equal rotations (acos of a trace a rounding error above 3).
            let d = (got.matrix() - want.matrix()).norm();
            assert!(d < 1e-9, "frame {} {} {:?}: {d}", r.frame, r.camera, r.hand);
        }

        // Through the file format: a take directory whose keypoints.jsonl is detect's output.
        let dir = tempfile::tempdir().unwrap();
        write_trihands_take(&w.take, dir.path()).unwrap();
        let kp = dir.path().join("keypoints.jsonl");
        let bytes = records_to_jsonl(&records).unwrap();
        let manifest = |shard: Option<String>| DetectManifest {
            format: String::new(),
            sha256: String::new(),
            keypoints: String::new(),
            detector: "truth".into(),
            estimator: "truth".into(),
            shard,
            summary: Default::default(),
        };
        // The keypoints.jsonl trihands triangulate's writer left there is not detect's: refused, unchanged.
        let before = std::fs::read(&kp).unwrap();
        let err = write_keypoints(&kp, &bytes, manifest(None)).unwrap_err();
        assert!(matches!(err, PipelineError::Refused { .. }) && err.to_string().contains("did not write"), "{err}");
        assert_eq!(std::fs::read(&kp).unwrap(), before);
        std::fs::remove_file(&kp).unwrap();
        write_keypoints(&kp, &bytes, manifest(None)).unwrap();
        check_replaceable(&kp).unwrap();
        let chain_take = read_trihands_take(dir.path()).unwrap();
        assert_eq!(chain_take.frames.len(), frames);
        let (chain, n_chain) = triangulated_mpjpe(&scene, &chain_take);
        let (same_noise, n_same) = triangulated_mpjpe(&scene, &direct_take(&w));
        let (crate_figure, n_crate) = triangulated_mpjpe(&scene, &scene.take);
        eprintln!(
            "seed {seed} σ {sigma} px: chain {chain:.4} mm ({n_chain} joints), same noise direct {same_noise:.4} mm \
             ({n_same}), triangulation crate's scene {crate_figure:.4} mm ({n_crate})"
        );
        table.push((seed, sigma, chain, same_noise, crate_figure));
        // The chain is lossless: the same noise draws give the same triangulation.
        assert_eq!(n_chain, n_same);
        assert!((chain - same_noise).abs() < 1e-6, "chain {chain} mm vs direct {same_noise} mm");
        // Against the crate's own figure (independent draws of the same σ): within 10 %.
        assert!(n_chain >= n_crate * 95 / 100, "{n_chain} joints vs {n_crate}");
        assert!((chain - crate_figure).abs() <= 0.10 * crate_figure, "chain {chain} mm vs crate {crate_figure} mm");
        // An edited file is no longer replaceable.
        std::fs::write(&kp, b"{}\n").unwrap();
        assert!(check_replaceable(&kp).unwrap_err().to_string().contains("changed"));
    }
    // σ = 2 px gives a larger error than σ = 1 px (the figures move with the noise).
    assert!(table[2].2 > table[0].2.max(table[1].2), "{table:?}");
}

#[test]
fn shards_partition_the_frames_and_concatenate_to_the_whole_run() {
    let (w, _) = world(5, 1.0, 7);
    let whole = run_detect(&w, None);
    let mut parts = Vec::new();
    for i in 0..3 {
        let shard = trihands_triangulation::batch::Shard { index: i, count: 3 };
        let part = run_detect(&w, Some(shard));
        assert!(part.iter().all(|r| r.frame % 3 == i as u64));
        parts.extend(part);
    }
    parts.sort_by_key(|r| (r.frame, w.take.camera_index(&r.camera), r.hand.index()));
    assert_eq!(parts, whole);
}
