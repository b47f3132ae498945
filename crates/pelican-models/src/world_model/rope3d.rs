//! 3-D rotary position embedding of Cosmos (`VideoRopePosition3DEmb`, notes Sec. 1).
//!
//! The head dimension is split `dim_h = hd/6*2`, `dim_w = dim_h`, `dim_t = hd - 2 dim_h`; axis
//! frequencies are `1/theta_a^(2i/dim_a)` with the NTK-scaled base
//! `theta_a = 1e4 * ratio_a^(dim_a/(dim_a-2))`; the table is `cat([t, h, w])` applied in
//! rotate-half form. Frame positions are absolute, so the causal student's cached keys keep
//! their rotation after eviction.

use candle_core::{Device, Tensor};

use super::error::Result;

#[derive(Clone, Debug)]
pub struct Rope3d {
    inv_t: Vec<f64>,
    inv_h: Vec<f64>,
    inv_w: Vec<f64>,
}

fn axis_freqs(dim: usize, ratio: f64) -> Vec<f64> {
    let theta = 10_000f64 * ratio.powf(dim as f64 / (dim as f64 - 2.0));
    (0..dim / 2)
        .map(|i| 1.0 / theta.powf((2 * i) as f64 / dim as f64))
        .collect()
}

impl Rope3d {
    /// `extrapolation = [t, h, w]` NTK ratios.
    pub fn new(head_dim: usize, extrapolation: [f64; 3]) -> Self {
        let dim_h = head_dim / 6 * 2;
        let dim_t = head_dim - 2 * dim_h;
        Self {
            inv_t: axis_freqs(dim_t, extrapolation[0]),
            inv_h: axis_freqs(dim_h, extrapolation[1]),
            inv_w: axis_freqs(dim_h, extrapolation[2]),
        }
    }

    /// `(cos, sin)`, each `[F * hs * ws, hd/2]`, for tokens ordered frame, row, column, with
    /// frame `i` at absolute position `frames[i]`.
    pub fn tables(
        &self,
        frames: &[usize],
        hs: usize,
        ws: usize,
        dev: &Device,
    ) -> Result<(Tensor, Tensor)> {
        let half = self.inv_t.len() + self.inv_h.len() + self.inv_w.len();
        let n = frames.len() * hs * ws;
        let mut cos = Vec::with_capacity(n * half);
        let mut sin = Vec::with_capacity(n * half);
        for &t in frames {
            for h in 0..hs {
                for w in 0..ws {
                    let angles = self
                        .inv_t
                        .iter()
                        .map(|f| f * t as f64)
                        .chain(self.inv_h.iter().map(|f| f * h as f64))
                        .chain(self.inv_w.iter().map(|f| f * w as f64));
                    for a in angles {
                        cos.push(a.cos() as f32);
                        sin.push(a.sin() as f32);
                    }
                }
            }
        }
        Ok((
            Tensor::from_vec(cos, (n, half), dev)?,
            Tensor::from_vec(sin, (n, half), dev)?,
        ))
    }
}

/// Rotate-half RoPE on `x [B, H, L, hd]` (differentiable; `candle_nn::rotary_emb::rope` is not).
pub fn apply_rope(x: &Tensor, cos: &Tensor, sin: &Tensor) -> Result<Tensor> {
    Ok(candle_nn::rotary_emb::rope_slow(
        &x.contiguous()?,
        cos,
        sin,
    )?)
}
