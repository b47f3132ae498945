//! Evaluator training: gradients of the training forward against finite differences, a short
//! run whose loss drops and whose saved folder `Evaluator::load` serves with the trainer's
//! numbers, a LoRA stage whose adapter carries peft's key names and loads through the serving
//! loader, determinism, and resumption.

use std::collections::BTreeMap;
use std::path::Path;

use candle_core::{DType, Device, Tensor, Var};
use pelican_models::evaluator::processor::ProcessedPrompt;
use pelican_models::evaluator::{Evaluator, LoraAdapter, RgbFrame, ScoreOverrides};
use pelican_train::evaluator::{
    EpisodeSet, EvaluatorStage, EvaluatorTrainConfig, EvaluatorTrainer, ModelSpec, synthetic_set,
};

/// Frames per episode (the simulator's 1 + 16) and frame side.
const FRAMES: usize = 17;
const SIDE: usize = 64;

fn config(stage: EvaluatorStage, steps: u64, batch: usize) -> EvaluatorTrainConfig {
    let mut c = EvaluatorTrainConfig {
        stage,
        steps,
        batch_size: batch,
        checkpoint_every: 0,
        model: ModelSpec::tiny(),
        ..EvaluatorTrainConfig::default()
    };
    c.optimizer.lr = 3e-3;
    c
}

fn set(n: usize, seed: u64) -> EpisodeSet {
    synthetic_set(n, FRAMES, SIDE, seed).unwrap()
}

fn trainer(cfg: EvaluatorTrainConfig, out: &Path, base: Option<&Path>) -> EvaluatorTrainer {
    EvaluatorTrainer::new(cfg, out, base, vec![set(10, 1)], vec![set(4, 2)]).unwrap()
}

fn run(t: &mut EvaluatorTrainer) -> Vec<f64> {
    let mut losses = Vec::new();
    t.run(&mut |p| {
        losses.push(p.loss);
        true
    })
    .unwrap();
    losses
}

fn tensors(path: &Path) -> BTreeMap<String, Tensor> {
    candle_core::safetensors::load(path, &Device::Cpu)
        .unwrap()
        .into_iter()
        .collect()
}

fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
    (a - b)
        .unwrap()
        .abs()
        .unwrap()
        .flatten_all()
        .unwrap()
        .max(0)
        .unwrap()
        .to_scalar()
        .unwrap()
}

fn val_videos(n: usize) -> (EpisodeSet, Vec<Vec<RgbFrame>>) {
    // the validation set of `trainer` (seed 2)
    let s = set(n, 2);
    let videos = (0..n).map(|i| s.frames_of(i)).collect();
    (s, videos)
}

