//! Minibatch sampling across embodiments, and a multi-threaded prefetching loader.
//!
//! [`BalancedSampler`] draws `B_H` human and `B_R` robot samples per step, independently, as the paper
//! does: each embodiment walks its own seeded permutation (sampling without replacement within an epoch and
//! reshuffling when it is exhausted), so a small robot set is revisited more often than a large human set.
//! Compared with uniform sampling from the concatenation of `N_H` human and `N_R` robot samples with batch
//! `B = B_H + B_R`, this is equivalent in expectation to weighting the robot loss terms by `(N_R + N_H) / N_R`
//! and the human terms by `(N_R + N_H) / N_H` when `B_H = B_R` ([`BalancedSampler::equivalent_loss_weights`]).
//! [`UniformSampler`] is that concatenation baseline. Both are deterministic given the seed.
//!
//! Both draw from explicit lists of sample indices when built with `with_indices` (or
//! [`BalancedSampler::from_filters`]): that is how samples dropped by the percentile filter
//! ([`crate::trainset::TrainSet::sample_filter`], `OutlierMode::Drop`) never reach a batch. `new(n, …)` is
//! the same as `with_indices(0..n, …)`, draw for draw.
//!
//! [`PrefetchLoader`] runs a user function that turns a batch of sample ids into a batch (decoding, image
//! augmentation…) on worker threads, keeps up to `prefetch` batches ready, and yields them in sampler order.

use std::collections::BTreeMap;
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;

use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::error::{DatasetError, Result};
use crate::trainset::SampleFilter;

/// Which embodiment a sample comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Embodiment {
    /// Human video.
    Human,
    /// Robot demonstration.
    Robot,
}

/// A sample id: embodiment plus index within that embodiment's set.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct SampleId {
    /// Source set.
    pub embodiment: Embodiment,
    /// Index within the set (`0..N_H` or `0..N_R`).
    pub index: usize,
}

/// Anything that yields batches of sample ids.
pub trait Sampler: Send {
    /// The next batch.
    fn next_batch(&mut self) -> Vec<SampleId>;
}

/// An endless seeded permutation walker over a list of ids (`0..n` for the plain constructors).
#[derive(Clone, Debug)]
struct Epochs {
    order: Vec<usize>,
    pos: usize,
    rng: ChaCha8Rng,
}

impl Epochs {
    fn new(ids: Vec<usize>, rng: ChaCha8Rng) -> Self {
        let mut e = Self { order: ids, pos: 0, rng };
        e.order.shuffle(&mut e.rng);
        e
    }

    fn next(&mut self) -> usize {
        if self.pos == self.order.len() {
            self.order.shuffle(&mut self.rng);
            self.pos = 0;
        }
        let v = self.order[self.pos];
        self.pos += 1;
        v
    }
}

/// Equal-size per-embodiment minibatches (`B_H` human + `B_R` robot), sampled independently.
#[derive(Clone, Debug)]
pub struct BalancedSampler {
    human: Epochs,
    robot: Epochs,
    n_human: usize,
    n_robot: usize,
    batch_human: usize,
    batch_robot: usize,
}

impl BalancedSampler {
    /// A sampler over `n_human` and `n_robot` samples. Each embodiment has its own RNG stream derived from
    /// `seed`, so changing `B_H` does not change the robot sequence. A batch size of 0 leaves that
    /// embodiment out; a non-zero batch size needs a non-empty set.
    pub fn new(n_human: usize, n_robot: usize, batch_human: usize, batch_robot: usize, seed: u64) -> Result<Self> {
        Self::with_indices((0..n_human).collect(), (0..n_robot).collect(), batch_human, batch_robot, seed)
    }

