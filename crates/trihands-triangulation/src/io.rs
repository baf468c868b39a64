//! Reading takes and writing per-take outputs.
//!
//! # Inputs
//!
//! **trihands take directory** (any 2-D detector's output can be converted to it):
//! * `take.json`: `{"name": "…", "ego": "aria01", "cameras": [{"name": "aria01", "camera": {AnyCamera},
//!   "world_from_camera": null | {"translation": [x, y, z], "rotation_xyzw": [qx, qy, qz, qw]}}, …]}`.
//!   `camera` is `trihands_geometry::AnyCamera` JSON (`{"model": "kannala_brandt", "fx": …}`); the keypoints are
//!   raw pixels of that model. `world_from_camera` is the static camera → world pose (exo cameras).
//! * `poses.jsonl` (needed when a camera, typically the ego camera, has no static pose): one line per frame and
//!   camera, `{"frame": 12, "camera": "aria01", "world_from_camera": {…}}` (`camera` defaults to the ego camera).
//! * `keypoints.jsonl`: one line per frame, camera and hand, `{"frame": 12, "camera": "cam01", "hand": "right",
//!   "keypoints": [[u, v, confidence] | [u, v] | null, … 21 entries in Ego-Exo4D order]}`. A hand with no line
//!   in any camera for a frame is "not annotated" there; a camera with no line for a hand saw nothing.
//!   Other fields of a line are ignored. `trihands detect` (`trihands_pipeline::detect`) adds three:
//!   `"score"` (the detector's score, also each keypoint's confidence), `"box"` (`[x0, y0, x1, y1]`, image
//!   pixels) and `"mano_init"` (`{"global_orient": [3], "hand_pose": [45], "betas": [10]}`: the estimator's
//!   MANO parameters, axis-angle, in this camera's frame, un-mirrored for left hands).
//!
//! **Ego-Exo4D ego-pose hand annotations** (cameras.md §4.5): `…/hand/annotation/<take_uid>.json` (or
//! `…/automatic/…`), with the camera poses in `…/camera_pose/<take_uid>.json` found next to the `hand`
//! directory. The 2-D annotations are on *undistorted* frames, so each camera is the pinhole of the camera-pose
//! file (`camera_intrinsics`, world → camera `camera_extrinsics`, static or per frame). Image sizes: 512×512
//! for the Aria camera (the f = 150 benchmark view); for the exo cameras the file gives none, so
//! W = 2(cx + 0.5), H = 2(cy + 0.5) (the principal point is taken as the image centre) — this only sets the
//! threshold τ = 0.01·max(W, H). The ego camera is the one whose name starts with `aria`.
//!
//! **Raw Ego-Exo4D take** (a directory with `egoexo_take.json`): calibration files plus a detector's keypoints;
//! see [`crate::egoexo_raw`].
//!
//! A **manifest** is a text file with one take path (either kind, relative to the manifest) per line; `#`
//! starts a comment.
//!
//! # Outputs (per take, in the output directory; written atomically, temp file then rename)
//! * `<take>.parquet`: one row per frame and hand (see [`parquet_bytes`] for the columns).
//! * `<take>.summary.json`: the [`TakeSummary`](crate::pipeline::TakeSummary), written last. A take is done
//!   (re-runs skip it) only when its summary parses, its parquet exists and the parquet's row count is the
//!   summary's `hand_frames_in` ([`take_is_complete`]); otherwise it is triangulated again.
//!
//! Outputs are replaced only where they are regular files: a symlink, directory or special file at an output
//! path is refused ([`TriangulationError::UnsafeOutput`]).

use std::collections::{BTreeMap, BTreeSet};
use std::fs;
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_array::{
    ArrayRef, FixedSizeListArray, Float64Array, RecordBatch, StringArray, UInt8Array, UInt32Array, UInt64Array,
};
use arrow_schema::{DataType, Field, Schema};
use nalgebra::{Isometry3, Matrix3, Translation3, UnitQuaternion, Vector2, Vector3};
use serde::{Deserialize, Serialize};
use serde_json::Value;
use trihands_geometry::{AnyCamera, ImageSize, Pinhole, Pose};

use crate::error::{Result, TriangulationError};
use crate::joints::{Hand, NUM_JOINTS, parse_joint_key};
use crate::pipeline::TakeResult;
use crate::select::HandOutcome;
use crate::take::{CameraHandKeypoints, Keypoint, Take, TakeCamera, TakeFrame};
use trihands_geometry::output::unsafe_output_reason;

/// A pose in the trihands JSON formats: camera → world, quaternion in x, y, z, w order (Hamilton).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PoseRecord {
    /// Translation (metres).
    pub translation: [f64; 3],
    /// Unit quaternion `[qx, qy, qz, qw]`.
    pub rotation_xyzw: [f64; 4],
}

