//! Per-channel ops on channel-last tensors — a bias over the last dimension and FiLM
//! modulation `h (1 + gamma) + beta` with one `gamma`, `beta` per (batch item, channel) — as
//! `CustomOp`s whose backward passes sum along contiguous rows.
//!
//! Built from candle's broadcast ops, each of these is one broadcast kernel forward and, in
//! backward, a `sum_keepdim` over the broadcast dimensions, which candle's CPU reduce walks
//! with a stride: in the pixel model's training step those reductions and broadcasts were a
//! fifth of the time when profiled (docs/benchmarks.md). Here forward is one pass and each
//! gradient one pass over the rows. Values equal the composite's (the same f32 operations in
//! the same order); the tests hold both against it.

use candle_core::{CpuStorage, CustomOp2, CustomOp3, Layout, Result, Shape, Tensor};

use super::fused::{contiguous_f32, fused_ok, last_dim};

/// `x + b` with `b` of the last dimension's size.
#[derive(Debug, Clone, Copy)]
struct BiasAdd;

/// Column sums of a `[rows, c]` buffer: the bias gradient.
#[derive(Debug, Clone, Copy)]
struct ColumnSum {
    c: usize,
}

/// `h (1 + gamma) + beta`, `h [B, P, C]` (any rank, batch first, channels last),
/// `gamma`, `beta` with `B C` elements.
#[derive(Debug, Clone, Copy)]
struct Film;

/// `g (1 + gamma)`: FiLM's gradient with respect to `h`.
#[derive(Debug, Clone, Copy)]
struct FilmScale;

/// `[sum_p g h, sum_p g]` per (batch item, channel), as `[B, 2, C]`: FiLM's gradients with
/// respect to `gamma` and `beta`.
#[derive(Debug, Clone, Copy)]
struct FilmParamGrad;

impl CustomOp2 for BiasAdd {
    fn name(&self) -> &'static str {
        "channel-bias-add"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let x = contiguous_f32(s1, l1, self.name())?;
        let b = contiguous_f32(s2, l2, self.name())?;
        let c = last_dim(l1);
        if b.len() != c {
            candle_core::bail!(
                "{}: bias has {} values for {c} channels",
                self.name(),
                b.len()
            );
        }
        let mut out = Vec::with_capacity(x.len());
        for row in x.chunks_exact(c) {
            out.extend(row.iter().zip(b).map(|(&v, &w)| v + w));
        }
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }

    fn bwd(
        &self,
        _x: &Tensor,
        b: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let c = b.elem_count();
        let db = grad
            .contiguous()?
            .apply_op1_no_bwd(&ColumnSum { c })?
            .reshape(b.shape())?;
        Ok((Some(grad.clone()), Some(db)))
    }
}

impl candle_core::CustomOp1 for ColumnSum {
    fn name(&self) -> &'static str {
        "channel-column-sum"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let g = contiguous_f32(storage, layout, self.name())?;
        let mut acc = vec![0f32; self.c];
        for row in g.chunks_exact(self.c) {
            for (a, &v) in acc.iter_mut().zip(row) {
                *a += v;
            }
        }
        Ok((CpuStorage::F32(acc), Shape::from(self.c)))
    }
}

/// `(B, rows per item, C)` of FiLM's operands, checked.
fn film_dims(
    h: &Layout,
    gamma_len: usize,
    beta_len: Option<usize>,
    op: &str,
) -> Result<(usize, usize, usize)> {
    let dims = h.shape().dims();
    let (Some(&b), Some(&c)) = (dims.first(), dims.last()) else {
        candle_core::bail!("{op}: h must have a batch and a channel dimension");
    };
    if dims.len() < 2 || b * c != gamma_len || beta_len.is_some_and(|n| n != b * c) {
        candle_core::bail!("{op}: gamma and beta must hold {b} x {c} values");
    }
    Ok((b, h.shape().elem_count() / (b * c).max(1), c))
}

