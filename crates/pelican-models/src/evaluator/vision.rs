//! Qwen3-VL vision tower: patch embedding, interpolated learned position embedding, ViT blocks
//! with 2-D rotary embedding and per-frame attention, the final patch merger and the DeepStack
//! mergers whose outputs are added to the first text layers (report Sec. 4.1 uses Qwen3-VL as the
//! evaluator backbone; the layout follows transformers' `modeling_qwen3_vl.py`).
//!
//! Patches arrive as the processor lays them out: frame by frame, and inside a frame in
//! `spatial_merge_size` x `spatial_merge_size` blocks, so that every merger input is
//! `merge^2` consecutive rows.

use candle_core::{DType, Device, Tensor};

use super::config::VisionConfig;
use super::error::EvaluatorError;
use super::layers::{LayerNorm, Linear, Weights, attention, gemm, rope};

/// Grid of one image or video in patches: (temporal, height, width).
pub type GridThw = [usize; 3];

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Act {
    GeluTanh,
    GeluErf,
    Silu,
}

impl Act {
    fn from_name(name: &str) -> Self {
        match name {
            "gelu" => Self::GeluErf,
            "silu" => Self::Silu,
            _ => Self::GeluTanh,
        }
    }

    fn apply(self, x: &Tensor) -> candle_core::Result<Tensor> {
        match self {
            Self::GeluTanh => crate::ops::fused::gelu_tanh(x),
            Self::GeluErf => crate::ops::fused::gelu(x),
            Self::Silu => x.silu(),
        }
    }
}

#[derive(Debug)]
struct VisionBlock {
    norm1: LayerNorm,
    norm2: LayerNorm,
    qkv: Linear,
    proj: Linear,
    fc1: Linear,
    fc2: Linear,
    act: Act,
    num_heads: usize,
}

impl VisionBlock {
    fn load(w: &Weights, prefix: &str, cfg: &VisionConfig) -> Result<Self, EvaluatorError> {
        let d = cfg.hidden_size;
        Ok(Self {
            norm1: LayerNorm::load(w, &format!("{prefix}.norm1"), d, 1e-6)?,
            norm2: LayerNorm::load(w, &format!("{prefix}.norm2"), d, 1e-6)?,
            qkv: Linear::load(w, &format!("{prefix}.attn.qkv"), d, 3 * d, true)?,
            proj: Linear::load(w, &format!("{prefix}.attn.proj"), d, d, true)?,
            fc1: Linear::load(
                w,
                &format!("{prefix}.mlp.linear_fc1"),
                d,
                cfg.intermediate_size,
                true,
            )?,
            fc2: Linear::load(
                w,
                &format!("{prefix}.mlp.linear_fc2"),
                cfg.intermediate_size,
                d,
                true,
            )?,
            act: Act::from_name(&cfg.hidden_act),
            num_heads: cfg.num_heads,
        })
    }

    /// `x`: (tokens, dim); `chunks`: consecutive (start, len) ranges that attend among themselves.
    fn forward(
        &self,
        x: &Tensor,
        cos: &Tensor,
        sin: &Tensor,
        chunks: &[(usize, usize)],
    ) -> candle_core::Result<Tensor> {
        let (n, d) = x.dims2()?;
        let hd = d / self.num_heads;
        let qkv = self.qkv.forward(&self.norm1.forward(x)?)?;
        let qkv = qkv.reshape((n, 3, self.num_heads, hd))?;
        let rot = |i: usize| -> candle_core::Result<Tensor> {
            let t = qkv
                .narrow(1, i, 1)?
                .squeeze(1)?
                .transpose(0, 1)?
                .contiguous()?;
            let dtype = t.dtype();
            let t = t.to_dtype(DType::F32)?.unsqueeze(0)?;
            rope(&t, cos, sin)?.squeeze(0)?.to_dtype(dtype)
        };
        let q = rot(0)?;
        let k = rot(1)?;
        let v = qkv
            .narrow(1, 2, 1)?
            .squeeze(1)?
            .transpose(0, 1)?
            .contiguous()?;
        let attn = chunked_attention(&q, &k, &v, chunks)?;
        let attn = attn.transpose(0, 1)?.reshape((n, d))?;
        let x = (x + self.proj.forward(&attn)?)?;
        let h = self.fc2.forward(
            &self
                .act
                .apply(&self.fc1.forward(&self.norm2.forward(&x)?)?)?,
        )?;
        x + h
    }
}

