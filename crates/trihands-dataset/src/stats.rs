//! Streaming, mergeable statistics with exact quantiles, and the invertible normaliser.
//!
//! # Statistics
//! [`StatsAccumulator`] takes action (or state) vectors one at a time or a chunk set at a time, and two
//! accumulators [`merge`](StatsAccumulator::merge) into one, so shards built on different machines reduce to
//! the same result as a single pass. Quantiles are **exact** and equal numpy's default
//! (`np.percentile(x, q, method="linear")`): the accumulator keeps every value of each tracked dimension,
//! quantised to `f32` (the precision trihands and lerobot store actions at; 4 bytes per value per dimension,
//! 360 MB for 1M frames × 30 steps × 3 position dimensions), and [`finish`](StatsAccumulator::finish) sorts
//! them. Mean and standard deviation (population, `ddof = 0`, like numpy and lerobot) are then computed over
//! the sorted values, so they do not depend on the order (or sharding) in which values arrived: merged stats are
//! bit-identical to single-pass stats. Dimensions kept without quantiles (rotation entries, grasp) use exact
//! sums (Shewchuk partials, correctly rounded at the end), so they too merge bit-identically. No approximate
//! sketch is offered.
//!
//! # Sharded passes
//! [`StatsAccumulator::to_bytes`] / [`from_bytes`](StatsAccumulator::from_bytes) serialise the state;
//! [`StatsShard`] is that state plus a header (source, feature, dimension names and kinds, outlier mode,
//! scaling, which [`Shard`] `i/n`) as a file, and [`merge_shards`] checks that all `n` shards are there exactly
//! once and agree, then finishes them into the [`StatsFile`] one pass would have written.
//!
//! # Normalisation
//! Per source dataset (human and robot separately), only [`DimKind::Position`] dimensions are normalised;
//! rotation entries (already in [−1, 1]) and the ternary grasp are left untouched, as the paper does.
//! [`Scaling::MeanCentred`] (default, the paper's recipe) subtracts the mean and divides by
//! `max(q99 − mean, mean − q01)`, so the 1st–99th percentile range lands inside ±1 with the mean at 0;
//! [`Scaling::Quantile`] is lerobot's `QUANTILES` mode, `2 (x − q01) / (q99 − q01) − 1`.
//! Values outside the percentile range are handled by [`OutlierMode`]: `Clip` clamps normalised values to
//! ±1 (the paper's "filtering" read as clipping), `Drop` leaves values unclamped and reports samples with any
//! position outside `[q01, q99]` through [`Normalizer::keeps`]; training sets apply it with
//! [`TrainSet::sample_filter`](crate::trainset::TrainSet::sample_filter), whose kept indices the samplers draw
//! from (the paper's "filtering" read literally). lerobot itself does neither (no clipping). The mode and scaling are written
//! into the JSON stats file. [`Normalizer::denormalize`] inverts [`Normalizer::normalize`] exactly up to
//! rounding (values that `Clip` clamped come back as the percentile bound).

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::action::DimKind;
use crate::chunk::Chunks;
use crate::error::{DatasetError, Result};
use crate::io_util::write_atomic;

/// Serde for `Vec<f64>` where non-finite entries are written as JSON `null` and read back as NaN.
mod nullable {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(v: &[f64], s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq(v.iter().map(|x| if x.is_finite() { Some(*x) } else { None }))
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f64>, D::Error> {
        let v: Vec<Option<f64>> = Vec::deserialize(d)?;
        Ok(v.into_iter().map(|x| x.unwrap_or(f64::NAN)).collect())
    }
}

/// The quantiles lerobot stores (`DEFAULT_QUANTILES`).
pub const QUANTILES: [f64; 5] = [0.01, 0.10, 0.50, 0.90, 0.99];

/// Streaming per-dimension statistics whose state merges across shards.
#[derive(Clone, Debug, PartialEq)]
pub struct StatsAccumulator {
    dim: usize,
    count: u64,
    min: Vec<f64>,
    max: Vec<f64>,
    /// Kept values per tracked dimension (`None` for dimensions without quantiles).
    values: Vec<Option<Vec<f32>>>,
    /// Exact sums and sums of squares for untracked dimensions.
    sums: Vec<ExactSums>,
}

/// The exact sum of `f64`s as non-overlapping partials (Shewchuk's algorithm, as in Python's `math.fsum`):
/// its correctly rounded [`total`](Self::total) does not depend on the order of the additions, so merged shard
/// sums equal single-pass sums bit for bit.
#[derive(Clone, Debug, Default, PartialEq)]
struct ExactSum {
    partials: Vec<f64>,
}

impl ExactSum {
    fn add(&mut self, mut x: f64) {
        let mut kept = 0;
        for j in 0..self.partials.len() {
            let mut y = self.partials[j];
            if x.abs() < y.abs() {
                std::mem::swap(&mut x, &mut y);
            }
            let hi = x + y;
            let lo = y - (hi - x);
            if lo != 0.0 {
                self.partials[kept] = lo;
                kept += 1;
            }
            x = hi;
        }
        self.partials.truncate(kept);
        self.partials.push(x);
    }

