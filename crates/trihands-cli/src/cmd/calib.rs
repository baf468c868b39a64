//! `trihands calib show <file>`: prints the cameras of a calibration file (Ego-Exo4D `gopro_calibs.csv`, Aria
//! `online_calibration.jsonl`, an Aria device calibration JSON) or a summary of an MPS
//! `closed_loop_trajectory.csv`. The kind is detected from the file (see
//! `trihands_geometry::calib::detect_kind`). `--json` prints one JSON document instead of text.

use std::path::PathBuf;

use anyhow::Context;
use serde_json::{Value, json};
use trihands_geometry::calib::{
    CalibrationFile, ClosedLoopTrajectory, NamedCamera, central_field_of_view, read_calibration_file,
};
use trihands_geometry::rotation::quat_to_wxyz;
use trihands_geometry::{AnyCamera, CameraModel, Pose};

/// Arguments of `trihands calib`.
#[derive(clap::Args, Debug)]
pub struct CalibArgs {
    /// What to do.
    #[command(subcommand)]
    pub command: CalibCommand,
}

/// Subcommands of `trihands calib`.
#[derive(clap::Subcommand, Debug)]
pub enum CalibCommand {
    /// Print every camera of a calibration file: model, image size, intrinsics, field of view, pose.
    Show(ShowArgs),
}

/// Arguments of `trihands calib show`.
#[derive(clap::Args, Debug)]
pub struct ShowArgs {
    /// gopro_calibs.csv, online_calibration.jsonl, an Aria device calibration JSON or closed_loop_trajectory.csv.
    pub file: PathBuf,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

/// Runs `trihands calib`.
pub fn run(args: &CalibArgs) -> anyhow::Result<()> {
    match &args.command {
        CalibCommand::Show(show) => run_show(show),
    }
}

fn run_show(args: &ShowArgs) -> anyhow::Result<()> {
    let file = read_calibration_file(&args.file).with_context(|| format!("reading {}", args.file.display()))?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&file_json(&args.file, &file))?);
    } else {
        print!("{}", file_text(&args.file, &file));
    }
    Ok(())
}

fn file_json(path: &std::path::Path, file: &CalibrationFile) -> Value {
    let mut doc = json!({
        "file": path.display().to_string(),
        "kind": file.kind().name(),
        "description": file.kind().description(),
    });
    match file {
        CalibrationFile::Trajectory(traj) => doc["trajectory"] = trajectory_json(traj),
        _ => {
            let extras = camera_extras(file);
            doc["cameras"] = file
                .cameras()
                .iter()
                .zip(extras)
                .map(|(cam, extra)| {
                    let mut v = camera_json(cam);
                    if let (Value::Object(obj), Value::Object(more)) = (&mut v, extra) {
                        obj.extend(more);
                    }
                    v
                })
                .collect();
            if let CalibrationFile::AriaOnline(records) = file {
                doc["records"] = json!(records.len());
                doc["tracking_timestamps_us"] = records.iter().map(|r| json!(r.tracking_timestamp_us)).collect();
            }
        }
    }
    doc
}

/// Per-camera fields that only some file kinds have.
fn camera_extras(file: &CalibrationFile) -> Vec<Value> {
    match file {
        CalibrationFile::GoPro(rows) => rows
            .iter()
            .map(|g| {
                json!({"graph_uid": g.graph_uid, "quality": g.quality, "start_frame": g.start_frame, "end_frame": g.end_frame})
            })
            .collect(),
        CalibrationFile::AriaOnline(records) => records.first().map(|r| aria_extras(&r.cameras)).unwrap_or_default(),
        CalibrationFile::AriaDevice(cams) => aria_extras(cams),
        CalibrationFile::Trajectory(_) => Vec::new(),
    }
}

fn aria_extras(cams: &[trihands_geometry::calib::AriaCameraCalibration]) -> Vec<Value> {
    cams.iter().map(|c| json!({"serial_number": c.serial_number, "time_offset_secs": c.time_offset_secs})).collect()
}

fn degrees(angle: Option<f64>) -> Value {
    angle.map_or(Value::Null, |a| json!(a.to_degrees()))
}

fn pose_json(name: &str, pose: &Pose) -> Value {
    let t = pose.translation.vector;
    json!({"name": name, "translation": [t.x, t.y, t.z], "quaternion_wxyz": quat_to_wxyz(&pose.rotation)})
}

fn camera_json(cam: &NamedCamera) -> Value {
    let size = cam.camera.image_size();
    let (h, v) = central_field_of_view(&cam.camera);
    json!({
        "label": cam.label,
        "model": cam.camera.model_name(),
        "width": size.width,
        "height": size.height,
        "intrinsics": serde_json::to_value(&cam.camera).unwrap_or(Value::Null),
        "fov_deg": {"horizontal": degrees(h), "vertical": degrees(v)},
        "max_valid_angle_deg": cam.camera.max_valid_angle().to_degrees(),
        "pose": pose_json(cam.pose_name, &cam.pose),
    })
}

