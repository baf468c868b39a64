//! `trihands experiment cotrain`: the cotraining comparison measured honestly — both arms trained with
//! several seeds on the same data and budget, every (arm, seed) evaluated on the same unseen and training
//! environments with identical episodes, and the difference reported with intervals that respect the
//! clustering (seeds and environments).

use std::fmt::Write as _;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use trihands_dataset::TrainSet;
use trihands_policy::config::PolicyConfig;
use trihands_sim::robot::RigConfig;
use trihands_sim::rollout::{RolloutRecord, SuccessTable, write_rollouts};
use trihands_sim::stats::{Interval, clopper_pearson, wilson};
use trihands_sim::task::{EnvSpec, Split, TaskKind};

use crate::cmd::world::{self, ARMS, EvalJob, Scale, World};

/// Arguments of `trihands experiment`.
#[derive(clap::Args, Debug)]
pub struct ExperimentArgs {
    #[command(subcommand)]
    command: ExperimentCommand,
}

#[derive(clap::Subcommand, Debug)]
enum ExperimentCommand {
    /// Robot-only vs cotrained on the synthetic world: K seeds per arm, paired evaluation on the same
    /// unseen and training environments, per-seed paired differences and an environment-level bootstrap.
    Cotrain(CotrainArgs),
    /// Rung b of the diagnosis ladder: a robot-only policy trained on demonstrations of one environment
    /// (varied expert styles), evaluated on new episode seeds of that same environment.
    Memorise(MemoriseArgs),
}

#[derive(clap::Args, Debug)]
struct MemoriseArgs {
    /// Output folder.
    #[arg(long, default_value = "memorise-out")]
    out: PathBuf,
    /// Task.
    #[arg(long, default_value = "pick", value_parser = ["pick", "pull"])]
    task: String,
    /// Seed of the one training-palette environment.
    #[arg(long, default_value_t = 0)]
    env_seed: u64,
    /// Demonstrations (each with its own expert style); two more are held out for validation.
    #[arg(long, default_value_t = 16, value_parser = clap::value_parser!(u64).range(1..=1000))]
    demos: u64,
    /// Optimisation steps (measured for pick, environment 0: 4/20 after 2000 steps, 20/20 after 6000).
    #[arg(long, default_value_t = 6000, value_parser = clap::value_parser!(u64).range(1..=1_000_000))]
    steps: u64,
    /// Evaluation episodes (new noise seeds in the same environment).
    #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u64).range(1..=1000))]
    episodes: u64,
}

#[derive(clap::Args, Debug)]
struct CotrainArgs {
    /// Output folder (datasets, checkpoints, rollouts, report.md).
    #[arg(long, default_value = "experiment-out")]
    out: PathBuf,
    /// Reuse the robot and human datasets of an earlier `trihands demo --out DIR` (or of this command)
    /// instead of recording them again.
    #[arg(long)]
    data: Option<PathBuf>,
    /// Training seeds per arm.
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u64).range(1..=16))]
    seeds: u64,
    /// Unseen (test-palette) environments per task.
    #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u64).range(1..=1000))]
    test_envs: u64,
    /// New environments of the training palette per task (the convergence check).
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u64).range(1..=1000))]
    train_envs: u64,
    /// The demonstrations' own environments per task (`seen`; at most the number of demonstrations).
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u64).range(0..=10_000))]
    seen_envs: u64,
    /// Optimisation steps per run (every arm gets the same budget).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=1_000_000))]
    steps: Option<u64>,
    /// Bootstrap resamples of the environment-level interval on the difference.
    #[arg(long, default_value_t = 2000, value_parser = clap::value_parser!(u64).range(100..=100_000))]
    bootstrap: u64,
    /// Run settings (JSON; see `--print-config` for every field and its default). Flags given on the
    /// command line override the file.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Print the effective settings as JSON and exit.
    #[arg(long)]
    print_config: bool,
    /// Skip training: evaluate the checkpoints an earlier run of this command wrote to `--out`.
    #[arg(long)]
    evaluate_only: bool,
}

