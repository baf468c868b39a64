//! Exact stats against numpy (fixtures/dataset/stats_golden.json, made by gen_stats_fixture.py), shard
//! merging, and normalisation round trips.

use proptest::prelude::*;
use serde_json::Value;
use trihands_dataset::action::DimKind;
use trihands_dataset::stats::{Normalizer, OutlierMode, Scaling, StatsAccumulator, StatsFile, quantile_sorted};

fn golden() -> Value {
    let text =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../fixtures/dataset/stats_golden.json"))
            .unwrap();
    serde_json::from_str(&text).unwrap()
}

fn vecf(v: &Value) -> Vec<f64> {
    v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect()
}

fn rows(g: &Value) -> Vec<Vec<f64>> {
    g["data"].as_array().unwrap().iter().map(vecf).collect()
}

#[test]
fn exact_stats_equal_numpy() {
    let g = golden();
    let data = rows(&g);
    let mut acc = StatsAccumulator::new(4);
    for r in &data {
        acc.push(r).unwrap();
    }
    let s = acc.finish(&[]).unwrap();
    assert_eq!(s.count, g["count"].as_u64().unwrap());
    for (name, got) in [
        ("min", &s.min),
        ("max", &s.max),
        ("mean", &s.mean),
        ("std", &s.std),
        ("q01", &s.q01),
        ("q10", &s.q10),
        ("q50", &s.q50),
        ("q90", &s.q90),
        ("q99", &s.q99),
    ] {
        let want = vecf(&g[name]);
        for (d, (a, b)) in got.iter().zip(&want).enumerate() {
            assert!((a - b).abs() <= 1e-9 * b.abs().max(1.0), "{name}[{d}]: {a} vs numpy {b}");
        }
    }
}

#[test]
fn shard_merge_equals_single_pass() {
    let g = golden();
    let data = rows(&g);
    let mut single = StatsAccumulator::new(4);
    for r in &data {
        single.push(r).unwrap();
    }
    let mut merged = StatsAccumulator::new(4);
    // Shards in reverse order, to show order does not matter.
    for shard in g["shards"].as_array().unwrap().iter().rev() {
        let (a, b) = (shard[0].as_u64().unwrap() as usize, shard[1].as_u64().unwrap() as usize);
        let mut acc = StatsAccumulator::new(4);
        for r in &data[a..b] {
            acc.push(r).unwrap();
        }
        merged.merge(&acc).unwrap();
    }
    assert_eq!(merged.finish(&[]).unwrap(), single.finish(&[]).unwrap());
}

#[test]
fn untracked_dims_and_errors() {
    let mut acc = StatsAccumulator::with_quantile_dims(&[true, false]);
    let mut other = StatsAccumulator::with_quantile_dims(&[true, false]);
    for i in 0..100 {
        let r = [i as f64, (i as f64) * 0.5];
        if i < 40 { acc.push(&r).unwrap() } else { other.push(&r).unwrap() }
    }
    acc.merge(&other).unwrap();
    let s = acc.finish(&[]).unwrap();
    assert!((s.mean[1] - 24.75).abs() < 1e-12);
    assert!(s.q50[1].is_nan() && (s.q50[0] - 49.5).abs() < 1e-12);
    assert!(acc.push(&[1.0]).is_err());
    assert!(acc.push(&[f64::NAN, 1.0]).is_err());
    assert!(acc.merge(&StatsAccumulator::new(2)).is_err());
    assert!(StatsAccumulator::new(2).finish(&[]).is_err());
    assert_eq!(quantile_sorted(&[1.0, 2.0, 3.0, 4.0], 0.5), Some(2.5));
    assert_eq!(quantile_sorted(&[], 0.5), None);
}

fn normalizer(mode: OutlierMode, scaling: Scaling) -> (Normalizer, Vec<Vec<f64>>) {
    let data = rows(&golden());
    let mut acc = StatsAccumulator::new(4);
    for r in &data {
        acc.push(r).unwrap();
    }
    let kinds = [DimKind::Position, DimKind::Position, DimKind::Rotation, DimKind::Position];
    (Normalizer::new(acc.finish(&[]).unwrap(), &kinds, mode, scaling).unwrap(), data)
}

