//! Fused row kernels with analytic backward passes (GELU, last-dim softmax, LayerNorm
//! without affine).
//!
//! candle's `gelu_erf` backward is a chain of about eight elementwise kernels (and uses a
//! truncated constant for `1/sqrt(2 pi)`); elementwise backward is the dominant CPU cost of DiT
//! training (notes Sec. 7). These `CustomOp1`s compute the value and the derivative in one pass.

use candle_core::{CpuStorage, CustomOp1, CustomOp2, DType, Layout, Result, Shape, Tensor};

const INV_SQRT_2: f32 = std::f32::consts::FRAC_1_SQRT_2;
/// 1 / sqrt(2 pi), to f32 precision.
const INV_SQRT_2PI: f32 = 0.398_942_3;

/// The f32 data of a contiguous CPU tensor (what the fused CPU kernels accept).
pub(crate) fn contiguous_f32<'a>(
    storage: &'a CpuStorage,
    layout: &Layout,
    op: &str,
) -> Result<&'a [f32]> {
    let CpuStorage::F32(data) = storage else {
        candle_core::bail!("{op}: only f32 is supported");
    };
    match layout.contiguous_offsets() {
        Some((start, end)) => Ok(&data[start..end]),
        None => candle_core::bail!("{op}: input must be contiguous"),
    }
}

/// erf on f32 as a rational function of `x^2` on `[-4, 4]` (the approximation XLA and Eigen
/// use for f32; beyond 4, erf is 1 to f32 precision): max absolute error 3.7e-7 against the
/// exact function, about 6 ulp at 1. Plain arithmetic, so the loops over it vectorise; libm's
/// scalar `erff` took a sixth of a pixel-model training step when profiled
/// (docs/benchmarks.md).
#[inline(always)]
pub fn erf_f32_fast(x: f32) -> f32 {
    // The published coefficients, as given (f32 rounds them).
    #[allow(clippy::excessive_precision)]
    const ALPHA: [f32; 7] = [
        -2.72614225801306e-10,
        2.77068142495902e-08,
        -2.10102402082508e-06,
        -5.69250639462346e-05,
        -7.34990630326855e-04,
        -2.95459980854025e-03,
        -1.60960333262415e-02,
    ];
    #[allow(clippy::excessive_precision)]
    const BETA: [f32; 5] = [
        -1.45660718464996e-05,
        -2.13374055278905e-04,
        -1.68282697438203e-03,
        -7.37332916720468e-03,
        -1.42647390514189e-02,
    ];
    let x = x.clamp(-4.0, 4.0);
    let x2 = x * x;
    let mut p = 0.0f32;
    for a in ALPHA {
        p = p * x2 + a;
    }
    let mut q = 0.0f32;
    for b in BETA {
        q = q * x2 + b;
    }
    x * p / q
}

/// `f` applied to every element of a contiguous f32 tensor (the body of the elementwise
/// kernels below; a plain loop over plain arithmetic, so it vectorises).
fn elementwise(
    storage: &CpuStorage,
    layout: &Layout,
    op: &str,
    f: impl Fn(f32) -> f32,
) -> Result<(CpuStorage, Shape)> {
    let x = contiguous_f32(storage, layout, op)?;
    let y: Vec<f32> = x.iter().map(|&v| f(v)).collect();
    Ok((CpuStorage::F32(y), layout.shape().clone()))
}

/// GELU with the exact erf form, `0.5 x (1 + erf(x / sqrt 2))` (erf by [`erf_f32_fast`]).
#[derive(Debug, Clone, Copy)]
struct GeluErf;

/// Derivative of [`GeluErf`]: `Phi(x) + x phi(x)`.
#[derive(Debug, Clone, Copy)]
struct GeluErfGrad;

impl CustomOp1 for GeluErf {
    fn name(&self) -> &'static str {
        "fused-gelu-erf"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        elementwise(storage, layout, self.name(), |v| {
            0.5 * v * (1.0 + erf_f32_fast(v * INV_SQRT_2))
        })
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad_res: &Tensor) -> Result<Option<Tensor>> {
        let d = arg.contiguous()?.apply_op1_no_bwd(&GeluErfGrad)?;
        Ok(Some(grad_res.mul(&d)?))
    }
}

