//! Rollout logs and the paper's success-rate tables.
//!
//! A rollout log is JSON Lines: one [`RolloutRecord`] object per line (blank lines are ignored). Several
//! logs can be pooled; [`SuccessTable::from_records`] turns the records into one table per environment split
//! (train environments, unseen test environments): rows are policies, columns are tasks, then the mean over
//! tasks and the pooled rate.
//!
//! ```text
//! {"policy":"cotrained","task":"pick","environment":"test","episode":0,"seed":17,"success":true,"steps":212}
//! {"policy":"cotrained","task":"pick","environment":"test","episode":1,"seed":18,"success":false,"steps":400,"reason":"timeout"}
//! ```

use std::collections::BTreeSet;
use std::io::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{Result, SimError};
use crate::stats::{Interval, clopper_pearson, gaussian_mean_interval, wilson};

/// One closed-loop evaluation episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RolloutRecord {
    /// The evaluated policy (the experiment arm), e.g. `"cotrained"` or `"robot-only"`.
    pub policy: String,
    /// The task, e.g. `"pick"`.
    pub task: String,
    /// The environment split: `"seen"` (the layouts the robot demonstrations were recorded in), `"train"`
    /// (new layouts of the training palette) or `"test"` (unseen palette).
    pub environment: String,
    /// Episode index, unique per (policy, training seed, environment, task).
    pub episode: u64,
    /// The seed that drew the episode's scene and variation.
    pub seed: u64,
    /// Whether the task's success check passed.
    pub success: bool,
    /// Control steps executed.
    pub steps: u64,
    /// Why the episode ended (e.g. `"timeout"`, `"dropped"`), if recorded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
    /// The training seed of the evaluated policy, when its arm was trained with several (records of one
    /// arm and different seeds are pooled in the tables and paired in experiments).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub train_seed: Option<u64>,
    /// Tool centre minus grasp point (world x, y, z; m) when the gripper first closed, if it did.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub grasp_offset_m: Option<[f64; 3]>,
}

/// Reads a JSON Lines rollout log; a malformed line is a [`SimError::Parse`] naming the file and the line.
pub fn read_rollouts(path: impl AsRef<Path>) -> Result<Vec<RolloutRecord>> {
    let path = path.as_ref();
    let text = std::fs::read_to_string(path).map_err(|source| SimError::Io { path: path.to_owned(), source })?;
    let parse_error = |line: usize, message: String| SimError::Parse { path: path.to_owned(), line, message };
    let mut records = Vec::new();
    for (index, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let record: RolloutRecord =
            serde_json::from_str(line).map_err(|e| parse_error(index + 1, format!("not a rollout record: {e}")))?;
        for (field, value) in [("policy", &record.policy), ("task", &record.task), ("environment", &record.environment)]
        {
            if value.trim().is_empty() {
                return Err(parse_error(index + 1, format!("empty `{field}`")));
            }
        }
        records.push(record);
    }
    Ok(records)
}

/// Reads several rollout logs and concatenates their records in order.
pub fn read_rollout_files(paths: &[PathBuf]) -> Result<Vec<RolloutRecord>> {
    let mut all = Vec::new();
    for path in paths {
        all.extend(read_rollouts(path)?);
    }
    Ok(all)
}

/// Writes a JSON Lines rollout log atomically: a temporary file in the same folder, synced, then renamed over
/// `path`, so a reader never sees half a log.
pub fn write_rollouts(path: impl AsRef<Path>, records: &[RolloutRecord]) -> Result<()> {
    let path = path.as_ref();
    let mut text = String::new();
    for (index, record) in records.iter().enumerate() {
        let line = serde_json::to_string(record).map_err(|e| SimError::Parse {
            path: path.to_owned(),
            line: index + 1,
            message: format!("cannot serialise the record: {e}"),
        })?;
        text.push_str(&line);
        text.push('\n');
    }
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let name = path.file_name().ok_or_else(|| SimError::InvalidConfig(format!("{}: not a file", path.display())))?;
    std::fs::create_dir_all(dir).map_err(|source| SimError::Io { path: dir.to_owned(), source })?;
    // A fresh name (`create_new`) so two writers never share a temporary file.
    let mut attempt = 0u32;
    let (tmp, mut file) = loop {
        let mut tmp_name = std::ffi::OsString::from(".");
        tmp_name.push(name);
        tmp_name.push(format!(".{}.{attempt}.tmp", std::process::id()));
        let tmp = dir.join(tmp_name);
        match std::fs::File::create_new(&tmp) {
            Ok(file) => break (tmp, file),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists && attempt < 1000 => attempt += 1,
            Err(source) => return Err(SimError::Io { path: tmp, source }),
        }
    };
    let written = file.write_all(text.as_bytes()).and_then(|()| file.sync_all());
    drop(file);
    if let Err(source) = written.and_then(|()| std::fs::rename(&tmp, path)) {
        let _ = std::fs::remove_file(&tmp);
        return Err(SimError::Io { path: path.to_owned(), source });
    }
    Ok(())
}

