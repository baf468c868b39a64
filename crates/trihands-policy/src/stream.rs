//! The streaming loader: minibatches from training sets whose images stay on disk.
//!
//! [`StreamData::open`] opens a training set with [`LazyTrainSet`]: the per-sample index (chunks, pads,
//! state, the gripper column, and where each image cell lies in the data parquet) is in memory, the image
//! bytes are not. [`StreamingSource`] implements [`DataSource`] with a pool of worker threads that read and
//! decode the images of upcoming minibatches into a bounded queue of ready [`TrainBatch`]es:
//!
//! * **Same batches as in memory.** A minibatch is drawn from the step's RNG exactly as
//!   [`TrainSetSource`](crate::data::TrainSetSource) draws it (indices, then the augmentation seed), and
//!   built by the same functions (targets, `byte / 255` images, augmentation), so for the same seed and
//!   data both sources return equal batches, bit for bit.
//! * **Prefetch by prediction.** [`Trainer::step`](crate::Trainer::step) announces each step
//!   ([`DataSource::begin_step`]); the draws of step `s` depend only on `(seed, s)`, so the source replays
//!   them for steps `s .. s + prefetch_steps` and queues those jobs. When a draw arrives it is matched with
//!   its prediction; a draw nobody predicted (another caller, other settings) is loaded in the calling
//!   thread: never a wrong batch, only a slower one.
//! * **Deterministic under any number of workers.** Jobs carry their draw, results their job id; the
//!   consumer waits for the id it needs, so thread timing decides nothing but speed.
//! * **Bounded memory.** At most `prefetch_steps` steps (two minibatches each when cotraining) are queued
//!   or ready; with the defaults (2 workers, 4 steps) and 16 + 16 images of 224² that is about 0.3 GB of
//!   `f32` batches, plus the index (about `4·(H·D + 3D + 12) + H` bytes a sample: 1.4 GB for 1 M samples
//!   with `H = 30`, `D = 10`), whatever the image data's size.
//! * **Errors and shutdown.** A read or decode error is the step's error: a typed
//!   [`PolicyError::Dataset`] naming the data file and the row. Dropping the source (training stopped
//!   early, or failed) cancels the queued jobs and joins the workers; a worker that panics answers its job
//!   with an error instead of leaving the consumer waiting.

use std::collections::{HashMap, VecDeque};
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, Sender, channel};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;

use rand_chacha::ChaCha8Rng;
use trihands_dataset::image::Augment;
use trihands_dataset::lazy::LazyTrainSet;
use trihands_dataset::{DatasetError, Normalizer};

use crate::batch::TrainBatch;
use crate::config::{Embodiment, PolicyConfig};
use crate::data::{
    SampleParts, SourceConfig, assemble_batch, augment_batch, check_set_dims, decode_chw, draw_batch, gripper_column,
    push_targets, set_normalizer,
};
use crate::error::{PolicyError, Result};
use crate::train::{DataSource, StepPlan, step_rng};

/// Worker threads and queue depth of a [`StreamingSource`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LoaderOptions {
    /// Threads that read and decode images (default 2; 0 loads every batch in the caller's thread).
    pub workers: usize,
    /// Steps prepared ahead of the trainer (default 4: up to 8 minibatches when cotraining); at least 1.
    pub prefetch_steps: usize,
}

impl Default for LoaderOptions {
    fn default() -> Self {
        Self { workers: 2, prefetch_steps: 4 }
    }
}

/// One embodiment's training set, images on disk.
#[derive(Clone, Debug)]
pub struct StreamData {
    /// Whose samples.
    pub embodiment: Embodiment,
    set: Arc<LazyTrainSet>,
    source: SourceConfig,
    image_size: usize,
    wrist_size: usize,
    /// The action normaliser of the set (to map predictions back).
    pub normalizer: Normalizer,
    /// Samples dropped by the percentile filter.
    pub dropped: usize,
    /// The training-set row of each sample, ascending (rows the percentile filter dropped are absent).
    pub rows: Vec<usize>,
}

impl StreamData {
    /// Opens the training set at `root` for `embodiment` under `config` (what
    /// [`EmbodimentData::from_trainset`](crate::data::EmbodimentData::from_trainset) checks and keeps,
    /// without decoding an image).
    pub fn open(root: &Path, embodiment: Embodiment, source: &SourceConfig, config: &PolicyConfig) -> Result<Self> {
        Self::from_lazy(LazyTrainSet::open(root)?, embodiment, source, config)
    }

