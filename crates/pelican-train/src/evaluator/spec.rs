//! The size of a from-scratch evaluator, its transformers `config.json`, the processor files
//! that go with it, and its random initialisation.
//!
//! The model is a Qwen3-VL in every respect the evaluator reads (vision tower with DeepStack,
//! text decoder with interleaved M-RoPE), only small enough to train on a 2-core CPU. The
//! tokenizer is the byte-level BPE of the parity fixtures (330 tokens with Qwen's special
//! tokens), embedded so that a fresh folder needs nothing from the source tree.
//!
//! Processor settings: the video processor's pixel budget is 16 frames of `frame_side` x
//! `frame_side` (`shortest_edge` = `longest_edge` = 16 * side^2), so every clip is resized to
//! that budget (aspect kept). With the default side 64, simulator frames pass unresized
//! (64 = 2 x 32 with patch 16 and merge 2): per temporal patch 4 x 4 patches -> 2 x 2 = 4
//! merged tokens, 32 visual tokens per 16-frame clip. Side 128 upsamples 64 x 64 frames to
//! 8 x 8 patches -> 16 tokens per temporal patch (128 per clip): finer cells at 4x the visual
//! tokens.

use std::collections::BTreeMap;
use std::path::Path;

use candle_core::{Device, Tensor};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use serde_json::json;

use super::error::{Result, config_err, io_err};
use pelican_models::evaluator::{EvaluatorConfig, EvaluatorError, Qwen3VlConfig};

/// `tokenizer.json` of the parity fixtures (byte-level BPE, Qwen special tokens).
pub const TOKENIZER_JSON: &str =
    include_str!("../../../pelican-models/tests/fixtures/evaluator/tiny_b/model/tokenizer.json");
/// `tokenizer_config.json` that goes with [`TOKENIZER_JSON`].
pub const TOKENIZER_CONFIG_JSON: &str = include_str!(
    "../../../pelican-models/tests/fixtures/evaluator/tiny_b/model/tokenizer_config.json"
);
/// The Qwen3-VL chat template of the fixtures.
pub const CHAT_TEMPLATE: &str = include_str!(
    "../../../pelican-models/tests/fixtures/evaluator/tiny_b/model/chat_template.jinja"
);

/// Patch side in pixels, temporal patch and spatial merge: Qwen3-VL's values.
pub const PATCH_SIZE: usize = 16;
pub const TEMPORAL_PATCH_SIZE: usize = 2;
pub const SPATIAL_MERGE_SIZE: usize = 2;

/// Size of a from-scratch Qwen3-VL evaluator. The default is the demo evaluator.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ModelSpec {
    pub text_hidden_size: usize,
    pub text_layers: usize,
    pub text_heads: usize,
    pub text_kv_heads: usize,
    pub text_head_dim: usize,
    pub text_intermediate_size: usize,
    /// (t, h, w) frequencies of the interleaved M-RoPE; sums to `text_head_dim / 2`.
    pub mrope_section: [usize; 3],
    pub vision_hidden_size: usize,
    pub vision_depth: usize,
    pub vision_heads: usize,
    pub vision_intermediate_size: usize,
    /// Vision blocks whose outputs are merged and added to the first text layers.
    pub deepstack_visual_indexes: Vec<usize>,
    /// Learned position table of the vision tower (a square; 16 = the 4 x 4 patch grid of a
    /// 64 x 64 frame).
    pub num_position_embeddings: usize,
    /// Standard deviation of the normal initialisation (transformers' `initializer_range`).
    /// 0.1, not the 0.02 of Qwen's configs: 0.02 is sized for widths of 1000 and more; at
    /// widths 64-128 it leaves the outputs nearly independent of the video. Measured on
    /// reference-world pick_place clips: from 0.02 every run (64 or 2,400 episodes, 200-500
    /// steps) stayed at the label prior; from 0.1 (about 1 / sqrt(width)) 600 steps on 2,400
    /// episodes reached validation AUROC 0.993 (`models/demo/logs/evaluator_full.log`).
    pub initializer_range: f64,
    /// Side every video frame is resized to (the video processor's pixel budget is 16 frames
    /// of `frame_side`^2 pixels; a multiple of 32 keeps square frames exact).
    pub frame_side: usize,
}

impl Default for ModelSpec {
    fn default() -> Self {
        Self {
            text_hidden_size: 128,
            text_layers: 4,
            text_heads: 4,
            text_kv_heads: 2,
            text_head_dim: 32,
            text_intermediate_size: 384,
            mrope_section: [6, 5, 5],
            vision_hidden_size: 64,
            vision_depth: 2,
            vision_heads: 4,
            vision_intermediate_size: 256,
            deepstack_visual_indexes: vec![0, 1],
            num_position_embeddings: 16,
            initializer_range: 0.1,
            frame_side: 64,
        }
    }
}

