//! Measures candle-transformers 0.11.1's Qwen3 / Qwen3-VL against the transformers 5.27
//! fixtures of pelican-models (tiny random models, tools/fixtures/evaluator), the finding behind
//! docs/ARCHITECTURE.md "Why the project's own Qwen3-VL code stands". Run it from this folder:
//! `cargo run --release` (its own workspace, not built by the project's CI).
use anyhow::Result;
use candle_core::{DType, Device, IndexOp, Tensor, D};
use candle_nn::VarBuilder;
use candle_transformers::models::{qwen3, qwen3_vl};
use std::path::Path;

fn max_abs(a: &Tensor, b: &Tensor) -> Result<f32> {
    Ok((a - b)?.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()?)
}

fn main() -> Result<()> {
    let fx = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../crates/pelican-models/tests/fixtures/evaluator");
    let fx = fx.as_path();
    let dev = Device::Cpu;
    for model in ["tiny_a", "tiny_b"] {
        let dir = fx.join(model).join("model");
        let raw: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.join("config.json"))?)?;
        let mut text = raw["text_config"].clone();
        let theta = text["rope_parameters"]["rope_theta"].clone();
        text["rope_theta"] = theta;
        text["tie_word_embeddings"] = raw["tie_word_embeddings"].clone();
        text["sliding_window"] = serde_json::Value::Null;
        let mut cfg_json = raw.clone();
        cfg_json["text_config"] = text.clone();
        let weights = dir.join("model.safetensors");
        // 1. The text-only Qwen3 decoder (qwen3::Model), on the text-only case, all positions.
        let mut q3 = text.clone();
        q3["attention_bias"] = serde_json::json!(false);
        q3["max_window_layers"] = q3["num_hidden_layers"].clone();
        q3["use_sliding_window"] = serde_json::json!(false);
        let q3cfg: qwen3::Config = serde_json::from_value(q3)?;
        let vb = unsafe { VarBuilder::from_mmaped_safetensors(&[&weights], DType::F32, &dev)? };
        let vb = vb.rename_f(|n: &str| n.replacen("model.", "model.language_model.", 1));
        let mut q3m = qwen3::Model::new(&q3cfg, vb)?;
        for case in ["text", "image", "video", "image_video"] {
            let inputs = candle_core::safetensors::load(fx.join(format!("inputs_{case}.safetensors")), &dev)?;
            let out = candle_core::safetensors::load(fx.join(model).join(format!("out_{case}.safetensors")), &dev)?;
            let ids = inputs["input_ids"].to_dtype(DType::U32)?;
            if case == "text" {
                let h = q3m.forward(&ids, 0)?.squeeze(0)?;
                println!("{model} qwen3::Model (text decoder only) {case}: hidden max|diff| over all positions = {:.3e}", max_abs(&h, &out["hidden_base"])?);
            }
            // 2. The whole qwen3_vl::Qwen3VLModel: logits of the last position only (its API).
            let cfg: qwen3_vl::Config = serde_json::from_value(cfg_json.clone())?;
            let vb = unsafe { VarBuilder::from_mmaped_safetensors(&[&weights], DType::F32, &dev)? };
            let m = match qwen3_vl::Qwen3VLModel::new(&cfg, vb) {
                Ok(m) => m,
                Err(e) => {
                    println!("{model} qwen3_vl::Qwen3VLModel: loading fails: {e}");
                    break;
                }
            };
            let idv: Vec<u32> = ids.squeeze(0)?.to_vec1()?;
            let spans = |tok: u32| {
                let mut v = Vec::new();
                let mut i = 0;
                while i < idv.len() {
                    if idv[i] == tok {
                        let s = i;
                        while i < idv.len() && idv[i] == tok { i += 1; }
                        v.push((s, i));
                    } else { i += 1; }
                }
                vec![v]
            };
            let get = |k: &str| inputs.get(k).cloned();
            let grid = |k: &str| -> Result<Option<Tensor>> { Ok(match inputs.get(k) { Some(t) => Some(t.to_dtype(DType::U32)?), None => None }) };
            let logits = match m.forward(
                &ids,
                get("pixel_values"),
                get("pixel_values_videos"),
                grid("image_grid_thw")?,
                grid("video_grid_thw")?,
                vec![idv.len()],
                spans(cfg.image_token_id),
                spans(cfg.video_token_id),
                &[0],
            ) { Ok(l) => l, Err(e) => { println!("{model} qwen3_vl::Qwen3VLModel {case}: forward fails: {e}"); continue; } };
            let expected = out["logits_base"].i(idv.len() - 1)?;
            let logits = logits.squeeze(0)?;
            let d = max_abs(&logits, &expected)?;
            let scale = expected.abs()?.max(D::Minus1)?.to_scalar::<f32>()?;
            let argmax_ct = logits.argmax(D::Minus1)?.to_scalar::<u32>()?;
            let argmax_tf = expected.argmax(D::Minus1)?.to_scalar::<u32>()?;
            println!("{model} qwen3_vl::Qwen3VLModel {case}: last-position logits max|diff| = {d:.3e} (max|logit| {scale:.2}, argmax {argmax_ct} vs {argmax_tf})");
        }
    }
    Ok(())
}
