//! YOLO-style box decoding and non-maximum suppression.
//!
//! The output tensor holds one row per candidate, `[cx, cy, w, h, objectness, class scores…]` (YOLOv5 layout;
//! [`DecodeConfig::objectness`] `false` reads the YOLOv8 rows `[cx, cy, w, h, class scores…]`, already
//! one row per candidate), in the letterboxed input's continuous coordinates. YOLOv8's export, `[1, 4+C, N]`
//! with one column per candidate, is read as such when `N` differs from the row width `4+C`. A candidate's
//! score is `objectness × best class score` and its class the best class. Rows with a non-finite value are
//! skipped, as are boxes that lie wholly off the image after clipping.

use serde::{Deserialize, Serialize};

use crate::bbox::{BoundingBox, Detection};
use crate::error::{HandsError, Result};
use crate::letterbox::Letterbox;
use crate::tensor::Tensor;

/// How to read and filter a detector's output.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct DecodeConfig {
    /// Number of class scores per row (2 for left/right hands).
    pub num_classes: usize,
    /// Whether rows carry an objectness score before the class scores.
    pub objectness: bool,
    /// Candidates need a score strictly above this.
    pub score_threshold: f32,
    /// NMS drops a box whose IoU with a kept box exceeds this.
    pub iou_threshold: f32,
    /// NMS across classes (`true`) or within each class.
    pub class_agnostic: bool,
}

impl Default for DecodeConfig {
    /// Two hand classes with objectness, score > 0.3 (WiLoR's demo), IoU 0.7 (ultralytics), per class.
    fn default() -> Self {
        Self { num_classes: 2, objectness: true, score_threshold: 0.3, iou_threshold: 0.7, class_agnostic: false }
    }
}

/// Candidates of a `[N, 4+1+C]` (or `[1, N, 4+1+C]`, or YOLOv8's transposed `[1, 4+1+C, N]`) output above the score threshold, boxes mapped back
/// to source pixels through `letterbox` and clipped to the source image. No NMS.
pub fn decode(output: &Tensor, letterbox: &Letterbox, config: &DecodeConfig) -> Result<Vec<Detection>> {
    let width = 4 + usize::from(config.objectness) + config.num_classes;
    let (rows, columns) = match output.shape() {
        [n, k] | [1, n, k] if *k == width => (*n, false),
        // Ultralytics' YOLOv8 ONNX export: one column per candidate.
        [1, k, n] if *k == width => (*n, true),
        shape => {
            return Err(HandsError::InvalidTensor(format!(
                "detector output {shape:?}, expected [N, {width}], [1, N, {width}] or [1, {width}, N]"
            )));
        }
    };
    if config.num_classes == 0 {
        return Err(HandsError::InvalidConfig("a detector needs at least one class".to_owned()));
    }
    let data = output.data();
    let mut out = Vec::new();
    let mut column = vec![0.0f32; width];
    for i in 0..rows {
        let row = if columns {
            for (c, v) in column.iter_mut().enumerate() {
                *v = data[c * rows + i];
            }
            &column[..]
        } else {
            &data[i * width..(i + 1) * width]
        };
        if !row.iter().all(|v| v.is_finite()) {
            continue;
        }
        let (objectness, classes) = if config.objectness { (row[4], &row[5..]) } else { (1.0, &row[4..]) };
        let (class, best) = classes
            .iter()
            .enumerate()
            .fold((0, f32::NEG_INFINITY), |acc, (i, &s)| if s > acc.1 { (i, s) } else { acc });
        let score = objectness * best;
        // NaN scores fail this test too.
        if score.partial_cmp(&config.score_threshold) != Some(std::cmp::Ordering::Greater) {
            continue;
        }
        let [cx, cy, w, h] = [row[0], row[1], row[2], row[3]].map(f64::from);
        let a = letterbox.to_source(cx - w / 2.0, cy - h / 2.0);
        let b = letterbox.to_source(cx + w / 2.0, cy + h / 2.0);
        let Ok(bbox) = BoundingBox::new(a.x, a.y, b.x, b.y).and_then(|bb| bb.clip_to(letterbox.source)) else {
            continue;
        };
        out.push(Detection { bbox, score, class });
    }
    Ok(out)
}

