//! End-to-end test of `trihands eval report` on small generated rollout logs.

use std::process::{Command, Output};

use serde_json::Value;

fn trihands(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_trihands")).args(args).output().expect("the trihands binary runs")
}

/// `k` successes then `n − k` failures of one (policy, task, environment), as JSON Lines.
fn log(policy: &str, task: &str, environment: &str, k: u64, n: u64) -> String {
    (0..n)
        .map(|e| {
            format!(
                "{{\"policy\":\"{policy}\",\"task\":\"{task}\",\"environment\":\"{environment}\",\"episode\":{e},\
                 \"seed\":{e},\"success\":{},\"steps\":100}}\n",
                e < k
            )
        })
        .collect()
}

#[test]
fn report_prints_the_tables_and_writes_json() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b, json) = (dir.path().join("a.jsonl"), dir.path().join("b.jsonl"), dir.path().join("out/table.json"));
    std::fs::write(&a, log("cotrained", "pick", "test", 3, 5) + &log("cotrained", "pull", "test", 4, 5)).unwrap();
    std::fs::write(&b, log("robot-only", "pick", "test", 1, 5)).unwrap();
    let out = trihands(&["eval", "report", a.to_str().unwrap(), b.to_str().unwrap(), "--json", json.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(
        text.contains("### Unseen test environments: success rate, 95% Clopper–Pearson (exact) intervals"),
        "{text}"
    );
    assert!(text.contains("| cotrained | 60.0% [14.7, 94.7] (3/5) | 80.0% [28.4, 99.5] (4/5) | 70.0% [50.4, 89.6] |"));
    assert!(text.contains("| robot-only | 20.0% [0.5, 71.6] (1/5) | — | n/a |"), "{text}");
    let doc: Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(doc["confidence"], 0.95);
    assert_eq!(doc["splits"][0]["rows"][0]["mean"]["pooled_successes"], 7);
}

#[test]
fn report_names_the_malformed_line_and_rejects_bad_confidence() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.jsonl");
    std::fs::write(&bad, log("p", "pick", "train", 1, 2) + "{\"policy\": 3}\n").unwrap();
    let out = trihands(&["eval", "report", bad.to_str().unwrap()]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains(&format!("{}:3:", bad.display())), "{err}");
    let good = dir.path().join("good.jsonl");
    std::fs::write(&good, log("p", "pick", "train", 1, 2)).unwrap();
    let out = trihands(&["eval", "report", good.to_str().unwrap(), "--confidence", "1.5"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("confidence"));
}
