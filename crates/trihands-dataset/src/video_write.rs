//! Writing LeRobot `video` features: RGB frames encoded to mp4, and LeRobot v3.0 datasets whose image columns
//! are stored as video features.
//!
//! # Codec
//! lerobot 0.4.4 encodes with `libsvtav1` (AV1), `yuv420p`, `g=2` (a key frame every 2 frames, so seeks are
//! cheap) and `crf=30` (`datasets/video_utils.py::encode_video_frames`, ../shared/ref/datasets.md §1.7). Debian
//! 12's FFmpeg 5.1 (libavcodec59) links libSvtAv1Enc, so that is the first choice; an FFmpeg without it, or an
//! encoder that refuses the frames (SVT-AV1 has a minimum frame size), falls back to H.264 through `libx264`
//! (same `g`, `crf=18`, `preset=veryfast`), then FFmpeg's own `mpeg4` (4 bits per pixel), which every build
//! has. [`CODEC_PREFERENCE`] is the order; [`available_codec`] says which one this FFmpeg has first, and
//! [`EncodedVideo::encoder`] which one took the frames. Every codec runs without B-frames, so presentation order is decode order and frame `i` has
//! pts `i` in the time base `1/fps`: lerobot's timestamp rule finds frame `i` at `i / fps`.
//!
//! The frame size must be even (yuv420p). Encoding is lossy: the round trip through [`crate::video`]'s decoder
//! keeps frame count and timestamps exactly (frame i at i/fps, found by lerobot's 1e-4 s rule); pixels differ by
//! at most 9 grey levels (mean ≤ 2.2) on smooth gradients and 35 (mean ≤ 6.7) on a 4-px checkerboard of contrast
//! 200, measured with libx264 at 64×48 and libsvtav1 at 128×96 (the test's bounds: 16 / 3 and 48 / 9).
//!
//! # Layout
//! [`write_v30_with_videos`] writes one mp4 per episode and key:
//! `videos/{key}/chunk-000/file-{episode:03}.mp4`, each episode from timestamp 0 of its own file (a legal v3.0
//! layout: lerobot's reader takes `chunk_index`, `file_index`, `from_timestamp`, `to_timestamp` per episode).
//! The dataset is written by [`write_v30`] into a temporary sibling, the videos, `meta/info.json`'s video
//! features and the episode parquet's `videos/{key}/…` columns are added, the checksum manifest is rewritten
//! over every file, and the folder is renamed into place: a failed write leaves nothing behind.

use std::path::Path;
use std::sync::Arc;

use arrow_array::{ArrayRef, Float64Array, Int64Array, RecordBatch};
use arrow_schema::{Field, Schema};
use image::RgbImage;
use serde_json::Value;

use crate::error::{DatasetError, Result, io_err};
use crate::lerobot::{Column, LeRobotDataset, write_v30};
use crate::trainset::TrainSet;

/// Encoders tried in order (see the module docs).
pub const CODEC_PREFERENCE: [&str; 3] = ["libsvtav1", "libx264", "mpeg4"];

/// The `video_path` template of datasets written here.
pub const VIDEO_PATH_TEMPLATE: &str = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4";

/// What [`encode_mp4`] wrote.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct EncodedVideo {
    /// The FFmpeg encoder used (one of [`CODEC_PREFERENCE`]).
    pub encoder: String,
    /// lerobot's `video.codec` name of its output (`av1`, `h264`, `mpeg4`).
    pub codec: String,
    /// Frames written.
    pub frames: usize,
    /// The encoders tried before it and why they were not used (e.g. SVT-AV1's minimum frame size).
    pub skipped: Vec<String>,
}

/// The first encoder of [`CODEC_PREFERENCE`] this FFmpeg has; `None` without the `video` feature.
pub fn available_codec() -> Option<&'static str> {
    imp::available_codec()
}

