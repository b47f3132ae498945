//! `pelican eval` and `pelican report` end to end with real (tiny) models on real reference-world
//! episodes: `pelican sim generate` writes two checkpoints' episodes on the same test seeds, the
//! tiny random world model imagines them and the tiny evaluator fixture judges them. The
//! numbers of random models mean nothing; the tests check the run, the report files, the exit
//! codes and that `pelican report` regenerates the same report from the store.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use pelican_tests::fixtures::{
    TASKS, tiny_evaluator_paths, write_tiny_heads, write_tiny_world_model,
};

/// Conditions per policy: small, every item is a real rollout and a real score.
const CONDITIONS: usize = 3;

struct Setup {
    dir: tempfile::TempDir,
}

impl Setup {
    /// Tiny models and two checkpoints' episodes (`CONDITIONS + 1` each, same seeds).
    fn new() -> Self {
        let dir = tempfile::tempdir().unwrap();
        write_tiny_world_model(&dir.path().join("world_model"));
        std::fs::create_dir_all(dir.path().join("heads")).unwrap();
        write_tiny_heads(&dir.path().join("heads"));
        for policy in ["ckpt_1", "ckpt_5"] {
            let out = Command::new(env!("CARGO_BIN_EXE_pelican"))
                .args(["sim", "generate", "--task", "pick_place", "--split", "test"])
                .args([
                    "--episodes",
                    &(CONDITIONS + 1).to_string(),
                    "--policy",
                    policy,
                ])
                .arg("--out")
                .arg(dir.path().join("data").join(policy))
                .output()
                .unwrap();
            assert!(out.status.success(), "{}", stderr(&out));
        }
        Self { dir }
    }

    fn path(&self) -> &Path {
        self.dir.path()
    }

    /// A suite over both checkpoints with `gates` appended; the instruction is the tiny world
    /// model's first task (a suite `[[tasks]]` override of the dataset's own instruction).
    fn suite(&self, name: &str, conditions: usize, gates: &str) -> PathBuf {
        let text = format!(
            r#"
name = "{name}"
description = "two reference-world checkpoints on shared test seeds"
robot = "franka_panda"
camera = "tabletop"
conditions = {conditions}
seed = 5

[bootstrap]
resamples = 200

[[tasks]]
name = "pick_place"
instruction = "{instruction}"

[[policies]]
name = "ckpt_1"
episodes = "data/ckpt_1"

[[policies]]
name = "ckpt_5"
episodes = "data/ckpt_5"
{gates}
"#,
            instruction = TASKS[0]
        );
        let path = self.path().join(format!("{name}.toml"));
        std::fs::write(&path, text).unwrap();
        path
    }

