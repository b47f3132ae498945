//! `pelican train world-model` on a tiny synthetic latent dataset: trains every stage, writes
//! loadable checkpoints and a loss log, and resumes (skips finished stages) when rerun.

use std::process::Command;

use candle_core::{Device, Tensor};
use pelican_models::world_model::DitConfig;
use pelican_train::world_model::{
    LatentDataset, Stage, TrainConfig, WorldModelTrainSpec, load_model,
};

fn stage(stage: Stage, steps: u64) -> TrainConfig {
    let mut c = TrainConfig::new(stage, steps);
    c.batch_size = 2;
    c.checkpoint_every = 0;
    c
}

#[test]
fn trains_the_recipe_and_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = DitConfig::tiny();
    let c = cfg.latent_channels;
    let a = cfg.action.as_ref().unwrap().action_dim;
    let dev = Device::Cpu;
    let latents = Tensor::randn(0f32, 1.0, (3, c, 3, 4, 4), &dev).unwrap();
    let actions = Tensor::randn(0f32, 0.3, (3, 9, a), &dev).unwrap();
    let video = latents.affine(0.5, 0.1).unwrap();
    let data = LatentDataset::new(latents, Some(actions), Some(video), vec![0, 1, 2]).unwrap();
    let data_path = dir.path().join("latents.safetensors");
    data.save(&data_path).unwrap();
    let spec = WorldModelTrainSpec {
        model: cfg.clone(),
        stages: vec![
            stage(Stage::FlowMatching, 3),
            stage(Stage::TeacherForcing, 2),
        ],
    };
    let spec_path = dir.path().join("spec.json");
    std::fs::write(&spec_path, serde_json::to_string(&spec).unwrap()).unwrap();
    let out = dir.path().join("run");
    let run = || {
        Command::new(env!("CARGO_BIN_EXE_pelican"))
            .args(["train", "world-model", "--config"])
            .arg(&spec_path)
            .arg("--data")
            .arg(&data_path)
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap()
    };
    let first = run();
    assert!(
        first.status.success(),
        "{}",
        String::from_utf8_lossy(&first.stderr)
    );
    let summary: serde_json::Value = serde_json::from_slice(&first.stdout).unwrap();
    assert_eq!(summary["total_steps"], 5);
    assert!(summary["last_loss"].as_f64().unwrap().is_finite());
    let last = out.join("1_teacher_forcing");
    assert_eq!(summary["checkpoint"], last.display().to_string());
    assert_eq!(load_model(&last, &dev, true).unwrap().config(), &cfg);
    let log = std::fs::read_to_string(last.join("loss_log.jsonl")).unwrap();
    assert_eq!(log.lines().count(), 2);

    // Rerunning resumes: the finished stages are not trained again.
    let second = run();
    assert!(
        second.status.success(),
        "{}",
        String::from_utf8_lossy(&second.stderr)
    );
    let again = std::fs::read_to_string(last.join("loss_log.jsonl")).unwrap();
    assert_eq!(again, log);

    // A spec that is not a spec names the file.
    std::fs::write(&spec_path, "{\"model\": 3}").unwrap();
    let bad = run();
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("spec.json"));
}
