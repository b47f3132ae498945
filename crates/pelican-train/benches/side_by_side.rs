//! The Rust half of the side-by-side benchmark (issue 15, item 2): the same shapes as
//! `tools/bench/side_by_side.py` times on the PyTorch twin (`tools/fixtures/world_model/twin`),
//! printed as one JSON object on the last line of stdout. The script runs this binary once per
//! thread count (`RAYON_NUM_THREADS`, which candle's CPU matmul follows) and builds the table;
//! run it through the script, not alone:
//!
//! ```text
//! /work/venvs/worldmodel/bin/python tools/bench/side_by_side.py
//! ```
//!
//! Measured (median wall and CPU seconds of `--repeats` runs after one warm-up):
//! - f32 GEMMs of the models' sizes (`Tensor::matmul`), for the peak of candle on this CPU;
//! - one flow-matching training step of the DiT (forward, loss, backward, AdamW, EMA: the
//!   `Trainer`'s step) at the `cpu_small` preset (patch 1, 4 clips x 320 tokens) and at the
//!   demo's config (`models/demo/world_model_dit/config.json`, patch 2, batch 8);
//! - one training step of the pixel_unet (batch 16 at the demo's size);
//! - rollouts of the demo checkpoints: the DiT's 4-step causal student at M = 1 and 10, its
//!   35-step bidirectional sampler at M = 1, the pixel model at M = 1 and 10;
//! - the evaluator's f32 scoring forward on the folder `bench_transformers.py` wrote.

use std::path::{Path, PathBuf};
use std::time::Instant;

use candle_core::{DType, Device, Tensor, Var};
use pelican_models::pixel::{
    PixelCandidate, PixelConfig, PixelRolloutOptions, PixelRolloutRequest, PixelWorldModel,
};
use pelican_models::world_model::causal::ChunkSolver;
use pelican_models::world_model::checkpoint::read_config;
use pelican_models::world_model::flow::randn;
use pelican_models::world_model::rollout::{
    CandidateActions, RolloutMode, RolloutOptions, RolloutRequest, rollout,
};
use pelican_models::world_model::{DitConfig, TextInput, load_model};
use pelican_train::world_model::{AdamW, AdamWConfig, LatentDataset, Stage, TrainConfig, Trainer};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::{Value, json};

#[path = "../../pelican-models/tests/support/device.rs"]
mod device;

type Res<T> = Result<T, Box<dyn std::error::Error>>;

/// RGB frames per clip of the simulator (17 at 64 x 64: 5 latent frames of 8 x 8).
const CLIP_FRAMES: usize = 17;
const LATENT_FRAMES: usize = 5;
const LATENT_HW: usize = 8;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// CPU seconds (user + system, all threads) of this process, from /proc/self/stat.
fn cpu_seconds() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let rest = stat.rsplit_once(')').map_or("", |(_, r)| r);
    let f: Vec<f64> = rest
        .split_whitespace()
        .filter_map(|x| x.parse().ok())
        .collect();
    // fields from 3 on; the state letter is skipped by the filter, so utime is f[10]
    (f.get(10).copied().unwrap_or(f64::NAN) + f.get(11).copied().unwrap_or(f64::NAN)) / 100.0
}

/// One warm-up, then `repeats` timed runs: median wall and CPU seconds and every wall time.
/// Each run ends when `dev` has finished its queued work (a GPU runs kernels asynchronously).
fn time(dev: &Device, repeats: usize, mut f: impl FnMut() -> Res<()>) -> Res<Value> {
    f()?;
    dev.synchronize()?;
    let (mut wall, mut cpu) = (Vec::new(), Vec::new());
    for _ in 0..repeats {
        let (t0, c0) = (Instant::now(), cpu_seconds());
        f()?;
        dev.synchronize()?;
        wall.push(t0.elapsed().as_secs_f64());
        cpu.push(cpu_seconds() - c0);
    }
    Ok(json!({
        "seconds": median(wall.clone()),
        "cpu_seconds": median(cpu),
        "all": wall,
    }))
}

struct Args {
    repeats: usize,
    only: Option<Vec<String>>,
    repo: PathBuf,
    eval_dir: Option<PathBuf>,
    /// `cpu` (the side-by-side script) or `cuda:N` (tools/gpu/check.sh, a CUDA build).
    device: String,
}

