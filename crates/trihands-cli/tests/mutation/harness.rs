//! The mutation engine: seeded mutations of bytes (generic, JSON, JSON Lines, CSV, npy, pickle, XML), trial
//! bookkeeping (panic capture, time and peak-memory bounds) and the per-reader report.

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use rand::{Rng, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::Value;

/// Longest a trial may take.
pub const MAX_TRIAL: Duration = Duration::from_secs(10);
/// Most peak resident memory of the test process during a trial.
pub const MAX_RSS_BYTES: u64 = 1 << 30;

/// What the bytes are, which picks the structural mutations on top of the generic ones.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    /// Opaque bytes (parquet, zip, burnpack, stats states …).
    Binary,
    /// One JSON document.
    Json,
    /// JSON Lines.
    Jsonl,
    /// CSV with a header line.
    Csv,
    /// A NumPy `.npy` array.
    Npy,
    /// A Python pickle.
    Pickle,
    /// XML (URDF).
    Xml,
    /// Plain text lines (take manifests).
    Text,
}

const ABSURD_NUMBERS: [&str; 14] = [
    "NaN",
    "Infinity",
    "-Infinity",
    "1e999",
    "-1e999",
    "1e308",
    "-1",
    "0",
    "18446744073709551615",
    "18446744073709551616",
    "4294967296",
    "9223372036854775807",
    "-9223372036854775808",
    "1e-320",
];

fn pick<'a, T>(rng: &mut ChaCha8Rng, items: &'a [T]) -> &'a T {
    &items[rng.random_range(0..items.len())]
}

/// Generic byte-level mutations; every format gets these.
fn generic(rng: &mut ChaCha8Rng, bytes: &[u8]) -> (Vec<u8>, String) {
    let n = bytes.len();
    let mut out = bytes.to_vec();
    match rng.random_range(0..9) {
        0 => {
            // Truncation at a structural point: nothing, one byte, half, all but one, or anywhere.
            let at = match rng.random_range(0..5) {
                0 => 0,
                1 => 1.min(n),
                2 => n / 2,
                3 => n.saturating_sub(1),
                _ => rng.random_range(0..=n),
            };
            out.truncate(at);
            (out, format!("truncate at {at} of {n}"))
        }
        1 if n > 0 => {
            let flips = rng.random_range(1..=8);
            let mut at = Vec::new();
            for _ in 0..flips {
                let i = rng.random_range(0..n);
                out[i] ^= 1 << rng.random_range(0..8);
                at.push(i);
            }
            (out, format!("{flips} bit flips at {at:?}"))
        }
        2 if n > 0 => {
            let start = rng.random_range(0..n);
            let len = rng.random_range(1..=64).min(n - start);
            rng.fill_bytes(&mut out[start..start + len]);
            (out, format!("random bytes at {start}..{}", start + len))
        }
        3 => {
            let len = rng.random_range(0..=(2 * n).max(16));
            let mut v = vec![0u8; len];
            rng.fill_bytes(&mut v);
            (v, format!("{len} random bytes"))
        }
        4 if n >= 8 => {
            // A declared size or offset replaced by an absurd one (wherever the fields are).
            let at = rng.random_range(0..n - 7);
            let v: u64 = *pick(rng, &[u64::MAX, u32::MAX as u64, i64::MAX as u64, 1 << 40, 1 << 31, 0]);
            let w = if rng.random_bool(0.5) { 8 } else { 4 };
            out[at..at + w].copy_from_slice(&v.to_le_bytes()[..w]);
            (out, format!("absurd {w}-byte value {v:#x} at {at}"))
        }
        5 if n > 0 => {
            let at = rng.random_range(0..=n);
            let len = rng.random_range(1..=256);
            let mut v = vec![0u8; len];
            rng.fill_bytes(&mut v);
            out.splice(at..at, v);
            (out, format!("{len} random bytes inserted at {at}"))
        }
        6 if n > 1 => {
            let a = rng.random_range(0..n);
            let b = rng.random_range(a..=n.min(a + 4096));
            let chunk = out[a..b].to_vec();
            let at = rng.random_range(0..=n);
            out.splice(at..at, chunk);
            (out, format!("bytes {a}..{b} duplicated at {at}"))
        }
        7 if n > 1 => {
            let a = rng.random_range(0..n);
            let b = rng.random_range(a..=n);
            out.drain(a..b);
            (out, format!("bytes {a}..{b} deleted"))
        }
        _ => {
            let zeros = rng.random_range(1..=64).min(n.max(1));
            let at = rng.random_range(0..=n.saturating_sub(zeros));
            for b in out.iter_mut().skip(at).take(zeros) {
                *b = 0;
            }
            (out, format!("{zeros} bytes zeroed at {at}"))
        }
    }
}