impl CustomOp1 for GeluErfGrad {
    fn name(&self) -> &'static str {
        "fused-gelu-erf-grad"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        elementwise(storage, layout, self.name(), |v| {
            let cdf = 0.5 * (1.0 + erf_f32_fast(v * INV_SQRT_2));
            cdf + v * INV_SQRT_2PI * (-0.5 * v * v).exp()
        })
    }
}

/// Exact (erf) GELU. f32 on CPU uses the fused kernel; other dtypes and devices fall back to
/// candle's composite `gelu_erf` (which also has a backward).
pub fn gelu(x: &Tensor) -> Result<Tensor> {
    if fused_ok(x) {
        x.contiguous()?.apply_op1(GeluErf)
    } else {
        x.gelu_erf()
    }
}

/// tanh by a rational approximation (the odd 13/6 minimax form Eigen uses for f32, inputs
/// clamped to +-7.9053, where tanh is 1 to f32 precision): max absolute error 1e-6 against the
/// exact function (`tanh_f32_fast_is_within_its_stated_error`). Plain arithmetic, so the loops
/// over it vectorise; libm's scalar `tanhf` (through `expm1f`) took 8 % of an evaluator forward
/// when profiled (docs/benchmarks.md).
#[inline(always)]
pub fn tanh_f32_fast(x: f32) -> f32 {
    #[allow(clippy::excessive_precision)]
    const ALPHA: [f32; 7] = [
        -2.76076847742355e-16,
        2.00018790482477e-13,
        -8.60467152213735e-11,
        5.12229709037114e-08,
        1.48572235717979e-05,
        6.37261928875436e-04,
        4.89352455891786e-03,
    ];
    #[allow(clippy::excessive_precision)]
    const BETA: [f32; 4] = [
        1.19825839466702e-06,
        1.18534705686654e-04,
        2.26843463243900e-03,
        4.89352518554385e-03,
    ];
    #[allow(clippy::excessive_precision)]
    let x = x.clamp(-7.905_311_107_635_498, 7.905_311_107_635_498);
    let x2 = x * x;
    let mut p = 0.0f32;
    for a in ALPHA {
        p = p * x2 + a;
    }
    let mut q = 0.0f32;
    for b in BETA {
        q = q * x2 + b;
    }
    x * p / q
}

/// sqrt(2 / pi), the scale inside the tanh form of GELU.
const SQRT_2_OVER_PI: f32 = 0.797_884_6;
/// The cubic coefficient of the tanh form of GELU.
const GELU_CUBIC: f32 = 0.044_715;

/// GELU in its tanh form (PyTorch's `gelu(approximate="tanh")`, Qwen3-VL's vision
/// `gelu_pytorch_tanh`): `0.5 x (1 + tanh(sqrt(2/pi) (x + 0.044715 x^3)))`.
#[derive(Debug, Clone, Copy)]
struct GeluTanh;

/// Derivative of [`GeluTanh`]: `0.5 (1 + t) + 0.5 x (1 - t^2) sqrt(2/pi) (1 + 3 0.044715 x^2)`.
#[derive(Debug, Clone, Copy)]
struct GeluTanhGrad;

impl CustomOp1 for GeluTanh {
    fn name(&self) -> &'static str {
        "fused-gelu-tanh"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        elementwise(storage, layout, self.name(), |v| {
            let t = tanh_f32_fast(SQRT_2_OVER_PI * (v + GELU_CUBIC * v * v * v));
            0.5 * v * (1.0 + t)
        })
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad_res: &Tensor) -> Result<Option<Tensor>> {
        let d = arg.contiguous()?.apply_op1_no_bwd(&GeluTanhGrad)?;
        Ok(Some(grad_res.mul(&d)?))
    }
}

impl CustomOp1 for GeluTanhGrad {
    fn name(&self) -> &'static str {
        "fused-gelu-tanh-grad"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        elementwise(storage, layout, self.name(), |v| {
            let t = tanh_f32_fast(SQRT_2_OVER_PI * (v + GELU_CUBIC * v * v * v));
            let du = SQRT_2_OVER_PI * (1.0 + 3.0 * GELU_CUBIC * v * v);
            0.5 * (1.0 + t) + 0.5 * v * (1.0 - t * t) * du
        })
    }
}

