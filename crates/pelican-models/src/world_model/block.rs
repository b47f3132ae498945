//! One Cosmos DiT block with Pelican's hooks (notes Sec. 1 and 5, report Sec. 3.3):
//! AdaLN-LoRA-modulated self-attention (per-head RMSNorm on q/k, 3-D RoPE), the action-value
//! FiLM `(1 + gamma) H + beta` after the self-attention residual (odd blocks), text
//! cross-attention, and a dense FFN or sparse MoE, each sub-layer with its own gate.
//! Hidden states are `[B, F * N, D]`: `F` frame slots of `N` tokens; every modulation is per
//! frame slot (per-frame sigma is what the causal student needs).

use candle_core::{D, Tensor};

use super::action::ActionFilm;
use super::error::Result;
use super::kv_cache::{LayerKv, Window};
use super::moe::{Ffn, LayerRoutingStats, Moe};
use super::params::{Init, Params};
use super::rope3d::apply_rope;
use crate::ops::{Linear, attention, layer_norm_no_affine, rms_norm};

/// `SiLU -> Lin(D, r) -> Lin(r, 3D)` plus the shared AdaLN-LoRA term; the second linear is
/// zero-initialised (Cosmos).
#[derive(Clone, Debug)]
pub struct AdaLnModulation {
    lin1: Linear,
    lin2: Linear,
    chunks: usize,
}

impl AdaLnModulation {
    pub fn new(p: &Params, d: usize, lora: usize, chunks: usize) -> Result<Self> {
        Ok(Self {
            lin1: p.linear("lin1", d, lora, false, Init::TruncNormalFanIn)?,
            lin2: p.linear("lin2", lora, chunks * d, false, Init::Zeros)?,
            chunks,
        })
    }

    /// `chunks` tensors `[B, F, 1, D]` from `t_emb [B, F, D]` and `lora [B, F, 3D]`.
    pub fn forward(&self, t_emb: &Tensor, lora: &Tensor) -> Result<Vec<Tensor>> {
        let m = self.lin2.forward(&self.lin1.forward(&t_emb.silu()?)?)?;
        let d = t_emb.dim(D::Minus1)?;
        let m = (m + lora.narrow(D::Minus1, 0, self.chunks * d)?)?;
        (0..self.chunks)
            .map(|i| Ok(m.narrow(D::Minus1, i * d, d)?.unsqueeze(2)?))
            .collect()
    }
}

/// How self-attention sees other frame slots.
#[derive(Debug)]
pub enum AttnMode<'a> {
    /// All slots of this pass, with an optional additive `[L, L]` mask.
    Full(Option<&'a Tensor>),
    /// Cached committed chunks plus this pass (no mask: the current chunk sees everything);
    /// `commit` appends this pass's keys/values to the cache.
    Cached {
        cache: &'a mut LayerKv,
        commit: bool,
        window: Option<Window>,
    },
}

/// Per-pass inputs shared by all blocks.
#[derive(Debug)]
pub struct BlockInputs<'a> {
    pub t_emb: &'a Tensor,
    pub lora: &'a Tensor,
    pub frames: usize,
    pub tokens_per_frame: usize,
    pub cos: &'a Tensor,
    pub sin: &'a Tensor,
    pub text: &'a Tensor,
    /// Slot-aligned action embedding `[B, F, D]`, used by blocks with FiLM.
    pub action: Option<&'a Tensor>,
    pub routed_scale: f64,
}

fn to_frames(x: &Tensor, f: usize) -> Result<Tensor> {
    let (b, l, d) = x.dims3()?;
    Ok(x.reshape((b, f, l / f, d))?)
}

fn from_frames(x: &Tensor) -> Result<Tensor> {
    let (b, f, n, d) = x.dims4()?;
    Ok(x.reshape((b, f * n, d))?)
}

/// `LN(x) (1 + scale) + shift` with per-frame modulation.
fn modulate(x: &Tensor, f: usize, shift: &Tensor, scale: &Tensor) -> Result<Tensor> {
    let xf = to_frames(&layer_norm_no_affine(x, 1e-6)?, f)?;
    from_frames(&xf.broadcast_mul(&(scale + 1.0)?)?.broadcast_add(shift)?)
}

