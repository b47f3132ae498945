//! `pelican improve` end to end at a tiny size: a models folder made of the tiny random
//! pixel-space world model and the tiny evaluator fixture, the reference world's pick-and-place task, every
//! method run. Random models decide nothing; the test checks that the command measures what it
//! says (budgets, counts, pairing, determinism) and refuses bad flags by name.

use std::path::Path;
use std::process::{Command, Output};

use pelican_tests::fixtures::{
    tiny_evaluator_dir, write_tiny_heads, write_tiny_pixel_world_model_for,
};

const INSTRUCTION: &str = "put the red cube on the plate";

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        std::fs::copy(entry.path(), to.join(entry.file_name())).unwrap();
    }
}

fn models() -> tempfile::TempDir {
    let models = tempfile::tempdir().unwrap();
    // Imagination sessions run on the pixel-space backbone (the embedded default's).
    write_tiny_pixel_world_model_for(&models.path().join("world_model"), &[INSTRUCTION]);
    let evaluator = models.path().join("evaluator");
    copy_dir(&tiny_evaluator_dir().join("model"), &evaluator);
    write_tiny_heads(&evaluator);
    models
}

fn improve(models: &Path, out: &Path, extra: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_pelican"))
        .args([
            "improve",
            "--demonstrations",
            "12",
            "--clone-steps",
            "5",
            "--iterations",
            "2",
            "--groups",
            "2",
            "--group-size",
            "3",
            "--curve-episodes",
            "4",
            "--test-episodes",
            "6",
            "--models",
        ])
        .arg(models)
        .arg("--out")
        .arg(out)
        .args(extra)
        .output()
        .unwrap()
}

fn report(out: &Path) -> serde_json::Value {
    let document: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    document["data"].clone()
}

#[test]
fn improve_runs_every_method_on_one_budget_and_repeats_itself() {
    let models = models();
    let out = tempfile::tempdir().unwrap();
    let run = improve(models.path(), out.path(), &[]);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let data = report(out.path());
    let policies = data["policies"].as_array().unwrap();
    let names: Vec<&str> = policies
        .iter()
        .map(|p| p["method"].as_str().unwrap())
        .collect();
    assert_eq!(
        names,
        [
            "initial",
            "iter_sft",
            "grpo_terminal",
            "grpo_dense",
            "grpo_oracle"
        ]
    );
    for p in policies {
        let outcomes = p["test_success"].as_array().unwrap();
        assert_eq!(outcomes.len(), 6, "one outcome per held-out episode");
        assert!(
            outcomes
                .iter()
                .all(|v| v.as_f64() == Some(0.0) || v.as_f64() == Some(1.0))
        );
    }
    for p in &policies[1..] {
        let curve = p["curve"].as_array().unwrap();
        assert_eq!(curve.len(), 3, "the initial point and one per iteration");
        // Same budget for every method: 2 iterations x 2 groups x 3 rollouts.
        let spent: Vec<u64> = curve
            .iter()
            .map(|c| c["rollouts"].as_u64().unwrap())
            .collect();
        assert_eq!(spent, [0, 6, 12], "{}", p["method"]);
        for c in &curve[1..] {
            let used = c["used"].as_u64().unwrap();
            let left_out = c["left_out"].as_u64().unwrap();
            if p["method"] != "iter_sft" {
                assert_eq!(used + left_out, 2, "each group used or left out");
            }
            let truth = c["rollout_true_success"].as_f64().unwrap();
            assert!((0.0..=1.0).contains(&truth));
        }
        // Every method starts from the same policy, measured on the same starts.
        assert_eq!(curve[0]["success"], policies[1]["curve"][0]["success"]);
    }
    for name in ["initial", "iter_sft", "grpo_dense", "grpo_oracle"] {
        let dir = out.path().join("policies").join(name);
        assert!(dir.join("policy.safetensors").is_file(), "{name}");
        assert!(dir.join("policy.json").is_file(), "{name}");
    }
    assert!(out.path().join("learning_curves.svg").is_file());
    let md = std::fs::read_to_string(out.path().join("report.md")).unwrap();
    assert!(md.contains("GRPO, dense evaluator reward"), "{md}");
    assert!(md.contains("paired bootstrap"), "{md}");

    // The same seed gives the same policies and the same figures; the initial policy given
    // back with --initial starts the same improvement.
    let again = tempfile::tempdir().unwrap();
    let initial = out.path().join("policies").join("initial");
    let run = improve(
        models.path(),
        again.path(),
        &["--initial", initial.to_str().unwrap()],
    );
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let repeated = report(again.path());
    for (a, b) in policies
        .iter()
        .zip(repeated["policies"].as_array().unwrap())
    {
        assert_eq!(a["test_success"], b["test_success"], "{}", a["method"]);
        let successes = |p: &serde_json::Value| -> Vec<serde_json::Value> {
            p["curve"]
                .as_array()
                .unwrap()
                .iter()
                .map(|c| c["success"].clone())
                .collect()
        };
        assert_eq!(successes(a), successes(b), "{}", a["method"]);
    }
    for name in ["grpo_dense", "grpo_oracle"] {
        let read = |dir: &Path| {
            std::fs::read(dir.join("policies").join(name).join("policy.safetensors")).unwrap()
        };
        assert_eq!(read(out.path()), read(again.path()), "{name}");
    }
}

#[test]
fn improve_refuses_bad_flags_by_name() {
    let models = models();
    let out = tempfile::tempdir().unwrap();
    for (flags, name) in [
        (&["--methods", "ppo"][..], "--methods"),
        (&["--group-size", "1"][..], "--group-size"),
        (&["--group-size", "17"][..], "--group-size"),
        (&["--seed", "10"][..], "--seed"),
        (&["--lr", "0"][..], "--lr"),
        (&["--weak", "ckpt_9"][..], "--weak"),
    ] {
        let run = improve(models.path(), out.path(), flags);
        assert!(!run.status.success(), "{flags:?}");
        let stderr = String::from_utf8_lossy(&run.stderr);
        assert!(stderr.contains(name), "{flags:?}: {stderr}");
    }
}