impl PoseRecord {
    /// The pose, or a message if the quaternion is not unit length (tolerance 1e-3) or values are not finite.
    pub fn to_pose(&self) -> std::result::Result<Pose, String> {
        let [x, y, z, w] = self.rotation_xyzw;
        let norm = (x * x + y * y + z * z + w * w).sqrt();
        if !(norm - 1.0).abs().lt(&1e-3) || !self.translation.iter().all(|v| v.is_finite()) {
            return Err(format!("invalid pose (quaternion norm {norm}, translation {:?})", self.translation));
        }
        let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z));
        Ok(Isometry3::from_parts(Translation3::from(Vector3::from(self.translation)), q))
    }

    /// The record of a pose.
    pub fn from_pose(p: &Pose) -> Self {
        let q = p.rotation.quaternion();
        Self { translation: p.translation.vector.into(), rotation_xyzw: [q.i, q.j, q.k, q.w] }
    }
}

#[derive(Deserialize, Serialize)]
struct TakeJsonCamera {
    name: String,
    camera: AnyCamera,
    #[serde(default)]
    world_from_camera: Option<PoseRecord>,
}

#[derive(Deserialize, Serialize)]
struct TakeJson {
    name: String,
    ego: String,
    cameras: Vec<TakeJsonCamera>,
}

#[derive(Deserialize, Serialize)]
struct PoseLine {
    frame: u64,
    #[serde(default)]
    camera: Option<String>,
    world_from_camera: PoseRecord,
}

#[derive(Deserialize, Serialize)]
struct KeypointLine {
    frame: u64,
    camera: String,
    hand: String,
    keypoints: Vec<Option<Vec<f64>>>,
}

fn read_text(path: &Path) -> Result<String> {
    fs::read_to_string(path).map_err(|e| TriangulationError::io(path, e))
}

fn for_each_line(path: &Path, mut f: impl FnMut(usize, &str) -> Result<()>) -> Result<()> {
    let file = fs::File::open(path).map_err(|e| TriangulationError::io(path, e))?;
    for (i, line) in BufReader::new(file).lines().enumerate() {
        let line = line.map_err(|e| TriangulationError::io(path, e))?;
        if line.trim().is_empty() {
            continue;
        }
        f(i + 1, &line)?;
    }
    Ok(())
}

/// Whether `dir` is a trihands take directory (has `take.json`).
pub fn is_trihands_take(dir: &Path) -> bool {
    dir.join("take.json").is_file()
}

/// The cameras of a trihands take directory: its `take.json` alone (no keypoints needed, e.g. before a
/// detector has run).
#[derive(Clone, Debug)]
pub struct TakeCameras {
    /// The take's name.
    pub name: String,
    /// The ego camera's index in `cameras`.
    pub ego: usize,
    /// The cameras, in `take.json` order.
    pub cameras: Vec<TakeCamera>,
}

/// Reads `take.json` of a trihands take directory (see the module docs).
pub fn read_take_cameras(dir: &Path) -> Result<TakeCameras> {
    let take_path = dir.join("take.json");
    let tj: TakeJson = serde_json::from_str(&read_text(&take_path)?)
        .map_err(|e| TriangulationError::parse(&take_path, format!("line {}", e.line()), e))?;
    let mut cameras = Vec::with_capacity(tj.cameras.len());
    for (i, c) in tj.cameras.into_iter().enumerate() {
        let world_from_camera = c
            .world_from_camera
            .map(|p| p.to_pose().map_err(|m| TriangulationError::parse(&take_path, format!("cameras[{i}]"), m)))
            .transpose()?;
        cameras.push(TakeCamera { name: c.name, camera: c.camera, world_from_camera });
    }
    let ego = cameras
        .iter()
        .position(|c| c.name == tj.ego)
        .ok_or_else(|| TriangulationError::MissingCalibration { path: take_path.clone(), camera: tj.ego.clone() })?;
    Ok(TakeCameras { name: tj.name, ego, cameras })
}

/// Reads a trihands take directory (see the module docs).
pub fn read_trihands_take(dir: &Path) -> Result<Take> {
    let TakeCameras { name, ego, cameras } = read_take_cameras(dir)?;
    let ego_name = cameras[ego].name.clone();
    let index_of = |name: &str| cameras.iter().position(|c| c.name == name);
    let n = cameras.len();

    let kp_path = dir.join("keypoints.jsonl");
    let frames = read_keypoint_lines(&kp_path, &index_of, n, &[])?;

    // Per-frame poses.
    let mut poses: BTreeMap<u64, Vec<Option<Pose>>> = BTreeMap::new();
    let pose_path = dir.join("poses.jsonl");
    if pose_path.is_file() {
        for_each_line(&pose_path, |line_no, line| {
            let rec: PoseLine = serde_json::from_str(line)
                .map_err(|e| TriangulationError::parse(&pose_path, format!("line {line_no}"), e))?;
            let name = rec.camera.clone().unwrap_or_else(|| ego_name.clone());
            let c = index_of(&name).ok_or_else(|| TriangulationError::UnknownCamera {
                path: pose_path.clone(),
                record: format!("line {line_no}"),
                camera: name.clone(),
            })?;
            let pose = rec
                .world_from_camera
                .to_pose()
                .map_err(|m| TriangulationError::parse(&pose_path, format!("line {line_no}"), m))?;
            let v = poses.entry(rec.frame).or_insert_with(|| vec![None; n]);
            if let Some(slot) = v.get_mut(c) {
                *slot = Some(pose);
            }
            Ok(())
        })?;
    }
    // Every camera without a static pose needs a pose at every frame that has keypoints.
    for (c, cam) in cameras.iter().enumerate() {
        if cam.world_from_camera.is_some() {
            continue;
        }
        let with_pose =
            frames.keys().filter(|f| poses.get(f).is_some_and(|v| v.get(c).is_some_and(|p| p.is_some()))).count();
        if with_pose != frames.len() {
            return Err(TriangulationError::FrameCountMismatch {
                path: pose_path.clone(),
                what: format!("poses of camera {:?} vs frames of keypoints.jsonl", cam.name),
                expected: frames.len(),
                found: with_pose,
            });
        }
    }
    let frames = frames
        .into_iter()
        .map(|(frame, hands)| TakeFrame { frame, world_from_camera: poses.remove(&frame).unwrap_or_default(), hands })
        .collect();
    Ok(Take { name, cameras, ego, frames })
}