/// Encodes `frames` (all of one even size) at `fps` into the mp4 `path` (replaced atomically) with the first
/// available encoder; frame `i` gets pts `i` in the time base `1/fps`. Errors: [`DatasetError::Unsupported`]
/// without the `video` feature, [`DatasetError::InvalidInput`] for no frames, mixed or odd sizes, fps 0,
/// [`DatasetError::Video`] naming the file for FFmpeg failures.
pub fn encode_mp4(frames: &[RgbImage], fps: u32, path: &Path) -> Result<EncodedVideo> {
    let Some(first) = frames.first() else {
        return Err(DatasetError::InvalidInput(format!("{}: no frames to encode", path.display())));
    };
    let (w, h) = first.dimensions();
    if w == 0 || h == 0 || w % 2 == 1 || h % 2 == 1 || fps == 0 {
        return Err(DatasetError::InvalidInput(format!(
            "{}: frames must have an even, non-zero size and fps > 0 (got {w}×{h} at {fps} fps)",
            path.display()
        )));
    }
    if let Some(k) = frames.iter().position(|f| f.dimensions() != (w, h)) {
        return Err(DatasetError::InvalidInput(format!(
            "{}: frame {k} is {:?}, frame 0 is {w}×{h}",
            path.display(),
            frames[k].dimensions()
        )));
    }
    crate::io_util::check_output_file(path)?;
    let tmp = crate::io_util::temp_sibling(path)?;
    let result = imp::encode(frames, fps, &tmp).and_then(|encoded| {
        std::fs::rename(&tmp, path).map_err(io_err(path))?;
        Ok(encoded)
    });
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// Writes `ds` like [`write_v30`], but stores each of the image columns `video_keys` (PNG/JPEG cells, one per
/// frame) as a LeRobot `video` feature: decoded, then encoded per episode (see the module docs).
pub fn write_v30_with_videos(
    ds: &LeRobotDataset,
    out: &Path,
    extra: &[(&str, Vec<u8>)],
    video_keys: &[&str],
) -> Result<()> {
    if video_keys.is_empty() {
        return write_v30(ds, out, extra);
    }
    let _lock = trihands_geometry::output::OutputLock::acquire(out, "write").map_err(io_err(out))?;
    if out.exists() {
        return Err(DatasetError::AlreadyExists { path: out.into() });
    }
    // The dataset without the video columns; their frames, per episode.
    let mut plain = ds.clone();
    let mut videos = Vec::with_capacity(video_keys.len());
    for &key in video_keys {
        let Some(Column::Image(cells)) = plain.frames.columns.remove(key) else {
            return Err(DatasetError::InvalidInput(format!("`{key}` is not an image column of the dataset")));
        };
        plain.info.features.retain(|(k, _)| k != key);
        videos.push((key, cells));
    }
    if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).map_err(io_err(parent))?;
    }
    let tmp = crate::io_util::temp_sibling(out)?;
    let result = (|| {
        write_v30(&plain, &tmp, extra)?;
        let mut features = Vec::new();
        let mut spans = Vec::new();
        for (key, cells) in &videos {
            let mut size = None;
            let mut codec = String::new();
            let mut episode_spans = Vec::with_capacity(ds.episodes.len());
            for (e, ep) in ds.episodes.iter().enumerate() {
                let frames = cells
                    .get(ep.from..ep.to)
                    .ok_or_else(|| DatasetError::InvalidInput(format!("`{key}` has {} frames", cells.len())))?
                    .iter()
                    .enumerate()
                    .map(|(k, c)| crate::image::decode_image(&c.bytes, &format!("{key} episode {e} frame {k}")))
                    .collect::<Result<Vec<_>>>()?;
                let rel = format!("videos/{key}/chunk-000/file-{e:03}.mp4");
                let path = tmp.join(&rel);
                std::fs::create_dir_all(path.parent().unwrap_or(&tmp)).map_err(io_err(&tmp))?;
                codec = encode_mp4(&frames, ds.info.fps, &path)?.codec;
                size = frames.first().map(RgbImage::dimensions);
                episode_spans.push((e as i64, 0.0, ep.length as f64 / f64::from(ds.info.fps)));
            }
            let (w, h) = size.unwrap_or((0, 0));
            features.push((
                key.to_string(),
                serde_json::json!({
                    "dtype": "video",
                    "shape": [h, w, 3],
                    "names": ["height", "width", "channels"],
                    "info": {
                        "video.height": h, "video.width": w, "video.codec": codec, "video.pix_fmt": "yuv420p",
                        "video.is_depth_map": false, "video.fps": ds.info.fps, "video.channels": 3, "has_audio": false,
                    },
                }),
            ));
            spans.push((key.to_string(), episode_spans));
        }
        patch_info(&tmp.join("meta/info.json"), &features)?;
        patch_episodes(&tmp.join("meta/episodes/chunk-000/file-000.parquet"), &spans)?;
        crate::integrity::write_manifest(&tmp)?;
        std::fs::rename(&tmp, out).map_err(io_err(out))
    })();
    if result.is_err() {
        let _ = std::fs::remove_dir_all(&tmp);
    }
    result
}