/// Settings of `trihands experiment cotrain --config FILE`. Every field is optional in the file and
/// defaults to the default demo's value.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ExperimentConfig {
    /// The policy every arm trains (its image sizes must match `rig`).
    pub policy: PolicyConfig,
    /// The robot's cameras and placement (demonstrations and evaluation).
    pub rig: RigConfig,
    /// Optimisation steps per run.
    pub train_steps: usize,
    /// Minibatch size per embodiment.
    pub batch: usize,
    /// Peak learning rate.
    pub lr: f64,
    /// Decay of the weights' moving average used for validation, checkpoint selection and evaluation
    /// (0: evaluate the trained weights).
    pub ema_decay: f64,
    /// Robot demonstrations per task (when recording; ignored with `--data`).
    pub robot_demos: usize,
    /// Human demonstrations per task (when recording; ignored with `--data`).
    pub human_demos: usize,
    /// Arms to train (`cotrained`, `robot-only`); the paired analysis needs both.
    pub arms: Vec<String>,
    /// Tasks to evaluate.
    pub tasks: Vec<TaskKind>,
}

impl Default for ExperimentConfig {
    fn default() -> Self {
        let scale = Scale::new(false);
        Self {
            policy: world::demo_policy_config(),
            rig: RigConfig::default(),
            train_steps: scale.train_steps,
            batch: scale.batch,
            lr: scale.lr,
            ema_decay: scale.ema_decay,
            robot_demos: scale.robot_demos,
            human_demos: scale.human_demos,
            arms: ARMS.iter().map(|(n, _)| n.to_string()).collect(),
            tasks: TaskKind::ALL.to_vec(),
        }
    }
}

impl ExperimentConfig {
    /// Reads a config file.
    pub fn load(path: &std::path::Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        let c: Self = serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
        Ok(c)
    }

    /// Checks that the settings are consistent and in range.
    pub fn validate(&self) -> Result<()> {
        self.policy.validate().context("policy")?;
        if self.policy.vision.image_size != self.rig.ego_size as usize {
            bail!(
                "policy.vision.image_size {} differs from rig.ego_size {}",
                self.policy.vision.image_size,
                self.rig.ego_size
            );
        }
        if self.policy.wrist_image_size != self.rig.wrist_size as usize {
            bail!(
                "policy.wrist_image_size {} differs from rig.wrist_size {}",
                self.policy.wrist_image_size,
                self.rig.wrist_size
            );
        }
        if !(1..=1_000_000).contains(&self.train_steps) {
            bail!("train_steps {} outside 1–1,000,000", self.train_steps);
        }
        if !(1..=4096).contains(&self.batch) {
            bail!("batch {} outside 1–4096", self.batch);
        }
        if !(self.lr.is_finite() && self.lr > 0.0 && self.lr < 1.0) {
            bail!("lr {} must be in (0, 1)", self.lr);
        }
        if !(0.0..1.0).contains(&self.ema_decay) {
            bail!("ema_decay {} must be in [0, 1)", self.ema_decay);
        }
        if !(1..=10_000).contains(&self.robot_demos) || !(1..=10_000).contains(&self.human_demos) {
            bail!("robot_demos and human_demos must be in 1–10,000");
        }
        if self.arms.is_empty() || self.tasks.is_empty() {
            bail!("arms and tasks must not be empty");
        }
        for a in &self.arms {
            if !ARMS.iter().any(|(n, _)| n == a) {
                bail!("unknown arm {a:?} (known: cotrained, robot-only)");
            }
        }
        Ok(())
    }
}

/// Runs `trihands experiment`.
pub fn run(args: &ExperimentArgs) -> Result<()> {
    match &args.command {
        ExperimentCommand::Cotrain(a) => cotrain(a),
        ExperimentCommand::Memorise(a) => memorise(a),
    }
}

