//! 3x3 "same" patch extraction for channel-last images, with its adjoint as the backward pass.
//!
//! A 3x3 convolution on `[B, H, W, C]` becomes one GEMM, `[B H W, 9 C] x [9 C, C_out]`, once
//! every pixel's 3x3 neighbourhood (zero outside the image) is laid out in a row. candle's own
//! conv2d computes its input gradient with a direct (non-GEMM) transposed convolution on CPU,
//! which dominated a training step when measured; here both directions are plain copies or
//! sums of contiguous channel runs and the FLOPs all go through GEMM (docs/ARCHITECTURE.md,
//! "Pixel-space world model").

use candle_core::{CpuStorage, CustomOp1, Layout, Result, Shape, Tensor};

use crate::ops::fused::contiguous_f32;

/// `[B, H, W, C]` -> `[B, H, W, 9 C]`; slot `k = 3 dy + dx` holds pixel `(y + dy - 1, x + dx - 1)`.
#[derive(Debug, Clone, Copy)]
struct Im2Col3x3;

/// The adjoint of [`Im2Col3x3`]: `[B, H, W, 9 C]` -> `[B, H, W, C]`, summing each slot back
/// onto the pixel it was copied from.
#[derive(Debug, Clone, Copy)]
struct Col2Im3x3;

/// Neighbour of `(y, x)` at slot offset `(dy, dx)` in `0..3`, if inside the image.
#[inline]
fn neighbour(y: usize, x: usize, dy: usize, dx: usize, h: usize, w: usize) -> Option<usize> {
    let (ny, nx) = ((y + dy).checked_sub(1)?, (x + dx).checked_sub(1)?);
    (ny < h && nx < w).then_some(ny * w + nx)
}

impl CustomOp1 for Im2Col3x3 {
    fn name(&self) -> &'static str {
        "im2col-3x3-nhwc"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let x = contiguous_f32(storage, layout, self.name())?;
        let (b, h, w, c) = layout.shape().dims4()?;
        let mut out = vec![0f32; b * h * w * 9 * c];
        for bi in 0..b {
            let img = &x[bi * h * w * c..(bi + 1) * h * w * c];
            let dst = &mut out[bi * h * w * 9 * c..(bi + 1) * h * w * 9 * c];
            for y in 0..h {
                for xx in 0..w {
                    let row = &mut dst[(y * w + xx) * 9 * c..(y * w + xx + 1) * 9 * c];
                    for dy in 0..3 {
                        for dx in 0..3 {
                            if let Some(p) = neighbour(y, xx, dy, dx, h, w) {
                                let k = 3 * dy + dx;
                                row[k * c..(k + 1) * c].copy_from_slice(&img[p * c..(p + 1) * c]);
                            }
                        }
                    }
                }
            }
        }
        Ok((CpuStorage::F32(out), Shape::from((b, h, w, 9 * c))))
    }

    fn bwd(&self, _arg: &Tensor, _res: &Tensor, grad_res: &Tensor) -> Result<Option<Tensor>> {
        Ok(Some(grad_res.contiguous()?.apply_op1_no_bwd(&Col2Im3x3)?))
    }
}

impl CustomOp1 for Col2Im3x3 {
    fn name(&self) -> &'static str {
        "col2im-3x3-nhwc"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let g = contiguous_f32(storage, layout, self.name())?;
        let (b, h, w, c9) = layout.shape().dims4()?;
        if c9 % 9 != 0 {
            candle_core::bail!("{}: last dim {c9} is not a multiple of 9", self.name());
        }
        let c = c9 / 9;
        let mut out = vec![0f32; b * h * w * c];
        for bi in 0..b {
            let src = &g[bi * h * w * c9..(bi + 1) * h * w * c9];
            let img = &mut out[bi * h * w * c..(bi + 1) * h * w * c];
            for y in 0..h {
                for xx in 0..w {
                    let row = &src[(y * w + xx) * c9..(y * w + xx + 1) * c9];
                    for dy in 0..3 {
                        for dx in 0..3 {
                            if let Some(p) = neighbour(y, xx, dy, dx, h, w) {
                                let k = 3 * dy + dx;
                                for (o, v) in img[p * c..(p + 1) * c]
                                    .iter_mut()
                                    .zip(&row[k * c..(k + 1) * c])
                                {
                                    *o += v;
                                }
                            }
                        }
                    }
                }
            }
        }
        Ok((CpuStorage::F32(out), Shape::from((b, h, w, c))))
    }
}

/// 3x3 neighbourhoods of a channel-last image: `[B, H, W, C]` -> `[B, H, W, 9 C]`. f32 on CPU
/// runs the kernel above; other dtypes and devices (a GPU build) the composite of
/// [`im2col_3x3_composite`], whose backward candle derives.
pub fn im2col_3x3(x: &Tensor) -> Result<Tensor> {
    if crate::ops::fused::fused_ok(x) {
        x.contiguous()?.apply_op1(Im2Col3x3)
    } else {
        im2col_3x3_composite(x)
    }
}