/// Per frame, per hand, per camera keypoints.
pub(crate) type FrameKeypoints = BTreeMap<u64, [Option<Vec<CameraHandKeypoints>>; 2]>;

/// Reads a trihands `keypoints.jsonl` (see the module docs) for a rig of `n` cameras named by `index_of`;
/// lines of the `ignored` cameras (known, but left out of the rig) are skipped.
pub(crate) fn read_keypoint_lines(
    kp_path: &Path,
    index_of: &dyn Fn(&str) -> Option<usize>,
    n: usize,
    ignored: &[String],
) -> Result<FrameKeypoints> {
    let kp_path = kp_path.to_path_buf();
    let mut frames: FrameKeypoints = BTreeMap::new();
    for_each_line(&kp_path, |line_no, line| {
        let rec: KeypointLine = serde_json::from_str(line)
            .map_err(|e| TriangulationError::parse(&kp_path, format!("line {line_no}"), e))?;
        if ignored.contains(&rec.camera) {
            return Ok(());
        }
        let Some(c) = index_of(&rec.camera) else {
            return Err(TriangulationError::UnknownCamera {
                path: kp_path.clone(),
                record: format!("line {line_no}"),
                camera: rec.camera,
            });
        };
        let hand = Hand::parse(&rec.hand).ok_or_else(|| {
            TriangulationError::parse(&kp_path, format!("line {line_no}"), format!("unknown hand {:?}", rec.hand))
        })?;
        if rec.keypoints.len() != NUM_JOINTS {
            return Err(TriangulationError::parse(
                &kp_path,
                format!("line {line_no}"),
                format!("{} keypoints, expected {NUM_JOINTS}", rec.keypoints.len()),
            ));
        }
        let mut kps: CameraHandKeypoints = [None; NUM_JOINTS];
        for (j, k) in rec.keypoints.iter().enumerate() {
            kps[j] = match k.as_deref() {
                None => None,
                Some([u, v]) => Some(Keypoint { pixel: Vector2::new(*u, *v), confidence: None }),
                Some([u, v, c]) => Some(Keypoint { pixel: Vector2::new(*u, *v), confidence: Some(*c) }),
                Some(other) => {
                    return Err(TriangulationError::parse(
                        &kp_path,
                        format!("line {line_no}"),
                        format!("keypoint {j} has {} values, expected 2 or 3", other.len()),
                    ));
                }
            };
        }
        let entry = frames.entry(rec.frame).or_default();
        let per_cam = entry[hand.index()].get_or_insert_with(|| vec![[None; NUM_JOINTS]; n]);
        if let Some(slot) = per_cam.get_mut(c) {
            *slot = kps;
        }
        Ok(())
    })?;
    Ok(frames)
}

/// Writes a take as a trihands take directory (inverse of [`read_trihands_take`]); used to convert other sources
/// and by tests. Files are written atomically.
pub fn write_trihands_take(take: &Take, dir: &Path) -> Result<()> {
    fs::create_dir_all(dir).map_err(|e| TriangulationError::io(dir, e))?;
    let ego = take.cameras.get(take.ego).map(|c| c.name.clone()).unwrap_or_default();
    let tj = TakeJson {
        name: take.name.clone(),
        ego,
        cameras: take
            .cameras
            .iter()
            .map(|c| TakeJsonCamera {
                name: c.name.clone(),
                camera: c.camera.clone(),
                world_from_camera: c.world_from_camera.as_ref().map(PoseRecord::from_pose),
            })
            .collect(),
    };
    let json = serde_json::to_vec_pretty(&tj).map_err(|e| TriangulationError::parse(dir.join("take.json"), "-", e))?;
    write_atomic(&dir.join("take.json"), &json)?;
    let mut poses = Vec::new();
    let mut kps = Vec::new();
    for f in &take.frames {
        for (c, p) in f.world_from_camera.iter().enumerate() {
            if let (Some(p), Some(cam)) = (p, take.cameras.get(c)) {
                let line = PoseLine {
                    frame: f.frame,
                    camera: Some(cam.name.clone()),
                    world_from_camera: PoseRecord::from_pose(p),
                };
                poses.extend(serde_json::to_vec(&line).unwrap_or_default());
                poses.push(b'\n');
            }
        }
        for hand in Hand::BOTH {
            let Some(per_cam) = &f.hands[hand.index()] else { continue };
            for (c, k) in per_cam.iter().enumerate() {
                let Some(cam) = take.cameras.get(c) else { continue };
                if k.iter().all(|k| k.is_none()) {
                    continue;
                }
                let keypoints = k
                    .iter()
                    .map(|k| {
                        k.map(|k| match k.confidence {
                            Some(c) => vec![k.pixel.x, k.pixel.y, c],
                            None => vec![k.pixel.x, k.pixel.y],
                        })
                    })
                    .collect();
                let line =
                    KeypointLine { frame: f.frame, camera: cam.name.clone(), hand: hand.name().into(), keypoints };
                kps.extend(serde_json::to_vec(&line).unwrap_or_default());
                kps.push(b'\n');
            }
        }
    }
    write_atomic(&dir.join("poses.jsonl"), &poses)?;
    write_atomic(&dir.join("keypoints.jsonl"), &kps)
}