/// GELU, tanh form. f32 on CPU runs the fused kernel; other dtypes and devices candle's
/// composite `gelu` (the same formula, with its own backward).
pub fn gelu_tanh(x: &Tensor) -> Result<Tensor> {
    if fused_ok(x) {
        x.contiguous()?.apply_op1(GeluTanh)
    } else {
        x.gelu()
    }
}

fn contiguous_pair<'a>(
    s1: &'a CpuStorage,
    l1: &Layout,
    s2: &'a CpuStorage,
    l2: &Layout,
    op: &str,
) -> Result<(&'a [f32], &'a [f32])> {
    let a = contiguous_f32(s1, l1, op)?;
    let b = contiguous_f32(s2, l2, op)?;
    if a.len() != b.len() {
        candle_core::bail!("{op}: operands differ in size");
    }
    Ok((a, b))
}

/// The size of the last dimension (at least 1): the row length of the row kernels.
pub(crate) fn last_dim(layout: &Layout) -> usize {
    layout.shape().dims().last().copied().unwrap_or(1).max(1)
}

/// Softmax over the last dimension; backward `dx = y (g - sum(g y))`.
#[derive(Debug, Clone, Copy)]
struct SoftmaxLast;

/// Backward kernel of [`SoftmaxLast`]: `(y, g) -> y (g - sum(g y))` per row.
#[derive(Debug, Clone, Copy)]
struct SoftmaxLastGrad;

impl CustomOp1 for SoftmaxLast {
    fn name(&self) -> &'static str {
        "fused-softmax-last"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let x = contiguous_f32(storage, layout, self.name())?;
        let n = last_dim(layout);
        let mut y = vec![0f32; x.len()];
        for (row, out) in x.chunks_exact(n).zip(y.chunks_exact_mut(n)) {
            let max = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            let mut sum = 0f32;
            for (o, &v) in out.iter_mut().zip(row) {
                *o = (v - max).exp();
                sum += *o;
            }
            let inv = 1.0 / sum;
            out.iter_mut().for_each(|o| *o *= inv);
        }
        Ok((CpuStorage::F32(y), layout.shape().clone()))
    }

    fn bwd(&self, _arg: &Tensor, res: &Tensor, grad_res: &Tensor) -> Result<Option<Tensor>> {
        Ok(Some(res.contiguous()?.apply_op2_no_bwd(
            &grad_res.contiguous()?,
            &SoftmaxLastGrad,
        )?))
    }
}

impl CustomOp2 for SoftmaxLastGrad {
    fn name(&self) -> &'static str {
        "fused-softmax-last-grad"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (y, g) = contiguous_pair(s1, l1, s2, l2, self.name())?;
        let n = last_dim(l1);
        let mut dx = vec![0f32; y.len()];
        for ((yr, gr), out) in y
            .chunks_exact(n)
            .zip(g.chunks_exact(n))
            .zip(dx.chunks_exact_mut(n))
        {
            let dot: f32 = yr.iter().zip(gr).map(|(a, b)| a * b).sum();
            for ((o, &a), &b) in out.iter_mut().zip(yr).zip(gr) {
                *o = a * (b - dot);
            }
        }
        Ok((CpuStorage::F32(dx), l1.shape().clone()))
    }
}

/// LayerNorm over the last dimension without affine; backward
/// `dx = (g - mean(g) - x_hat mean(g x_hat)) / sigma`.
#[derive(Debug, Clone, Copy)]
struct LayerNormNoAffine {
    eps: f32,
}

/// Backward kernel of [`LayerNormNoAffine`]: `(x, g) -> dx`.
#[derive(Debug, Clone, Copy)]
struct LayerNormNoAffineGrad {
    eps: f32,
}

fn row_stats(row: &[f32], eps: f32) -> (f32, f32) {
    let n = row.len() as f32;
    let mean = row.iter().sum::<f32>() / n;
    let var = row.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / n;
    (mean, 1.0 / (var + eps).sqrt())
}

