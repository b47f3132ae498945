//! Parity of the candle Qwen3-VL against transformers 5.27 and peft 0.22 on tiny random models
//! (fixtures from tools/fixtures/evaluator/gen_qwen3vl_fixtures.py): final-norm hidden states
//! and logits for every position, base model and LoRA-merged model, in f32.
#![cfg(feature = "evaluator")]

use std::collections::HashMap;

use candle_core::{DType, Tensor};
use pelican_models::evaluator::forward_io::read_inputs;
use pelican_models::evaluator::{LoraAdapter, Qwen3VlConfig, Qwen3VlModel};

mod evaluator_common;
use evaluator_common::{CASES, fixtures, load, max_abs_diff, test_device};

const TOL: f32 = 1e-4;
const LOGIT_CASES: [&str; 4] = ["text", "image", "video", "image_video"];

fn check_model(name: &str, with_lora: bool) {
    let dir = fixtures().join(name);
    let adapter = with_lora.then(|| LoraAdapter::load(&dir.join("adapter")).unwrap());
    let (model, report) = Qwen3VlModel::load(
        &dir.join("model"),
        adapter.as_ref(),
        DType::F32,
        &test_device(),
    )
    .unwrap();
    let tag = if with_lora { "lora" } else { "base" };
    if with_lora {
        let report = report.expect("report");
        // 7 target modules in every text layer.
        assert_eq!(
            report.patched.len(),
            7 * model.config().text.num_hidden_layers,
            "{:?}",
            report.patched
        );
        assert!(
            report
                .patched
                .iter()
                .all(|n| n.starts_with("model.language_model.layers."))
        );
    }
    for case in CASES {
        let inputs = read_inputs(&fixtures().join(format!("inputs_{case}.safetensors"))).unwrap();
        let expected = load(&format!("{name}/out_{case}.safetensors"));
        let hidden = model.forward(&inputs).unwrap().squeeze(0).unwrap();
        let d = max_abs_diff(&hidden, &expected[&format!("hidden_{tag}")]);
        println!("{name} {tag} {case}: hidden max|diff| = {d:.2e}");
        assert!(d <= TOL, "{name} {tag} {case}: hidden differs by {d}");
        if LOGIT_CASES.contains(&case) {
            let logits = model.logits(&hidden).unwrap();
            let d = max_abs_diff(&logits, &expected[&format!("logits_{tag}")]);
            println!("{name} {tag} {case}: logits max|diff| = {d:.2e}");
            assert!(d <= TOL, "{name} {tag} {case}: logits differ by {d}");
        }
    }
}

#[test]
fn tiny_a_base_matches_transformers() {
    check_model("tiny_a", false);
}

#[test]
fn tiny_a_lora_matches_peft_merge() {
    check_model("tiny_a", true);
}

#[test]
fn tiny_b_base_matches_transformers() {
    check_model("tiny_b", false);
}

#[test]
fn tiny_b_lora_matches_peft_merge() {
    check_model("tiny_b", true);
}

#[test]
fn lora_changes_the_outputs_beyond_tolerance() {
    // Guards against a merge that silently does nothing: base and merged outputs differ a lot.
    let out = load("tiny_b/out_text.safetensors");
    assert!(max_abs_diff(&out["logits_base"], &out["logits_lora"]) > 1.0);
}

#[test]
fn config_accepts_the_4_57_flat_layout() {
    let text = std::fs::read_to_string(fixtures().join("tiny_a/model/config.json")).unwrap();
    let nested = Qwen3VlConfig::from_json(&text).unwrap();
    // Rewrite into the 4.57 layout: flat rope_theta, rope_scaling.mrope_section, tie inside text.
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let tie = v["tie_word_embeddings"].clone();
    let t = v["text_config"].as_object_mut().unwrap();
    let rope = t.remove("rope_parameters").unwrap();
    t.insert("rope_theta".into(), rope["rope_theta"].clone());
    t.insert(
        "rope_scaling".into(),
        serde_json::json!({"rope_type": "default", "mrope_section": rope["mrope_section"], "mrope_interleaved": true}),
    );
    t.insert("tie_word_embeddings".into(), tie);
    v.as_object_mut().unwrap().remove("tie_word_embeddings");
    let vc = v["vision_config"].as_object_mut().unwrap();
    vc.remove("rope_parameters");
    let flat = Qwen3VlConfig::from_json(&v.to_string()).unwrap();
    assert_eq!(flat, nested);
}

#[test]
fn config_errors_name_the_field() {
    let text = std::fs::read_to_string(fixtures().join("tiny_a/model/config.json")).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["text_config"]["rope_parameters"]["mrope_section"] = serde_json::json!([2, 3, 4]);
    let err = Qwen3VlConfig::from_json(&v.to_string())
        .unwrap_err()
        .to_string();
    assert!(err.contains("mrope_section"), "{err}");
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["vision_config"]["deepstack_visual_indexes"] = serde_json::json!([5]);
    let err = Qwen3VlConfig::from_json(&v.to_string())
        .unwrap_err()
        .to_string();
    assert!(err.contains("deepstack_visual_indexes"), "{err}");
}