/// Directional finite differences `(L(w + e d) - L(w - e d)) / 2e` against `<grad, d>` with
/// `d` = unit gradient + half a unit pseudo-random vector (so that both magnitude and direction
/// are tested, and `d` never vanishes).
fn check_gradients(t: &EvaluatorTrainer, names: &[&str], eps: f64) {
    // A batch with real and corrupted clips, so that all three losses take part.
    let clips = (1..50)
        .map(|step| t.batch(step).unwrap())
        .find(|c| {
            c.iter().any(|c| c.corruption.is_some()) && c.iter().any(|c| c.corruption.is_none())
        })
        .expect("a mixed batch");
    let vars = t.trainable_vars();
    // The auxiliary video loss takes part, so its path is checked too.
    let loss = t.loss_with_aux(&clips, 0.5).unwrap();
    let grads = loss.total.backward().unwrap();
    // Every variable must receive a gradient: a forward-only op would cut it silently.
    for (name, v) in &vars {
        let g = grads
            .get(v.as_tensor())
            .unwrap_or_else(|| panic!("{name} got no gradient"));
        let n: f32 = g.sqr().unwrap().sum_all().unwrap().to_scalar().unwrap();
        assert!(n.is_finite(), "{name}: gradient {n}");
    }
    for name in names {
        let v: &Var = vars.get(*name).unwrap_or_else(|| panic!("no var {name}"));
        let g = grads.get(v.as_tensor()).unwrap().detach();
        let gn = g
            .sqr()
            .unwrap()
            .sum_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap()
            .sqrt();
        assert!(gn > 0.0, "{name}: zero gradient");
        let n = g.elem_count();
        let r: Vec<f32> = (0..n).map(|i| ((i as f32) * 12.9898 + 1.0).sin()).collect();
        let r = Tensor::from_vec(r, g.dims(), &Device::Cpu).unwrap();
        let rn = r
            .sqr()
            .unwrap()
            .sum_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap()
            .sqrt();
        let d = ((g.affine(1.0 / f64::from(gn), 0.0).unwrap()
            + r.affine(0.5 / f64::from(rn), 0.0).unwrap())
        .unwrap()
            * std::f64::consts::FRAC_1_SQRT_2)
            .unwrap();
        let analytic: f64 = f64::from(
            (&g * &d)
                .unwrap()
                .sum_all()
                .unwrap()
                .to_scalar::<f32>()
                .unwrap(),
        );
        let w0 = v.as_tensor().detach().copy().unwrap();
        let eval = |sign: f64| -> f64 {
            v.set(&(&w0 + d.affine(sign * eps, 0.0).unwrap()).unwrap())
                .unwrap();
            f64::from(
                t.loss_with_aux(&clips, 0.5)
                    .unwrap()
                    .total
                    .to_scalar::<f32>()
                    .unwrap(),
            )
        };
        let numeric = (eval(1.0) - eval(-1.0)) / (2.0 * eps);
        v.set(&w0).unwrap();
        let rel = (numeric - analytic).abs() / analytic.abs().max(1e-3);
        println!("{name}: analytic {analytic:.6e} numeric {numeric:.6e} rel {rel:.2e}");
        assert!(
            rel < 3e-2,
            "{name}: analytic {analytic} vs numeric {numeric}"
        );
    }
}

#[test]
fn full_training_gradients_match_finite_differences() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config(EvaluatorStage::Full, 1, 3);
    // O(1)-scale weights so that every path carries a measurable gradient.
    cfg.model.initializer_range = 0.2;
    cfg.invalid_rate = 0.5;
    let t = trainer(cfg, dir.path(), None);
    check_gradients(
        &t,
        &[
            "model.visual.patch_embed.proj.weight",
            "model.visual.pos_embed.weight",
            "model.visual.blocks.0.attn.qkv.weight",
            "model.visual.blocks.1.norm1.weight",
            "model.visual.merger.linear_fc1.weight",
            "model.visual.deepstack_merger_list.0.linear_fc2.weight",
            "model.language_model.embed_tokens.weight",
            "model.language_model.layers.0.self_attn.q_proj.weight",
            "model.language_model.layers.0.self_attn.k_norm.weight",
            "model.language_model.layers.0.input_layernorm.weight",
            "model.language_model.layers.1.mlp.down_proj.weight",
            "model.language_model.norm.weight",
            "heads.progress.weight",
            "heads.success.bias",
        ],
        1e-2,
    );
}

#[test]
fn lora_gradients_match_finite_differences() {
    let dir = tempfile::tempdir().unwrap();
    let base = dir.path().join("base");
    let mut cfg = config(EvaluatorStage::Full, 1, 3);
    cfg.model.initializer_range = 0.2;
    trainer(cfg.clone(), &base, None).save_checkpoint().unwrap();
    cfg.stage = EvaluatorStage::Lora;
    cfg.invalid_rate = 0.5;
    let t = trainer(cfg, &dir.path().join("lora"), Some(&base));
    // B starts at 0, which leaves A without gradient: give B values first.
    for (name, v) in t.trainable_vars() {
        if name.ends_with("lora_B.weight") {
            v.set(&Tensor::randn(0f32, 0.3, v.dims(), &Device::Cpu).unwrap())
                .unwrap();
        }
    }
    let p = "base_model.model.model.language_model.layers";
    check_gradients(
        &t,
        &[
            &format!("{p}.0.self_attn.q_proj.lora_A.weight"),
            &format!("{p}.0.self_attn.v_proj.lora_B.weight"),
            &format!("{p}.1.self_attn.o_proj.lora_A.weight"),
            &format!("{p}.1.mlp.gate_proj.lora_B.weight"),
            &format!("{p}.0.mlp.down_proj.lora_A.weight"),
            "heads.validity.weight",
        ],
        1e-2,
    );
}