fn json_f64(v: &Value) -> Option<f64> {
    v.as_f64()
}

fn matrix(v: &Value, rows: usize, cols: usize) -> Option<Vec<f64>> {
    let r = v.as_array()?;
    if r.len() != rows {
        return None;
    }
    let mut out = Vec::with_capacity(rows * cols);
    for row in r {
        let row = row.as_array()?;
        if row.len() != cols {
            return None;
        }
        for x in row {
            out.push(json_f64(x)?);
        }
    }
    Some(out)
}

fn pinhole_from_k(k: &[f64], is_aria: bool) -> Option<AnyCamera> {
    let (fx, cx, fy, cy) = (k[0], k[2], k[4], k[5]);
    let size = if is_aria {
        ImageSize::new(512, 512)
    } else {
        ImageSize::new((2.0 * (cx + 0.5)).round().max(1.0) as u32, (2.0 * (cy + 0.5)).round().max(1.0) as u32)
    };
    Pinhole::new(fx, fy, cx, cy, size).ok().map(AnyCamera::from)
}

fn world_from_extrinsics(e: &[f64]) -> Option<Pose> {
    let r = Matrix3::new(e[0], e[1], e[2], e[4], e[5], e[6], e[8], e[9], e[10]);
    let t = Vector3::new(e[3], e[7], e[11]);
    let camera_from_world = trihands_geometry::transform::pose_from_rt(&r, &t).ok()?;
    Some(camera_from_world.inverse())
}

