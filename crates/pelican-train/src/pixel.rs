//! Trainer of the pixel-space world model (docs/ARCHITECTURE.md, "Pixel-space world model").
//!
//! One-step regression on simulator transitions `frame t-1 -> frame t` at the network's work
//! resolution, with three levers that decide whether rollouts carry the outcome:
//! - the squared error is weighted `1 + change_weight` on pixels that change between the two
//!   frames (the arm, the gripper and the object: about 1 % of a frame holds the cube, so a
//!   plain mean barely sees it);
//! - Gaussian noise on the conditioning frame, so the model learns to correct the small errors
//!   it meets when it is fed its own predictions;
//! - `unroll` consecutive steps per sample, each fed the previous prediction with gradients
//!   through the chain, against compounding error;
//! - contact events oversampled: `contact_fraction` of each batch is drawn from the
//!   transitions at and just after a gripper opens or closes (the unified layout's gripper
//!   slots, docs/ARCHITECTURE.md "28-d action layout"), where a grasp is made or missed and an
//!   object is carried, placed or dropped: the moments that decide the outcome, about an
//!   eighth of a pick-and-place episode's transitions.
//!
//! Every step's randomness comes from `(seed, step)`, so a run resumed from its last
//! checkpoint continues exactly as an uninterrupted one.

use std::io::Write;
use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor, Var};
use candle_nn::VarMap;
use pelican_models::pixel::frames::{joint_features, pool_frame};
use pelican_models::pixel::{PixelConfig, PixelUnet};
use pelican_models::world_model::error::{Result, WorldModelError};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::world_model::{AdamW, AdamWConfig};

/// Settings of a training run (`pelican train world-model --backbone pixel --config F`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct PixelTrainConfig {
    pub model: PixelConfig,
    pub steps: u64,
    /// Samples (episode, start frame) per step.
    pub batch: usize,
    /// Peak learning rate, reached after `warmup_steps`, then cosine decay to `final_lr_frac`.
    pub lr: f64,
    pub final_lr_frac: f64,
    pub warmup_steps: u64,
    pub weight_decay: f64,
    pub max_grad_norm: f64,
    /// Extra weight on pixels whose mean absolute change exceeds `change_threshold`.
    pub change_weight: f64,
    /// In [-1, 1] units.
    pub change_threshold: f64,
    /// Standard deviation of the noise on the conditioning frame, in [-1, 1] units.
    pub cond_noise: f64,
    /// Consecutive predicted steps per sample (1: teacher forcing only).
    pub unroll: usize,
    /// Share of each batch drawn from contact transitions (0: every sample uniform over the
    /// data, as before this lever existed; the random draws are then unchanged too).
    pub contact_fraction: f64,
    /// A contact transition is one where a gripper slot's opening changes by more than
    /// `gripper_event_threshold`, and the `contact_window` transitions after it.
    pub contact_window: usize,
    pub gripper_event_threshold: f64,
    /// Unified slots holding gripper openings (left and right side).
    pub gripper_slots: Vec<usize>,
    pub seed: u64,
    /// Steps between checkpoints (weights, optimiser, state).
    pub checkpoint_every: u64,
    /// A serving checkpoint of the same model config whose weights start a new run (a
    /// fine-tuning stage with its own schedule; the optimiser's moments start at zero). Only
    /// read when the output folder holds no state yet: a resumed run continues its own weights.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub init_from: Option<PathBuf>,
}

impl Default for PixelTrainConfig {
    fn default() -> Self {
        Self {
            model: PixelConfig::cpu_small(1),
            steps: 6000,
            batch: 16,
            lr: 2e-3,
            final_lr_frac: 0.05,
            warmup_steps: 100,
            weight_decay: 1e-4,
            max_grad_norm: 1.0,
            change_weight: 20.0,
            change_threshold: 0.05,
            cond_noise: 0.03,
            unroll: 1,
            contact_fraction: 0.0,
            contact_window: 2,
            gripper_event_threshold: 0.2,
            gripper_slots: vec![7, 21],
            seed: 0,
            checkpoint_every: 250,
            init_from: None,
        }
    }
}