impl CustomOp3 for Film {
    fn name(&self) -> &'static str {
        "channel-film"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let h = contiguous_f32(s1, l1, self.name())?;
        let gamma = contiguous_f32(s2, l2, self.name())?;
        let beta = contiguous_f32(s3, l3, self.name())?;
        let (b, p, c) = film_dims(l1, gamma.len(), Some(beta.len()), self.name())?;
        let mut out = Vec::with_capacity(h.len());
        for bi in 0..b {
            let scale: Vec<f32> = gamma[bi * c..(bi + 1) * c]
                .iter()
                .map(|g| g + 1.0)
                .collect();
            let shift = &beta[bi * c..(bi + 1) * c];
            for row in h[bi * p * c..(bi + 1) * p * c].chunks_exact(c) {
                out.extend(
                    row.iter()
                        .zip(&scale)
                        .zip(shift)
                        .map(|((&v, &s), &t)| v * s + t),
                );
            }
        }
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }

    fn bwd(
        &self,
        h: &Tensor,
        gamma: &Tensor,
        beta: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let grad = grad.contiguous()?;
        let dh = grad.apply_op2_no_bwd(&gamma.contiguous()?, &FilmScale)?;
        let params = grad.apply_op2_no_bwd(&h.contiguous()?, &FilmParamGrad)?;
        let dgamma = params.narrow(1, 0, 1)?.reshape(gamma.shape())?;
        let dbeta = params.narrow(1, 1, 1)?.reshape(beta.shape())?;
        Ok((Some(dh), Some(dgamma), Some(dbeta)))
    }
}

impl CustomOp2 for FilmScale {
    fn name(&self) -> &'static str {
        "channel-film-scale"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let g = contiguous_f32(s1, l1, self.name())?;
        let gamma = contiguous_f32(s2, l2, self.name())?;
        let (b, p, c) = film_dims(l1, gamma.len(), None, self.name())?;
        let mut out = Vec::with_capacity(g.len());
        for bi in 0..b {
            let scale: Vec<f32> = gamma[bi * c..(bi + 1) * c]
                .iter()
                .map(|v| v + 1.0)
                .collect();
            for row in g[bi * p * c..(bi + 1) * p * c].chunks_exact(c) {
                out.extend(row.iter().zip(&scale).map(|(&v, &s)| v * s));
            }
        }
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }
}

impl CustomOp2 for FilmParamGrad {
    fn name(&self) -> &'static str {
        "channel-film-param-grad"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let g = contiguous_f32(s1, l1, self.name())?;
        let h = contiguous_f32(s2, l2, self.name())?;
        if g.len() != h.len() {
            candle_core::bail!("{}: gradient and input differ in size", self.name());
        }
        let dims = l1.shape().dims();
        let (b, c) = (dims.first().copied().unwrap_or(1), last_dim(l1));
        let (_, p, _) = film_dims(l1, b * c, None, self.name())?;
        let mut out = vec![0f32; b * 2 * c];
        for bi in 0..b {
            let (dgamma, dbeta) = out[bi * 2 * c..(bi + 1) * 2 * c].split_at_mut(c);
            let span = bi * p * c..(bi + 1) * p * c;
            for (gr, hr) in g[span.clone()].chunks_exact(c).zip(h[span].chunks_exact(c)) {
                for (((dg, db), &gv), &hv) in
                    dgamma.iter_mut().zip(dbeta.iter_mut()).zip(gr).zip(hr)
                {
                    *dg += gv * hv;
                    *db += gv;
                }
            }
        }
        Ok((CpuStorage::F32(out), Shape::from((b, 2, c))))
    }
}

/// `x + b` over the last dimension (`b` of that size). f32 on CPU runs the fused kernel; other
/// dtypes and devices the broadcast composite.
pub fn bias_add(x: &Tensor, b: &Tensor) -> Result<Tensor> {
    if fused_ok(x) && fused_ok(b) {
        x.contiguous()?.apply_op2(&b.contiguous()?, BiasAdd)
    } else {
        x.broadcast_add(b)
    }
}

