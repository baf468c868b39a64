//! The synthetic world written in the layouts of real data, so the real-data stages (`trihands triangulate`,
//! `mano fit`, `dataset build-human`, `dataset import-robot --joints-key`) run on it as they run on a real
//! Ego-Exo4D take and a real Piper recording.
//!
//! [`write_real_layout`] writes, under a new directory:
//! ```text
//! human_take/                        a raw Ego-Exo4D take (trihands_triangulation::egoexo_raw)
//!   egoexo_take.json                 name, timesync_start_idx / _end_idx, image_sizes, upright ego
//!   timesync.csv                     aria01_214-1_capture_timestamp_ns (+ one column per exo camera)
//!   trajectory/gopro_calibs.csv      the exo GoPros (KANNALABRANDTK3, static poses, quality 1)
//!   trajectory/closed_loop_trajectory.csv   world_from_device at every frame time
//!   trajectory/online_calibration.jsonl     camera-rgb in the raw (sideways) orientation, with ConfigData
//!   keypoints.jsonl                  the sim's noisy detector keypoints (both hands' labels as detected)
//!   frame_aligned_videos/aria01_214-1.mp4   the upright ego fisheye (or aria01_214-1/frame_000000.png …)
//! robot_joints/                      LeRobot v3.0, joint space: action / observation.state =
//!                                    joint_1.pos … joint_6.pos, gripper.pos; observation.images.head (mp4 or PNG)
//! base_from_camera.json              the head camera in the arm's base frame
//! real_layout.json                   what was written ([`RealLayout`])
//! ```
//!
//! # Conventions
//! * The sim's ego camera (the 1408² Aria RGB Fisheye624 of `trihands_triangulation::synthetic::ego_camera`) is
//!   the **upright** view; the calibration file holds the raw sensor's (three 90° clockwise turns of it, with
//!   `T_Device_Camera` turned alike), which the reader turns once more. `T_Device_Camera` of the upright view is
//!   [`UPRIGHT_DEVICE_FROM_CAMERA`]; `world_from_device = world_from_head · device_from_camera⁻¹`.
//! * Frame f is at device time `t0 + round(f · 10⁹ / fps)` ns; the trajectory has one sample at each frame's
//!   µs time (the reader takes the nearest sample within 1 ms, so that is the frame's pose).
//! * The ego video is rendered at [`RealLayoutConfig::ego_render_scale`] of 1408² (like Ego-Exo4D's downscaled
//!   videos); `image_sizes` stays 1408² (the keypoints' pixels), and the build-human stage fits the camera to
//!   the decoded size.
//! * Written with [`write_real_layout`] into a temporary sibling and renamed: the directory must not exist.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use trihands_dataset::lerobot::{Column, DatasetBuilder, FeatureInfo, ImageCell};
use trihands_geometry::calib::{AriaCameraCalibration, GoProCalibration, TrajectorySample};
use trihands_geometry::{AnyCamera, CameraModel, Pose};
use trihands_mano::ManoModel;
use trihands_triangulation::take::Take;

use crate::error::{Result, SimError};
use crate::human::{EGO_CAMERA_NAME, HumanRigConfig, record_human_demo};
use crate::motion::{MotionStyle, top_down};
use crate::robot::{EpisodeConfig, RigConfig, RobotRig, ScriptedExpert, run_episode};
use crate::task::{EnvSpec, Split, TaskKind, TaskWorld};

/// `T_Device_Camera` of the upright RGB view (an Aria-like offset from the slam-left camera).
pub const UPRIGHT_DEVICE_FROM_CAMERA: ([f64; 3], [f64; 4]) =
    ([-0.0046, -0.0113, -0.0051], [0.9659258, 0.0, 0.0, 0.2588190]);

/// The column of the ego frame times in `timesync.csv`.
pub const EGO_TIME_COLUMN: &str = "aria01_214-1_capture_timestamp_ns";

/// Device time of take frame 0 (ns).
const T0_NS: i64 = 1_000_000_000;

/// Rows of `timesync.csv` before the take (its `timesync_start_idx` is the last of them).
const ROWS_BEFORE: usize = 3;

