//! Training stages, checkpoints and resume on CPU with the tiny config (report Sec. 3.1, 3.4).

// The same helpers the model crate's world-model tests use (one copy, in pelican-models).
#[path = "../../pelican-models/tests/world_model_common/mod.rs"]
mod world_model_common;

use candle_core::{Device, Tensor};
use pelican_models::world_model::DitConfig;
use pelican_models::world_model::flow::randn;
use pelican_train::world_model::{
    LatentDataset, Stage, TrainConfig, Trainer, WorldModelTrainSpec, load_model, train_world_model,
};
use world_model_common::*;

/// Clips whose frames drift by the mean action delta: learnable structure, 3 latent frames.
fn dataset(n: usize, seed: u64) -> LatentDataset {
    let cfg = DitConfig::tiny();
    let c = cfg.latent_channels;
    let a = cfg.action.as_ref().unwrap().action_dim;
    let mut r = rng(seed);
    let dev = Device::Cpu;
    let base = randn(&mut r, &[n, c, 1, 4, 4], &dev).unwrap();
    let actions = randn(&mut r, &[n, 9, a], &dev)
        .unwrap()
        .affine(0.3, 0.0)
        .unwrap();
    let drift = actions
        .mean_keepdim(2)
        .unwrap()
        .narrow(1, 8, 1)
        .unwrap()
        .reshape((n, 1, 1, 1, 1))
        .unwrap();
    let frames: Vec<Tensor> = (0..3)
        .map(|t| {
            base.broadcast_add(&drift.affine(t as f64, 0.0).unwrap())
                .unwrap()
        })
        .collect();
    let latents = Tensor::cat(&frames, 2).unwrap();
    let video = latents.affine(0.5, 0.1).unwrap();
    LatentDataset::new(
        latents,
        Some(actions),
        Some(video),
        (0..n as u32).map(|i| i % 3).collect(),
    )
    .unwrap()
}

fn cfg(stage: Stage, steps: u64) -> TrainConfig {
    let mut c = TrainConfig::new(stage, steps);
    c.batch_size = 2;
    c.optimizer.lr = 2e-3;
    c.optimizer.warmup_steps = 3;
    c.checkpoint_every = 0;
    c.ema_decay = 0.9;
    c
}

#[test]
fn flow_matching_reduces_the_validation_loss_and_logs_progress() {
    let data = dataset(4, 1);
    let dir = tempfile::tempdir().unwrap();
    let mut t = Trainer::new(
        &DitConfig::tiny(),
        cfg(Stage::FlowMatching, 40),
        dir.path(),
        None,
        &Device::Cpu,
    )
    .unwrap();
    let before = t.validation_loss(&data, 99).unwrap();
    let mut seen = Vec::new();
    t.run(&data, &mut |p| {
        seen.push((p.step, p.loss, p.lr));
        true
    })
    .unwrap();
    let after = t.validation_loss(&data, 99).unwrap();
    assert!(
        after < 0.8 * before,
        "validation loss {before:.4} -> {after:.4}"
    );
    assert_eq!(seen.len(), 40);
    assert!(
        (seen[0].2 - 2e-3 / 3.0).abs() < 1e-12 && (seen[39].2 - 2e-3).abs() < 1e-12,
        "warmup lr"
    );
    let log = std::fs::read_to_string(dir.path().join("loss_log.jsonl")).unwrap();
    assert_eq!(log.lines().count(), 40);
    assert!(
        log.lines()
            .next()
            .unwrap()
            .contains("\"stage\":\"flow_matching\"")
    );
    // The selection biases moved away from zero (sign updates ran).
    let moved = t.model().moe_layers().any(|m| {
        m.selection_bias()
            .abs()
            .unwrap()
            .sum_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap()
            > 0.0
    });
    assert!(moved);
}

#[test]
fn a_resumed_run_continues_exactly() {
    let data = dataset(4, 2);
    let a = tempfile::tempdir().unwrap();
    let b = tempfile::tempdir().unwrap();
    let mut c = cfg(Stage::FlowMatching, 6);
    c.checkpoint_every = 3;
    let mut ta = Trainer::new(&DitConfig::tiny(), c.clone(), a.path(), None, &Device::Cpu).unwrap();
    ta.run(&data, &mut |_| true).unwrap();
    let mut tb = Trainer::new(&DitConfig::tiny(), c.clone(), b.path(), None, &Device::Cpu).unwrap();
    tb.run(&data, &mut |p| p.step < 3).unwrap();
    assert_eq!(tb.step_count(), 3);
    drop(tb);
    let mut tb = Trainer::new(&DitConfig::tiny(), c, b.path(), None, &Device::Cpu).unwrap();
    assert_eq!(tb.step_count(), 3);
    tb.run(&data, &mut |_| true).unwrap();
    let wa = ta
        .model()
        .params()
        .varmap()
        .data()
        .lock()
        .unwrap()
        .iter()
        .map(|(k, v)| (k.clone(), v.as_tensor().clone()))
        .collect::<std::collections::BTreeMap<_, _>>();
    let wb = tb
        .model()
        .params()
        .varmap()
        .data()
        .lock()
        .unwrap()
        .iter()
        .map(|(k, v)| (k.clone(), v.as_tensor().clone()))
        .collect::<std::collections::BTreeMap<_, _>>();
    let mut worst = 0f32;
    for (k, va) in &wa {
        worst = worst.max(max_abs_diff(va, &wb[k]));
    }
    assert!(worst <= 1e-6, "resumed weights differ by {worst}");
}

