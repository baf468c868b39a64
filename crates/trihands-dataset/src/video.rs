//! LeRobot `video` features: frames located by timestamp in the episode's mp4 and decoded to RGB8.
//!
//! lerobot's rule (`decode_video_frames`, ../shared/ref/datasets.md §1.7): the query time of a frame is the
//! episode's `from_timestamp` inside the mp4 (0 in v2.1, where each episode has its own file) plus the frame's
//! `timestamp`; the answer is the nearest decoded frame, which must lie within the tolerance (default
//! [`DEFAULT_TOLERANCE_S`] = 1e-4 s), otherwise the query fails ([`DatasetError::FrameNotFound`]).
//!
//! The query times and file paths are always available ([`LeRobotDataset::video_queries`]). Decoding needs the
//! crate feature `video` (FFmpeg through `ffmpeg-next`: demux, decode, swscale to RGB24); without it the
//! decoding functions return [`DatasetError::Unsupported`]. [`LeRobotDataset::decode_video_column`] turns a
//! video feature into an ordinary PNG image column, so everything that reads image columns (the robot import's
//! `carry`, the policy glue) works on video datasets unchanged.

use std::path::{Path, PathBuf};

use image::RgbImage;

use crate::error::{DatasetError, Result};
use crate::lerobot::{Column, ImageCell, LeRobotDataset};

/// lerobot's default `tolerance_s`.
pub const DEFAULT_TOLERANCE_S: f64 = 1e-4;

/// Whether this build can decode video (crate feature `video`).
pub const VIDEO_SUPPORTED: bool = cfg!(feature = "video");

/// One decoded frame.
#[derive(Clone, Debug, PartialEq)]
pub struct DecodedFrame {
    /// Presentation time in seconds (`pts · time_base` of the stream).
    pub time: f64,
    /// The frame as RGB8.
    pub image: RgbImage,
}

/// Index of the frame in `times` nearest to `query` (the first one on a tie), or `None` for no frames.
pub fn nearest_frame(times: &[f64], query: f64) -> Option<usize> {
    let mut best: Option<(usize, f64)> = None;
    for (i, &t) in times.iter().enumerate() {
        let d = (t - query).abs();
        if best.is_none_or(|(_, b)| d < b) {
            best = Some((i, d));
        }
    }
    best.map(|(i, _)| i)
}

/// For each query time, the index of the nearest frame time, which must be closer than `tolerance` seconds
/// (lerobot's `min_ < tolerance_s`); `path` names the video in the error.
pub fn match_queries(path: &Path, times: &[f64], queries: &[f64], tolerance: f64) -> Result<Vec<usize>> {
    queries
        .iter()
        .map(|&q| {
            let i = nearest_frame(times, q);
            match i {
                Some(i) if (times[i] - q).abs() < tolerance => Ok(i),
                _ => Err(DatasetError::FrameNotFound {
                    path: path.into(),
                    query: q,
                    nearest: i.map(|i| times[i]),
                    tolerance,
                }),
            }
        })
        .collect()
}

/// Decodes the frames of `path`'s best video stream whose times lie in `[from, to]`, to RGB8 in decode order.
/// Seeks to the key frame before `from` first, and stops after the first frame past `to`.
pub fn decode_range(path: &Path, from: f64, to: f64) -> Result<Vec<DecodedFrame>> {
    imp::decode_range(path, from, to).map(|(frames, _)| frames)
}

/// lerobot's `decode_video_frames`: the frames of `path` nearest to each of `queries` (seconds), each within
/// `tolerance`.
pub fn frames_at(path: &Path, queries: &[f64], tolerance: f64) -> Result<Vec<RgbImage>> {
    if queries.is_empty() {
        return Ok(Vec::new());
    }
    let lo = queries.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = queries.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if !(lo.is_finite() && hi.is_finite() && tolerance.is_finite() && tolerance > 0.0) {
        return Err(DatasetError::InvalidInput(format!(
            "{}: video queries need finite times and a positive tolerance",
            path.display()
        )));
    }
    // Only frames within the tolerance are converted to RGB; the times of the others decoded on the way
    // (from the key frame before `lo` to the first frame past `hi`) name the nearest frame in errors.
    let (decoded, seen) = imp::decode_range(path, lo - tolerance, hi + tolerance)?;
    let times: Vec<f64> = decoded.iter().map(|f| f.time).collect();
    let picks = match_queries(path, &times, queries, tolerance).map_err(|e| match e {
        DatasetError::FrameNotFound { path, query, tolerance, .. } => {
            let nearest = nearest_frame(&seen, query).map(|i| seen[i]);
            DatasetError::FrameNotFound { path, query, nearest, tolerance }
        }
        other => other,
    })?;
    Ok(picks.into_iter().map(|i| decoded[i].image.clone()).collect())
}