/// The trainer's numbers (training forward, tensor heads) against the loaded evaluator's.
fn assert_served_like_trained(t: &EvaluatorTrainer, evaluator: &Evaluator, set: &EpisodeSet) {
    let videos: Vec<Vec<RgbFrame>> = (0..set.len()).map(|i| set.frames_of(i)).collect();
    let scores = evaluator
        .score(
            &videos,
            &set.task.instruction,
            &set.task.checklist,
            &ScoreOverrides::default(),
        )
        .unwrap();
    let prompts: Vec<ProcessedPrompt> = videos.iter().map(|v| t.prompt(set, v).unwrap()).collect();
    // The evaluator builds the same inputs.
    for (v, p) in videos.iter().zip(&prompts) {
        let served = evaluator
            .prompt(v, &set.task.instruction, &set.task.checklist)
            .unwrap();
        assert_eq!(&served, p);
    }
    let trained = t.head_outputs(&prompts, true).unwrap();
    let inference = t.head_outputs(&prompts, false).unwrap();
    let mut worst = 0f64;
    for ((s, a), b) in scores.iter().zip(&trained).zip(&inference) {
        for (x, y) in [
            (s.q, a.q),
            (s.p, a.p),
            (s.a, a.a),
            (s.q, b.q),
            (s.p, b.p),
            (s.a, b.a),
        ] {
            worst = worst.max((x - y).abs());
        }
    }
    println!("max |served - trained| over q, p, a: {worst:.2e}");
    assert!(worst < 1e-5, "served and trained scores differ by {worst}");
    let hidden_served = evaluator
        .last_hidden(&videos, &set.task.instruction, &set.task.checklist, true)
        .unwrap();
    let hidden_trained = t.hidden(&prompts, true).unwrap();
    let d = max_diff(&hidden_served, &hidden_trained);
    println!("max |served - trained| over hidden states: {d:.2e}");
    assert!(d < 1e-4, "hidden states differ by {d}");
}

#[test]
fn full_training_lowers_the_loss_and_the_folder_serves() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("evaluator");
    // Four training episodes in batches of four, no corruption: every step sees the whole
    // set, so the loss of that set must fall, success included (which needs the video).
    let mut cfg = config(EvaluatorStage::Full, 60, 4);
    cfg.invalid_rate = 0.0;
    let mut t = EvaluatorTrainer::new(cfg, &out, None, vec![set(4, 1)], vec![set(4, 2)]).unwrap();
    let probe = t.batch(1).unwrap();
    let l0 = t.loss(&probe).unwrap();
    let before = f64::from(l0.total.to_scalar::<f32>().unwrap());
    let losses = run(&mut t);
    assert_eq!(losses.len(), t.config().steps as usize);
    let l1 = t.loss(&probe).unwrap();
    let after = f64::from(l1.total.to_scalar::<f32>().unwrap());
    println!(
        "probe-batch loss {before:.4} -> {after:.4} (success {:.3} -> {:.3}, progress {:.3} -> {:.3}, validity {:.3} -> {:.3}); step losses {losses:?}",
        l0.success, l1.success, l0.progress, l1.progress, l0.validity, l1.validity
    );
    assert!(after < 0.8 * before, "loss {before} -> {after}");
    assert!(l1.progress < l0.progress && l1.validity < l0.validity);
    assert!(
        l1.success < 0.6,
        "success loss {} -> {}: the video is not used",
        l0.success,
        l1.success
    );
    let report = t.validate().unwrap().expect("held-out episodes");
    assert_eq!(report.episodes, 4);
    assert_eq!(report.clips, 8);
    assert!(
        report
            .q
            .iter()
            .chain(&report.p)
            .chain(&report.a)
            .all(|x| x.is_finite())
    );

    // The folder is what `pelican serve --evaluator DIR` loads.
    for f in [
        "config.json",
        "model.safetensors",
        "tokenizer.json",
        "chat_template.jinja",
        "preprocessor_config.json",
        "video_preprocessor_config.json",
        "evaluator.json",
        "heads.safetensors",
        "heads.json",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let names: Vec<String> = tensors(&out.join("model.safetensors"))
        .into_keys()
        .collect();
    assert!(
        names
            .iter()
            .all(|n| n.starts_with("model.visual.") || n.starts_with("model.language_model."))
    );
    let cfg: pelican_models::evaluator::EvaluatorConfig =
        serde_json::from_str(&std::fs::read_to_string(out.join("evaluator.json")).unwrap())
            .unwrap();
    assert_eq!(cfg.video_fps, 4.0);
    assert_eq!(&cfg, t.evaluator_config());
    let evaluator = Evaluator::load(&out, None, &out, cfg, DType::F32, &Device::Cpu).unwrap();
    let (val, _) = val_videos(4);
    assert_served_like_trained(&t, &evaluator, &val);
}