    /// [`StreamData::open`] of an already opened set.
    pub fn from_lazy(
        set: LazyTrainSet,
        embodiment: Embodiment,
        source: &SourceConfig,
        config: &PolicyConfig,
    ) -> Result<Self> {
        check_set_dims(&set.set, embodiment, config)?;
        let normalizer = set_normalizer(&set.set)?;
        for key in std::iter::once(&source.ego_key).chain(&source.wrist_key) {
            if !set.images.keys().contains(key) {
                return Err(PolicyError::Config(format!("training set has no image column `{key}`")));
            }
        }
        gripper_column(&set.set, source)?;
        let filter = set.set.sample_filter_with(&normalizer)?;
        if filter.kept.is_empty() {
            return Err(PolicyError::Config(format!("no usable {} samples in the training set", embodiment.name())));
        }
        Ok(Self {
            embodiment,
            set: Arc::new(set),
            source: source.clone(),
            image_size: config.vision.image_size,
            wrist_size: config.wrist_image_size,
            normalizer,
            dropped: filter.dropped.len(),
            rows: filter.kept,
        })
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.rows.len()
    }

    /// True when there are no samples.
    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }

    /// The opened set.
    pub fn set(&self) -> &LazyTrainSet {
        &self.set
    }

    /// The samples whose training-set row passes `keep` (e.g. the episodes held out for validation).
    pub fn filter_rows(&self, keep: impl Fn(usize) -> bool) -> Self {
        Self { rows: self.rows.iter().copied().filter(|&r| keep(r)).collect(), ..self.clone() }
    }

    /// The sample stored for training-set row `row`, if the percentile filter kept it.
    pub fn sample_of_row(&self, row: usize) -> Option<usize> {
        self.rows.binary_search(&row).ok()
    }

    fn decode(&self, key: &str, rows: &[usize], size: usize) -> Result<Vec<u8>> {
        let cells = self.set.images.read(key, rows)?;
        let mut out = Vec::with_capacity(rows.len() * 3 * size * size);
        for (cell, &row) in cells.iter().zip(rows) {
            decode_chw(&cell.bytes, &self.set.images.cell_name(key, row), size, &mut out)?;
        }
        Ok(out)
    }

    /// A minibatch of the samples `indices` (no augmentation), equal to
    /// [`EmbodimentData::batch`](crate::data::EmbodimentData::batch) of the same set.
    pub fn batch(&self, indices: &[usize]) -> Result<TrainBatch> {
        let rows = indices
            .iter()
            .map(|&i| {
                self.rows.get(i).copied().ok_or_else(|| PolicyError::Shape(format!("sample {i} of {}", self.len())))
            })
            .collect::<Result<Vec<_>>>()?;
        let set = &self.set.set;
        let gripper = gripper_column(set, &self.source)?;
        let (mut actions, mut pad, mut proprio) = (Vec::new(), Vec::new(), Vec::new());
        for &r in &rows {
            push_targets(set, r, &self.normalizer, gripper, &self.source, (&mut actions, &mut pad, &mut proprio))?;
        }
        let (s, ws) = (self.image_size, self.wrist_size);
        let ego = self.decode(&self.source.ego_key, &rows, s)?;
        let wrist = self.source.wrist_key.as_deref().map(|k| self.decode(k, &rows, ws)).transpose()?;
        let (b, hd, dp) = (rows.len(), actions.len() / rows.len().max(1), proprio.len() / rows.len().max(1));
        let h = pad.len() / b.max(1);
        let parts: Vec<SampleParts<'_>> = (0..b)
            .map(|i| SampleParts {
                ego: &ego[i * 3 * s * s..(i + 1) * 3 * s * s],
                wrist: wrist.as_ref().map(|w| &w[i * 3 * ws * ws..(i + 1) * 3 * ws * ws]),
                actions: &actions[i * hd..(i + 1) * hd],
                pad: &pad[i * h..(i + 1) * h],
                proprio: &proprio[i * dp..(i + 1) * dp],
            })
            .collect();
        assemble_batch(self.embodiment, (s, ws), wrist.is_some(), &parts)
    }
}

/// What one minibatch is: whose, which samples, which augmentation seed.
#[derive(Clone, Debug, PartialEq, Eq)]
struct Draw {
    embodiment: Embodiment,
    indices: Vec<usize>,
    seed: Option<u64>,
}

/// The data the workers share.
struct Shared {
    human: Option<StreamData>,
    robot: StreamData,
    augment: Option<Augment>,
}

