//! Qwen3-VL `config.json`, read as transformers writes it.
//!
//! Two layouts exist in the wild and both are accepted:
//! - transformers 4.57 (the hub's Qwen3-VL checkpoints): flat `rope_theta` and
//!   `rope_scaling.mrope_section` inside `text_config`, `tie_word_embeddings` inside `text_config`;
//! - transformers 5.x: `rope_parameters { rope_theta, mrope_section, .. }` nested inside
//!   `text_config` and `tie_word_embeddings` at the top level.

use std::path::Path;

use serde::Deserialize;

use super::error::{EvaluatorError, read_text};

/// Vision tower hyper-parameters (`vision_config`).
#[derive(Debug, Clone, PartialEq)]
pub struct VisionConfig {
    pub depth: usize,
    pub hidden_size: usize,
    pub hidden_act: String,
    pub intermediate_size: usize,
    pub num_heads: usize,
    pub in_channels: usize,
    pub patch_size: usize,
    pub spatial_merge_size: usize,
    pub temporal_patch_size: usize,
    pub out_hidden_size: usize,
    pub num_position_embeddings: usize,
    pub deepstack_visual_indexes: Vec<usize>,
    /// Base of the 2-D rotary embedding (`rope_parameters.rope_theta`, 10000 by default).
    pub rope_theta: f64,
}

/// Text decoder hyper-parameters (`text_config`).
#[derive(Debug, Clone, PartialEq)]
pub struct TextConfig {
    pub vocab_size: usize,
    pub hidden_size: usize,
    pub intermediate_size: usize,
    pub num_hidden_layers: usize,
    pub num_attention_heads: usize,
    pub num_key_value_heads: usize,
    pub head_dim: usize,
    pub hidden_act: String,
    pub rms_norm_eps: f64,
    pub rope_theta: f64,
    pub mrope_section: [usize; 3],
    pub attention_bias: bool,
}

/// The whole model configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct Qwen3VlConfig {
    pub text: TextConfig,
    pub vision: VisionConfig,
    pub image_token_id: u32,
    pub video_token_id: u32,
    pub vision_start_token_id: u32,
    pub vision_end_token_id: u32,
    pub tie_word_embeddings: bool,
}

#[derive(Deserialize)]
struct RawRope {
    rope_theta: Option<f64>,
    mrope_section: Option<Vec<usize>>,
    rope_type: Option<String>,
    #[serde(rename = "type")]
    type_: Option<String>,
}

#[derive(Deserialize)]
struct RawText {
    vocab_size: usize,
    hidden_size: usize,
    intermediate_size: usize,
    num_hidden_layers: usize,
    num_attention_heads: usize,
    num_key_value_heads: Option<usize>,
    head_dim: Option<usize>,
    #[serde(default = "default_silu")]
    hidden_act: String,
    #[serde(default = "default_rms_eps")]
    rms_norm_eps: f64,
    rope_theta: Option<f64>,
    rope_scaling: Option<RawRope>,
    rope_parameters: Option<RawRope>,
    #[serde(default)]
    attention_bias: bool,
    tie_word_embeddings: Option<bool>,
}

#[derive(Deserialize)]
struct RawVision {
    depth: usize,
    hidden_size: usize,
    #[serde(default = "default_gelu_tanh")]
    hidden_act: String,
    intermediate_size: usize,
    num_heads: usize,
    #[serde(alias = "in_chans")]
    in_channels: Option<usize>,
    patch_size: usize,
    spatial_merge_size: usize,
    temporal_patch_size: usize,
    out_hidden_size: usize,
    num_position_embeddings: usize,
    #[serde(default)]
    deepstack_visual_indexes: Vec<usize>,
    rope_parameters: Option<RawRope>,
}

#[derive(Deserialize)]
struct RawConfig {
    text_config: RawText,
    vision_config: RawVision,
    image_token_id: u32,
    video_token_id: u32,
    vision_start_token_id: u32,
    vision_end_token_id: u32,
    tie_word_embeddings: Option<bool>,
}

fn default_silu() -> String {
    "silu".to_string()
}
fn default_gelu_tanh() -> String {
    "gelu_pytorch_tanh".to_string()
}
fn default_rms_eps() -> f64 {
    1e-6
}

fn invalid(field: &str, reason: impl Into<String>) -> EvaluatorError {
    EvaluatorError::Config {
        field: field.to_string(),
        reason: reason.into(),
    }
}

impl Qwen3VlConfig {
    /// Reads `dir/config.json`.
    pub fn from_dir(dir: &Path) -> Result<Self, EvaluatorError> {
        let path = dir.join("config.json");
        let text = read_text(&path)?;
        Self::from_json(&text)
    }