/// FiLM, `h (1 + gamma) + beta`: `h [B, ..., C]` channel-last, `gamma` and `beta` `[B, C]`.
/// f32 on CPU runs the fused kernel; other dtypes and devices the broadcast composite.
pub fn film(h: &Tensor, gamma: &Tensor, beta: &Tensor) -> Result<Tensor> {
    if fused_ok(h) && fused_ok(gamma) && fused_ok(beta) {
        return h
            .contiguous()?
            .apply_op3(&gamma.contiguous()?, &beta.contiguous()?, Film);
    }
    let dims = h.dims();
    let mut shape = vec![1usize; dims.len()];
    shape[0] = dims[0];
    shape[dims.len() - 1] = dims[dims.len() - 1];
    h.broadcast_mul(&(gamma.reshape(shape.as_slice())? + 1.0)?)?
        .broadcast_add(&beta.reshape(shape.as_slice())?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device, Var};

    fn values(n: usize, seed: u32) -> Vec<f32> {
        (0..n)
            .map(|i| {
                let k = (i as u32).wrapping_mul(2_654_435_761).wrapping_add(seed);
                (k % 2001) as f32 / 1000.0 - 1.0
            })
            .collect()
    }

    fn max_diff(a: &Tensor, b: &Tensor) -> Result<f32> {
        (a - b)?.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()
    }

    #[test]
    fn bias_add_matches_the_broadcast_composite_in_value_and_gradients() -> Result<()> {
        let dev = Device::Cpu;
        let x = Var::from_vec(values(5 * 4 * 7, 1), (5, 4, 7), &dev)?;
        let b = Var::from_vec(values(7, 2), 7, &dev)?;
        let w = Tensor::from_vec(values(5 * 4 * 7, 3), (5, 4, 7), &dev)?;
        let fused = bias_add(x.as_tensor(), b.as_tensor())?;
        let composite = x.as_tensor().broadcast_add(b.as_tensor())?;
        assert_eq!(max_diff(&fused, &composite)?, 0.0);
        let gf = (&fused * &w)?.sum_all()?.backward()?;
        let gc = (&composite * &w)?.sum_all()?.backward()?;
        for v in [&x, &b] {
            let (a, c) = (gf.get(v).expect("grad"), gc.get(v).expect("grad"));
            assert_eq!(a.dims(), c.dims());
            assert!(
                max_diff(a, c)? < 1e-5,
                "gradient differs by {}",
                max_diff(a, c)?
            );
        }
        // The bias gradient is the column sum of the upstream gradient, not zero.
        assert!(
            gf.get(&b)
                .expect("grad")
                .abs()?
                .sum_all()?
                .to_scalar::<f32>()?
                > 0.1
        );
        Ok(())
    }

    #[test]
    fn film_matches_the_broadcast_composite_in_value_and_gradients() -> Result<()> {
        let dev = Device::Cpu;
        let (b, hh, ww, c) = (3, 4, 5, 6);
        let h = Var::from_vec(values(b * hh * ww * c, 4), (b, hh, ww, c), &dev)?;
        let gamma = Var::from_vec(values(b * c, 5), (b, c), &dev)?;
        let beta = Var::from_vec(values(b * c, 6), (b, c), &dev)?;
        let w = Tensor::from_vec(values(b * hh * ww * c, 7), (b, hh, ww, c), &dev)?;
        let fused = film(h.as_tensor(), gamma.as_tensor(), beta.as_tensor())?;
        let g4 = (gamma.as_tensor().reshape((b, 1, 1, c))? + 1.0)?;
        let composite = h
            .as_tensor()
            .broadcast_mul(&g4)?
            .broadcast_add(&beta.as_tensor().reshape((b, 1, 1, c))?)?;
        assert!(max_diff(&fused, &composite)? < 1e-6);
        let gf = (&fused * &w)?.sum_all()?.backward()?;
        let gc = (&composite * &w)?.sum_all()?.backward()?;
        for v in [&h, &gamma, &beta] {
            let (a, e) = (gf.get(v).expect("grad"), gc.get(v).expect("grad"));
            assert_eq!(a.dims(), e.dims());
            assert!(
                max_diff(a, e)? < 1e-5,
                "gradient differs by {}",
                max_diff(a, e)?
            );
        }
        // Batch items keep their own parameters: item 1's gamma gradient differs from item 0's.
        let dg = gf.get(&gamma).expect("grad");
        assert!(max_diff(&dg.get(0)?, &dg.get(1)?)? > 1e-3);
        Ok(())
    }

    #[test]
    fn mismatched_film_parameters_are_refused() -> Result<()> {
        let dev = Device::Cpu;
        let h = Tensor::zeros((2, 3, 4), DType::F32, &dev)?;
        let short = Tensor::zeros((2, 3), DType::F32, &dev)?;
        let ok = Tensor::zeros((2, 4), DType::F32, &dev)?;
        let err = film(&h, &short, &ok).unwrap_err();
        assert!(err.to_string().contains("2 x 4"), "{err}");
        Ok(())
    }
}