impl ModelSpec {
    /// A very small model for tests (one text layer pair, hidden 32).
    pub fn tiny() -> Self {
        Self {
            text_hidden_size: 32,
            text_layers: 2,
            text_heads: 2,
            text_kv_heads: 1,
            text_head_dim: 16,
            text_intermediate_size: 64,
            mrope_section: [4, 2, 2],
            vision_hidden_size: 32,
            vision_depth: 2,
            vision_heads: 2,
            vision_intermediate_size: 64,
            deepstack_visual_indexes: vec![0],
            num_position_embeddings: 16,
            initializer_range: 0.1,
            frame_side: 64,
        }
    }

    /// The transformers 5.x `config.json` of this size (the layout of the parity fixtures).
    pub fn hf_config(&self) -> Result<serde_json::Value> {
        let tok = tokenizer()?;
        let id = |t: &str| -> Result<u32> {
            tok.token_to_id(t).ok_or_else(|| {
                EvaluatorError::Tokenizer(format!("{t} is not in the embedded vocabulary")).into()
            })
        };
        let vocab = tok.get_vocab_size(true);
        let value = json!({
            "architectures": ["Qwen3VLForConditionalGeneration"],
            "dtype": "float32",
            "image_token_id": id("<|image_pad|>")?,
            "video_token_id": id("<|video_pad|>")?,
            "vision_start_token_id": id("<|vision_start|>")?,
            "vision_end_token_id": id("<|vision_end|>")?,
            "model_type": "qwen3_vl",
            "tie_word_embeddings": true,
            "transformers_version": "5.27.1",
            "text_config": {
                "attention_bias": false,
                "attention_dropout": 0.0,
                "bos_token_id": id("<|endoftext|>")?,
                "eos_token_id": id("<|im_end|>")?,
                "head_dim": self.text_head_dim,
                "hidden_act": "silu",
                "hidden_size": self.text_hidden_size,
                "initializer_range": self.initializer_range,
                "intermediate_size": self.text_intermediate_size,
                "max_position_embeddings": 4096,
                "model_type": "qwen3_vl_text",
                "num_attention_heads": self.text_heads,
                "num_hidden_layers": self.text_layers,
                "num_key_value_heads": self.text_kv_heads,
                "pad_token_id": null,
                "rms_norm_eps": 1e-6,
                "rope_parameters": {
                    "mrope_interleaved": true,
                    "mrope_section": self.mrope_section,
                    "rope_theta": 5_000_000.0,
                    "rope_type": "default"
                },
                "use_cache": true,
                "vocab_size": vocab
            },
            "vision_config": {
                "deepstack_visual_indexes": self.deepstack_visual_indexes,
                "depth": self.vision_depth,
                "hidden_act": "gelu_pytorch_tanh",
                "hidden_size": self.vision_hidden_size,
                "in_channels": 3,
                "initializer_range": self.initializer_range,
                "intermediate_size": self.vision_intermediate_size,
                "model_type": "qwen3_vl_vision",
                "num_heads": self.vision_heads,
                "num_position_embeddings": self.num_position_embeddings,
                "out_hidden_size": self.text_hidden_size,
                "patch_size": PATCH_SIZE,
                "rope_parameters": {"rope_theta": 10000.0, "rope_type": "axial"},
                "spatial_merge_size": SPATIAL_MERGE_SIZE,
                "temporal_patch_size": TEMPORAL_PATCH_SIZE
            }
        });
        Ok(value)
    }

    /// The parsed config (checked by the same parser that loads checkpoints).
    pub fn config(&self) -> Result<Qwen3VlConfig> {
        if !(self.initializer_range.is_finite() && self.initializer_range > 0.0) {
            return Err(config_err(
                "model.initializer_range",
                format!("{} must be positive", self.initializer_range),
            ));
        }
        if self.frame_side == 0 {
            return Err(config_err("model.frame_side", "must be positive"));
        }
        Ok(Qwen3VlConfig::from_json(&self.hf_config()?.to_string())?)
    }