/// A JSON value of the wrong type, an absurd number, or deep nesting.
fn wrong_value(rng: &mut ChaCha8Rng) -> (Value, String) {
    match rng.random_range(0..12) {
        0 => (Value::Null, "null".into()),
        1 => (Value::Bool(true), "true".into()),
        2 => (Value::String("x".into()), "\"x\"".into()),
        3 => (serde_json::json!(-1), "-1".into()),
        4 => (serde_json::json!(0), "0".into()),
        5 => (serde_json::json!(1e308), "1e308".into()),
        6 => (serde_json::json!(u64::MAX), "u64::MAX".into()),
        7 => (serde_json::json!(4294967296u64), "2^32".into()),
        8 => (serde_json::json!([]), "[]".into()),
        9 => (serde_json::json!({}), "{}".into()),
        10 => (Value::String("y".repeat(1 << 16)), "64 KiB string".into()),
        _ => {
            let mut v = serde_json::json!(1);
            for _ in 0..64 {
                v = Value::Array(vec![v]);
            }
            (v, "64-deep array".into())
        }
    }
}

fn count_nodes(v: &Value) -> usize {
    1 + match v {
        Value::Array(a) => a.iter().map(count_nodes).sum(),
        Value::Object(o) => o.values().map(count_nodes).sum(),
        _ => 0,
    }
}

/// The `k`-th node (pre-order) of `v`, with its path.
fn nth_node<'a>(v: &'a mut Value, k: &mut usize, path: &mut String) -> Option<&'a mut Value> {
    if *k == 0 {
        return Some(v);
    }
    *k -= 1;
    match v {
        Value::Array(a) => {
            for (i, x) in a.iter_mut().enumerate() {
                let len = path.len();
                path.push_str(&format!("[{i}]"));
                let before = *k;
                let n = count_nodes(x);
                if before < n {
                    return nth_node(x, k, path);
                }
                *k -= n;
                path.truncate(len);
            }
            None
        }
        Value::Object(o) => {
            for (key, x) in o.iter_mut() {
                let len = path.len();
                path.push_str(&format!(".{key}"));
                let n = count_nodes(x);
                if *k < n {
                    return nth_node(x, k, path);
                }
                *k -= n;
                path.truncate(len);
            }
            None
        }
        _ => None,
    }
}

/// Structural JSON mutations of one document (`None` when it does not parse).
fn json_doc(rng: &mut ChaCha8Rng, text: &str) -> Option<(String, String)> {
    let mut v: Value = serde_json::from_str(text).ok()?;
    match rng.random_range(0..6) {
        0 | 1 => {
            let total = count_nodes(&v);
            let mut k = rng.random_range(0..total);
            let mut path = String::from("$");
            let node = nth_node(&mut v, &mut k, &mut path)?;
            let (new, what) = wrong_value(rng);
            *node = new;
            Some((v.to_string(), format!("{path} := {what}")))
        }
        2 => {
            // A number token replaced by NaN/Infinity/overflowing text (not valid JSON, but what writers emit).
            let s = v.to_string();
            let spots: Vec<usize> = s
                .char_indices()
                .filter(|(i, c)| {
                    (c.is_ascii_digit() || *c == '-') && (*i == 0 || matches!(s.as_bytes()[i - 1], b'[' | b':' | b','))
                })
                .map(|(i, _)| i)
                .collect();
            if spots.is_empty() {
                return None;
            }
            let at = *pick(rng, &spots);
            let end = s[at..].find(|c: char| !(c.is_ascii_digit() || "+-.eE".contains(c))).map_or(s.len(), |e| at + e);
            let token = *pick(rng, &ABSURD_NUMBERS);
            Some((format!("{}{token}{}", &s[..at], &s[end..]), format!("number at {at} := {token}")))
        }
        3 => {
            let depth = *pick(rng, &[1_000usize, 100_000]);
            Some((format!("{}{}", "[".repeat(depth), "]".repeat(depth)), format!("{depth}-deep nesting")))
        }
        4 => {
            // Every array grows by copies of its last element (absurd declared counts are lengths in JSON).
            fn grow(v: &mut Value) {
                match v {
                    Value::Array(a) => {
                        a.iter_mut().for_each(grow);
                        if let Some(last) = a.last().cloned() {
                            a.extend(std::iter::repeat_n(last, 3));
                        }
                    }
                    Value::Object(o) => o.values_mut().for_each(grow),
                    _ => {}
                }
            }
            grow(&mut v);
            Some((v.to_string(), "arrays lengthened".into()))
        }
        _ => {
            // An object loses a random key.
            let total = count_nodes(&v);
            let mut k = rng.random_range(0..total);
            let mut path = String::from("$");
            let node = nth_node(&mut v, &mut k, &mut path)?;
            let Value::Object(o) = node else { return None };
            let key = o.keys().nth(rng.random_range(0..o.len().max(1)))?.clone();
            o.remove(&key);
            Some((v.to_string(), format!("{path}.{key} removed")))
        }
    }
}