fn memorise(args: &MemoriseArgs) -> Result<()> {
    let start = Instant::now();
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let task = TaskKind::from_name(&args.task).context("unknown task")?;
    let spec = EnvSpec { task, split: Split::Train, seed: args.env_seed };
    let mut scale = Scale::new(false);
    scale.train_steps = args.steps as usize;
    let mut w = World::new(scale)?;
    let episodes: Vec<world::DemoEpisode> = (0..args.demos + 2)
        .map(|i| world::DemoEpisode { spec, validation: i >= args.demos, style_seed: Some(1_000 + i) })
        .collect();
    world::record_robot_demos(&args.out, &mut w, episodes)?;
    let set = w.robot_set.clone().context("no robot set")?;
    let config = world::demo_policy_config();
    let (robot, val) = world::robot_splits(&set, &w.demo_episodes, &config)?;
    let val_batches = world::validation_batches(&val, 32, 4)?;
    let jobs = vec![world::ArmJob { name: "robot-only".into(), cotrain: false, seed: world::FIRST_TRAIN_SEED }];
    let trained = world::train_jobs(&config, &w.scale, &jobs, &robot, &robot, &val_batches)?;
    let arm = trained.into_iter().next().context("no trained policy")?;
    let normalizer = robot.normalizer.clone();
    // The same environment every episode.
    let specs: Vec<EnvSpec> = (0..args.episodes).map(|_| spec).collect();
    let cfg = world::eval_episode_config(&w);
    let job = EvalJob { arm: "robot-only".into(), train_seed: None, policy: &arm.policy };
    // Seeded noise, one seed per episode, so that the episodes of the one environment differ.
    let seeds: Vec<u64> = (0..args.episodes).map(|i| 7_000 + i).collect();
    let results = world::evaluate(&w.rig, &normalizer, &[job], &specs, &seeds, &cfg, false)?;
    let ok = results.iter().filter(|(r, _)| r.success).count();
    let text = format!(
        "# Memorisation (rung b)\n\nTask {}, environment seed {}: {} demonstrations (+2 for validation) with varied \
         expert styles, robot-only, {} steps ({:.0} s; checkpoint at step {}). Success on {} new episode seeds of \
         the same environment: **{ok}/{}**.\n\nTotal {:.1} s.\n",
        args.task,
        args.env_seed,
        args.demos,
        args.steps,
        arm.seconds,
        arm.selected_step,
        args.episodes,
        args.episodes,
        start.elapsed().as_secs_f64()
    );
    crate::cmd::write_atomic(&args.out.join("memorise.md"), text.as_bytes())?;
    println!("{text}");
    Ok(())
}

