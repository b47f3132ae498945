//! The `loadtest` binary at a small size: past capacity it refuses with RESOURCE_EXHAUSTED and
//! a retry hint, loses no call, honours short deadlines, stays within its memory bound and
//! drains calls in flight on shutdown (see `src/bin/loadtest.rs`).

use std::process::Command;

#[test]
fn overload_is_refused_cleanly_and_shutdown_drains() {
    let out = Command::new(env!("CARGO_BIN_EXE_loadtest"))
        .args([
            "--rounds",
            "2",
            "--select",
            "6",
            "--score",
            "6",
            "--short",
            "2",
            "--shutdown-calls",
            "3",
            "--time-limit-s",
            "240",
        ])
        .output()
        .expect("run loadtest");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    let report: serde_json::Value = serde_json::from_str(&stdout)
        .unwrap_or_else(|e| panic!("loadtest printed no JSON ({e}): {stdout}\n{stderr}"));
    assert!(out.status.success(), "{report:#}\n{stderr}");
    assert_eq!(report["ok"], true, "{report:#}");
    let overload = &report["overload"];
    assert_eq!(overload["calls"], 24);
    assert_eq!(overload["lost"], 0, "{report:#}");
    assert!(overload["accepted"].as_u64().unwrap() > 0, "{report:#}");
    assert!(
        overload["resource_exhausted"].as_u64().unwrap() > 0,
        "{report:#}"
    );
    let hints = overload["retry_after_s_seen"].as_array().unwrap();
    assert!(!hints.is_empty(), "{report:#}");
    assert!(
        overload["select_action"]["p99_ms"].is_number(),
        "{report:#}"
    );
    assert_eq!(report["shutdown"]["lost"], 0, "{report:#}");
    assert!(report["memory"]["peak_rss_mb"].as_u64().unwrap() < 2048);
}
