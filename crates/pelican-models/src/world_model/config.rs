//! Hyperparameters of the Pelican-Sim Video DiT (report Sec. 3.3) and its presets.

use serde::{Deserialize, Serialize};

use super::error::{Result, config_err};

/// Where the text cross-attention context comes from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum TextSource {
    /// A learned table of `tokens_per_task` tokens per task id (small models, fixed task set).
    TaskTable {
        num_tasks: usize,
        tokens_per_task: usize,
    },
    /// Precomputed text-encoder embeddings of width `input_dim`, projected to the cross-attention
    /// width by `Linear + GELU` (Cosmos' `crossattn_proj`).
    External { input_dim: usize },
}

/// Sparse MoE in every main DiT block (Sec. 3.3, eq:router, eq:moe, eq:moe_balance).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MoeConfig {
    pub num_shared: usize,
    pub num_routed: usize,
    pub top_k: usize,
    /// Hidden width of every expert FFN (not reported; assumption: `D`).
    pub expert_hidden: usize,
    /// `kappa_r`, the route scale.
    pub route_scale: f64,
    /// Step of the sign update of the selection bias.
    pub bias_update_rate: f64,
    /// `lambda_MoE` of eq:moe_balance (not reported; Megatron's default 1e-3).
    pub aux_loss_weight: f64,
    /// Iterations over which `s_r` ramps linearly 0 -> 1 (report: 2000).
    pub routed_ramp_steps: u64,
}

impl MoeConfig {
    /// The report's MoE: 1 shared + 8 routed experts, top-2, `kappa_r = 2.5`, with expert
    /// width `expert_hidden` and an `s_r` ramp over `ramp_steps` iterations.
    pub fn pelican(expert_hidden: usize, ramp_steps: u64) -> Self {
        Self {
            num_shared: 1,
            num_routed: 8,
            top_k: 2,
            expert_hidden,
            route_scale: 2.5,
            bias_update_rate: 1e-3,
            aux_loss_weight: 1e-3,
            routed_ramp_steps: ramp_steps,
        }
    }
}

/// Action-value pathway (eq:action_state_delta .. eq:action_film).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ActionConfig {
    /// Width of one unified action value (28, Sec. 3.2).
    pub action_dim: usize,
    /// `r_t`: deltas per chunk token, the tokenizer's temporal factor.
    pub temporal_factor: usize,
    /// Hidden width of the state and delta MLPs.
    pub mlp_hidden: usize,
    /// Residual blocks of the action encoder after the projector.
    pub residual_layers: usize,
    /// Hidden width of the per-odd-block residual adapter `I_2(SiLU(I_1(.)))`.
    pub adapter_hidden: usize,
    /// `eta`, the per-dimension delta scale (length `action_dim`); not reported, defaults to 1.
    pub delta_scale: Vec<f32>,
}

/// Action-video pathway through Context Blocks (eq:action_video_injection).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ContextConfig {
    /// One Context Block per even main block (report: 14 for 28 blocks).
    pub num_blocks: usize,
    /// Dense FFN hidden width of the Context Blocks.
    pub ffn_hidden: usize,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DitConfig {
    /// `C_z`, latent channels of the tokenizer.
    pub latent_channels: usize,
    /// Append Cosmos' all-zero padding-mask channel to the input.
    pub concat_padding_mask: bool,
    /// Spatial patch size (temporal patch is 1: one latent frame is one causal chunk).
    pub patch_spatial: usize,
    /// `D`.
    pub model_channels: usize,
    pub num_blocks: usize,
    pub num_heads: usize,
    /// AdaLN-LoRA rank.
    pub adaln_lora_dim: usize,
    /// Dense FFN hidden width (used when `moe` is `None`).
    pub mlp_hidden: usize,
    /// Width of the cross-attention context tokens.
    pub crossattn_dim: usize,
    pub text: TextSource,
    pub action: Option<ActionConfig>,
    pub context: Option<ContextConfig>,
    pub moe: Option<MoeConfig>,
    /// RoPE NTK extrapolation ratios (t, h, w).
    pub rope_extrapolation: [f64; 3],
    /// Multiplier applied to `sigma` before the sinusoidal embedding.
    pub timestep_scale: f64,
}