    /// `pelican eval` with the tiny models and `args`.
    fn eval(&self) -> Command {
        let evaluator = tiny_evaluator_paths(&self.path().join("heads"));
        let mut command = Command::new(env!("CARGO_BIN_EXE_pelican"));
        command
            .arg("eval")
            .arg("--no-default-models")
            .arg("--world-model")
            .arg(self.path().join("world_model"))
            .arg("--evaluator")
            .arg(&evaluator.model_dir)
            .arg("--evaluator-adapter")
            .arg(evaluator.adapter_dir.as_ref().unwrap())
            .arg("--evaluator-heads")
            .arg(evaluator.heads_dir.as_ref().unwrap());
        command
    }
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// The JSON line `pelican eval` prints on stdout.
fn outcome(out: &Output) -> serde_json::Value {
    let stdout = String::from_utf8_lossy(&out.stdout);
    let line = stdout
        .lines()
        .rev()
        .find(|l| l.starts_with('{'))
        .unwrap_or_else(|| panic!("no JSON line in {stdout:?}; stderr {}", stderr(out)));
    serde_json::from_str(line).unwrap()
}

fn read_json(path: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap()
}

#[test]
fn eval_writes_the_report_gates_the_exit_code_and_report_regenerates_it() {
    let setup = Setup::new();
    let data = setup.path().join("store");
    let passing = setup.suite(
        "passing",
        CONDITIONS,
        r#"
[[gates]]
kind = "min_success"
policy = "ckpt_5"
min = 0.0
[[gates]]
kind = "no_regression"
candidate = "ckpt_5"
baseline = "ckpt_1"
"#,
    );
    let out = setup.path().join("report");
    let run = setup
        .eval()
        .arg("--suite")
        .arg(&passing)
        .arg("--data-dir")
        .arg(&data)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert_eq!(run.status.code(), Some(0), "{}", stderr(&run));
    let line = outcome(&run);
    assert_eq!(line["state"], "succeeded");
    assert_eq!(line["completed"], 2 * CONDITIONS);
    assert_eq!(line["total"], 2 * CONDITIONS);
    assert!(
        line["gates"]
            .as_array()
            .unwrap()
            .iter()
            .all(|g| g["passed"] == true)
    );
    let run_id = line["run_id"].as_str().unwrap().to_string();

    for file in ["report.json", "report.md", "report.html", "manifest.json"] {
        assert!(out.join(file).is_file(), "{file}");
    }
    let report = read_json(&out.join("report.json"));
    let summary = &report["data"];
    assert_eq!(summary["run_id"], run_id.as_str());
    let policies = summary["statistics"]["policies"].as_array().unwrap();
    assert_eq!(policies.len(), 2);
    for p in policies {
        assert_eq!(p["conditions"], CONDITIONS);
        let est = p["estimated_success_rate"].as_f64().unwrap();
        let reference = p["reference_success_rate"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&est) && (0.0..=1.0).contains(&reference));
        let q = p["mean_q"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&q));
        assert_eq!(p["reference_source"], "episodes");
        assert_eq!(p["tasks"][0]["task"], "pick_place");
    }
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(html.contains("<svg") && html.contains("Estimated vs reference success"));
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("| ckpt_5 |") && md.contains("MMRV"), "{md}");
    let manifest = read_json(&out.join("manifest.json"));
    assert_eq!(manifest["run_id"], run_id.as_str());
    assert_eq!(manifest["suite"]["name"], "passing");
    assert_eq!(manifest["suite"]["sha256"].as_str().unwrap().len(), 64);
    let components: Vec<&str> = manifest["models"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m["component"].as_str().unwrap())
        .collect();
    assert_eq!(components, vec!["world_model", "tokenizer", "evaluator"]);
    assert_eq!(manifest["seeds"]["suite"], 5);

    // `pelican report` rebuilds the same report from the store.
    let again = setup.path().join("again");
    let regenerated = Command::new(env!("CARGO_BIN_EXE_pelican"))
        .args(["report", &run_id, "--data-dir"])
        .arg(&data)
        .arg("--out")
        .arg(&again)
        .output()
        .unwrap();
    assert!(regenerated.status.success(), "{}", stderr(&regenerated));
    assert_eq!(read_json(&again.join("report.json")), report);
    assert_eq!(
        std::fs::read_to_string(again.join("report.md")).unwrap(),
        md
    );

    // A gate that cannot pass: exit code 1, the report is still written.
    let failing = setup.suite(
        "failing",
        1,
        r#"
[[gates]]
kind = "min_success"
name = "impossible"
policy = "ckpt_1"
min = 1.0
[[gates]]
kind = "max_mmrv"
max = 1.0
"#,
    );
    let failed_out = setup.path().join("failed");
    let run = setup
        .eval()
        .arg("--suite")
        .arg(&failing)
        .arg("--data-dir")
        .arg(&data)
        .arg("--out")
        .arg(&failed_out)
        .output()
        .unwrap();
    let line = outcome(&run);
    let impossible = line["gates"]
        .as_array()
        .unwrap()
        .iter()
        .find(|g| g["name"] == "impossible")
        .unwrap()
        .clone();
    if impossible["passed"] == true {
        // The random evaluator judged ckpt_1's single condition a success: the gate passed.
        assert_eq!(run.status.code(), Some(0), "{}", stderr(&run));
    } else {
        assert_eq!(run.status.code(), Some(1), "{}", stderr(&run));
        assert!(
            stderr(&run).contains("gates failed: impossible"),
            "{}",
            stderr(&run)
        );
    }
    assert!(failed_out.join("report.html").is_file());

    // A bad suite: exit code 2 naming the key and the limit, before any model work.
    let bad = setup.path().join("bad.toml");
    std::fs::write(
        &bad,
        std::fs::read_to_string(&passing)
            .unwrap()
            .replace("conditions = 3", "conditions = 0"),
    )
    .unwrap();
    let run = setup
        .eval()
        .arg("--suite")
        .arg(&bad)
        .arg("--data-dir")
        .arg(&data)
        .arg("--out")
        .arg(setup.path().join("bad"))
        .output()
        .unwrap();
    assert_eq!(run.status.code(), Some(2));
    assert!(
        stderr(&run).contains("`conditions`: must be within [1, 10000], got 0"),
        "{}",
        stderr(&run)
    );
    // More conditions than the datasets hold.
    let too_many = setup.suite("too_many", CONDITIONS + 5, "");
    let run = setup
        .eval()
        .arg("--suite")
        .arg(&too_many)
        .arg("--data-dir")
        .arg(&data)
        .arg("--out")
        .arg(setup.path().join("too_many"))
        .output()
        .unwrap();
    assert_eq!(run.status.code(), Some(2));
    assert!(
        stderr(&run).contains("`policies[0].episodes[0]`"),
        "{}",
        stderr(&run)
    );
    // An unknown run.
    let run = Command::new(env!("CARGO_BIN_EXE_pelican"))
        .args(["report", "r-nope", "--data-dir"])
        .arg(&data)
        .arg("--out")
        .arg(setup.path().join("nope"))
        .output()
        .unwrap();
    assert_eq!(run.status.code(), Some(2));
    assert!(
        stderr(&run).contains("run `r-nope` not found"),
        "{}",
        stderr(&run)
    );
}