/// One cell of the table: a policy's episodes of one task in one split.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TaskStats {
    /// The task.
    pub task: String,
    /// Successful episodes `k`.
    pub successes: u64,
    /// Episodes `n`.
    pub episodes: u64,
    /// `k / n`.
    pub rate: f64,
    /// Exact (Clopper–Pearson) interval of the rate.
    pub clopper_pearson: Interval,
    /// Wilson score interval of the rate.
    pub wilson: Interval,
}

/// The summary of a policy over all tasks of a split.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MeanStats {
    /// Tasks the policy was evaluated on in this split.
    pub tasks: usize,
    /// The paper's mean over tasks: unweighted mean of the per-task rates with the Gaussian interval
    /// (`mean ± z·s/√n` over tasks); `None` with fewer than two tasks.
    pub gaussian: Option<Interval>,
    /// All successes of the split.
    pub pooled_successes: u64,
    /// All episodes of the split.
    pub pooled_episodes: u64,
    /// Exact interval of the pooled rate.
    pub pooled_clopper_pearson: Interval,
    /// Wilson interval of the pooled rate.
    pub pooled_wilson: Interval,
}

/// One row: a policy in a split.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PolicyRow {
    /// The policy.
    pub policy: String,
    /// One entry per task of [`SplitTable::tasks`], in that order; `None` where the policy has no episode.
    pub tasks: Vec<Option<TaskStats>>,
    /// Mean and pooled statistics.
    pub mean: MeanStats,
}

/// The table of one environment split.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SplitTable {
    /// The split (`"train"`, `"test"`, or another name found in the logs).
    pub environment: String,
    /// Column order: tasks in order of first appearance in the records.
    pub tasks: Vec<String>,
    /// Rows: policies in order of first appearance in the records.
    pub rows: Vec<PolicyRow>,
}

/// Success rates per (policy, split, task) with their intervals, and per (policy, split) summaries.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SuccessTable {
    /// The confidence level of every interval.
    pub confidence: f64,
    /// Splits: `"seen"` first, then `"train"`, `"test"`, then any other in order of first appearance.
    pub splits: Vec<SplitTable>,
}

/// Distinct values in order of first appearance.
fn first_seen<'a>(values: impl Iterator<Item = &'a str>) -> Vec<String> {
    let mut out: Vec<String> = Vec::new();
    for v in values {
        if !out.iter().any(|o| o == v) {
            out.push(v.to_owned());
        }
    }
    out
}

