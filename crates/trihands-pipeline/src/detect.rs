//! Stages 1–2 on a whole take (`trihands detect`): hand detector → crop → single-view estimator → uncrop on
//! every frame of every camera, written as the `keypoints.jsonl` that [`crate::triangulate`] reads.
//!
//! # Inputs
//! * A trihands take directory's `take.json` (cameras and calibrations, see `trihands_triangulation::io`).
//! * Frames per camera ([`TakeFrames::locate`]), under `<take>/frame_aligned_videos/` (or another root): for a
//!   camera named `cam01`, either `cam01.mp4` (needs the `video` feature; frame `f` is the one at `f / fps`
//!   seconds) or a folder `cam01/` of PNG / JPEG frames whose file names end in the frame number
//!   (`frame_000012.png` is frame 12, as `trihands fixture` and `dataset build-human` name them). Ego-Exo4D's
//!   `<name>_214-1` (the Aria RGB stream) is accepted too. A camera without frames is left out (listed in the
//!   [`DetectSummary`]); frames of another size than the calibration's are detected with the calibration
//!   fitted to them (`fit_to_image_size`) and their keypoints mapped back to calibration pixels.
//! * The models, behind `trihands_hands::runtime::{HandDetector, HandEstimator}`: about one pair per worker thread.
//!
//! # Output: one JSON line per frame, camera and hand
//! ```json
//! {"frame": 12, "camera": "cam01", "hand": "left",
//!  "keypoints": [[u, v, score] | null, … 21 in Ego-Exo4D order],
//!  "score": 0.93, "box": [x0, y0, x1, y1],
//!  "mano_init": {"global_orient": [3], "hand_pose": [45], "betas": [10]}}
//! ```
//! * `frame`, `camera`, `hand`, `keypoints`: the triangulation format. Pixels are the calibration's (the
//!   geometry crate's convention: integer = pixel centre). A keypoint is `null` where the estimator's joint
//!   maps outside the camera's valid field of view (rectified crops) or is not finite. Its confidence is the
//!   detection's score (the estimators give none per joint), so `triangulate --min-confidence` thresholds
//!   detections. The estimator's joints are taken in OpenPose order (HaMeR's and WiLoR's, equal to Ego-Exo4D's
//!   by name); [`JointOrder::Mano`] reorders the "MANO + tips" order of forks that skip the remap.
//! * `score` (detector score) and `box` (the detection box, `[x0, y0, x1, y1]` in calibration pixels):
//!   extra fields that `triangulate` ignores.
//! * `mano_init` (absent when the estimator predicts no MANO parameters): axis-angle, `global_orient` in
//!   **this camera's** frame (x right, y down, z forward), `hand_pose` the 15 joints' rotations, `betas` as
//!   predicted. The estimator sees left hands mirrored (the crop flipped horizontally) and predicts a right
//!   hand; un-mirroring maps every axis-angle `(x, y, z)` to `(x, −y, −z)` (`M R M`, `M = diag(−1, 1, 1)`), so
//!   `mano_init` of a left hand is a left-hand MANO pose. For rectified (fisheye) crops the estimator's global
//!   orientation is in the virtual pinhole's frame; it is rotated into the camera's with the crop's
//!   `camera_from_virtual` (after un-mirroring, which happens in the virtual frame). Rotation matrices (9 or
//!   135 values) are accepted from the estimator and written as axis-angle.
//!
//! Per image and hand only the highest-scoring detection is kept (the triangulation format has one line per
//! frame, camera and hand); a detection whose crop cannot be made (a fisheye box spanning too wide an angle,
//! a centre outside the valid field of view) is skipped and counted. Lines are ordered by frame, then camera
//! (`take.json` order), then hand (right first).
//!
//! # Shards
//! With `Some(shard)` only the frames `f` with `f mod n = i` are detected. Each shard writes its own file; the
//! shards' files concatenated in any order (`cat keypoints.shard-*.jsonl > keypoints.jsonl`) are the unsharded
//! run's lines (triangulation does not depend on line order).
//!
//! # Writing
//! [`write_keypoints`] writes the file atomically and, next to it, `<stem>.detect.json` ([`DetectManifest`]:
//! format `trihands-detect/1`, the file's SHA-256, the models and the shard). An existing output is replaced
//! only when its manifest says trihands detect wrote it and its checksum still matches; any other file (a
//! detector's keypoints from elsewhere, an edited file) is refused and left as it is.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use image::RgbImage;
use nalgebra::{Matrix3, Rotation3, Vector2, Vector3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use trihands_geometry::calib::fit_to_image_size;
use trihands_geometry::{AnyCamera, CameraModel, ImageSize};
use trihands_hands::runtime::{Crop, HandDetector, HandEstimate, HandEstimator};
use trihands_hands::{BoundingBox, Chirality, CropConfig, Detection, HandsError};
use trihands_triangulation::batch::Shard;
use trihands_triangulation::io::TakeCameras;
use trihands_triangulation::joints::{Hand, NUM_JOINTS};

use crate::error::{PipelineError, Result};

/// The default output file in the take directory (what `trihands triangulate` reads).
pub const KEYPOINTS_FILE: &str = "keypoints.jsonl";

/// The format tag of [`DetectManifest`].
pub const DETECT_FORMAT: &str = "trihands-detect/1";

/// The folder of per-camera frames in a take directory (Ego-Exo4D's name).
pub const FRAMES_FOLDER: &str = "frame_aligned_videos";

/// Order of the estimator's 21 joints.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum JointOrder {
    /// OpenPose order (HaMeR, WiLoR; equals Ego-Exo4D's by name): written as is.
    #[default]
    OpenPose,
    /// "MANO + tips" (16 MANO joints, then the tips): reordered to Ego-Exo4D.
    Mano,
}