fn trajectory_json(traj: &ClosedLoopTrajectory) -> Value {
    let samples = traj.samples();
    let quality: Vec<f64> = samples.iter().map(|s| s.quality_score).collect();
    json!({
        "samples": samples.len(),
        "first_tracking_timestamp_us": samples.first().map(|s| s.tracking_timestamp_us),
        "last_tracking_timestamp_us": samples.last().map(|s| s.tracking_timestamp_us),
        "duration_s": duration_s(traj),
        "rate_hz": rate_hz(traj),
        "quality_score_min": quality.iter().copied().reduce(f64::min),
        "quality_score_mean": (!quality.is_empty()).then(|| quality.iter().sum::<f64>() / quality.len() as f64),
        "first_pose": samples.first().map(|s| pose_json("world_from_device", &s.world_from_device)),
        "last_pose": samples.last().map(|s| pose_json("world_from_device", &s.world_from_device)),
    })
}

fn duration_s(traj: &ClosedLoopTrajectory) -> Option<f64> {
    traj.time_range_us().map(|(a, b)| (b - a) as f64 * 1e-6)
}

fn rate_hz(traj: &ClosedLoopTrajectory) -> Option<f64> {
    duration_s(traj).filter(|&d| d > 0.0).map(|d| (traj.len() - 1) as f64 / d)
}

fn file_text(path: &std::path::Path, file: &CalibrationFile) -> String {
    let mut out = format!("{}: {}\n", path.display(), file.kind().description());
    match file {
        CalibrationFile::Trajectory(traj) => {
            out += &format!("  {} samples", traj.len());
            if let (Some((a, b)), Some(d)) = (traj.time_range_us(), duration_s(traj)) {
                out += &format!(", tracking time {a}..{b} µs ({d:.3} s");
                if let Some(r) = rate_hz(traj) {
                    out += &format!(", {r:.1} Hz");
                }
                out += ")";
            }
            out += "\n";
            let samples = traj.samples();
            if let (Some(first), Some(last)) = (samples.first(), samples.last()) {
                let min = samples.iter().map(|s| s.quality_score).fold(f64::INFINITY, f64::min);
                out += &format!("  quality_score min {min:.3}\n");
                out += &format!("  first {}\n", pose_text("world_from_device", &first.world_from_device));
                out += &format!("  last  {}\n", pose_text("world_from_device", &last.world_from_device));
            }
        }
        _ => {
            if let CalibrationFile::AriaOnline(records) = file {
                out += &format!("  {} online calibrations; cameras of the first:\n", records.len());
            }
            let cams = file.cameras();
            let extras = camera_extras(file);
            for (cam, extra) in cams.iter().zip(extras) {
                out += &camera_text(cam, &extra);
            }
        }
    }
    out
}

fn camera_text(cam: &NamedCamera, extra: &Value) -> String {
    let size = cam.camera.image_size();
    let (h, v) = central_field_of_view(&cam.camera);
    let deg = |a: Option<f64>| a.map_or_else(|| "n/a".to_owned(), |a| format!("{:.1}°", a.to_degrees()));
    let mut out = format!("{}  {}  {}x{}\n", cam.label, cam.camera.model_name(), size.width, size.height);
    out += &format!("    intrinsics  {}\n", intrinsics_text(&cam.camera));
    out += &format!(
        "    field of view  {} x {} (centre row x column), valid up to {:.1}° off axis\n",
        deg(h),
        deg(v),
        cam.camera.max_valid_angle().to_degrees()
    );
    out += &format!("    {}\n", pose_text(cam.pose_name, &cam.pose));
    if let Value::Object(fields) = extra {
        let parts: Vec<String> = fields.iter().map(|(k, v)| format!("{k} {v}")).collect();
        out += &format!("    {}\n", parts.join(", "));
    }
    out
}

fn intrinsics_text(camera: &AnyCamera) -> String {
    match camera {
        AnyCamera::Pinhole(p) => format!("fx {:.3} fy {:.3} cx {:.3} cy {:.3}", p.fx, p.fy, p.cx, p.cy),
        AnyCamera::KannalaBrandt(k) => {
            let ((fx, fy), (cx, cy), d) = (k.focal(), k.principal_point(), k.distortion());
            format!("fx {fx:.3} fy {fy:.3} cx {cx:.3} cy {cy:.3} k {d:?}")
        }
        AnyCamera::Fisheye624(f) => {
            let p = f.params();
            let radius = f.valid_radius().map_or_else(|| "none".to_owned(), |r| format!("{r:.1} px"));
            format!(
                "f {:.3} cx {:.3} cy {:.3} k {:?} p {:?} s {:?} (max angle {:.3} rad, valid radius {radius})",
                p[0],
                p[1],
                p[2],
                &p[3..9],
                &p[9..11],
                &p[11..15],
                f.max_solid_angle()
            )
        }
        other => serde_json::to_string(other).unwrap_or_else(|_| other.model_name().to_owned()),
    }
}

fn pose_text(name: &str, pose: &Pose) -> String {
    let t = pose.translation.vector;
    let [w, x, y, z] = quat_to_wxyz(&pose.rotation);
    format!("{name}  t [{:.6}, {:.6}, {:.6}] m  q(wxyz) [{w:.6}, {x:.6}, {y:.6}, {z:.6}]", t.x, t.y, t.z)
}
