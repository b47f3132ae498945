//! Patch embedding, unpatchify and timestep embedding of the Cosmos Video DiT (notes Sec. 1).

use candle_core::{D, Tensor};

use super::error::Result;
use super::params::{Init, Params};
use crate::ops::{Linear, rms_norm};

/// `b c t (h m) (w n) -> b (t h w) (c m n)` followed by a bias-free linear to `D`
/// (Cosmos `PatchEmbed`, no convolution).
#[derive(Clone, Debug)]
pub struct PatchEmbed {
    proj: Linear,
    patch: usize,
}

impl PatchEmbed {
    pub fn new(p: &Params, in_channels: usize, patch: usize, d: usize) -> Result<Self> {
        let proj = p.linear(
            "proj",
            in_channels * patch * patch,
            d,
            false,
            Init::TruncNormalFanIn,
        )?;
        Ok(Self { proj, patch })
    }

    /// `x [B, C, F, H, W] -> [B, F * H/p * W/p, D]`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (b, c, f, h, w) = x.dims5()?;
        let p = self.patch;
        let (hs, ws) = (h / p, w / p);
        let x = x
            .reshape(vec![b, c, f, hs, p, ws, p])?
            .permute(vec![0, 2, 3, 5, 1, 4, 6])?
            .reshape((b, f * hs * ws, c * p * p))?;
        Ok(self.proj.forward(&x)?)
    }
}

/// `[B, F, Hs, Ws, (p1 p2 C)] -> [B, C, F, Hs p1, Ws p2]` (Cosmos unpatchify, C innermost).
pub fn unpatchify(
    x: &Tensor,
    f: usize,
    hs: usize,
    ws: usize,
    p: usize,
    c: usize,
) -> Result<Tensor> {
    let b = x.dim(0)?;
    Ok(x.reshape(vec![b, f, hs, ws, p, p, c])?
        .permute(vec![0, 6, 1, 2, 4, 3, 5])?
        .reshape((b, c, f, hs * p, ws * p))?)
}

/// Sinusoidal embedding `[cos, sin](t * exp(-ln(1e4) i / (D/2)))` of `t [B, F] -> [B, F, D]`.
pub fn timestep_sinusoid(t: &Tensor, d: usize) -> Result<Tensor> {
    let half = d / 2;
    let freqs: Vec<f32> = (0..half)
        .map(|i| (-(10_000f64.ln()) * i as f64 / half as f64).exp() as f32)
        .collect();
    let freqs = Tensor::from_vec(freqs, half, t.device())?;
    let args = t.unsqueeze(D::Minus1)?.broadcast_mul(&freqs)?;
    Ok(Tensor::cat(&[args.cos()?, args.sin()?], D::Minus1)?)
}

/// Cosmos `TimestepEmbedding` with AdaLN-LoRA: the shared LoRA term
/// `Lin(D, 3D)(SiLU(Lin(D, D)(sin)))` and the block embedding `RMSNorm(sin)`.
#[derive(Clone, Debug)]
pub struct TimestepEmbedder {
    lin1: Linear,
    lin2: Linear,
    norm_weight: Tensor,
    d: usize,
    scale: f64,
}

impl TimestepEmbedder {
    pub fn new(p: &Params, d: usize, scale: f64) -> Result<Self> {
        Ok(Self {
            lin1: p.linear("linear_1", d, d, false, Init::TruncNormalFanIn)?,
            lin2: p.linear("linear_2", d, 3 * d, false, Init::TruncNormalFanIn)?,
            norm_weight: p.get("norm.weight", &[d], Init::Ones)?,
            d,
            scale,
        })
    }

    /// `sigma [B, F]` -> (`t_emb [B, F, D]`, `adaln_lora [B, F, 3D]`).
    pub fn forward(&self, sigma: &Tensor) -> Result<(Tensor, Tensor)> {
        let s = timestep_sinusoid(&sigma.affine(self.scale, 0.0)?, self.d)?;
        let lora = self.lin2.forward(&self.lin1.forward(&s)?.silu()?)?;
        let t_emb = rms_norm(&s, &self.norm_weight, 1e-6)?;
        Ok((t_emb, lora))
    }
}