/// Settings of the detect stage.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DetectConfig {
    /// The estimator's crop (its `size` is replaced by the estimator's input size).
    pub crop: CropConfig,
    /// Order of the estimator's joints.
    pub joint_order: JointOrder,
    /// Frames loaded and detected together (bounds memory: this many frames of every camera at once).
    pub batch_frames: usize,
    /// Frame rate of mp4 inputs (frame `f` is the frame at `f / fps` s).
    pub fps: u32,
}

impl Default for DetectConfig {
    fn default() -> Self {
        Self { crop: CropConfig::default(), joint_order: JointOrder::OpenPose, batch_frames: 16, fps: 30 }
    }
}

impl DetectConfig {
    fn validate(&self) -> Result<()> {
        if self.batch_frames == 0 || self.fps == 0 {
            return Err(PipelineError::InvalidConfig(format!(
                "detect needs batch_frames ≥ 1 and fps ≥ 1, got {} and {}",
                self.batch_frames, self.fps
            )));
        }
        Ok(())
    }
}

/// The estimator's MANO parameters of one hand in one view (see the module docs).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ManoInit {
    /// Global orientation, axis-angle, in the camera's frame, un-mirrored for left hands.
    pub global_orient: [f64; 3],
    /// The 15 joints' rotations, axis-angle (45 values), un-mirrored for left hands.
    pub hand_pose: Vec<f64>,
    /// Shape coefficients as predicted.
    pub betas: Vec<f64>,
}

/// One line of `keypoints.jsonl` as `trihands detect` writes it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct KeypointRecord {
    /// Take frame.
    pub frame: u64,
    /// Camera name (`take.json`).
    pub camera: String,
    /// Which hand.
    pub hand: Hand,
    /// 21 keypoints `[u, v, confidence]` in Ego-Exo4D order, calibration pixels; `None` where unknown.
    pub keypoints: Vec<Option<[f64; 3]>>,
    /// Detector score.
    pub score: f64,
    /// Detection box `[x0, y0, x1, y1]`, calibration pixels.
    #[serde(rename = "box")]
    pub bbox: [f64; 4],
    /// The estimator's MANO parameters, when it predicts them.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mano_init: Option<ManoInit>,
}

/// One hand found in one image, in that image's pixels.
#[derive(Clone, Debug, PartialEq)]
pub struct ViewHand {
    /// Which hand.
    pub hand: Chirality,
    /// The detection (box in image pixels).
    pub detection: Detection,
    /// 21 joints in image pixels, Ego-Exo4D order; `None` outside the valid field of view.
    pub joints: Vec<Option<Vector2<f64>>>,
    /// The MANO parameters in the camera's frame (see the module docs).
    pub mano_init: Option<ManoInit>,
}

/// What one image gave.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ImageHands {
    /// The hands kept (at most one per chirality).
    pub hands: Vec<ViewHand>,
    /// Detections whose crop could not be made.
    pub skipped_crops: usize,
    /// Detections dropped because a higher-scoring one of the same hand was kept.
    pub duplicates: usize,
}

/// Axis-angle `(x, y, z)` → `(x, −y, −z)`: the rotation `M R M` for the mirror `M = diag(−1, 1, 1)`.
pub fn unmirror_axis_angle(r: [f64; 3]) -> [f64; 3] {
    [r[0], -r[1], -r[2]]
}

/// Rotations from an estimator output: `n` axis-angle triples (`3n` values) or `n` row-major matrices (`9n`).
fn rotations(values: &[f64], n: usize, what: &str) -> std::result::Result<Vec<Rotation3<f64>>, HandsError> {
    if values.len() == 3 * n {
        Ok(values.chunks_exact(3).map(|v| Rotation3::new(Vector3::new(v[0], v[1], v[2]))).collect())
    } else if values.len() == 9 * n {
        Ok(values.chunks_exact(9).map(|m| Rotation3::from_matrix(&Matrix3::from_row_slice(m))).collect())
    } else {
        Err(HandsError::InvalidTensor(format!(
            "the estimator's {what} has {} values, expected {} (axis-angle) or {} (rotation matrices)",
            values.len(),
            3 * n,
            9 * n
        )))
    }
}

