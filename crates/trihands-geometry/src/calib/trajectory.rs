//! MPS `closed_loop_trajectory.csv`: device poses at 1 kHz (cameras.md §4.3).
//!
//! Needed columns (by name): `tracking_timestamp_us, utc_timestamp_ns, tx_world_device, ty_world_device,
//! tz_world_device, qx_world_device, qy_world_device, qz_world_device, qw_world_device, quality_score`.
//! Everything else — `graph_uid`, velocities, gravity, and the `geo_available` / `*_ecef_device` columns of
//! newer files — is ignored. The pose is `world_from_device` (T_world_device) in a gravity-aligned world
//! with z up; `utc_timestamp_ns` is −1 when unknown.
//!
//! Rows must be in non-decreasing `tracking_timestamp_us` (a row earlier than its predecessor is a `Parse`
//! error on that line), so lookups are binary searches. [`ClosedLoopTrajectory::nearest`] picks the sample
//! closest in time, the earlier one on a tie — the Ego-Exo4D pipeline's choice for the RGB camera pose
//! (no interpolation).

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Translation3};

use super::{Columns, csv_error, open_csv};
use crate::error::{GeometryError, Result};
use crate::rotation::quat_from_xyzw;
use crate::transform::Pose;

/// The columns the reader needs.
pub const REQUIRED_COLUMNS: [&str; 10] = [
    "tracking_timestamp_us",
    "utc_timestamp_ns",
    "tx_world_device",
    "ty_world_device",
    "tz_world_device",
    "qx_world_device",
    "qy_world_device",
    "qz_world_device",
    "qw_world_device",
    "quality_score",
];

/// One device pose.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrajectorySample {
    /// Device time (µs).
    pub tracking_timestamp_us: i64,
    /// UTC time (ns), −1 when unknown.
    pub utc_timestamp_ns: i64,
    /// Device → world.
    pub world_from_device: Pose,
    /// MPS quality score of the estimate.
    pub quality_score: f64,
}

/// A device trajectory sorted by `tracking_timestamp_us`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ClosedLoopTrajectory {
    samples: Vec<TrajectorySample>,
}

impl ClosedLoopTrajectory {
    /// Reads a `closed_loop_trajectory.csv`.
    pub fn read(path: &Path) -> Result<Self> {
        let mut reader = open_csv(path)?;
        let columns = Columns::from_reader(path, &mut reader, &REQUIRED_COLUMNS)?;
        let mut samples: Vec<TrajectorySample> = Vec::new();
        let mut previous_line = 0;
        let mut record = csv::StringRecord::new();
        while reader.read_record(&mut record).map_err(|e| csv_error(path, &e))? {
            let row = columns.row(&record)?;
            let tracking_timestamp_us = row.i64("tracking_timestamp_us")?;
            if let Some(last) = samples.last()
                && tracking_timestamp_us < last.tracking_timestamp_us
            {
                return Err(row.error(format!(
                    "tracking_timestamp_us {tracking_timestamp_us} is earlier than {} on line {previous_line}: rows \
                     must be in non-decreasing time",
                    last.tracking_timestamp_us
                )));
            }
            let utc_timestamp_ns = row.i64("utc_timestamp_ns")?;
            let t = [row.f64("tx_world_device")?, row.f64("ty_world_device")?, row.f64("tz_world_device")?];
            let q = [
                row.f64("qx_world_device")?,
                row.f64("qy_world_device")?,
                row.f64("qz_world_device")?,
                row.f64("qw_world_device")?,
            ];
            let rotation =
                quat_from_xyzw(q).map_err(|e| row.wrap(format!("tracking_timestamp_us {tracking_timestamp_us}"), e))?;
            let quality_score = row.f64("quality_score")?;
            samples.push(TrajectorySample {
                tracking_timestamp_us,
                utc_timestamp_ns,
                world_from_device: Isometry3::from_parts(Translation3::new(t[0], t[1], t[2]), rotation),
                quality_score,
            });
            previous_line = row.line();
        }
        Ok(Self { samples })
    }

