//! The `pelican` binary as a CI job calls it: files in, JSON out, exit codes.

use std::path::Path;
use std::process::Command;

fn write(dir: &Path, name: &str, text: &str) -> String {
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path.display().to_string()
}

fn pelican(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_pelican"))
        .args(args)
        .output()
        .expect("run pelican");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn json(text: &str) -> serde_json::Value {
    serde_json::from_str(text).unwrap_or_else(|e| panic!("not JSON ({e}): {text}"))
}

#[test]
fn rank_json_has_the_documented_keys_and_values() {
    let dir = tempfile::tempdir().unwrap();
    let e = write(dir.path(), "e.json", "[0.2, 0.4, 0.6, 0.8, 0.9]");
    let r = write(
        dir.path(),
        "r.json",
        r#"{"policies":[{"name":"a","success_rate":0.25},{"name":"b","success_rate":0.35},
            {"name":"c","success_rate":0.7},{"name":"d","success_rate":0.65},{"name":"e","success_rate":0.95}]}"#,
    );
    let (code, stdout, stderr) = pelican(&[
        "rank",
        "--estimate",
        &e,
        "--reference",
        &r,
        "--format",
        "json",
    ]);
    assert_eq!(code, 0, "{stderr}");
    let v = json(&stdout);
    // scipy.stats on the same vectors.
    assert!((v["pearson"]["value"].as_f64().unwrap() - 0.9381929100634516).abs() < 1e-9);
    assert!((v["spearman"]["p_value"].as_f64().unwrap() - 0.03738607346849874).abs() < 1e-6);
    assert!((v["kendall"]["value"].as_f64().unwrap() - 0.8).abs() < 1e-9);
    assert!((v["mmrv"].as_f64().unwrap() - 0.02).abs() < 1e-12);
    assert!((v["mae_pp"].as_f64().unwrap() - 8.0).abs() < 1e-9);
    assert_eq!(v["policies"][2]["name"], "c");
}

#[test]
fn rank_with_outcomes_adds_intervals_and_undefined_is_null() {
    let dir = tempfile::tempdir().unwrap();
    let e = write(dir.path(), "e.json", "[0.5, 0.5, 0.5]");
    let r = write(dir.path(), "r.json", "[0.1, 0.5, 0.9]");
    let o = write(dir.path(), "o.json", "[[1,0],[0,1],[1,0]]");
    let (code, stdout, stderr) = pelican(&[
        "rank",
        "--estimate",
        &e,
        "--reference",
        &r,
        "--outcomes",
        &o,
        "--format",
        "json",
        "--resamples",
        "300",
        "--seed",
        "3",
    ]);
    assert_eq!(code, 0, "{stderr}");
    let v = json(&stdout);
    assert!(v["pearson"].is_null() && v["spearman"].is_null() && v["kendall"].is_null());
    assert_eq!(v["intervals"]["resamples"], 300);
    assert!(v["intervals"]["mae_pp"]["interval"].is_array());
}

#[test]
fn rank_rejects_bad_input_with_exit_code_2() {
    let dir = tempfile::tempdir().unwrap();
    let e = write(dir.path(), "e.json", "[0.2, 1.4]");
    let r = write(dir.path(), "r.json", "[0.1, 0.5]");
    let (code, _, stderr) = pelican(&["rank", "--estimate", &e, "--reference", &r]);
    assert_eq!(code, 2);
    assert!(
        stderr.contains("policies[1].estimated_success_rate"),
        "{stderr}"
    );
    let short = write(dir.path(), "short.json", "[0.1]");
    let (code, _, stderr) = pelican(&["rank", "--estimate", &e, "--reference", &short]);
    assert_eq!(code, 2);
    assert!(stderr.contains("has 1 policies"), "{stderr}");
    let o = write(dir.path(), "o.json", "[[1,1],[0,1]]");
    let ok_e = write(dir.path(), "ok.json", "[0.2, 0.5]");
    let (code, _, stderr) = pelican(&[
        "rank",
        "--estimate",
        &ok_e,
        "--reference",
        &r,
        "--outcomes",
        &o,
    ]);
    assert_eq!(code, 2);
    assert!(stderr.contains("averages 1"), "{stderr}");
}

#[test]
fn calibrate_json_matches_scikit_learn() {
    let dir = tempfile::tempdir().unwrap();
    let y = write(dir.path(), "y.json", "[0, 0, 1, 1, 1, 0]");
    let q = write(dir.path(), "q.json", "[0.1, 0.4, 0.35, 0.8, 0.9, 0.6]");
    let (code, stdout, stderr) = pelican(&[
        "calibrate",
        "--labels",
        &y,
        "--scores",
        &q,
        "--format",
        "json",
    ]);
    assert_eq!(code, 0, "{stderr}");
    let v = json(&stdout);
    // sklearn.metrics.roc_auc_score([0,0,1,1,1,0], [0.1,0.4,0.35,0.8,0.9,0.6]) = 7/9.
    assert!((v["auroc"].as_f64().unwrap() - 7.0 / 9.0).abs() < 1e-12);
    // Threshold 0.5: predictions [0,0,0,1,1,1] -> TP 2, TN 2, FP 1, FN 1.
    assert!((v["accuracy"].as_f64().unwrap() - 4.0 / 6.0).abs() < 1e-12);
    assert!((v["balanced_accuracy"].as_f64().unwrap() - 4.0 / 6.0).abs() < 1e-12);
    assert!((v["f1"].as_f64().unwrap() - 2.0 / 3.0).abs() < 1e-12);
    for key in ["ece", "best_threshold"] {
        assert!(v[key].is_number(), "{key} missing: {stdout}");
    }
}

#[test]
fn session_limits_are_serve_flags_with_their_bounds() {
    let (code, stdout, _) = pelican(&["serve", "--help"]);
    assert_eq!(code, 0);
    for flag in [
        "--max-sessions",
        "--session-max-chunks",
        "--session-max-frames",
        "--session-idle",
        "--store",
        "--workers",
    ] {
        assert!(stdout.contains(flag), "serve --help lacks {flag}");
    }
    // Out-of-range values are refused before anything loads, naming the flag and the range.
    for (flag, value, range) in [
        ("--session-max-frames", "1", "2..=512"),
        ("--session-max-frames", "513", "2..=512"),
        ("--max-sessions", "0", "1..=65536"),
        ("--session-max-chunks", "0", "1..=1000000"),
    ] {
        let (code, _, stderr) = pelican(&["serve", "--no-default-models", flag, value]);
        assert_eq!(code, 2, "{flag} {value}: {stderr}");
        assert!(
            stderr.contains(flag) && stderr.contains(range),
            "{flag} {value}: {stderr}"
        );
    }
    let (code, _, stderr) = pelican(&["serve", "--no-default-models", "--session-idle", "0s"]);
    assert_eq!(code, 2, "{stderr}");
    assert!(stderr.contains("--session-idle"), "{stderr}");
}