    fn add_all(&mut self, other: &ExactSum) {
        for &p in &other.partials {
            self.add(p);
        }
    }

    /// The exact sum rounded to nearest (ties to even), from the partials in increasing magnitude.
    fn total(&self) -> f64 {
        let p = &self.partials;
        let Some(mut n) = p.len().checked_sub(1) else { return 0.0 };
        let mut hi = p[n];
        let mut lo = 0.0;
        while n > 0 {
            let x = hi;
            n -= 1;
            let y = p[n];
            hi = x + y;
            lo = y - (hi - x);
            if lo != 0.0 {
                break;
            }
        }
        // Half-way case: the remaining partials push `lo` past the tie, so round away from `hi`.
        if n > 0 && ((lo < 0.0 && p[n - 1] < 0.0) || (lo > 0.0 && p[n - 1] > 0.0)) {
            let y = lo * 2.0;
            let x = hi + y;
            if y == x - hi {
                hi = x;
            }
        }
        hi
    }
}

/// Sum and sum of squares of one untracked dimension. Inputs are `f32`s, so their squares are exact in `f64`.
#[derive(Clone, Debug, Default, PartialEq)]
struct ExactSums {
    sum: ExactSum,
    sum_sq: ExactSum,
}

fn neumaier(acc: &mut [f64; 4], x: f64, slot: usize) {
    let (s, c) = (acc[slot], acc[slot + 1]);
    let t = s + x;
    let comp = if s.abs() >= x.abs() { (s - t) + x } else { (x - t) + s };
    acc[slot] = t;
    acc[slot + 1] = c + comp;
}

/// numpy's `_lerp` (numpy ≥ 1.22): `a + (b − a)·t`, computed from `b` when `t ≥ 0.5`.
fn lerp(a: f64, b: f64, t: f64) -> f64 {
    let diff = b - a;
    if t >= 0.5 { b - diff * (1.0 - t) } else { a + diff * t }
}

/// numpy's linear-interpolation quantile of sorted, non-empty data; `q` in [0, 1].
pub fn quantile_sorted(sorted: &[f64], q: f64) -> Option<f64> {
    if sorted.is_empty() || !(0.0..=1.0).contains(&q) {
        return None;
    }
    let h = (sorted.len() - 1) as f64 * q;
    let lo = h.floor();
    let t = h - lo;
    let i = lo as usize;
    let a = *sorted.get(i)?;
    let b = *sorted.get(i + 1).unwrap_or(&a);
    Some(lerp(a, b, t))
}

impl StatsAccumulator {
    /// An accumulator for `dim`-vectors that keeps quantiles for every dimension.
    pub fn new(dim: usize) -> Self {
        Self::with_quantile_dims(&vec![true; dim])
    }

    /// An accumulator keeping exact quantiles only where `track[d]` is true (the others get count, min, max,
    /// mean and std from exact running sums, and NaN quantiles).
    pub fn with_quantile_dims(track: &[bool]) -> Self {
        let dim = track.len();
        Self {
            dim,
            count: 0,
            min: vec![f64::INFINITY; dim],
            max: vec![f64::NEG_INFINITY; dim],
            values: track.iter().map(|&t| if t { Some(Vec::new()) } else { None }).collect(),
            sums: vec![ExactSums::default(); dim],
        }
    }

    /// Vector dimension.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Vectors seen so far.
    pub fn count(&self) -> u64 {
        self.count
    }

    /// Adds one vector; errors on a wrong length or a non-finite value (nothing is added then).
    pub fn push(&mut self, x: &[f64]) -> Result<()> {
        if x.len() != self.dim {
            return Err(DatasetError::InvalidInput(format!("stats of {}-vectors got {} values", self.dim, x.len())));
        }
        if x.iter().any(|v| !v.is_finite()) {
            return Err(DatasetError::InvalidInput("stats input holds a non-finite value".into()));
        }
        for (d, &v) in x.iter().enumerate() {
            let v = v as f32;
            let vf = f64::from(v);
            self.min[d] = self.min[d].min(vf);
            self.max[d] = self.max[d].max(vf);
            match &mut self.values[d] {
                Some(vals) => vals.push(v),
                None => {
                    self.sums[d].sum.add(vf);
                    self.sums[d].sum_sq.add(vf * vf);
                }
            }
        }
        self.count += 1;
        Ok(())
    }