impl LeRobotDataset {
    /// The mp4 (absolute) and the query time of every frame of `episode` for the video feature `key`:
    /// `from_timestamp + timestamp`, as lerobot computes it.
    pub fn video_queries(&self, key: &str, episode: usize) -> Result<(PathBuf, Vec<f64>)> {
        let f = self.feature(key).ok_or_else(|| DatasetError::MissingColumn {
            path: self.root.join("meta/info.json"),
            column: key.into(),
        })?;
        if f.dtype != "video" {
            return Err(DatasetError::InvalidInput(format!("feature `{key}` is {}, not video", f.dtype)));
        }
        let ep = self
            .episodes
            .get(episode)
            .ok_or_else(|| DatasetError::InvalidInput(format!("episode {episode} of {}", self.episodes.len())))?;
        let span = ep.videos.get(key).ok_or_else(|| DatasetError::Inconsistent {
            path: self.root.join("meta"),
            message: format!("episode {episode} has no video span for `{key}`"),
        })?;
        let times = self
            .frames
            .timestamp
            .get(ep.from..ep.to)
            .ok_or_else(|| DatasetError::InvalidInput(format!("episode {episode} rows out of range")))?;
        let queries = times.iter().map(|&t| span.from_timestamp + f64::from(t)).collect();
        Ok((self.root.join(&span.path), queries))
    }

    /// The frames of `episode` for the video feature `key`, one per data row, located by lerobot's rule with
    /// `tolerance` seconds.
    pub fn video_frames(&self, key: &str, episode: usize, tolerance: f64) -> Result<Vec<RgbImage>> {
        let (path, queries) = self.video_queries(key, episode)?;
        frames_at(&path, &queries, tolerance)
    }

    /// Decodes every episode of the video feature `key` into a PNG [`Column::Image`] under the same key, and
    /// marks the feature as `image` in [`crate::lerobot::Info::features`]: from then on the dataset is read
    /// (and imported, and written) as if the frames had been stored in the parquet.
    pub fn decode_video_column(&mut self, key: &str, tolerance: f64) -> Result<()> {
        let mut cells = Vec::with_capacity(self.frames.len());
        for e in 0..self.episodes.len() {
            for (k, img) in self.video_frames(key, e, tolerance)?.iter().enumerate() {
                let name = format!("{key} episode {e} frame {k}");
                let bytes = crate::image::encode_png(img).map_err(|err| match err {
                    DatasetError::Image { message, .. } => DatasetError::Image { source_name: name, message },
                    other => other,
                })?;
                cells.push(ImageCell { bytes, path: format!("frame-{k:06}.png") });
            }
        }
        if let Some((_, f)) = self.info.features.iter_mut().find(|(k, _)| k == key) {
            f.dtype = "image".into();
            f.info = None;
        }
        self.frames.columns.insert(key.into(), Column::Image(cells));
        Ok(())
    }
}

#[cfg(feature = "video")]
mod imp {
    use std::path::Path;
    use std::sync::Once;

    use ffmpeg::format::Pixel;
    use ffmpeg::software::scaling::{context::Context as Scaler, flag::Flags};
    use ffmpeg::util::frame::video::Video;
    use ffmpeg_next as ffmpeg;
    use image::RgbImage;

    use super::DecodedFrame;
    use crate::error::{DatasetError, Result};

    fn err(path: &Path, what: &str) -> impl Fn(ffmpeg::Error) -> DatasetError {
        let path = path.to_path_buf();
        let what = what.to_string();
        move |e| DatasetError::Video { path: path.clone(), message: format!("{what}: {e}") }
    }

    fn rgb_image(frame: &Video, path: &Path) -> Result<RgbImage> {
        let (w, h) = (frame.width() as usize, frame.height() as usize);
        let stride = frame.stride(0);
        let data = frame.data(0);
        let mut out = Vec::with_capacity(w * h * 3);
        for y in 0..h {
            let row = data.get(y * stride..y * stride + 3 * w).ok_or_else(|| DatasetError::Video {
                path: path.into(),
                message: format!("RGB frame row {y} outside the {}-byte plane", data.len()),
            })?;
            out.extend_from_slice(row);
        }
        RgbImage::from_raw(w as u32, h as u32, out)
            .ok_or_else(|| DatasetError::Video { path: path.into(), message: "RGB frame of the wrong size".into() })
    }