/// Reads an Ego-Exo4D hand annotation file and its camera-pose file (see the module docs).
pub fn read_egoexo_hand_annotation(annotation: &Path, camera_pose: &Path) -> Result<Take> {
    let ann: Value = serde_json::from_str(&read_text(annotation)?)
        .map_err(|e| TriangulationError::parse(annotation, format!("line {}", e.line()), e))?;
    let poses: Value = serde_json::from_str(&read_text(camera_pose)?)
        .map_err(|e| TriangulationError::parse(camera_pose, format!("line {}", e.line()), e))?;
    let ann = ann
        .as_object()
        .ok_or_else(|| TriangulationError::parse(annotation, "top level", "expected an object keyed by frame"))?;
    let poses =
        poses.as_object().ok_or_else(|| TriangulationError::parse(camera_pose, "top level", "expected an object"))?;
    // Layout A (egopose loader): {cam: {camera_intrinsics, camera_extrinsics: {frame: 3×4} | 3×4}};
    // layout B (docs): {frame: {cam: {camera_intrinsics, camera_extrinsics: 3×4}}}.
    let per_frame_layout = poses.keys().any(|k| k.parse::<u64>().is_ok());
    let mut intrinsics: BTreeMap<String, AnyCamera> = BTreeMap::new();
    let mut static_pose: BTreeMap<String, Pose> = BTreeMap::new();
    let mut frame_pose: BTreeMap<(u64, String), Pose> = BTreeMap::new();
    let mut add_cam = |cam: &str, entry: &Value, frame: Option<u64>, record: &str| -> Result<()> {
        let is_aria = cam.starts_with("aria");
        if let Some(k) = entry.get("camera_intrinsics") {
            let k = matrix(k, 3, 3)
                .ok_or_else(|| TriangulationError::parse(camera_pose, record, "camera_intrinsics is not 3×3"))?;
            let cam_model = pinhole_from_k(&k, is_aria)
                .ok_or_else(|| TriangulationError::parse(camera_pose, record, "invalid camera_intrinsics"))?;
            intrinsics.entry(cam.to_string()).or_insert(cam_model);
        }
        let Some(ext) = entry.get("camera_extrinsics") else { return Ok(()) };
        let parse_ext = |v: &Value, rec: &str| -> Result<Pose> {
            matrix(v, 3, 4)
                .and_then(|e| world_from_extrinsics(&e))
                .ok_or_else(|| TriangulationError::parse(camera_pose, rec, "camera_extrinsics is not a 3×4 [R|t]"))
        };
        if let Some(map) = ext.as_object() {
            for (f, v) in map {
                let f: u64 = f.parse().map_err(|_| {
                    TriangulationError::parse(camera_pose, format!("{record}.{f}"), "frame key is not a number")
                })?;
                frame_pose.insert((f, cam.to_string()), parse_ext(v, &format!("{record}.{f}"))?);
            }
        } else {
            let p = parse_ext(ext, record)?;
            match frame {
                Some(f) => {
                    frame_pose.insert((f, cam.to_string()), p);
                }
                None => {
                    static_pose.insert(cam.to_string(), p);
                }
            }
        }
        Ok(())
    };
    if per_frame_layout {
        for (f, cams) in poses {
            let Ok(frame) = f.parse::<u64>() else { continue };
            let Some(cams) = cams.as_object() else { continue };
            for (cam, entry) in cams {
                if entry.get("camera_extrinsics").is_some() || entry.get("camera_intrinsics").is_some() {
                    add_cam(cam, entry, Some(frame), &format!("{f}.{cam}"))?;
                }
            }
        }
    } else {
        for (cam, entry) in poses {
            if entry.get("camera_extrinsics").is_some() || entry.get("camera_intrinsics").is_some() {
                add_cam(cam, entry, None, cam)?;
            }
        }
    }
    let names: Vec<String> = intrinsics.keys().cloned().collect();
    let ego_name = names.iter().find(|n| n.starts_with("aria")).cloned().ok_or_else(|| {
        TriangulationError::MissingCalibration { path: camera_pose.to_path_buf(), camera: "aria*".into() }
    })?;
    // Ego first, then the exo cameras in name order.
    let mut ordered = vec![ego_name.clone()];
    ordered.extend(names.iter().filter(|n| **n != ego_name).cloned());
    let cameras: Vec<TakeCamera> = ordered
        .iter()
        .filter_map(|n| {
            intrinsics.get(n).map(|c| TakeCamera {
                name: n.clone(),
                camera: c.clone(),
                world_from_camera: static_pose.get(n).copied(),
            })
        })
        .collect();
    let resolve = |key: &str| -> Option<usize> {
        ordered.iter().position(|n| n == key).or_else(|| key.starts_with("aria").then_some(0))
    };
    let mut frames: Vec<TakeFrame> = Vec::new();
    let mut keys: Vec<(u64, &String)> = Vec::with_capacity(ann.len());
    for k in ann.keys() {
        let f = k.parse::<u64>().map_err(|_| TriangulationError::parse(annotation, k, "frame key is not a number"))?;
        keys.push((f, k));
    }
    keys.sort();
    let n = cameras.len();
    for (frame, key) in keys {
        let record = ann.get(key).and_then(|v| v.as_array()).and_then(|a| a.first());
        let Some(record) = record else {
            return Err(TriangulationError::parse(annotation, key, "expected a non-empty list of annotation records"));
        };
        let mut hands: [Option<Vec<CameraHandKeypoints>>; 2] = [None, None];
        if let Some(a2d) = record.get("annotation2D").and_then(|v| v.as_object()) {
            for (cam, joints) in a2d {
                let c = resolve(cam).ok_or_else(|| TriangulationError::UnknownCamera {
                    path: annotation.to_path_buf(),
                    record: format!("frame {key}"),
                    camera: cam.clone(),
                })?;
                let Some(joints) = joints.as_object() else { continue };
                for (jk, v) in joints {
                    let Some((hand, j)) = parse_joint_key(jk) else { continue };
                    let (Some(x), Some(y)) = (v.get("x").and_then(json_f64), v.get("y").and_then(json_f64)) else {
                        return Err(TriangulationError::parse(
                            annotation,
                            format!("frame {key}.{cam}.{jk}"),
                            "missing x/y",
                        ));
                    };
                    let per_cam = hands[hand.index()].get_or_insert_with(|| vec![[None; NUM_JOINTS]; n]);
                    if let Some(slot) = per_cam.get_mut(c).and_then(|s| s.get_mut(j)) {
                        *slot = Some(Keypoint { pixel: Vector2::new(x, y), confidence: None });
                    }
                }
            }
        }
        let mut world_from_camera = vec![None; n];
        for (c, name) in ordered.iter().enumerate() {
            world_from_camera[c] = frame_pose.get(&(frame, name.clone())).copied();
        }
        frames.push(TakeFrame { frame, world_from_camera, hands });
    }
    let name = annotation.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "take".into());
    Ok(Take { name, cameras, ego: 0, frames })
}

/// The camera-pose file of an Ego-Exo4D hand annotation path: `<split>/hand/<kind>/<uid>.json` →
/// `<split>/camera_pose/<uid>.json`.
pub fn egoexo_camera_pose_path(annotation: &Path) -> Option<PathBuf> {
    let file = annotation.file_name()?;
    let split = annotation.parent()?.parent()?.parent()?;
    Some(split.join("camera_pose").join(file))
}