    /// Writes `config.json`, the tokenizer, chat template and processor configs into `dir`.
    pub fn write_folder(&self, dir: &Path, evaluator: &EvaluatorConfig) -> Result<()> {
        std::fs::create_dir_all(dir).map_err(io_err(dir))?;
        let pretty = |v: &serde_json::Value| serde_json::to_string_pretty(v).unwrap_or_default();
        let image = pixel_config(
            "Qwen2VLImageProcessor",
            1024,
            4 * self.frame_side * self.frame_side,
        );
        // One pixel budget for both bounds: every clip is resized to 16 frames' worth of
        // frame_side^2 pixels (aspect kept), so the visual token count is fixed.
        let budget = 16 * self.frame_side * self.frame_side;
        let mut video = pixel_config("Qwen3VLVideoProcessor", budget, budget);
        if let Some(o) = video.as_object_mut() {
            for (k, v) in [
                ("cap_pixels_per_frame", json!(false)),
                ("do_sample_frames", json!(false)),
                ("fps", json!(evaluator.video_fps)),
                ("max_frames", json!(768)),
                ("max_video_tokens", json!(768)),
                ("min_frames", json!(4)),
                ("return_metadata", json!(false)),
            ] {
                o.insert(k.to_string(), v);
            }
        }
        let processor = json!({
            "image_processor": image,
            "processor_class": "Qwen3VLProcessor",
            "video_processor": video,
        });
        let generation = json!({
            "bos_token_id": 0,
            "eos_token_id": 2,
            "transformers_version": "5.27.1"
        });
        let evaluator_json = serde_json::to_string_pretty(evaluator).map_err(|e| {
            config_err(
                "evaluator.json",
                format!("cannot serialise the config: {e}"),
            )
        })?;
        let files: [(&str, String); 9] = [
            ("config.json", pretty(&self.hf_config()?)),
            ("tokenizer.json", TOKENIZER_JSON.to_string()),
            ("tokenizer_config.json", TOKENIZER_CONFIG_JSON.to_string()),
            ("chat_template.jinja", CHAT_TEMPLATE.to_string()),
            ("preprocessor_config.json", pretty(&image)),
            ("video_preprocessor_config.json", pretty(&video)),
            ("processor_config.json", pretty(&processor)),
            ("generation_config.json", pretty(&generation)),
            ("evaluator.json", evaluator_json),
        ];
        for (name, text) in files {
            let path = dir.join(name);
            std::fs::write(&path, text).map_err(io_err(&path))?;
        }
        Ok(())
    }
}

fn pixel_config(kind: &str, min_pixels: usize, max_pixels: usize) -> serde_json::Value {
    let key = if kind.contains("Video") {
        "video_processor_type"
    } else {
        "image_processor_type"
    };
    json!({
        "do_convert_rgb": true,
        "do_normalize": true,
        "do_rescale": true,
        "do_resize": true,
        "image_mean": [0.5, 0.5, 0.5],
        "image_std": [0.5, 0.5, 0.5],
        key: kind,
        "merge_size": SPATIAL_MERGE_SIZE,
        "patch_size": PATCH_SIZE,
        "resample": 3,
        "rescale_factor": 1.0 / 255.0,
        "size": {"longest_edge": max_pixels, "shortest_edge": min_pixels},
        "temporal_patch_size": TEMPORAL_PATCH_SIZE
    })
}

fn tokenizer() -> Result<tokenizers::Tokenizer> {
    tokenizers::Tokenizer::from_bytes(TOKENIZER_JSON.as_bytes())
        .map_err(|e| EvaluatorError::Tokenizer(format!("embedded tokenizer.json: {e}")).into())
}

/// How one parameter starts.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Init {
    /// Normal(0, initializer_range): linear and convolution weights, embeddings.
    Normal,
    /// 1: norm scales.
    Ones,
    /// 0: biases.
    Zeros,
}