impl SuccessTable {
    /// Tabulates rollout records at a confidence level (e.g. 0.95).
    ///
    /// No records, an invalid confidence, or the same (policy, environment, task, episode) twice (a log
    /// pooled twice would otherwise double its weight) are [`SimError::InvalidConfig`].
    pub fn from_records(records: &[RolloutRecord], confidence: f64) -> Result<Self> {
        if records.is_empty() {
            return Err(SimError::InvalidConfig("no rollout records".to_owned()));
        }
        let mut seen = BTreeSet::new();
        for r in records {
            if !seen.insert((r.policy.as_str(), r.train_seed, r.environment.as_str(), r.task.as_str(), r.episode)) {
                return Err(SimError::InvalidConfig(format!(
                    "episode {} of policy `{}` (training seed {:?}), task `{}`, environment `{}` appears twice",
                    r.episode, r.policy, r.train_seed, r.task, r.environment
                )));
            }
        }
        let mut environments = first_seen(records.iter().map(|r| r.environment.as_str()));
        environments.sort_by_key(|e| match e.as_str() {
            "seen" => 0,
            "train" => 1,
            "test" => 2,
            _ => 3,
        });
        let mut splits = Vec::with_capacity(environments.len());
        for environment in environments {
            let in_split: Vec<&RolloutRecord> = records.iter().filter(|r| r.environment == environment).collect();
            let tasks = first_seen(in_split.iter().map(|r| r.task.as_str()));
            let policies = first_seen(in_split.iter().map(|r| r.policy.as_str()));
            let mut rows = Vec::with_capacity(policies.len());
            for policy in policies {
                let mut cells = Vec::with_capacity(tasks.len());
                for task in &tasks {
                    let (k, n) = in_split
                        .iter()
                        .filter(|r| r.policy == policy && &r.task == task)
                        .fold((0u64, 0u64), |(k, n), r| (k + u64::from(r.success), n + 1));
                    cells.push(if n == 0 {
                        None
                    } else {
                        Some(TaskStats {
                            task: task.clone(),
                            successes: k,
                            episodes: n,
                            rate: k as f64 / n as f64,
                            clopper_pearson: clopper_pearson(k, n, confidence)?,
                            wilson: wilson(k, n, confidence)?,
                        })
                    });
                }
                let evaluated: Vec<&TaskStats> = cells.iter().flatten().collect();
                let rates: Vec<f64> = evaluated.iter().map(|t| t.rate).collect();
                let pooled_successes = evaluated.iter().map(|t| t.successes).sum();
                let pooled_episodes = evaluated.iter().map(|t| t.episodes).sum();
                let mean = MeanStats {
                    tasks: evaluated.len(),
                    gaussian: if rates.len() >= 2 { Some(gaussian_mean_interval(&rates, confidence)?) } else { None },
                    pooled_successes,
                    pooled_episodes,
                    pooled_clopper_pearson: clopper_pearson(pooled_successes, pooled_episodes, confidence)?,
                    pooled_wilson: wilson(pooled_successes, pooled_episodes, confidence)?,
                };
                rows.push(PolicyRow { policy, tasks: cells, mean });
            }
            splits.push(SplitTable { environment, tasks, rows });
        }
        Ok(Self { confidence, splits })
    }

    /// The tables in Markdown, in the paper's layout: per split, rows = policies, columns = tasks, then
    /// "mean" (Gaussian over tasks) and "pooled"; each cell `rate % [lo, hi] (k/n)`. The first table of a
    /// split has Clopper–Pearson intervals, the second Wilson intervals; a footnote says how each is made.
    pub fn to_markdown(&self) -> String {
        let level = format!("{}%", trim_number(self.confidence * 100.0));
        let mut out = String::new();
        for split in &self.splits {
            let title = match split.environment.as_str() {
                "seen" => "Demonstration environments (the robot demos' own layouts)".to_owned(),
                "train" => "Train environments (new layouts of the training palette)".to_owned(),
                "test" => "Unseen test environments".to_owned(),
                other => format!("Environments `{other}`"),
            };
            for (method, pick, pooled_of) in METHODS {
                out.push_str(&format!("### {title}: success rate, {level} {method} intervals\n\n"));
                out.push_str("| policy |");
                for task in &split.tasks {
                    out.push_str(&format!(" {task} |"));
                }
                out.push_str(" mean | pooled |\n|---|");
                out.push_str(&"---|".repeat(split.tasks.len() + 2));
                out.push('\n');
                for row in &split.rows {
                    out.push_str(&format!("| {} |", row.policy));
                    for cell in &row.tasks {
                        match cell {
                            Some(t) => {
                                out.push_str(&format!(" {} ({}/{}) |", cell_text(pick(t)), t.successes, t.episodes))
                            }
                            None => out.push_str(" — |"),
                        }
                    }
                    match row.mean.gaussian {
                        Some(g) => out.push_str(&format!(" {} |", cell_text(g))),
                        None => out.push_str(" n/a |"),
                    }
                    out.push_str(&format!(
                        " {} ({}/{}) |\n",
                        cell_text(pooled_of(&row.mean)),
                        row.mean.pooled_successes,
                        row.mean.pooled_episodes
                    ));
                }
                out.push('\n');
            }
        }
        out.push_str(&format!(
            "Cells: success rate with its two-sided {level} interval, successes/episodes. \
             mean: unweighted mean of the per-task rates ± z·s/√n (s the sample standard deviation over tasks, \
             ddof = 1; Gaussian, not clipped to [0, 100]); n/a with fewer than two tasks. pooled: all episodes of the \
             split together. —: no episode.\n"
        ));
        out
    }

    /// The table as pretty-printed JSON (the same structure as the Rust types).
    pub fn to_json(&self) -> Result<String> {
        serde_json::to_string_pretty(self).map_err(|e| SimError::InvalidConfig(format!("serialising the table: {e}")))
    }
}

/// The interval that a cell and the pooled column show.
type Pick<T> = fn(&T) -> Interval;

