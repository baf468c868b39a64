//! The mutation suite (issue 19, acceptance 1): every file reader of trihands gets seeded, mutated copies
//! of the project's own fixtures and of files the crates write — truncations, bit flips, random bytes,
//! absurd declared sizes, wrong JSON types, NaN/Inf, deep nesting — and must return a typed error or accept
//! the file, never panic, within 10 s and 1 GiB of peak memory per trial. The trial count per reader is
//! printed.
//!
//! * `cargo test -p trihands-cli --test mutation` runs the CI size (about a minute in the test profile).
//! * `TRIHANDS_MUTATION_TRIALS=N` runs `N` trials per reader instead; `TRIHANDS_MUTATION_SEED=S` changes
//!   the seed (default fixed, so CI is deterministic); `TRIHANDS_MUTATION_VERBOSE=1` prints every trial
//!   (to find the trial of a stack overflow, which aborts the process instead of panicking);
//!   `TRIHANDS_MUTATION_ONLY=name` runs the readers whose name contains `name`.
//! * `cargo test -p trihands-cli --test mutation -- --ignored` runs the long mode (20 × the CI trials,
//!   seed from the clock unless `TRIHANDS_MUTATION_SEED` is set).
//!
//! An accepted mutation is a documented acceptance (`docs/FILES.md`): a file with a valid shape whose values
//! changed (a flipped digit in a CSV number, for one) reads as what it now says unless it is checksummed.

mod harness;
mod readers;

use harness::{Report, run_reader, start_watchdog};

fn env_u64(name: &str) -> Option<u64> {
    std::env::var(name).ok().and_then(|v| v.parse().ok())
}

fn run_suite(scale: usize, seed: u64) {
    start_watchdog();
    let scratch = tempfile::tempdir().expect("scratch");
    let seeds = scratch.path().join("seeds");
    std::fs::create_dir_all(&seeds).expect("seeds");
    let readers = readers::all(&seeds);
    let only = std::env::var("TRIHANDS_MUTATION_ONLY").ok();
    let verbose = std::env::var_os("TRIHANDS_MUTATION_VERBOSE").is_some();
    let per_reader = env_u64("TRIHANDS_MUTATION_TRIALS").map(|n| n as usize);
    // Panics are expected to be caught and reported below; keep their default messages off stderr.
    let hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(|_| {}));
    let start = std::time::Instant::now();
    let mut reports: Vec<(&str, Report)> = Vec::new();
    for r in &readers {
        if only.as_deref().is_some_and(|o| !r.name.contains(o)) {
            continue;
        }
        let trials = per_reader.unwrap_or(r.trials * scale);
        eprintln!("mutation suite: {} ({trials} trials)…", r.name);
        let work = scratch.path().join("work");
        let report = run_reader(r, trials, seed, &work, verbose);
        let _ = std::fs::remove_dir_all(&work);
        reports.push((r.name, report));
    }
    std::panic::set_hook(hook);
    println!("\nmutation suite, seed {seed}: {:.1} s", start.elapsed().as_secs_f64());
    println!("{:<34} {:>7} {:>7} {:>9} {:>10} {:>9}", "reader", "trials", "errors", "accepted", "slowest", "peak RSS");
    let mut failures = Vec::new();
    let mut total = 0;
    for (name, r) in &reports {
        println!(
            "{name:<34} {:>7} {:>7} {:>9} {:>8.0}ms {:>6} MiB",
            r.trials,
            r.errors,
            r.accepted,
            r.slowest.as_secs_f64() * 1e3,
            r.peak_rss >> 20
        );
        total += r.trials;
        failures.extend(r.failures.iter().cloned());
    }
    println!("{total} trials, {} failures", failures.len());
    assert!(
        failures.is_empty(),
        "{} trials panicked or ran over the time or memory bound:\n{}",
        failures.len(),
        failures.join("\n")
    );
}

#[test]
fn readers_survive_mutated_files() {
    run_suite(1, env_u64("TRIHANDS_MUTATION_SEED").unwrap_or(19));
}

#[test]
#[ignore = "long mode: cargo test -p trihands-cli --test mutation -- --ignored"]
fn readers_survive_mutated_files_long() {
    let seed = env_u64("TRIHANDS_MUTATION_SEED").unwrap_or_else(|| {
        std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(1, |d| d.as_secs())
    });
    run_suite(20, seed);
}