/// Reads a take from a path: a trihands take directory, a raw Ego-Exo4D take directory
/// ([`crate::egoexo_raw`]), or an Ego-Exo4D hand annotation JSON.
pub fn read_take(path: &Path) -> Result<Take> {
    if path.is_dir() {
        if is_trihands_take(path) {
            return read_trihands_take(path);
        }
        if crate::egoexo_raw::is_raw_take(path) {
            return crate::egoexo_raw::read_raw_take(path);
        }
        return Err(TriangulationError::InvalidInput(format!(
            "{}: not a take directory (no take.json or {})",
            path.display(),
            crate::egoexo_raw::RAW_TAKE_FILE
        )));
    }
    let pose = egoexo_camera_pose_path(path).ok_or_else(|| {
        TriangulationError::InvalidInput(format!(
            "{}: cannot locate the camera_pose file of this annotation",
            path.display()
        ))
    })?;
    read_egoexo_hand_annotation(path, &pose)
}

/// Expands an input path into take paths: a manifest (a file that is not JSON) lists one take per line.
pub fn expand_inputs(path: &Path) -> Result<Vec<PathBuf>> {
    let is_manifest = path.is_file() && path.extension().is_none_or(|e| e != "json");
    if !is_manifest {
        return Ok(vec![path.to_path_buf()]);
    }
    let base = path.parent().unwrap_or(Path::new("."));
    let mut out = Vec::new();
    for line in read_text(path)?.lines() {
        let line = line.split('#').next().unwrap_or("").trim();
        if !line.is_empty() {
            out.push(base.join(line));
        }
    }
    Ok(out)
}

fn check_output_file(path: &Path) -> Result<()> {
    match unsafe_output_reason(path).map_err(|e| TriangulationError::io(path, e))? {
        Some(reason) => Err(TriangulationError::UnsafeOutput { path: path.to_path_buf(), reason: reason.into() }),
        None => Ok(()),
    }
}

/// Writes bytes to `path` atomically: a temporary file in the same directory, then a rename. A `path` that
/// exists and is not a regular file (a symlink, directory, device …) is refused with
/// [`TriangulationError::UnsafeOutput`]; the temporary file is removed on every error.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomic_with(path, bytes, &|| {})
}

/// [`write_atomic`] with a hook between writing the temporary file and the rename (for tests).
fn write_atomic_with(path: &Path, bytes: &[u8], before_rename: &dyn Fn()) -> Result<()> {
    static COUNTER: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    check_output_file(path)?;
    let dir = path.parent().unwrap_or(Path::new("."));
    let name = path.file_name().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let n = COUNTER.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let tmp = dir.join(format!(".{name}.tmp-{}-{n}", std::process::id()));
    let mut f =
        fs::OpenOptions::new().write(true).create_new(true).open(&tmp).map_err(|e| TriangulationError::io(&tmp, e))?;
    let result = (|| {
        f.write_all(bytes).and_then(|_| f.sync_all()).map_err(|e| TriangulationError::io(&tmp, e))?;
        drop(f);
        before_rename();
        check_output_file(path)?;
        fs::rename(&tmp, path).map_err(|e| TriangulationError::io(path, e))
    })();
    if result.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    result
}

fn flat_joints(j: &[Option<Vector3<f64>>; NUM_JOINTS], out: &mut Vec<f64>) {
    for p in j {
        match p {
            Some(p) => out.extend_from_slice(&[p.x, p.y, p.z]),
            None => out.extend_from_slice(&[f64::NAN; 3]),
        }
    }
}

fn fixed_list(values: Vec<f64>, size: usize) -> Result<ArrayRef, arrow_schema::ArrowError> {
    let field = Arc::new(Field::new("item", DataType::Float64, true));
    Ok(Arc::new(FixedSizeListArray::try_new(field, size as i32, Arc::new(Float64Array::from(values)), None)?))
}