/// What to write.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RealLayoutConfig {
    /// Human take frames (the demonstration is cut after this many; 30 fps).
    pub human_frames: usize,
    /// The ego video's scale of the 1408² calibration (even sides needed for mp4: 1/16 → 88²).
    pub ego_render_scale: f64,
    /// Robot demonstrations (alternating Pick and Pull).
    pub robot_episodes: usize,
    /// Robot demonstrations are cut after this many frames.
    pub robot_frames: usize,
    /// Ego video and robot head camera as mp4 (`true`, needs the `video` feature) or PNG frames.
    pub video: bool,
    /// Seed of the environments and the detector.
    pub seed: u64,
}

impl Default for RealLayoutConfig {
    fn default() -> Self {
        Self {
            human_frames: 60,
            ego_render_scale: 0.0625,
            robot_episodes: 2,
            robot_frames: 90,
            video: trihands_dataset::video::VIDEO_SUPPORTED,
            seed: 7,
        }
    }
}

/// What [`write_real_layout`] wrote (also `real_layout.json`), paths relative to the directory.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RealLayout {
    /// The raw take directory.
    pub take: PathBuf,
    /// The ego video (mp4) or frames folder.
    pub ego_video: PathBuf,
    /// Whether `ego_video` is an mp4.
    pub ego_is_mp4: bool,
    /// The encoder of the mp4s (`None` for PNG frames).
    pub encoder: Option<String>,
    /// Take frames.
    pub human_frames: usize,
    /// The joint-space robot dataset.
    pub robot: PathBuf,
    /// Its episodes and frames.
    pub robot_episodes: usize,
    /// Frames in all robot episodes.
    pub robot_frames: usize,
    /// The `base_from_camera` file for `import-robot`.
    pub base_from_camera: PathBuf,
    /// Ground truth: the ego camera's `world_from_camera` per take frame (translation, quaternion xyzw).
    pub world_from_head: Vec<([f64; 3], [f64; 4])>,
}

/// Writes the layout (see the module docs) into `dir`, which must not exist.
pub fn write_real_layout(dir: &Path, model: &ManoModel, config: &RealLayoutConfig) -> Result<RealLayout> {
    validate(config)?;
    if dir.exists() {
        return Err(SimError::InvalidConfig(format!("{} exists; the fixture writes a new directory", dir.display())));
    }
    let name = dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "fixture".into());
    let tmp = dir.with_file_name(format!(".{name}.tmp-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    let result = (|| {
        std::fs::create_dir_all(&tmp).map_err(io(&tmp))?;
        let mut layout = write_human_take(&tmp, model, config)?;
        write_robot(&tmp, config, &mut layout)?;
        write_file(&tmp.join("real_layout.json"), &to_json(&layout)?)?;
        std::fs::rename(&tmp, dir).map_err(io(dir))?;
        Ok(layout)
    })();
    if result.is_err() {
        let _ = std::fs::remove_dir_all(&tmp);
    }
    result
}

fn validate(config: &RealLayoutConfig) -> Result<()> {
    let bad = |m: String| Err(SimError::InvalidConfig(m));
    if !(2..=3000).contains(&config.human_frames) || !(1..=3000).contains(&config.robot_frames) {
        return bad("human_frames must be 2..=3000 and robot_frames 1..=3000".into());
    }
    if !(1..=64).contains(&config.robot_episodes) {
        return bad(format!("robot_episodes must be 1..=64, got {}", config.robot_episodes));
    }
    if config.video && !trihands_dataset::video::VIDEO_SUPPORTED {
        return bad("mp4 output needs the `video` feature (FFmpeg); write PNG frames instead".into());
    }
    Ok(())
}

fn io(path: &Path) -> impl Fn(std::io::Error) -> SimError + '_ {
    move |source| SimError::Io { path: path.into(), source }
}

fn write_file(path: &Path, text: &str) -> Result<()> {
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).map_err(io(parent))?;
    }
    std::fs::write(path, text).map_err(io(path))
}

fn to_json<T: Serialize>(value: &T) -> Result<String> {
    serde_json::to_string_pretty(value).map_err(|e| SimError::InvalidConfig(format!("JSON: {e}")))
}

fn pose_parts(p: &Pose) -> ([f64; 3], [f64; 4]) {
    let t = p.translation.vector;
    let q = p.rotation.coords;
    ([t.x, t.y, t.z], [q.x, q.y, q.z, q.w])
}

/// The device time of frame `f` (ns).
pub fn frame_time_ns(f: usize, fps: u32) -> i64 {
    T0_NS + (f as f64 * 1e9 / f64::from(fps)).round() as i64
}