fn lines_of(bytes: &[u8]) -> Option<Vec<String>> {
    std::str::from_utf8(bytes).ok().map(|s| s.lines().map(str::to_string).collect())
}

fn line_level(rng: &mut ChaCha8Rng, lines: &mut Vec<String>) -> String {
    let n = lines.len();
    match rng.random_range(0..4) {
        0 if n > 0 => {
            let i = rng.random_range(0..n);
            lines.remove(i);
            format!("line {i} deleted")
        }
        1 if n > 0 => {
            let i = rng.random_range(0..n);
            let l = lines[i].clone();
            lines.insert(i, l);
            format!("line {i} duplicated")
        }
        2 if n > 1 => {
            let (a, b) = (rng.random_range(0..n), rng.random_range(0..n));
            lines.swap(a, b);
            format!("lines {a} and {b} swapped")
        }
        _ => {
            lines.push(String::new());
            lines.push("}{".into());
            "garbage lines appended".into()
        }
    }
}

fn csv_mutation(rng: &mut ChaCha8Rng, bytes: &[u8]) -> Option<(Vec<u8>, String)> {
    let mut lines = lines_of(bytes)?;
    if lines.is_empty() {
        return None;
    }
    let what = match rng.random_range(0..3) {
        0 => line_level(rng, &mut lines),
        1 => {
            let i = rng.random_range(0..lines.len());
            let mut cells: Vec<String> = lines[i].split(',').map(str::to_string).collect();
            let c = rng.random_range(0..cells.len());
            let token = *pick(rng, &["nan", "inf", "-inf", "1e309", "", "abc", "99999999999999999999", "-0", "1e-400"]);
            cells[c] = token.into();
            lines[i] = cells.join(",");
            format!("line {i} cell {c} := {token:?}")
        }
        _ => {
            let i = rng.random_range(0..lines.len());
            let mut cells: Vec<String> = lines[i].split(',').map(str::to_string).collect();
            if rng.random_bool(0.5) && cells.len() > 1 {
                cells.pop();
                lines[i] = cells.join(",");
                format!("line {i} lost a cell")
            } else {
                lines[i].push_str(",1,2");
                format!("line {i} gained cells")
            }
        }
    };
    Some((lines.join("\n").into_bytes(), what))
}

fn jsonl_mutation(rng: &mut ChaCha8Rng, bytes: &[u8]) -> Option<(Vec<u8>, String)> {
    let mut lines = lines_of(bytes)?;
    if lines.is_empty() {
        return None;
    }
    let what = if rng.random_bool(0.3) {
        line_level(rng, &mut lines)
    } else {
        let i = rng.random_range(0..lines.len());
        let (new, what) = json_doc(rng, &lines[i])?;
        lines[i] = new;
        format!("line {i}: {what}")
    };
    Some((lines.join("\n").into_bytes(), what))
}