fn axis_angle(r: &Rotation3<f64>) -> [f64; 3] {
    let v = r.scaled_axis();
    [v.x, v.y, v.z]
}

/// The estimate's MANO parameters in the real camera's frame: un-mirrored when the crop was, then (rectified
/// crops) rotated from the virtual pinhole into the camera. `None` when the estimator predicts none or a value
/// is not finite.
pub fn mano_init_in_camera(crop: &Crop, estimate: &HandEstimate) -> std::result::Result<Option<ManoInit>, HandsError> {
    if estimate.global_orient.is_empty() {
        return Ok(None);
    }
    let flipped = match crop {
        Crop::Affine(c) => c.flip,
        Crop::Rectified(c) => c.flip,
    };
    let unmirror = |r: &Rotation3<f64>| if flipped { unmirror_axis_angle(axis_angle(r)) } else { axis_angle(r) };
    let global = rotations(&estimate.global_orient, 1, "global_orient")?;
    let mut global_orient = unmirror(&global[0]);
    if let Crop::Rectified(c) = crop {
        let in_camera = c.camera_from_virtual * Rotation3::new(Vector3::from(global_orient));
        global_orient = axis_angle(&in_camera);
    }
    let n_joints = if estimate.hand_pose.len().is_multiple_of(9) && estimate.hand_pose.len() != 45 {
        estimate.hand_pose.len() / 9
    } else {
        estimate.hand_pose.len() / 3
    };
    let hand_pose: Vec<f64> =
        rotations(&estimate.hand_pose, n_joints, "hand_pose")?.iter().flat_map(unmirror).collect();
    let init = ManoInit { global_orient, hand_pose, betas: estimate.betas.clone() };
    let finite = init.global_orient.iter().chain(&init.hand_pose).chain(&init.betas).all(|v| v.is_finite());
    Ok(finite.then_some(init))
}

/// Reorders 21 joints into Ego-Exo4D order.
fn to_egoexo<T: Copy>(joints: &[T], order: JointOrder) -> std::result::Result<Vec<T>, HandsError> {
    if joints.len() != NUM_JOINTS {
        return Err(HandsError::InvalidTensor(format!(
            "the estimator returned {} joints, expected {NUM_JOINTS}",
            joints.len()
        )));
    }
    Ok(match order {
        JointOrder::OpenPose => joints.to_vec(),
        JointOrder::Mano => trihands_mano::keypoints::MANO_INDEX_OF_EGOEXO4D.iter().map(|&i| joints[i]).collect(),
    })
}

/// Detector → crop → estimator → uncrop on one image of `camera` (the camera of this image's pixels): the
/// highest-scoring detection of each hand, its joints in image pixels and its MANO parameters in the camera's
/// frame. Runtime errors are errors; a detection whose crop cannot be made is skipped and counted.
pub fn detect_image(
    camera: &AnyCamera,
    image: &RgbImage,
    detector: &mut dyn HandDetector,
    estimator: &mut dyn HandEstimator,
    config: &DetectConfig,
) -> std::result::Result<ImageHands, HandsError> {
    let crop_config = CropConfig { size: estimator.input_size(), ..config.crop };
    let mut out = ImageHands::default();
    let mut detections = detector.detect(image)?;
    // Highest score first (the detector's contract; sorted again so that "first of a hand" is the best).
    detections.sort_by(|a, b| b.score.total_cmp(&a.score));
    for detection in detections {
        let Some(hand) = detection.chirality() else { continue };
        if out.hands.iter().any(|h| h.hand == hand) {
            out.duplicates += 1;
            continue;
        }
        let Ok(crop) = Crop::for_camera(camera, &detection, hand, &crop_config) else {
            out.skipped_crops += 1;
            continue;
        };
        let estimate = estimator.estimate(&crop.sample(camera, image)?)?;
        let joints = to_egoexo(&estimate.joints_2d, config.joint_order)?
            .iter()
            .map(|p| crop.crop_to_image(camera, p).ok().filter(|x| x.x.is_finite() && x.y.is_finite()))
            .collect();
        let mano_init = mano_init_in_camera(&crop, &estimate)?;
        out.hands.push(ViewHand { hand, detection, joints, mano_init });
    }
    Ok(out)
}

/// A camera's frames on disk.
#[derive(Clone, Debug, PartialEq)]
pub enum CameraFrames {
    /// A folder of image files by frame number.
    Folder {
        /// The folder.
        dir: PathBuf,
        /// Frame number → file.
        files: BTreeMap<u64, PathBuf>,
    },
    /// An mp4 (frame `f` at `f / fps` s; needs the `video` feature).
    Video(PathBuf),
    /// No frames found for this camera.
    Missing,
}