#[test]
fn normalisation_round_trips_and_modes() {
    for scaling in [Scaling::MeanCentred, Scaling::Quantile] {
        let (drop, data) = normalizer(OutlierMode::Drop, scaling);
        let (clip, _) = normalizer(OutlierMode::Clip, scaling);
        let mut kept = 0;
        for r in &data {
            let mut y = r.clone();
            drop.normalize(&mut y);
            assert_eq!(y[2], r[2], "rotations are untouched");
            let mut back = y.clone();
            drop.denormalize(&mut back);
            for (a, b) in back.iter().zip(r) {
                assert!((a - b).abs() < 1e-9, "{a} vs {b}");
            }
            let mut c = r.clone();
            clip.normalize(&mut c);
            assert!(c.iter().all(|v| (-1.0..=1.0).contains(v) || v == &r[2]));
            if drop.keeps(r) {
                kept += 1;
                assert!(y[0].abs() <= 1.0 + 1e-12 && y[1].abs() <= 1.0 + 1e-12);
                for (a, b) in c.iter().zip(&y) {
                    assert!((a - b).abs() < 1e-12, "clip changes nothing inside the range");
                }
            }
            assert!(clip.keeps(r));
        }
        // Three position dims each lose ~2% at the tails (dim 3 is mostly constant with outliers above).
        assert!(kept > data.len() * 9 / 10 && kept < data.len(), "kept {kept}");
    }
    let (n, _) = normalizer(OutlierMode::Clip, Scaling::MeanCentred);
    // Mean maps to 0 under mean-centring.
    let mut m = n.stats.mean.clone();
    n.normalize(&mut m);
    assert!(m[0].abs() < 1e-12 && m[1].abs() < 1e-12);
}

#[test]
fn stats_file_round_trip_records_mode() {
    let (n, _) = normalizer(OutlierMode::Drop, Scaling::Quantile);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("stats.json");
    let file = StatsFile::new("robot", "action", n);
    file.save(&path).unwrap();
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(text.contains("\"mode\": \"drop\"") && text.contains("\"scaling\": \"quantile\""));
    let back = StatsFile::load(&path).unwrap();
    assert_eq!(back.features["action"].center, file.features["action"].center);
    assert_eq!(back.features["action"].half_range, file.features["action"].half_range);
    std::fs::write(&path, "{\"format\": 3").unwrap();
    assert!(matches!(StatsFile::load(&path), Err(trihands_dataset::DatasetError::Json { .. })));
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// normalise → denormalise is the identity to 1e-9 (drop mode: no clamping).
    #[test]
    fn round_trip_prop(xs in prop::collection::vec(prop::array::uniform3(-5.0f64..5.0), 2..50), probe in prop::array::uniform3(-50.0f64..50.0)) {
        let mut acc = StatsAccumulator::new(3);
        for x in &xs { acc.push(x).unwrap(); }
        let kinds = [DimKind::Position, DimKind::Grasp, DimKind::Position];
        for scaling in [Scaling::MeanCentred, Scaling::Quantile] {
            let n = Normalizer::new(acc.finish(&[]).unwrap(), &kinds, OutlierMode::Drop, scaling).unwrap();
            let mut y = probe.to_vec();
            n.normalize(&mut y);
            n.denormalize(&mut y);
            for (a, b) in y.iter().zip(&probe) {
                prop_assert!((a - b).abs() < 1e-9 * b.abs().max(1.0));
            }
        }
    }

    /// Shard merges give bit-identical stats for any split.
    #[test]
    fn merge_prop(xs in prop::collection::vec(prop::array::uniform2(-1e3f64..1e3), 1..80), cut in 0usize..80) {
        let cut = cut.min(xs.len());
        let mut single = StatsAccumulator::new(2);
        for x in &xs { single.push(x).unwrap(); }
        let (mut a, mut b) = (StatsAccumulator::new(2), StatsAccumulator::new(2));
        for x in &xs[..cut] { a.push(x).unwrap(); }
        for x in &xs[cut..] { b.push(x).unwrap(); }
        b.merge(&a).unwrap();
        prop_assert_eq!(b.finish(&[]).unwrap(), single.finish(&[]).unwrap());
    }
}
