//! f32 GEMM through OpenBLAS (feature `openblas`, needs the system `libopenblas`), used by
//! [`super::layers::Linear`] for f32 on the CPU. candle's own GEMM reaches about 60% of
//! OpenBLAS' throughput on this project's 2-core machines, and the linear layers are most of
//! the evaluator's work, so this is where the CPU time goes (see benches/evaluator_speed.rs).

use candle_core::{CpuStorage, CustomOp2, Layout, Shape, Tensor};

const CBLAS_ROW_MAJOR: i32 = 101;
const CBLAS_NO_TRANS: i32 = 111;

#[allow(unsafe_code)]
#[link(name = "openblas")]
unsafe extern "C" {
    fn cblas_sgemm(
        order: i32,
        trans_a: i32,
        trans_b: i32,
        m: i32,
        n: i32,
        k: i32,
        alpha: f32,
        a: *const f32,
        lda: i32,
        b: *const f32,
        ldb: i32,
        beta: f32,
        c: *mut f32,
        ldc: i32,
    );
}

/// `(m, k) x (k, n)` for contiguous row-major f32 operands.
struct Sgemm;

fn slice<'a>(s: &'a CpuStorage, l: &Layout, what: &str) -> candle_core::Result<&'a [f32]> {
    let CpuStorage::F32(v) = s else {
        candle_core::bail!("sgemm: {what} must be f32")
    };
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&v[a..b]),
        None => candle_core::bail!("sgemm: {what} must be contiguous"),
    }
}

impl CustomOp2 for Sgemm {
    fn name(&self) -> &'static str {
        "openblas-sgemm"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (m, k) = l1.shape().dims2()?;
        let (k2, n) = l2.shape().dims2()?;
        if k != k2 {
            candle_core::bail!("sgemm: inner dims {k} and {k2} differ")
        }
        let a = slice(s1, l1, "lhs")?;
        let b = slice(s2, l2, "rhs")?;
        let limit = i32::MAX as usize;
        if m > limit || n > limit || k > limit {
            candle_core::bail!("sgemm: dims ({m}, {k}, {n}) exceed i32")
        }
        let mut c = vec![0f32; m * n];
        if m > 0 && n > 0 {
            // SAFETY: `a` holds m*k, `b` k*n and `c` m*n contiguous row-major f32 values (checked
            // above through the layouts), the leading dimensions equal the row lengths, and
            // cblas_sgemm only reads a, b and writes c within those bounds.
            #[allow(unsafe_code)]
            unsafe {
                cblas_sgemm(
                    CBLAS_ROW_MAJOR,
                    CBLAS_NO_TRANS,
                    CBLAS_NO_TRANS,
                    m as i32,
                    n as i32,
                    k as i32,
                    1.0,
                    a.as_ptr(),
                    k as i32,
                    b.as_ptr(),
                    n as i32,
                    0.0,
                    c.as_mut_ptr(),
                    n as i32,
                );
            }
        }
        Ok((CpuStorage::F32(c), Shape::from((m, n))))
    }
}

/// `a @ b` for 2-D f32 CPU tensors (made contiguous first).
pub fn matmul(a: &Tensor, b: &Tensor) -> candle_core::Result<Tensor> {
    a.contiguous()?.apply_op2_no_bwd(&b.contiguous()?, &Sgemm)
}