fn args() -> Args {
    let mut a = Args {
        repeats: 5,
        only: None,
        repo: PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../.."),
        eval_dir: None,
        device: "cpu".into(),
    };
    let mut it = std::env::args().skip(1);
    while let Some(x) = it.next() {
        match x.as_str() {
            "--repeats" => a.repeats = it.next().and_then(|s| s.parse().ok()).unwrap_or(5),
            "--only" => a.only = it.next().map(|s| s.split(',').map(str::to_owned).collect()),
            "--eval-dir" => a.eval_dir = it.next().map(PathBuf::from),
            "--repo" => a.repo = it.next().map(PathBuf::from).unwrap_or(a.repo),
            "--device" => a.device = it.next().unwrap_or_default(),
            // cargo bench passes --bench; anything else is ignored too
            _ => {}
        }
    }
    a
}

fn wanted(a: &Args, name: &str) -> bool {
    a.only
        .as_ref()
        .is_none_or(|o| o.iter().any(|x| name.starts_with(x.as_str())))
}

/// The GEMMs of the models: `[m, k] x [k, n]`, named as in the script.
pub const GEMMS: [(&str, usize, usize, usize); 6] = [
    ("dit_train_qkv", 1280, 128, 128),
    ("dit_train_ffn", 1280, 128, 512),
    ("dit_rollout_m10", 160, 128, 128),
    ("pixel_level0", 16384, 216, 24),
    ("pixel_level2", 1024, 864, 96),
    ("square_1024", 1024, 1024, 1024),
];

fn gemms(dev: &Device) -> Res<Value> {
    let mut out = Vec::new();
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for (name, m, k, n) in GEMMS {
        let a = randn(&mut rng, &[m, k], dev)?;
        let b = randn(&mut rng, &[k, n], dev)?;
        a.matmul(&b)?;
        dev.synchronize()?;
        // calls per sample: about 0.1 s of work
        let t0 = Instant::now();
        a.matmul(&b)?;
        dev.synchronize()?;
        let once = t0.elapsed().as_secs_f64().max(1e-6);
        let calls = ((0.1 / once) as usize).clamp(1, 10_000);
        let mut per = Vec::new();
        for _ in 0..5 {
            let t0 = Instant::now();
            for _ in 0..calls {
                a.matmul(&b)?;
            }
            dev.synchronize()?;
            per.push(t0.elapsed().as_secs_f64() / calls as f64);
        }
        let s = median(per);
        out.push(json!({
            "name": name, "m": m, "k": k, "n": n, "seconds": s,
            "gflops": 2.0 * (m * k * n) as f64 / s / 1e9,
        }));
    }
    Ok(Value::Array(out))
}

/// A random latent dataset of `n` clips at `cfg`'s sizes (5 latent frames of 8 x 8).
fn dataset(cfg: &DitConfig, n: usize, dev: &Device) -> Res<LatentDataset> {
    let a = cfg.action.as_ref().map_or(28, |x| x.action_dim);
    let c = cfg.latent_channels;
    let (t, h) = (LATENT_FRAMES, LATENT_HW);
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    Ok(LatentDataset::new(
        randn(&mut rng, &[n, c, t, h, h], dev)?,
        Some(randn(&mut rng, &[n, CLIP_FRAMES, a], dev)?),
        Some(randn(&mut rng, &[n, c, t, h, h], dev)?),
        vec![0; n],
    )?)
}

/// The `Trainer`'s flow-matching step (seeded initialisation at `cfg`).
fn dit_train(cfg: &DitConfig, batch: usize, repeats: usize, dev: &Device) -> Res<Value> {
    let data = dataset(cfg, 2 * batch, dev)?;
    let dir = std::env::temp_dir().join(format!(
        "pelican-side-by-side-{}-{}-{batch}",
        std::process::id(),
        cfg.patch_spatial
    ));
    let _ = std::fs::remove_dir_all(&dir);
    let mut tc = TrainConfig::new(Stage::FlowMatching, 1_000_000);
    tc.batch_size = batch;
    tc.checkpoint_every = 0;
    let mut trainer = Trainer::new(cfg, tc, &dir, None, dev)?;
    let r = time(dev, repeats, || {
        trainer.train_step(&data)?;
        Ok(())
    });
    let _ = std::fs::remove_dir_all(&dir);
    let p = cfg.patch_spatial;
    let tokens = LATENT_FRAMES * (LATENT_HW / p) * (LATENT_HW / p);
    let mut r = r?;
    r["batch"] = json!(batch);
    r["tokens_per_clip"] = json!(tokens);
    r["patch_spatial"] = json!(p);
    Ok(r)
}