#[test]
fn the_three_stage_recipe_runs_and_its_checkpoint_loads() {
    let data = dataset(3, 3);
    let out = tempfile::tempdir().unwrap();
    let spec = WorldModelTrainSpec {
        model: DitConfig::tiny(),
        stages: vec![
            cfg(Stage::FlowMatching, 4),
            cfg(Stage::TeacherForcing, 4),
            cfg(
                Stage::OdeDistillation {
                    pairs: 2,
                    teacher_substeps: 2,
                },
                6,
            ),
        ],
    };
    let mut stages = Vec::new();
    let last = train_world_model(&spec, &data, out.path(), &Device::Cpu, &mut |p| {
        if stages.last() != Some(&p.stage) {
            stages.push(p.stage);
        }
        assert!(p.loss.is_finite());
        true
    })
    .unwrap();
    assert_eq!(
        stages,
        vec!["flow_matching", "teacher_forcing", "ode_distillation"]
    );
    assert!(last.ends_with("2_ode_distillation"));
    assert!(last.join("ode_pairs.safetensors").exists());
    let pairs =
        candle_core::safetensors::load(last.join("ode_pairs.safetensors"), &Device::Cpu).unwrap();
    assert_eq!(pairs["states"].dims(), &[2, 4, 4, 2, 4, 4]);
    let model = load_model(&last, &Device::Cpu, true).unwrap();
    assert_eq!(model.config(), &DitConfig::tiny());
    // Rerunning the recipe skips the finished stages (no new log lines).
    let lines = std::fs::read_to_string(last.join("loss_log.jsonl"))
        .unwrap()
        .lines()
        .count();
    train_world_model(&spec, &data, out.path(), &Device::Cpu, &mut |_| {
        panic!("finished stages must not train")
    })
    .unwrap();
    assert_eq!(
        std::fs::read_to_string(last.join("loss_log.jsonl"))
            .unwrap()
            .lines()
            .count(),
        lines
    );
}

#[test]
fn bad_training_config_is_rejected_with_the_field_named() {
    let dir = tempfile::tempdir().unwrap();
    let mut c = cfg(Stage::FlowMatching, 1);
    c.batch_size = 0;
    let err = Trainer::new(&DitConfig::tiny(), c, dir.path(), None, &Device::Cpu)
        .unwrap_err()
        .to_string();
    assert!(err.contains("batch_size"), "{err}");
    let mut m = DitConfig::tiny();
    m.num_heads = 3;
    let err = Trainer::new(
        &m,
        cfg(Stage::FlowMatching, 1),
        dir.path(),
        None,
        &Device::Cpu,
    )
    .unwrap_err()
    .to_string();
    assert!(
        err.contains("model_channels") || err.contains("num_heads"),
        "{err}"
    );
}

#[test]
fn teacher_forcing_and_ode_distillation_each_reduce_their_own_loss() {
    let data = dataset(4, 4);
    let root = tempfile::tempdir().unwrap();
    let dev = Device::Cpu;
    let fm = root.path().join("fm");
    let mut t = Trainer::new(
        &DitConfig::tiny(),
        cfg(Stage::FlowMatching, 15),
        &fm,
        None,
        &dev,
    )
    .unwrap();
    t.run(&data, &mut |_| true).unwrap();
    for (name, stage, steps) in [
        ("tf", Stage::TeacherForcing, 25),
        (
            "ode",
            Stage::OdeDistillation {
                pairs: 4,
                teacher_substeps: 2,
            },
            25,
        ),
    ] {
        let dir = root.path().join(name);
        let init = if name == "tf" {
            fm.clone()
        } else {
            root.path().join("tf")
        };
        let mut t = Trainer::new(
            &DitConfig::tiny(),
            cfg(stage, steps),
            &dir,
            Some(&init),
            &dev,
        )
        .unwrap();
        let before = t.validation_loss(&data, 7).unwrap();
        t.run(&data, &mut |_| true).unwrap();
        let after = t.validation_loss(&data, 7).unwrap();
        assert!(
            after < 0.9 * before,
            "{name}: validation loss {before:.4} -> {after:.4}"
        );
    }
}