/// Attention restricted to each chunk (one frame of one image or video). Runs of chunks of equal
/// length are batched into one attention call.
fn chunked_attention(
    q: &Tensor,
    k: &Tensor,
    v: &Tensor,
    chunks: &[(usize, usize)],
) -> candle_core::Result<Tensor> {
    let (heads, _, hd) = q.dims3()?;
    let mut outs = Vec::new();
    let mut i = 0;
    while i < chunks.len() {
        let (start, len) = chunks[i];
        let mut j = i + 1;
        while j < chunks.len() && chunks[j].1 == len {
            j += 1;
        }
        let count = j - i;
        let total = count * len;
        let take = |t: &Tensor| -> candle_core::Result<Tensor> {
            t.narrow(1, start, total)?
                .reshape((heads, count, len, hd))?
                .transpose(0, 1)?
                .contiguous()
        };
        let o = attention(&take(q)?, &take(k)?, &take(v)?, None)?;
        outs.push(o.transpose(0, 1)?.reshape((heads, total, hd))?);
        i = j;
    }
    Tensor::cat(&outs, 1)
}

/// Patch merger: LayerNorm (before or after gathering `merge^2` tokens), then fc1, erf GELU, fc2.
#[derive(Debug)]
struct PatchMerger {
    norm: LayerNorm,
    fc1: Linear,
    fc2: Linear,
    postshuffle: bool,
    merged_dim: usize,
}

impl PatchMerger {
    fn load(
        w: &Weights,
        prefix: &str,
        cfg: &VisionConfig,
        postshuffle: bool,
    ) -> Result<Self, EvaluatorError> {
        let merged_dim = cfg.hidden_size * cfg.spatial_merge_size * cfg.spatial_merge_size;
        let norm_dim = if postshuffle {
            merged_dim
        } else {
            cfg.hidden_size
        };
        Ok(Self {
            norm: LayerNorm::load(w, &format!("{prefix}.norm"), norm_dim, 1e-6)?,
            fc1: Linear::load(
                w,
                &format!("{prefix}.linear_fc1"),
                merged_dim,
                merged_dim,
                true,
            )?,
            fc2: Linear::load(
                w,
                &format!("{prefix}.linear_fc2"),
                merged_dim,
                cfg.out_hidden_size,
                true,
            )?,
            postshuffle,
            merged_dim,
        })
    }

    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let x = if self.postshuffle {
            self.norm.forward(&x.reshape(((), self.merged_dim))?)?
        } else {
            self.norm.forward(x)?.reshape(((), self.merged_dim))?
        };
        self.fc2
            .forward(&crate::ops::fused::gelu(&self.fc1.forward(&x)?)?)
    }
}

/// Output of the vision tower for a set of images or videos.
#[derive(Debug)]
pub struct VisionOutput {
    /// (merged tokens, text hidden) embeddings that replace the placeholder tokens.
    pub embeds: Tensor,
    /// One (merged tokens, text hidden) tensor per DeepStack level, added after text layer `i`.
    pub deepstack: Vec<Tensor>,
}

/// The vision tower.
#[derive(Debug)]
pub struct VisionTower {
    cfg: VisionConfig,
    patch_w_t: Tensor,
    patch_b: Tensor,
    pos_embed: Tensor,
    blocks: Vec<VisionBlock>,
    merger: PatchMerger,
    deepstack: Vec<PatchMerger>,
    device: Device,
}