    /// A sampler drawing only the given human and robot sample indices (e.g. [`SampleFilter::kept`]); the
    /// [`SampleId::index`]es it yields are taken from these lists. Same rules as [`Self::new`].
    pub fn with_indices(
        human: Vec<usize>,
        robot: Vec<usize>,
        batch_human: usize,
        batch_robot: usize,
        seed: u64,
    ) -> Result<Self> {
        let (n_human, n_robot) = (human.len(), robot.len());
        if (batch_human > 0 && n_human == 0) || (batch_robot > 0 && n_robot == 0) || batch_human + batch_robot == 0 {
            return Err(DatasetError::InvalidInput(format!(
                "balanced sampler: B_H = {batch_human} over {n_human} human samples, B_R = {batch_robot} over {n_robot} robot samples"
            )));
        }
        let mut h = ChaCha8Rng::seed_from_u64(seed);
        h.set_stream(1);
        let mut r = ChaCha8Rng::seed_from_u64(seed);
        r.set_stream(2);
        Ok(Self {
            human: Epochs::new(human, h),
            robot: Epochs::new(robot, r),
            n_human,
            n_robot,
            batch_human,
            batch_robot,
        })
    }

    /// A sampler over the samples two training sets keep after percentile filtering.
    pub fn from_filters(
        human: &SampleFilter,
        robot: &SampleFilter,
        batch_human: usize,
        batch_robot: usize,
        seed: u64,
    ) -> Result<Self> {
        Self::with_indices(human.kept.clone(), robot.kept.clone(), batch_human, batch_robot, seed)
    }

    /// `((N_R + N_H) / N_R, (N_R + N_H) / N_H)`: the (robot, human) loss weights under which uniform
    /// sampling of the concatenation matches this sampler in expectation for `B_H = B_R`.
    pub fn equivalent_loss_weights(&self) -> (f64, f64) {
        let total = (self.n_robot + self.n_human) as f64;
        (total / self.n_robot.max(1) as f64, total / self.n_human.max(1) as f64)
    }
}

impl Sampler for BalancedSampler {
    fn next_batch(&mut self) -> Vec<SampleId> {
        let mut out = Vec::with_capacity(self.batch_human + self.batch_robot);
        for _ in 0..self.batch_human {
            out.push(SampleId { embodiment: Embodiment::Human, index: self.human.next() });
        }
        for _ in 0..self.batch_robot {
            out.push(SampleId { embodiment: Embodiment::Robot, index: self.robot.next() });
        }
        out
    }
}

/// The baseline: batches of `B` drawn from the concatenation of both sets (epoch permutations).
#[derive(Clone, Debug)]
pub struct UniformSampler {
    all: Epochs,
    human: Vec<usize>,
    robot: Vec<usize>,
    batch: usize,
}

impl UniformSampler {
    /// A sampler over the union of `n_human` human and `n_robot` robot samples.
    pub fn new(n_human: usize, n_robot: usize, batch: usize, seed: u64) -> Result<Self> {
        Self::with_indices((0..n_human).collect(), (0..n_robot).collect(), batch, seed)
    }

    /// A sampler over the union of the given human and robot sample indices (e.g. [`SampleFilter::kept`]).
    pub fn with_indices(human: Vec<usize>, robot: Vec<usize>, batch: usize, seed: u64) -> Result<Self> {
        let n = human.len() + robot.len();
        if batch == 0 || n == 0 {
            return Err(DatasetError::InvalidInput("uniform sampler needs a batch size and samples".into()));
        }
        Ok(Self { all: Epochs::new((0..n).collect(), ChaCha8Rng::seed_from_u64(seed)), human, robot, batch })
    }
}

impl Sampler for UniformSampler {
    fn next_batch(&mut self) -> Vec<SampleId> {
        (0..self.batch)
            .map(|_| {
                let i = self.all.next();
                match self.human.get(i) {
                    Some(&index) => SampleId { embodiment: Embodiment::Human, index },
                    None => SampleId { embodiment: Embodiment::Robot, index: self.robot[i - self.human.len()] },
                }
            })
            .collect()
    }
}

type Job = (u64, Vec<SampleId>);

/// A multi-threaded loader: `workers` threads turn sampler batches into `T`s, up to `prefetch` ahead,
/// delivered in sampler order. Dropping the loader stops the workers.
pub struct PrefetchLoader<T: Send + 'static> {
    results: Receiver<(u64, Result<T>)>,
    pending: BTreeMap<u64, Result<T>>,
    next: u64,
    stop: Arc<std::sync::atomic::AtomicBool>,
    threads: Vec<JoinHandle<()>>,
}

