//! Qwen3-VL text decoder: GQA attention with q/k RMSNorm, interleaved multimodal RoPE driven by
//! 3-D (temporal, height, width) position ids, SwiGLU MLP, DeepStack injection of visual features
//! after the first layers, causal mask, final RMSNorm. Follows transformers'
//! `Qwen3VLTextModel`; the whole prompt is processed at once (no KV cache: the evaluator scores a
//! prompt, it does not generate).

use candle_core::{DType, Device, Tensor};

use super::config::TextConfig;
use super::error::EvaluatorError;
use super::layers::{Linear, RmsNorm, Weights, attention, rope};

#[derive(Debug)]
struct DecoderLayer {
    input_norm: RmsNorm,
    post_attn_norm: RmsNorm,
    q_proj: Linear,
    k_proj: Linear,
    v_proj: Linear,
    o_proj: Linear,
    q_norm: RmsNorm,
    k_norm: RmsNorm,
    gate_proj: Linear,
    up_proj: Linear,
    down_proj: Linear,
    num_heads: usize,
    num_kv_heads: usize,
    head_dim: usize,
}

impl DecoderLayer {
    fn load(w: &Weights, prefix: &str, cfg: &TextConfig) -> Result<Self, EvaluatorError> {
        let d = cfg.hidden_size;
        let hd = cfg.head_dim;
        let qd = cfg.num_attention_heads * hd;
        let kvd = cfg.num_key_value_heads * hd;
        let b = cfg.attention_bias;
        let eps = cfg.rms_norm_eps;
        let i = cfg.intermediate_size;
        Ok(Self {
            input_norm: RmsNorm::load(w, &format!("{prefix}.input_layernorm"), d, eps)?,
            post_attn_norm: RmsNorm::load(
                w,
                &format!("{prefix}.post_attention_layernorm"),
                d,
                eps,
            )?,
            q_proj: Linear::load(w, &format!("{prefix}.self_attn.q_proj"), d, qd, b)?,
            k_proj: Linear::load(w, &format!("{prefix}.self_attn.k_proj"), d, kvd, b)?,
            v_proj: Linear::load(w, &format!("{prefix}.self_attn.v_proj"), d, kvd, b)?,
            o_proj: Linear::load(w, &format!("{prefix}.self_attn.o_proj"), qd, d, b)?,
            q_norm: RmsNorm::load(w, &format!("{prefix}.self_attn.q_norm"), hd, eps)?,
            k_norm: RmsNorm::load(w, &format!("{prefix}.self_attn.k_norm"), hd, eps)?,
            gate_proj: Linear::load(w, &format!("{prefix}.mlp.gate_proj"), d, i, false)?,
            up_proj: Linear::load(w, &format!("{prefix}.mlp.up_proj"), d, i, false)?,
            down_proj: Linear::load(w, &format!("{prefix}.mlp.down_proj"), i, d, false)?,
            num_heads: cfg.num_attention_heads,
            num_kv_heads: cfg.num_key_value_heads,
            head_dim: hd,
        })
    }

    /// One layer. `past` holds the (batch-1) keys / values of a shared prefix that every row
    /// attends to; the layer's own keys / values (before GQA repetition) are returned so that a
    /// prefix pass can hand them to the suffix pass.
    fn forward(
        &self,
        x: &Tensor,
        rope: &Rope,
        mask: &Tensor,
        past: Option<&(Tensor, Tensor)>,
    ) -> candle_core::Result<(Tensor, (Tensor, Tensor))> {
        let (b, s, _) = x.dims3()?;
        let h = self.input_norm.forward(x)?;
        let heads =
            |proj: &Linear, norm: Option<&RmsNorm>, n: usize| -> candle_core::Result<Tensor> {
                let t = proj.forward(&h)?.reshape((b, s, n, self.head_dim))?;
                let t = match norm {
                    Some(norm) => norm.forward(&t)?,
                    None => t,
                };
                t.transpose(1, 2)?.contiguous()
            };
        let q = rope.apply(&heads(&self.q_proj, Some(&self.q_norm), self.num_heads)?)?;
        let k_own = rope.apply(&heads(&self.k_proj, Some(&self.k_norm), self.num_kv_heads)?)?;
        let v_own = heads(&self.v_proj, None, self.num_kv_heads)?;
        let (k, v) = match past {
            Some((pk, pv)) => {
                let (_, kv, p, hd) = pk.dims4()?;
                let pk = pk.broadcast_as((b, kv, p, hd))?.contiguous()?;
                let pv = pv.broadcast_as((b, kv, p, hd))?.contiguous()?;
                (
                    Tensor::cat(&[&pk, &k_own], 2)?,
                    Tensor::cat(&[&pv, &v_own], 2)?,
                )
            }
            None => (k_own.clone(), v_own.clone()),
        };
        let rep = self.num_heads / self.num_kv_heads;
        let (k, v) = if rep == 1 {
            (k, v)
        } else {
            (repeat_kv(&k, rep)?, repeat_kv(&v, rep)?)
        };
        let attn = attention(&q, &k, &v, Some(mask))?;
        let attn = attn
            .transpose(1, 2)?
            .reshape((b, s, self.num_heads * self.head_dim))?;
        let x = (x + self.o_proj.forward(&attn)?)?;
        let h = self.post_attn_norm.forward(&x)?;
        let mlp = (self.gate_proj.forward(&h)?.silu()? * self.up_proj.forward(&h)?)?;
        Ok(((x + self.down_proj.forward(&mlp)?)?, (k_own, v_own)))
    }
}