fn cotrain(args: &CotrainArgs) -> Result<()> {
    let start = Instant::now();
    let mut settings = match &args.config {
        Some(path) => ExperimentConfig::load(path)?,
        None => ExperimentConfig::default(),
    };
    if let Some(steps) = args.steps {
        settings.train_steps = steps as usize;
    }
    settings.validate()?;
    if args.print_config {
        println!("{}", serde_json::to_string_pretty(&settings)?);
        return Ok(());
    }
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let scale = Scale {
        train_steps: settings.train_steps,
        batch: settings.batch,
        lr: settings.lr,
        ema_decay: settings.ema_decay,
        robot_demos: settings.robot_demos,
        human_demos: settings.human_demos,
        ..Scale::new(false)
    };
    let mut w = World::with_rig(scale, &settings.rig)?;
    w.config = settings.policy.clone();
    w.arms =
        ARMS.iter().filter(|(n, _)| settings.arms.iter().any(|a| a == n)).map(|(n, c)| (n.to_string(), *c)).collect();
    w.seeds = args.seeds as usize;
    crate::cmd::write_atomic(
        &args.out.join("experiment_config.json"),
        serde_json::to_string_pretty(&settings)?.as_bytes(),
    )?;
    let data = args.data.clone().unwrap_or_else(|| args.out.clone());
    if args.data.is_none() {
        eprintln!("[1/3] recording robot and human demonstrations");
        world::robot_stage(&args.out, &mut w)?;
        let model = args.out.join("mano/synthetic_mano_right.npz");
        crate::cmd::write_atomic(&model, crate::cmd::demo::SYNTHETIC_MANO_NPZ)?;
        world::human_stage(&args.out, &mut w, &model)?;
    } else {
        w.robot_set = Some(TrainSet::open(&data.join("datasets/robot")).context("reading the robot set of --data")?);
        w.human_set = Some(TrainSet::open(&data.join("datasets/human")).context("reading the human set of --data")?);
    }
    if args.evaluate_only {
        eprintln!("[2/3] loading {} arms × {} seeds from {}", w.arms.len(), args.seeds, args.out.display());
        world::load_demo_episodes(&data, &mut w)?;
        let set = w.robot_set.as_ref().context("no robot set")?;
        w.robot_normalizer = set.stats.features.get(trihands_dataset::trainset::keys::ACTION).cloned();
        let device = trihands_policy::device::parse_device("flex")?;
        for job in world::arm_jobs(&w.arms, w.seeds) {
            let dir = args.out.join("policies").join(world::checkpoint_name(&job.name, job.seed, w.seeds));
            let policy = trihands_policy::Policy::load(&dir, &device)
                .with_context(|| format!("loading {} (train it first, without --evaluate-only)", dir.display()))?;
            w.policies.push(world::TrainedPolicy { arm: job.name, seed: job.seed, policy, history: Vec::new() });
        }
    } else {
        eprintln!("[2/3] training {} arms × {} seeds", w.arms.len(), args.seeds);
        let summary = world::train_stage_into(&data, &args.out, &mut w)?;
        eprintln!("{summary}");
    }
    eprintln!("[3/3] evaluating");
    let normalizer = w.robot_normalizer.clone().context("no robot normaliser")?;
    let mut specs = Vec::new();
    for &task in &settings.tasks {
        specs.extend((0..args.test_envs).map(|i| EnvSpec { task, split: Split::Test, seed: 50_000 + i }));
        specs.extend((0..args.train_envs).map(|i| EnvSpec { task, split: Split::Train, seed: 90_000 + i }));
        specs.extend(world::seen_specs(&w.demo_episodes, task, args.seen_envs as usize));
    }
    let cfg = world::eval_episode_config(&w);
    let jobs: Vec<EvalJob> = w
        .policies
        .iter()
        .map(|p| EvalJob { arm: p.arm.clone(), train_seed: Some(p.seed), policy: &p.policy })
        .collect();
    let seeds: Vec<u64> = specs.iter().map(|s| s.seed).collect();
    let records: Vec<RolloutRecord> = world::evaluate(&w.rig, &normalizer, &jobs, &specs, &seeds, &cfg, w.zero_noise)?
        .into_iter()
        .map(|(r, _)| r)
        .collect();
    let dir = args.out.join("experiment");
    std::fs::create_dir_all(&dir)?;
    write_rollouts(dir.join("rollouts.jsonl"), &records)?;
    let table = SuccessTable::from_records(&records, 0.95)?;
    let analysis = if w.arms.len() == ARMS.len() {
        let a = analyse(&records, "cotrained", "robot-only", args.bootstrap as usize, 0.95)?;
        crate::cmd::write_atomic(&dir.join("analysis.json"), serde_json::to_string_pretty(&a)?.as_bytes())?;
        Some(a)
    } else {
        None
    };
    let mut report = String::from("# trihands experiment: cotrained vs robot-only\n\n");
    writeln!(
        report,
        "Command: `{}`. {} seeds per arm, {} optimisation steps per run, batch {} per embodiment; every (arm, \
         seed) evaluated per task on the same {} unseen environments, {} new layouts of the training palette and \
         {} of the demonstrations' own environments (`seen`), with identical episode seeds. Checkpoint per run: the lowest validation loss on held-out robot demonstrations.\n",
        std::env::args().collect::<Vec<_>>().join(" "),
        args.seeds,
        w.scale.train_steps,
        w.scale.batch,
        args.test_envs,
        args.train_envs,
        args.seen_envs,
    )?;
    writeln!(report, "## Success (pooled over seeds)\n\n{}\n", table.to_markdown())?;
    writeln!(report, "Failures: {}.\n", world::grasp_summary(&records))?;
    match &analysis {
        Some(a) => report.push_str(&a.to_markdown()),
        None => report.push_str("(One arm only: no paired comparison.)\n"),
    }
    writeln!(report, "\nTotal: {:.1} min\n", start.elapsed().as_secs_f64() / 60.0)?;
    crate::cmd::write_atomic(&dir.join("report.md"), report.as_bytes())?;
    println!("{report}");
    println!("written to {}", dir.display());
    Ok(())
}

