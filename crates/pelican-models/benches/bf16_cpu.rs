//! bf16 against f32 on this CPU (docs/benchmarks.md, "bf16 on CPU"): the evaluator forward of
//! the demo evaluator (models/demo/evaluator, weights and inputs in bf16 vs f32: one
//! sixteen-frame video, last hidden state and q), and the GEMMs of one pixel-model step (the
//! demo pixel_unet's 3x3 convolutions as im2col GEMMs, batch 8; its im2col, LayerNorm and GELU
//! kernels are f32-only, so the whole step has no bf16 path to time). Median of 5 after a
//! warm-up; errors are max |bf16 - f32| over max |f32|.
//!
//! ```text
//! cargo bench -p pelican-models --bench bf16_cpu
//! ```

use std::path::PathBuf;
use std::time::Instant;

use candle_core::{DType, Device, Tensor};
use pelican_models::evaluator::{Checklist, Evaluator, EvaluatorConfig, RgbFrame};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

fn time<T>(repeats: usize, mut f: impl FnMut() -> T) -> (f64, T) {
    let mut out = f();
    let mut s = Vec::new();
    for _ in 0..repeats {
        let t0 = Instant::now();
        out = f();
        s.push(t0.elapsed().as_secs_f64());
    }
    (median(s), out)
}

fn rel_err(a: &Tensor, b: &Tensor) -> f64 {
    let a = a.to_dtype(DType::F32).unwrap().flatten_all().unwrap();
    let b = b.to_dtype(DType::F32).unwrap().flatten_all().unwrap();
    let scale = a.abs().unwrap().max(0).unwrap().to_scalar::<f32>().unwrap() as f64;
    let diff = (a - b)
        .unwrap()
        .abs()
        .unwrap()
        .max(0)
        .unwrap()
        .to_scalar::<f32>()
        .unwrap() as f64;
    diff / scale.max(1e-12)
}

fn evaluator() {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../models/demo/evaluator");
    if !dir.join("model.safetensors").is_file() {
        println!("evaluator: {} missing, skipped", dir.display());
        return;
    }
    let frames: Vec<RgbFrame> = (0..16)
        .map(|t| {
            let px: Vec<u8> = (0..64 * 64 * 3)
                .map(|i| ((i * 7 + t * 13) % 251) as u8)
                .collect();
            RgbFrame::new(64, 64, px).unwrap()
        })
        .collect();
    let videos = vec![frames];
    let checklist = Checklist::default();
    let mut results = Vec::new();
    for dtype in [DType::F32, DType::BF16] {
        let config: EvaluatorConfig =
            serde_json::from_str(&std::fs::read_to_string(dir.join("evaluator.json")).unwrap())
                .unwrap_or_default();
        let ev = Evaluator::load(&dir, None, &dir, config, dtype, &Device::Cpu).unwrap();
        let (s, hidden) = time(5, || {
            ev.last_hidden(&videos, "pick up the cube", &checklist, true)
                .unwrap()
        });
        let q = ev
            .score(&videos, "pick up the cube", &checklist, &Default::default())
            .unwrap()[0]
            .q;
        results.push((dtype, s, hidden, q));
    }
    let (f, b) = (&results[0], &results[1]);
    println!(
        "evaluator forward (demo evaluator, 1 video x 16 frames): f32 {:.3} s, bf16 {:.3} s, bf16/f32 time {:.2}x, hidden rel err {:.2e}, |dq| {:.2e}",
        f.1,
        b.1,
        b.1 / f.1,
        rel_err(&f.2, &b.2),
        (f.3 - b.3).abs()
    );
}

fn pixel_gemms() {
    // The demo pixel_unet: work 32, channels [24, 48, 96], one block per level and mid block.
    let b = 8usize;
    let convs: [(usize, usize, usize); 10] = [
        (32, 9, 24),  // stem
        (32, 24, 24), // level0 down conv1, conv2
        (32, 24, 24),
        (16, 48, 48), // level1 down
        (16, 48, 48),
        (8, 96, 96), // level2 down, mid, up
        (8, 96, 96),
        (16, 96, 48), // level1 up conv1 (skip + upsampled)
        (32, 48, 24), // level0 up conv1
        (32, 24, 3),  // head
    ];
    let dev = Device::Cpu;
    let mut f32_s = 0.0;
    let mut bf16_s = 0.0;
    let mut worst = 0f64;
    for (r, c_in, c_out) in convs {
        let m = b * r * r;
        let k = 9 * c_in;
        let x = Tensor::randn(0f32, 1.0, (m, k), &dev).unwrap();
        let w = Tensor::randn(0f32, (1.0 / k as f64).sqrt() as f32, (k, c_out), &dev).unwrap();
        let (xb, wb) = (
            x.to_dtype(DType::BF16).unwrap(),
            w.to_dtype(DType::BF16).unwrap(),
        );
        let (tf, yf) = time(5, || x.matmul(&w).unwrap());
        // What a bf16 step would pay: the bf16 GEMM on bf16 operands.
        let (tb, yb) = time(5, || xb.matmul(&wb).unwrap());
        f32_s += tf;
        bf16_s += tb;
        worst = worst.max(rel_err(&yf, &yb));
    }
    // Counted twice where the real step runs the block twice (level0 and level1 up conv2 and
    // the level2 up block are of the shapes above): a lower bound of the step's GEMM time.
    println!(
        "pixel step GEMMs (demo pixel_unet, batch 8, 10 conv shapes): f32 {:.2} ms, bf16 {:.2} ms, bf16/f32 time {:.2}x, max rel err {:.2e}",
        f32_s * 1e3,
        bf16_s * 1e3,
        bf16_s / f32_s,
        worst
    );
}

fn main() {
    println!(
        "threads: {}",
        std::thread::available_parallelism().map_or(0, |n| n.get())
    );
    pixel_gemms();
    evaluator();
}