/// Adds the video features and the `video_path` template to `meta/info.json`.
fn patch_info(path: &Path, features: &[(String, Value)]) -> Result<()> {
    let text = std::fs::read_to_string(path).map_err(io_err(path))?;
    let mut info: Value = serde_json::from_str(&text).map_err(|e| DatasetError::Json {
        path: path.into(),
        line: e.line(),
        message: e.to_string(),
    })?;
    let obj = info
        .as_object_mut()
        .ok_or_else(|| DatasetError::Inconsistent { path: path.into(), message: "not a JSON object".into() })?;
    obj.insert("video_path".into(), Value::from(VIDEO_PATH_TEMPLATE));
    let map = obj
        .get_mut("features")
        .and_then(Value::as_object_mut)
        .ok_or_else(|| DatasetError::Inconsistent { path: path.into(), message: "no features object".into() })?;
    for (key, f) in features {
        map.insert(key.clone(), f.clone());
    }
    let text = serde_json::to_string_pretty(&info).map_err(|e| DatasetError::InvalidInput(e.to_string()))?;
    std::fs::write(path, text).map_err(io_err(path))
}

/// Per key, per episode: (file index, from, to) seconds.
type Spans = Vec<(String, Vec<(i64, f64, f64)>)>;

/// Appends `videos/{key}/chunk_index, file_index, from_timestamp, to_timestamp` to the episodes parquet.
fn patch_episodes(path: &Path, spans: &Spans) -> Result<()> {
    use parquet::arrow::ArrowWriter;
    use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
    let perr = |e: parquet::errors::ParquetError| DatasetError::Parquet { path: path.into(), message: e.to_string() };
    let aerr = |e: arrow_schema::ArrowError| DatasetError::Parquet { path: path.into(), message: e.to_string() };
    let file = std::fs::File::open(path).map_err(io_err(path))?;
    // write_v30 writes the episodes as one row group; read it back as one batch.
    let rows = spans.first().map_or(0, |(_, r)| r.len()).max(1);
    let reader =
        ParquetRecordBatchReaderBuilder::try_new(file).map_err(perr)?.with_batch_size(rows).build().map_err(perr)?;
    let batches = reader.collect::<std::result::Result<Vec<_>, _>>().map_err(aerr)?;
    let [batch] = batches.as_slice() else {
        return Err(DatasetError::Inconsistent {
            path: path.into(),
            message: format!("expected the episodes as one batch of {rows} rows, read {} batches", batches.len()),
        });
    };
    let schema = batch.schema();
    let mut fields: Vec<Field> = schema.fields().iter().map(|f| f.as_ref().clone()).collect();
    let mut columns: Vec<ArrayRef> = batch.columns().to_vec();
    for (key, rows) in spans {
        if rows.len() != batch.num_rows() {
            return Err(DatasetError::Inconsistent {
                path: path.into(),
                message: format!("{} episode rows, {} video spans for `{key}`", batch.num_rows(), rows.len()),
            });
        }
        let ints = |v: Vec<i64>| Arc::new(Int64Array::from(v)) as ArrayRef;
        let floats = |v: Vec<f64>| Arc::new(Float64Array::from(v)) as ArrayRef;
        for (name, column) in [
            ("chunk_index", ints(vec![0; rows.len()])),
            ("file_index", ints(rows.iter().map(|r| r.0).collect())),
            ("from_timestamp", floats(rows.iter().map(|r| r.1).collect())),
            ("to_timestamp", floats(rows.iter().map(|r| r.2).collect())),
        ] {
            fields.push(Field::new(format!("videos/{key}/{name}"), column.data_type().clone(), true));
            columns.push(column);
        }
    }
    let schema = Arc::new(Schema::new(fields));
    let batch = RecordBatch::try_new(schema.clone(), columns).map_err(aerr)?;
    let props = parquet::file::properties::WriterProperties::builder()
        .set_compression(parquet::basic::Compression::SNAPPY)
        .build();
    let file = std::fs::File::create(path).map_err(io_err(path))?;
    let mut writer = ArrowWriter::try_new(file, schema, Some(props)).map_err(perr)?;
    writer.write(&batch).map_err(perr)?;
    writer.close().map_err(perr)?;
    Ok(())
}

