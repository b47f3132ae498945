//! `pelican train evaluator` on a tiny synthetic episode dataset: stage full writes a model
//! folder that `Evaluator::load` serves, prints a JSON summary with validation metrics and
//! resumes when rerun; stage lora writes a peft adapter on that base.

use std::path::Path;
use std::process::{Command, Output};

use candle_core::{DType, Device};
use pelican_models::evaluator::{Evaluator, EvaluatorConfig, LoraAdapter};
use pelican_train::evaluator::{EvaluatorTrainConfig, ModelSpec, synthetic_set};

fn pelican(args: &[&str], paths: &[(&str, &Path)]) -> Output {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_pelican"));
    cmd.args(["train", "evaluator"]).args(args);
    for (flag, path) in paths {
        cmd.arg(flag).arg(path);
    }
    cmd.output().unwrap()
}

fn summary(out: &Output) -> serde_json::Value {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn config(dir: &Path) -> std::path::PathBuf {
    let cfg = EvaluatorTrainConfig {
        model: ModelSpec::tiny(),
        checkpoint_every: 2,
        ..EvaluatorTrainConfig::default()
    };
    let path = dir.join("train.json");
    std::fs::write(&path, serde_json::to_string(&cfg).unwrap()).unwrap();
    path
}

#[test]
fn trains_serves_resumes_and_adapts() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("train");
    let val = dir.path().join("val");
    synthetic_set(8, 17, 64, 1).unwrap().save(&data).unwrap();
    synthetic_set(4, 17, 64, 2).unwrap().save(&val).unwrap();
    let cfg = config(dir.path());
    let model = dir.path().join("evaluator");
    let full = || {
        pelican(
            &["--steps", "4", "--batch", "2", "--seed", "3"],
            &[
                ("--data", &data),
                ("--val-data", &val),
                ("--out", &model),
                ("--config", &cfg),
            ],
        )
    };
    let s = summary(&full());
    assert_eq!(s["stage"], "full");
    assert_eq!(s["steps"], 4);
    assert_eq!(s["steps_this_run"], 4);
    assert_eq!(s["train_episodes"], 8);
    assert_eq!(s["val_episodes"], 4);
    assert!(s["final_loss"].as_f64().unwrap().is_finite());
    assert!(s["seconds_per_step"].as_f64().unwrap() > 0.0);
    let v = &s["validation"];
    assert_eq!(v["episodes"], 4);
    assert_eq!(v["clips"], 8);
    let acc = v["success"]["accuracy"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&acc));
    // Validation holds successes and failures, real and corrupted clips: AUROC is defined.
    assert!(v["success"]["auroc"].as_f64().is_some());
    assert!(v["validity"]["auroc"].as_f64().is_some());
    assert!(v["progress_mae_levels"].as_f64().unwrap() >= 0.0);
    assert!(model.join("validation.json").is_file());

    let evaluator_cfg: EvaluatorConfig =
        serde_json::from_str(&std::fs::read_to_string(model.join("evaluator.json")).unwrap())
            .unwrap();
    let evaluator = Evaluator::load(
        &model,
        None,
        &model,
        evaluator_cfg.clone(),
        DType::F32,
        &Device::Cpu,
    )
    .unwrap();
    assert_eq!(evaluator.model().config().text.hidden_size, 32);

    // The same command again continues the finished run: nothing more to train.
    let log = std::fs::read_to_string(model.join("loss_log.jsonl")).unwrap();
    assert_eq!(log.lines().count(), 4);
    let again = summary(&full());
    assert_eq!(again["steps"], 4);
    assert_eq!(again["steps_this_run"], 0);
    assert_eq!(
        std::fs::read_to_string(model.join("loss_log.jsonl")).unwrap(),
        log
    );

    // Stage lora on that base: a peft adapter + heads that serve with the base.
    let adapter = dir.path().join("adapter");
    let s = summary(&pelican(
        &["--stage", "lora", "--steps", "2", "--batch", "2"],
        &[
            ("--base", &model),
            ("--data", &val),
            ("--out", &adapter),
            ("--config", &cfg),
        ],
    ));
    assert_eq!(s["stage"], "lora");
    assert_eq!(s["steps"], 2);
    // Without --val-data nothing is held out of 4 episodes.
    assert_eq!(s["val_episodes"], 0);
    assert!(s["validation"].is_null());
    for f in [
        "adapter_config.json",
        "adapter_model.safetensors",
        "heads.safetensors",
        "heads.json",
    ] {
        assert!(adapter.join(f).is_file(), "{f} missing");
    }
    assert_eq!(LoraAdapter::load(&adapter).unwrap().modules().count(), 14);
    let adapted = Evaluator::load(
        &model,
        Some(&adapter),
        &adapter,
        evaluator_cfg,
        DType::F32,
        &Device::Cpu,
    )
    .unwrap();
    assert_eq!(adapted.lora_report().unwrap().patched.len(), 14);

    // Errors: lora without a base (clap), and a folder that is not a dataset.
    let no_base = pelican(
        &["--stage", "lora"],
        &[("--data", &val), ("--out", &adapter)],
    );
    assert_eq!(no_base.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&no_base.stderr).contains("--base"));
    let bad = pelican(&[], &[("--data", dir.path()), ("--out", &adapter)]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("manifest.json"));
}