/// Success of one arm on one split.
#[derive(Debug, Clone, Serialize)]
pub struct ArmSplit {
    /// Arm.
    pub arm: String,
    /// Split (`test`, `train`).
    pub environment: String,
    /// Successes over all seeds.
    pub successes: u64,
    /// Episodes over all seeds.
    pub episodes: u64,
    /// Pooled Clopper–Pearson interval.
    pub clopper_pearson: Interval,
    /// Pooled Wilson interval.
    pub wilson: Interval,
    /// Success rate of each seed, in seed order.
    pub per_seed: Vec<(u64, f64)>,
}

/// The paired comparison on one split.
#[derive(Debug, Clone, Serialize)]
pub struct Difference {
    /// Split.
    pub environment: String,
    /// `rate(a) − rate(b)` of the k-th seed of each arm (seeds paired in order), on the same episodes.
    pub per_seed: Vec<f64>,
    /// Mean over seeds of the rate difference.
    pub mean: f64,
    /// Percentile bootstrap interval of the mean difference, resampling environments (task, seed of the
    /// scene) with replacement and keeping every seed's episode of a drawn environment together.
    pub bootstrap: Interval,
    /// Seed-level interval: resampling the paired seed differences (wide with few seeds).
    pub seed_bootstrap: Interval,
}

/// The whole analysis.
#[derive(Debug, Clone, Serialize)]
pub struct Analysis {
    /// First arm (`a` in the differences).
    pub a: String,
    /// Second arm.
    pub b: String,
    /// Per arm and split.
    pub arms: Vec<ArmSplit>,
    /// Per split.
    pub differences: Vec<Difference>,
    /// Bootstrap resamples.
    pub resamples: usize,
}

impl Analysis {
    /// The analysis as Markdown, with a verdict read from the intervals alone.
    pub fn to_markdown(&self) -> String {
        let pct = |v: f64| format!("{:.1}", 100.0 * v);
        let mut s = String::from("## Per arm (all seeds pooled) and per seed\n\n");
        s.push_str("| environments | arm | successes | rate | 95% Clopper–Pearson | 95% Wilson | per seed |\n|---|---|---|---|---|---|---|\n");
        for a in &self.arms {
            let seeds: Vec<String> = a.per_seed.iter().map(|(seed, r)| format!("{seed}: {}%", pct(*r))).collect();
            s.push_str(&format!(
                "| {} | {} | {}/{} | {}% | [{}, {}] | [{}, {}] | {} |\n",
                a.environment,
                a.arm,
                a.successes,
                a.episodes,
                pct(a.clopper_pearson.estimate),
                pct(a.clopper_pearson.lower),
                pct(a.clopper_pearson.upper),
                pct(a.wilson.lower),
                pct(a.wilson.upper),
                seeds.join(", ")
            ));
        }
        s.push_str(&format!(
            "\n## Difference {} − {} (percentage points; paired episodes)\n\n| environments | per seed | mean | 95% environment bootstrap | 95% seed bootstrap | verdict |\n|---|---|---|---|---|---|\n",
            self.a, self.b
        ));
        for d in &self.differences {
            let verdict = if d.bootstrap.lower > 0.0 {
                format!("{} helps", self.a)
            } else if d.bootstrap.upper < 0.0 {
                format!("{} hurts", self.a)
            } else {
                "inconclusive".to_string()
            };
            let seeds: Vec<String> = d.per_seed.iter().map(|v| format!("{:+.1}", 100.0 * v)).collect();
            s.push_str(&format!(
                "| {} | {} | {:+.1} | [{:+.1}, {:+.1}] | [{:+.1}, {:+.1}] | {verdict} |\n",
                d.environment,
                seeds.join(", "),
                100.0 * d.mean,
                100.0 * d.bootstrap.lower,
                100.0 * d.bootstrap.upper,
                100.0 * d.seed_bootstrap.lower,
                100.0 * d.seed_bootstrap.upper,
            ));
        }
        s.push_str(&format!(
            "\nThe environment bootstrap ({} resamples) draws environments with replacement and keeps all seeds' \
             episodes of a drawn environment together, so it accounts for the environment clustering; the seed \
             bootstrap resamples the per-seed paired differences (training-seed clustering; coarse with few seeds). \
             The verdict reads the environment interval only: \"helps\"/\"hurts\" when it excludes 0.\n",
            self.resamples
        ));
        s
    }
}