impl TrainSet {
    /// [`TrainSet::write`], with the image columns `video_keys` stored as mp4 video features
    /// ([`write_v30_with_videos`]).
    pub fn write_with_videos(&self, out: &Path, video_keys: &[&str]) -> Result<()> {
        let meta = serde_json::to_vec_pretty(&self.meta).map_err(|e| DatasetError::InvalidInput(e.to_string()))?;
        let stats = self.stats.to_json()?.into_bytes();
        write_v30_with_videos(
            &self.dataset,
            out,
            &[("meta/trihands.json", meta), ("meta/trihands_stats.json", stats)],
            video_keys,
        )
    }
}

#[cfg(feature = "video")]
mod imp {
    use std::path::Path;

    use ffmpeg::format::Pixel;
    use ffmpeg::software::scaling::{context::Context as Scaler, flag::Flags};
    use ffmpeg::util::frame::video::Video;
    use ffmpeg::{Dictionary, Rational, codec, encoder, format};
    use ffmpeg_next as ffmpeg;
    use image::RgbImage;

    use super::{CODEC_PREFERENCE, EncodedVideo};
    use crate::error::{DatasetError, Result};

    /// lerobot's `video.codec` for an encoder name.
    fn codec_name(encoder: &str) -> &'static str {
        match encoder {
            "libsvtav1" => "av1",
            "libx264" => "h264",
            _ => "mpeg4",
        }
    }

    pub(super) fn available_codec() -> Option<&'static str> {
        let _ = ffmpeg::init();
        // Quiet the encoders' own stderr banners; errors come back as values.
        ffmpeg::util::log::set_level(ffmpeg::util::log::Level::Error);
        CODEC_PREFERENCE.into_iter().find(|name| encoder::find_by_name(name).is_some())
    }

    fn err<'a>(path: &'a Path, what: &'static str) -> impl Fn(ffmpeg::Error) -> DatasetError + 'a {
        move |e| DatasetError::Video { path: path.into(), message: format!("{what}: {e}") }
    }

    /// The first encoder of the preference that this FFmpeg has and that takes the frames (SVT-AV1 refuses
    /// frames below its minimum size, for example); the errors of the ones that did not, when none did.
    pub(super) fn encode(frames: &[RgbImage], fps: u32, path: &Path) -> Result<EncodedVideo> {
        let _ = available_codec();
        let mut failures = Vec::new();
        for name in CODEC_PREFERENCE {
            let Some(codec) = encoder::find_by_name(name) else { continue };
            match encode_with(name, codec, frames, fps, path) {
                Ok(v) => return Ok(EncodedVideo { skipped: failures, ..v }),
                Err(e) => failures.push(format!("{name}: {e}")),
            }
        }
        Err(DatasetError::Video {
            path: path.into(),
            message: if failures.is_empty() {
                format!("this FFmpeg has none of the encoders {CODEC_PREFERENCE:?}")
            } else {
                failures.join("; ")
            },
        })
    }

    fn encode_with(
        name: &'static str,
        codec: ffmpeg::Codec,
        frames: &[RgbImage],
        fps: u32,
        path: &Path,
    ) -> Result<EncodedVideo> {
        let (w, h) = frames[0].dimensions();
        let fps_i = i32::try_from(fps)
            .map_err(|_| DatasetError::InvalidInput(format!("{}: fps {fps} too large", path.display())))?;
        let mut octx = format::output_as(path, "mp4").map_err(err(path, "open output"))?;
        let global_header = octx.format().flags().contains(format::Flags::GLOBAL_HEADER);
        let mut context =
            codec::context::Context::new_with_codec(codec).encoder().video().map_err(err(path, "encoder"))?;
        context.set_width(w);
        context.set_height(h);
        context.set_format(Pixel::YUV420P);
        context.set_time_base(Rational::new(1, fps_i));
        context.set_frame_rate(Some(Rational::new(fps_i, 1)));
        context.set_gop(2);
        context.set_max_b_frames(0);
        if global_header {
            context.set_flags(codec::Flags::GLOBAL_HEADER);
        }
        let mut options = Dictionary::new();
        match name {
            "libsvtav1" => options.set("crf", "30"),
            "libx264" => {
                options.set("crf", "18");
                options.set("preset", "veryfast");
            }
            // mpeg4 has no crf: a bit rate of 4 bits per pixel keeps it near lossless at these sizes.
            _ => context.set_bit_rate(4 * w as usize * h as usize * fps as usize),
        }
        let mut encoder = context.open_as_with(codec, options).map_err(err(path, "open encoder"))?;
        {
            let mut stream = octx.add_stream(codec).map_err(err(path, "add stream"))?;
            stream.set_parameters(&encoder);
            stream.set_time_base(Rational::new(1, fps_i));
        }
        octx.write_header().map_err(err(path, "write header"))?;
        let stream_tb = octx.stream(0).map(|s| s.time_base()).unwrap_or(Rational::new(1, fps_i));
        let encoder_tb = Rational::new(1, fps_i);
        let mut scaler = Scaler::get(Pixel::RGB24, w, h, Pixel::YUV420P, w, h, Flags::BICUBIC | Flags::ACCURATE_RND)
            .map_err(err(path, "YUV conversion"))?;
        let drain = |encoder: &mut ffmpeg::encoder::Video, octx: &mut format::context::Output| -> Result<()> {
            let mut packet = ffmpeg::Packet::empty();
            while encoder.receive_packet(&mut packet).is_ok() {
                packet.set_stream(0);
                packet.rescale_ts(encoder_tb, stream_tb);
                packet.write_interleaved(octx).map_err(err(path, "write packet"))?;
            }
            Ok(())
        };
        let mut rgb = Video::new(Pixel::RGB24, w, h);
        for (i, image) in frames.iter().enumerate() {
            let stride = rgb.stride(0);
            let row = 3 * w as usize;
            let plane = rgb.data_mut(0);
            for (y, src) in image.as_raw().chunks_exact(row).enumerate() {
                plane[y * stride..y * stride + row].copy_from_slice(src);
            }
            let mut yuv = Video::empty();
            scaler.run(&rgb, &mut yuv).map_err(err(path, "YUV conversion"))?;
            yuv.set_pts(Some(i as i64));
            encoder.send_frame(&yuv).map_err(err(path, "encode"))?;
            drain(&mut encoder, &mut octx)?;
        }
        encoder.send_eof().map_err(err(path, "encode"))?;
        drain(&mut encoder, &mut octx)?;
        octx.write_trailer().map_err(err(path, "write trailer"))?;
        Ok(EncodedVideo {
            encoder: name.into(),
            codec: codec_name(name).into(),
            frames: frames.len(),
            skipped: Vec::new(),
        })
    }
}