/// Mutations of a `.npy` header: absurd shapes, dtypes and header lengths.
fn npy_mutation(rng: &mut ChaCha8Rng, bytes: &[u8]) -> Option<(Vec<u8>, String)> {
    let end = bytes.iter().position(|&b| b == b'\n')?;
    let header = std::str::from_utf8(bytes.get(10..end)?).ok()?;
    let data = &bytes[end + 1..];
    let replaced = match rng.random_range(0..4) {
        0 => {
            let shape = *pick(
                rng,
                &["(4611686018427387904,)", "(-1,)", "(0,)", "(1048576, 1048576)", "(3, 4, 5, 6, 7, 8, 9, 10)", "()"],
            );
            let s = header.find("'shape':")?;
            let e = header[s..].find(')')? + s + 1;
            (format!("{}'shape': {shape}{}", &header[..s], &header[e..]), format!("shape := {shape}"))
        }
        1 => {
            let d = *pick(rng, &["'<f0'", "'|V0'", "'<U1000000000'", "'>f8'", "'<c16'", "'O'", "'<i8'", "'|b1'"]);
            let s = header.find("'descr':")?;
            let q = header[s + 8..].find('\'')? + s + 8;
            let e = header[q + 1..].find('\'')? + q + 2;
            (format!("{}'descr': {d}{}", &header[..s], &header[e..]), format!("descr := {d}"))
        }
        2 => (header.replace("False", "True"), "fortran_order := True".into()),
        _ => {
            let mut out = bytes.to_vec();
            let v: u16 = *pick(rng, &[0u16, 1, u16::MAX]);
            out[8..10].copy_from_slice(&v.to_le_bytes());
            return Some((out, format!("header length := {v}")));
        }
    };
    let (h, what) = replaced;
    let mut out = bytes[..8].to_vec();
    out.extend_from_slice(&((h.len() + 1) as u16).to_le_bytes());
    out.extend_from_slice(h.as_bytes());
    out.push(b'\n');
    out.extend_from_slice(data);
    Some((out, what))
}

/// Deeply nested pickles (lists, tuples, dicts) and absurd opcode arguments.
fn pickle_mutation(rng: &mut ChaCha8Rng, _bytes: &[u8]) -> Option<(Vec<u8>, String)> {
    let depth = *pick(rng, &[1_000usize, 100_000, 300_000]);
    let mut p = vec![0x80, 2];
    let what = match rng.random_range(0..4) {
        0 => {
            // EMPTY_LIST … APPEND: lists nested `depth` deep.
            p.extend(std::iter::repeat_n(b']', depth));
            p.extend(std::iter::repeat_n(b'a', depth - 1));
            format!("{depth}-deep nested lists")
        }
        1 => {
            // MARK … TUPLE: tuples nested `depth` deep.
            p.extend(std::iter::repeat_n(b'(', depth));
            p.extend(std::iter::repeat_n(b't', depth));
            format!("{depth}-deep nested tuples")
        }
        2 => {
            // BINUNICODE with a length far beyond the data.
            p.push(b'X');
            p.extend_from_slice(&u32::MAX.to_le_bytes());
            p.extend_from_slice(b"abc");
            "BINUNICODE of 4 GiB declared".into()
        }
        _ => {
            // LONG4 with an absurd byte count.
            p.push(0x8b);
            p.extend_from_slice(&i32::MAX.to_le_bytes());
            "LONG4 of 2 GiB declared".into()
        }
    };
    p.push(b'.');
    Some((p, what))
}

fn xml_mutation(rng: &mut ChaCha8Rng, bytes: &[u8]) -> Option<(Vec<u8>, String)> {
    let text = std::str::from_utf8(bytes).ok()?;
    match rng.random_range(0..3) {
        0 => {
            let depth = *pick(rng, &[1_000usize, 50_000]);
            let deep = format!("{}{}", "<a>".repeat(depth), "</a>".repeat(depth));
            let at = text.find("</robot>")?;
            Some((format!("{}{deep}{}", &text[..at], &text[at..]).into_bytes(), format!("{depth}-deep elements")))
        }
        1 => {
            let token = *pick(rng, &["nan", "inf", "-inf", "1e309", "abc", ""]);
            let spots: Vec<usize> = text.match_indices("xyz=\"").map(|(i, _)| i + 5).collect();
            let at = *pick(rng, &spots);
            let end = text[at..].find('"')? + at;
            Some((
                format!("{}{token} 0 0{}", &text[..at], &text[end..]).into_bytes(),
                format!("xyz at {at} := {token}"),
            ))
        }
        _ => {
            let mut lines = lines_of(bytes)?;
            let what = line_level(rng, &mut lines);
            Some((lines.join("\n").into_bytes(), what))
        }
    }
}