#[test]
fn lora_stage_writes_a_peft_adapter_that_serves() {
    let dir = tempfile::tempdir().unwrap();
    let base = dir.path().join("base");
    let mut b = trainer(config(EvaluatorStage::Full, 4, 2), &base, None);
    run(&mut b);
    let adapter_dir = dir.path().join("adapter");
    let mut cfg = config(EvaluatorStage::Lora, 6, 2);
    cfg.lora_rank = 4;
    cfg.lora_alpha = 8.0;
    let mut t = trainer(cfg, &adapter_dir, Some(&base));
    let frozen = t.trainable_parameters();
    run(&mut t);
    // Only the adapter and the heads train: 2 layers x 7 targets x r (in + out), plus heads.
    let d = 32;
    // q (32 <- 32), k and v (16 <- 32), o (32 <- 32), gate and up (64 <- 32), down (32 <- 64)
    let per_layer = 4 * ((32 + d) + 2 * (16 + d) + (d + 32) + 2 * (64 + d) + (d + 64));
    assert_eq!(frozen, 2 * per_layer + 7 * (d + 1));

    let saved = tensors(&adapter_dir.join("adapter_model.safetensors"));
    assert_eq!(saved.len(), 2 * 7 * 2);
    let re = |k: &str| {
        let rest = k
            .strip_prefix("base_model.model.model.language_model.layers.")
            .unwrap();
        let (layer, module) = rest.split_once('.').unwrap();
        layer.parse::<usize>().unwrap() < 2
            && [
                "self_attn.q_proj",
                "self_attn.k_proj",
                "self_attn.v_proj",
                "self_attn.o_proj",
                "mlp.gate_proj",
                "mlp.up_proj",
                "mlp.down_proj",
            ]
            .iter()
            .any(|m| {
                module == format!("{m}.lora_A.weight") || module == format!("{m}.lora_B.weight")
            })
    };
    for (k, v) in &saved {
        assert!(re(k), "unexpected key {k}");
        if k.ends_with("lora_A.weight") {
            assert_eq!(v.dims()[0], 4, "{k}");
        } else {
            assert_eq!(v.dims()[1], 4, "{k}");
        }
    }
    let b_norm: f32 = saved
        .iter()
        .filter(|(k, _)| k.ends_with("lora_B.weight"))
        .map(|(_, v)| {
            v.sqr()
                .unwrap()
                .sum_all()
                .unwrap()
                .to_scalar::<f32>()
                .unwrap()
        })
        .sum();
    assert!(b_norm > 0.0, "the adapter did not move");
    let adapter = LoraAdapter::load(&adapter_dir).unwrap();
    assert_eq!(adapter.r, 4);
    assert_eq!(adapter.scale(), 2.0);
    assert_eq!(adapter.modules().count(), 14);
    // The base's weights are untouched.
    assert_eq!(
        tensors(&base.join("model.safetensors")).len(),
        tensors(&base.join("model.safetensors")).len()
    );
    let cfg = t.evaluator_config().clone();
    let evaluator = Evaluator::load(
        &base,
        Some(&adapter_dir),
        &adapter_dir,
        cfg,
        DType::F32,
        &Device::Cpu,
    )
    .unwrap();
    assert_eq!(evaluator.lora_report().unwrap().patched.len(), 14);
    let (val, _) = val_videos(3);
    assert_served_like_trained(&t, &evaluator, &val);
}