    /// Adds every non-padded step of every chunk.
    pub fn push_chunks(&mut self, chunks: &Chunks) -> Result<()> {
        if chunks.dim != self.dim {
            return Err(DatasetError::InvalidInput(format!(
                "stats of {}-vectors got {}-d chunks",
                self.dim, chunks.dim
            )));
        }
        for (step, pad) in chunks.actions.chunks_exact(chunks.dim).zip(&chunks.is_pad) {
            if !pad {
                self.push(step)?;
            }
        }
        Ok(())
    }

    /// Merges another shard's state into this one.
    pub fn merge(&mut self, other: &StatsAccumulator) -> Result<()> {
        let same_tracking = self.values.iter().zip(&other.values).all(|(a, b)| a.is_some() == b.is_some());
        if other.dim != self.dim || !same_tracking {
            return Err(DatasetError::InvalidInput("merging stats of different shapes".into()));
        }
        self.count += other.count;
        for d in 0..self.dim {
            self.min[d] = self.min[d].min(other.min[d]);
            self.max[d] = self.max[d].max(other.max[d]);
            if let (Some(a), Some(b)) = (&mut self.values[d], &other.values[d]) {
                a.extend_from_slice(b);
            }
            self.sums[d].sum.add_all(&other.sums[d].sum);
            self.sums[d].sum_sq.add_all(&other.sums[d].sum_sq);
        }
        Ok(())
    }

    /// The state as bytes (little-endian; see [`StatsShard`] for the file around it): dimension and count,
    /// then per dimension min, max and either the kept `f32` values or the partials of the exact sums.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = Vec::new();
        put_u64(&mut out, self.dim as u64);
        put_u64(&mut out, self.count);
        for d in 0..self.dim {
            out.extend_from_slice(&self.min[d].to_le_bytes());
            out.extend_from_slice(&self.max[d].to_le_bytes());
            match &self.values[d] {
                Some(vals) => {
                    out.push(1);
                    put_u64(&mut out, vals.len() as u64);
                    for v in vals {
                        out.extend_from_slice(&v.to_le_bytes());
                    }
                }
                None => {
                    out.push(0);
                    for sum in [&self.sums[d].sum, &self.sums[d].sum_sq] {
                        put_u64(&mut out, sum.partials.len() as u64);
                        for p in &sum.partials {
                            out.extend_from_slice(&p.to_le_bytes());
                        }
                    }
                }
            }
        }
        out
    }