impl PixelTrainConfig {
    fn validate(&self) -> Result<()> {
        self.model.validate()?;
        let bad = |field: &'static str, reason: &str| WorldModelError::Config {
            field,
            reason: reason.into(),
        };
        if self.batch == 0 {
            return Err(bad("batch", "must be >= 1"));
        }
        if self.unroll == 0 {
            return Err(bad("unroll", "must be >= 1"));
        }
        if self.lr.is_nan() || self.lr <= 0.0 || !(0.0..=1.0).contains(&self.final_lr_frac) {
            return Err(bad("lr", "lr must be > 0 and final_lr_frac within [0, 1]"));
        }
        if self.checkpoint_every == 0 {
            return Err(bad("checkpoint_every", "must be >= 1"));
        }
        if !(0.0..=1.0).contains(&self.contact_fraction) {
            return Err(bad("contact_fraction", "must be within [0, 1]"));
        }
        if !(self.gripper_event_threshold.is_finite() && self.gripper_event_threshold > 0.0) {
            return Err(bad("gripper_event_threshold", "must be finite and > 0"));
        }
        // The slots matter only where contacts are oversampled (a model with fewer action
        // values than the unified layout trains as before).
        if self.contact_fraction > 0.0
            && let Some(&slot) = self
                .gripper_slots
                .iter()
                .find(|&&s| s >= self.model.action_dim)
        {
            return Err(WorldModelError::Config {
                field: "gripper_slots",
                reason: format!(
                    "slot {slot} is outside the model's {} action values",
                    self.model.action_dim
                ),
            });
        }
        Ok(())
    }

    /// Learning rate of (1-based) step `step`: linear warm-up, then cosine to
    /// `lr * final_lr_frac` at the last step.
    pub fn lr_at(&self, step: u64) -> f64 {
        if step <= self.warmup_steps {
            return self.lr * step as f64 / self.warmup_steps.max(1) as f64;
        }
        let span = self.steps.saturating_sub(self.warmup_steps).max(1) as f64;
        let progress = ((step - self.warmup_steps) as f64 / span).min(1.0);
        let floor = self.lr * self.final_lr_frac;
        floor + (self.lr - floor) * 0.5 * (1.0 + (std::f64::consts::PI * progress).cos())
    }
}

/// Training episodes at the network's work resolution: frames and action videos pooled once.
#[derive(Debug, Clone, Default)]
pub struct PixelEpisodes {
    work: usize,
    frames: usize,
    action_dim: usize,
    /// `[N, F, r, r, 3]` in [-1, 1].
    rgb: Vec<f32>,
    /// `[N, F, r, r, 3]` in [-1, 1].
    action: Vec<f32>,
    /// `[N, F, A]`.
    joints: Vec<f32>,
    tasks: Vec<u32>,
}

impl PixelEpisodes {
    pub fn new(cfg: &PixelConfig, frames: usize) -> Self {
        Self {
            work: cfg.work_size,
            frames,
            action_dim: cfg.action_dim,
            ..Self::default()
        }
    }

    /// Adds one episode given at the model's frame size: `rgb` and `action_video` u8
    /// `[F, S, S, 3]`, `joints` `[F, A]`.
    pub fn push(
        &mut self,
        cfg: &PixelConfig,
        rgb: &[u8],
        action_video: &[u8],
        joints: &[f32],
        task: u32,
    ) -> Result<()> {
        let (s, f, a) = (cfg.frame_size, self.frames, self.action_dim);
        let frame = s * s * 3;
        if rgb.len() != f * frame || action_video.len() != f * frame || joints.len() != f * a {
            return Err(WorldModelError::Input {
                field: "episode",
                reason: format!(
                    "needs {f} frames of {s}x{s} RGB and {f} rows of {a} joints, got {} / {} / {} values",
                    rgb.len(),
                    action_video.len(),
                    joints.len()
                ),
            });
        }
        if joints.iter().any(|v| !v.is_finite()) {
            return Err(WorldModelError::Input {
                field: "joints",
                reason: "holds a non-finite value".into(),
            });
        }
        for t in 0..f {
            pool_frame(
                &rgb[t * frame..(t + 1) * frame],
                s,
                cfg.pool(),
                &mut self.rgb,
            );
            pool_frame(
                &action_video[t * frame..(t + 1) * frame],
                s,
                cfg.pool(),
                &mut self.action,
            );
        }
        self.joints.extend_from_slice(joints);
        self.tasks.push(task);
        Ok(())
    }

