//! Composite scaled dot-product attention (`QK^T -> softmax -> V`) that trains.
//!
//! `candle_nn::ops::sdpa` and the CPU flash attention are forward-only; the composite is what
//! the world model uses both to train and to run, so streaming and full forwards share one
//! numerical path (Sec. 3.4's cache-equivalence test relies on that).

use candle_core::{D, Result, Tensor};

/// Large negative logit used for masked-out keys; finite so that no NaN can appear.
pub const NEG_INF: f32 = -1.0e30;

/// `q [B, H, Lq, hd]`, `k`/`v [B, H, Lk, hd]`, optional additive `mask [Lq, Lk]`.
pub fn attention(q: &Tensor, k: &Tensor, v: &Tensor, mask: Option<&Tensor>) -> Result<Tensor> {
    let hd = q.dim(D::Minus1)?;
    let scale = 1.0 / (hd as f64).sqrt();
    let scores = q
        .contiguous()?
        .matmul(&k.t()?.contiguous()?)?
        .affine(scale, 0.0)?;
    let scores = match mask {
        Some(m) => scores.broadcast_add(m)?,
        None => scores,
    };
    let probs = super::fused::softmax_last_dim(&scores)?;
    probs.matmul(&v.contiguous()?)
}