    /// Reads [`Self::to_bytes`]; truncated, oversized or inconsistent input is an error (the message says
    /// where), never a panic.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self> {
        let mut r = ByteReader { bytes, pos: 0 };
        let acc = Self::read(&mut r).map_err(DatasetError::InvalidInput)?;
        if r.pos != bytes.len() {
            return Err(DatasetError::InvalidInput(format!(
                "stats state: {} trailing bytes after byte {}",
                bytes.len() - r.pos,
                r.pos
            )));
        }
        Ok(acc)
    }

    fn read(r: &mut ByteReader<'_>) -> std::result::Result<Self, String> {
        let dim = r.len(17)?;
        let count = r.u64()?;
        let mut acc = Self::with_quantile_dims(&vec![false; dim]);
        acc.count = count;
        for d in 0..dim {
            acc.min[d] = r.f64()?;
            acc.max[d] = r.f64()?;
            match r.u8()? {
                1 => {
                    let n = r.len(4)?;
                    if n as u64 != count {
                        return Err(format!("stats state: dimension {d} keeps {n} values for a count of {count}"));
                    }
                    let mut vals = Vec::with_capacity(n);
                    for _ in 0..n {
                        vals.push(f32::from_le_bytes(r.take::<4>()?));
                    }
                    acc.values[d] = Some(vals);
                }
                0 => {
                    let sums = &mut acc.sums[d];
                    for sum in [&mut sums.sum, &mut sums.sum_sq] {
                        let n = r.len(8)?;
                        for _ in 0..n {
                            sum.partials.push(r.f64()?);
                        }
                    }
                }
                t => return Err(format!("stats state: dimension {d} has tracking flag {t} (expected 0 or 1)")),
            }
        }
        Ok(acc)
    }

    /// Final statistics (sorts the kept values). Errors when nothing was pushed.
    pub fn finish(&self, names: &[String]) -> Result<FeatureStats> {
        if self.count == 0 {
            return Err(DatasetError::InvalidInput("statistics of an empty set".into()));
        }
        let n = self.count as f64;
        let mut stats = FeatureStats {
            names: names.to_vec(),
            count: self.count,
            min: self.min.clone(),
            max: self.max.clone(),
            mean: vec![0.0; self.dim],
            std: vec![0.0; self.dim],
            q01: vec![f64::NAN; self.dim],
            q10: vec![f64::NAN; self.dim],
            q50: vec![f64::NAN; self.dim],
            q90: vec![f64::NAN; self.dim],
            q99: vec![f64::NAN; self.dim],
        };
        for d in 0..self.dim {
            match &self.values[d] {
                Some(vals) => {
                    let mut sorted: Vec<f64> = vals.iter().map(|&v| f64::from(v)).collect();
                    sorted.sort_unstable_by(f64::total_cmp);
                    let mut acc = [0.0; 4];
                    for &v in &sorted {
                        neumaier(&mut acc, v, 0);
                    }
                    let mean = (acc[0] + acc[1]) / n;
                    let mut acc2 = [0.0; 4];
                    for &v in &sorted {
                        neumaier(&mut acc2, (v - mean) * (v - mean), 0);
                    }
                    stats.mean[d] = mean;
                    stats.std[d] = ((acc2[0] + acc2[1]) / n).sqrt();
                    let qs: Vec<f64> =
                        QUANTILES.iter().map(|&q| quantile_sorted(&sorted, q).unwrap_or(f64::NAN)).collect();
                    stats.q01[d] = qs[0];
                    stats.q10[d] = qs[1];
                    stats.q50[d] = qs[2];
                    stats.q90[d] = qs[3];
                    stats.q99[d] = qs[4];
                }
                None => {
                    let s = &self.sums[d];
                    let mean = s.sum.total() / n;
                    stats.mean[d] = mean;
                    stats.std[d] = (s.sum_sq.total() / n - mean * mean).max(0.0).sqrt();
                }
            }
        }
        Ok(stats)
    }
}

fn put_u64(out: &mut Vec<u8>, v: u64) {
    out.extend_from_slice(&v.to_le_bytes());
}

/// A bounds-checked little-endian cursor.
struct ByteReader<'a> {
    bytes: &'a [u8],
    pos: usize,
}

impl ByteReader<'_> {
    fn take<const N: usize>(&mut self) -> std::result::Result<[u8; N], String> {
        let end = self.pos.checked_add(N).filter(|&e| e <= self.bytes.len());
        let chunk = end.and_then(|e| self.bytes.get(self.pos..e)).ok_or_else(|| {
            format!("stats state truncated: {N} bytes wanted at byte {} of {}", self.pos, self.bytes.len())
        })?;
        let mut out = [0u8; N];
        out.copy_from_slice(chunk);
        self.pos += N;
        Ok(out)
    }

    fn u8(&mut self) -> std::result::Result<u8, String> {
        Ok(self.take::<1>()?[0])
    }

    fn u64(&mut self) -> std::result::Result<u64, String> {
        Ok(u64::from_le_bytes(self.take::<8>()?))
    }

    fn f64(&mut self) -> std::result::Result<f64, String> {
        Ok(f64::from_le_bytes(self.take::<8>()?))
    }

    /// A length prefix for items of at least `item` bytes each, refused when the rest cannot hold them (so a
    /// corrupt length never allocates).
    fn len(&mut self, item: usize) -> std::result::Result<usize, String> {
        let at = self.pos;
        let n = self.u64()?;
        let rest = (self.bytes.len() - self.pos) as u64;
        if n.checked_mul(item as u64).is_none_or(|b| b > rest) {
            return Err(format!("stats state: length {n} at byte {at} exceeds the {rest} bytes left"));
        }
        Ok(n as usize)
    }
}

/// Per-dimension statistics of one feature (the lerobot `stats.json` fields).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FeatureStats {
    /// Dimension names.
    pub names: Vec<String>,
    /// Number of vectors.
    pub count: u64,
    /// Minimum per dimension.
    #[serde(with = "nullable")]
    pub min: Vec<f64>,
    /// Maximum per dimension.
    #[serde(with = "nullable")]
    pub max: Vec<f64>,
    /// Mean per dimension.
    #[serde(with = "nullable")]
    pub mean: Vec<f64>,
    /// Population standard deviation per dimension.
    #[serde(with = "nullable")]
    pub std: Vec<f64>,
    /// 1st percentile (NaN where not tracked).
    #[serde(with = "nullable")]
    pub q01: Vec<f64>,
    /// 10th percentile.
    #[serde(with = "nullable")]
    pub q10: Vec<f64>,
    /// Median.
    #[serde(with = "nullable")]
    pub q50: Vec<f64>,
    /// 90th percentile.
    #[serde(with = "nullable")]
    pub q90: Vec<f64>,
    /// 99th percentile.
    #[serde(with = "nullable")]
    pub q99: Vec<f64>,
}