    pub fn len(&self) -> usize {
        self.tasks.len()
    }

    pub fn is_empty(&self) -> bool {
        self.tasks.is_empty()
    }

    pub fn frames(&self) -> usize {
        self.frames
    }

    fn px(&self) -> usize {
        self.work * self.work * 3
    }

    fn rgb_frame(&self, e: usize, t: usize) -> &[f32] {
        let px = self.px();
        let at = (e * self.frames + t) * px;
        &self.rgb[at..at + px]
    }

    fn action_frame(&self, e: usize, t: usize) -> &[f32] {
        let px = self.px();
        let at = (e * self.frames + t) * px;
        &self.action[at..at + px]
    }

    fn joint_row(&self, e: usize, t: usize) -> &[f32] {
        let at = (e * self.frames + t) * self.action_dim;
        &self.joints[at..at + self.action_dim]
    }

    /// Every `(episode, first target frame)` of an unrolled chain of `unroll` steps that
    /// starts at a contact transition (see [`PixelTrainConfig::contact_fraction`]), in data
    /// order.
    pub fn contact_starts(&self, cfg: &PixelTrainConfig) -> Vec<(usize, usize)> {
        let k = cfg.unroll.min(self.frames - 1);
        let thr = cfg.gripper_event_threshold as f32;
        let mut starts = Vec::new();
        for e in 0..self.len() {
            let mut until = 0;
            for t in 1..self.frames {
                let (prev, cur) = (self.joint_row(e, t - 1), self.joint_row(e, t));
                if cfg
                    .gripper_slots
                    .iter()
                    .any(|&s| (cur[s] - prev[s]).abs() > thr)
                {
                    until = t + cfg.contact_window;
                }
                if t <= until && t <= self.frames - k {
                    starts.push((e, t));
                }
            }
        }
        starts
    }
}

/// One line of `loss_log.jsonl` and of the progress callback.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PixelProgress {
    pub step: u64,
    pub steps: u64,
    pub loss: f64,
    pub lr: f64,
    pub grad_norm: f64,
    pub seconds: f64,
}

/// Files of a training folder.
const STATE_FILE: &str = "train_state.json";
const OPTIM_FILE: &str = "optimizer.safetensors";
const LOG_FILE: &str = "loss_log.jsonl";

#[derive(Debug, Serialize, Deserialize)]
struct TrainState {
    step: u64,
    config: PixelTrainConfig,
}

/// Builds a fresh (seeded) network and its variables.
pub fn init_network(cfg: &PixelConfig, seed: u64, device: &Device) -> Result<(VarMap, PixelUnet)> {
    let varmap = VarMap::new();
    let vb = crate::seeded_init::seeded_var_builder(&varmap, seed, device);
    let net = PixelUnet::new(cfg, vb)?;
    Ok((varmap, net))
}

/// Writes the serving checkpoint (`config.json`, `model.safetensors`) into `dir`.
pub fn save_checkpoint(dir: &Path, cfg: &PixelConfig, varmap: &VarMap) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|source| io(dir, source))?;
    let text = serde_json::to_string_pretty(cfg).map_err(|e| WorldModelError::Checkpoint {
        path: dir.into(),
        reason: e.to_string(),
    })?;
    write_atomic(&dir.join("config.json"), text.as_bytes())?;
    let tmp = dir.join("model.safetensors.tmp");
    varmap.save(&tmp)?;
    std::fs::rename(&tmp, dir.join("model.safetensors")).map_err(|source| io(dir, source))
}

fn io(path: &Path, source: std::io::Error) -> WorldModelError {
    WorldModelError::Io {
        path: path.to_path_buf(),
        source,
    }
}

fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp: PathBuf = path.with_extension("tmp");
    std::fs::write(&tmp, bytes).map_err(|source| io(&tmp, source))?;
    std::fs::rename(&tmp, path).map_err(|source| io(path, source))
}