/// Where frames come from: any source of per-camera RGB frames by take frame number.
pub trait FrameSource: Sync {
    /// Number of cameras (indices as in `take.json`).
    fn num_cameras(&self) -> usize;
    /// The frames of `camera` numbered in `lo..hi` for which `keep` holds, ascending; an error names the
    /// file and the frame.
    fn frames_in(&self, camera: usize, lo: u64, hi: u64, keep: &dyn Fn(u64) -> bool) -> Result<Vec<(u64, RgbImage)>>;
    /// One past the last frame of `camera` when known without decoding (`None`: read until a window is empty).
    fn end_hint(&self, camera: usize) -> Option<u64>;
}

/// The frames of a take's cameras on disk (see the module docs for the layout).
#[derive(Clone, Debug, PartialEq)]
pub struct TakeFrames {
    /// Per camera, in `take.json` order.
    pub cameras: Vec<CameraFrames>,
    /// Frame rate of the videos.
    pub fps: u32,
}

fn frame_number(path: &Path) -> Option<u64> {
    let stem = path.file_stem()?.to_str()?;
    let digits: String = stem.chars().rev().take_while(char::is_ascii_digit).collect();
    if digits.is_empty() {
        return None;
    }
    digits.chars().rev().collect::<String>().parse().ok()
}

fn is_image_file(path: &Path) -> bool {
    path.extension().and_then(|e| e.to_str()).is_some_and(|e| {
        let e = e.to_ascii_lowercase();
        e == "png" || e == "jpg" || e == "jpeg"
    })
}

/// The image files of a frames folder by frame number; a file without a number or a number used twice is an
/// error naming the file.
pub fn list_frame_folder(dir: &Path) -> Result<BTreeMap<u64, PathBuf>> {
    let mut files = BTreeMap::new();
    let entries = std::fs::read_dir(dir).map_err(|e| PipelineError::io(dir, e))?;
    for entry in entries {
        let path = entry.map_err(|e| PipelineError::io(dir, e))?.path();
        if !path.is_file() || !is_image_file(&path) {
            continue;
        }
        let Some(f) = frame_number(&path) else {
            return Err(PipelineError::input(&path, "a frame file's name must end in its frame number"));
        };
        if let Some(other) = files.insert(f, path.clone()) {
            return Err(PipelineError::input(&path, format!("frame {f} is also {}", other.display())));
        }
    }
    Ok(files)
}

impl TakeFrames {
    /// Finds each camera's frames under `root` (see the module docs): `<name>.mp4`, a folder `<name>/`, or
    /// the same with Ego-Exo4D's `_214-1` suffix. A video is refused when this build cannot decode video.
    pub fn locate(root: &Path, camera_names: &[String], fps: u32) -> Result<Self> {
        if !root.is_dir() {
            return Err(PipelineError::input(root, "no frames folder (one mp4 or frame folder per camera)"));
        }
        let mut cameras = Vec::with_capacity(camera_names.len());
        for name in camera_names {
            let mut found = CameraFrames::Missing;
            for stem in [name.clone(), format!("{name}_214-1")] {
                let dir = root.join(&stem);
                let video = root.join(format!("{stem}.mp4"));
                if dir.is_dir() {
                    found = CameraFrames::Folder { files: list_frame_folder(&dir)?, dir };
                    break;
                }
                if video.is_file() {
                    if !trihands_dataset::video::VIDEO_SUPPORTED {
                        return Err(PipelineError::input(
                            &video,
                            "mp4 input needs trihands built with the `video` feature; or extract its frames to a \
                             folder of PNG files (frame_000000.png, …) of the same name",
                        ));
                    }
                    found = CameraFrames::Video(video);
                    break;
                }
            }
            cameras.push(found);
        }
        if cameras.iter().all(|c| *c == CameraFrames::Missing) {
            return Err(PipelineError::input(
                root,
                format!("frames of none of the cameras {camera_names:?} (<camera>.mp4 or a folder <camera>/)"),
            ));
        }
        Ok(Self { cameras, fps })
    }
}

impl FrameSource for TakeFrames {
    fn num_cameras(&self) -> usize {
        self.cameras.len()
    }

    fn frames_in(&self, camera: usize, lo: u64, hi: u64, keep: &dyn Fn(u64) -> bool) -> Result<Vec<(u64, RgbImage)>> {
        match self.cameras.get(camera) {
            None | Some(CameraFrames::Missing) => Ok(Vec::new()),
            Some(CameraFrames::Folder { files, .. }) => files
                .range(lo..hi)
                .filter(|(f, _)| keep(**f))
                .map(|(&f, path)| {
                    trihands_dataset::image::load_image(path)
                        .map(|img| (f, img))
                        .map_err(|e| PipelineError::input(path, format!("frame {f}: {e}")))
                })
                .collect(),
            Some(CameraFrames::Video(path)) => {
                let fps = f64::from(self.fps);
                // Frame f sits at f / fps; the window's bounds lie half a frame off its first and last frame.
                let (from, to) = ((lo as f64 - 0.5) / fps, (hi as f64 - 0.5) / fps);
                let decoded = trihands_dataset::video::decode_range(path, from.max(0.0), to)
                    .map_err(|e| PipelineError::input(path, format!("frames {lo}..{hi} at {fps} fps: {e}")))?;
                Ok(decoded
                    .into_iter()
                    .filter_map(|d| {
                        let f = (d.time * fps).round();
                        (f >= 0.0).then_some((f as u64, d.image))
                    })
                    .filter(|(f, _)| (lo..hi).contains(f) && keep(*f))
                    .collect())
            }
        }
    }