impl DitConfig {
    /// The report's size: the 2B Cosmos-Predict 2.5 net (28 blocks, width 2048, 16 heads,
    /// AdaLN-LoRA 256, patch 2) with both action pathways and 1 + 8 experts, top-2.
    pub fn report() -> Self {
        let d = 2048;
        Self {
            latent_channels: 16,
            concat_padding_mask: true,
            patch_spatial: 2,
            model_channels: d,
            num_blocks: 28,
            num_heads: 16,
            adaln_lora_dim: 256,
            mlp_hidden: 4 * d,
            crossattn_dim: 1024,
            text: TextSource::External { input_dim: 100_352 },
            action: Some(ActionConfig {
                action_dim: 28,
                temporal_factor: 4,
                mlp_hidden: d,
                residual_layers: 2,
                adapter_hidden: 256,
                delta_scale: vec![1.0; 28],
            }),
            context: Some(ContextConfig {
                num_blocks: 14,
                ffn_hidden: d,
            }),
            moe: Some(MoeConfig::pelican(d, 2000)),
            rope_extrapolation: [1.0, 3.0, 3.0],
            timestep_scale: 1.0,
        }
    }

    /// The CPU size (about 5M parameters): D = 128, 2 heads, 8 main blocks + 4 Context Blocks,
    /// patch 1, 1 + 8 experts of width 128, a learned task-token table.
    pub fn cpu_small() -> Self {
        let d = 128;
        Self {
            latent_channels: 16,
            concat_padding_mask: true,
            patch_spatial: 1,
            model_channels: d,
            num_blocks: 8,
            num_heads: 2,
            adaln_lora_dim: 64,
            mlp_hidden: 4 * d,
            crossattn_dim: d,
            text: TextSource::TaskTable {
                num_tasks: 16,
                tokens_per_task: 4,
            },
            action: Some(ActionConfig {
                action_dim: 28,
                temporal_factor: 4,
                mlp_hidden: d,
                residual_layers: 1,
                adapter_hidden: 64,
                delta_scale: vec![1.0; 28],
            }),
            context: Some(ContextConfig {
                num_blocks: 4,
                ffn_hidden: d,
            }),
            moe: Some(MoeConfig::pelican(d, 200)),
            rope_extrapolation: [1.0, 3.0, 3.0],
            timestep_scale: 1000.0,
        }
    }

    /// A very small configuration for unit tests (fast on one core): the CPU preset shrunk to
    /// D = 32, 4 blocks, 4 latent channels and 6-dim actions.
    pub fn tiny() -> Self {
        let mut c = Self::cpu_small();
        c.latent_channels = 4;
        c.model_channels = 32;
        c.num_blocks = 4;
        c.adaln_lora_dim = 8;
        c.mlp_hidden = 64;
        c.crossattn_dim = 16;
        c.text = TextSource::TaskTable {
            num_tasks: 3,
            tokens_per_task: 2,
        };
        if let Some(a) = c.action.as_mut() {
            a.action_dim = 6;
            a.mlp_hidden = 16;
            a.adapter_hidden = 8;
            a.delta_scale = vec![1.0; 6];
        }
        c.context = Some(ContextConfig {
            num_blocks: 2,
            ffn_hidden: 16,
        });
        if let Some(m) = c.moe.as_mut() {
            m.expert_hidden = 16;
            m.routed_ramp_steps = 10;
        }
        c
    }

    /// A preset by name: `report`, `cpu_small` or `tiny`.
    pub fn preset(name: &str) -> Result<Self> {
        match name {
            "report" => Ok(Self::report()),
            "cpu_small" => Ok(Self::cpu_small()),
            "tiny" => Ok(Self::tiny()),
            other => Err(config_err(
                "preset",
                format!("unknown preset `{other}` (report, cpu_small, tiny)"),
            )),
        }
    }

