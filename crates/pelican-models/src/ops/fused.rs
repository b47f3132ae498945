//! Fused elementwise kernels with analytic backward passes.
//!
//! candle's `gelu_erf` backward is a chain of about eight elementwise kernels (and uses a
//! truncated constant for `1/sqrt(2 pi)`); elementwise backward is the dominant CPU cost of DiT
//! training (notes Sec. 7). These `CustomOp1`s compute the value and the derivative in one pass.

use candle_core::{CpuStorage, CustomOp1, DType, Layout, Result, Shape, Tensor};

const INV_SQRT_2: f32 = std::f32::consts::FRAC_1_SQRT_2;
/// 1 / sqrt(2 pi), to f32 precision.
const INV_SQRT_2PI: f32 = 0.398_942_3;

fn contiguous_f32<'a>(storage: &'a CpuStorage, layout: &Layout, op: &str) -> Result<&'a [f32]> {
    let CpuStorage::F32(data) = storage else {
        candle_core::bail!("{op}: only f32 is supported");
    };
    match layout.contiguous_offsets() {
        Some((start, end)) => Ok(&data[start..end]),
        None => candle_core::bail!("{op}: input must be contiguous"),
    }
}

/// GELU with the exact erf form, `0.5 x (1 + erf(x / sqrt 2))`.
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
        let x = contiguous_f32(storage, layout, self.name())?;
        let y: Vec<f32> = x
            .iter()
            .map(|&v| 0.5 * v * (1.0 + candle_core::cpu::erf::erf_f32(v * INV_SQRT_2)))
            .collect();
        Ok((CpuStorage::F32(y), layout.shape().clone()))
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
        let x = contiguous_f32(storage, layout, self.name())?;
        let y: Vec<f32> = x
            .iter()
            .map(|&v| {
                let cdf = 0.5 * (1.0 + candle_core::cpu::erf::erf_f32(v * INV_SQRT_2));
                cdf + v * INV_SQRT_2PI * (-0.5 * v * v).exp()
            })
            .collect();
        Ok((CpuStorage::F32(y), layout.shape().clone()))
    }
}

/// Exact (erf) GELU. f32 inputs use the fused kernel; other dtypes fall back to candle's
/// composite `gelu_erf` (which also has a backward).
pub fn gelu(x: &Tensor) -> Result<Tensor> {
    if x.dtype() == DType::F32 && x.device().is_cpu() {
        x.contiguous()?.apply_op1(GeluErf)
    } else {
        x.gelu_erf()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    #[test]
    fn fused_gelu_matches_composite_in_value_and_gradient() -> Result<()> {
        let data: Vec<f32> = (0..401).map(|i| (i as f32 - 200.0) / 40.0).collect();
        let x = Var::from_vec(data, 401, &Device::Cpu)?;
        let fused = gelu(x.as_tensor())?;
        let composite = x.as_tensor().gelu_erf()?;
        let dv = (&fused - &composite)?.abs()?.max(0)?.to_scalar::<f32>()?;
        assert!(dv < 1e-6, "value mismatch {dv}");
        let w = Tensor::arange(0f32, 401.0, &Device::Cpu)?.affine(0.01, -2.0)?;
        let g_fused = (fused * &w)?.sum_all()?.backward()?;
        let g_comp = (composite * &w)?.sum_all()?.backward()?;
        let a = g_fused.get(x.as_tensor()).expect("fused grad");
        let b = g_comp.get(x.as_tensor()).expect("composite grad");
        let dg = (a - b)?.abs()?.max(0)?.to_scalar::<f32>()?;
        // candle's composite uses 0.398942 for 1/sqrt(2 pi): agreement to ~1e-6 relative.
        assert!(dg < 1e-5, "gradient mismatch {dg}");
        Ok(())
    }
}