    fn end_hint(&self, camera: usize) -> Option<u64> {
        match self.cameras.get(camera) {
            None | Some(CameraFrames::Missing) => Some(0),
            Some(CameraFrames::Folder { files, .. }) => Some(files.keys().next_back().map_or(0, |f| f + 1)),
            Some(CameraFrames::Video(_)) => None,
        }
    }
}

/// Progress of [`detect_take`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct DetectProgress {
    /// Frames done (of this shard).
    pub frames_done: u64,
    /// Frames expected (of this shard), when every camera's end is known.
    pub frames_total: Option<u64>,
}

/// What a run did.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DetectSummary {
    /// Frames with at least one camera's image.
    pub frames: u64,
    /// Images detected.
    pub images: u64,
    /// Lines written (hands kept).
    pub hands: u64,
    /// Lines with MANO parameters.
    pub with_mano_init: u64,
    /// Detections skipped because their crop could not be made.
    pub skipped_crops: u64,
    /// Detections dropped behind a higher-scoring one of the same hand and image.
    pub duplicates: u64,
    /// Images per camera.
    pub images_per_camera: BTreeMap<String, u64>,
    /// Cameras without frames.
    pub cameras_without_frames: Vec<String>,
}

/// The camera an image's pixels belong to: the calibration, or the calibration fitted to another frame size.
struct ViewCamera {
    frame: AnyCamera,
    calib: AnyCamera,
}

impl ViewCamera {
    fn new(calib: &AnyCamera, size: ImageSize) -> Result<Self> {
        Ok(Self { frame: fit_to_image_size(calib, size)?, calib: calib.clone() })
    }

    fn same(&self) -> bool {
        self.frame.image_size() == self.calib.image_size()
    }

    /// Frame pixel → calibration pixel (through the ray, exact for every model).
    fn to_calib(&self, p: &Vector2<f64>) -> Option<Vector2<f64>> {
        if self.same() {
            return Some(*p);
        }
        self.frame.unproject(p).and_then(|ray| self.calib.project(&ray))
    }

    /// A box in frame pixels → calibration pixels (the uniform scale of the sizes, pixel centres kept).
    fn box_to_calib(&self, b: &BoundingBox) -> [f64; 4] {
        let s = f64::from(self.calib.image_size().width) / f64::from(self.frame.image_size().width);
        let m = |v: f64| (v + 0.5) * s - 0.5;
        [m(b.x0), m(b.y0), m(b.x1), m(b.y1)]
    }
}

/// One image's lines (calibration pixels).
fn records_of(frame: u64, name: &str, view: &ViewCamera, hands: &ImageHands) -> Vec<KeypointRecord> {
    let mut out: Vec<KeypointRecord> = hands
        .hands
        .iter()
        .map(|h| {
            let score = f64::from(h.detection.score);
            let keypoints = h
                .joints
                .iter()
                .map(|p| {
                    p.and_then(|p| view.to_calib(&p))
                        .filter(|q| q.x.is_finite() && q.y.is_finite())
                        .map(|q| [q.x, q.y, if score.is_finite() { score } else { 0.0 }])
                })
                .collect();
            KeypointRecord {
                frame,
                camera: name.to_owned(),
                hand: match h.hand {
                    Chirality::Right => Hand::Right,
                    Chirality::Left => Hand::Left,
                },
                keypoints,
                score: if score.is_finite() { score } else { 0.0 },
                bbox: view.box_to_calib(&h.detection.bbox),
                mano_init: h.mano_init.clone(),
            }
        })
        .collect();
    out.sort_by_key(|r| r.hand.index());
    out
}