impl Shared {
    fn data(&self, e: Embodiment) -> Result<&StreamData> {
        match e {
            Embodiment::Robot => Ok(&self.robot),
            Embodiment::Human => {
                self.human.as_ref().ok_or_else(|| PolicyError::Config("no human data to sample".into()))
            }
        }
    }

    fn load(&self, d: &Draw) -> Result<TrainBatch> {
        let mut batch = self.data(d.embodiment)?.batch(&d.indices)?;
        if let (Some(augment), Some(seed)) = (&self.augment, d.seed) {
            augment_batch(&mut batch, augment, seed)?;
        }
        Ok(batch)
    }
}

struct Job {
    id: u64,
    draw: Draw,
    cancelled: Arc<AtomicBool>,
}

/// A queued prediction.
struct Pending {
    id: u64,
    step: usize,
    draw: Draw,
    cancelled: Arc<AtomicBool>,
}

/// Counters of a [`StreamingSource`] (for tests and logs).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct LoaderStats {
    /// Minibatches served from the prefetch queue.
    pub prefetched: u64,
    /// Minibatches loaded in the caller's thread (no prediction matched).
    pub inline: u64,
}

/// Minibatches drawn uniformly (with replacement) from training sets read on demand by worker threads.
pub struct StreamingSource {
    shared: Arc<Shared>,
    options: LoaderOptions,
    jobs: Option<Sender<Job>>,
    results: Option<Receiver<(u64, Result<TrainBatch>)>>,
    workers: Vec<JoinHandle<()>>,
    stop: Arc<AtomicBool>,
    next_id: u64,
    /// Predictions in draw order.
    pending: VecDeque<Pending>,
    /// Finished jobs not yet asked for.
    ready: HashMap<u64, Result<TrainBatch>>,
    /// The plan the predictions were made under (seed, batch size, cotrain) and the next step to predict.
    planned: Option<(u64, usize, bool, usize)>,
    stats: LoaderStats,
}

impl std::fmt::Debug for StreamingSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("StreamingSource")
            .field("options", &self.options)
            .field("pending", &self.pending.len())
            .field("stats", &self.stats)
            .finish_non_exhaustive()
    }
}

impl StreamingSource {
    /// A source over `robot` and (for cotraining) `human` samples with the policy's augmentation, and its
    /// worker threads started.
    pub fn new(
        human: Option<StreamData>,
        robot: StreamData,
        augment: Option<Augment>,
        options: LoaderOptions,
    ) -> Result<Self> {
        if options.prefetch_steps == 0 {
            return Err(PolicyError::Config("prefetch_steps must be at least 1".into()));
        }
        let shared = Arc::new(Shared { human, robot, augment });
        let stop = Arc::new(AtomicBool::new(false));
        let (job_tx, job_rx) = channel::<Job>();
        let (res_tx, res_rx) = channel();
        let job_rx = Arc::new(Mutex::new(job_rx));
        let mut workers = Vec::new();
        for w in 0..options.workers {
            let (shared, stop, jobs, results) = (shared.clone(), stop.clone(), job_rx.clone(), res_tx.clone());
            let handle = std::thread::Builder::new()
                .name(format!("trihands-loader-{w}"))
                .spawn(move || worker(&shared, &stop, &jobs, &results))
                .map_err(|e| PolicyError::Config(format!("cannot start a loader thread: {e}")))?;
            workers.push(handle);
        }
        // Only the workers hold result senders: if they all end, waiting for a result ends too.
        drop(res_tx);
        let threaded = options.workers > 0;
        Ok(Self {
            shared,
            options,
            jobs: threaded.then_some(job_tx),
            results: threaded.then_some(res_rx),
            workers,
            stop,
            next_id: 0,
            pending: VecDeque::new(),
            ready: HashMap::new(),
            planned: None,
            stats: LoaderStats::default(),
        })
    }

    /// The source's counters.
    pub fn stats(&self) -> LoaderStats {
        self.stats
    }

    /// The loader options.
    pub fn options(&self) -> LoaderOptions {
        self.options
    }

    /// One embodiment's data (e.g. for validation batches through [`StreamData::batch`]).
    pub fn data(&self, embodiment: Embodiment) -> Result<&StreamData> {
        self.shared.data(embodiment)
    }

    fn cancel_front(&mut self, n: usize) {
        for p in self.pending.drain(..n) {
            p.cancelled.store(true, Ordering::Relaxed);
            self.ready.remove(&p.id);
        }
    }