/// What happens to values outside the 1st–99th percentile range.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OutlierMode {
    /// Clamp normalised values to ±1. Default.
    #[default]
    Clip,
    /// Keep values unclamped; [`Normalizer::keeps`] flags samples to drop.
    Drop,
}

/// How positions are mapped to ±1.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Scaling {
    /// `(x − mean) / max(q99 − mean, mean − q01)`: the paper's mean-centring. Default.
    #[default]
    MeanCentred,
    /// `2 (x − q01) / (q99 − q01) − 1`: lerobot's `QUANTILES`.
    Quantile,
}

/// Smallest half-range used as a divisor (lerobot's eps), so constant dimensions stay invertible.
pub const MIN_HALF_RANGE: f64 = 1e-8;

/// An invertible per-dimension normaliser for one feature of one source dataset.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Normalizer {
    /// Outlier handling.
    pub mode: OutlierMode,
    /// Scaling rule.
    pub scaling: Scaling,
    /// Kind of each dimension; only positions are normalised.
    pub kinds: Vec<DimKind>,
    /// Offset per dimension (0 for untouched dimensions).
    pub center: Vec<f64>,
    /// Divisor per dimension (1 for untouched dimensions).
    pub half_range: Vec<f64>,
    /// Lower bound of kept values (q01; NaN, i.e. unbounded, for untouched dimensions).
    #[serde(with = "nullable")]
    pub lower: Vec<f64>,
    /// Upper bound of kept values (q99; NaN for untouched dimensions).
    #[serde(with = "nullable")]
    pub upper: Vec<f64>,
    /// The statistics the normaliser was built from.
    pub stats: FeatureStats,
}

impl Normalizer {
    /// Builds a normaliser from statistics; position dimensions need finite q01/q99.
    pub fn new(stats: FeatureStats, kinds: &[DimKind], mode: OutlierMode, scaling: Scaling) -> Result<Self> {
        let dim = kinds.len();
        if stats.mean.len() != dim || stats.q01.len() != dim || stats.q99.len() != dim {
            return Err(DatasetError::InvalidInput(format!(
                "stats have {} dimensions, the action space {}",
                stats.mean.len(),
                dim
            )));
        }
        let mut center = vec![0.0; dim];
        let mut half_range = vec![1.0; dim];
        let mut lower = vec![f64::NAN; dim];
        let mut upper = vec![f64::NAN; dim];
        for d in 0..dim {
            if kinds[d] != DimKind::Position {
                continue;
            }
            let (q01, q99, mean) = (stats.q01[d], stats.q99[d], stats.mean[d]);
            if !(q01.is_finite() && q99.is_finite() && mean.is_finite()) {
                return Err(DatasetError::InvalidInput(format!("dimension {d} has no finite q01/q99/mean")));
            }
            let (c, h) = match scaling {
                Scaling::MeanCentred => (mean, (q99 - mean).max(mean - q01)),
                Scaling::Quantile => (0.5 * (q01 + q99), 0.5 * (q99 - q01)),
            };
            center[d] = c;
            half_range[d] = h.max(MIN_HALF_RANGE);
            lower[d] = q01;
            upper[d] = q99;
        }
        Ok(Self { mode, scaling, kinds: kinds.to_vec(), center, half_range, lower, upper, stats })
    }

    /// Normalises one vector in place.
    pub fn normalize(&self, x: &mut [f64]) {
        for (d, v) in x.iter_mut().enumerate().take(self.kinds.len()) {
            if self.kinds[d] == DimKind::Position {
                let y = (*v - self.center[d]) / self.half_range[d];
                *v = match self.mode {
                    OutlierMode::Clip => y.clamp(-1.0, 1.0),
                    OutlierMode::Drop => y,
                };
            }
        }
    }

    /// Inverts [`Self::normalize`] in place.
    pub fn denormalize(&self, y: &mut [f64]) {
        for (d, v) in y.iter_mut().enumerate().take(self.kinds.len()) {
            if self.kinds[d] == DimKind::Position {
                *v = *v * self.half_range[d] + self.center[d];
            }
        }
    }

    /// Whether a raw (unnormalised) vector lies inside `[q01, q99]` on every position dimension. In
    /// [`OutlierMode::Drop`] samples for which this is false are dropped; in `Clip` it is always true.
    pub fn keeps(&self, x: &[f64]) -> bool {
        self.keeps_values(|d| x.get(d).copied())
    }