/// Runs the stage over every frame of every camera of `take` (of `shard` when given), in parallel over
/// images with rayon; `make_models` builds a detector / estimator pair whenever a worker needs one and none is
/// idle (about one per thread; pairs are reused across images).
/// Returns the lines (ordered by frame, camera, hand) and a summary; `progress` is called after each batch.
pub fn detect_take<D, E, F>(
    take: &TakeCameras,
    source: &dyn FrameSource,
    shard: Option<Shard>,
    config: &DetectConfig,
    make_models: F,
    progress: &(dyn Fn(DetectProgress) + Sync),
) -> Result<(Vec<KeypointRecord>, DetectSummary)>
where
    D: HandDetector + Send,
    E: HandEstimator + Send,
    F: Fn() -> Result<(D, E)> + Sync,
{
    config.validate()?;
    let n_cams = take.cameras.len();
    if source.num_cameras() != n_cams {
        return Err(PipelineError::InvalidConfig(format!(
            "{} frame sources for the take's {n_cams} cameras",
            source.num_cameras()
        )));
    }
    let keep = |f: u64| shard.is_none_or(|s| s.contains(f as usize));
    let ends: Vec<Option<u64>> = (0..n_cams).map(|c| source.end_hint(c)).collect();
    let known_end = ends.iter().copied().try_fold(0u64, |acc, e| e.map(|e| acc.max(e)));
    let frames_total = known_end.map(|end| (0..end).filter(|&f| keep(f)).count() as u64);
    let mut summary = DetectSummary {
        cameras_without_frames: take
            .cameras
            .iter()
            .enumerate()
            .filter(|(c, _)| ends[*c] == Some(0))
            .map(|(_, cam)| cam.name.clone())
            .collect(),
        ..DetectSummary::default()
    };
    // Idle model pairs: a job takes one (or builds one) and puts it back, holding no lock while it runs (the
    // remap inside a crop is itself parallel, so a worker may start another job while waiting on it).
    let idle: Mutex<Vec<(D, E)>> = Mutex::new(Vec::new());
    let poisoned = || PipelineError::InvalidConfig("a detect worker panicked".into());
    let window = (config.batch_frames * shard.map_or(1, |s| s.count)) as u64;
    let views: Mutex<BTreeMap<(usize, u32, u32), std::sync::Arc<ViewCamera>>> = Mutex::new(BTreeMap::new());
    let mut records = Vec::new();
    let mut lo = 0u64;
    loop {
        let hi = lo + window;
        let loaded: Vec<Vec<(u64, RgbImage)>> =
            (0..n_cams).into_par_iter().map(|c| source.frames_in(c, lo, hi, &keep)).collect::<Result<_>>()?;
        let jobs: Vec<(usize, u64, &RgbImage)> =
            loaded.iter().enumerate().flat_map(|(c, v)| v.iter().map(move |(f, img)| (c, *f, img))).collect();
        // Past every known end, or an empty window of a source that does not know its end.
        if jobs.is_empty() && known_end.is_none_or(|end| hi >= end) {
            break;
        }
        let results: Vec<(usize, u64, ImageHands, std::sync::Arc<ViewCamera>)> = jobs
            .par_iter()
            .map(|&(c, f, img)| {
                let cam = &take.cameras[c];
                let size = ImageSize::new(img.width(), img.height());
                let view = {
                    let mut v = views.lock().map_err(|_| poisoned())?;
                    match v.get(&(c, size.width, size.height)) {
                        Some(view) => view.clone(),
                        None => {
                            let view = std::sync::Arc::new(ViewCamera::new(&cam.camera, size).map_err(|e| {
                                PipelineError::Detect { camera: cam.name.clone(), frame: f, message: e.to_string() }
                            })?);
                            v.insert((c, size.width, size.height), view.clone());
                            view
                        }
                    }
                };
                let taken = idle.lock().map_err(|_| poisoned())?.pop();
                let (mut detector, mut estimator) = match taken {
                    Some(pair) => pair,
                    None => make_models()?,
                };
                let hands = detect_image(&view.frame, img, &mut detector, &mut estimator, config).map_err(|e| {
                    PipelineError::Detect { camera: cam.name.clone(), frame: f, message: e.to_string() }
                })?;
                idle.lock().map_err(|_| poisoned())?.push((detector, estimator));
                Ok((c, f, hands, view))
            })
            .collect::<Result<_>>()?;
        let mut frames_here = std::collections::BTreeSet::new();
        for (c, f, hands, view) in &results {
            let name = &take.cameras[*c].name;
            frames_here.insert(*f);
            summary.images += 1;
            *summary.images_per_camera.entry(name.clone()).or_default() += 1;
            summary.skipped_crops += hands.skipped_crops as u64;
            summary.duplicates += hands.duplicates as u64;
            records.extend(records_of(*f, name, view, hands));
        }
        summary.frames += frames_here.len() as u64;
        progress(DetectProgress { frames_done: summary.frames, frames_total });
        lo = hi;
    }
    let camera_index: BTreeMap<&str, usize> =
        take.cameras.iter().enumerate().map(|(i, c)| (c.name.as_str(), i)).collect();
    records.sort_by_key(|r| (r.frame, camera_index.get(r.camera.as_str()).copied(), r.hand.index()));
    summary.hands = records.len() as u64;
    summary.with_mano_init = records.iter().filter(|r| r.mano_init.is_some()).count() as u64;
    Ok((records, summary))
}

/// The lines as JSONL bytes.
pub fn records_to_jsonl(records: &[KeypointRecord]) -> Result<Vec<u8>> {
    let mut out = Vec::new();
    for r in records {
        serde_json::to_writer(&mut out, r).map_err(|e| PipelineError::InvalidConfig(format!("keypoint line: {e}")))?;
        out.push(b'\n');
    }
    Ok(out)
}