    /// Queues the draws of step `step` under `(seed, batch, cotrain)`.
    fn predict(&mut self, seed: u64, step: usize, batch: usize, cotrain: bool) -> Result<()> {
        let Some(jobs) = self.jobs.as_ref() else { return Ok(()) };
        let augment = self.shared.augment.is_some();
        let mut rng = step_rng(seed, step);
        let mut draws = vec![Embodiment::Robot];
        if cotrain && self.shared.human.is_some() {
            draws.push(Embodiment::Human);
        }
        for e in draws {
            let (indices, aug_seed) = draw_batch(&mut rng, self.shared.data(e)?.len(), batch, augment);
            let draw = Draw { embodiment: e, indices, seed: aug_seed };
            let cancelled = Arc::new(AtomicBool::new(false));
            let id = self.next_id;
            self.next_id += 1;
            jobs.send(Job { id, draw: draw.clone(), cancelled: cancelled.clone() })
                .map_err(|_| PolicyError::Config("the loader's worker threads have stopped".into()))?;
            self.pending.push_back(Pending { id, step, draw, cancelled });
        }
        Ok(())
    }

    /// Waits for job `id`'s result.
    fn wait(&mut self, id: u64) -> Result<TrainBatch> {
        loop {
            if let Some(r) = self.ready.remove(&id) {
                return r;
            }
            let rx = self.results.as_ref().ok_or_else(|| PolicyError::Config("no loader threads".into()))?;
            let (rid, r) =
                rx.recv().map_err(|_| PolicyError::Config("the loader's worker threads have stopped".into()))?;
            // Results of cancelled predictions are dropped on arrival.
            if self.pending.iter().any(|p| p.id == rid) || rid == id {
                self.ready.insert(rid, r);
            }
        }
    }
}

impl DataSource for StreamingSource {
    fn sample(&mut self, embodiment: Embodiment, batch: usize, rng: &mut ChaCha8Rng) -> Result<TrainBatch> {
        let len = self.shared.data(embodiment)?.len();
        let (indices, seed) = draw_batch(rng, len, batch, self.shared.augment.is_some());
        let draw = Draw { embodiment, indices, seed };
        if let Some(k) = self.pending.iter().position(|p| p.draw == draw) {
            // Predictions before the match were not asked for: cancel them.
            self.cancel_front(k);
            let p = self.pending.pop_front().ok_or_else(|| PolicyError::Shape("lost prediction".into()))?;
            self.stats.prefetched += 1;
            return self.wait(p.id);
        }
        self.stats.inline += 1;
        self.shared.load(&draw)
    }

    fn begin_step(&mut self, plan: &StepPlan) -> Result<()> {
        if self.jobs.is_none() {
            return Ok(());
        }
        let key = (plan.seed, plan.batch_size, plan.cotrain);
        // Predictions of earlier steps (never drawn) or of other settings are cancelled.
        let next = match self.planned {
            Some((s, b, c, next)) if (s, b, c) == key && next >= plan.step => next,
            _ => {
                self.cancel_front(self.pending.len());
                plan.step
            }
        };
        let stale = self.pending.iter().take_while(|p| p.step < plan.step).count();
        self.cancel_front(stale);
        let end = (plan.step + self.options.prefetch_steps).min(plan.steps.max(plan.step + 1));
        for step in next..end {
            self.predict(plan.seed, step, plan.batch_size, plan.cotrain)?;
        }
        self.planned = Some((plan.seed, plan.batch_size, plan.cotrain, next.max(end)));
        Ok(())
    }
}

impl Drop for StreamingSource {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for p in &self.pending {
            p.cancelled.store(true, Ordering::Relaxed);
        }
        // Closing the job channel ends each worker's loop once its current job is done.
        self.jobs = None;
        self.results = None;
        for w in self.workers.drain(..) {
            let _ = w.join();
        }
    }
}

fn worker(
    shared: &Shared,
    stop: &AtomicBool,
    jobs: &Mutex<Receiver<Job>>,
    results: &Sender<(u64, Result<TrainBatch>)>,
) {
    loop {
        let job = match jobs.lock() {
            Ok(rx) => rx.recv(),
            Err(_) => return,
        };
        let Ok(job) = job else { return };
        if stop.load(Ordering::Relaxed) {
            return;
        }
        if job.cancelled.load(Ordering::Relaxed) {
            continue;
        }
        let r =
            std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| shared.load(&job.draw))).unwrap_or_else(|_| {
                Err(PolicyError::Dataset(DatasetError::InvalidInput(format!(
                    "the loader thread panicked on a {} minibatch",
                    job.draw.embodiment.name()
                ))))
            });
        if results.send((job.id, r)).is_err() {
            return;
        }
    }
}