    /// The frames in `[from, to]`, and the times of every frame decoded on the way.
    pub(super) fn decode_range(path: &Path, from: f64, to: f64) -> Result<(Vec<DecodedFrame>, Vec<f64>)> {
        static INIT: Once = Once::new();
        INIT.call_once(|| {
            // Quiet FFmpeg's own stderr logging; errors come back as values.
            ffmpeg::util::log::set_level(ffmpeg::util::log::Level::Error);
        });
        if !path.exists() {
            return Err(DatasetError::Io {
                path: path.into(),
                source: std::io::Error::new(std::io::ErrorKind::NotFound, "video file not found"),
            });
        }
        let mut input = ffmpeg::format::input(path).map_err(err(path, "open"))?;
        let stream = input
            .streams()
            .best(ffmpeg::media::Type::Video)
            .ok_or_else(|| DatasetError::Video { path: path.into(), message: "no video stream".into() })?;
        let index = stream.index();
        // `pts · num / den` with one rounding (pts · num is exact below 2^53), as PyAV's `Fraction` → float.
        let (num, den) = (f64::from(stream.time_base().numerator()), f64::from(stream.time_base().denominator()));
        let params = stream.parameters();
        let mut decoder = ffmpeg::codec::context::Context::from_parameters(params)
            .map_err(err(path, "decoder parameters"))?
            .decoder()
            .video()
            .map_err(err(path, "open decoder"))?;
        if from > 0.0 {
            // Key frame at or before `from` (AV_TIME_BASE microseconds).
            let ts = (from * 1e6).floor() as i64;
            input.seek(ts, ..ts).map_err(err(path, "seek"))?;
        }
        let mut scaler: Option<Scaler> = None;
        let mut out = Vec::new();
        let mut seen = Vec::new();
        let mut decoded = Video::empty();
        let mut done = false;
        let mut take = |decoder: &mut ffmpeg::decoder::Video, out: &mut Vec<DecodedFrame>| -> Result<bool> {
            while decoder.receive_frame(&mut decoded).is_ok() {
                let Some(pts) = decoded.timestamp() else { continue };
                let time = pts as f64 * num / den;
                seen.push(time);
                if time > to {
                    return Ok(true);
                }
                if time < from {
                    continue;
                }
                let (fmt, w, h) = (decoded.format(), decoded.width(), decoded.height());
                let scaler = match &mut scaler {
                    Some(s) if s.input().format == fmt && s.input().width == w && s.input().height == h => s,
                    slot => slot.insert(
                        Scaler::get(fmt, w, h, Pixel::RGB24, w, h, Flags::BILINEAR)
                            .map_err(err(path, "RGB conversion"))?,
                    ),
                };
                let mut rgb = Video::empty();
                scaler.run(&decoded, &mut rgb).map_err(err(path, "RGB conversion"))?;
                out.push(DecodedFrame { time, image: rgb_image(&rgb, path)? });
            }
            Ok(false)
        };
        loop {
            let mut packet = ffmpeg::Packet::empty();
            match packet.read(&mut input) {
                Ok(()) => {}
                Err(ffmpeg::Error::Eof) => break,
                // A demuxer resyncs past one corrupt packet.
                Err(ffmpeg::Error::InvalidData) => continue,
                Err(e) => return Err(err(path, "read")(e)),
            }
            if packet.stream() != index {
                continue;
            }
            decoder.send_packet(&packet).map_err(err(path, "decode"))?;
            if take(&mut decoder, &mut out)? {
                done = true;
                break;
            }
        }
        if !done {
            decoder.send_eof().map_err(err(path, "decode"))?;
            take(&mut decoder, &mut out)?;
        }
        Ok((out, seen))
    }
}

#[cfg(not(feature = "video"))]
mod imp {
    use std::path::Path;

    use super::DecodedFrame;
    use crate::error::{DatasetError, Result};

    pub(super) fn decode_range(path: &Path, _from: f64, _to: f64) -> Result<(Vec<DecodedFrame>, Vec<f64>)> {
        Err(DatasetError::Unsupported {
            path: path.into(),
            message: "video decoding needs trihands-dataset's `video` feature (FFmpeg; scripts/install-video-deps.sh)"
                .into(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_within_tolerance_or_typed_error() {
        let times: Vec<f64> = (0..10).map(|i| i as f64 / 30.0).collect();
        let p = Path::new("v.mp4");
        assert_eq!(match_queries(p, &times, &[0.0, 3.0 / 30.0 + 5e-5, 9.0 / 30.0], 1e-4).unwrap(), [0, 3, 9]);
        match match_queries(p, &times, &[0.5 / 30.0], 1e-4) {
            Err(DatasetError::FrameNotFound { query, nearest: Some(n), tolerance, .. }) => {
                assert_eq!((query, n, tolerance), (0.5 / 30.0, 0.0, 1e-4));
            }
            other => panic!("{other:?}"),
        }
        assert!(matches!(match_queries(p, &[], &[0.0], 1e-4), Err(DatasetError::FrameNotFound { nearest: None, .. })));
        assert_eq!(nearest_frame(&[0.0, 1.0], 0.5), Some(0));
    }
}
