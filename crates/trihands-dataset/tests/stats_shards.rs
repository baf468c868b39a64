//! Sharded stats: shard states survive their file format, merge in any order to the single-pass stats bit for
//! bit (tracked and untracked dimensions), and bad shard sets or files are typed errors.

use std::path::Path;

use proptest::prelude::*;
use trihands_dataset::stats::{Shard, StatsAccumulator, StatsShard, merge_shards};
use trihands_dataset::trainset::{BuildConfig, HumanEpisode, build_human, shard_stats};
use trihands_dataset::{DatasetError, OutlierMode, Scaling, TrainSet};
use trihands_geometry::Pose;

fn set() -> TrainSet {
    let episodes: Vec<HumanEpisode> = (0..6)
        .map(|e| {
            let n = 31 + 5 * e;
            HumanEpisode {
                task: "t".into(),
                camera_from_tool: (0..n)
                    .map(|t| {
                        let s = t as f64 / 30.0 + 0.7 * e as f64;
                        let r = nalgebra::UnitQuaternion::from_euler_angles(0.3 * s, 0.1 * s.cos(), 0.0);
                        Pose::from_parts(nalgebra::Translation3::new(0.2 * s.sin(), 0.1 * s, 0.5 + 0.02 * e as f64), r)
                    })
                    .collect(),
                world_from_camera: vec![Pose::identity(); n],
                images: None,
            }
        })
        .collect();
    build_human(&episodes, 30, &BuildConfig::default(), serde_json::Value::Null).unwrap()
}

#[test]
fn merged_shards_equal_the_built_stats() {
    let set = set();
    for n in [1, 2, 3, 6, 10] {
        let mut shards: Vec<StatsShard> = (0..n)
            .map(|i| {
                let s = shard_stats(&set, Shard::new(i, n).unwrap(), OutlierMode::Clip, Scaling::MeanCentred).unwrap();
                StatsShard::from_bytes(&s.to_bytes().unwrap(), Path::new("mem")).unwrap()
            })
            .collect();
        assert_eq!(shards.iter().map(|s| s.header.samples).sum::<u64>(), set.len() as u64);
        shards.reverse();
        // Rotation entries are untracked (exact running sums): their mean and std must match bit for bit too.
        // (Compared as JSON: the untracked quantiles are NaN, which `==` never equals.)
        assert_eq!(merge_shards(&shards).unwrap().to_json().unwrap(), set.stats.to_json().unwrap(), "{n} shards");
    }
}

#[test]
fn shard_ranges_tile_and_parse() {
    for n in 1..9 {
        let mut next = 0;
        for i in 0..n {
            let r = Shard::new(i, n).unwrap().range(20);
            assert_eq!(r.start, next);
            assert!(r.len() == 20 / n || r.len() == 20 / n + 1);
            next = r.end;
        }
        assert_eq!(next, 20);
    }
    assert_eq!("2/5".parse::<Shard>().unwrap(), Shard { index: 2, count: 5 });
    assert_eq!(Shard { index: 2, count: 5 }.to_string(), "2/5");
    for bad in ["5/5", "-1/3", "1", "1/x", "0/0", ""] {
        assert!(matches!(bad.parse::<Shard>(), Err(DatasetError::InvalidInput(_))), "{bad}");
    }
    assert!(Shard::new(0, 0).is_err());
}

#[test]
fn bad_shard_sets_and_files_are_errors() {
    let set = set();
    let s = |i, n, mode| shard_stats(&set, Shard::new(i, n).unwrap(), mode, Scaling::MeanCentred).unwrap();
    let msg = |r: Result<_, DatasetError>| r.err().map(|e| e.to_string()).unwrap_or_default();
    assert!(msg(merge_shards(&[s(0, 3, OutlierMode::Clip), s(2, 3, OutlierMode::Clip)])).contains("missing: 1/3"));
    assert!(msg(merge_shards(&[s(0, 2, OutlierMode::Clip), s(0, 2, OutlierMode::Clip)])).contains("twice"));
    assert!(msg(merge_shards(&[s(0, 2, OutlierMode::Clip), s(1, 2, OutlierMode::Drop)])).contains("does not belong"));
    assert!(msg(merge_shards(&[s(0, 2, OutlierMode::Clip), s(1, 3, OutlierMode::Clip)])).contains("does not belong"));
    assert!(merge_shards(&[]).is_err());

    let bytes = s(0, 1, OutlierMode::Clip).to_bytes().unwrap();
    let p = Path::new("x.state");
    for cut in [0, 10, 30, bytes.len() / 2, bytes.len() - 1] {
        assert!(StatsShard::from_bytes(&bytes[..cut], p).is_err(), "cut at {cut}");
    }
    let mut longer = bytes.clone();
    longer.push(0);
    assert!(StatsShard::from_bytes(&longer, p).is_err());
    assert!(matches!(StatsShard::from_bytes(b"hello", p), Err(DatasetError::Unsupported { .. })));
    // A corrupt length prefix is refused before anything is allocated.
    let acc = StatsAccumulator::new(1);
    let mut raw = acc.to_bytes();
    raw[..8].copy_from_slice(&u64::MAX.to_le_bytes());
    assert!(StatsAccumulator::from_bytes(&raw).is_err());

    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("s.state");
    let one = s(0, 1, OutlierMode::Drop);
    one.save(&path).unwrap();
    assert_eq!(StatsShard::load(&path).unwrap(), one);
    assert!(matches!(StatsShard::load(&dir.path().join("none")), Err(DatasetError::Io { .. })));
}

proptest! {
    /// Untracked dimensions (exact sums) and tracked ones merge bit-identically for any split and order.
    #[test]
    fn untracked_merge_prop(xs in prop::collection::vec(prop::array::uniform3(-1e6f64..1e6), 1..120),
                            cuts in prop::collection::vec(0usize..120, 0..4)) {
        let track = [false, true, false];
        let mut single = StatsAccumulator::with_quantile_dims(&track);
        for x in &xs {
            single.push(x).unwrap();
        }
        let mut cuts: Vec<usize> = cuts.into_iter().map(|c| c % (xs.len() + 1)).collect();
        cuts.push(0);
        cuts.push(xs.len());
        cuts.sort_unstable();
        let mut parts: Vec<StatsAccumulator> = cuts.windows(2).map(|w| {
            let mut a = StatsAccumulator::with_quantile_dims(&track);
            for x in &xs[w[0]..w[1]] {
                a.push(x).unwrap();
            }
            StatsAccumulator::from_bytes(&a.to_bytes()).unwrap()
        }).collect();
        parts.reverse();
        let mut merged = StatsAccumulator::with_quantile_dims(&track);
        for p in &parts {
            merged.merge(p).unwrap();
        }
        // Bit patterns, since untracked quantiles are NaN.
        let bits = |a: &StatsAccumulator| {
            let f = a.finish(&[]).unwrap();
            [f.min, f.max, f.mean, f.std, f.q01, f.q50, f.q99].concat().iter().map(|v| v.to_bits()).collect::<Vec<_>>()
        };
        prop_assert_eq!(bits(&merged), bits(&single));
    }
}