/// Every parameter of a Qwen3-VL model with transformers' name, shape and initialisation
/// (transformers' `_init_weights`: linear / conv / embedding ~ N(0, initializer_range), norm
/// scales 1, biases 0). The LM head is absent: the embeddings are tied.
pub fn parameters(cfg: &Qwen3VlConfig) -> Vec<(String, Vec<usize>, Init)> {
    let mut out = Vec::new();
    let mut add = |name: String, shape: Vec<usize>, init: Init| out.push((name, shape, init));
    let v = &cfg.vision;
    let d = v.hidden_size;
    let p = "model.visual";
    add(
        format!("{p}.patch_embed.proj.weight"),
        vec![
            d,
            v.in_channels,
            v.temporal_patch_size,
            v.patch_size,
            v.patch_size,
        ],
        Init::Normal,
    );
    add(format!("{p}.patch_embed.proj.bias"), vec![d], Init::Zeros);
    add(
        format!("{p}.pos_embed.weight"),
        vec![v.num_position_embeddings, d],
        Init::Normal,
    );
    let linear = |add: &mut dyn FnMut(String, Vec<usize>, Init),
                  name: String,
                  inp: usize,
                  outp: usize,
                  bias: bool| {
        add(format!("{name}.weight"), vec![outp, inp], Init::Normal);
        if bias {
            add(format!("{name}.bias"), vec![outp], Init::Zeros);
        }
    };
    let norm = |add: &mut dyn FnMut(String, Vec<usize>, Init), name: String, dim: usize, bias| {
        add(format!("{name}.weight"), vec![dim], Init::Ones);
        if bias {
            add(format!("{name}.bias"), vec![dim], Init::Zeros);
        }
    };
    for i in 0..v.depth {
        let b = format!("{p}.blocks.{i}");
        norm(&mut add, format!("{b}.norm1"), d, true);
        norm(&mut add, format!("{b}.norm2"), d, true);
        linear(&mut add, format!("{b}.attn.qkv"), d, 3 * d, true);
        linear(&mut add, format!("{b}.attn.proj"), d, d, true);
        linear(
            &mut add,
            format!("{b}.mlp.linear_fc1"),
            d,
            v.intermediate_size,
            true,
        );
        linear(
            &mut add,
            format!("{b}.mlp.linear_fc2"),
            v.intermediate_size,
            d,
            true,
        );
    }
    let merged = d * v.spatial_merge_size * v.spatial_merge_size;
    let merger = |add: &mut dyn FnMut(String, Vec<usize>, Init), m: String, norm_dim| {
        norm(add, format!("{m}.norm"), norm_dim, true);
        linear(add, format!("{m}.linear_fc1"), merged, merged, true);
        linear(
            add,
            format!("{m}.linear_fc2"),
            merged,
            v.out_hidden_size,
            true,
        );
    };
    merger(&mut add, format!("{p}.merger"), d);
    for j in 0..v.deepstack_visual_indexes.len() {
        merger(&mut add, format!("{p}.deepstack_merger_list.{j}"), merged);
    }
    let t = &cfg.text;
    let p = "model.language_model";
    let h = t.hidden_size;
    add(
        format!("{p}.embed_tokens.weight"),
        vec![t.vocab_size, h],
        Init::Normal,
    );
    for i in 0..t.num_hidden_layers {
        let l = format!("{p}.layers.{i}");
        let qd = t.num_attention_heads * t.head_dim;
        let kvd = t.num_key_value_heads * t.head_dim;
        let bias = t.attention_bias;
        norm(&mut add, format!("{l}.input_layernorm"), h, false);
        norm(&mut add, format!("{l}.post_attention_layernorm"), h, false);
        linear(&mut add, format!("{l}.self_attn.q_proj"), h, qd, bias);
        linear(&mut add, format!("{l}.self_attn.k_proj"), h, kvd, bias);
        linear(&mut add, format!("{l}.self_attn.v_proj"), h, kvd, bias);
        linear(&mut add, format!("{l}.self_attn.o_proj"), qd, h, bias);
        norm(&mut add, format!("{l}.self_attn.q_norm"), t.head_dim, false);
        norm(&mut add, format!("{l}.self_attn.k_norm"), t.head_dim, false);
        linear(
            &mut add,
            format!("{l}.mlp.gate_proj"),
            h,
            t.intermediate_size,
            false,
        );
        linear(
            &mut add,
            format!("{l}.mlp.up_proj"),
            h,
            t.intermediate_size,
            false,
        );
        linear(
            &mut add,
            format!("{l}.mlp.down_proj"),
            t.intermediate_size,
            h,
            false,
        );
    }
    norm(&mut add, format!("{p}.norm"), h, false);
    out
}

/// A deterministic stream per (seed, name): the same parameter gets the same values whatever
/// else the model holds.
pub(crate) fn named_rng(seed: u64, name: &str) -> ChaCha8Rng {
    // FNV-1a of the name, mixed with the seed.
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in name.bytes() {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    ChaCha8Rng::seed_from_u64(seed ^ h.rotate_left(17))
}

/// `n` draws of N(0, std) (Box-Muller on the stream).
pub(crate) fn normal(rng: &mut ChaCha8Rng, n: usize, std: f64) -> Vec<f32> {
    let mut out = Vec::with_capacity(n + 1);
    while out.len() < n {
        let u1: f64 = rng.random::<f64>().max(f64::MIN_POSITIVE);
        let u2: f64 = rng.random::<f64>();
        let r = (-2.0 * u1.ln()).sqrt() * std;
        let a = std::f64::consts::TAU * u2;
        out.push((r * a.cos()) as f32);
        out.push((r * a.sin()) as f32);
    }
    out.truncate(n);
    out
}

/// Random weights of a fresh model, by transformers name (seeded, so reproducible).
pub fn init_weights(
    cfg: &Qwen3VlConfig,
    std: f64,
    seed: u64,
    device: &Device,
) -> Result<BTreeMap<String, Tensor>> {
    let mut out = BTreeMap::new();
    for (name, shape, init) in parameters(cfg) {
        let n: usize = shape.iter().product();
        let values = match init {
            Init::Normal => normal(&mut named_rng(seed, &name), n, std),
            Init::Ones => vec![1.0; n],
            Init::Zeros => vec![0.0; n],
        };
        out.insert(name, Tensor::from_vec(values, shape, device)?);
    }
    Ok(out)
}