    /// The drop rule over a vector given by element (`None` past its end).
    fn keeps_values(&self, value: impl Fn(usize) -> Option<f64>) -> bool {
        self.mode == OutlierMode::Clip
            || (0..self.kinds.len()).filter(|&d| self.kinds[d] == DimKind::Position).all(|d| {
                match (value(d), self.lower.get(d), self.upper.get(d)) {
                    (Some(v), Some(lo), Some(hi)) => v >= *lo && v <= *hi,
                    _ => false,
                }
            })
    }

    /// Like [`Self::keeps`] for an `f32` vector (the precision training sets store chunks at), without
    /// converting it first.
    pub fn keeps_f32(&self, x: &[f32]) -> bool {
        self.keeps_values(|d| x.get(d).map(|&v| f64::from(v)))
    }

    /// Whether every non-padded step of a flat chunk (`pad.len()` steps of `D` values, as stored in a
    /// training set's `action.chunk`) is kept. A chunk whose length is not `pad.len() · D` is not kept.
    pub fn keeps_flat_chunk(&self, chunk: &[f32], pad: &[bool]) -> bool {
        let d = self.kinds.len();
        chunk.len() == pad.len() * d
            && (self.mode == OutlierMode::Clip
                || chunk.chunks_exact(d.max(1)).zip(pad).all(|(step, &p)| p || self.keeps_f32(step)))
    }

    /// Whether every non-padded step of chunk `i` is kept.
    pub fn keeps_chunk(&self, chunks: &Chunks, i: usize) -> bool {
        (0..chunks.horizon).all(|k| {
            let padded = chunks.pad(i).and_then(|p| p.get(k)).copied().unwrap_or(true);
            padded || chunks.step(i, k).is_some_and(|s| self.keeps(s))
        })
    }
}

/// The trihands stats file: one normaliser per feature, plus where it came from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StatsFile {
    /// Always `"trihands-stats/1"`.
    pub format: String,
    /// Source dataset label (`"human"`, `"robot"`, a repo id…).
    pub source: String,
    /// `"exact"`: numpy-linear quantiles over all values.
    pub quantile_method: String,
    /// Normalisers by feature key (`"action"`, …).
    pub features: BTreeMap<String, Normalizer>,
}

/// Format tag of [`StatsFile`].
pub const STATS_FORMAT: &str = "trihands-stats/1";

impl StatsFile {
    /// A stats file with one feature.
    pub fn new(source: &str, feature: &str, normalizer: Normalizer) -> Self {
        let mut features = BTreeMap::new();
        features.insert(feature.to_string(), normalizer);
        Self { format: STATS_FORMAT.into(), source: source.into(), quantile_method: "exact".into(), features }
    }

    /// Serialises to pretty JSON (NaN quantiles of untracked dimensions become `null`).
    pub fn to_json(&self) -> Result<String> {
        serde_json::to_string_pretty(self).map_err(|e| DatasetError::InvalidInput(format!("stats to JSON: {e}")))
    }

    /// Writes the file atomically.
    pub fn save(&self, path: &Path) -> Result<()> {
        write_atomic(path, self.to_json()?.as_bytes())
    }

    /// Reads a stats file.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(crate::error::io_err(path))?;
        let file: StatsFile = serde_json::from_str(&text).map_err(|e| DatasetError::Json {
            path: path.into(),
            line: e.line(),
            message: e.to_string(),
        })?;
        if file.format != STATS_FORMAT {
            return Err(DatasetError::Unsupported {
                path: path.into(),
                message: format!("stats format {}", file.format),
            });
        }
        Ok(file)
    }
}

/// One of `count` shards of a job (`index` is 0-based), written `index/count` on command lines.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    /// This shard, `0..count`.
    pub index: usize,
    /// Number of shards.
    pub count: usize,
}

impl Shard {
    /// The single shard of an unsharded job.
    pub const WHOLE: Shard = Shard { index: 0, count: 1 };

    /// A shard; errors unless `count ≥ 1` and `index < count`.
    pub fn new(index: usize, count: usize) -> Result<Self> {
        if count == 0 || index >= count {
            return Err(DatasetError::InvalidInput(format!(
                "shard {index}/{count}: need at least one shard and a 0-based index below the count (0/{count} … {}/{count})",
                count.saturating_sub(1)
            )));
        }
        Ok(Self { index, count })
    }

    /// This shard's contiguous part of `0..n` (the parts of all shards tile `0..n` in order and differ in
    /// length by at most one).
    pub fn range(&self, n: usize) -> std::ops::Range<usize> {
        let cut = |i: usize| ((i as u128 * n as u128) / self.count.max(1) as u128) as usize;
        cut(self.index)..cut(self.index + 1)
    }
}