impl CustomOp1 for LayerNormNoAffine {
    fn name(&self) -> &'static str {
        "fused-layer-norm-no-affine"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let x = contiguous_f32(storage, layout, self.name())?;
        let n = last_dim(layout);
        let mut y = vec![0f32; x.len()];
        for (row, out) in x.chunks_exact(n).zip(y.chunks_exact_mut(n)) {
            let (mean, inv) = row_stats(row, self.eps);
            for (o, &v) in out.iter_mut().zip(row) {
                *o = (v - mean) * inv;
            }
        }
        Ok((CpuStorage::F32(y), layout.shape().clone()))
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad_res: &Tensor) -> Result<Option<Tensor>> {
        let op = LayerNormNoAffineGrad { eps: self.eps };
        Ok(Some(
            arg.contiguous()?
                .apply_op2_no_bwd(&grad_res.contiguous()?, &op)?,
        ))
    }
}

impl CustomOp2 for LayerNormNoAffineGrad {
    fn name(&self) -> &'static str {
        "fused-layer-norm-no-affine-grad"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (x, g) = contiguous_pair(s1, l1, s2, l2, self.name())?;
        let n = last_dim(l1);
        let nf = n as f32;
        let mut dx = vec![0f32; x.len()];
        for ((xr, gr), out) in x
            .chunks_exact(n)
            .zip(g.chunks_exact(n))
            .zip(dx.chunks_exact_mut(n))
        {
            let (mean, inv) = row_stats(xr, self.eps);
            let g_mean = gr.iter().sum::<f32>() / nf;
            let gx_mean = xr
                .iter()
                .zip(gr)
                .map(|(&v, &b)| (v - mean) * inv * b)
                .sum::<f32>()
                / nf;
            for ((o, &v), &b) in out.iter_mut().zip(xr).zip(gr) {
                *o = (b - g_mean - (v - mean) * inv * gx_mean) * inv;
            }
        }
        Ok((CpuStorage::F32(dx), l1.shape().clone()))
    }
}

/// Whether the CPU f32 kernels apply (other dtypes and devices take the composite ops).
pub(crate) fn fused_ok(x: &Tensor) -> bool {
    x.dtype() == DType::F32 && x.device().is_cpu()
}

/// Softmax over the last dimension (fused on CPU f32, candle's composite otherwise).
pub fn softmax_last_dim(x: &Tensor) -> Result<Tensor> {
    if fused_ok(x) {
        x.contiguous()?.apply_op1(SoftmaxLast)
    } else {
        candle_nn::ops::softmax(x, candle_core::D::Minus1)
    }
}