/// One training step of the pixel_unet: the trainer's weighted squared error of one
/// teacher-forced step on a random batch, backward, AdamW (docs/ARCHITECTURE.md,
/// "Pixel-space world model").
fn pixel_train(cfg: &PixelConfig, batch: usize, repeats: usize, dev: &Device) -> Res<Value> {
    let (varmap, net) = pelican_train::pixel::init_network(cfg, 1, dev)?;
    let mut vars: Vec<(String, Var)> = varmap
        .data()
        .lock()
        .map_err(|_| "variable map lock poisoned")?
        .iter()
        .map(|(k, v)| (k.clone(), v.clone()))
        .collect();
    vars.sort_by(|a, b| a.0.cmp(&b.0));
    let mut opt = AdamW::new(
        vars,
        AdamWConfig {
            lr: 2e-3,
            weight_decay: 1e-4,
            warmup_steps: 0,
            max_grad_norm: 1.0,
            ..AdamWConfig::default()
        },
    )?;
    let r = cfg.work_size;
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let inputs = randn(&mut rng, &[batch, r, r, 9], dev)?;
    let joints = randn(&mut rng, &[batch, 3 * cfg.action_dim], dev)?;
    let target = randn(&mut rng, &[batch, r, r, 3], dev)?;
    let w: Vec<f32> = (0..batch * r * r)
        .map(|_| {
            if rng.random::<f32>() < 0.05 {
                21.0
            } else {
                1.0
            }
        })
        .collect();
    let weight = Tensor::from_vec(w, (batch, r, r, 1), dev)?;
    let tasks = Tensor::zeros(batch, DType::U32, dev)?;
    let mut out = time(dev, repeats, || {
        let pred = net.step(&inputs, &joints, &tasks)?;
        let err = (&pred - &target)?.sqr()?.broadcast_mul(&weight)?;
        let loss = err.sum_all()?.div(&(weight.sum_all()? * 3.0)?)?;
        let grads = loss.backward()?;
        opt.step(&grads)?;
        Ok(())
    })?;
    out["batch"] = json!(batch);
    Ok(out)
}

/// The demo DiT's rollouts: `mode` for M candidates sharing the first frame and its
/// conditions (the served Best-of-M), one batch of up to 10.
fn dit_rollout(dir: &Path, repeats: usize, dev: &Device) -> Res<Vec<(String, Value)>> {
    let model = load_model(dir, dev, false)?;
    let cfg = model.config().clone();
    let (c, h) = (cfg.latent_channels, LATENT_HW);
    let a = cfg.action.as_ref().map_or(28, |x| x.action_dim);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let first = randn(&mut rng, &[c, 1, h, h], dev)?;
    let state = randn(&mut rng, &[1, a], dev)?;
    let video0 = randn(&mut rng, &[c, 1, h, h], dev)?;
    let candidates: Vec<CandidateActions> = (0..10)
        .map(|_| -> Res<CandidateActions> {
            let rest = randn(&mut rng, &[CLIP_FRAMES - 1, a], dev)?;
            let vid = randn(&mut rng, &[c, LATENT_FRAMES - 1, h, h], dev)?;
            Ok(CandidateActions {
                values: Some(Tensor::cat(&[&state, &rest], 0)?),
                video_latents: Some(Tensor::cat(&[&video0, &vid], 1)?),
            })
        })
        .collect::<Res<_>>()?;
    let text = TextInput::Tasks(vec![0]);
    let causal = RolloutMode::Causal {
        solver: ChunkSolver::student(),
        window: None,
    };
    let teacher = RolloutMode::Bidirectional {
        steps: 35,
        shift: 5.0,
    };
    let mut out = Vec::new();
    for (name, mode, m) in [
        ("dit_student_m1", &causal, 1usize),
        ("dit_student_m10", &causal, 10),
        ("dit_teacher35_m1", &teacher, 1),
    ] {
        let req = RolloutRequest {
            first_latent: &first,
            candidates: &candidates[..m],
            text: &text,
            latent_frames: LATENT_FRAMES,
            seed: 3,
        };
        let opts = RolloutOptions {
            mode: mode.clone(),
            max_batch: 10,
            ..Default::default()
        };
        let mut passes = 0;
        let mut r = time(dev, repeats, || {
            passes = rollout(&model, None, &req, &opts, &mut |_| Ok(()))?.network_passes;
            Ok(())
        })?;
        r["candidates"] = json!(m);
        r["network_passes"] = json!(passes);
        eprintln!(
            "  {name}: {:.3} s",
            r["seconds"].as_f64().unwrap_or(f64::NAN)
        );
        out.push((name.to_owned(), r));
    }
    Ok(out)
}