/// One mutation of `bytes` (seeded by `rng`) and its description.
pub fn mutate(rng: &mut ChaCha8Rng, bytes: &[u8], format: Format) -> (Vec<u8>, String) {
    if rng.random_bool(0.5) {
        let structural = match format {
            Format::Binary => None,
            Format::Json => std::str::from_utf8(bytes)
                .ok()
                .and_then(|t| json_doc(rng, t))
                .map(|(s, w)| (s.into_bytes(), format!("json: {w}"))),
            Format::Jsonl => jsonl_mutation(rng, bytes).map(|(b, w)| (b, format!("jsonl: {w}"))),
            Format::Csv => csv_mutation(rng, bytes).map(|(b, w)| (b, format!("csv: {w}"))),
            Format::Npy => npy_mutation(rng, bytes).map(|(b, w)| (b, format!("npy: {w}"))),
            Format::Pickle => pickle_mutation(rng, bytes).map(|(b, w)| (b, format!("pickle: {w}"))),
            Format::Xml => xml_mutation(rng, bytes).map(|(b, w)| (b, format!("xml: {w}"))),
            Format::Text => lines_of(bytes).map(|mut l| {
                let w = line_level(rng, &mut l);
                (l.join("\n").into_bytes(), format!("text: {w}"))
            }),
        };
        if let Some(m) = structural {
            return m;
        }
    }
    generic(rng, bytes)
}

/// Peak resident memory since the last [`reset_peak_rss`] (Linux; `None` elsewhere).
pub fn peak_rss() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

/// Resets the peak-RSS counter (`/proc/self/clear_refs` ← 5); best effort.
pub fn reset_peak_rss() {
    let _ = std::fs::write("/proc/self/clear_refs", "5");
}

/// The trial running now, for the watchdog.
pub static CURRENT: Mutex<Option<(Instant, String)>> = Mutex::new(None);

/// Starts a thread that ends the process (with the trial's name) if a trial runs past twice
/// [`MAX_TRIAL`]: a reader that hangs must fail the suite, not stall CI.
pub fn start_watchdog() {
    static STARTED: std::sync::Once = std::sync::Once::new();
    STARTED.call_once(|| {
        std::thread::spawn(|| {
            loop {
                std::thread::sleep(Duration::from_millis(250));
                let stuck = CURRENT
                    .lock()
                    .ok()
                    .and_then(|g| g.as_ref().filter(|(t, _)| t.elapsed() > 2 * MAX_TRIAL).map(|(_, n)| n.clone()));
                if let Some(name) = stuck {
                    eprintln!("mutation suite: trial {name} ran for more than {:?}; aborting", 2 * MAX_TRIAL);
                    std::process::exit(3);
                }
            }
        });
    });
}

/// A reader under test: what it reads and how.
pub struct Reader {
    /// Name in the report.
    pub name: &'static str,
    /// Files (or folders) the trials start from.
    pub seeds: Vec<Seed>,
    /// Default number of trials.
    pub trials: usize,
    /// Reads the (possibly mutated) path; `Err` is a typed error, `Ok` an acceptance.
    pub read: ReadFn,
}

/// A reader under test: `Err` is a typed error (as text), `Ok` an acceptance.
pub type ReadFn = Box<dyn Fn(&Path) -> Result<(), String>>;

/// A starting point for mutations.
pub struct Seed {
    /// The path handed to the reader (a file, or a folder holding `files`).
    pub path: PathBuf,
    /// Files inside `path` (relative) to mutate, with their formats; for a file seed, one entry with `""`.
    pub files: Vec<(String, Format)>,
    /// Rewrites the checksums after a mutation (`None`: the mutated file keeps its old checksum), so the
    /// trial reaches the parser behind them.
    pub resign: Option<fn(&Path)>,
}

impl Seed {
    /// A single file.
    pub fn file(path: impl Into<PathBuf>, format: Format) -> Self {
        Self { path: path.into(), files: vec![(String::new(), format)], resign: None }
    }

    /// With checksums rewritten after each mutation.
    pub fn resigned(mut self, f: fn(&Path)) -> Self {
        self.resign = Some(f);
        self
    }
}

/// What one reader's trials gave.
#[derive(Debug, Default)]
pub struct Report {
    /// Trials run.
    pub trials: usize,
    /// Typed errors.
    pub errors: usize,
    /// Accepted mutations.
    pub accepted: usize,
    /// Slowest trial.
    pub slowest: Duration,
    /// Largest peak RSS seen.
    pub peak_rss: u64,
    /// Panics, over-time and over-memory trials: `(mutation, what happened)`.
    pub failures: Vec<String>,
}