/// Success of every episode of one (arm, seed), by (task, environment seed).
type Outcomes = std::collections::BTreeMap<(String, u64), bool>;

fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((sorted.len() - 1) as f64 * q).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

/// Per-arm rates, per-seed paired differences and bootstrap intervals of arm `a` minus arm `b`. Seeds of
/// each arm are paired in ascending order; every arm must have the same number of seeds and the same
/// episodes (task, environment seed) on each split.
pub fn analyse(records: &[RolloutRecord], a: &str, b: &str, resamples: usize, confidence: f64) -> Result<Analysis> {
    use std::collections::{BTreeMap, BTreeSet};
    let alpha = 1.0 - confidence;
    let splits: BTreeSet<&str> = records.iter().map(|r| r.environment.as_str()).collect();
    let mut arms = Vec::new();
    let mut differences = Vec::new();
    for split in splits {
        // outcome[arm][seed][(task, env seed)]
        let mut outcome: BTreeMap<&str, BTreeMap<u64, Outcomes>> = BTreeMap::new();
        for r in records.iter().filter(|r| r.environment == split) {
            outcome
                .entry(r.policy.as_str())
                .or_default()
                .entry(r.train_seed.unwrap_or(0))
                .or_default()
                .insert((r.task.clone(), r.seed), r.success);
        }
        for (arm, seeds) in &outcome {
            let (k, n) =
                seeds.values().flat_map(|m| m.values()).fold((0u64, 0u64), |(k, n), &s| (k + u64::from(s), n + 1));
            arms.push(ArmSplit {
                arm: arm.to_string(),
                environment: split.to_string(),
                successes: k,
                episodes: n,
                clopper_pearson: clopper_pearson(k, n, confidence)?,
                wilson: wilson(k, n, confidence)?,
                per_seed: seeds
                    .iter()
                    .map(|(s, m)| (*s, m.values().filter(|v| **v).count() as f64 / m.len().max(1) as f64))
                    .collect(),
            });
        }
        let (Some(sa), Some(sb)) = (outcome.get(a), outcome.get(b)) else { continue };
        if sa.len() != sb.len() {
            bail!("{split}: arm `{a}` has {} seeds, `{b}` has {}", sa.len(), sb.len());
        }
        let envs: Vec<(String, u64)> = sa.values().next().map(|m| m.keys().cloned().collect()).unwrap_or_default();
        for m in sa.values().chain(sb.values()) {
            if m.len() != envs.len() || !envs.iter().all(|e| m.contains_key(e)) {
                bail!("{split}: the arms were not evaluated on the same episodes");
            }
        }
        // diff[seed pair][env] = success(a) − success(b)
        let diff: Vec<Vec<f64>> = sa
            .values()
            .zip(sb.values())
            .map(|(ma, mb)| envs.iter().map(|e| f64::from(u8::from(ma[e])) - f64::from(u8::from(mb[e]))).collect())
            .collect();
        let per_seed: Vec<f64> = diff.iter().map(|d| d.iter().sum::<f64>() / d.len().max(1) as f64).collect();
        let mean = per_seed.iter().sum::<f64>() / per_seed.len().max(1) as f64;
        let mut rng = ChaCha8Rng::seed_from_u64(0x0b00_7571);
        let ne = envs.len();
        let mut boot: Vec<f64> = (0..resamples)
            .map(|_| {
                let draw: Vec<usize> = (0..ne).map(|_| rng.random_range(0..ne)).collect();
                diff.iter().map(|d| draw.iter().map(|&i| d[i]).sum::<f64>() / ne as f64).sum::<f64>()
                    / diff.len() as f64
            })
            .collect();
        boot.sort_by(f64::total_cmp);
        let ns = per_seed.len();
        let mut seed_boot: Vec<f64> = (0..resamples)
            .map(|_| (0..ns).map(|_| per_seed[rng.random_range(0..ns)]).sum::<f64>() / ns as f64)
            .collect();
        seed_boot.sort_by(f64::total_cmp);
        let interval = |v: &[f64]| Interval {
            estimate: mean,
            lower: percentile(v, alpha / 2.0),
            upper: percentile(v, 1.0 - alpha / 2.0),
        };
        differences.push(Difference {
            environment: split.to_string(),
            per_seed,
            mean,
            bootstrap: interval(&boot),
            seed_bootstrap: interval(&seed_boot),
        });
    }
    Ok(Analysis { a: a.to_string(), b: b.to_string(), arms, differences, resamples })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rec(policy: &str, seed: u64, env: u64, success: bool) -> RolloutRecord {
        RolloutRecord {
            policy: policy.into(),
            task: "pick".into(),
            environment: "test".into(),
            episode: env,
            seed: 50_000 + env,
            success,
            steps: 10,
            reason: None,
            train_seed: Some(seed),
            grasp_offset_m: None,
        }
    }

    #[test]
    fn paired_differences_and_bootstrap_bracket_the_truth() {
        // Arm a succeeds on envs 0..30 of 40, arm b on 0..10, for both seeds: +50 points everywhere.
        let mut r = Vec::new();
        for seed in [7, 8] {
            for e in 0..40 {
                r.push(rec("a", seed, e, e < 30));
                r.push(rec("b", seed, e, e < 10));
            }
        }
        let an = analyse(&r, "a", "b", 1000, 0.95).unwrap();
        let d = &an.differences[0];
        assert_eq!(d.per_seed, vec![0.5, 0.5]);
        assert!((d.mean - 0.5).abs() < 1e-12);
        assert!(d.bootstrap.lower > 0.25 && d.bootstrap.upper < 0.75 && d.bootstrap.lower < 0.5);
        assert!(an.to_markdown().contains("a helps"));
        let a = an.arms.iter().find(|x| x.arm == "a").unwrap();
        assert_eq!((a.successes, a.episodes), (60, 80));
        // No difference: the interval contains 0 and the verdict says so.
        let same: Vec<RolloutRecord> =
            r.iter().map(|x| RolloutRecord { success: x.seed % 2 == 0, ..x.clone() }).collect();
        let an = analyse(&same, "a", "b", 1000, 0.95).unwrap();
        assert!(an.differences[0].bootstrap.lower <= 0.0 && an.differences[0].bootstrap.upper >= 0.0);
        assert!(an.to_markdown().contains("inconclusive"));
    }

    #[test]
    fn unpaired_evaluations_are_refused() {
        let r = vec![rec("a", 7, 0, true), rec("b", 7, 1, true)];
        assert!(analyse(&r, "a", "b", 100, 0.95).is_err());
        let r = vec![rec("a", 7, 0, true), rec("a", 8, 0, true), rec("b", 7, 0, true)];
        assert!(analyse(&r, "a", "b", 100, 0.95).is_err());
    }

    #[test]
    fn the_default_config_round_trips_and_validates() {
        let c = ExperimentConfig::default();
        c.validate().unwrap();
        let text = serde_json::to_string(&c).unwrap();
        let back: ExperimentConfig = serde_json::from_str(&text).unwrap();
        assert_eq!(back.policy, c.policy);
        // A partial file keeps the defaults of what it leaves out.
        let partial: ExperimentConfig =
            serde_json::from_str(r#"{"train_steps": 500, "arms": ["robot-only"]}"#).unwrap();
        assert_eq!((partial.train_steps, partial.batch), (500, c.batch));
        partial.validate().unwrap();
    }

    #[test]
    fn inconsistent_configs_are_refused() {
        let mut c = ExperimentConfig::default();
        c.rig.ego_size = 48;
        assert!(c.validate().unwrap_err().to_string().contains("ego_size"));
        let c = ExperimentConfig { arms: vec!["shared".into()], ..Default::default() };
        assert!(c.validate().is_err());
        let c = ExperimentConfig { lr: f64::NAN, ..Default::default() };
        assert!(c.validate().is_err());
        assert!(serde_json::from_str::<ExperimentConfig>(r#"{"trian_steps": 5}"#).is_err());
    }
}