fn repeat_kv(x: &Tensor, rep: usize) -> candle_core::Result<Tensor> {
    let (b, kv, s, hd) = x.dims4()?;
    x.unsqueeze(2)?
        .broadcast_as((b, kv, rep, s, hd))?
        .reshape((b, kv * rep, s, hd))
}

/// Per-row cos / sin tables of the interleaved M-RoPE, shape (batch, seq, head_dim / 2).
#[derive(Debug)]
pub struct Rope {
    cos: Tensor,
    sin: Tensor,
}

impl Rope {
    /// Builds the tables from 3-D position ids (`positions[row][axis][token]`, axis = t, h, w).
    ///
    /// Frequency `j` takes its angle from the height axis when `j % 3 == 1` and
    /// `j < 3 * section[1]`, from the width axis when `j % 3 == 2` and `j < 3 * section[2]`, and
    /// from the temporal axis otherwise (transformers' `recomposition_frequencies`).
    pub fn new(
        cfg: &TextConfig,
        positions: &[[Vec<i64>; 3]],
        dtype: DType,
        device: &Device,
    ) -> candle_core::Result<Self> {
        let half = cfg.head_dim / 2;
        let inv_freq: Vec<f32> = (0..half)
            .map(|i| 1.0 / (cfg.rope_theta as f32).powf((2 * i) as f32 / cfg.head_dim as f32))
            .collect();
        let axis_of = |j: usize| -> usize {
            if j % 3 == 1 && j < 3 * cfg.mrope_section[1] {
                1
            } else if j % 3 == 2 && j < 3 * cfg.mrope_section[2] {
                2
            } else {
                0
            }
        };
        let b = positions.len();
        let s = positions.first().map_or(0, |p| p[0].len());
        let mut cos = Vec::with_capacity(b * s * half);
        let mut sin = Vec::with_capacity(b * s * half);
        let axes: Vec<usize> = (0..half).map(axis_of).collect();
        for row in positions {
            for ((&pt, &ph), &pw) in row[0].iter().zip(&row[1]).zip(&row[2]) {
                let p = [pt, ph, pw];
                for (&axis, f) in axes.iter().zip(&inv_freq) {
                    let angle = p[axis] as f32 * f;
                    cos.push(angle.cos());
                    sin.push(angle.sin());
                }
            }
        }
        let cos = Tensor::from_vec(cos, (b, s, half), device)?.to_dtype(dtype)?;
        let sin = Tensor::from_vec(sin, (b, s, half), device)?.to_dtype(dtype)?;
        Ok(Self { cos, sin })
    }

    /// Rotates (batch, heads, seq, head_dim) queries or keys (rotate-half convention).
    fn apply(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        rope(x, &self.cos, &self.sin)
    }
}

/// Visual features to add to the hidden states after the first text layers (DeepStack).
#[derive(Debug)]
pub struct DeepStackInjection {
    /// Flat (row * seq + token) indices of the visual placeholder tokens.
    pub positions: Tensor,
    /// One (visual tokens, hidden) tensor per level, in placeholder order.
    pub levels: Vec<Tensor>,
}

/// Keys and values of a shared text prefix, per layer, shape (1, kv_heads, prefix, head_dim).
#[derive(Debug, Clone)]
pub struct PrefixCache {
    kv: Vec<(Tensor, Tensor)>,
}

/// The text decoder with its embedding table and LM head.
#[derive(Debug)]
pub struct TextDecoder {
    cfg: TextConfig,
    embed_tokens: Tensor,
    layers: Vec<DecoderLayer>,
    norm: RmsNorm,
    lm_head: Linear,
}

