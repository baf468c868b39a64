//! Injectable time: the driver and executor only see a [`Clock`], so tests run a 10 s, 200 Hz replay
//! on simulated time in milliseconds of wall time, while the CLI and benches use [`SystemClock`].

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

/// A monotonic clock the control loop can read and sleep on.
pub trait Clock {
    /// Time since the clock's epoch.
    fn now(&self) -> Duration;
    /// Blocks (or, for simulated time, jumps) until `deadline`; returns at once if it has passed.
    fn sleep_until(&mut self, deadline: Duration);
}

/// Wall-clock time: `thread::sleep` until ~100 µs before the deadline, then spin, for low jitter.
#[derive(Debug, Clone, Copy)]
pub struct SystemClock {
    epoch: Instant,
}

impl SystemClock {
    /// A clock whose epoch is now.
    pub fn new() -> Self {
        Self { epoch: Instant::now() }
    }
}

impl Default for SystemClock {
    fn default() -> Self {
        Self::new()
    }
}

impl Clock for SystemClock {
    fn now(&self) -> Duration {
        self.epoch.elapsed()
    }

    fn sleep_until(&mut self, deadline: Duration) {
        const SPIN: Duration = Duration::from_micros(100);
        loop {
            let now = self.now();
            if now >= deadline {
                return;
            }
            let left = deadline - now;
            if left > SPIN {
                std::thread::sleep(left - SPIN);
            } else {
                std::hint::spin_loop();
            }
        }
    }
}

/// Simulated time shared between clones (nanoseconds in an atomic); sleeping jumps time forward.
#[derive(Debug, Clone, Default)]
pub struct SimClock {
    nanos: Arc<AtomicU64>,
}

impl SimClock {
    /// A simulated clock at t = 0.
    pub fn new() -> Self {
        Self::default()
    }

    /// Moves time forward by `dt`.
    pub fn advance(&self, dt: Duration) {
        let dt = u64::try_from(dt.as_nanos()).unwrap_or(u64::MAX);
        self.nanos.fetch_add(dt, Ordering::SeqCst);
    }
}

impl Clock for SimClock {
    fn now(&self) -> Duration {
        Duration::from_nanos(self.nanos.load(Ordering::SeqCst))
    }

    fn sleep_until(&mut self, deadline: Duration) {
        let target = u64::try_from(deadline.as_nanos()).unwrap_or(u64::MAX);
        self.nanos.fetch_max(target, Ordering::SeqCst);
    }
}

/// Timing statistics of a periodic loop: how late each cycle started relative to its schedule.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct LoopTiming {
    /// Cycles run.
    pub cycles: usize,
    /// Nominal period (s).
    pub period_s: f64,
    /// Mean lateness (s).
    pub mean_late_s: f64,
    /// 99th-percentile lateness (s).
    pub p99_late_s: f64,
    /// Worst lateness (s).
    pub max_late_s: f64,
    /// Cycles that started more than one period late (overruns).
    pub overruns: usize,
}

impl LoopTiming {
    /// Statistics from per-cycle lateness samples (s).
    pub fn from_lateness(period_s: f64, mut late_s: Vec<f64>) -> Self {
        if late_s.is_empty() {
            return Self { period_s, ..Self::default() };
        }
        late_s.sort_by(f64::total_cmp);
        let n = late_s.len();
        let p99 = late_s.get((n * 99 / 100).min(n - 1)).copied().unwrap_or(0.0);
        Self {
            cycles: n,
            period_s,
            mean_late_s: late_s.iter().sum::<f64>() / n as f64,
            p99_late_s: p99,
            max_late_s: late_s.last().copied().unwrap_or(0.0),
            overruns: late_s.iter().filter(|l| **l > period_s).count(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sim_clock_jumps_and_is_shared() {
        let mut a = SimClock::new();
        let b = a.clone();
        a.sleep_until(Duration::from_millis(5));
        assert_eq!(b.now(), Duration::from_millis(5));
        a.sleep_until(Duration::from_millis(1));
        assert_eq!(b.now(), Duration::from_millis(5));
        b.advance(Duration::from_millis(1));
        assert_eq!(a.now(), Duration::from_millis(6));
    }

    #[test]
    fn timing_stats() {
        let t = LoopTiming::from_lateness(0.005, vec![0.0, 0.001, 0.006, 0.0]);
        assert_eq!(t.cycles, 4);
        assert_eq!(t.overruns, 1);
        assert!((t.max_late_s - 0.006).abs() < 1e-12);
    }
}