impl std::str::FromStr for Shard {
    type Err = DatasetError;

    /// Parses `i/n`, e.g. `0/4`.
    fn from_str(s: &str) -> Result<Self> {
        let bad = |why: &str| DatasetError::InvalidInput(format!("shard `{s}`: {why} (expected `i/n`, e.g. `0/4`)"));
        let (i, n) = s.split_once('/').ok_or_else(|| bad("no `/`"))?;
        let i: usize = i.trim().parse().map_err(|_| bad("the index is not a non-negative integer"))?;
        let n: usize = n.trim().parse().map_err(|_| bad("the count is not a non-negative integer"))?;
        if n == 0 {
            return Err(bad("the count must be at least 1"));
        }
        if i >= n {
            return Err(bad(&format!("the index is 0-based and must be below {n}")));
        }
        Ok(Self { index: i, count: n })
    }
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

/// Format tag of a [`StatsShard`] file.
pub const SHARD_FORMAT: &str = "trihands-stats-shard/2";
/// The tag of the shards of older trihands versions (no checksum; refused).
const SHARD_FORMAT_V1: &str = "trihands-stats-shard/1";

/// What a shard's stats state is about: enough to finish the merged accumulators into a [`StatsFile`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ShardHeader {
    /// [`SHARD_FORMAT`].
    pub format: String,
    /// Source dataset label ([`StatsFile::source`]).
    pub source: String,
    /// Feature key ([`StatsFile::features`]).
    pub feature: String,
    /// Dimension names.
    pub names: Vec<String>,
    /// Dimension kinds (which ones are normalised).
    pub kinds: Vec<DimKind>,
    /// Outlier mode of the final normaliser.
    pub mode: OutlierMode,
    /// Scaling rule of the final normaliser.
    pub scaling: Scaling,
    /// Which shard this is.
    pub shard: Shard,
    /// Samples (e.g. training-set rows) this shard covered.
    pub samples: u64,
}

/// One shard's streaming stats state: a [`ShardHeader`] and the [`StatsAccumulator`].
///
/// File layout: the line `trihands-stats-shard/2`, the line `sha256 <64 hex digits>` (the SHA-256 of
/// everything after that line), the header JSON's length as a little-endian `u64`, the header JSON, then
/// [`StatsAccumulator::to_bytes`]. Exact quantiles need every value, so the file holds 4 bytes per value of
/// each position dimension. [`StatsShard::from_bytes`] checks the checksum before parsing anything
/// ([`DatasetError::Checksum`]); shards of older trihands versions (`/1`, no checksum) are refused.
#[derive(Clone, Debug, PartialEq)]
pub struct StatsShard {
    /// What the state is about.
    pub header: ShardHeader,
    /// The state.
    pub accumulator: StatsAccumulator,
}

impl StatsShard {
    /// The file bytes.
    pub fn to_bytes(&self) -> Result<Vec<u8>> {
        let header = serde_json::to_vec(&self.header)
            .map_err(|e| DatasetError::InvalidInput(format!("stats shard header to JSON: {e}")))?;
        let mut body = Vec::new();
        put_u64(&mut body, header.len() as u64);
        body.extend_from_slice(&header);
        body.extend_from_slice(&self.accumulator.to_bytes());
        let sum = trihands_geometry::integrity::sha256_hex(&body);
        let mut out = format!("{SHARD_FORMAT}\nsha256 {sum}\n").into_bytes();
        out.extend_from_slice(&body);
        Ok(out)
    }

