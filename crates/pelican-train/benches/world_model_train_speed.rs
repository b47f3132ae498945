//! The time of one training step (batch 4) of each world-model stage on CPU, for planning
//! training runs: `DitConfig::cpu_small`, clips of 5 latent frames of 8 x 8 tokens (17 RGB
//! frames at 64x64).
//!
//! Run: `cargo bench -p pelican-train --bench world_model_train_speed`. On a machine shared
//! with other jobs, prefix `RAYON_NUM_THREADS=1` (descheduled GEMM worker threads stall).

use std::time::Instant;

use candle_core::Device;
use pelican_models::world_model::DitConfig;
use pelican_models::world_model::flow::randn;
use pelican_train::world_model::{LatentDataset, Stage, TrainConfig, Trainer};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// Repeats per measurement; the fastest is reported (the median alongside).
const REPEATS: usize = 5;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn fastest(v: &[f64]) -> f64 {
    v.iter().copied().fold(f64::INFINITY, f64::min)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    train_steps(&DitConfig::cpu_small(), 5, 8, 8)
}

/// Median time of one optimisation step (batch 4) of each training stage.
fn train_steps(
    cfg: &DitConfig,
    t_lat: usize,
    h: usize,
    w: usize,
) -> Result<(), Box<dyn std::error::Error>> {
    let dev = Device::Cpu;
    let a = cfg.action.as_ref().map_or(28, |x| x.action_dim);
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let n = 8;
    let c = cfg.latent_channels;
    let data = LatentDataset::new(
        randn(&mut rng, &[n, c, t_lat, h, w], &dev)?,
        Some(randn(&mut rng, &[n, 1 + 4 * (t_lat - 1), a], &dev)?),
        Some(randn(&mut rng, &[n, c, t_lat, h, w], &dev)?),
        vec![0; n],
    )?;
    println!(
        "training step, batch 4 ({} tokens per clip):",
        t_lat * h * w
    );
    for stage in [
        Stage::FlowMatching,
        Stage::TeacherForcing,
        Stage::OdeDistillation {
            pairs: 4,
            teacher_substeps: 2,
        },
    ] {
        let dir = std::env::temp_dir().join(format!(
            "pelican-wm-bench-{}-{}",
            std::process::id(),
            stage.name()
        ));
        let _ = std::fs::remove_dir_all(&dir);
        let mut tc = TrainConfig::new(stage.clone(), 4);
        tc.checkpoint_every = 0;
        let mut trainer = Trainer::new(cfg, tc, &dir, None, &dev)?;
        trainer.train_step(&data)?; // warm-up (and, for ODE distillation, pair generation)
        let mut times = Vec::new();
        for _ in 0..REPEATS {
            let start = Instant::now();
            trainer.train_step(&data)?;
            times.push(start.elapsed().as_secs_f64());
        }
        println!(
            "  {:16}: {:.2} s per step ({:.2} median)",
            stage.name(),
            fastest(&times),
            median(times.clone())
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
    Ok(())
}