fn panic_message(p: &(dyn std::any::Any + Send)) -> String {
    p.downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| p.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "(non-string panic)".into())
}

/// Runs `trials` seeded trials of `reader` in `scratch`.
pub fn run_reader(reader: &Reader, trials: usize, seed: u64, scratch: &Path, verbose: bool) -> Report {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ fxhash(reader.name));
    let mut report = Report::default();
    // Pristine copies: trials mutate a scratch copy and restore it afterwards.
    let copies: Vec<PathBuf> = reader
        .seeds
        .iter()
        .enumerate()
        .map(|(k, s)| {
            let name: String = reader.name.chars().map(|c| if c.is_ascii_alphanumeric() { c } else { '_' }).collect();
            let dir = scratch.join(format!("{name}-{k}"));
            if s.path.is_dir() {
                copy_tree(&s.path, &dir);
                dir
            } else {
                // A file keeps its name (readers pick the format by extension).
                std::fs::create_dir_all(&dir).expect("mkdir");
                let dst = dir.join(s.path.file_name().expect("file name"));
                copy_tree(&s.path, &dst);
                dst
            }
        })
        .collect();
    for t in 0..trials {
        let k = t % reader.seeds.len();
        let seed_def = &reader.seeds[k];
        let root = &copies[k];
        let (rel, format) = pick(&mut rng, &seed_def.files).clone();
        let target = if rel.is_empty() { root.clone() } else { root.join(&rel) };
        let original = std::fs::read(&target).unwrap_or_else(|e| panic!("{}: {e}", target.display()));
        let (bytes, what) = mutate(&mut rng, &original, format);
        let mutation = format!("{} #{t} [{}{}] {what}", reader.name, if rel.is_empty() { "" } else { &rel }, {
            if seed_def.resign.is_some() { ", re-signed" } else { "" }
        });
        let saved = seed_def.resign.map(|_| snapshot(root));
        std::fs::write(&target, &bytes).expect("write mutation");
        if let Some(f) = seed_def.resign {
            f(root);
        }
        if verbose {
            eprintln!("  {mutation}");
        }
        reset_peak_rss();
        *CURRENT.lock().expect("lock") = Some((Instant::now(), mutation.clone()));
        let start = Instant::now();
        let result = catch_unwind(AssertUnwindSafe(|| (reader.read)(if rel.is_empty() { &target } else { root })));
        let took = start.elapsed();
        *CURRENT.lock().expect("lock") = None;
        let rss = peak_rss().unwrap_or(0);
        report.trials += 1;
        report.slowest = report.slowest.max(took);
        report.peak_rss = report.peak_rss.max(rss);
        match result {
            Ok(Ok(())) => report.accepted += 1,
            Ok(Err(_)) => report.errors += 1,
            Err(p) => report.failures.push(format!("{mutation}: PANIC {}", panic_message(p.as_ref()))),
        }
        if took > MAX_TRIAL {
            report.failures.push(format!("{mutation}: took {took:?}"));
        }
        if rss > MAX_RSS_BYTES {
            report.failures.push(format!("{mutation}: peak RSS {} MiB", rss >> 20));
        }
        // Restore.
        std::fs::write(&target, &original).expect("restore");
        if let Some(files) = saved {
            restore(&files);
        }
    }
    report
}

fn fxhash(s: &str) -> u64 {
    s.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| (h ^ u64::from(b)).wrapping_mul(0x100_0000_01b3))
}

fn copy_tree(src: &Path, dst: &Path) {
    if src.is_dir() {
        std::fs::create_dir_all(dst).expect("mkdir");
        for e in std::fs::read_dir(src).expect("read_dir") {
            let e = e.expect("entry");
            copy_tree(&e.path(), &dst.join(e.file_name()));
        }
    } else {
        std::fs::copy(src, dst).unwrap_or_else(|e| panic!("copy {}: {e}", src.display()));
    }
}

/// Every file under `root` and its bytes.
fn snapshot(root: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(d) = stack.pop() {
        if d.is_dir() {
            for e in std::fs::read_dir(&d).expect("read_dir") {
                stack.push(e.expect("entry").path());
            }
        } else if let Ok(b) = std::fs::read(&d) {
            out.push((d, b));
        }
    }
    out
}

fn restore(files: &[(PathBuf, Vec<u8>)]) {
    for (p, b) in files {
        std::fs::write(p, b).expect("restore");
    }
}