#[test]
fn bad_inputs_are_refused_with_the_field() {
    let dir = fixtures().join("tiny_a/model");
    let (model, _) = Qwen3VlModel::load(&dir, None, DType::F32, &test_device()).unwrap();
    let mut inputs = read_inputs(&fixtures().join("inputs_image.safetensors")).unwrap();
    inputs.image_grid_thw = vec![[1, 4, 4]];
    let err = model.forward(&inputs).unwrap_err().to_string();
    assert!(err.contains("image_grid_thw"), "{err}");
    let mut inputs = read_inputs(&fixtures().join("inputs_image.safetensors")).unwrap();
    inputs.pixel_values = None;
    let err = model.forward(&inputs).unwrap_err().to_string();
    assert!(err.contains("pixel_values"), "{err}");
    let mut inputs = read_inputs(&fixtures().join("inputs_text.safetensors")).unwrap();
    inputs.input_ids[0][0] = 100_000;
    let err = model.forward(&inputs).unwrap_err().to_string();
    assert!(err.contains("vocab_size"), "{err}");
}

#[test]
fn forward_files_writes_transformers_hidden_and_logits() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out.safetensors");
    let dir = fixtures().join("tiny_b");
    let summary = pelican_models::evaluator::forward_io::forward_files(
        &dir.join("model"),
        Some(&dir.join("adapter")),
        &fixtures().join("inputs_image_video.safetensors"),
        &out,
        DType::F32,
        &test_device(),
    )
    .unwrap();
    assert_eq!(summary.lora.as_ref().map(|r| r.patched.len()), Some(21));
    let got = candle_core::safetensors::load(&out, &test_device()).unwrap();
    let expected = load("tiny_b/out_image_video.safetensors");
    assert_eq!(
        got["hidden"].dims(),
        &[1, summary.seq_len, summary.hidden_size]
    );
    assert_eq!(
        got["logits"].dims(),
        &[1, summary.seq_len, summary.vocab_size]
    );
    let h = got["hidden"].squeeze(0).unwrap();
    let l = got["logits"].squeeze(0).unwrap();
    assert!(max_abs_diff(&h, &expected["hidden_lora"]) <= TOL);
    assert!(max_abs_diff(&l, &expected["logits_lora"]) <= TOL);
}

#[test]
fn sharded_checkpoint_loads_like_the_single_file() {
    let src = fixtures().join("tiny_a/model");
    let tmp = tempfile::tempdir().unwrap();
    std::fs::copy(src.join("config.json"), tmp.path().join("config.json")).unwrap();
    let all = load("tiny_a/model/model.safetensors");
    let mut names: Vec<&String> = all.keys().collect();
    names.sort();
    let (first, second) = names.split_at(names.len() / 2);
    let mut weight_map = serde_json::Map::new();
    for (file, part) in [
        ("model-00001-of-00002.safetensors", first),
        ("model-00002-of-00002.safetensors", second),
    ] {
        let shard: HashMap<String, Tensor> = part
            .iter()
            .map(|n| ((*n).clone(), all[*n].clone()))
            .collect();
        candle_core::safetensors::save(&shard, tmp.path().join(file)).unwrap();
        for n in part {
            weight_map.insert((*n).clone(), serde_json::Value::String(file.into()));
        }
    }
    let index = serde_json::json!({"metadata": {}, "weight_map": weight_map});
    std::fs::write(
        tmp.path().join("model.safetensors.index.json"),
        index.to_string(),
    )
    .unwrap();
    let (sharded, _) = Qwen3VlModel::load(tmp.path(), None, DType::F32, &test_device()).unwrap();
    let (single, _) = Qwen3VlModel::load(&src, None, DType::F32, &test_device()).unwrap();
    let inputs = read_inputs(&fixtures().join("inputs_video.safetensors")).unwrap();
    let a = sharded.forward(&inputs).unwrap();
    let b = single.forward(&inputs).unwrap();
    assert_eq!(max_abs_diff(&a, &b), 0.0);
}

#[test]
fn reduced_precision_runs_close_to_f32() {
    let dir = fixtures().join("tiny_a/model");
    let inputs = read_inputs(&fixtures().join("inputs_image_video.safetensors")).unwrap();
    let expected = load("tiny_a/out_image_video.safetensors");
    for (dtype, tol) in [(DType::BF16, 0.25), (DType::F16, 0.03)] {
        let (model, _) = Qwen3VlModel::load(&dir, None, dtype, &test_device()).unwrap();
        let h = model
            .forward(&inputs)
            .unwrap()
            .squeeze(0)
            .unwrap()
            .to_dtype(DType::F32)
            .unwrap();
        let d = max_abs_diff(&h, &expected["hidden_base"]);
        println!("{dtype:?}: hidden max|diff| vs transformers f32 = {d:.3}");
        assert!(d <= tol, "{dtype:?} differs by {d}");
    }
}