    pub fn head_dim(&self) -> usize {
        self.model_channels / self.num_heads.max(1)
    }

    /// Input channels of the patch embedding: latents + condition mask (+ padding mask).
    pub fn in_channels(&self) -> usize {
        self.latent_channels + 1 + usize::from(self.concat_padding_mask)
    }

    /// Check every field against its limits.
    pub fn validate(&self) -> Result<()> {
        let d = self.model_channels;
        if d == 0 || self.num_heads == 0 || !d.is_multiple_of(self.num_heads) {
            return Err(config_err(
                "model_channels",
                format!(
                    "{d} must be a positive multiple of num_heads = {}",
                    self.num_heads
                ),
            ));
        }
        let hd = self.head_dim();
        if !hd.is_multiple_of(2) || hd < 8 {
            return Err(config_err(
                "num_heads",
                format!("head dim {hd} must be even and >= 8"),
            ));
        }
        if hd / 6 * 2 == 0 || !(hd - 2 * (hd / 6 * 2)).is_multiple_of(2) {
            return Err(config_err(
                "num_heads",
                format!("head dim {hd} has no 3-D RoPE split"),
            ));
        }
        for (field, v) in [
            ("latent_channels", self.latent_channels),
            ("patch_spatial", self.patch_spatial),
            ("num_blocks", self.num_blocks),
            ("adaln_lora_dim", self.adaln_lora_dim),
            ("mlp_hidden", self.mlp_hidden),
            ("crossattn_dim", self.crossattn_dim),
        ] {
            if v == 0 {
                return Err(config_err(field, "must be > 0"));
            }
        }
        match &self.text {
            TextSource::TaskTable {
                num_tasks,
                tokens_per_task,
            } => {
                if *num_tasks == 0 || *tokens_per_task == 0 {
                    return Err(config_err("text", "task table needs >= 1 task and token"));
                }
            }
            TextSource::External { input_dim } => {
                if *input_dim == 0 {
                    return Err(config_err("text.input_dim", "must be > 0"));
                }
            }
        }
        if let Some(a) = &self.action {
            if a.action_dim == 0 || a.temporal_factor == 0 || a.mlp_hidden == 0 {
                return Err(config_err(
                    "action",
                    "action_dim, temporal_factor, mlp_hidden > 0",
                ));
            }
            if a.adapter_hidden == 0 {
                return Err(config_err("action.adapter_hidden", "must be > 0"));
            }
            if a.delta_scale.len() != a.action_dim {
                return Err(config_err(
                    "action.delta_scale",
                    format!(
                        "length {} != action_dim {}",
                        a.delta_scale.len(),
                        a.action_dim
                    ),
                ));
            }
        }
        if let Some(c) = &self.context {
            let max = self.num_blocks.div_ceil(2);
            if c.num_blocks == 0 || c.num_blocks > max {
                return Err(config_err(
                    "context.num_blocks",
                    format!(
                        "{} must be in 1..={max} (one per even main block)",
                        c.num_blocks
                    ),
                ));
            }
            if c.ffn_hidden == 0 {
                return Err(config_err("context.ffn_hidden", "must be > 0"));
            }
        }
        if let Some(m) = &self.moe {
            if m.num_routed == 0 || m.top_k == 0 || m.top_k > m.num_routed {
                return Err(config_err(
                    "moe.top_k",
                    format!("{} must be in 1..={}", m.top_k, m.num_routed),
                ));
            }
            if m.expert_hidden == 0 {
                return Err(config_err("moe.expert_hidden", "must be > 0"));
            }
            if m.route_scale.is_nan() || m.route_scale <= 0.0 {
                return Err(config_err("moe.route_scale", "must be > 0"));
            }
        }
        Ok(())
    }
}