    /// A trajectory from samples already in memory; they must be in non-decreasing time (the error's
    /// `line` is the 1-based index of the first sample out of order).
    pub fn from_samples(samples: Vec<TrajectorySample>) -> Result<Self> {
        if let Some(i) = samples.windows(2).position(|w| w[1].tracking_timestamp_us < w[0].tracking_timestamp_us) {
            return Err(GeometryError::Parse {
                path: PathBuf::from("<trajectory samples>"),
                line: i + 2,
                message: "samples must be in non-decreasing tracking_timestamp_us".to_owned(),
            });
        }
        Ok(Self { samples })
    }

    /// All samples, in time order.
    pub fn samples(&self) -> &[TrajectorySample] {
        &self.samples
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.samples.len()
    }

    /// Whether there are no samples.
    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    /// First and last `tracking_timestamp_us`.
    pub fn time_range_us(&self) -> Option<(i64, i64)> {
        Some((self.samples.first()?.tracking_timestamp_us, self.samples.last()?.tracking_timestamp_us))
    }

    /// The sample nearest in time to `timestamp_us` (binary search; the earlier one on a tie). `None` only
    /// for an empty trajectory — see [`nearest_within`](Self::nearest_within) to bound the gap.
    pub fn nearest(&self, timestamp_us: i64) -> Option<&TrajectorySample> {
        let i = self.samples.partition_point(|s| s.tracking_timestamp_us < timestamp_us);
        let after = self.samples.get(i);
        let before = i.checked_sub(1).and_then(|j| self.samples.get(j));
        match (before, after) {
            (Some(b), Some(a)) => {
                let db = i128::from(timestamp_us) - i128::from(b.tracking_timestamp_us);
                let da = i128::from(a.tracking_timestamp_us) - i128::from(timestamp_us);
                Some(if da < db { a } else { b })
            }
            (b, a) => b.or(a),
        }
    }

    /// [`nearest`](Self::nearest), but `None` when that sample is more than `max_gap_us` away.
    pub fn nearest_within(&self, timestamp_us: i64, max_gap_us: i64) -> Option<&TrajectorySample> {
        self.nearest(timestamp_us).filter(|s| {
            (i128::from(s.tracking_timestamp_us) - i128::from(timestamp_us)).abs() <= i128::from(max_gap_us)
        })
    }

    /// `world_from_device` of the nearest sample.
    pub fn world_from_device_at(&self, timestamp_us: i64) -> Option<Pose> {
        self.nearest(timestamp_us).map(|s| s.world_from_device)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(t: i64) -> TrajectorySample {
        TrajectorySample {
            tracking_timestamp_us: t,
            utc_timestamp_ns: -1,
            world_from_device: Isometry3::translation(t as f64, 0.0, 0.0),
            quality_score: 1.0,
        }
    }

    #[test]
    fn nearest_picks_the_closest_and_the_earlier_on_ties() {
        let traj = ClosedLoopTrajectory::from_samples(vec![sample(10), sample(20), sample(20), sample(40)]).unwrap();
        let at = |t| traj.nearest(t).unwrap().tracking_timestamp_us;
        assert_eq!(at(i64::MIN), 10);
        assert_eq!(at(14), 10);
        assert_eq!(at(15), 10);
        assert_eq!(at(16), 20);
        assert_eq!(at(30), 20);
        assert_eq!(at(31), 40);
        assert_eq!(at(i64::MAX), 40);
        assert!(traj.nearest_within(100, 59).is_none());
        assert_eq!(traj.nearest_within(100, 60).unwrap().tracking_timestamp_us, 40);
        assert!(ClosedLoopTrajectory::default().nearest(0).is_none());
    }

    #[test]
    fn from_samples_rejects_time_going_back() {
        let err = ClosedLoopTrajectory::from_samples(vec![sample(10), sample(30), sample(20)]).unwrap_err();
        assert!(matches!(err, GeometryError::Parse { line: 3, .. }), "{err}");
    }
}