/// The two tables of a split: (name, cell interval, pooled interval).
const METHODS: [(&str, Pick<TaskStats>, Pick<MeanStats>); 2] = [
    ("Clopper–Pearson (exact)", |t| t.clopper_pearson, |m| m.pooled_clopper_pearson),
    ("Wilson score", |t| t.wilson, |m| m.pooled_wilson),
];

/// `rate % [lo, hi]` in percent with one decimal.
fn cell_text(i: Interval) -> String {
    format!("{:.1}% [{:.1}, {:.1}]", 100.0 * i.estimate, 100.0 * i.lower, 100.0 * i.upper)
}

/// A confidence percentage without trailing zeros (95, 99.9).
fn trim_number(x: f64) -> String {
    let s = format!("{x:.6}");
    s.trim_end_matches('0').trim_end_matches('.').to_owned()
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    fn record(policy: &str, task: &str, environment: &str, episode: u64, success: bool) -> RolloutRecord {
        RolloutRecord {
            policy: policy.to_owned(),
            task: task.to_owned(),
            environment: environment.to_owned(),
            episode,
            seed: 1000 + episode,
            success,
            steps: if success { 120 } else { 300 },
            reason: (!success).then(|| "timeout".to_owned()),
            train_seed: None,
            grasp_offset_m: None,
        }
    }

    /// `k` successes then `n − k` failures.
    fn episodes(policy: &str, task: &str, environment: &str, k: u64, n: u64) -> Vec<RolloutRecord> {
        (0..n).map(|e| record(policy, task, environment, e, e < k)).collect()
    }

    fn example() -> Vec<RolloutRecord> {
        let mut r = Vec::new();
        r.extend(episodes("cotrained", "pick", "test", 3, 5));
        r.extend(episodes("cotrained", "pull", "test", 4, 5));
        r.extend(episodes("robot-only", "pick", "test", 1, 5));
        r.extend(episodes("robot-only", "pull", "test", 0, 5));
        r.extend(episodes("cotrained", "pick", "train", 5, 5));
        r.extend(episodes("robot-only", "pick", "train", 4, 5));
        r
    }

    #[test]
    fn hand_checked_table() {
        let table = SuccessTable::from_records(&example(), 0.95).unwrap();
        // Train comes first even though test appears first in the records.
        let names: Vec<&str> = table.splits.iter().map(|s| s.environment.as_str()).collect();
        assert_eq!(names, ["train", "test"]);
        let test = &table.splits[1];
        assert_eq!(test.tasks, ["pick", "pull"]);
        let cotrained = &test.rows[0];
        assert_eq!(cotrained.policy, "cotrained");
        let pick = cotrained.tasks[0].as_ref().unwrap();
        assert_eq!((pick.successes, pick.episodes), (3, 5));
        assert_relative_eq!(pick.rate, 0.6);
        // scipy binomtest(3, 5).proportion_ci(method='exact' / 'wilson').
        assert_relative_eq!(pick.clopper_pearson.lower, 0.14663279963467254, epsilon = 1e-10);
        assert_relative_eq!(pick.clopper_pearson.upper, 0.9472550494736843, epsilon = 1e-10);
        assert_relative_eq!(pick.wilson.lower, 0.23072428127601297, epsilon = 1e-12);
        let pull = cotrained.tasks[1].as_ref().unwrap();
        assert_relative_eq!(pull.clopper_pearson.lower, 0.28358206388191054, epsilon = 1e-10);
        assert_relative_eq!(pull.clopper_pearson.upper, 0.9949492366205319, epsilon = 1e-10);
        // Mean of 0.6 and 0.8: 0.7 ± z·(√0.02)/√2 = 0.7 ± 0.1·z.
        let mean = cotrained.mean.gaussian.unwrap();
        assert_relative_eq!(mean.estimate, 0.7, epsilon = 1e-15);
        assert_relative_eq!(mean.lower, 0.7 - 0.1959963984540054, epsilon = 1e-14);
        // Pooled 7/10: binomtest(7, 10).proportion_ci(method='exact').
        assert_eq!((cotrained.mean.pooled_successes, cotrained.mean.pooled_episodes), (7, 10));
        assert_relative_eq!(cotrained.mean.pooled_clopper_pearson.lower, 0.3475471499399921, epsilon = 1e-10);
        assert_relative_eq!(cotrained.mean.pooled_clopper_pearson.upper, 0.9332604888222655, epsilon = 1e-10);
        // robot-only: 1/5 and 0/5, mean 0.1 with s = √0.02 (the lower end goes below 0: not clipped).
        let robot = &test.rows[1].mean;
        assert_relative_eq!(robot.gaussian.unwrap().lower, 0.1 - 0.1959963984540054, epsilon = 1e-14);
        // One task in train: no Gaussian mean, the pooled rate is that task's.
        let train_robot = &table.splits[0].rows[1];
        assert_eq!(train_robot.mean.tasks, 1);
        assert!(train_robot.mean.gaussian.is_none());
        assert_eq!(train_robot.mean.pooled_clopper_pearson, train_robot.tasks[0].as_ref().unwrap().clopper_pearson);

        let md = table.to_markdown();
        assert!(md.contains("### Unseen test environments: success rate, 95% Clopper–Pearson (exact) intervals"));
        assert!(md.contains("| policy | pick | pull | mean | pooled |"), "{md}");
        assert!(md.contains("| cotrained | 60.0% [14.7, 94.7] (3/5) | 80.0% [28.4, 99.5] (4/5) | 70.0% [50.4, 89.6] | 70.0% [34.8, 93.3] (7/10) |"), "{md}");
        assert!(md.contains("| robot-only | 80.0% [28.4, 99.5] (4/5) | n/a | 80.0% [28.4, 99.5] (4/5) |"), "{md}");
        assert!(md.contains("Wilson score intervals"));
        assert!(md.contains("| cotrained | 60.0% [23.1, 88.2] (3/5) |"), "{md}");

        let back: SuccessTable = serde_json::from_str(&table.to_json().unwrap()).unwrap();
        assert_eq!(back, table);
    }

    #[test]
    fn missing_cells_are_marked() {
        let mut r = episodes("cotrained", "pick", "test", 2, 4);
        r.extend(episodes("cotrained", "pull", "test", 1, 4));
        r.extend(episodes("robot-only", "pull", "test", 3, 4));
        let table = SuccessTable::from_records(&r, 0.95).unwrap();
        let row = &table.splits[0].rows[1];
        assert!(row.tasks[0].is_none());
        assert_eq!(row.mean.tasks, 1);
        assert!(table.to_markdown().contains("| robot-only | — | 75.0%"));
    }

    #[test]
    fn invalid_tables_are_rejected() {
        assert!(matches!(SuccessTable::from_records(&[], 0.95), Err(SimError::InvalidConfig(_))));
        assert!(matches!(SuccessTable::from_records(&example(), 1.0), Err(SimError::InvalidConfig(_))));
        let mut twice = example();
        twice.extend(example());
        let err = SuccessTable::from_records(&twice, 0.95).unwrap_err();
        assert!(err.to_string().contains("appears twice"), "{err}");
    }

    #[test]
    fn round_trip_and_blank_lines() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("logs/rollouts.jsonl");
        let records = example();
        write_rollouts(&path, &records).unwrap();
        assert_eq!(read_rollouts(&path).unwrap(), records);
        // Only the log is left in the folder (the temporary file was renamed).
        assert_eq!(std::fs::read_dir(path.parent().unwrap()).unwrap().count(), 1);
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(!text.lines().next().unwrap().contains("reason"), "None is omitted");
        std::fs::write(&path, format!("\n{}\n   \n", text)).unwrap();
        assert_eq!(read_rollouts(&path).unwrap(), records);
    }

    #[test]
    fn malformed_line_names_file_and_line() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bad.jsonl");
        let good = serde_json::to_string(&record("p", "pick", "train", 0, true)).unwrap();
        std::fs::write(&path, format!("{good}\n\n{{\"policy\": \"p\", \"task\": \"pick\"}}\n")).unwrap();
        match read_rollouts(&path).unwrap_err() {
            SimError::Parse { path: p, line, message } => {
                assert_eq!(p, path);
                assert_eq!(line, 3);
                assert!(message.contains("environment"), "{message}");
            }
            other => panic!("{other:?}"),
        }
        std::fs::write(&path, format!("{good}\nnot json\n")).unwrap();
        let err = read_rollouts(&path).unwrap_err();
        assert!(err.to_string().starts_with(&format!("{}:2:", path.display())), "{err}");
        let empty_task = good.replace("\"pick\"", "\" \"");
        std::fs::write(&path, format!("{empty_task}\n")).unwrap();
        assert!(matches!(read_rollouts(&path), Err(SimError::Parse { line: 1, .. })));
        assert!(matches!(read_rollouts(dir.path().join("missing.jsonl")), Err(SimError::Io { .. })));
    }
}
