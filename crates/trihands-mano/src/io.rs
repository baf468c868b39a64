//! Per-frame 21-keypoint files read by `trihands mano fit`, and atomic JSON output.
//!
//! Two simple formats for one hand per file (a triangulated take's parquet, both hands, is read through
//! [`crate::take_fit`]), metres, camera or world frame (whatever frame the fit should live in):
//!
//! * **JSON**: `{"order": "ego_exo4d" | "mano", "frames": [[[x, y, z] | null, … 21], …]}`. `order` is
//!   optional (default Ego-Exo4D); `null` marks a missing keypoint.
//! * **CSV**: a header line, then one line per frame: `frame, x0, y0, z0, …, x20, y20, z20` (64 columns) in
//!   Ego-Exo4D order; an empty, `nan` or non-finite value marks the keypoint missing.

use std::path::Path;

use nalgebra::Vector3;

use crate::error::{ManoError, Result};
use crate::ik::IkTarget;
use crate::keypoints::{KeypointOrder, NUM_KEYPOINTS};

/// Keypoints of one frame, `None` = missing, in the file's order.
pub type FramePoints = [Option<Vector3<f64>>; NUM_KEYPOINTS];

#[derive(serde::Deserialize)]
struct JsonFile {
    #[serde(default = "default_order")]
    order: KeypointOrder,
    frames: Vec<Vec<Option<[f64; 3]>>>,
}

fn default_order() -> KeypointOrder {
    KeypointOrder::EgoExo4d
}

/// Reads a keypoint file (`.json` or `.csv`, by extension) into IK targets ("MANO + tips" order).
pub fn read_keypoints(path: &Path) -> Result<Vec<IkTarget>> {
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase();
    let text = std::fs::read_to_string(path).map_err(|source| ManoError::Io { path: path.to_path_buf(), source })?;
    let err = |record: usize, reason: String| ManoError::KeypointFile { path: path.to_path_buf(), record, reason };
    let (frames, order) = match ext.as_str() {
        "json" => {
            let f: JsonFile = serde_json::from_str(&text).map_err(|e| err(0, e.to_string()))?;
            let mut frames = Vec::with_capacity(f.frames.len());
            for (i, fr) in f.frames.iter().enumerate() {
                if fr.len() != NUM_KEYPOINTS {
                    return Err(err(i + 1, format!("{} keypoints, expected 21", fr.len())));
                }
                let pts: FramePoints = std::array::from_fn(|k| fr[k].map(Vector3::from));
                frames.push(pts);
            }
            (frames, f.order)
        }
        "csv" => {
            let mut rdr = csv::ReaderBuilder::new().has_headers(true).trim(csv::Trim::All).from_reader(text.as_bytes());
            let mut frames = Vec::new();
            for (i, rec) in rdr.records().enumerate() {
                let rec = rec.map_err(|e| err(i + 1, e.to_string()))?;
                if rec.len() != 1 + 3 * NUM_KEYPOINTS {
                    return Err(err(i + 1, format!("{} columns, expected 64", rec.len())));
                }
                let mut vals = [f64::NAN; 3 * NUM_KEYPOINTS];
                for (k, v) in vals.iter_mut().enumerate() {
                    let s = rec.get(k + 1).unwrap_or("");
                    if !s.is_empty() {
                        *v = s.parse().map_err(|_| err(i + 1, format!("column {}: `{s}` is not a number", k + 2)))?;
                    }
                }
                let pts: FramePoints = std::array::from_fn(|k| {
                    let p = Vector3::new(vals[3 * k], vals[3 * k + 1], vals[3 * k + 2]);
                    p.iter().all(|x| x.is_finite()).then_some(p)
                });
                frames.push(pts);
            }
            (frames, KeypointOrder::EgoExo4d)
        }
        _ => return Err(err(0, "expected a .json or .csv keypoint file".into())),
    };
    if frames.is_empty() {
        return Err(err(0, "no frames".into()));
    }
    Ok(frames.iter().map(|f| IkTarget::from_points(f, order)).collect())
}

/// Writes a serialisable value as pretty JSON atomically (temporary file in the same folder, then rename).
pub fn write_json_atomic<T: serde::Serialize>(path: &Path, value: &T) -> Result<()> {
    let io_err = |source| ManoError::Io { path: path.to_path_buf(), source };
    let dir = path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("out");
    let tmp = dir.join(format!(".{name}.tmp{}", std::process::id()));
    let text = serde_json::to_vec_pretty(value).map_err(|e| io_err(std::io::Error::other(e)))?;
    std::fs::write(&tmp, text).map_err(io_err)?;
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        io_err(e)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_json_and_csv_with_missing_points() {
        let dir = tempfile::tempdir().unwrap();
        let mut frame: Vec<Option<[f64; 3]>> = (0..21).map(|i| Some([i as f64, 0.0, 1.0])).collect();
        frame[4] = None;
        let json = serde_json::json!({ "frames": [frame] });
        let p = dir.path().join("k.json");
        std::fs::write(&p, json.to_string()).unwrap();
        let t = read_keypoints(&p).unwrap();
        assert_eq!(t.len(), 1);
        // Ego-Exo4D index 4 (thumb tip) is MANO keypoint 16; Ego-Exo4D 9 (middle_1) is MANO 4.
        assert_eq!(t[0].weights[16], 0.0);
        assert_eq!(t[0].keypoints[4], Vector3::new(9.0, 0.0, 1.0));

        let mut line = String::from("0");
        for i in 0..21 {
            if i == 4 {
                line.push_str(",,nan,");
            } else {
                line.push_str(&format!(",{i},0,1"));
            }
        }
        let header: Vec<String> =
            std::iter::once("frame".to_string()).chain((0..63).map(|c| format!("c{c}"))).collect();
        let p = dir.path().join("k.csv");
        std::fs::write(&p, format!("{}\n{line}\n", header.join(","))).unwrap();
        let c = read_keypoints(&p).unwrap();
        assert_eq!(c[0], t[0]);

        std::fs::write(&p, format!("{}\n0,1,2\n", header.join(","))).unwrap();
        assert!(matches!(read_keypoints(&p), Err(ManoError::KeypointFile { record: 1, .. })));
        let p = dir.path().join("k.txt");
        std::fs::write(&p, "x").unwrap();
        assert!(read_keypoints(&p).is_err());
    }
}