// ---------------------------------------------------------------------------------------------------------
// Calibration file writers (the inverses of trihands_geometry::calib's readers)

/// `gopro_calibs.csv` for `rows` (cameras.md §4.2; a `quality` column when any row has one).
pub fn gopro_calibs_csv(rows: &[GoProCalibration]) -> String {
    let with_quality = rows.iter().any(|r| r.quality.is_some());
    let mut out = trihands_geometry::calib::gopro::REQUIRED_COLUMNS.join(",");
    if with_quality {
        out.push_str(",quality");
    }
    out.push('\n');
    for r in rows {
        let (t, q) = pose_parts(&r.world_from_camera);
        let (fx, fy) = r.camera.focal();
        let (cx, cy) = r.camera.principal_point();
        let k = r.camera.distortion();
        let size = r.camera.image_size();
        let frame = |v: Option<i64>| v.unwrap_or(-1);
        let _ = write!(
            out,
            "{},{},{},{},{},{},{},{},{},{},{},{},{fx},{fy},{cx},{cy},{},{},{},{},{},{}",
            r.cam_uid,
            r.graph_uid,
            t[0],
            t[1],
            t[2],
            q[0],
            q[1],
            q[2],
            q[3],
            size.width,
            size.height,
            trihands_geometry::calib::gopro::GOPRO_MODEL_NAME,
            k[0],
            k[1],
            k[2],
            k[3],
            frame(r.start_frame),
            frame(r.end_frame),
        );
        if with_quality {
            let _ = write!(out, ",{}", r.quality.unwrap_or(-1));
        }
        out.push('\n');
    }
    out
}

/// The JSON object of one Aria camera (`Label`, `Projection`, `T_Device_Camera`, `ConfigData` with the size and
/// validity limits, so they read back as written). Fisheye624 and pinhole (`Linear`) calibrations.
pub fn aria_camera_json(cal: &AriaCameraCalibration) -> Result<serde_json::Value> {
    let size = cal.camera.image_size();
    let (name, params, max_angle, radius) = match &cal.camera {
        AnyCamera::Fisheye624(f) => {
            ("FisheyeRadTanThinPrism", f.params().to_vec(), Some(f.max_solid_angle()), f.valid_radius())
        }
        AnyCamera::Pinhole(p) => ("Linear", vec![p.fx, p.fy, p.cx, p.cy], None, None),
        other => {
            return Err(SimError::InvalidConfig(format!("no Aria JSON writer for a {} camera", other.model_name())));
        }
    };
    let (t, q) = pose_parts(&cal.device_from_camera);
    let mut config = serde_json::json!({ "ImageWidth": size.width, "ImageHeight": size.height });
    if let Some(a) = max_angle {
        config["MaxSolidAngle"] = a.into();
        config["ValidRadius"] = radius.map_or(serde_json::Value::Null, Into::into);
    }
    Ok(serde_json::json!({
        "Label": cal.label,
        "SerialNumber": cal.serial_number,
        "Calibrated": true,
        "Projection": { "Name": name, "Params": params, "Description": "written by trihands-sim" },
        "T_Device_Camera": { "Translation": t, "UnitQuaternion": [q[3], [q[0], q[1], q[2]]] },
        "TimeOffsetSec_Device_Camera": cal.time_offset_secs,
        "ConfigData": config,
    }))
}

/// One line of `online_calibration.jsonl` (no `ImageSizes`: each camera's `ConfigData` gives its size).
pub fn online_calibration_line(
    tracking_timestamp_us: i64,
    utc_timestamp_ns: i64,
    cameras: &[AriaCameraCalibration],
) -> Result<String> {
    let cameras = cameras.iter().map(aria_camera_json).collect::<Result<Vec<_>>>()?;
    let line = serde_json::json!({
        "tracking_timestamp_us": tracking_timestamp_us,
        "utc_timestamp_ns": utc_timestamp_ns,
        "ImuCalibrations": [],
        "CameraCalibrations": cameras,
    });
    Ok(line.to_string())
}