impl TextDecoder {
    /// Loads weights under `model.language_model.` (and `lm_head.` unless the embeddings are tied).
    pub fn load(
        w: &Weights,
        cfg: &TextConfig,
        tie_word_embeddings: bool,
    ) -> Result<Self, EvaluatorError> {
        let p = "model.language_model";
        let embed_tokens = w.get(
            &format!("{p}.embed_tokens.weight"),
            &[cfg.vocab_size, cfg.hidden_size],
        )?;
        let layers = (0..cfg.num_hidden_layers)
            .map(|i| DecoderLayer::load(w, &format!("{p}.layers.{i}"), cfg))
            .collect::<Result<Vec<_>, _>>()?;
        let norm = RmsNorm::load(w, &format!("{p}.norm"), cfg.hidden_size, cfg.rms_norm_eps)?;
        let lm_head = if tie_word_embeddings && !w.contains("lm_head.weight") {
            Linear::from_weight(embed_tokens.clone(), None)?
        } else {
            Linear::load(w, "lm_head", cfg.hidden_size, cfg.vocab_size, false)?
        };
        Ok(Self {
            cfg: cfg.clone(),
            embed_tokens,
            layers,
            norm,
            lm_head,
        })
    }

    pub fn config(&self) -> &TextConfig {
        &self.cfg
    }

    /// Token embeddings of flat ids, shape (ids, hidden).
    pub fn embed(&self, ids: &Tensor) -> candle_core::Result<Tensor> {
        self.embed_tokens.index_select(ids, 0)
    }

    /// Runs all layers on `embeds` (batch, seq, hidden) and returns the final-norm hidden states.
    pub fn forward(
        &self,
        embeds: &Tensor,
        rope: &Rope,
        deepstack: Option<&DeepStackInjection>,
    ) -> candle_core::Result<Tensor> {
        Ok(self.run(embeds, rope, deepstack, None)?.0)
    }

    /// Runs a text-only prefix (batch 1) and keeps every layer's keys / values.
    pub fn forward_prefix(&self, embeds: &Tensor, rope: &Rope) -> candle_core::Result<PrefixCache> {
        let (_, kv) = self.run(embeds, rope, None, None)?;
        Ok(PrefixCache { kv })
    }

    /// Runs suffix rows that all continue `prefix`; returns their final-norm hidden states.
    pub fn forward_suffix(
        &self,
        embeds: &Tensor,
        rope: &Rope,
        deepstack: Option<&DeepStackInjection>,
        prefix: &PrefixCache,
    ) -> candle_core::Result<Tensor> {
        Ok(self.run(embeds, rope, deepstack, Some(prefix))?.0)
    }

    fn run(
        &self,
        embeds: &Tensor,
        rope: &Rope,
        deepstack: Option<&DeepStackInjection>,
        prefix: Option<&PrefixCache>,
    ) -> candle_core::Result<(Tensor, Vec<(Tensor, Tensor)>)> {
        let (b, s, d) = embeds.dims3()?;
        let past_len = match prefix.and_then(|p| p.kv.first()) {
            Some((k, _)) => k.dim(2)?,
            None => 0,
        };
        let mask = causal_mask(s, past_len, embeds.device())?;
        let mut x = embeds.clone();
        let mut kv = Vec::with_capacity(self.layers.len());
        for (i, layer) in self.layers.iter().enumerate() {
            let (out, layer_kv) = layer.forward(&x, rope, &mask, prefix.map(|p| &p.kv[i]))?;
            x = out;
            kv.push(layer_kv);
            if let Some(ds) = deepstack
                && let Some(level) = ds.levels.get(i)
            {
                let flat = x.reshape((b * s, d))?;
                x = flat
                    .index_add(&ds.positions, &level.to_dtype(flat.dtype())?, 0)?
                    .reshape((b, s, d))?;
            }
        }
        Ok((self.norm.forward(&x)?, kv))
    }

    /// LM-head logits of hidden states (.., hidden) -> (.., vocab).
    pub fn logits(&self, hidden: &Tensor) -> candle_core::Result<Tensor> {
        self.lm_head.forward(hidden)
    }
}

/// (seq, past + seq) additive mask: every token sees the whole prefix of `past` tokens and
/// itself and the tokens before it; -inf elsewhere.
fn causal_mask(s: usize, past: usize, device: &Device) -> candle_core::Result<Tensor> {
    let mask: Vec<f32> = (0..s)
        .flat_map(|i| {
            (0..past + s).map(move |j| if j > past + i { f32::NEG_INFINITY } else { 0.0 })
        })
        .collect();
    Tensor::from_vec(mask, (s, past + s), device)
}