#[cfg(not(feature = "video"))]
mod imp {
    use std::path::Path;

    use image::RgbImage;

    use super::EncodedVideo;
    use crate::error::{DatasetError, Result};

    pub(super) fn available_codec() -> Option<&'static str> {
        None
    }

    pub(super) fn encode(_frames: &[RgbImage], _fps: u32, path: &Path) -> Result<EncodedVideo> {
        Err(DatasetError::Unsupported {
            path: path.into(),
            message: "video encoding needs trihands-dataset's `video` feature (FFmpeg; scripts/install-video-deps.sh)"
                .into(),
        })
    }
}

#[cfg(all(test, feature = "video"))]
mod tests {
    use super::*;

    fn frames(n: usize, w: u32, h: u32, textured: bool) -> Vec<RgbImage> {
        (0..n)
            .map(|i| {
                RgbImage::from_fn(w, h, |x, y| {
                    if textured {
                        let on = ((x / 4 + y / 4 + i as u32) % 2) * 200;
                        image::Rgb([on as u8 + 20, (x * 3) as u8, (y * 5) as u8])
                    } else {
                        image::Rgb([(x * 200 / w + i as u32) as u8, (y * 200 / h) as u8, 128])
                    }
                })
            })
            .collect()
    }

    fn max_error(a: &RgbImage, b: &RgbImage) -> (u8, f64) {
        let diffs: Vec<u8> = a.as_raw().iter().zip(b.as_raw()).map(|(x, y)| x.abs_diff(*y)).collect();
        (*diffs.iter().max().unwrap_or(&0), diffs.iter().map(|&d| f64::from(d)).sum::<f64>() / diffs.len() as f64)
    }