/// `closed_loop_trajectory.csv` for `samples` (velocities 0, gravity (0, 0, −9.81), cameras.md §4.3).
pub fn closed_loop_trajectory_csv(graph_uid: &str, samples: &[TrajectorySample]) -> String {
    let mut out = String::from(
        "graph_uid,tracking_timestamp_us,utc_timestamp_ns,tx_world_device,ty_world_device,tz_world_device,\
         qx_world_device,qy_world_device,qz_world_device,qw_world_device,device_linear_velocity_x_device,\
         device_linear_velocity_y_device,device_linear_velocity_z_device,angular_velocity_x_device,\
         angular_velocity_y_device,angular_velocity_z_device,gravity_x_world,gravity_y_world,gravity_z_world,\
         quality_score\n",
    );
    for s in samples {
        let (t, q) = pose_parts(&s.world_from_device);
        let _ = writeln!(
            out,
            "{graph_uid},{},{},{},{},{},{},{},{},{},0,0,0,0,0,0,0,0,-9.81,{}",
            s.tracking_timestamp_us, s.utc_timestamp_ns, t[0], t[1], t[2], q[0], q[1], q[2], q[3], s.quality_score
        );
    }
    out
}

/// `keypoints.jsonl` lines (`{"frame", "camera", "hand", "keypoints": [[x, y, confidence?] | null ×21]}`) of a take.
pub fn keypoints_jsonl(take: &Take) -> String {
    let mut out = String::new();
    for frame in &take.frames {
        for (hand, per_camera) in ["right", "left"].iter().zip(&frame.hands) {
            let Some(per_camera) = per_camera else { continue };
            for (camera, kps) in take.cameras.iter().zip(per_camera) {
                if kps.iter().all(Option::is_none) {
                    continue;
                }
                let points: Vec<serde_json::Value> = kps
                    .iter()
                    .map(|k| match k {
                        Some(k) => match k.confidence {
                            Some(c) => serde_json::json!([k.pixel.x, k.pixel.y, c]),
                            None => serde_json::json!([k.pixel.x, k.pixel.y]),
                        },
                        None => serde_json::Value::Null,
                    })
                    .collect();
                let line = serde_json::json!({
                    "frame": frame.frame, "camera": camera.name, "hand": hand, "keypoints": points,
                });
                let _ = writeln!(out, "{line}");
            }
        }
    }
    out
}

// ---------------------------------------------------------------------------------------------------------
// The human take

/// The raw calibration of the upright ego camera `upright` at `device_from_upright`: three 90° clockwise turns
/// (the reader's one more turn gives `upright` back).
pub fn raw_ego_calibration(upright: &AnyCamera, device_from_upright: Pose) -> Result<AriaCameraCalibration> {
    let mut cal = AriaCameraCalibration {
        label: "camera-rgb".into(),
        serial_number: "sim-rgb".into(),
        camera: upright.clone(),
        device_from_camera: device_from_upright,
        time_offset_secs: 0.0,
    };
    for _ in 0..3 {
        cal = cal.rotated_cw90()?;
    }
    Ok(cal)
}

fn upright_device_from_camera() -> Pose {
    let (t, [w, x, y, z]) = UPRIGHT_DEVICE_FROM_CAMERA;
    Isometry3::from_parts(
        Translation3::new(t[0], t[1], t[2]),
        UnitQuaternion::new_normalize(nalgebra::Quaternion::new(w, x, y, z)),
    )
}

