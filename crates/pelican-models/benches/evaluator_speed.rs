//! Evaluator speed: score a batch of 8 sixteen-frame videos with a mid-size random Qwen3-VL
//! (4 text layers of width 1024, 4 vision layers of width 512) in candle and in transformers,
//! on the same weights and the same processed inputs, and print the ratios.
//!
//! ```text
//! PELICAN_BENCH_PYTHON=/work/venvs/evaluator/bin/python \
//!   cargo bench -p pelican-models --no-default-features --features evaluator --bench evaluator_speed
//! ```
//! The Python side (`tools/fixtures/evaluator/bench_transformers.py`) builds the model folder
//! and inputs and times transformers first; this binary then loads that folder. Ratios are
//! transformers seconds / candle seconds (above 1: candle is faster).

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use candle_core::{DType, Device, IndexOp, Tensor};
use pelican_models::evaluator::forward_io::read_inputs;
use pelican_models::evaluator::scoring::shared_text_prefix;
use pelican_models::evaluator::{ModelInputs, Qwen3VlModel};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

/// CPU seconds (user + system, all threads) of this process, from /proc/self/stat.
fn cpu_seconds() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    // fields after the parenthesised command name; utime and stime are fields 14 and 15
    let rest = stat.rsplit_once(')').map_or("", |(_, r)| r);
    let f: Vec<f64> = rest
        .split_whitespace()
        .filter_map(|x| x.parse().ok())
        .collect();
    // rest starts at field 3 (state, not numeric, skipped by the filter), so utime = f[10]
    let ticks = f.get(10).copied().unwrap_or(f64::NAN) + f.get(11).copied().unwrap_or(f64::NAN);
    ticks / 100.0 // USER_HZ is 100 on Linux
}

/// Median wall and CPU seconds of `repeats` runs after one warm-up, and the last output.
fn time<T>(repeats: usize, mut f: impl FnMut() -> T) -> ((f64, f64), T) {
    let mut out = f(); // warm-up
    let mut wall = Vec::with_capacity(repeats);
    let mut cpu = Vec::with_capacity(repeats);
    for _ in 0..repeats {
        let (t0, c0) = (Instant::now(), cpu_seconds());
        out = f();
        wall.push(t0.elapsed().as_secs_f64());
        cpu.push(cpu_seconds() - c0);
    }
    ((median(wall), median(cpu)), out)
}

/// Hidden state of every row's last token (all rows have the same length here).
fn last_rows(hidden: &Tensor) -> Tensor {
    let (b, s, _) = hidden.dims3().expect("hidden is 3-D");
    let rows: Vec<Tensor> = (0..b).map(|i| hidden.i((i, s - 1)).expect("row")).collect();
    Tensor::stack(&rows, 0)
        .expect("stack")
        .to_dtype(DType::F32)
        .expect("f32")
}

fn max_diff(a: &Tensor, b: &[Vec<f64>]) -> f64 {
    let a: Vec<Vec<f32>> = a.to_vec2().expect("2-D");
    a.iter()
        .zip(b)
        .flat_map(|(x, y)| x.iter().zip(y).map(|(p, q)| (f64::from(*p) - q).abs()))
        .fold(0.0, f64::max)
}

