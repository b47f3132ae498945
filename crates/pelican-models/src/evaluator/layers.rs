//! Small building blocks shared by the vision and text towers: a linear layer that always runs
//! as one 2-D GEMM, norms that compute in f32 like transformers does, and weight lookup with
//! errors that name the missing tensor.
//!
//! Training: candle's fused `rms_norm`, `softmax_last_dim` and `rotary_emb::rope` kernels (and
//! the OpenBLAS GEMM) have no backward pass and silently cut gradients. Every op here therefore
//! checks whether its operands are part of an autograd graph ([`tracks_grad`]: a `Var` or a
//! tensor derived from one) and then takes a differentiable composite path. Inference tensors
//! never track gradients, so inference keeps the fused kernels and its numbers.

use std::collections::HashMap;

use candle_core::{D, DType, Device, Tensor};

use super::error::EvaluatorError;

/// Whether `t` takes part in an autograd graph (a `Var`, or computed from one). Such tensors
/// must avoid candle's forward-only fused kernels.
pub fn tracks_grad(t: &Tensor) -> bool {
    t.track_op()
}

/// All weights of a model, by their safetensors name, already in the compute dtype.
#[derive(Debug)]
pub struct Weights {
    tensors: HashMap<String, Tensor>,
    dtype: DType,
    device: Device,
}

impl Weights {
    /// Wraps a name -> tensor map; every tensor is converted to `dtype` on `device`.
    pub fn new(
        tensors: HashMap<String, Tensor>,
        dtype: DType,
        device: &Device,
    ) -> Result<Self, EvaluatorError> {
        let mut out = HashMap::with_capacity(tensors.len());
        for (name, t) in tensors {
            out.insert(name, t.to_device(device)?.to_dtype(dtype)?);
        }
        Ok(Self {
            tensors: out,
            dtype,
            device: device.clone(),
        })
    }

    pub fn dtype(&self) -> DType {
        self.dtype
    }

    pub fn device(&self) -> &Device {
        &self.device
    }

    pub fn contains(&self, name: &str) -> bool {
        self.tensors.contains_key(name)
    }

    /// The tensor `name`, checked against the expected shape.
    pub fn get(&self, name: &str, shape: &[usize]) -> Result<Tensor, EvaluatorError> {
        let t = self
            .tensors
            .get(name)
            .ok_or_else(|| EvaluatorError::weight(name, "missing from the checkpoint"))?;
        if t.dims() != shape {
            return Err(EvaluatorError::weight(
                name,
                format!("has shape {:?}, expected {shape:?}", t.dims()),
            ));
        }
        Ok(t.clone())
    }
}

/// `y = x W^T + b` over the last dimension, run as one GEMM on the flattened input.
#[derive(Debug, Clone)]
pub struct Linear {
    weight_t: Tensor,
    bias: Option<Tensor>,
    out_dim: usize,
}

impl Linear {
    /// Loads `{prefix}.weight` (out, in) and, if `bias`, `{prefix}.bias` (out).
    pub fn load(
        w: &Weights,
        prefix: &str,
        in_dim: usize,
        out_dim: usize,
        bias: bool,
    ) -> Result<Self, EvaluatorError> {
        let weight = w.get(&format!("{prefix}.weight"), &[out_dim, in_dim])?;
        let bias = if bias {
            Some(w.get(&format!("{prefix}.bias"), &[out_dim])?)
        } else {
            None
        };
        Ok(Self::from_weight(weight, bias)?)
    }

    /// Builds the layer from a (out, in) weight.
    pub fn from_weight(weight: Tensor, bias: Option<Tensor>) -> candle_core::Result<Self> {
        let out_dim = weight.dim(0)?;
        Ok(Self {
            weight_t: weight.t()?.contiguous()?,
            bias,
            out_dim,
        })
    }

    pub fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let dims = x.dims().to_vec();
        let in_dim = *dims.last().unwrap_or(&0);
        let rows = x.elem_count() / in_dim.max(1);
        let y = gemm(&x.reshape((rows, in_dim))?, &self.weight_t)?;
        let y = match &self.bias {
            Some(b) => y.broadcast_add(b)?,
            None => y,
        };
        let mut out_dims = dims;
        if let Some(last) = out_dims.last_mut() {
            *last = self.out_dim;
        }
        y.reshape(out_dims)
    }
}

/// `a @ b` for 2-D tensors. With the `openblas` feature, CPU GEMMs run in OpenBLAS' f32 SGEMM:
/// f32 directly, bf16 / f16 widened to f32 and the product rounded back (what candle's own
/// reduced-precision CPU GEMM does internally, only faster). Otherwise candle's GEMM.
pub fn gemm(a: &Tensor, b: &Tensor) -> candle_core::Result<Tensor> {
    // The OpenBLAS op is forward-only: operands that train take candle's GEMM.
    #[cfg(feature = "openblas")]
    if a.device().is_cpu() && !tracks_grad(a) && !tracks_grad(b) {
        if a.dtype() == DType::F32 {
            return super::blas::matmul(a, b);
        }
        if matches!(a.dtype(), DType::BF16 | DType::F16) {
            let y = super::blas::matmul(&a.to_dtype(DType::F32)?, &b.to_dtype(DType::F32)?)?;
            return y.to_dtype(a.dtype());
        }
    }
    a.matmul(b)
}

/// RMSNorm as transformers' `Qwen3VLTextRMSNorm`: accumulated in f32,
/// `x / sqrt(mean(x^2) + eps) * weight`, run by candle's fused (row-parallel) kernel, or by the
/// composite [`rms_norm`] when gradients are tracked.
#[derive(Debug, Clone)]
pub struct RmsNorm {
    weight: Tensor,
    eps: f64,
}