fn write_human_take(dir: &Path, model: &ManoModel, config: &RealLayoutConfig) -> Result<RealLayout> {
    const FPS: u32 = 30;
    let take_dir = dir.join("human_take");
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let spec = EnvSpec { task: TaskKind::ALL[0], split: Split::Human, seed: config.seed };
    let style = MotionStyle::human_random(&mut rng);
    let start = Pose::from_parts(
        Translation3::new(rng.random_range(0.18..0.24), rng.random_range(-0.08..0.08), rng.random_range(0.12..0.18)),
        top_down(style.tilt_rad),
    );
    let mut world = TaskWorld::new(spec);
    let (mut trajectory, mut scenes) = world.demonstrate(&start, &style, FPS)?;
    let n = config.human_frames.min(trajectory.len());
    trajectory.world_from_tool.truncate(n);
    trajectory.closure.truncate(n);
    trajectory.grasp.truncate(n);
    scenes.truncate(n);
    let rig =
        HumanRigConfig { seed: config.seed, ego_render_scale: config.ego_render_scale, ..HumanRigConfig::default() };
    let demo = record_human_demo(model, &scenes, &trajectory, &rig)?;

    // Cameras.
    let device_from_upright = upright_device_from_camera();
    let raw = raw_ego_calibration(&demo.ego_camera, device_from_upright)?;
    let calib_line = online_calibration_line(frame_time_ns(0, FPS).div_euclid(1000), -1, &[raw])?;
    write_file(&take_dir.join("trajectory/online_calibration.jsonl"), &(calib_line + "\n"))?;
    let mut exo = Vec::new();
    for cam in demo.take.cameras.iter().skip(1) {
        let (AnyCamera::KannalaBrandt(kb), Some(pose)) = (&cam.camera, cam.world_from_camera) else {
            return Err(SimError::InvalidConfig(format!("exo camera {} is not a static KB4 camera", cam.name)));
        };
        exo.push(GoProCalibration {
            cam_uid: cam.name.clone(),
            graph_uid: "sim-graph".into(),
            world_from_camera: pose,
            camera: kb.clone(),
            start_frame: None,
            end_frame: None,
            quality: Some(1),
        });
    }
    write_file(&take_dir.join("trajectory/gopro_calibs.csv"), &gopro_calibs_csv(&exo))?;

    // Times and head poses.
    let camera_from_device = device_from_upright.inverse();
    let samples: Vec<TrajectorySample> = demo
        .world_from_head
        .iter()
        .enumerate()
        .map(|(f, head)| TrajectorySample {
            tracking_timestamp_us: frame_time_ns(f, FPS).div_euclid(1000),
            utc_timestamp_ns: -1,
            world_from_device: head * camera_from_device,
            quality_score: 1.0,
        })
        .collect();
    write_file(
        &take_dir.join("trajectory/closed_loop_trajectory.csv"),
        &closed_loop_trajectory_csv("sim-graph", &samples),
    )?;
    let mut timesync = String::from(EGO_TIME_COLUMN);
    for e in &exo {
        let _ = write!(timesync, ",{}_capture_timestamp_ns", e.cam_uid);
    }
    timesync.push('\n');
    // Rows before the take, the take's frames, one row after (both bounds exclusive).
    for row in 0..ROWS_BEFORE + n + 1 {
        let t = frame_time_ns(0, FPS) + (row as i64 - ROWS_BEFORE as i64) * (1e9 / f64::from(FPS)).round() as i64;
        let t = if (ROWS_BEFORE..ROWS_BEFORE + n).contains(&row) { frame_time_ns(row - ROWS_BEFORE, FPS) } else { t };
        timesync.push_str(&t.to_string());
        for _ in &exo {
            let _ = write!(timesync, ",{t}");
        }
        timesync.push('\n');
    }
    write_file(&take_dir.join("timesync.csv"), &timesync)?;
    write_file(&take_dir.join("keypoints.jsonl"), &keypoints_jsonl(&demo.take))?;
    let ego_size = demo.ego_camera.image_size();
    let mut image_sizes = BTreeMap::new();
    image_sizes.insert(EGO_CAMERA_NAME.to_string(), [ego_size.width, ego_size.height]);
    for e in &exo {
        let s = e.camera.image_size();
        image_sizes.insert(e.cam_uid.clone(), [s.width, s.height]);
    }
    let spec_json = serde_json::json!({
        "name": format!("sim_take_{}", config.seed),
        "ego": EGO_CAMERA_NAME,
        "timesync": "timesync.csv",
        "timesync_start_idx": ROWS_BEFORE - 1,
        "timesync_end_idx": ROWS_BEFORE + n,
        "image_sizes": image_sizes,
        "ego_orientation": "upright",
    });
    write_file(&take_dir.join(trihands_triangulation::egoexo_raw::RAW_TAKE_FILE), &to_json(&spec_json)?)?;

    // The ego video.
    let (ego_video, encoder) = if config.video {
        let rel = PathBuf::from("human_take/frame_aligned_videos/aria01_214-1.mp4");
        let path = dir.join(&rel);
        std::fs::create_dir_all(path.parent().unwrap_or(dir)).map_err(io(dir))?;
        let encoded = trihands_dataset::video_write::encode_mp4(&demo.ego_images, FPS, &path)?;
        (rel, Some(encoded.encoder))
    } else {
        let rel = PathBuf::from("human_take/frame_aligned_videos/aria01_214-1");
        for (f, image) in demo.ego_images.iter().enumerate() {
            let path = dir.join(&rel).join(format!("frame_{f:06}.png"));
            std::fs::create_dir_all(path.parent().unwrap_or(dir)).map_err(io(dir))?;
            std::fs::write(&path, trihands_dataset::image::encode_png(image)?).map_err(io(&path))?;
        }
        (rel, None)
    };
    Ok(RealLayout {
        take: "human_take".into(),
        ego_video,
        ego_is_mp4: config.video,
        encoder,
        human_frames: n,
        robot: PathBuf::new(),
        robot_episodes: 0,
        robot_frames: 0,
        base_from_camera: PathBuf::new(),
        world_from_head: demo.world_from_head.iter().map(pose_parts).collect(),
    })
}

