//! The build-human stage: MANO tool poses + a raw Ego-Exo4D take's ego camera + its ego video → a LeRobot v3.0
//! human training set with extent-matched images.
//!
//! # Inputs
//! * **Tool poses**: the fit parquet of `trihands mano fit` ([`trihands_mano::take_fit`]) in the ego camera
//!   frame (`--frame ego_camera`, its default); the rows of [`HumanBuildConfig::hand`] with a tool pose are used.
//! * **The take directory** (`egoexo_take.json`, read by [`trihands_triangulation::egoexo_raw::read_raw_take`],
//!   so the Aria rules are the triangulation's own: the `camera-rgb` entry of the online calibration nearest the
//!   first frame, fitted to `image_sizes`, turned upright unless `ego_orientation` is `raw`; per frame the ego
//!   pose `world_from_camera` from `timesync.csv` and the closed-loop trajectory). A frame without an ego pose
//!   has no head frame for its chunk, like a frame without a tool pose.
//! * **The ego video**, frame `f` = take frame `f` (Ego-Exo4D's frame-aligned videos): an mp4 (frame `f` found
//!   at `f / fps` by lerobot's rule, 1e-4 s; needs the `video` feature) or a folder of `frame_000000.png`, ….
//!   The frames are in the orientation of the calibration after the turn (upright), at any uniform scale of
//!   `image_sizes` (e.g. the 448-px downscaled videos): the camera is fitted to the decoded size.
//! * Optionally the take's **triangulation parquet**, for the wrist depth (below).
//!
//! # What it does
//! 1. Frames with a tool pose and an ego pose form runs of consecutive take frames; a missing frame ends a run
//!    (chunks must not jump), and runs shorter than [`HumanBuildConfig::min_episode_frames`] are dropped. Each
//!    run is an episode.
//! 2. Each frame is undistorted from the Aria fisheye into the **extent-matched pinhole**: the robot camera's
//!    fields of view ([`RobotCamera`]) at the policy's image size (`trihands_geometry::extent`), or the fields of
//!    view [`HumanBuildConfig::human_fov_deg`] when set.
//! 3. **Scale alignment** (paper, "Image-space scale alignment"; cameras.md §5): z_human is the median over the
//!    used frames of the wrist's depth in the ego camera (triangulated wrist, joint 0, when the triangulation
//!    parquet is given; else the tool frame's origin, the middle-finger proximal joint, a few cm from the wrist),
//!    and z_robot = z_human·(H_c/f_c)·(f_s/H_s) along the vertical axis, with the human pinhole (c) and the robot
//!    camera (s). With the default (human pinhole = the robot's fields of view) the factor is 1. Both go into
//!    `meta/trihands.json` → `source.scale_alignment` and the returned report.
//! 4. [`trihands_dataset::trainset::build_human_guarded`] makes the training set (`observation.images.ego`),
//!    stored as PNG image columns or as an mp4 video feature ([`ImageStorage`]).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use nalgebra::Rotation3;
use serde::{Deserialize, Serialize};
use trihands_dataset::lerobot::ImageCell;
use trihands_dataset::trainset::{BuildConfig, HumanEpisode, ReachGuard, build_human_guarded};
use trihands_geometry::calib::fit_to_image_size;
use trihands_geometry::extent::{
    Axis, depth_scale, extent_matched_depth, extent_matched_pinhole, field_of_view, pinhole_for_fov,
};
use trihands_geometry::undistort::{Interpolation, PreparedRemap, RemapTable};
use trihands_geometry::{CameraModel, ImageSize, Pinhole, Pose};
use trihands_triangulation::joints::Hand;

use crate::error::{PipelineError, Result};

/// The training set's image column.
pub const EGO_IMAGE_KEY: &str = "observation.images.ego";

/// Frames decoded from the mp4 at a time (memory: this many source frames).
const DECODE_WINDOW: usize = 64;

/// The camera whose view the human frames are matched to.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum RobotCamera {
    /// A centred pinhole with these full fields of view (degrees).
    FieldOfView {
        /// Across the width.
        horizontal_deg: f64,
        /// Across the height.
        vertical_deg: f64,
    },
    /// A calibrated pinhole (pixels at `width × height`).
    Pinhole {
        /// Focal lengths.
        fx: f64,
        /// Focal lengths.
        fy: f64,
        /// Principal point.
        cx: f64,
        /// Principal point.
        cy: f64,
        /// Image width.
        width: u32,
        /// Image height.
        height: u32,
    },
}