impl<T: Send + 'static> PrefetchLoader<T> {
    /// Starts the loader.
    pub fn new<S, F>(mut sampler: S, workers: usize, prefetch: usize, load: F) -> Result<Self>
    where
        S: Sampler + 'static,
        F: Fn(&[SampleId]) -> Result<T> + Send + Sync + 'static,
    {
        if workers == 0 || prefetch == 0 {
            return Err(DatasetError::InvalidInput("loader needs at least one worker and one prefetch slot".into()));
        }
        let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let (job_tx, job_rx): (SyncSender<Job>, Receiver<Job>) = sync_channel(prefetch);
        let (res_tx, res_rx) = sync_channel(prefetch);
        let job_rx = Arc::new(Mutex::new(job_rx));
        let load = Arc::new(load);
        let mut threads = Vec::new();
        let stop_p = stop.clone();
        threads.push(std::thread::spawn(move || {
            let mut i = 0u64;
            while !stop_p.load(std::sync::atomic::Ordering::Relaxed) {
                if job_tx.send((i, sampler.next_batch())).is_err() {
                    break;
                }
                i += 1;
            }
        }));
        for _ in 0..workers {
            let job_rx = job_rx.clone();
            let res_tx: SyncSender<(u64, Result<T>)> = res_tx.clone();
            let load = load.clone();
            let stop_w = stop.clone();
            threads.push(std::thread::spawn(move || {
                loop {
                    if stop_w.load(std::sync::atomic::Ordering::Relaxed) {
                        break;
                    }
                    let job = match job_rx.lock() {
                        Ok(rx) => rx.recv(),
                        Err(_) => break,
                    };
                    let Ok((i, ids)) = job else { break };
                    if res_tx.send((i, load(&ids))).is_err() {
                        break;
                    }
                }
            }));
        }
        Ok(Self { results: res_rx, pending: BTreeMap::new(), next: 0, stop, threads })
    }
}

impl<T: Send + 'static> Iterator for PrefetchLoader<T> {
    type Item = Result<T>;

    fn next(&mut self) -> Option<Result<T>> {
        loop {
            if let Some(v) = self.pending.remove(&self.next) {
                self.next += 1;
                return Some(v);
            }
            let (i, v) = self.results.recv().ok()?;
            self.pending.insert(i, v);
        }
    }
}