/// `x + gate * y` with a per-frame gate.
fn gated_add(x: &Tensor, y: &Tensor, f: usize, gate: &Tensor) -> Result<Tensor> {
    Ok((x + from_frames(&to_frames(y, f)?.broadcast_mul(gate)?)?)?)
}

fn split_heads(x: &Tensor, heads: usize) -> Result<Tensor> {
    let (b, l, d) = x.dims3()?;
    Ok(x.reshape((b, l, heads, d / heads))?.transpose(1, 2)?)
}

fn merge_heads(x: &Tensor) -> Result<Tensor> {
    let (b, h, l, hd) = x.dims4()?;
    Ok(x.transpose(1, 2)?.reshape((b, l, h * hd))?)
}

/// q/k/v/output projections with per-head RMSNorm on q and k (Cosmos `Attention`); keys and
/// values read `kv_dim`-wide inputs (the hidden state, or the text context).
#[derive(Clone, Debug)]
struct Projections {
    q: Linear,
    k: Linear,
    v: Linear,
    o: Linear,
    q_norm: Tensor,
    k_norm: Tensor,
    heads: usize,
}

impl Projections {
    fn new(p: &Params, d: usize, kv_dim: usize, heads: usize) -> Result<Self> {
        let hd = d / heads;
        Ok(Self {
            q: p.linear("q_proj", d, d, false, Init::TruncNormalFanIn)?,
            k: p.linear("k_proj", kv_dim, d, false, Init::TruncNormalFanIn)?,
            v: p.linear("v_proj", kv_dim, d, false, Init::TruncNormalFanIn)?,
            o: p.linear("output_proj", d, d, false, Init::TruncNormalFanIn)?,
            q_norm: p.get("q_norm.weight", &[hd], Init::Ones)?,
            k_norm: p.get("k_norm.weight", &[hd], Init::Ones)?,
            heads,
        })
    }

    /// `(q, k, v)`, each `[B, H, L, hd]`, q and k normalised.
    fn qkv(&self, x: &Tensor, kv: &Tensor) -> Result<(Tensor, Tensor, Tensor)> {
        let q = rms_norm(
            &split_heads(&self.q.forward(x)?, self.heads)?,
            &self.q_norm,
            1e-6,
        )?;
        let k = rms_norm(
            &split_heads(&self.k.forward(kv)?, self.heads)?,
            &self.k_norm,
            1e-6,
        )?;
        let v = split_heads(&self.v.forward(kv)?, self.heads)?.contiguous()?;
        Ok((q, k, v))
    }

    fn out(&self, attn: &Tensor) -> Result<Tensor> {
        Ok(self.o.forward(&merge_heads(attn)?)?)
    }
}

/// Self-attention with 3-D RoPE, over this pass's slots or the KV cache plus this pass.
#[derive(Clone, Debug)]
pub struct SelfAttention {
    proj: Projections,
}

impl SelfAttention {
    pub fn new(p: &Params, d: usize, heads: usize) -> Result<Self> {
        Ok(Self {
            proj: Projections::new(p, d, d, heads)?,
        })
    }

    pub fn forward(
        &self,
        x: &Tensor,
        cos: &Tensor,
        sin: &Tensor,
        frames: usize,
        mode: AttnMode<'_>,
    ) -> Result<Tensor> {
        let (q, k, v) = self.proj.qkv(x, x)?;
        let q = apply_rope(&q, cos, sin)?;
        let k = apply_rope(&k, cos, sin)?;
        let out = match mode {
            AttnMode::Full(mask) => attention(&q, &k, &v, mask)?,
            AttnMode::Cached {
                cache,
                commit,
                window,
            } => {
                let out = match cache.get() {
                    Some((ck, cv)) => {
                        let ka = Tensor::cat(&[ck, &k], 2)?;
                        let va = Tensor::cat(&[cv, &v], 2)?;
                        attention(&q, &ka, &va, None)?
                    }
                    None => attention(&q, &k, &v, None)?,
                };
                if commit {
                    cache.append(&k, &v, frames, window)?;
                }
                out
            }
        };
        self.proj.out(&out)
    }
}