/// A batch's tensors for one unrolled chain: inputs per step, targets and weights per step.
struct Batch {
    /// Conditioning frame of the first step `[B, r, r, 3]`.
    first: Tensor,
    /// Per step: action-video frames t-1 and t `[B, r, r, 6]`, joints `[B, 3 A]`.
    actions: Vec<(Tensor, Tensor)>,
    /// Per step: target frame `[B, r, r, 3]` and per-pixel weight `[B, r, r, 1]`.
    targets: Vec<(Tensor, Tensor)>,
    tasks: Tensor,
}

/// The batch's `(episode, first target frame)` samples: uniform over the data, except that
/// `contact_fraction` of them come from `contacts` when there are any.
fn sample_picks(
    data: &PixelEpisodes,
    contacts: &[(usize, usize)],
    cfg: &PixelTrainConfig,
    rng: &mut ChaCha8Rng,
) -> Vec<(usize, usize)> {
    let k = cfg.unroll.min(data.frames - 1);
    let oversample = cfg.contact_fraction > 0.0 && !contacts.is_empty();
    (0..cfg.batch)
        .map(|_| {
            if oversample && rng.random::<f64>() < cfg.contact_fraction {
                return contacts[rng.random_range(0..contacts.len())];
            }
            let e = rng.random_range(0..data.len());
            let t0 = rng.random_range(1..=data.frames - k);
            (e, t0)
        })
        .collect()
}

fn sample_batch(
    data: &PixelEpisodes,
    contacts: &[(usize, usize)],
    cfg: &PixelTrainConfig,
    rng: &mut ChaCha8Rng,
    device: &Device,
) -> Result<Batch> {
    let (b, r, k) = (cfg.batch, data.work, cfg.unroll.min(data.frames - 1));
    let px = data.px();
    let picks = sample_picks(data, contacts, cfg, rng);
    let noise = cfg.cond_noise as f32;
    let mut first = Vec::with_capacity(b * px);
    for &(e, t0) in &picks {
        first.extend(data.rgb_frame(e, t0 - 1).iter().map(|&v| {
            let n: f32 = if noise > 0.0 {
                // Box-Muller from two uniforms keeps the draw inside rand's core API.
                let (u1, u2): (f32, f32) = (rng.random::<f32>().max(1e-7), rng.random());
                (-2.0 * u1.ln()).sqrt() * (2.0 * std::f32::consts::PI * u2).cos()
            } else {
                0.0
            };
            v + noise * n
        }));
    }
    let mut actions = Vec::with_capacity(k);
    let mut targets = Vec::with_capacity(k);
    let thr = cfg.change_threshold as f32;
    let cw = cfg.change_weight as f32;
    for j in 0..k {
        let mut act = Vec::with_capacity(b * px * 2);
        let mut joints = Vec::with_capacity(b * 3 * data.action_dim);
        let mut target = Vec::with_capacity(b * px);
        let mut weight = Vec::with_capacity(b * r * r);
        for &(e, t0) in &picks {
            let t = t0 + j;
            let (ap, ac) = (data.action_frame(e, t - 1), data.action_frame(e, t));
            for p in 0..r * r {
                act.extend_from_slice(&ap[p * 3..p * 3 + 3]);
                act.extend_from_slice(&ac[p * 3..p * 3 + 3]);
            }
            joint_features(
                data.joint_row(e, t - 1),
                data.joint_row(e, t),
                cfg.model.delta_scale as f32,
                &mut joints,
            );
            let (prev, cur) = (data.rgb_frame(e, t - 1), data.rgb_frame(e, t));
            target.extend_from_slice(cur);
            for p in 0..r * r {
                let change = (0..3)
                    .map(|c| (cur[p * 3 + c] - prev[p * 3 + c]).abs())
                    .sum::<f32>()
                    / 3.0;
                weight.push(if change > thr { 1.0 + cw } else { 1.0 });
            }
        }
        actions.push((
            Tensor::from_vec(act, (b, r, r, 6), device)?,
            Tensor::from_vec(joints, (b, 3 * data.action_dim), device)?,
        ));
        targets.push((
            Tensor::from_vec(target, (b, r, r, 3), device)?,
            Tensor::from_vec(weight, (b, r, r, 1), device)?,
        ));
    }
    let tasks: Vec<u32> = picks.iter().map(|&(e, _)| data.tasks[e]).collect();
    Ok(Batch {
        first: Tensor::from_vec(first, (b, r, r, 3), device)?,
        actions,
        targets,
        tasks: Tensor::from_vec(tasks, b, device)?,
    })
}