impl VisionTower {
    /// Loads the tower from weights under `model.visual.`.
    pub fn load(w: &Weights, cfg: &VisionConfig) -> Result<Self, EvaluatorError> {
        let p = "model.visual";
        let d = cfg.hidden_size;
        let conv = w.get(
            &format!("{p}.patch_embed.proj.weight"),
            &[
                d,
                cfg.in_channels,
                cfg.temporal_patch_size,
                cfg.patch_size,
                cfg.patch_size,
            ],
        )?;
        // The Conv3d has stride equal to its kernel, so on pre-cut patches it is one matmul.
        let patch_w_t = conv.reshape((d, cfg.patch_dim()))?.t()?.contiguous()?;
        let patch_b = w.get(&format!("{p}.patch_embed.proj.bias"), &[d])?;
        let pos_embed = w.get(
            &format!("{p}.pos_embed.weight"),
            &[cfg.num_position_embeddings, d],
        )?;
        let blocks = (0..cfg.depth)
            .map(|i| VisionBlock::load(w, &format!("{p}.blocks.{i}"), cfg))
            .collect::<Result<Vec<_>, _>>()?;
        let merger = PatchMerger::load(w, &format!("{p}.merger"), cfg, false)?;
        let deepstack = (0..cfg.deepstack_visual_indexes.len())
            .map(|i| PatchMerger::load(w, &format!("{p}.deepstack_merger_list.{i}"), cfg, true))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Self {
            cfg: cfg.clone(),
            patch_w_t,
            patch_b,
            pos_embed,
            blocks,
            merger,
            deepstack,
            device: w.device().clone(),
        })
    }

    /// Checks that `pixel_values` (patches, patch_dim) agrees with `grids`.
    fn check_inputs(
        &self,
        pixel_values: &Tensor,
        grids: &[GridThw],
        field: &str,
    ) -> Result<(), EvaluatorError> {
        let (n, pd) = pixel_values.dims2().map_err(|_| {
            EvaluatorError::input(field, format!("must be 2-D, got {:?}", pixel_values.dims()))
        })?;
        if pd != self.cfg.patch_dim() {
            return Err(EvaluatorError::input(
                field,
                format!(
                    "patch length {pd} differs from the model's {}",
                    self.cfg.patch_dim()
                ),
            ));
        }
        let m = self.cfg.spatial_merge_size;
        let mut total = 0;
        for g in grids {
            if g.contains(&0) || !g[1].is_multiple_of(m) || !g[2].is_multiple_of(m) {
                return Err(EvaluatorError::input(
                    "grid_thw",
                    format!("{g:?}: entries must be positive and h, w multiples of {m}"),
                ));
            }
            total += g[0] * g[1] * g[2];
        }
        if total != n {
            return Err(EvaluatorError::input(
                field,
                format!("{n} patches but the grids describe {total}"),
            ));
        }
        Ok(())
    }

    /// Runs the tower on `pixel_values` (patches, patch_dim) laid out as `grids` describe.
    pub fn forward(
        &self,
        pixel_values: &Tensor,
        grids: &[GridThw],
        field: &str,
    ) -> Result<VisionOutput, EvaluatorError> {
        self.check_inputs(pixel_values, grids, field)?;
        let dtype = self.patch_w_t.dtype();
        let x = pixel_values.to_device(&self.device)?.to_dtype(dtype)?;
        let x = gemm(&x, &self.patch_w_t)?.broadcast_add(&self.patch_b)?;
        let x = (x + self.position_embedding(grids)?)?;
        let (cos, sin) = self.rotary(grids)?;
        let mut chunks = Vec::new();
        let mut start = 0;
        for g in grids {
            for _ in 0..g[0] {
                chunks.push((start, g[1] * g[2]));
                start += g[1] * g[2];
            }
        }
        let mut x = x;
        let mut deepstack = Vec::with_capacity(self.deepstack.len());
        for (i, blk) in self.blocks.iter().enumerate() {
            x = blk.forward(&x, &cos, &sin, &chunks)?;
            if let Some(level) = self
                .cfg
                .deepstack_visual_indexes
                .iter()
                .position(|&j| j == i)
            {
                deepstack.push((level, self.deepstack[level].forward(&x)?));
            }
        }
        deepstack.sort_by_key(|(level, _)| *level);
        Ok(VisionOutput {
            embeds: self.merger.forward(&x)?,
            deepstack: deepstack.into_iter().map(|(_, t)| t).collect(),
        })
    }

    /// Visits every patch in processor order, giving its (row, col) inside its frame.
    fn patch_coords(&self, grids: &[GridThw]) -> Vec<(usize, usize, GridThw)> {
        let m = self.cfg.spatial_merge_size;
        let mut out = Vec::new();
        for &g in grids {
            let [t, h, w] = g;
            for _ in 0..t {
                for br in 0..h / m {
                    for bc in 0..w / m {
                        for i in 0..m {
                            for j in 0..m {
                                out.push((br * m + i, bc * m + j, g));
                            }
                        }
                    }
                }
            }
        }
        out
    }

    /// Bilinear interpolation of the learned square position table to each frame's grid,
    /// reproducing transformers' `fast_pos_embed_interpolate` (linspace corners, 4 taps).
    fn position_embedding(&self, grids: &[GridThw]) -> candle_core::Result<Tensor> {
        let side = (self.cfg.num_position_embeddings as f64).sqrt() as usize;
        let coords = self.patch_coords(grids);
        let n = coords.len();
        let mut idx: Vec<Vec<u32>> = (0..4).map(|_| Vec::with_capacity(n)).collect();
        let mut wts: Vec<Vec<f32>> = (0..4).map(|_| Vec::with_capacity(n)).collect();
        for &(r, c, g) in &coords {
            let hy = align_corners_src(side, g[1], r);
            let wx = align_corners_src(side, g[2], c);
            let (h0, w0) = (hy as usize, wx as usize);
            let (h1, w1) = ((h0 + 1).min(side - 1), (w0 + 1).min(side - 1));
            let (dh, dw) = (hy - h0 as f32, wx - w0 as f32);
            let corners = [
                (h0 * side + w0, (1.0 - dh) * (1.0 - dw)),
                (h0 * side + w1, (1.0 - dh) * dw),
                (h1 * side + w0, dh * (1.0 - dw)),
                (h1 * side + w1, dh * dw),
            ];
            for (k, (i, wt)) in corners.into_iter().enumerate() {
                idx[k].push(i as u32);
                wts[k].push(wt);
            }
        }
        let dtype = self.pos_embed.dtype();
        let mut sum: Option<Tensor> = None;
        for (ids, wt) in idx.into_iter().zip(wts) {
            let ids = Tensor::from_vec(ids, n, &self.device)?;
            let wt = Tensor::from_vec(wt, (n, 1), &self.device)?.to_dtype(dtype)?;
            let term = self.pos_embed.index_select(&ids, 0)?.broadcast_mul(&wt)?;
            sum = Some(match sum {
                Some(s) => (s + term)?,
                None => term,
            });
        }
        sum.ok_or_else(|| candle_core::Error::Msg("no corners".into()))
    }

    /// cos / sin (patches, head_dim / 2) of the 2-D rotary embedding: the first half of the
    /// frequencies rotate with the row, the second half with the column.
    fn rotary(&self, grids: &[GridThw]) -> candle_core::Result<(Tensor, Tensor)> {
        let hd = self.cfg.hidden_size / self.cfg.num_heads;
        let dim = hd / 2;
        let inv_freq: Vec<f32> = (0..dim / 2)
            .map(|i| 1.0 / (self.cfg.rope_theta as f32).powf((2 * i) as f32 / dim as f32))
            .collect();
        let coords = self.patch_coords(grids);
        let n = coords.len();
        let mut freqs = Vec::with_capacity(n * dim);
        for &(r, c, _) in &coords {
            freqs.extend(inv_freq.iter().map(|f| r as f32 * f));
            freqs.extend(inv_freq.iter().map(|f| c as f32 * f));
        }
        let freqs = Tensor::from_vec(freqs, (n, dim), &self.device)?;
        Ok((freqs.cos()?, freqs.sin()?))
    }
}

/// Source coordinate of target index `i` on an axis of `size` taps resampled from `side`
/// (align_corners = true), in f32 and in the operation order of transformers'
/// `_interpolation_axis_taps_weights`: `i * (side - 1) / max(size - 1, 1)`.
fn align_corners_src(side: usize, size: usize, i: usize) -> f32 {
    (i as f32 * (side - 1) as f32) / (size.saturating_sub(1).max(1)) as f32
}