impl RobotCamera {
    /// The camera as a pinhole (a field of view at `size`).
    pub fn pinhole(&self, size: ImageSize) -> Result<Pinhole> {
        Ok(match *self {
            Self::FieldOfView { horizontal_deg, vertical_deg } => {
                pinhole_for_fov(size, horizontal_deg.to_radians(), vertical_deg.to_radians())?
            }
            Self::Pinhole { fx, fy, cx, cy, width, height } => {
                Pinhole::new(fx, fy, cx, cy, ImageSize::new(width, height))?
            }
        })
    }
}

/// How the frames are stored in the training set.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ImageStorage {
    /// PNG bytes in the data parquet (an `image` feature).
    #[default]
    Png,
    /// One mp4 per episode (a `video` feature; needs the `video` feature).
    Video,
}

/// Sampling of the undistortion.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum InterpolationChoice {
    /// OpenCV's fixed-point INTER_LINEAR.
    #[default]
    Opencv,
    /// Float bilinear.
    Bilinear,
    /// Nearest neighbour.
    Nearest,
}

impl From<InterpolationChoice> for Interpolation {
    fn from(c: InterpolationChoice) -> Self {
        match c {
            InterpolationChoice::Opencv => Self::OpenCvLinear,
            InterpolationChoice::Bilinear => Self::Bilinear,
            InterpolationChoice::Nearest => Self::Nearest,
        }
    }
}

/// Which hand's tool frame is the action.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HandChoice {
    /// The right hand.
    #[default]
    Right,
    /// The left hand.
    Left,
}

impl From<HandChoice> for Hand {
    fn from(h: HandChoice) -> Self {
        match h {
            HandChoice::Right => Hand::Right,
            HandChoice::Left => Hand::Left,
        }
    }
}

/// Settings of the build-human stage (every field has a default; `--print-config` writes them).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HumanBuildConfig {
    /// Output image width (the policy's input).
    pub image_width: u32,
    /// Output image height.
    pub image_height: u32,
    /// The robot camera to match (default: the paper's "87°×58°" D435i; cameras.md §5 notes that those are
    /// the depth sensor's fields of view, the colour sensor's being ≈69°×42°).
    pub robot_camera: RobotCamera,
    /// Fields of view (degrees, horizontal and vertical) of the human pinhole when it should differ from the
    /// robot camera's; `None` = the robot's (depth factor 1).
    pub human_fov_deg: Option<[f64; 2]>,
    /// Sampling of the undistortion.
    pub interpolation: InterpolationChoice,
    /// PNG image columns or mp4 video features.
    pub images: ImageStorage,
    /// Which hand's tool poses are used.
    pub hand: HandChoice,
    /// Task text of every episode.
    pub task: String,
    /// Frame rate of the take (Ego-Exo4D's frame-aligned videos: 30).
    pub fps: u32,
    /// Shortest run of usable frames kept as an episode.
    pub min_episode_frames: usize,
    /// Reach guard: tool farther than this from the head (m) is reported.
    pub max_reach_m: f64,
    /// Action space, chunking (its fps is set to `fps`), normalisation.
    pub build: BuildConfig,
}

impl Default for HumanBuildConfig {
    fn default() -> Self {
        Self {
            image_width: 224,
            image_height: 224,
            robot_camera: RobotCamera::FieldOfView { horizontal_deg: 87.0, vertical_deg: 58.0 },
            human_fov_deg: None,
            interpolation: InterpolationChoice::default(),
            images: ImageStorage::default(),
            hand: HandChoice::default(),
            task: "human demonstration".into(),
            fps: 30,
            min_episode_frames: 30,
            max_reach_m: 1.2,
            build: BuildConfig::default(),
        }
    }
}

impl HumanBuildConfig {
    /// Reads a config file, TOML or JSON by extension (a partial file keeps the defaults of what it omits;
    /// unknown fields are refused).
    pub fn load(path: &Path) -> Result<Self> {
        crate::config::load(path)
    }

    fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(PipelineError::InvalidConfig(m));
        if !(1..=8192).contains(&self.image_width) || !(1..=8192).contains(&self.image_height) {
            return bad(format!("image size {}×{} must be 1..=8192", self.image_width, self.image_height));
        }
        if self.images == ImageStorage::Video && (self.image_width % 2 == 1 || self.image_height % 2 == 1) {
            return bad("video storage needs an even image size (yuv420p)".into());
        }
        if self.fps == 0 || self.min_episode_frames == 0 {
            return bad("fps and min_episode_frames must be ≥ 1".into());
        }
        if !(self.max_reach_m.is_finite() && self.max_reach_m > 0.0) {
            return bad(format!("max_reach_m must be > 0, got {}", self.max_reach_m));
        }
        Ok(())
    }
}

/// Where the ego frames come from.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum EgoFrames {
    /// An mp4 (needs the `video` feature).
    Video(PathBuf),
    /// A folder of `frame_000000.png`, … (frame index = take frame).
    Folder(PathBuf),
}

/// The file name of take frame `f` in a frames folder.
pub fn frame_file_name(f: u64) -> String {
    format!("frame_{f:06}.png")
}

/// The stage's inputs.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct HumanInputs {
    /// The MANO fit parquet (tool poses in the ego camera).
    pub poses: PathBuf,
    /// The raw Ego-Exo4D take directory.
    pub take: PathBuf,
    /// The ego video.
    pub ego: EgoFrames,
    /// The take's triangulation parquet (for the wrist depth), optional.
    pub joints: Option<PathBuf>,
}

/// A pinhole's numbers, for reports.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PinholeReport {
    /// Focal length x.
    pub fx: f64,
    /// Focal length y.
    pub fy: f64,
    /// Principal point x.
    pub cx: f64,
    /// Principal point y.
    pub cy: f64,
    /// Width.
    pub width: u32,
    /// Height.
    pub height: u32,
    /// Fields of view (degrees, horizontal and vertical).
    pub fov_deg: [f64; 2],
}

impl From<&Pinhole> for PinholeReport {
    fn from(p: &Pinhole) -> Self {
        let size = p.image_size();
        Self {
            fx: p.fx,
            fy: p.fy,
            cx: p.cx,
            cy: p.cy,
            width: size.width,
            height: size.height,
            fov_deg: [field_of_view(p, Axis::Horizontal).to_degrees(), field_of_view(p, Axis::Vertical).to_degrees()],
        }
    }
}

/// The scale alignment of the take (written to `meta/trihands.json` → `source.scale_alignment`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ScaleAlignment {
    /// Median wrist depth in the ego camera (m).
    pub z_human_m: f64,
    /// The matched robot camera depth (m).
    pub z_robot_m: f64,
    /// z_robot / z_human = (H_c/f_c)·(f_s/H_s), vertical axis.
    pub depth_scale: f64,
    /// `wrist` (triangulated joint 0) or `tool_origin` (no triangulation parquet given).
    pub depth_source: String,
    /// Frames the median is over.
    pub depth_frames: usize,
    /// The human pinhole the frames are undistorted into.
    pub human_pinhole: PinholeReport,
    /// The robot camera.
    pub robot_camera: PinholeReport,
}

/// What the stage did.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HumanStageReport {
    /// Rows of the chosen hand in the fit parquet.
    pub hand_rows: usize,
    /// Of those, frames with a tool pose and an ego pose.
    pub usable_frames: usize,
    /// Episodes written.
    pub episodes: usize,
    /// Frames in them.
    pub episode_frames: usize,
    /// Runs dropped as shorter than `min_episode_frames`, and their frames.
    pub dropped_runs: usize,
    /// Frames in the dropped runs.
    pub dropped_frames: usize,
    /// Training samples written.
    pub samples: usize,
    /// Source frame size (decoded).
    pub source_size: [u32; 2],
    /// `png` or `video`.
    pub images: ImageStorage,
    /// Frames whose tool is out of reach (reported, kept).
    pub implausible_frames: usize,
    /// The scale alignment.
    pub scale_alignment: ScaleAlignment,
}

/// Progress of the stage (frames undistorted so far, of the total).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Progress {
    /// Frames done.
    pub done: usize,
    /// Frames to do.
    pub total: usize,
}