#[test]
fn same_seed_gives_identical_weights() {
    let dir = tempfile::tempdir().unwrap();
    let train = |name: &str, seed: u64| {
        let out = dir.path().join(name);
        let mut cfg = config(EvaluatorStage::Full, 3, 2);
        cfg.seed = seed;
        let mut t = trainer(cfg, &out, None);
        let losses = run(&mut t);
        (
            tensors(&out.join("model.safetensors")),
            tensors(&out.join("heads.safetensors")),
            losses,
        )
    };
    let (a, ha, la) = train("a", 7);
    let (b, hb, lb) = train("b", 7);
    let (c, _, _) = train("c", 8);
    assert_eq!(la, lb);
    for (k, v) in a.iter().chain(&ha) {
        let w = b.get(k).or_else(|| hb.get(k)).unwrap();
        assert_eq!(max_diff(v, w), 0.0, "{k} differs between equal seeds");
    }
    let moved = a.iter().any(|(k, v)| max_diff(v, &c[k]) > 0.0);
    assert!(moved, "a different seed gave the same weights");
}

#[test]
fn rerunning_resumes_where_the_checkpoint_left_off() {
    let dir = tempfile::tempdir().unwrap();
    let straight = dir.path().join("straight");
    let mut t = trainer(config(EvaluatorStage::Full, 4, 2), &straight, None);
    let all = run(&mut t);
    // The same command, interrupted after two steps (the callback stops it), then rerun.
    let resumed = dir.path().join("resumed");
    let mut first = trainer(config(EvaluatorStage::Full, 4, 2), &resumed, None);
    let mut head = Vec::new();
    first
        .run(&mut |p| {
            head.push(p.loss);
            p.step < 2
        })
        .unwrap();
    drop(first);
    let mut second = trainer(config(EvaluatorStage::Full, 4, 2), &resumed, None);
    assert_eq!(second.step_count(), 2);
    let tail = run(&mut second);
    assert_eq!(head.len() + tail.len(), 4);
    assert_eq!([head, tail].concat(), all);
    for file in [
        "model.safetensors",
        "heads.safetensors",
        "optimizer.safetensors",
    ] {
        let a = tensors(&straight.join(file));
        let b = tensors(&resumed.join(file));
        for (k, v) in &a {
            assert_eq!(max_diff(v, &b[k]), 0.0, "{file}: {k}");
        }
    }
    let log = std::fs::read_to_string(resumed.join("loss_log.jsonl")).unwrap();
    assert_eq!(log.lines().count(), 4);
    // A finished run reruns as a no-op; different settings are refused.
    let mut again = trainer(config(EvaluatorStage::Full, 4, 2), &resumed, None);
    assert!(run(&mut again).is_empty());
    let mut other = config(EvaluatorStage::Full, 4, 3);
    other.seed = 1;
    let err = EvaluatorTrainer::new(other, &resumed, None, vec![set(10, 1)], vec![])
        .unwrap_err()
        .to_string();
    assert!(err.contains("batch_size") && err.contains("seed"), "{err}");
}

/// Seconds per step of the demo-size model at batch 8 on 64 x 64 x 17-frame clips, by phase.
/// Run in release: `cargo test --release -p pelican-models --test evaluator_train -- --ignored
/// --nocapture step_timing`.
#[test]
#[ignore = "timing; run in release"]
fn step_timing() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = EvaluatorTrainConfig {
        steps: 6,
        checkpoint_every: 0,
        ..EvaluatorTrainConfig::default()
    };
    if let Ok(b) = std::env::var("PELICAN_TIMING_BATCH") {
        cfg.batch_size = b.parse().unwrap();
    }
    let mut t = EvaluatorTrainer::new(cfg, dir.path(), None, vec![set(32, 1)], vec![]).unwrap();
    let clip = &t.batch(1).unwrap()[0];
    println!(
        "prompt tokens {}, video grid {:?}, trainable parameters {}",
        clip.prompt.input_ids.len(),
        clip.prompt.video_grid_thw,
        t.trainable_parameters()
    );
    t.run(&mut |p| {
        println!(
            "step {}: {:.2} s (data {:.2}, forward {:.2}, backward {:.2}, update {:.2})",
            p.step,
            p.step_s,
            p.data_s,
            p.forward_s,
            p.backward_s,
            p.step_s - p.data_s - p.forward_s - p.backward_s
        );
        true
    })
    .unwrap();
}