/// Parquet bytes of a take result. Columns (one row per frame and hand, frame-major, right first):
/// `frame` u64, `hand` ("right"/"left"), `status` ("triangulated", "interpolated" or the drop reason),
/// `num_cameras` u8, `subset` (camera names joined by `+`), `subset_mask` u32 (bit i = camera i),
/// `joints_world` and `joints_ego` fixed-size lists of 63 f64 (x, y, z per joint, metres, NaN = missing),
/// `joint_mask` and `interpolated_mask` u32 (bit j = joint j present / filled by interpolation),
/// `inlier_joints` u8, `reprojection_px` fixed-size list of one f64 per camera (mean error of the output
/// joints, NaN outside the subset), `huber_cost_dlt` and `huber_cost_refined` f64.
pub fn parquet_bytes(result: &TakeResult) -> Result<Vec<u8>, String> {
    let n_cams = result.camera_names.len().max(1);
    let rows = &result.rows;
    let mut frame = Vec::with_capacity(rows.len());
    let mut hand = Vec::with_capacity(rows.len());
    let mut status = Vec::with_capacity(rows.len());
    let mut num_cameras = Vec::with_capacity(rows.len());
    let mut subset = Vec::with_capacity(rows.len());
    let mut subset_mask = Vec::with_capacity(rows.len());
    let (mut world, mut ego) = (Vec::new(), Vec::new());
    let (mut joint_mask, mut interp_mask, mut inliers) = (Vec::new(), Vec::new(), Vec::new());
    let (mut reproj, mut cost_dlt, mut cost_ref) = (Vec::new(), Vec::new(), Vec::new());
    for r in rows {
        frame.push(r.frame);
        hand.push(r.hand.name());
        let est = r.estimate();
        status.push(match &r.outcome {
            HandOutcome::Estimated(_) => "triangulated",
            HandOutcome::Dropped(_) if r.is_interpolated() => "interpolated",
            HandOutcome::Dropped(d) => d.name(),
        });
        let mask = est.map_or(0, |e| e.subset);
        subset_mask.push(mask);
        num_cameras.push(mask.count_ones() as u8);
        subset.push(
            result
                .camera_names
                .iter()
                .enumerate()
                .filter(|(i, _)| mask & (1 << i) != 0)
                .map(|(_, n)| n.as_str())
                .collect::<Vec<_>>()
                .join("+"),
        );
        flat_joints(&r.joints_world, &mut world);
        flat_joints(&r.joints_ego, &mut ego);
        joint_mask.push(r.joints_world.iter().enumerate().fold(0u32, |m, (j, p)| m | (u32::from(p.is_some()) << j)));
        interp_mask.push(r.interpolated.iter().enumerate().fold(0u32, |m, (j, b)| m | (u32::from(*b) << j)));
        inliers.push(est.map_or(0, |e| e.inlier_joints as u8));
        for c in 0..n_cams {
            reproj.push(est.and_then(|e| e.reprojection_px.get(c).copied()).unwrap_or(f64::NAN));
        }
        cost_dlt.push(est.map_or(f64::NAN, |e| e.dlt_cost));
        cost_ref.push(est.map_or(f64::NAN, |e| e.refined_cost));
    }
    let list = |n: usize| DataType::FixedSizeList(Arc::new(Field::new("item", DataType::Float64, true)), n as i32);
    let schema = Arc::new(Schema::new(vec![
        Field::new("frame", DataType::UInt64, false),
        Field::new("hand", DataType::Utf8, false),
        Field::new("status", DataType::Utf8, false),
        Field::new("num_cameras", DataType::UInt8, false),
        Field::new("subset", DataType::Utf8, false),
        Field::new("subset_mask", DataType::UInt32, false),
        Field::new("joints_world", list(3 * NUM_JOINTS), false),
        Field::new("joints_ego", list(3 * NUM_JOINTS), false),
        Field::new("joint_mask", DataType::UInt32, false),
        Field::new("interpolated_mask", DataType::UInt32, false),
        Field::new("inlier_joints", DataType::UInt8, false),
        Field::new("reprojection_px", list(n_cams), false),
        Field::new("huber_cost_dlt", DataType::Float64, false),
        Field::new("huber_cost_refined", DataType::Float64, false),
    ]));
    let e = |e: arrow_schema::ArrowError| e.to_string();
    let columns: Vec<ArrayRef> = vec![
        Arc::new(UInt64Array::from(frame)),
        Arc::new(StringArray::from(hand)),
        Arc::new(StringArray::from(status)),
        Arc::new(UInt8Array::from(num_cameras)),
        Arc::new(StringArray::from(subset)),
        Arc::new(UInt32Array::from(subset_mask)),
        fixed_list(world, 3 * NUM_JOINTS).map_err(e)?,
        fixed_list(ego, 3 * NUM_JOINTS).map_err(e)?,
        Arc::new(UInt32Array::from(joint_mask)),
        Arc::new(UInt32Array::from(interp_mask)),
        Arc::new(UInt8Array::from(inliers)),
        fixed_list(reproj, n_cams).map_err(e)?,
        Arc::new(Float64Array::from(cost_dlt)),
        Arc::new(Float64Array::from(cost_ref)),
    ];
    let batch = RecordBatch::try_new(schema.clone(), columns).map_err(e)?;
    let props = parquet::file::properties::WriterProperties::builder()
        .set_compression(parquet::basic::Compression::SNAPPY)
        .build();
    let mut buf = Vec::new();
    let mut w = parquet::arrow::ArrowWriter::try_new(&mut buf, schema, Some(props)).map_err(|e| e.to_string())?;
    w.write(&batch).map_err(|e| e.to_string())?;
    w.close().map_err(|e| e.to_string())?;
    Ok(buf)
}

/// Writes `<out>/<take>.parquet` and then `<out>/<take>.summary.json`, both atomically.
pub fn write_take_outputs(result: &TakeResult, out_dir: &Path) -> Result<()> {
    fs::create_dir_all(out_dir).map_err(|e| TriangulationError::io(out_dir, e))?;
    let name = &result.summary.take;
    let pq = parquet_path(out_dir, name);
    let bytes = parquet_bytes(result).map_err(|message| TriangulationError::Parquet { path: pq.clone(), message })?;
    write_atomic(&pq, &bytes)?;
    let sp = summary_path(out_dir, name);
    let json = serde_json::to_vec_pretty(&result.summary).map_err(|e| TriangulationError::parse(&sp, "-", e))?;
    write_atomic(&sp, &json)
}