    /// Parses the text of a `config.json` in either supported layout and checks it.
    pub fn from_json(text: &str) -> Result<Self, EvaluatorError> {
        let raw: RawConfig =
            serde_json::from_str(text).map_err(|e| invalid("config.json", e.to_string()))?;
        let t = raw.text_config;
        let rope = t.rope_parameters.as_ref().or(t.rope_scaling.as_ref());
        if let Some(kind) = rope.and_then(|r| r.rope_type.clone().or(r.type_.clone()))
            && kind != "default"
            && kind != "mrope"
        {
            return Err(invalid(
                "text_config.rope_parameters.rope_type",
                format!("only the default (M-)RoPE is supported, got {kind:?}"),
            ));
        }
        let rope_theta = t
            .rope_parameters
            .as_ref()
            .and_then(|r| r.rope_theta)
            .or(t.rope_theta)
            .ok_or_else(|| invalid("text_config.rope_theta", "missing"))?;
        let section = rope
            .and_then(|r| r.mrope_section.clone())
            .ok_or_else(|| invalid("text_config.rope_parameters.mrope_section", "missing"))?;
        let head_dim = t.head_dim.unwrap_or(t.hidden_size / t.num_attention_heads);
        if section.len() != 3 {
            return Err(invalid(
                "text_config.rope_parameters.mrope_section",
                format!("needs 3 entries (t, h, w), got {}", section.len()),
            ));
        }
        let mrope_section = [section[0], section[1], section[2]];
        if mrope_section.iter().sum::<usize>() * 2 != head_dim {
            return Err(invalid(
                "text_config.rope_parameters.mrope_section",
                format!(
                    "sums to {}, must be head_dim / 2 = {}",
                    section.iter().sum::<usize>(),
                    head_dim / 2
                ),
            ));
        }
        let num_key_value_heads = t.num_key_value_heads.unwrap_or(t.num_attention_heads);
        if num_key_value_heads == 0 || !t.num_attention_heads.is_multiple_of(num_key_value_heads) {
            return Err(invalid(
                "text_config.num_key_value_heads",
                format!(
                    "{num_key_value_heads} must divide num_attention_heads = {}",
                    t.num_attention_heads
                ),
            ));
        }
        if t.hidden_act != "silu" {
            return Err(invalid(
                "text_config.hidden_act",
                format!("only silu is supported, got {:?}", t.hidden_act),
            ));
        }
        let tie_word_embeddings = raw
            .tie_word_embeddings
            .or(t.tie_word_embeddings)
            .unwrap_or(false);
        let text = TextConfig {
            vocab_size: t.vocab_size,
            hidden_size: t.hidden_size,
            intermediate_size: t.intermediate_size,
            num_hidden_layers: t.num_hidden_layers,
            num_attention_heads: t.num_attention_heads,
            num_key_value_heads,
            head_dim,
            hidden_act: t.hidden_act,
            rms_norm_eps: t.rms_norm_eps,
            rope_theta,
            mrope_section,
            attention_bias: t.attention_bias,
        };
        let v = raw.vision_config;
        let vision = VisionConfig {
            depth: v.depth,
            hidden_size: v.hidden_size,
            hidden_act: v.hidden_act,
            intermediate_size: v.intermediate_size,
            num_heads: v.num_heads,
            in_channels: v.in_channels.unwrap_or(3),
            patch_size: v.patch_size,
            spatial_merge_size: v.spatial_merge_size,
            temporal_patch_size: v.temporal_patch_size,
            out_hidden_size: v.out_hidden_size,
            num_position_embeddings: v.num_position_embeddings,
            deepstack_visual_indexes: v.deepstack_visual_indexes,
            rope_theta: v
                .rope_parameters
                .and_then(|r| r.rope_theta)
                .unwrap_or(10000.0),
        };
        vision.check(&text)?;
        Ok(Self {
            text,
            vision,
            image_token_id: raw.image_token_id,
            video_token_id: raw.video_token_id,
            vision_start_token_id: raw.vision_start_token_id,
            vision_end_token_id: raw.vision_end_token_id,
            tie_word_embeddings,
        })
    }
}

impl VisionConfig {
    fn check(&self, text: &TextConfig) -> Result<(), EvaluatorError> {
        if self.num_heads == 0 || !self.hidden_size.is_multiple_of(self.num_heads) {
            return Err(invalid(
                "vision_config.num_heads",
                format!(
                    "{} must divide hidden_size = {}",
                    self.num_heads, self.hidden_size
                ),
            ));
        }
        if !(self.hidden_size / self.num_heads).is_multiple_of(4) {
            return Err(invalid(
                "vision_config.num_heads",
                "the vision head dim must be a multiple of 4 for its 2-D rotary embedding",
            ));
        }
        let side = (self.num_position_embeddings as f64).sqrt() as usize;
        if side * side != self.num_position_embeddings || side < 2 {
            return Err(invalid(
                "vision_config.num_position_embeddings",
                format!(
                    "{} must be a square of at least 4",
                    self.num_position_embeddings
                ),
            ));
        }
        if self.out_hidden_size != text.hidden_size {
            return Err(invalid(
                "vision_config.out_hidden_size",
                format!(
                    "{} must equal text_config.hidden_size = {}",
                    self.out_hidden_size, text.hidden_size
                ),
            ));
        }
        if let Some(&bad) = self
            .deepstack_visual_indexes
            .iter()
            .find(|&&i| i >= self.depth)
        {
            return Err(invalid(
                "vision_config.deepstack_visual_indexes",
                format!("index {bad} is not below depth = {}", self.depth),
            ));
        }
        if self.deepstack_visual_indexes.len() > text.num_hidden_layers {
            return Err(invalid(
                "vision_config.deepstack_visual_indexes",
                format!(
                    "{} DeepStack levels exceed the {} text layers",
                    self.deepstack_visual_indexes.len(),
                    text.num_hidden_layers
                ),
            ));
        }
        if !matches!(
            self.hidden_act.as_str(),
            "gelu_pytorch_tanh" | "gelu" | "silu"
        ) {
            return Err(invalid(
                "vision_config.hidden_act",
                format!("unsupported {:?}", self.hidden_act),
            ));
        }
        Ok(())
    }

    /// Length of one flattened patch: channels x temporal patch x patch x patch.
    pub fn patch_dim(&self) -> usize {
        self.in_channels * self.temporal_patch_size * self.patch_size * self.patch_size
    }
}