/// The provenance file written next to the keypoints (`<stem>.detect.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DetectManifest {
    /// [`DETECT_FORMAT`].
    pub format: String,
    /// SHA-256 of the keypoints file.
    pub sha256: String,
    /// The keypoints file's name.
    pub keypoints: String,
    /// The detector model.
    pub detector: String,
    /// The estimator model.
    pub estimator: String,
    /// `"i/n"` for a shard.
    pub shard: Option<String>,
    /// What the run did.
    pub summary: DetectSummary,
}

/// The manifest path of a keypoints file: `keypoints.jsonl` → `keypoints.detect.json`.
pub fn manifest_path(keypoints: &Path) -> PathBuf {
    keypoints.with_extension("detect.json")
}

/// Whether `path` may be replaced: absent, or a file whose manifest says trihands detect wrote it and whose
/// checksum still matches. Otherwise [`PipelineError::Refused`] says why.
pub fn check_replaceable(path: &Path) -> Result<()> {
    let refused = |reason: String| PipelineError::Refused { path: path.to_path_buf(), reason };
    if std::fs::symlink_metadata(path).is_err() {
        return Ok(());
    }
    if let Some(reason) =
        trihands_geometry::output::unsafe_output_reason(path).map_err(|e| PipelineError::io(path, e))?
    {
        return Err(refused(reason.to_owned()));
    }
    let mp = manifest_path(path);
    let manifest: DetectManifest = std::fs::read_to_string(&mp)
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .filter(|m: &DetectManifest| m.format == DETECT_FORMAT)
        .ok_or_else(|| {
            refused(format!(
                "trihands detect did not write it (no readable {}); move it away or choose another --out",
                mp.display()
            ))
        })?;
    let sha = trihands_geometry::integrity::sha256_file(path).map_err(|e| PipelineError::io(path, e))?;
    if sha != manifest.sha256 {
        return Err(refused(format!(
            "it changed since trihands detect wrote it (its SHA-256 differs from {}); move it away or choose \
             another --out",
            mp.display()
        )));
    }
    Ok(())
}