/// Runs the stage and writes the training set to `out` (which must not exist). See the module docs.
pub fn build_human_stage(
    inputs: &HumanInputs,
    config: &HumanBuildConfig,
    out: &Path,
    progress: &mut dyn FnMut(Progress),
) -> Result<HumanStageReport> {
    config.validate()?;
    if config.images == ImageStorage::Video && !trihands_dataset::video::VIDEO_SUPPORTED {
        return Err(PipelineError::InvalidConfig(
            "images = video needs a build with the `video` feature (FFmpeg); use png".into(),
        ));
    }
    let hand: Hand = config.hand.into();

    // Tool poses of the chosen hand, by frame.
    let (rows, frame_name) = trihands_mano::take_fit::read_fit_parquet(&inputs.poses)?;
    if frame_name != "ego_camera" {
        return Err(PipelineError::input(
            &inputs.poses,
            format!("tool poses are in the {frame_name:?} frame; build-human needs `mano fit --frame ego_camera`"),
        ));
    }
    let hand_rows: Vec<_> = rows.iter().filter(|r| r.hand == hand).collect();
    let tools: BTreeMap<u64, Pose> = hand_rows.iter().filter_map(|r| r.tool.map(|t| (r.frame, t))).collect();

    // The ego camera and its pose per frame, by the triangulation's own rules.
    let take = trihands_triangulation::egoexo_raw::read_raw_take(&inputs.take)?;
    let ego = take.ego;
    let ego_model = take.cameras[ego].camera.clone();
    let heads: BTreeMap<u64, Pose> = take
        .frames
        .iter()
        .filter_map(|f| f.world_from_camera.get(ego).copied().flatten().map(|p| (f.frame, p)))
        .collect();

    // Runs of consecutive usable frames.
    let usable: Vec<u64> = tools.keys().copied().filter(|f| heads.contains_key(f)).collect();
    let (kept, dropped) = consecutive_runs(&usable, config.min_episode_frames);
    if kept.is_empty() {
        return Err(PipelineError::input(
            &inputs.poses,
            format!(
                "no run of ≥ {} consecutive frames has a {} tool pose and an ego pose ({} usable frames)",
                config.min_episode_frames,
                hand.name(),
                usable.len()
            ),
        ));
    }

    // The pinholes and the depth alignment.
    let size = ImageSize::new(config.image_width, config.image_height);
    let robot = config.robot_camera.pinhole(size)?;
    let human = match config.human_fov_deg {
        Some([h, v]) => pinhole_for_fov(size, h.to_radians(), v.to_radians())?,
        None => extent_matched_pinhole(&robot, size)?,
    };
    let used: Vec<u64> = kept.iter().flatten().copied().collect();
    let (depths, depth_source) = wrist_depths(inputs, hand, &used, &tools)?;
    let z_human = median(&depths).ok_or_else(|| {
        PipelineError::input(inputs.joints.as_ref().unwrap_or(&inputs.poses), "no frame with a finite wrist depth")
    })?;
    let scale_alignment = ScaleAlignment {
        z_human_m: z_human,
        z_robot_m: extent_matched_depth(z_human, &human, &robot, Axis::Vertical),
        depth_scale: depth_scale(&human, Axis::Vertical, &robot, Axis::Vertical),
        depth_source: depth_source.into(),
        depth_frames: depths.len(),
        human_pinhole: (&human).into(),
        robot_camera: (&robot).into(),
    };

    // Undistorted frames, run by run.
    let total = used.len();
    let mut done = 0;
    progress(Progress { done, total });
    let source = FrameSource::new(&inputs.ego, config.fps);
    let mut remap: Option<(ImageSize, PreparedRemap)> = None;
    let mut episodes = Vec::with_capacity(kept.len());
    for run in &kept {
        let mut images = Vec::with_capacity(run.len());
        for window in run.chunks(DECODE_WINDOW) {
            for (f, frame) in window.iter().zip(source.frames(window)?) {
                let frame_size = ImageSize::new(frame.width(), frame.height());
                if remap.is_none() {
                    // One table for the take: every frame has the size of the first.
                    let camera = fit_to_image_size(&ego_model, frame_size).map_err(|e| {
                        PipelineError::input(source.path(*f), format!("frame {f}: the ego calibration: {e}"))
                    })?;
                    let table = RemapTable::build(&camera, &human, &Rotation3::identity());
                    remap = Some((frame_size, table.prepare(frame_size, config.interpolation.into())));
                }
                let Some((first_size, prepared)) = &remap else { continue };
                if *first_size != frame_size {
                    return Err(PipelineError::input(
                        source.path(*f),
                        format!(
                            "frame {f} is {}×{}, earlier frames {}×{}",
                            frame_size.width, frame_size.height, first_size.width, first_size.height
                        ),
                    ));
                }
                let pinhole = prepared.apply(&frame)?;
                images.push(ImageCell {
                    bytes: trihands_dataset::image::encode_png(&pinhole)?,
                    path: format!("ego_{f:06}.png"),
                });
                done += 1;
                progress(Progress { done, total });
            }
        }
        episodes.push(HumanEpisode {
            task: config.task.clone(),
            camera_from_tool: run.iter().map(|f| tools[f]).collect(),
            world_from_camera: run.iter().map(|f| heads[f]).collect(),
            images: Some(images),
        });
    }

    let mut build = config.build;
    build.chunk.fps = config.fps;
    let source_json = serde_json::json!({
        "stage": "build-human",
        "poses": inputs.poses.display().to_string(),
        "take": inputs.take.display().to_string(),
        "ego": match &inputs.ego { EgoFrames::Video(p) | EgoFrames::Folder(p) => p.display().to_string() },
        "hand": hand.name(),
        "scale_alignment": &scale_alignment,
    });
    let guard = ReachGuard { max_reach_m: config.max_reach_m, refuse: false };
    let (set, reach) = build_human_guarded(&episodes, config.fps, &build, source_json, &guard)?;
    match config.images {
        ImageStorage::Png => set.write(out)?,
        ImageStorage::Video => set.write_with_videos(out, &[EGO_IMAGE_KEY])?,
    }
    let source_size = remap.as_ref().map_or([0, 0], |(s, _)| [s.width, s.height]);
    Ok(HumanStageReport {
        hand_rows: hand_rows.len(),
        usable_frames: usable.len(),
        episodes: set.dataset.episodes.len(),
        episode_frames: total,
        dropped_runs: dropped.len(),
        dropped_frames: dropped.iter().map(Vec::len).sum(),
        samples: set.len(),
        source_size,
        images: config.images,
        implausible_frames: reach.implausible_frames,
        scale_alignment,
    })
}