// ---------------------------------------------------------------------------------------------------------
// The joint-space robot dataset

/// The head camera's image feature key.
pub const ROBOT_HEAD_KEY: &str = "observation.images.head";

fn write_robot(dir: &Path, config: &RealLayoutConfig, layout: &mut RealLayout) -> Result<()> {
    let rig = RobotRig::new(&RigConfig::default())?;
    // Only the first `robot_frames` steps are kept, so only those are run.
    let episode_config = EpisodeConfig {
        max_steps: config.robot_frames,
        execute_steps: 1,
        record: true,
        stop_on_success: false,
        max_refusals: 0,
        stream: None,
    };
    let names: Vec<String> = (1..=6).map(|i| format!("joint_{i}.pos")).chain(["gripper.pos".to_string()]).collect();
    let sample_size = rig.ego.image_size();
    let head = FeatureInfo {
        dtype: "image".into(),
        shape: vec![sample_size.height as usize, sample_size.width as usize, 3],
        names: serde_json::json!(["height", "width", "channels"]),
        info: None,
    };
    let features = vec![
        ("action".to_string(), FeatureInfo::float32(&names)),
        ("observation.state".to_string(), FeatureInfo::float32(&names)),
        (ROBOT_HEAD_KEY.to_string(), head),
    ];
    let mut builder = DatasetBuilder::new(30, Some("piper"), features)?;
    let mut frames_total = 0;
    for e in 0..config.robot_episodes {
        let task = TaskKind::ALL[e % TaskKind::ALL.len()];
        let spec = EnvSpec { task, split: Split::Train, seed: config.seed + e as u64 };
        let mut expert = ScriptedExpert::new(MotionStyle::robot_expert(), 30);
        let outcome = run_episode(&rig, spec, &mut expert, &episode_config)?;
        let frames = &outcome.frames[..outcome.frames.len().min(config.robot_frames)];
        if frames.is_empty() {
            return Err(SimError::InvalidConfig(format!("robot episode {e} recorded no frames")));
        }
        let row = |q: &[f64; 6], g: f64| q.iter().map(|&v| v as f32).chain([g as f32]).collect::<Vec<f32>>();
        let action = frames.iter().flat_map(|f| row(&f.action_joints, f.action_gripper_m)).collect();
        let state = frames.iter().flat_map(|f| row(&f.observation.joints, f.observation.gripper_m)).collect();
        let images = frames
            .iter()
            .enumerate()
            .map(|(t, f)| {
                Ok(ImageCell {
                    bytes: trihands_dataset::image::encode_png(&f.observation.ego)?,
                    path: format!("head_{t:06}.png"),
                })
            })
            .collect::<Result<Vec<_>>>()?;
        let cols = BTreeMap::from([
            ("action".to_string(), Column::F32 { dim: 7, values: action }),
            ("observation.state".to_string(), Column::F32 { dim: 7, values: state }),
            (ROBOT_HEAD_KEY.to_string(), Column::Image(images)),
        ]);
        builder.add_episode(task.instruction(), frames.len(), cols)?;
        frames_total += frames.len();
    }
    let ds = builder.finish();
    let keys: &[&str] = if config.video { &[ROBOT_HEAD_KEY] } else { &[] };
    trihands_dataset::video_write::write_v30_with_videos(&ds, &dir.join("robot_joints"), &[], keys)?;
    let (t, q) = pose_parts(&rig.world_from_ego);
    let base_from_camera = serde_json::json!({ "translation": t, "rotation_xyzw": q });
    write_file(&dir.join("base_from_camera.json"), &to_json(&base_from_camera)?)?;
    layout.robot = "robot_joints".into();
    layout.robot_episodes = config.robot_episodes;
    layout.robot_frames = frames_total;
    layout.base_from_camera = "base_from_camera.json".into();
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;
    use trihands_geometry::calib::ClosedLoopTrajectory;
    use trihands_geometry::calib::aria::read_online_calibrations;
    use trihands_geometry::calib::gopro::read_gopro_calibs;
    use trihands_triangulation::synthetic::{ego_camera, exo_camera};

    fn pose(seed: u64) -> Pose {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let axis = Vector3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
        Isometry3::from_parts(
            Translation3::new(rng.random_range(-2.0..2.0), rng.random_range(-2.0..2.0), rng.random_range(0.0..2.0)),
            UnitQuaternion::from_scaled_axis(axis * 1.3),
        )
    }

    fn close(a: &Pose, b: &Pose) -> bool {
        (a.translation.vector - b.translation.vector).norm() < 1e-12 && a.rotation.angle_to(&b.rotation) < 1e-9
    }

    #[test]
    fn gopro_rows_round_trip_through_the_reader() {
        let AnyCamera::KannalaBrandt(kb) = exo_camera().unwrap() else { panic!("model") };
        let rows: Vec<GoProCalibration> = (0..3)
            .map(|i| GoProCalibration {
                cam_uid: format!("cam{:02}", i + 1),
                graph_uid: "g".into(),
                world_from_camera: pose(i),
                camera: kb.clone(),
                start_frame: (i == 1).then_some(5),
                end_frame: (i == 1).then_some(9),
                quality: Some(if i == 2 { 0 } else { 1 }),
            })
            .collect();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("gopro_calibs.csv");
        std::fs::write(&path, gopro_calibs_csv(&rows)).unwrap();
        let back = read_gopro_calibs(&path).unwrap();
        assert_eq!(back.len(), 3);
        for (a, b) in rows.iter().zip(&back) {
            assert_eq!(
                (&a.cam_uid, a.start_frame, a.end_frame, a.quality),
                (&b.cam_uid, b.start_frame, b.end_frame, b.quality)
            );
            assert_eq!(a.camera, b.camera);
            assert!(close(&a.world_from_camera, &b.world_from_camera));
        }
    }

    #[test]
    fn the_raw_ego_calibration_reads_back_and_turns_upright_into_the_sim_camera() {
        let upright = ego_camera().unwrap();
        let raw = raw_ego_calibration(&upright, upright_device_from_camera()).unwrap();
        assert_ne!(raw.camera, upright, "the file holds the sideways view");
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("online_calibration.jsonl");
        std::fs::write(&path, online_calibration_line(123, -1, std::slice::from_ref(&raw)).unwrap() + "\n").unwrap();
        let lines = read_online_calibrations(&path).unwrap();
        let read = lines[0].camera("camera-rgb").unwrap();
        assert_eq!(lines[0].tracking_timestamp_us, 123);
        assert!(close(&read.device_from_camera, &raw.device_from_camera));
        let turned = read.rotated_cw90().unwrap();
        let (AnyCamera::Fisheye624(a), AnyCamera::Fisheye624(b)) = (&turned.camera, &upright) else { panic!("model") };
        assert_eq!(a.image_size(), b.image_size());
        assert!(
            a.params().iter().zip(b.params()).all(|(x, y)| (x - y).abs() < 1e-9),
            "{:?} vs {:?}",
            a.params(),
            b.params()
        );
        assert_eq!((a.max_solid_angle(), a.valid_radius()), (b.max_solid_angle(), b.valid_radius()));
        assert!(close(&turned.device_from_camera, &upright_device_from_camera()));
    }

    #[test]
    fn trajectory_rows_round_trip_through_the_reader() {
        let samples: Vec<TrajectorySample> = (0..5)
            .map(|i| TrajectorySample {
                tracking_timestamp_us: 1000 + 33_333 * i as i64,
                utc_timestamp_ns: -1,
                world_from_device: pose(10 + i),
                quality_score: 0.5,
            })
            .collect();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("closed_loop_trajectory.csv");
        std::fs::write(&path, closed_loop_trajectory_csv("g", &samples)).unwrap();
        let back = ClosedLoopTrajectory::read(&path).unwrap();
        assert_eq!(back.len(), 5);
        for (a, b) in samples.iter().zip(back.samples()) {
            assert_eq!(
                (a.tracking_timestamp_us, a.utc_timestamp_ns, a.quality_score),
                (b.tracking_timestamp_us, b.utc_timestamp_ns, b.quality_score)
            );
            assert!(close(&a.world_from_device, &b.world_from_device));
        }
    }
}
