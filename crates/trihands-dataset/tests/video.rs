//! Video features (crate feature `video`): lerobot-tiny's AV1 head camera decoded by timestamp, against the
//! PyAV golden of fixtures/dataset/gen_video_golden.py; without the feature, a typed `Unsupported` error.

use std::path::{Path, PathBuf};

use trihands_dataset::DatasetError;
use trihands_dataset::lerobot::LeRobotDataset;
use trihands_dataset::video::DEFAULT_TOLERANCE_S;

const KEY: &str = "observation.images.head";

fn fixture(name: &str) -> PathBuf {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../fixtures/dataset")).join(name)
}

#[cfg(not(feature = "video"))]
#[test]
fn without_the_feature_decoding_is_unsupported() {
    let ds = LeRobotDataset::open(&fixture("lerobot-tiny")).unwrap();
    let (path, queries) = ds.video_queries(KEY, 1).unwrap();
    assert!(path.ends_with("videos/observation.images.head/chunk-000/file-000.mp4"));
    assert_eq!(queries.len(), 35);
    assert!((queries[0] - 40.0 / 30.0).abs() < 1e-9);
    match ds.video_frames(KEY, 0, DEFAULT_TOLERANCE_S) {
        Err(DatasetError::Unsupported { message, .. }) => assert!(message.contains("`video` feature")),
        other => panic!("{other:?}"),
    }
}

#[cfg(feature = "video")]
mod decoding {
    use trihands_dataset::lerobot::Column;
    use trihands_dataset::trainset::{BuildConfig, RobotImportConfig, import_robot};
    use trihands_dataset::video::{decode_range, frames_at, match_queries};

    use super::*;

    /// Largest difference allowed between a channel of one pixel here (Debian 12's FFmpeg 5.1 swscale) and in
    /// PyAV 18.1 (its bundled FFmpeg 8): AV1 decoding is bit-exact by specification, so only the YUV 4:2:0 →
    /// RGB24 conversion can differ, by the rounding of swscale's fixed-point paths (C vs SIMD, versions), which
    /// moves a channel by at most one level. Measured on these fixtures: 0 (identical) for every stored pixel
    /// and every mean. A wrong colour matrix (BT.709 for BT.601) or range would move saturated channels by
    /// many levels; a wrong frame is caught by the frame times, compared exactly.
    const PIXEL_TOLERANCE: i32 = 1;
    /// Largest difference of a per-frame channel mean: one level on every pixel.
    const MEAN_TOLERANCE: f64 = 1.0;

    fn golden() -> serde_json::Value {
        let text = std::fs::read_to_string(fixture("video_golden.json")).unwrap();
        serde_json::from_str(&text).unwrap()
    }

    fn check_dataset(name: &str, g: &serde_json::Value) -> (i32, f64) {
        let ds = LeRobotDataset::open(&fixture(name)).unwrap();
        let episodes = g["datasets"][name].as_array().unwrap();
        assert_eq!(episodes.len(), ds.episodes.len());
        let (mut worst_px, mut worst_mean) = (0i32, 0f64);
        for (e, ge) in episodes.iter().enumerate() {
            let (path, queries) = ds.video_queries(KEY, e).unwrap();
            assert!(path.ends_with(ge["video"].as_str().unwrap()), "{}", path.display());
            let frames = ds.video_frames(KEY, e, DEFAULT_TOLERANCE_S).unwrap();
            let gf = ge["frames"].as_array().unwrap();
            // The frame lerobot's rule picks for each query is the one PyAV's frames gave: same time.
            let all = decode_range(&path, 0.0, f64::INFINITY).unwrap();
            let times: Vec<f64> = all.iter().map(|f| f.time).collect();
            let picks = match_queries(&path, &times, &queries, DEFAULT_TOLERANCE_S).unwrap();
            for (k, (&i, want)) in picks.iter().zip(gf).enumerate() {
                assert_eq!(times[i], want["time"].as_f64().unwrap(), "{name} ep {e} frame {k}: frame time");
                assert_eq!(all[i].image, frames[k]);
            }
            assert_eq!(frames.len(), ds.episodes[e].length);
            assert_eq!(frames.len(), gf.len());
            for (k, (img, want)) in frames.iter().zip(gf).enumerate() {
                assert_eq!(queries[k], want["query"].as_f64().unwrap(), "{name} ep {e} frame {k}: query time");
                assert_eq!((img.width(), img.height()), (64, 48));
                for c in 0..3 {
                    let mean = img.pixels().map(|p| f64::from(p[c])).sum::<f64>() / (64.0 * 48.0);
                    let d = (mean - want["mean"][c].as_f64().unwrap()).abs();
                    worst_mean = worst_mean.max(d);
                    assert!(
                        d <= MEAN_TOLERANCE,
                        "{name} ep {e} frame {k} channel {c}: mean {mean} vs {}",
                        want["mean"][c]
                    );
                }
                for px in want["pixels"].as_array().unwrap() {
                    let v: Vec<i64> = px.as_array().unwrap().iter().map(|x| x.as_i64().unwrap()).collect();
                    let got = img.get_pixel(v[1] as u32, v[0] as u32);
                    for c in 0..3 {
                        let d = (i32::from(got[c]) - v[2 + c] as i32).abs();
                        worst_px = worst_px.max(d);
                        assert!(d <= PIXEL_TOLERANCE, "{name} ep {e} frame {k} pixel {v:?}: {got:?}");
                    }
                }
            }
        }
        (worst_px, worst_mean)
    }