/// The same layout from candle ops that every device has: zero-pad H and W by one, then the
/// nine shifted windows side by side on the channel axis, slot `3 dy + dx` first to last.
pub fn im2col_3x3_composite(x: &Tensor) -> Result<Tensor> {
    let (_, h, w, _) = x.dims4()?;
    let padded = x.pad_with_zeros(1, 1, 1)?.pad_with_zeros(2, 1, 1)?;
    let mut slots = Vec::with_capacity(9);
    for dy in 0..3 {
        for dx in 0..3 {
            slots.push(padded.narrow(1, dy, h)?.narrow(2, dx, w)?);
        }
    }
    Tensor::cat(&slots, 3)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    /// The composite (the path of other devices) equals the kernel in value and gradient.
    #[test]
    fn the_composite_matches_the_kernel_in_value_and_gradient() -> Result<()> {
        let dev = Device::Cpu;
        let (b, h, w, c) = (2, 5, 4, 3);
        let xs: Vec<f32> = (0..b * h * w * c)
            .map(|i| ((i * 29) % 19) as f32 / 5.0 - 1.7)
            .collect();
        let x = Var::from_vec(xs, (b, h, w, c), &dev)?;
        let kernel = im2col_3x3(x.as_tensor())?;
        let composite = im2col_3x3_composite(x.as_tensor())?;
        assert_eq!(kernel.dims(), &[b, h, w, 9 * c]);
        assert_eq!(composite.dims(), kernel.dims());
        let diff = |a: &Tensor, z: &Tensor| -> Result<f32> {
            (a - z)?.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()
        };
        assert_eq!(diff(&kernel, &composite)?, 0.0);
        // A weight that differs per slot, so a slot-order error shows in the gradient.
        let ws: Vec<f32> = (0..b * h * w * 9 * c)
            .map(|i| ((i * 13) % 11) as f32 / 3.0 - 1.5)
            .collect();
        let weight = Tensor::from_vec(ws, (b, h, w, 9 * c), &dev)?;
        let gk = (&kernel * &weight)?.sum_all()?.backward()?;
        let gc = (&composite * &weight)?.sum_all()?.backward()?;
        let (gk, gc) = (gk.get(&x).expect("grad"), gc.get(&x).expect("grad"));
        assert!(
            diff(gk, gc)? < 1e-5,
            "gradient differs by {}",
            diff(gk, gc)?
        );
        assert!(gk.abs()?.sum_all()?.to_scalar::<f32>()? > 1.0);
        Ok(())
    }

    /// The im2col GEMM equals candle's own conv2d (NCHW) in value and in both gradients.
    #[test]
    fn im2col_convolution_matches_candle_conv2d() -> Result<()> {
        let dev = Device::Cpu;
        let (b, h, w, c, co) = (2, 5, 4, 3, 6);
        let xs: Vec<f32> = (0..b * h * w * c)
            .map(|i| ((i * 37) % 23) as f32 / 7.0 - 1.5)
            .collect();
        let ks: Vec<f32> = (0..co * c * 9)
            .map(|i| ((i * 11) % 17) as f32 / 9.0 - 0.9)
            .collect();
        let x = Var::from_vec(xs, (b, h, w, c), &dev)?;
        // candle kernel [C_out, C_in, 3, 3]; ours [9 C_in, C_out] with row (3 dy + dx) C + ci.
        let k = Var::from_vec(ks, (co, c, 3, 3), &dev)?;
        let ours_w = k.as_tensor().permute((2, 3, 1, 0))?.reshape((9 * c, co))?;
        let ours = im2col_3x3(x.as_tensor())?
            .reshape((b * h * w, 9 * c))?
            .matmul(&ours_w)?
            .reshape((b, h, w, co))?;
        let theirs = x
            .as_tensor()
            .permute((0, 3, 1, 2))?
            .conv2d(k.as_tensor(), 1, 1, 1, 1)?
            .permute((0, 2, 3, 1))?;
        let dv = (&ours - &theirs)?
            .abs()?
            .flatten_all()?
            .max(0)?
            .to_scalar::<f32>()?;
        assert!(dv < 1e-5, "value mismatch {dv}");
        let weight = Tensor::arange(0f32, (b * h * w * co) as f32, &dev)?
            .reshape((b, h, w, co))?
            .sin()?;
        let ga = (ours * &weight)?.sum_all()?.backward()?;
        let gb = (theirs * &weight)?.sum_all()?.backward()?;
        for var in [x.as_tensor(), k.as_tensor()] {
            let d = (ga.get(var).expect("ours") - gb.get(var).expect("theirs"))?
                .abs()?
                .flatten_all()?
                .max(0)?
                .to_scalar::<f32>()?;
            assert!(d < 1e-4, "gradient mismatch {d}");
        }
        Ok(())
    }
}
