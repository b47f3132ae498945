//! `pelican demo` end to end at a tiny size: the in-process server on a models folder made of
//! the tiny random world model and the tiny evaluator fixture, the reference world's pick-and-
//! place task, every table written. The numbers of random models mean nothing; the test checks
//! that the demo measures what it says (counts, ranges, consistency between tables).

use std::path::Path;
use std::process::Command;

use pelican_tests::fixtures::{tiny_evaluator_dir, write_tiny_heads, write_tiny_world_model_for};

const INSTRUCTION: &str = "put the red cube on the plate";

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        std::fs::copy(entry.path(), to.join(entry.file_name())).unwrap();
    }
}

#[test]
fn demo_writes_the_three_tables_from_measurements() {
    let models = tempfile::tempdir().unwrap();
    write_tiny_world_model_for(&models.path().join("world_model"), &[INSTRUCTION]);
    let evaluator = models.path().join("evaluator");
    copy_dir(&tiny_evaluator_dir().join("model"), &evaluator);
    write_tiny_heads(&evaluator);
    let out = tempfile::tempdir().unwrap();
    let run = Command::new(env!("CARGO_BIN_EXE_pelican"))
        .args([
            "demo",
            "--conditions",
            "2",
            "--states",
            "2",
            "--pool",
            "3",
            "--models",
        ])
        .arg(models.path())
        .arg("--out")
        .arg(out.path())
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );

    let document: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.path().join("report.json")).unwrap()).unwrap();
    let report = &document["data"];
    let rows = report["policy_evaluation"]["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 5, "five demo checkpoints");
    for row in rows {
        for key in ["simulator", "estimated", "evaluator_on_simulator_video"] {
            assert_eq!(row[key]["trials"], 2);
            let v = row[key]["value"].as_f64().unwrap();
            assert!((0.0..=1.0).contains(&v));
        }
    }
    assert_eq!(report["policy_records"].as_array().unwrap().len(), 10);
    // Agreement with the simulator for world model + evaluator and for the evaluator alone.
    let policy = &report["policy_evaluation"];
    for agreement in [policy, &policy["evaluator_on_simulator_video"]] {
        for key in ["pearson", "spearman", "kendall", "mmrv", "mae_pp"] {
            assert!(agreement[key].is_object(), "{key} missing: {agreement}");
        }
        let mmrv = &agreement["mmrv"]["value"];
        assert!(mmrv.is_null() || (0.0..=1.0).contains(&mmrv.as_f64().unwrap()));
    }
    let methods: Vec<&str> = report["action_selection"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["method"].as_str().unwrap())
        .collect();
    assert_eq!(methods.len(), 6);
    assert!(methods[0].starts_with("single") && methods[5].starts_with("oracle"));
    assert!(methods[4].starts_with("evaluator on simulator video"));
    // The oracle is never below any other method on the same pools.
    let success = |i: usize| {
        report["action_selection"][i]["success"]["value"]
            .as_f64()
            .unwrap()
    };
    assert!((0..5).all(|i| success(i) <= success(5)));
    let scaling: Vec<u64> = report["test_time_scaling"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["m"].as_u64().unwrap())
        .collect();
    assert_eq!(scaling, vec![1, 2, 3]);
    let states = report["selection_records"].as_array().unwrap();
    assert_eq!(states.len(), 2);
    for s in states {
        assert_eq!(s["candidate_success"].as_array().unwrap().len(), 3);
        assert_eq!(s["pelican_scores"].as_array().unwrap().len(), 3);
        // pelican's choice is the argmax of the utilities it reported.
        let u: Vec<f64> = s["pelican_scores"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x["u"].as_f64().unwrap())
            .collect();
        let chosen = s["pelican_choice"].as_u64().unwrap() as usize;
        assert!(u.iter().all(|&x| x <= u[chosen]));
    }
    let fidelity = &report["world_model_fidelity"];
    assert_eq!(fidelity["clips"], 10);
    assert!(fidelity["psnr_db"].as_f64().unwrap() > 0.0);

    let md = std::fs::read_to_string(out.path().join("report.md")).unwrap();
    let html = std::fs::read_to_string(out.path().join("report.html")).unwrap();
    for heading in [
        "Policy evaluation",
        "Evaluator validation",
        "World-model fidelity",
        "Action selection",
        "Test-time scaling",
    ] {
        assert!(md.contains(&format!("## {heading}")), "missing {heading}");
        assert!(html.contains(heading), "missing {heading} in the HTML page");
    }
    assert!(html.contains("<svg"), "inline SVG plots");
    let manifest: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.path().join("manifest.json")).unwrap()).unwrap();
    assert_eq!(manifest["models"].as_array().unwrap().len(), 3);
    assert!(
        out.path().join("rollouts").read_dir().unwrap().count() >= 2,
        "GIF strips"
    );
    // Provenance: every model names its folders and each file's SHA-256, which are the
    // files' own hashes.
    assert!(manifest["settings"]["models_dir"].is_string(), "{manifest}");
    for model in manifest["models"].as_array().unwrap() {
        assert!(!model["folders"].as_array().unwrap().is_empty(), "{model}");
        let files = model["files"].as_array().unwrap();
        assert!(!files.is_empty(), "{model}");
        for file in files {
            let bytes = std::fs::read(models.path().join(file["path"].as_str().unwrap())).unwrap();
            let digest = pelican_engine::model_version::file_hashes(
                models.path(),
                &[models
                    .path()
                    .join(file["path"].as_str().unwrap())
                    .parent()
                    .unwrap()],
            )
            .unwrap();
            let own = digest
                .iter()
                .find(|f| f.path == file["path"].as_str().unwrap())
                .unwrap();
            assert_eq!(own.bytes, bytes.len() as u64);
            assert_eq!(file["sha256"].as_str().unwrap(), own.sha256);
        }
    }
    // A person's report: strips at 256 px or more, inline code as <code>.
    assert!(html.contains("class=\"strip\""), "rollout strips");
    assert!(html.contains("<code>pelican demo</code>"), "inline code");
    // Progress lines on stderr, which is not a terminal here.
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(
        stderr.contains("pelican demo: "),
        "progress lines: {stderr}"
    );
}