/// Text cross-attention (no RoPE).
#[derive(Clone, Debug)]
pub struct CrossAttention {
    proj: Projections,
}

impl CrossAttention {
    pub fn new(p: &Params, d: usize, ctx_dim: usize, heads: usize) -> Result<Self> {
        Ok(Self {
            proj: Projections::new(p, d, ctx_dim, heads)?,
        })
    }

    pub fn forward(&self, x: &Tensor, ctx: &Tensor) -> Result<Tensor> {
        let (q, k, v) = self.proj.qkv(x, ctx)?;
        self.proj.out(&attention(&q, &k, &v, None)?)
    }
}

/// Dense FFN (Context Blocks, Dense variant) or sparse MoE (main blocks).
#[derive(Clone, Debug)]
pub enum FeedForward {
    Dense(Ffn),
    Moe(Moe),
}

#[derive(Clone, Debug)]
pub struct DitBlock {
    sa_mod: AdaLnModulation,
    ca_mod: AdaLnModulation,
    ff_mod: AdaLnModulation,
    self_attn: SelfAttention,
    cross_attn: CrossAttention,
    ffn: FeedForward,
    film: Option<ActionFilm>,
}

impl DitBlock {
    pub fn new(
        p: &Params,
        cfg: &super::config::DitConfig,
        ffn: FeedForward,
        film: Option<ActionFilm>,
    ) -> Result<Self> {
        let d = cfg.model_channels;
        let r = cfg.adaln_lora_dim;
        Ok(Self {
            sa_mod: AdaLnModulation::new(&p.pp("adaln_modulation_self_attn"), d, r, 3)?,
            ca_mod: AdaLnModulation::new(&p.pp("adaln_modulation_cross_attn"), d, r, 3)?,
            ff_mod: AdaLnModulation::new(&p.pp("adaln_modulation_mlp"), d, r, 3)?,
            self_attn: SelfAttention::new(&p.pp("self_attn"), d, cfg.num_heads)?,
            cross_attn: CrossAttention::new(
                &p.pp("cross_attn"),
                d,
                cfg.crossattn_dim,
                cfg.num_heads,
            )?,
            ffn,
            film,
        })
    }

    pub fn ffn(&self) -> &FeedForward {
        &self.ffn
    }

    pub fn forward(
        &self,
        x: &Tensor,
        inp: &BlockInputs<'_>,
        mode: AttnMode<'_>,
    ) -> Result<(Tensor, Option<LayerRoutingStats>)> {
        let f = inp.frames;
        let sa = self.sa_mod.forward(inp.t_emb, inp.lora)?;
        let h = modulate(x, f, &sa[0], &sa[1])?;
        let h = self.self_attn.forward(&h, inp.cos, inp.sin, f, mode)?;
        let mut x = gated_add(x, &h, f, &sa[2])?;
        if let (Some(film), Some(e)) = (&self.film, inp.action) {
            let (gamma, beta) = film.gamma_beta(e)?;
            let xf = to_frames(&x, f)?;
            x = from_frames(
                &xf.broadcast_mul(&(gamma.unsqueeze(2)? + 1.0)?)?
                    .broadcast_add(&beta.unsqueeze(2)?)?,
            )?;
        }
        let ca = self.ca_mod.forward(inp.t_emb, inp.lora)?;
        let h = self
            .cross_attn
            .forward(&modulate(&x, f, &ca[0], &ca[1])?, inp.text)?;
        let x = gated_add(&x, &h, f, &ca[2])?;
        let ff = self.ff_mod.forward(inp.t_emb, inp.lora)?;
        let u = modulate(&x, f, &ff[0], &ff[1])?;
        let (b, l, d) = u.dims3()?;
        let (delta, stats) = match &self.ffn {
            FeedForward::Dense(ffn) => (ffn.forward(&u)?, None),
            FeedForward::Moe(moe) => {
                let (y, s) = moe.forward(&u.reshape((b * l, d))?, inp.routed_scale)?;
                (y.reshape((b, l, d))?, Some(s))
            }
        };
        Ok((gated_add(&x, &delta, f, &ff[2])?, stats))
    }
}