/// The demo pixel model's rollout of `CLIP_FRAMES` frames for M = 1 and 10 (one batch).
fn pixel_rollout(dir: &Path, repeats: usize, dev: &Device) -> Res<Vec<(String, Value)>> {
    let model = PixelWorldModel::load(dir, dev)?;
    let cfg = model.config().clone();
    let (s, a, f) = (cfg.frame_size, cfg.action_dim, CLIP_FRAMES);
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let first: Vec<u8> = (0..s * s * 3).map(|_| rng.random()).collect();
    let videos: Vec<Vec<u8>> = (0..10)
        .map(|_| (0..f * s * s * 3).map(|_| rng.random()).collect())
        .collect();
    let joints: Vec<Vec<f32>> = (0..10)
        .map(|_| (0..f * a).map(|_| rng.random::<f32>() - 0.5).collect())
        .collect();
    let cands: Vec<PixelCandidate<'_>> = videos
        .iter()
        .zip(&joints)
        .map(|(v, j)| PixelCandidate {
            action_video: v,
            joints: j,
        })
        .collect();
    let mut out = Vec::new();
    for m in [1usize, 10] {
        let req = PixelRolloutRequest {
            first_frame: &first,
            candidates: &cands[..m],
            frames: f,
            task: 0,
        };
        let opts = PixelRolloutOptions {
            max_batch: 10,
            ..Default::default()
        };
        let mut r = time(dev, repeats, || {
            model.rollout(&req, &opts, &mut |_| Ok(()))?;
            Ok(())
        })?;
        r["candidates"] = json!(m);
        eprintln!(
            "  pixel_m{m}: {:.3} s",
            r["seconds"].as_f64().unwrap_or(f64::NAN)
        );
        out.push((format!("pixel_rollout_m{m}"), r));
    }
    Ok(out)
}

/// The evaluator's f32 scoring forward (final hidden states, no LM head) on the model folder
/// and inputs written by `tools/fixtures/evaluator/bench_transformers.py`.
fn evaluator(dir: &Path, repeats: usize, dev: &Device) -> Res<Value> {
    use pelican_models::evaluator::Qwen3VlModel;
    use pelican_models::evaluator::forward_io::read_inputs;
    let inputs = read_inputs(&dir.join("inputs.safetensors"))?;
    let (model, _) = Qwen3VlModel::load(&dir.join("model"), None, DType::F32, dev)?;
    time(dev, repeats, || {
        model.forward(&inputs)?;
        Ok(())
    })
}

fn main() -> Res<()> {
    let a = args();
    let dev = device::parse_device(&a.device).map_err(|e| format!("--device {e}"))?;
    let mut out = serde_json::Map::new();
    out.insert(
        "threads".into(),
        json!(candle_core::utils::get_num_threads()),
    );
    out.insert("repeats".into(), json!(a.repeats));
    out.insert("device".into(), json!(a.device));
    let demo_dit = a.repo.join("models/demo/world_model_dit");
    let demo_pixel = a.repo.join("models/demo/world_model");
    if wanted(&a, "gemm") {
        eprintln!("rust: gemm");
        out.insert("gemm".into(), gemms(&dev)?);
    }
    if wanted(&a, "dit_train") {
        let demo = read_config(&demo_dit)?;
        // The issue's figure: the preset's 1 x 1 patches, 4 clips of 5 x 8 x 8 = 320 tokens,
        // at the demo's sizes otherwise.
        let mut issue = demo.clone();
        issue.patch_spatial = 1;
        eprintln!("rust: dit_train");
        out.insert(
            "dit_train_p1_b4".into(),
            dit_train(&issue, 4, a.repeats, &dev)?,
        );
        out.insert(
            "dit_train_demo_b8".into(),
            dit_train(&demo, 8, a.repeats, &dev)?,
        );
    }
    if wanted(&a, "pixel_train") {
        eprintln!("rust: pixel_train");
        let cfg = pelican_models::pixel::read_config(&demo_pixel)?;
        out.insert(
            "pixel_train_b16".into(),
            pixel_train(&cfg, 16, a.repeats, &dev)?,
        );
    }
    if wanted(&a, "dit_rollout") {
        eprintln!("rust: dit_rollout");
        for (k, v) in dit_rollout(&demo_dit, a.repeats, &dev)? {
            out.insert(k, v);
        }
    }
    if wanted(&a, "pixel_rollout") {
        eprintln!("rust: pixel_rollout");
        for (k, v) in pixel_rollout(&demo_pixel, a.repeats, &dev)? {
            out.insert(k, v);
        }
    }
    if let Some(dir) = &a.eval_dir
        && wanted(&a, "evaluator")
    {
        eprintln!("rust: evaluator");
        out.insert(
            "evaluator_f32".into(),
            evaluator(dir, a.repeats.min(3), &dev)?,
        );
    }
    println!("{}", Value::Object(out));
    Ok(())
}