    #[test]
    fn encoded_frames_decode_at_their_timestamps_within_the_error_bound() {
        let dir = tempfile::tempdir().unwrap();
        for (textured, max_bound, mean_bound, w, h) in
            [(false, 16, 3.0, 64, 48), (true, 48, 9.0, 64, 48), (false, 16, 3.0, 128, 96)]
        {
            let input = frames(12, w, h, textured);
            let path = dir.path().join(format!("v{textured}{w}.mp4"));
            let encoded = encode_mp4(&input, 30, &path).unwrap();
            // SVT-AV1 1.4 (Debian 12) refuses frames under 64 px a side; H.264 takes them.
            let expected = if w.min(h) >= 64 { "libsvtav1" } else { "libx264" };
            assert_eq!(encoded.encoder, expected, "{:?}", encoded.skipped);
            assert_eq!(encoded.frames, 12);
            eprintln!("encoded with {}; skipped: {:?}", encoded.encoder, encoded.skipped);
            let decoded = crate::video::decode_range(&path, 0.0, 10.0).unwrap();
            assert_eq!(decoded.len(), 12, "frame count");
            for (i, (d, f)) in decoded.iter().zip(&input).enumerate() {
                assert!((d.time - i as f64 / 30.0).abs() < 1e-9, "frame {i} at {}", d.time);
                let (max, mean) = max_error(&d.image, f);
                eprintln!("{} textured={textured} frame {i}: max {max}, mean {mean:.2}", encoded.encoder);
                assert!(max <= max_bound && mean <= mean_bound, "frame {i}: max {max} mean {mean}");
            }
            // lerobot's rule finds every frame at i / fps within 1e-4 s.
            let queries: Vec<f64> = (0..12).map(|i| f64::from(i) / 30.0).collect();
            assert_eq!(crate::video::frames_at(&path, &queries, 1e-4).unwrap().len(), 12);
        }
        let odd = encode_mp4(&frames(2, 63, 48, false), 30, &dir.path().join("odd.mp4"));
        assert!(matches!(odd, Err(DatasetError::InvalidInput(_))), "{odd:?}");
        assert!(!dir.path().join("odd.mp4").exists());
    }
}