/// The summary file of a take (written last; see [`take_is_complete`] for what marks a take as done).
pub fn summary_path(out_dir: &Path, take_name: &str) -> PathBuf {
    out_dir.join(format!("{take_name}.summary.json"))
}

/// The parquet file of a take.
pub fn parquet_path(out_dir: &Path, take_name: &str) -> PathBuf {
    out_dir.join(format!("{take_name}.parquet"))
}

/// Why the outputs of `take_name` in `out_dir` do not make a finished take, or `Ok(())` when they do: the
/// summary parses, the parquet file exists, and its row count is the summary's `hand_frames_in` (one row per
/// frame and hand).
pub fn take_is_complete(out_dir: &Path, take_name: &str) -> std::result::Result<(), String> {
    use parquet::file::reader::{FileReader, SerializedFileReader};
    let sp = summary_path(out_dir, take_name);
    let text = fs::read_to_string(&sp).map_err(|e| format!("{}: {e}", sp.display()))?;
    // Read as plain JSON: a summary's float fields may hold null (NaN written by serde_json).
    let summary: Value = serde_json::from_str(&text).map_err(|e| format!("{}: {e}", sp.display()))?;
    let expected = summary
        .get("hand_frames_in")
        .and_then(Value::as_u64)
        .ok_or_else(|| format!("{}: no hand_frames_in count", sp.display()))?;
    let pq = parquet_path(out_dir, take_name);
    let file = fs::File::open(&pq).map_err(|e| format!("{}: {e}", pq.display()))?;
    let reader = SerializedFileReader::new(file).map_err(|e| format!("{}: {e}", pq.display()))?;
    let rows = reader.metadata().file_metadata().num_rows();
    if u64::try_from(rows).ok() != Some(expected) {
        return Err(format!("{}: {rows} rows but {} says {expected} hand-frames", pq.display(), sp.display()));
    }
    Ok(())
}

/// The names of the takes whose outputs in `out_dir` are complete (see [`take_is_complete`]).
pub fn done_takes(out_dir: &Path) -> BTreeSet<String> {
    let Ok(rd) = fs::read_dir(out_dir) else { return BTreeSet::new() };
    rd.filter_map(|e| e.ok())
        .filter_map(|e| e.file_name().to_str().and_then(|n| n.strip_suffix(".summary.json")).map(str::to_string))
        .filter(|n| take_is_complete(out_dir, n).is_ok())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn leftovers(dir: &Path) -> Vec<String> {
        fs::read_dir(dir)
            .expect("read dir")
            .filter_map(|e| e.ok())
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| n.contains(".tmp-"))
            .collect()
    }

    #[test]
    fn write_atomic_replaces_regular_files_only() {
        let dir = tempfile::tempdir().expect("tmp");
        let p = dir.path().join("a.json");
        write_atomic(&p, b"one").expect("write");
        write_atomic(&p, b"two").expect("overwrite");
        assert_eq!(fs::read(&p).expect("read"), b"two");
        let sub = dir.path().join("sub.json");
        fs::create_dir(&sub).expect("mkdir");
        let err = write_atomic(&sub, b"x").expect_err("a directory is refused");
        assert!(matches!(err, TriangulationError::UnsafeOutput { .. }), "{err}");
        assert!(leftovers(dir.path()).is_empty());
    }

    #[cfg(unix)]
    #[test]
    fn write_atomic_refuses_symlinks_and_devices() {
        let dir = tempfile::tempdir().expect("tmp");
        let target = dir.path().join("precious.txt");
        fs::write(&target, b"keep me").expect("write");
        let link = dir.path().join("out.parquet");
        std::os::unix::fs::symlink(&target, &link).expect("symlink");
        let err = write_atomic(&link, b"new").expect_err("a symlink is refused");
        assert!(matches!(&err, TriangulationError::UnsafeOutput { path, .. } if path == &link), "{err}");
        assert!(err.to_string().contains("symbolic link"), "{err}");
        assert!(fs::symlink_metadata(&link).expect("link").file_type().is_symlink());
        assert_eq!(fs::read(&target).expect("read"), b"keep me");
        let err = write_atomic(Path::new("/dev/null"), b"x").expect_err("a device is refused");
        assert!(err.to_string().contains("not a regular file"), "{err}");
        assert!(leftovers(dir.path()).is_empty());
    }

    #[test]
    fn write_atomic_removes_its_temporary_file_on_error() {
        let dir = tempfile::tempdir().expect("tmp");
        let out = dir.path().join("out.json");
        let err = write_atomic_with(&out, b"x", &|| fs::create_dir(&out).expect("mkdir"))
            .expect_err("the target turned into a directory before the rename");
        assert!(matches!(err, TriangulationError::UnsafeOutput { .. }), "{err}");
        assert_eq!(leftovers(dir.path()), Vec::<String>::new());
    }
}