/// Splits ascending frame numbers into runs of consecutive frames (a missing frame ends a run), and the runs into
/// those of at least `min_len` frames and the shorter ones.
pub fn consecutive_runs(frames: &[u64], min_len: usize) -> (Vec<Vec<u64>>, Vec<Vec<u64>>) {
    let mut runs: Vec<Vec<u64>> = Vec::new();
    for &f in frames {
        match runs.last_mut() {
            Some(run) if run.last().is_some_and(|&l| l + 1 == f) => run.push(f),
            _ => runs.push(vec![f]),
        }
    }
    runs.into_iter().partition(|r| r.len() >= min_len)
}

/// The wrist depths of the used frames: the triangulated wrist (joint 0, ego camera) when the triangulation
/// parquet is given, else the tool frame's origin.
fn wrist_depths(
    inputs: &HumanInputs,
    hand: Hand,
    used: &[u64],
    tools: &BTreeMap<u64, Pose>,
) -> Result<(Vec<f64>, &'static str)> {
    let Some(path) = &inputs.joints else {
        return Ok((used.iter().map(|f| tools[f].translation.vector.z).collect(), "tool_origin"));
    };
    let rows = trihands_triangulation::take_parquet::read_take_parquet(path)?;
    let wrists: BTreeMap<u64, f64> =
        rows.iter().filter(|r| r.hand == hand).filter_map(|r| r.joints_ego[0].map(|p| (r.frame, p.z))).collect();
    Ok((used.iter().filter_map(|f| wrists.get(f).copied()).filter(|z| z.is_finite()).collect(), "wrist"))
}