impl RmsNorm {
    pub fn load(w: &Weights, name: &str, dim: usize, eps: f64) -> Result<Self, EvaluatorError> {
        Ok(Self {
            weight: w.get(&format!("{name}.weight"), &[dim])?,
            eps,
        })
    }

    pub fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        if tracks_grad(x) || tracks_grad(&self.weight) {
            return rms_norm(x, &self.weight, self.eps);
        }
        candle_nn::ops::rms_norm(&x.contiguous()?, &self.weight, self.eps as f32)
    }
}

/// Differentiable RMSNorm over the last dimension, in f32 like transformers:
/// `weight * (x / sqrt(mean(x^2) + eps))`.
pub fn rms_norm(x: &Tensor, weight: &Tensor, eps: f64) -> candle_core::Result<Tensor> {
    let dtype = x.dtype();
    let xf = x.to_dtype(DType::F32)?;
    let ms = xf.sqr()?.mean_keepdim(D::Minus1)?;
    xf.broadcast_div(&(ms + eps)?.sqrt()?)?
        .to_dtype(dtype)?
        .broadcast_mul(weight)
}

/// Rotate-half rotary embedding of (batch, heads, seq, head_dim) `x` with cos / sin tables of
/// shape (seq, head_dim / 2) or (batch, seq, head_dim / 2): candle's fused kernel, or the
/// differentiable [`rope_composite`] when `x` tracks gradients.
pub fn rope(x: &Tensor, cos: &Tensor, sin: &Tensor) -> candle_core::Result<Tensor> {
    if tracks_grad(x) {
        rope_composite(x, cos, sin)
    } else {
        candle_nn::rotary_emb::rope(x, cos, sin)
    }
}

/// `x * [cos, cos] + rotate_half(x) * [sin, sin]`, built from ops that have a backward pass.
pub fn rope_composite(x: &Tensor, cos: &Tensor, sin: &Tensor) -> candle_core::Result<Tensor> {
    let (b, _, s, d) = x.dims4()?;
    let half = d / 2;
    let table = |t: &Tensor| -> candle_core::Result<Tensor> {
        let rows = match t.rank() {
            2 => t.narrow(0, 0, s)?.unsqueeze(0)?,
            _ => t.narrow(1, 0, s)?,
        };
        let full = Tensor::cat(&[&rows, &rows], D::Minus1)?;
        let lead = full.dim(0)?;
        if lead != 1 && lead != b {
            candle_core::bail!("rope: table batch {lead} differs from {b}");
        }
        full.unsqueeze(1)
    };
    let x1 = x.narrow(D::Minus1, 0, half)?;
    let x2 = x.narrow(D::Minus1, half, d - half)?;
    let rotated = Tensor::cat(&[&x2.neg()?, &x1], D::Minus1)?;
    x.broadcast_mul(&table(cos)?)? + rotated.broadcast_mul(&table(sin)?)?
}

/// Softmax over the last dimension: candle's fused kernel for inference; with gradients, the
/// crate's fused op with an analytic backward when the world-model ops are built, else
/// candle's composite softmax.
fn softmax_last_dim(x: &Tensor) -> candle_core::Result<Tensor> {
    if !tracks_grad(x) {
        return candle_nn::ops::softmax_last_dim(x);
    }
    #[cfg(feature = "world-model")]
    {
        crate::ops::fused::softmax_last_dim(x)
    }
    #[cfg(not(feature = "world-model"))]
    {
        candle_nn::ops::softmax(x, D::Minus1)
    }
}

/// LayerNorm (eps 1e-6 in Qwen3-VL's vision tower), computed in f32 with the two-pass
/// variance (candle's fused kernel uses E[x^2] - E[x]^2, which loses digits on large means).
#[derive(Debug, Clone)]
pub struct LayerNorm {
    weight: Tensor,
    bias: Tensor,
    eps: f64,
}

impl LayerNorm {
    pub fn load(w: &Weights, name: &str, dim: usize, eps: f64) -> Result<Self, EvaluatorError> {
        Ok(Self {
            weight: w.get(&format!("{name}.weight"), &[dim])?,
            bias: w.get(&format!("{name}.bias"), &[dim])?,
            eps,
        })
    }

    pub fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let dtype = x.dtype();
        let xf = x.to_dtype(DType::F32)?;
        let mean = xf.mean_keepdim(candle_core::D::Minus1)?;
        let centred = xf.broadcast_sub(&mean)?;
        let var = centred.sqr()?.mean_keepdim(candle_core::D::Minus1)?;
        let normed = centred.broadcast_div(&(var + self.eps)?.sqrt()?)?;
        let w = self.weight.to_dtype(DType::F32)?;
        let b = self.bias.to_dtype(DType::F32)?;
        normed.broadcast_mul(&w)?.broadcast_add(&b)?.to_dtype(dtype)
    }
}

/// Scaled dot-product attention over (batch, heads, seq, head_dim) tensors with softmax in f32,
/// as transformers' eager attention. `mask` is added to the scores (0 or -inf), broadcast.
pub fn attention(
    q: &Tensor,
    k: &Tensor,
    v: &Tensor,
    mask: Option<&Tensor>,
) -> candle_core::Result<Tensor> {
    let head_dim = q.dim(candle_core::D::Minus1)?;
    let scale = 1.0 / (head_dim as f64).sqrt();
    let scores = (q.matmul(&k.t()?)? * scale)?.to_dtype(DType::F32)?;
    let scores = match mask {
        Some(m) => scores.broadcast_add(m)?,
        None => scores,
    };
    let probs = softmax_last_dim(&scores)?.to_dtype(v.dtype())?;
    probs.matmul(v)
}