/// LayerNorm without affine over the last dimension (fused on CPU f32).
pub fn layer_norm_no_affine(x: &Tensor, eps: f64) -> Result<Tensor> {
    if fused_ok(x) {
        x.contiguous()?
            .apply_op1(LayerNormNoAffine { eps: eps as f32 })
    } else {
        super::norm::layer_norm_no_affine(x, eps)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    #[test]
    fn fast_erf_is_within_its_stated_error_of_the_exact_function() {
        let mut worst = 0f64;
        for i in -12_000..=12_000 {
            let x = i as f32 / 2_000.0;
            let exact = candle_core::cpu::erf::erf_f64(f64::from(x));
            worst = worst.max((f64::from(erf_f32_fast(x)) - exact).abs());
        }
        assert!(worst < 4e-7, "max |erf error| {worst}");
        assert!(worst > 0.0, "compared against itself");
        assert_eq!(erf_f32_fast(0.0), 0.0);
        assert_eq!(erf_f32_fast(-1.5), -erf_f32_fast(1.5));
    }

    /// `fused` against `composite` on `n` points from `-half` to `half` (value bound
    /// `value_tol`, gradient of a weighted sum 1e-5), with a gradient that is not zero.
    fn check_activation(
        fused: impl Fn(&Tensor) -> Result<Tensor>,
        composite: impl Fn(&Tensor) -> Result<Tensor>,
        n: usize,
        half: f32,
        value_tol: f32,
    ) -> Result<()> {
        let step = 2.0 * half / (n - 1) as f32;
        let data: Vec<f32> = (0..n).map(|i| i as f32 * step - half).collect();
        let x = Var::from_vec(data, n, &Device::Cpu)?;
        let (f, c) = (fused(x.as_tensor())?, composite(x.as_tensor())?);
        let dv = (&f - &c)?.abs()?.max(0)?.to_scalar::<f32>()?;
        assert!(dv < value_tol, "value mismatch {dv}");
        let w = Tensor::arange(0f32, n as f32, &Device::Cpu)?.affine(4.0 / n as f64, -2.0)?;
        let g_fused = (f * &w)?.sum_all()?.backward()?;
        let g_comp = (c * &w)?.sum_all()?.backward()?;
        let a = g_fused.get(x.as_tensor()).expect("fused grad");
        let b = g_comp.get(x.as_tensor()).expect("composite grad");
        let dg = (a - b)?.abs()?.max(0)?.to_scalar::<f32>()?;
        assert!(dg < 1e-5, "gradient mismatch {dg}");
        assert!(a.abs()?.sum_all()?.to_scalar::<f32>()? > 1.0);
        Ok(())
    }

    /// candle's composite uses 0.398942 for 1/sqrt(2 pi): agreement to ~1e-6 relative.
    #[test]
    fn fused_gelu_matches_composite_in_value_and_gradient() -> Result<()> {
        check_activation(gelu, |x| x.gelu_erf(), 401, 5.0, 1e-6)
    }

    #[test]
    fn tanh_f32_fast_is_within_its_stated_error() {
        let mut worst = 0f64;
        for i in -20_000..=20_000 {
            let x = i as f32 / 1_000.0;
            worst = worst.max((f64::from(tanh_f32_fast(x)) - f64::from(x).tanh()).abs());
        }
        assert!(worst < 1e-6, "max |tanh error| {worst}");
        assert!(worst > 0.0, "compared against itself");
        assert_eq!(tanh_f32_fast(0.0), 0.0);
        assert_eq!(tanh_f32_fast(-0.7), -tanh_f32_fast(0.7));
        assert!((tanh_f32_fast(30.0) - 1.0).abs() < 1e-6);
    }

    /// The fused tanh GELU against candle's composite (libm tanh), value and gradient, from
    /// -10 to 10 (past both ends of the clamp).
    #[test]
    fn fused_gelu_tanh_matches_composite_in_value_and_gradient() -> Result<()> {
        check_activation(gelu_tanh, |x| x.gelu(), 801, 10.0, 1e-5)
    }

    fn check_against_composite(
        fused: impl Fn(&Tensor) -> Result<Tensor>,
        composite: impl Fn(&Tensor) -> Result<Tensor>,
    ) -> Result<()> {
        let dev = Device::Cpu;
        let data: Vec<f32> = (0..6 * 37)
            .map(|i| ((i * 7919) % 101) as f32 / 17.0 - 3.0)
            .collect();
        let x = Var::from_vec(data, (2, 3, 37), &dev)?;
        let w = Tensor::arange(0f32, (6 * 37) as f32, &dev)?
            .reshape((2, 3, 37))?
            .sin()?;
        let a = fused(x.as_tensor())?;
        let b = composite(x.as_tensor())?;
        let dv = (&a - &b)?
            .abs()?
            .flatten_all()?
            .max(0)?
            .to_scalar::<f32>()?;
        assert!(dv < 1e-5, "value mismatch {dv}");
        let ga = (a * &w)?.sum_all()?.backward()?;
        let gb = (b * &w)?.sum_all()?.backward()?;
        let ga = ga.get(x.as_tensor()).expect("fused grad");
        let gb = gb.get(x.as_tensor()).expect("composite grad");
        let dg = (ga - gb)?
            .abs()?
            .flatten_all()?
            .max(0)?
            .to_scalar::<f32>()?;
        assert!(dg < 1e-4, "gradient mismatch {dg}");
        Ok(())
    }

    #[test]
    fn fused_softmax_matches_composite_in_value_and_gradient() -> Result<()> {
        check_against_composite(softmax_last_dim, |x| {
            candle_nn::ops::softmax(x, candle_core::D::Minus1)
        })
    }

    #[test]
    fn fused_layer_norm_matches_composite_in_value_and_gradient() -> Result<()> {
        check_against_composite(
            |x| layer_norm_no_affine(x, 1e-6),
            |x| super::super::norm::layer_norm_no_affine(x, 1e-6),
        )
    }
}