    /// Parses [`Self::to_bytes`]; `path` names the file in errors.
    pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<Self> {
        let bad = |message: String| DatasetError::Inconsistent { path: path.into(), message };
        let magic = format!("{SHARD_FORMAT}\n");
        if bytes.starts_with(format!("{SHARD_FORMAT_V1}\n").as_bytes()) {
            return Err(DatasetError::Unverified {
                path: path.into(),
                reason: format!(
                    "a `{SHARD_FORMAT_V1}` stats shard (older trihands, no checksum); compute the shard again"
                ),
            });
        }
        let rest = bytes.strip_prefix(magic.as_bytes()).ok_or_else(|| DatasetError::Unsupported {
            path: path.into(),
            message: format!("not a `{SHARD_FORMAT}` stats shard"),
        })?;
        let sum_line_len = "sha256 ".len() + 64 + 1;
        let (expected, rest) = match (rest.get(..sum_line_len), rest.get(sum_line_len..)) {
            (Some(line), Some(body)) if line.starts_with(b"sha256 ") && line.ends_with(b"\n") => {
                let hex = std::str::from_utf8(&line[7..sum_line_len - 1]).unwrap_or_default();
                if !trihands_geometry::integrity::is_sha256_hex(hex) {
                    return Err(bad("the checksum line is not `sha256 <64 lower-case hex digits>`".into()));
                }
                (hex.to_string(), body)
            }
            _ => return Err(bad("no `sha256 …` checksum line after the format line".into())),
        };
        let found = trihands_geometry::integrity::sha256_hex(rest);
        if found != expected {
            return Err(DatasetError::Checksum { path: path.into(), expected, found });
        }
        let mut r = ByteReader { bytes: rest, pos: 0 };
        let n = r.len(1).map_err(bad)?;
        let header_bytes = &rest[8..8 + n];
        let header: ShardHeader = serde_json::from_slice(header_bytes).map_err(|e| DatasetError::Json {
            path: path.into(),
            line: e.line(),
            message: format!("stats shard header: {e}"),
        })?;
        if header.format != SHARD_FORMAT {
            return Err(DatasetError::Unsupported {
                path: path.into(),
                message: format!("stats shard format {}", header.format),
            });
        }
        let accumulator = StatsAccumulator::from_bytes(&rest[8 + n..]).map_err(|e| bad(e.to_string()))?;
        if accumulator.dim != header.names.len() || accumulator.dim != header.kinds.len() {
            return Err(bad(format!(
                "state of {} dimensions, header names {} and kinds {}",
                accumulator.dim,
                header.names.len(),
                header.kinds.len()
            )));
        }
        Shard::new(header.shard.index, header.shard.count).map_err(|e| bad(e.to_string()))?;
        Ok(Self { header, accumulator })
    }

    /// Writes the file atomically.
    pub fn save(&self, path: &Path) -> Result<()> {
        write_atomic(path, &self.to_bytes()?)
    }

    /// Reads a file written by [`Self::save`].
    pub fn load(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(crate::error::io_err(path))?;
        Self::from_bytes(&bytes, path)
    }
}

/// Merges the states of all shards `0/n … (n−1)/n` of one job (in any order) and finishes them into the
/// [`StatsFile`] a single pass over the same data gives, bit for bit. Errors name the offending shard: a
/// missing or repeated index, or headers that disagree (source, feature, dimensions, mode, scaling).
pub fn merge_shards(shards: &[StatsShard]) -> Result<StatsFile> {
    let first = shards.first().ok_or_else(|| DatasetError::InvalidInput("no stats shards to merge".into()))?;
    let h0 = &first.header;
    let n = h0.shard.count;
    let mut seen = vec![None; n];
    for (k, s) in shards.iter().enumerate() {
        let h = &s.header;
        let same = h.source == h0.source
            && h.feature == h0.feature
            && h.names == h0.names
            && h.kinds == h0.kinds
            && h.mode == h0.mode
            && h.scaling == h0.scaling;
        if !same || h.shard.count != n {
            return Err(DatasetError::InvalidInput(format!(
                "stats shard #{k} ({}, source {:?}, feature {:?}, {:?}/{:?}) does not belong with shard #0 ({}, source {:?}, feature {:?}, {:?}/{:?})",
                h.shard, h.source, h.feature, h.mode, h.scaling, h0.shard, h0.source, h0.feature, h0.mode, h0.scaling
            )));
        }
        match seen.get_mut(h.shard.index) {
            Some(slot @ None) => *slot = Some(k),
            Some(Some(j)) => {
                return Err(DatasetError::InvalidInput(format!("stats shard {} given twice (#{j} and #{k})", h.shard)));
            }
            None => return Err(DatasetError::InvalidInput(format!("stats shard {} out of range", h.shard))),
        }
    }
    let missing: Vec<String> =
        seen.iter().enumerate().filter(|(_, s)| s.is_none()).map(|(i, _)| format!("{i}/{n}")).collect();
    if !missing.is_empty() {
        return Err(DatasetError::InvalidInput(format!("stats shards missing: {}", missing.join(", "))));
    }
    let track: Vec<bool> = first.accumulator.values.iter().map(Option::is_some).collect();
    let mut acc = StatsAccumulator::with_quantile_dims(&track);
    for k in seen.into_iter().flatten() {
        acc.merge(&shards[k].accumulator)?;
    }
    let stats = acc.finish(&h0.names)?;
    let normalizer = Normalizer::new(stats, &h0.kinds, h0.mode, h0.scaling)?;
    Ok(StatsFile::new(&h0.source, &h0.feature, normalizer))
}