impl<T: Send + 'static> Drop for PrefetchLoader<T> {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        // Drain so blocked senders wake up and see the stop flag.
        while self.results.try_recv().is_ok() {}
        let (_, dummy) = sync_channel(1);
        self.results = dummy;
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn balanced_batches_have_fixed_composition_and_are_seeded() {
        let mut a = BalancedSampler::new(1000, 10, 4, 4, 7).unwrap();
        let mut b = BalancedSampler::new(1000, 10, 4, 4, 7).unwrap();
        let mut c = BalancedSampler::new(1000, 10, 4, 4, 8).unwrap();
        let mut robot_seen = vec![0usize; 10];
        let mut differs = false;
        for _ in 0..50 {
            let x = a.next_batch();
            assert_eq!(x, b.next_batch());
            differs |= x != c.next_batch();
            assert_eq!(x.iter().filter(|s| s.embodiment == Embodiment::Human).count(), 4);
            for s in x.iter().filter(|s| s.embodiment == Embodiment::Robot) {
                robot_seen[s.index] += 1;
            }
        }
        assert!(differs);
        // 200 robot draws over 10 samples in whole epochs: each exactly 20 times.
        assert!(robot_seen.iter().all(|&n| n == 20), "{robot_seen:?}");
        let (wr, wh) = a.equivalent_loss_weights();
        assert!((wr - 101.0).abs() < 1e-12 && (wh - 1.01).abs() < 1e-12);
    }

    #[test]
    fn robot_stream_independent_of_human_batch() {
        let robot = |bh| {
            let mut s = BalancedSampler::new(50, 20, bh, 3, 1).unwrap();
            (0..10).flat_map(|_| s.next_batch()).filter(|x| x.embodiment == Embodiment::Robot).collect::<Vec<_>>()
        };
        assert_eq!(robot(2), robot(9));
    }

    #[test]
    fn uniform_baseline_follows_set_sizes() {
        let mut s = UniformSampler::new(900, 100, 10, 3).unwrap();
        let robot: usize =
            (0..100).map(|_| s.next_batch().iter().filter(|x| x.embodiment == Embodiment::Robot).count()).sum();
        assert_eq!(robot, 100); // one full epoch of 1000 samples
        assert!(UniformSampler::new(0, 0, 4, 1).is_err());
        assert!(BalancedSampler::new(0, 5, 1, 1, 1).is_err());
    }

    #[test]
    fn index_lists_restrict_draws_and_match_plain_constructors() {
        let mut plain = BalancedSampler::new(30, 7, 3, 2, 11).unwrap();
        let mut listed = BalancedSampler::with_indices((0..30).collect(), (0..7).collect(), 3, 2, 11).unwrap();
        for _ in 0..20 {
            assert_eq!(plain.next_batch(), listed.next_batch());
        }
        let keep_h: Vec<usize> = (0..30).filter(|i| i % 3 != 0).collect();
        let keep_r = vec![1, 4, 6];
        let mut s = BalancedSampler::with_indices(keep_h.clone(), keep_r.clone(), 4, 3, 2).unwrap();
        let mut seen_r = BTreeMap::new();
        for _ in 0..30 {
            for id in s.next_batch() {
                match id.embodiment {
                    Embodiment::Human => assert!(keep_h.contains(&id.index), "{id:?}"),
                    Embodiment::Robot => *seen_r.entry(id.index).or_insert(0) += 1,
                }
            }
        }
        // 90 robot draws over 3 kept samples in whole epochs.
        assert_eq!(seen_r.into_iter().collect::<Vec<_>>(), [(1, 30), (4, 30), (6, 30)]);
        let (wr, wh) = s.equivalent_loss_weights();
        assert!((wr - 23.0 / 3.0).abs() < 1e-12 && (wh - 23.0 / 20.0).abs() < 1e-12);
        let mut u = UniformSampler::with_indices(vec![5, 9], vec![2], 3, 4).unwrap();
        let mut plain_u = UniformSampler::new(2, 1, 3, 4).unwrap();
        for _ in 0..5 {
            let (a, b) = (u.next_batch(), plain_u.next_batch());
            for (x, y) in a.iter().zip(&b) {
                assert_eq!(x.embodiment, y.embodiment);
                let want = match y.embodiment {
                    Embodiment::Human => [5, 9][y.index],
                    Embodiment::Robot => 2,
                };
                assert_eq!(x.index, want);
            }
        }
        assert!(BalancedSampler::with_indices(Vec::new(), vec![1], 1, 1, 0).is_err());
    }

    #[test]
    fn loader_preserves_order_and_errors() {
        let sampler = BalancedSampler::new(100, 100, 2, 2, 5).unwrap();
        let mut reference = sampler.clone();
        let loader = PrefetchLoader::new(sampler, 3, 4, |ids: &[SampleId]| {
            if ids.iter().any(|s| s.embodiment == Embodiment::Human && s.index == usize::MAX) {
                return Err(DatasetError::InvalidInput("never".into()));
            }
            std::thread::sleep(std::time::Duration::from_micros(200 * (ids[0].index as u64 % 5)));
            Ok(ids.to_vec())
        })
        .unwrap();
        for batch in loader.take(40) {
            assert_eq!(batch.unwrap(), reference.next_batch());
        }
        let failing =
            PrefetchLoader::new(UniformSampler::new(5, 5, 2, 0).unwrap(), 2, 2, |_: &[SampleId]| -> Result<()> {
                Err(DatasetError::InvalidInput("broken".into()))
            })
            .unwrap();
        for r in failing.take(3) {
            assert!(r.is_err());
        }
    }
}