/// The median (mean of the two middle values for an even count); `None` when empty.
pub fn median(values: &[f64]) -> Option<f64> {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Some(if n % 2 == 1 { v[n / 2] } else { 0.5 * (v[n / 2 - 1] + v[n / 2]) })
}

/// Ego frames by take frame index.
struct FrameSource<'a> {
    ego: &'a EgoFrames,
    fps: u32,
}

impl<'a> FrameSource<'a> {
    fn new(ego: &'a EgoFrames, fps: u32) -> Self {
        Self { ego, fps }
    }

    /// The file that holds frame `f` (for errors).
    fn path(&self, f: u64) -> PathBuf {
        match self.ego {
            EgoFrames::Video(p) => p.clone(),
            EgoFrames::Folder(dir) => dir.join(frame_file_name(f)),
        }
    }

    /// The frames `frames` (ascending take frames).
    fn frames(&self, frames: &[u64]) -> Result<Vec<image::RgbImage>> {
        match self.ego {
            EgoFrames::Folder(_) => frames
                .iter()
                .map(|&f| {
                    let path = self.path(f);
                    trihands_dataset::image::load_image(&path)
                        .map_err(|e| PipelineError::input(&path, format!("frame {f}: {e}")))
                })
                .collect(),
            EgoFrames::Video(path) => {
                let queries: Vec<f64> = frames.iter().map(|&f| f as f64 / f64::from(self.fps)).collect();
                trihands_dataset::video::frames_at(path, &queries, trihands_dataset::video::DEFAULT_TOLERANCE_S)
                    .map_err(|e| {
                        let first = frames.first().copied().unwrap_or(0);
                        let last = frames.last().copied().unwrap_or(0);
                        PipelineError::input(path, format!("frames {first}..={last} at {} fps: {e}", self.fps))
                    })
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_frame_ends_an_episode_and_short_runs_are_dropped() {
        let frames = [0, 1, 2, 3, 5, 6, 9, 10, 11, 12, 13];
        let (kept, dropped) = consecutive_runs(&frames, 3);
        assert_eq!(kept, vec![vec![0, 1, 2, 3], vec![9, 10, 11, 12, 13]]);
        assert_eq!(dropped, vec![vec![5, 6]]);
        assert_eq!(consecutive_runs(&[], 1), (vec![], vec![]));
    }

    #[test]
    fn median_of_odd_and_even_counts() {
        assert_eq!(median(&[3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median(&[4.0, 1.0, 2.0, 3.0]), Some(2.5));
        assert_eq!(median(&[f64::NAN]), None);
    }

    #[test]
    fn config_defaults_round_trip_and_unknown_fields_are_refused() {
        let text = serde_json::to_string(&HumanBuildConfig::default()).unwrap();
        let back: HumanBuildConfig = serde_json::from_str(&text).unwrap();
        assert_eq!(back, HumanBuildConfig::default());
        let partial: HumanBuildConfig = serde_json::from_str(r#"{"image_width": 64, "images": "video"}"#).unwrap();
        assert_eq!((partial.image_width, partial.images, partial.image_height), (64, ImageStorage::Video, 224));
        assert!(serde_json::from_str::<HumanBuildConfig>(r#"{"imagewidth": 64}"#).is_err());
        let odd = HumanBuildConfig { image_width: 63, images: ImageStorage::Video, ..HumanBuildConfig::default() };
        assert!(matches!(odd.validate(), Err(PipelineError::InvalidConfig(_))));
    }

    #[test]
    fn the_default_human_pinhole_has_the_robot_fov_so_the_depth_factor_is_one() {
        let size = ImageSize::new(224, 224);
        let robot = HumanBuildConfig::default().robot_camera.pinhole(size).unwrap();
        let human = extent_matched_pinhole(&robot, size).unwrap();
        assert!((depth_scale(&human, Axis::Vertical, &robot, Axis::Vertical) - 1.0).abs() < 1e-12);
        // A 110° human view against the robot's 58°: tan(55°)/tan(29°) = 2.576 (cameras.md §5).
        let wide = pinhole_for_fov(size, 110f64.to_radians(), 110f64.to_radians()).unwrap();
        assert!((depth_scale(&wide, Axis::Vertical, &robot, Axis::Vertical) - 2.576).abs() < 1e-3);
    }
}
