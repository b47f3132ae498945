//! World-model rollout speed on CPU (report Sec. 3.4: "5.67x over the 35-step model").
//!
//! CPU preset (`DitConfig::cpu_small`, ~5M parameters), a 17-frame 64x64 clip (5 latent frames
//! of 8 x 8 tokens). Measures, in one process:
//! 1. the 35-step bidirectional Euler sampler (baseline) vs the 4-step causal student with the
//!    KV cache, for the same clip, one candidate;
//! 2. the causal student's latency for M = 1, 2, 4, 8, 10 candidates sharing the first frame.
//!
//! The time of one training step of each stage is `pelican-train`'s `world_model_train_speed`.
//!
//! Run: `cargo bench -p pelican-models --no-default-features --features world-model --bench
//! world_model_speed`.
//! On a machine shared with other jobs, prefix `RAYON_NUM_THREADS=1`: multi-threaded GEMMs stall
//! when their worker threads are descheduled (measured 3x slower training steps and superlinear
//! batch scaling with the default two threads on the shared 2-core machine).

use std::time::Instant;

use candle_core::Device;
use pelican_models::world_model::causal::ChunkSolver;
use pelican_models::world_model::flow::randn;
use pelican_models::world_model::rollout::{
    CandidateActions, RolloutMode, RolloutOptions, RolloutRequest, rollout,
};
use pelican_models::world_model::{DitConfig, Params, TextInput, WorldModel};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// Repeats per measurement; the fastest is reported, the best estimate of the uncontended time
/// on a shared machine (the median is printed alongside).
const REPEATS: usize = 5;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn fastest(v: &[f64]) -> f64 {
    v.iter().copied().fold(f64::INFINITY, f64::min)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let dev = Device::Cpu;
    let cfg = DitConfig::cpu_small();
    let params = Params::new(7, &dev);
    let model = WorldModel::new(&cfg, &params)?;
    let counts = pelican_models::world_model::parameter_report(&cfg)?;
    println!(
        "model: cpu_small, {} parameters ({} active per token)",
        counts.moe.total, counts.moe.active
    );
    let (c, t_lat, h, w) = (cfg.latent_channels, 5usize, 8usize, 8usize);
    let a = cfg.action.as_ref().map_or(28, |x| x.action_dim);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let first = randn(&mut rng, &[c, 1, h, w], &dev)?;
    let state = randn(&mut rng, &[1, a], &dev)?;
    let video0 = randn(&mut rng, &[c, 1, h, w], &dev)?;
    let candidates: Vec<CandidateActions> = (0..10)
        .map(
            |_| -> Result<CandidateActions, Box<dyn std::error::Error>> {
                let rest = randn(&mut rng, &[4 * (t_lat - 1), a], &dev)?;
                let vid = randn(&mut rng, &[c, t_lat - 1, h, w], &dev)?;
                Ok(CandidateActions {
                    values: Some(candle_core::Tensor::cat(&[&state, &rest], 0)?),
                    video_latents: Some(candle_core::Tensor::cat(&[&video0, &vid], 1)?),
                })
            },
        )
        .collect::<Result<_, _>>()?;
    let text = TextInput::Tasks(vec![0]);
    let run = |mode: RolloutMode, m: usize| -> Result<(f64, usize), Box<dyn std::error::Error>> {
        let req = RolloutRequest {
            first_latent: &first,
            candidates: &candidates[..m],
            text: &text,
            latent_frames: t_lat,
            seed: 3,
        };
        let opts = RolloutOptions {
            mode,
            max_batch: 10,
            ..Default::default()
        };
        let start = Instant::now();
        let stats = rollout(&model, None, &req, &opts, &mut |_| Ok(()))?;
        Ok((start.elapsed().as_secs_f64(), stats.network_passes))
    };
    let causal = RolloutMode::Causal {
        solver: ChunkSolver::student(),
        window: None,
    };
    let bidir = RolloutMode::Bidirectional {
        steps: 35,
        shift: 5.0,
    };
    // Warm-up.
    run(causal.clone(), 1)?;
    let mut tb = Vec::new();
    let mut tc = Vec::new();
    let (mut pb, mut pc) = (0, 0);
    for _ in 0..REPEATS {
        let (t, p) = run(bidir.clone(), 1)?;
        tb.push(t);
        pb = p;
        let (t, p) = run(causal.clone(), 1)?;
        tc.push(t);
        pc = p;
    }
    let (b, cz) = (fastest(&tb), fastest(&tc));
    println!(
        "clip: {t_lat} latent frames x {h}x{w} tokens (17 RGB frames at 64x64); fastest of {REPEATS} (median)"
    );
    println!(
        "35-step bidirectional: {:.3} s ({:.3}) ({pb} passes over {} tokens)",
        b,
        median(tb.clone()),
        t_lat * h * w
    );
    println!(
        "4-step causal + KV cache: {:.3} s ({:.3}) ({pc} passes over {} tokens each)",
        cz,
        median(tc.clone()),
        h * w
    );
    println!(
        "speed-up: {:.2}x fastest, {:.2}x median (report: 5.67x; target >= 8x)",
        b / cz,
        median(tb) / median(tc)
    );
    println!("candidates (causal 4-step, shared first-frame prefill, one batch):");
    let mut base = 0.0;
    for m in [1usize, 2, 4, 8, 10] {
        let times = (0..REPEATS)
            .map(|_| run(causal.clone(), m).map(|x| x.0))
            .collect::<Result<Vec<_>, _>>()?;
        let t = fastest(&times);
        if m == 1 {
            base = t;
        }
        println!(
            "  M = {m:2}: {:.3} s total ({:.3} median), {:.3} s per candidate, {:.2}x the M = 1 time",
            t,
            median(times),
            t / m as f64,
            t / base
        );
    }
    Ok(())
}