fn main() {
    let repo = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
    let dir = std::env::var("PELICAN_EVAL_BENCH_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|_| std::env::temp_dir().join("pelican-evaluator-bench"));
    let repeats: usize = std::env::var("PELICAN_BENCH_REPEATS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(3);
    let python = std::env::var("PELICAN_BENCH_PYTHON").unwrap_or_else(|_| "python3".into());
    let script = repo.join("tools/fixtures/evaluator/bench_transformers.py");
    println!("transformers baseline: {python} {}", script.display());
    let reuse =
        std::env::var("PELICAN_BENCH_REUSE").is_ok() && dir.join("transformers.json").exists();
    let status = if reuse {
        println!("reusing the transformers timings in {}", dir.display());
        Command::new("true").status()
    } else {
        Command::new(&python)
            .arg(&script)
            .arg(&dir)
            .arg("--repeats")
            .arg(repeats.to_string())
            .status()
    };
    match status {
        Ok(s) if s.success() => {}
        other => {
            eprintln!(
                "the transformers baseline did not run ({other:?}); set PELICAN_BENCH_PYTHON to a venv with tools/fixtures/evaluator/requirements.txt"
            );
            std::process::exit(2);
        }
    }
    let baseline: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("transformers.json")).expect("transformers.json"),
    )
    .expect("json");
    let inputs = read_inputs(&dir.join("inputs.safetensors")).expect("inputs");
    let threads = candle_core::utils::get_num_threads();
    println!(
        "batch {} x {} frames, seq {} tokens, candle threads {threads}, torch threads {}",
        baseline["batch"], baseline["frames"], baseline["seq_len"], baseline["threads"]
    );
    println!(
        "| dtype, clock | transformers s | candle full s | ratio | candle shared-prefix s | ratio | candle vision s | candle text s | max|diff| last hidden |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    let only = std::env::var("PELICAN_BENCH_DTYPES").unwrap_or_else(|_| "f32,bf16".into());
    for (name, dtype) in [("f32", DType::F32), ("bf16", DType::BF16)] {
        if only.split(',').any(|d| d == name) {
            bench_dtype(&dir, name, dtype, &inputs, &baseline, repeats);
        }
    }
}

fn bench_dtype(
    dir: &Path,
    name: &str,
    dtype: DType,
    inputs: &ModelInputs,
    baseline: &serde_json::Value,
    repeats: usize,
) {
    let device = Device::Cpu;
    let model = match Qwen3VlModel::load(&dir.join("model"), None, dtype, &device) {
        Ok((m, _)) => m,
        Err(e) => {
            println!("| {name} | - | load failed: {e} |");
            return;
        }
    };
    let cfg = model.config().clone();
    let prefix = shared_text_prefix(&inputs.input_ids, cfg.image_token_id, cfg.video_token_id);
    let ((shared_s, shared_cpu), shared) = time(repeats, || {
        model
            .forward_with_prefix(inputs, prefix)
            .expect("forward_with_prefix")
    });
    let ((full_s, full_cpu), full) = time(repeats, || model.forward(inputs).expect("forward"));
    let pixels = inputs.pixel_values_videos.as_ref().expect("videos");
    let ((vision_s, _), _) = time(repeats, || {
        model
            .vision()
            .forward(pixels, &inputs.video_grid_thw, "pixel_values_videos")
            .expect("vision")
    });
    let t_full = last_rows(&full);
    let t_shared = last_rows(&shared);
    let reference: Vec<Vec<f64>> =
        serde_json::from_value(baseline[format!("{name}_last_hidden")].clone()).unwrap_or_default();
    let diff = max_diff(&t_full, &reference).max(max_diff(&t_shared, &reference));
    let hf = baseline[format!("{name}_seconds")]
        .as_f64()
        .unwrap_or(f64::NAN);
    let hf_cpu = baseline[format!("{name}_cpu_seconds")]
        .as_f64()
        .unwrap_or(f64::NAN);
    println!(
        "| {name} wall | {hf:.3} | {full_s:.3} | {:.2}x | {shared_s:.3} | {:.2}x | {vision_s:.3} | {:.3} | {diff:.2e} |",
        hf / full_s,
        hf / shared_s,
        full_s - vision_s,
    );
    println!(
        "| {name} cpu | {hf_cpu:.3} | {full_cpu:.3} | {:.2}x | {shared_cpu:.3} | {:.2}x | | | |",
        hf_cpu / full_cpu,
        hf_cpu / shared_cpu,
    );
    println!(
        "  (shared prefix: {prefix} of {} tokens per row)",
        inputs.input_ids[0].len()
    );
}