    #[test]
    fn v30_single_mp4_matches_pyav() {
        let (px, mean) = check_dataset("lerobot-tiny", &golden());
        eprintln!("lerobot-tiny: worst pixel difference {px}, worst mean difference {mean:.4}");
    }

    #[test]
    fn v21_mp4_per_episode_matches_pyav() {
        let (px, mean) = check_dataset("lerobot-tiny-v21", &golden());
        eprintln!("lerobot-tiny-v21: worst pixel difference {px}, worst mean difference {mean:.4}");
    }

    #[test]
    fn video_column_feeds_the_robot_import() {
        let mut ds = LeRobotDataset::open(&fixture("lerobot-tiny")).unwrap();
        let direct = ds.video_frames(KEY, 2, DEFAULT_TOLERANCE_S).unwrap();
        ds.decode_video_column(KEY, DEFAULT_TOLERANCE_S).unwrap();
        assert_eq!(ds.feature(KEY).unwrap().dtype, "image");
        let Some(Column::Image(cells)) = ds.frames.columns.get(KEY) else { panic!("no image column") };
        assert_eq!(cells.len(), 120);
        let row = ds.episodes[2].from + 7;
        let img = trihands_dataset::image::decode_image(&cells[row].bytes, "head").unwrap();
        assert_eq!(img, direct[7]);
        let import = RobotImportConfig { carry: vec![KEY.into()], ..RobotImportConfig::default() };
        let set = import_robot(&ds, &import, &BuildConfig::default()).unwrap();
        let Some(Column::Image(carried)) = set.dataset.frames.columns.get(KEY) else { panic!("not carried") };
        assert_eq!(carried.len(), set.len());
        let dir = tempfile::tempdir().unwrap();
        set.write(&dir.path().join("robot")).unwrap();
        let back = trihands_dataset::TrainSet::open(&dir.path().join("robot")).unwrap();
        assert_eq!(back.dataset.frames.columns.get(KEY), set.dataset.frames.columns.get(KEY));
    }

    #[test]
    fn queries_off_the_frame_grid_and_bad_files_are_typed_errors() {
        let ds = LeRobotDataset::open(&fixture("lerobot-tiny")).unwrap();
        let (path, _) = ds.video_queries(KEY, 0).unwrap();
        // Half-way between frames 3 and 4.
        match frames_at(&path, &[3.5 / 30.0], DEFAULT_TOLERANCE_S) {
            Err(DatasetError::FrameNotFound { nearest: Some(t), .. }) => {
                assert!((t - 3.0 / 30.0).abs() < 1e-9 || (t - 4.0 / 30.0).abs() < 1e-9)
            }
            other => panic!("{other:?}"),
        }
        // Past the end of the video.
        assert!(matches!(frames_at(&path, &[10.0], DEFAULT_TOLERANCE_S), Err(DatasetError::FrameNotFound { .. })));
        assert!(matches!(frames_at(&path, &[f64::NAN], DEFAULT_TOLERANCE_S), Err(DatasetError::InvalidInput(_))));
        let dir = tempfile::tempdir().unwrap();
        assert!(matches!(frames_at(&dir.path().join("none.mp4"), &[0.0], 1e-4), Err(DatasetError::Io { .. })));
        let junk = dir.path().join("junk.mp4");
        std::fs::write(&junk, b"this is not an mp4 file at all").unwrap();
        assert!(matches!(frames_at(&junk, &[0.0], 1e-4), Err(DatasetError::Video { .. })));
        // A truncated mp4 loses its last frames: a query there is an error, not a wrong frame.
        let bytes = std::fs::read(&path).unwrap();
        let cut = dir.path().join("cut.mp4");
        std::fs::write(&cut, &bytes[..bytes.len() / 3]).unwrap();
        let last = 119.0 / 30.0;
        assert!(matches!(
            frames_at(&cut, &[last], 1e-4),
            Err(DatasetError::FrameNotFound { .. } | DatasetError::Video { .. })
        ));
        assert!(matches!(ds.video_queries("observation.state", 0), Err(DatasetError::InvalidInput(_))));
    }
}
