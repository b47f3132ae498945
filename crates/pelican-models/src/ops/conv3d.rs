//! Causal 3-D convolution built from 2-D convolutions (candle 0.11.1 has no conv3d).
//!
//! `y[t] = sum_j conv2d(x_pad[t * s_t + j], W[:, :, j]) + b`, where `x_pad` is the input with
//! `front` frames prepended in time: either zeros (Wan `CausalConv3d`'s front-only padding) or
//! the cached last frames of the previous chunk (Wan's streaming `feat_cache`). Each tap is one
//! batched conv2d over all output frames, so every piece has a backward pass.

use candle_core::{Result, Tensor};

/// `x [B, Cin, T, H, W]`, `weight [Cout, Cin, kt, kh, kw]`, `bias [Cout]`.
/// `front`: frames to prepend (taken from `cache [B, Cin, front, H, W]` when given, zeros
/// otherwise). `spatial_pad` pads H and W symmetrically; `stride_t`/`stride_s` are strides.
#[allow(clippy::too_many_arguments)]
pub fn causal_conv3d(
    x: &Tensor,
    weight: &Tensor,
    bias: Option<&Tensor>,
    front: usize,
    cache: Option<&Tensor>,
    spatial_pad: usize,
    stride_t: usize,
    stride_s: usize,
) -> Result<Tensor> {
    let (b, cin, t, h, w) = x.dims5()?;
    let (cout, wcin, kt, _kh, _kw) = weight.dims5()?;
    if wcin != cin {
        candle_core::bail!("causal_conv3d: input has {cin} channels, kernel expects {wcin}");
    }
    let x_pad = if front > 0 {
        let pre = match cache {
            Some(c) => {
                let have = c.dim(2)?;
                if have >= front {
                    c.narrow(2, have - front, front)?
                } else {
                    let zeros = Tensor::zeros((b, cin, front - have, h, w), x.dtype(), x.device())?;
                    Tensor::cat(&[&zeros, c], 2)?
                }
            }
            None => Tensor::zeros((b, cin, front, h, w), x.dtype(), x.device())?,
        };
        Tensor::cat(&[&pre, x], 2)?
    } else {
        x.clone()
    };
    let t_pad = t + front;
    if t_pad < kt {
        candle_core::bail!("causal_conv3d: {t_pad} padded frames is fewer than kernel depth {kt}");
    }
    let t_out = (t_pad - kt) / stride_t + 1;
    let mut acc: Option<Tensor> = None;
    for j in 0..kt {
        let idx: Vec<u32> = (0..t_out).map(|o| (o * stride_t + j) as u32).collect();
        let idx = Tensor::new(idx.as_slice(), x.device())?;
        let frames = x_pad.index_select(&idx, 2)?; // [B, Cin, t_out, H, W]
        let frames = frames
            .permute((0, 2, 1, 3, 4))?
            .reshape((b * t_out, cin, h, w))?;
        let kernel = weight.narrow(2, j, 1)?.squeeze(2)?.contiguous()?;
        let y = frames.conv2d(&kernel, spatial_pad, stride_s, 1, 1)?;
        acc = Some(match acc {
            Some(a) => (a + y)?,
            None => y,
        });
    }
    let y = match acc {
        Some(y) => y,
        None => candle_core::bail!("causal_conv3d: kernel has zero temporal taps"),
    };
    let (_, _, ho, wo) = y.dims4()?;
    let y = match bias {
        Some(bias) => y.broadcast_add(&bias.reshape((1, cout, 1, 1))?)?,
        None => y,
    };
    y.reshape((b, t_out, cout, ho, wo))?
        .permute((0, 2, 1, 3, 4))?
        .contiguous()
}