/// Greedy NMS as `cv2.dnn.NMSBoxes` (class-agnostic) or `cv2.dnn.NMSBoxesBatched` (per class): candidates
/// with score `> score_threshold`, visited by descending score (stable for ties), each kept unless its IoU
/// with a kept box (of its class, unless `class_agnostic`) exceeds `iou_threshold`. Returns the kept indices
/// into `detections`, highest score first.
pub fn nms(detections: &[Detection], score_threshold: f32, iou_threshold: f32, class_agnostic: bool) -> Vec<usize> {
    let mut order: Vec<usize> = (0..detections.len()).filter(|&i| detections[i].score > score_threshold).collect();
    order.sort_by(|&a, &b| detections[b].score.total_cmp(&detections[a].score));
    let mut kept: Vec<usize> = Vec::new();
    for i in order {
        let d = &detections[i];
        let suppressed = kept.iter().any(|&k| {
            let o = &detections[k];
            (class_agnostic || o.class == d.class) && d.bbox.iou(&o.bbox) > f64::from(iou_threshold)
        });
        if !suppressed {
            kept.push(i);
        }
    }
    kept
}

/// [`decode`] then [`nms`] with the config's thresholds: the detections to keep, highest score first.
pub fn decode_and_suppress(output: &Tensor, letterbox: &Letterbox, config: &DecodeConfig) -> Result<Vec<Detection>> {
    let candidates = decode(output, letterbox, config)?;
    let kept = nms(&candidates, config.score_threshold, config.iou_threshold, config.class_agnostic);
    Ok(kept.into_iter().map(|i| candidates[i]).collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use trihands_geometry::ImageSize;

    fn lb() -> Letterbox {
        Letterbox::new(ImageSize::new(64, 48), 96).unwrap()
    }

    #[test]
    fn decodes_through_the_letterbox() {
        // A box centred on the letterboxed input's centre, 30×15 input pixels (20×10 source pixels).
        let rows = vec![48.0, 48.0, 30.0, 15.0, 0.9, 0.2, 0.8, 10.0, 10.0, 5.0, 5.0, 0.1, 0.9, 0.9];
        let t = Tensor::new(vec![2, 7], rows).unwrap();
        let d = decode(&t, &lb(), &DecodeConfig::default()).unwrap();
        assert_eq!(d.len(), 1);
        assert_eq!(d[0].class, 1);
        assert!((d[0].score - 0.72).abs() < 1e-6);
        let c = d[0].bbox.center();
        assert!((c.x - 31.5).abs() < 1e-9 && (c.y - 23.5).abs() < 1e-9);
        assert!((d[0].bbox.width() - 20.0).abs() < 1e-9 && (d[0].bbox.height() - 10.0).abs() < 1e-9);
    }

    #[test]
    fn reads_yolov8_columns() {
        // Two candidates as columns of a [1, 6, 2] tensor, no objectness: the same boxes as rows of [2, 6].
        let rows = [48.0, 48.0, 30.0, 15.0, 0.2, 0.8, 10.0, 12.0, 6.0, 5.0, 0.9, 0.1];
        let columns: Vec<f32> = (0..6).flat_map(|c| [rows[c], rows[6 + c]]).collect();
        let cfg = DecodeConfig { objectness: false, ..DecodeConfig::default() };
        let by_rows = decode(&Tensor::new(vec![2, 6], rows.to_vec()).unwrap(), &lb(), &cfg).unwrap();
        let by_columns = decode(&Tensor::new(vec![1, 6, 2], columns).unwrap(), &lb(), &cfg).unwrap();
        assert_eq!(by_rows.len(), 2);
        assert_eq!(by_rows, by_columns);
        assert_eq!(by_columns[1].class, 0);
    }

    #[test]
    fn bad_rows_and_shapes() {
        let lb = lb();
        let cfg = DecodeConfig::default();
        assert!(decode(&Tensor::new(vec![1, 6], vec![0.0; 6]).unwrap(), &lb, &cfg).is_err());
        // NaN score, zero-size box, box off the image: all skipped.
        let rows = vec![
            48.0,
            48.0,
            30.0,
            15.0,
            f32::NAN,
            0.2,
            0.8, //
            48.0,
            48.0,
            0.0,
            15.0,
            0.9,
            0.2,
            0.8, //
            500.0,
            500.0,
            10.0,
            10.0,
            0.9,
            0.2,
            0.8,
        ];
        assert!(decode(&Tensor::new(vec![1, 3, 7], rows).unwrap(), &lb, &cfg).unwrap().is_empty());
    }

    #[test]
    fn nms_per_class_and_agnostic() {
        let b = |x: f64, score: f32, class: usize| Detection {
            bbox: BoundingBox::new(x, 0.0, x + 10.0, 10.0).unwrap(),
            score,
            class,
        };
        let d = [b(0.0, 0.9, 0), b(1.0, 0.8, 1), b(2.0, 0.7, 0), b(30.0, f32::NAN, 0)];
        assert_eq!(nms(&d, 0.1, 0.5, false), vec![0, 1]);
        assert_eq!(nms(&d, 0.1, 0.5, true), vec![0]);
        assert_eq!(nms(&d, 0.75, 0.5, false), vec![0, 1]);
    }
}