/// Writes the keypoints atomically, then their manifest ([`check_replaceable`] first).
pub fn write_keypoints(path: &Path, bytes: &[u8], mut manifest: DetectManifest) -> Result<()> {
    check_replaceable(path)?;
    let mp = manifest_path(path);
    if let Some(reason) = trihands_geometry::output::unsafe_output_reason(&mp).map_err(|e| PipelineError::io(&mp, e))? {
        return Err(PipelineError::Refused { path: mp, reason: reason.to_owned() });
    }
    manifest.format = DETECT_FORMAT.to_owned();
    manifest.sha256 = trihands_geometry::integrity::sha256_hex(bytes);
    manifest.keypoints = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    trihands_triangulation::io::write_atomic(path, bytes)?;
    let json = serde_json::to_vec_pretty(&manifest).map_err(|e| PipelineError::InvalidConfig(e.to_string()))?;
    trihands_triangulation::io::write_atomic(&mp, &json)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use trihands_geometry::{KannalaBrandt, Pinhole};
    use trihands_hands::runtime::testing::{FixedDetector, FixedEstimator};
    use trihands_hands::{FisheyeCrop, HandCrop};

    /// Matrix distance (`angle_to` is NaN for equal rotations: acos of a trace a rounding error above 3).
    fn rot_close(a: [f64; 3], b: &Rotation3<f64>) -> f64 {
        (Rotation3::new(Vector3::from(a)).matrix() - b.matrix()).norm()
    }

    #[test]
    fn left_hands_are_unmirrored_and_rectified_crops_rotated_into_the_camera() {
        let kb =
            KannalaBrandt::new(300.0, 300.0, 319.5, 239.5, [0.02, 0.01, 0.0, 0.0], ImageSize::new(640, 480)).unwrap();
        let bbox = BoundingBox::from_center_size(520.0, 100.0, 60.0, 70.0).unwrap();
        let config = CropConfig::default();
        // A hand orientation and a pose in the camera's frame, as a left hand.
        let r_cam = Rotation3::new(Vector3::new(0.4, -1.1, 0.3));
        let pose_cam: Vec<Rotation3<f64>> =
            (0..15).map(|j| Rotation3::new(Vector3::new(0.1 * j as f64, 0.2, -0.3))).collect();
        let m = Matrix3::from_diagonal(&Vector3::new(-1.0, 1.0, 1.0));
        let mirror = |r: &Rotation3<f64>| Rotation3::from_matrix_unchecked(m * r.matrix() * m);
        for hand in [Chirality::Left, Chirality::Right] {
            let crop = FisheyeCrop::from_box(&kb, &bbox, hand, &config).unwrap();
            assert_eq!(crop.flip, hand == Chirality::Left);
            // What an estimator predicts: the orientation in the virtual pinhole's frame, mirrored for left.
            let r_virt = crop.camera_from_virtual.inverse() * r_cam;
            let seen = |r: &Rotation3<f64>| if crop.flip { mirror(r) } else { *r };
            let estimate = HandEstimate {
                joints_2d: vec![],
                global_orient: axis_angle(&seen(&r_virt)).to_vec(),
                hand_pose: pose_cam.iter().flat_map(|r| axis_angle(&seen(r))).collect(),
                betas: vec![0.5; 10],
            };
            let init = mano_init_in_camera(&Crop::Rectified(crop.clone()), &estimate).unwrap().unwrap();
            assert!(rot_close(init.global_orient, &r_cam) < 1e-12, "{hand:?}");
            for (j, r) in pose_cam.iter().enumerate() {
                let got = [init.hand_pose[3 * j], init.hand_pose[3 * j + 1], init.hand_pose[3 * j + 2]];
                assert!(rot_close(got, r) < 1e-12, "{hand:?} joint {j}");
            }
            // Rotation matrices in, the same axis-angle out.
            let as_matrices = HandEstimate {
                global_orient: seen(&r_virt).matrix().transpose().as_slice().to_vec(),
                hand_pose: pose_cam.iter().flat_map(|r| seen(r).matrix().transpose().as_slice().to_vec()).collect(),
                ..estimate.clone()
            };
            let again = mano_init_in_camera(&Crop::Rectified(crop), &as_matrices).unwrap().unwrap();
            assert!(rot_close(again.global_orient, &r_cam) < 1e-12);
            assert!(again.hand_pose.iter().zip(&init.hand_pose).all(|(a, b)| (a - b).abs() < 1e-9));
        }
        // Affine crops: un-mirroring only; a bad length is an error.
        let affine = Crop::Affine(HandCrop::from_box(&bbox, Chirality::Left, &config).unwrap());
        let est = HandEstimate {
            joints_2d: vec![],
            global_orient: vec![0.1, 0.2, 0.3],
            hand_pose: vec![0.0; 45],
            betas: vec![],
        };
        let init = mano_init_in_camera(&affine, &est).unwrap().unwrap();
        assert!(rot_close(init.global_orient, &Rotation3::new(Vector3::new(0.1, -0.2, -0.3))) < 1e-12);
        let bad = HandEstimate { hand_pose: vec![0.0; 44], ..est.clone() };
        assert!(mano_init_in_camera(&affine, &bad).is_err());
        assert_eq!(mano_init_in_camera(&affine, &HandEstimate { global_orient: vec![], ..est }).unwrap(), None);
    }

    #[test]
    fn one_line_per_hand_and_joint_orders() {
        let camera: AnyCamera = Pinhole::new(50.0, 50.0, 31.5, 23.5, ImageSize::new(64, 48)).unwrap().into();
        let det = |x: f64, score: f32, class: usize| Detection {
            bbox: BoundingBox::from_center_size(x, 20.0, 12.0, 16.0).unwrap(),
            score,
            class,
        };
        let joints: Vec<Vector2<f64>> = (0..21).map(|j| Vector2::new(100.0 + j as f64, 128.0)).collect();
        let estimate = HandEstimate {
            joints_2d: joints,
            global_orient: vec![0.0; 3],
            hand_pose: vec![0.0; 45],
            betas: vec![0.0; 10],
        };
        let mut detector =
            FixedDetector(vec![det(30.0, 0.5, 1), det(20.0, 0.9, 1), det(40.0, 0.7, 0), det(10.0, 0.8, 5)]);
        let mut estimator = FixedEstimator { size: 256, estimate: estimate.clone() };
        let img = RgbImage::new(64, 48);
        let out = detect_image(&camera, &img, &mut detector, &mut estimator, &DetectConfig::default()).unwrap();
        assert_eq!(out.hands.len(), 2);
        assert_eq!((out.hands[0].hand, out.hands[0].detection.score), (Chirality::Right, 0.9));
        assert_eq!(out.hands[1].hand, Chirality::Left);
        assert_eq!(out.duplicates, 1);
        // MANO order in: Ego-Exo4D index 1 (thumb_1) is MANO joint 13.
        let mano = DetectConfig { joint_order: JointOrder::Mano, ..DetectConfig::default() };
        let out_m = detect_image(&camera, &img, &mut detector, &mut estimator, &mano).unwrap();
        assert_eq!(out_m.hands[0].joints[1], out.hands[0].joints[13]);
        assert_eq!(out_m.hands[0].joints[4], out.hands[0].joints[16]);
        let mut short =
            FixedEstimator { size: 256, estimate: HandEstimate { joints_2d: vec![Vector2::zeros(); 20], ..estimate } };
        assert!(detect_image(&camera, &img, &mut detector, &mut short, &DetectConfig::default()).is_err());
    }

    #[test]
    fn frame_numbers_from_file_names() {
        assert_eq!(frame_number(Path::new("a/frame_000012.png")), Some(12));
        assert_eq!(frame_number(Path::new("7.jpg")), Some(7));
        assert_eq!(frame_number(Path::new("cover.png")), None);
    }
}