/// The weighted squared error of an unrolled chain, averaged over steps.
fn chain_loss(net: &PixelUnet, batch: &Batch) -> Result<Tensor> {
    let mut prev = batch.first.clone();
    let mut total: Option<Tensor> = None;
    let k = batch.actions.len();
    for ((act, joints), (target, weight)) in batch.actions.iter().zip(&batch.targets) {
        let inputs = Tensor::cat(&[&prev, act], 3)?;
        let pred = net.step(&inputs, joints, &batch.tasks)?;
        let err = (&pred - target)?.sqr()?.broadcast_mul(weight)?;
        let norm = (weight.sum_all()? * 3.0)?;
        let loss = err.sum_all()?.div(&norm)?;
        total = Some(match total {
            Some(t) => (t + loss)?,
            None => loss,
        });
        prev = pred;
    }
    let total = total.ok_or_else(|| WorldModelError::Config {
        field: "unroll",
        reason: "no steps".into(),
    })?;
    Ok((total / k as f64)?)
}

/// What a finished run reports.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct PixelTrainSummary {
    pub steps: u64,
    pub final_loss: f64,
    pub seconds: f64,
    pub parameters: usize,
}

/// Loads the weights of the serving checkpoint `dir` into `varmap`, refusing one written for
/// another model config (every tensor's shape would otherwise have to match by luck).
fn load_initial_weights(dir: &Path, model: &PixelConfig, varmap: &VarMap) -> Result<()> {
    let theirs = pelican_models::pixel::read_config(dir)?;
    if &theirs != model {
        return Err(WorldModelError::Checkpoint {
            path: dir.to_path_buf(),
            reason: "init_from: its config.json differs from this run's model config".into(),
        });
    }
    let mut vm = varmap.clone();
    vm.load(dir.join("model.safetensors"))?;
    Ok(())
}

/// Trains (or resumes training of) a pixel-space world model into `out`: the serving
/// checkpoint (`config.json`, `model.safetensors`) plus `optimizer.safetensors`,
/// `train_state.json` and `loss_log.jsonl`, written every `checkpoint_every` steps and at the
/// end. A folder whose state is at `cfg.steps` already is left as it is. `progress` is called
/// after every step; returning `false` checkpoints and stops (the run resumes from there).
pub fn train_pixel_world_model(
    cfg: &PixelTrainConfig,
    data: &PixelEpisodes,
    out: &Path,
    progress: &mut dyn FnMut(&PixelProgress) -> bool,
) -> Result<PixelTrainSummary> {
    train_pixel_world_model_on(cfg, data, out, &Device::Cpu, progress)
}

/// [`train_pixel_world_model`] on `device` (docs/ARCHITECTURE.md, "Backends").
pub fn train_pixel_world_model_on(
    cfg: &PixelTrainConfig,
    data: &PixelEpisodes,
    out: &Path,
    device: &Device,
    progress: &mut dyn FnMut(&PixelProgress) -> bool,
) -> Result<PixelTrainSummary> {
    cfg.validate()?;
    if data.is_empty() || data.frames < 2 {
        return Err(WorldModelError::Input {
            field: "episodes",
            reason: "needs at least one episode of two or more frames".into(),
        });
    }
    if data.work != cfg.model.work_size || data.action_dim != cfg.model.action_dim {
        return Err(WorldModelError::Input {
            field: "episodes",
            reason: "were pooled for another model size".into(),
        });
    }
    if let Some(&t) = data
        .tasks
        .iter()
        .find(|&&t| t as usize >= cfg.model.num_tasks)
    {
        return Err(WorldModelError::Input {
            field: "episodes",
            reason: format!(
                "task id {t} is outside the table of {}",
                cfg.model.num_tasks
            ),
        });
    }
    std::fs::create_dir_all(out).map_err(|source| io(out, source))?;
    let device = device.clone();
    let (varmap, net) = init_network(&cfg.model, cfg.seed, &device)?;
    let mut vars: Vec<(String, Var)> = varmap
        .data()
        .lock()
        .map_err(|_| WorldModelError::Config {
            field: "model",
            reason: "variable map lock poisoned".into(),
        })?
        .iter()
        .map(|(k, v)| (k.clone(), v.clone()))
        .collect();
    vars.sort_by(|a, b| a.0.cmp(&b.0));
    let parameters = vars.iter().map(|(_, v)| v.elem_count()).sum();
    let mut opt = AdamW::new(
        vars,
        AdamWConfig {
            lr: cfg.lr,
            weight_decay: cfg.weight_decay,
            warmup_steps: 0,
            max_grad_norm: cfg.max_grad_norm,
            ..AdamWConfig::default()
        },
    )?;
    let state_path = out.join(STATE_FILE);
    let mut start = 0u64;
    if state_path.exists() {
        let text = std::fs::read_to_string(&state_path).map_err(|s| io(&state_path, s))?;
        let state: TrainState =
            serde_json::from_str(&text).map_err(|source| WorldModelError::Json {
                path: state_path.clone(),
                source,
            })?;
        if state.config.model != cfg.model || state.config.seed != cfg.seed {
            return Err(WorldModelError::Checkpoint {
                path: state_path,
                reason: "was trained with another model size or seed; choose an empty folder"
                    .into(),
            });
        }
        let mut vm = varmap.clone();
        vm.load(out.join("model.safetensors"))?;
        opt.load(&out.join(OPTIM_FILE))?;
        start = state.step;
    } else if let Some(init) = &cfg.init_from {
        load_initial_weights(init, &cfg.model, &varmap)?;
    }
    let started = std::time::Instant::now();
    let mut log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(out.join(LOG_FILE))
        .map_err(|s| io(out, s))?;
    let mut last_loss = f64::NAN;
    let contacts = data.contact_starts(cfg);
    if cfg.contact_fraction > 0.0 {
        tracing::info!(
            contact_starts = contacts.len(),
            contact_fraction = cfg.contact_fraction,
            "contact transitions oversampled"
        );
    }
    for step in start + 1..=cfg.steps {
        let mut rng =
            ChaCha8Rng::seed_from_u64(cfg.seed ^ step.wrapping_mul(0x9E37_79B9_7F4A_7C15));
        let batch = sample_batch(data, &contacts, cfg, &mut rng, &device)?;
        let loss = chain_loss(&net, &batch)?;
        let grads = loss.backward()?;
        let grad_norm = opt.grad_norm(&grads)?;
        let lr = cfg.lr_at(step);
        opt.set_lr(lr);
        opt.step(&grads)?;
        last_loss = f64::from(loss.to_scalar::<f32>()?);
        let line = PixelProgress {
            step,
            steps: cfg.steps,
            loss: last_loss,
            lr,
            grad_norm,
            seconds: started.elapsed().as_secs_f64(),
        };
        if let Ok(text) = serde_json::to_string(&line) {
            let _ = writeln!(log, "{text}");
        }
        let go_on = progress(&line);
        if !go_on || step % cfg.checkpoint_every == 0 || step == cfg.steps {
            save_checkpoint(out, &cfg.model, &varmap)?;
            opt.save(&out.join(OPTIM_FILE))?;
            let state = TrainState {
                step,
                config: cfg.clone(),
            };
            let text =
                serde_json::to_string_pretty(&state).map_err(|e| WorldModelError::Checkpoint {
                    path: state_path.clone(),
                    reason: e.to_string(),
                })?;
            write_atomic(&state_path, text.as_bytes())?;
        }
        if !go_on {
            break;
        }
    }
    Ok(PixelTrainSummary {
        steps: cfg.steps,
        final_loss: last_loss,
        seconds: started.elapsed().as_secs_f64(),
        parameters,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A tiny dataset where a white square moves one pixel right per frame.
    fn moving_square(cfg: &PixelConfig, episodes: usize, frames: usize) -> PixelEpisodes {
        let s = cfg.frame_size;
        let mut data = PixelEpisodes::new(cfg, frames);
        for e in 0..episodes {
            let mut rgb = vec![0u8; frames * s * s * 3];
            for t in 0..frames {
                for y in 4..8 {
                    for x in (e % 3 + t)..(e % 3 + t + 4) {
                        let p = ((t * s + y) * s + x.min(s - 1)) * 3;
                        rgb[p..p + 3].copy_from_slice(&[255, 255, 255]);
                    }
                }
            }
            let joints: Vec<f32> = (0..frames * cfg.action_dim)
                .map(|i| (i % 7) as f32 * 0.1)
                .collect();
            data.push(cfg, &rgb, &rgb, &joints, 0).unwrap();
        }
        data
    }

    #[test]
    fn training_lowers_the_loss_and_resumes_exactly() -> Result<()> {
        let model = PixelConfig::test_tiny(1);
        let data = moving_square(&model, 6, 5);
        let cfg = PixelTrainConfig {
            model,
            steps: 30,
            batch: 4,
            lr: 5e-3,
            warmup_steps: 2,
            checkpoint_every: 10,
            unroll: 2,
            ..PixelTrainConfig::default()
        };
        let dir = tempfile::tempdir().map_err(|s| io(Path::new("tmp"), s))?;
        let mut losses = Vec::new();
        train_pixel_world_model(&cfg, &data, dir.path(), &mut |p| {
            losses.push(p.loss);
            true
        })?;
        let head: f64 = losses[..5].iter().sum::<f64>() / 5.0;
        let tail: f64 = losses[25..].iter().sum::<f64>() / 5.0;
        assert!(tail < 0.7 * head, "loss did not fall: {head} -> {tail}");

        // Stopped after step 17 (between checkpoints), then resumed: identical weights.
        let split = tempfile::tempdir().map_err(|s| io(Path::new("tmp"), s))?;
        train_pixel_world_model(&cfg, &data, split.path(), &mut |p| p.step < 17)?;
        train_pixel_world_model(&cfg, &data, split.path(), &mut |_| true)?;
        let a = candle_core::safetensors::load(dir.path().join("model.safetensors"), &Device::Cpu)?;
        let b =
            candle_core::safetensors::load(split.path().join("model.safetensors"), &Device::Cpu)?;
        for (name, ta) in &a {
            let d = (ta - &b[name])?
                .abs()?
                .flatten_all()?
                .max(0)?
                .to_scalar::<f32>()?;
            assert!(d == 0.0, "{name} differs by {d} after resuming");
        }
        Ok(())
    }

    #[test]
    fn a_run_started_from_a_checkpoint_continues_its_weights() -> Result<()> {
        let model = PixelConfig::test_tiny(1);
        let data = moving_square(&model, 6, 5);
        let first = PixelTrainConfig {
            model: model.clone(),
            steps: 30,
            batch: 4,
            lr: 5e-3,
            warmup_steps: 2,
            ..PixelTrainConfig::default()
        };
        let a = tempfile::tempdir().map_err(|s| io(Path::new("tmp"), s))?;
        let mut first_losses = Vec::new();
        train_pixel_world_model(&first, &data, a.path(), &mut |p| {
            first_losses.push(p.loss);
            true
        })?;
        // A new run from those weights, another seed and its own schedule: its first loss is
        // the trained model's, not a fresh initialisation's.
        let tuned = PixelTrainConfig {
            seed: 7,
            steps: 5,
            init_from: Some(a.path().to_path_buf()),
            ..first.clone()
        };
        let b = tempfile::tempdir().map_err(|s| io(Path::new("tmp"), s))?;
        let mut tuned_losses = Vec::new();
        train_pixel_world_model(&tuned, &data, b.path(), &mut |p| {
            tuned_losses.push(p.loss);
            true
        })?;
        let trained: f64 = first_losses[25..].iter().sum::<f64>() / 5.0;
        assert!(
            tuned_losses[0] < 0.5 * (first_losses[0] + trained),
            "first loss {} is not near the trained {trained} (fresh: {})",
            tuned_losses[0],
            first_losses[0]
        );

        // Another model size is refused, naming the field.
        let mut other = model.clone();
        other.embed_dim += 8;
        let wrong = PixelTrainConfig {
            model: other,
            ..tuned.clone()
        };
        let c = tempfile::tempdir().map_err(|s| io(Path::new("tmp"), s))?;
        let err = train_pixel_world_model(&wrong, &data, c.path(), &mut |_| true).unwrap_err();
        assert!(err.to_string().contains("init_from"), "{err}");
        Ok(())
    }

    #[test]
    fn the_schedule_warms_up_then_decays_to_its_floor() {
        let cfg = PixelTrainConfig {
            steps: 110,
            warmup_steps: 10,
            lr: 1.0,
            final_lr_frac: 0.1,
            ..PixelTrainConfig::default()
        };
        assert!((cfg.lr_at(5) - 0.5).abs() < 1e-12);
        assert!((cfg.lr_at(10) - 1.0).abs() < 1e-12);
        assert!((cfg.lr_at(60) - 0.55).abs() < 1e-12);
        assert!((cfg.lr_at(110) - 0.1).abs() < 1e-12);
    }

    #[test]
    fn contact_starts_are_the_gripper_events_and_the_window_after_them() -> Result<()> {
        let model = PixelConfig::test_tiny(1);
        let a = model.action_dim;
        let frames = 10;
        let mut data = PixelEpisodes::new(&model, frames);
        let s = model.frame_size;
        let rgb = vec![0u8; frames * s * s * 3];
        // Episode 0: the gripper (slot 0 here) closes at frame 3 and opens at frame 8;
        // episode 1: it never moves.
        let opening = |t: usize| if (3..8).contains(&t) { 0.0 } else { 1.0 };
        let mut j0 = vec![0.0f32; frames * a];
        for t in 0..frames {
            j0[t * a] = opening(t);
        }
        data.push(&model, &rgb, &rgb, &j0, 0)?;
        data.push(&model, &rgb, &rgb, &vec![1.0; frames * a], 0)?;
        let cfg = PixelTrainConfig {
            model,
            contact_fraction: 0.5,
            contact_window: 2,
            gripper_slots: vec![0],
            unroll: 1,
            ..PixelTrainConfig::default()
        };
        cfg.validate()?;
        // Events at transitions 3 (closing) and 8 (opening), each with the 2 after it
        // (clipped at the last transition, 9).
        assert_eq!(
            data.contact_starts(&cfg),
            vec![(0, 3), (0, 4), (0, 5), (0, 8), (0, 9)]
        );
        // With unroll 3, a chain must fit: its first target frame is at most 10 - 3 = 7.
        let chained = PixelTrainConfig {
            unroll: 3,
            ..cfg.clone()
        };
        assert_eq!(data.contact_starts(&chained), vec![(0, 3), (0, 4), (0, 5)]);

        // A batch draws about contact_fraction of its samples from them: over many batches
        // the share of contact starts is near 0.5 + 0.5 * (its share of all 18 starts).
        let contacts = data.contact_starts(&cfg);
        let big = PixelTrainConfig {
            batch: 4000,
            ..cfg.clone()
        };
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let picks = sample_picks(&data, &contacts, &big, &mut rng);
        let share = picks.iter().filter(|p| contacts.contains(p)).count() as f64 / 4000.0;
        let expected = 0.5 + 0.5 * 5.0 / 18.0;
        assert!((share - expected).abs() < 0.03, "{share} vs {expected}");
        // Without oversampling the draws are those of the uniform sampler.
        let plain = PixelTrainConfig {
            contact_fraction: 0.0,
            ..big
        };
        let (mut r1, mut r2) = (ChaCha8Rng::seed_from_u64(5), ChaCha8Rng::seed_from_u64(5));
        assert_eq!(
            sample_picks(&data, &contacts, &plain, &mut r1),
            sample_picks(&data, &[], &plain, &mut r2)
        );
        // A slot outside the model's actions is refused by name.
        let bad = PixelTrainConfig {
            gripper_slots: vec![a],
            ..cfg
        };
        assert!(
            bad.validate()
                .unwrap_err()
                .to_string()
                .contains("gripper_slots")
        );
        Ok(())
    }
}
