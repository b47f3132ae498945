//! A loaded pixel-space world model and its batched, cancellable rollout: one first frame and
//! `M` candidates (action video and unified joint rows each), rolled out one frame at a time,
//! `max_batch` candidates per network batch, each candidate handed over as soon as its batch
//! is done.
//!
//! Checkpoint folder: `config.json` ([`PixelConfig`], `"backbone": "pixel_unet"`) and
//! `model.safetensors`.

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;

use super::config::PixelConfig;
use super::frames::{joint_features, pool_frame, upsample_to_u8};
use super::net::{IN_CHANNELS, PixelUnet};
use crate::world_model::error::{Result, WorldModelError, input_err};

/// The checkpoint's weights file.
pub const WEIGHTS_FILE: &str = "model.safetensors";
/// The checkpoint's config file.
pub const CONFIG_FILE: &str = "config.json";

/// One candidate's conditioning, both at the frame size and with one entry per frame.
#[derive(Debug, Clone, Copy)]
pub struct PixelCandidate<'a> {
    /// Action-video frames `[F, S, S, 3]` u8.
    pub action_video: &'a [u8],
    /// Unified joint rows `[F, A]`.
    pub joints: &'a [f32],
}

/// A rollout request.
#[derive(Debug, Clone, Copy)]
pub struct PixelRolloutRequest<'a> {
    /// The conditioning frame `[S, S, 3]` u8.
    pub first_frame: &'a [u8],
    pub candidates: &'a [PixelCandidate<'a>],
    /// Frames per candidate, the first frame included (>= 2).
    pub frames: usize,
    /// Task id into the checkpoint's task table.
    pub task: u32,
}

/// How to run a rollout.
#[derive(Debug, Clone, Default)]
pub struct PixelRolloutOptions {
    /// Candidates per network batch (>= 1).
    pub max_batch: usize,
    pub deadline: Option<Instant>,
    pub cancel: Option<Arc<AtomicBool>>,
}

/// A finished candidate: `frames` u8 frames `[S, S, 3]`, frame 0 being the first frame.
#[derive(Debug, Clone)]
pub struct PixelRollout {
    pub index: usize,
    pub frames: Vec<Vec<u8>>,
}

/// What a session keeps of the pixel model between chunks: the last predicted frame at the
/// work resolution, exactly as the next step reads it (not the upsampled u8 frame).
#[derive(Debug, Clone, PartialEq)]
pub struct PixelState {
    work: Vec<f32>,
}

impl PixelState {
    /// Bytes held.
    pub fn bytes(&self) -> usize {
        self.work.len() * std::mem::size_of::<f32>()
    }
}

/// The pixel-space world model, ready to serve.
#[derive(Debug, Clone)]
pub struct PixelWorldModel {
    net: PixelUnet,
    device: Device,
}

/// Reads and validates `DIR/config.json` of a pixel-space checkpoint.
pub fn read_config(dir: &Path) -> Result<PixelConfig> {
    let path = dir.join(CONFIG_FILE);
    let text = std::fs::read_to_string(&path).map_err(|source| WorldModelError::Io {
        path: path.clone(),
        source,
    })?;
    let cfg: PixelConfig =
        serde_json::from_str(&text).map_err(|source| WorldModelError::Json { path, source })?;
    cfg.validate()?;
    Ok(cfg)
}

impl PixelWorldModel {
    /// Loads a checkpoint folder.
    pub fn load(dir: &Path, device: &Device) -> Result<Self> {
        let cfg = read_config(dir)?;
        let weights = dir.join(WEIGHTS_FILE);
        if !weights.exists() {
            return Err(WorldModelError::Checkpoint {
                path: weights,
                reason: "missing".into(),
            });
        }
        let vb = load_weights(&weights, device)?;
        let net = PixelUnet::new(&cfg, vb).map_err(|e| WorldModelError::Checkpoint {
            path: weights.clone(),
            reason: e.to_string(),
        })?;
        Ok(Self {
            net,
            device: device.clone(),
        })
    }

    pub fn config(&self) -> &PixelConfig {
        self.net.config()
    }

    /// Rolls out every candidate; `emit` receives each finished one (in index order within a
    /// batch). An error from `emit` stops the rollout and is returned.
    pub fn rollout(
        &self,
        request: &PixelRolloutRequest<'_>,
        options: &PixelRolloutOptions,
        emit: &mut dyn FnMut(PixelRollout) -> Result<()>,
    ) -> Result<()> {
        let cfg = self.net.config();
        let (s, r, f) = (cfg.frame_size, cfg.work_size, request.frames);
        self.check(request)?;
        let mut first = Vec::with_capacity(r * r * 3);
        pool_frame(request.first_frame, s, cfg.pool(), &mut first);
        let max_batch = options.max_batch.max(1);
        for (batch_index, batch) in request.candidates.chunks(max_batch).enumerate() {
            let b = batch.len();
            let mut current: Vec<Vec<f32>> = vec![first.clone(); b];
            let mut outputs: Vec<Vec<Vec<u8>>> = vec![vec![request.first_frame.to_vec()]; b];
            self.advance(batch, f, request.task, options, &mut current, &mut outputs)?;
            for (k, frames) in outputs.into_iter().enumerate() {
                emit(PixelRollout {
                    index: batch_index * max_batch + k,
                    frames,
                })?;
            }
        }
        Ok(())
    }

    /// The state a session starts from: the first frame `[S, S, 3]` u8 pooled to the work
    /// resolution (docs/ARCHITECTURE.md, "Imagination sessions").
    pub fn session_state(&self, first_frame: &[u8]) -> Result<PixelState> {
        let cfg = self.net.config();
        let s = cfg.frame_size;
        if first_frame.len() != s * s * 3 {
            return Err(input_err(
                "first_frame",
                format!(
                    "must be {s}x{s} RGB ({} bytes), got {} bytes",
                    s * s * 3,
                    first_frame.len()
                ),
            ));
        }
        let mut work = Vec::with_capacity(cfg.work_size * cfg.work_size * 3);
        pool_frame(first_frame, s, cfg.pool(), &mut work);
        Ok(PixelState { work })
    }

    /// Continues a session by one chunk: `chunk` holds `frames` rows (row 0 the last row of
    /// the previous chunk, or the first frame's state), and the `frames - 1` new frames are
    /// returned. `state` moves to the last new frame, so a session's frames equal one rollout
    /// of its chunks concatenated (docs/ARCHITECTURE.md, "Imagination sessions").
    pub fn continue_session(
        &self,
        state: &mut PixelState,
        chunk: &PixelCandidate<'_>,
        frames: usize,
        task: u32,
        options: &PixelRolloutOptions,
    ) -> Result<Vec<Vec<u8>>> {
        let cfg = self.net.config();
        let (s, a) = (cfg.frame_size, cfg.action_dim);
        if frames < 2 {
            return Err(input_err("frames", format!("must be >= 2, got {frames}")));
        }
        if task as usize >= cfg.num_tasks {
            return Err(input_err(
                "task",
                format!("must be < {}, got {task}", cfg.num_tasks),
            ));
        }
        if chunk.action_video.len() != frames * s * s * 3 || chunk.joints.len() != frames * a {
            return Err(input_err(
                "chunk",
                format!(
                    "must hold {frames} action-video frames of {s}x{s} RGB and {frames} rows of {a}"
                ),
            ));
        }
        if state.work.len() != cfg.work_size * cfg.work_size * 3 {
            return Err(input_err("state", "does not belong to this model"));
        }
        let mut current = vec![std::mem::take(&mut state.work)];
        let mut outputs = vec![Vec::with_capacity(frames - 1)];
        let result = self.advance(
            std::slice::from_ref(chunk),
            frames,
            task,
            options,
            &mut current,
            &mut outputs,
        );
        // A stopped chunk leaves the state where it was only when no step ran; the caller
        // ends the session on any error.
        state.work = current.pop().unwrap_or_default();
        result?;
        Ok(outputs.pop().unwrap_or_default())
    }

    /// Steps every candidate of one batch from `current` (each `[r, r, 3]` at the work
    /// resolution) through frames `1..f`, appending each predicted frame (u8, frame size) to
    /// `outputs` and leaving the last prediction in `current`.
    fn advance(
        &self,
        batch: &[PixelCandidate<'_>],
        f: usize,
        task: u32,
        options: &PixelRolloutOptions,
        current: &mut [Vec<f32>],
        outputs: &mut [Vec<Vec<u8>>],
    ) -> Result<()> {
        let cfg = self.net.config();
        let (s, r, a) = (cfg.frame_size, cfg.work_size, cfg.action_dim);
        let pool = cfg.pool();
        let frame_bytes = s * s * 3;
        let b = batch.len();
        // Pooled action videos of the batch: [b][F][r r 3].
        let pooled: Vec<Vec<f32>> = batch
            .iter()
            .map(|c| {
                let mut out = Vec::with_capacity(f * r * r * 3);
                for t in 0..f {
                    let frame = &c.action_video[t * frame_bytes..(t + 1) * frame_bytes];
                    pool_frame(frame, s, pool, &mut out);
                }
                out
            })
            .collect();
        let tasks = Tensor::from_vec(vec![task; b], b, &self.device)?;
        for t in 1..f {
            if let Some(cancel) = &options.cancel
                && cancel.load(Ordering::Relaxed)
            {
                return Err(WorldModelError::Cancelled { steps_done: t - 1 });
            }
            if options.deadline.is_some_and(|d| Instant::now() >= d) {
                return Err(WorldModelError::DeadlineExceeded { steps_done: t - 1 });
            }
            let px = r * r * 3;
            let mut inputs = Vec::with_capacity(b * r * r * IN_CHANNELS);
            let mut joints = Vec::with_capacity(b * 3 * a);
            for (k, c) in batch.iter().enumerate() {
                let prev_a = &pooled[k][(t - 1) * px..t * px];
                let cur_a = &pooled[k][t * px..(t + 1) * px];
                for p in 0..r * r {
                    inputs.extend_from_slice(&current[k][p * 3..p * 3 + 3]);
                    inputs.extend_from_slice(&prev_a[p * 3..p * 3 + 3]);
                    inputs.extend_from_slice(&cur_a[p * 3..p * 3 + 3]);
                }
                joint_features(
                    &c.joints[(t - 1) * a..t * a],
                    &c.joints[t * a..(t + 1) * a],
                    cfg.delta_scale as f32,
                    &mut joints,
                );
            }
            let inputs = Tensor::from_vec(inputs, (b, r, r, IN_CHANNELS), &self.device)?;
            let joints = Tensor::from_vec(joints, (b, 3 * a), &self.device)?;
            let next = self
                .net
                .step(&inputs, &joints, &tasks)?
                .clamp(-1f32, 1f32)?
                .to_dtype(DType::F32)?
                .flatten_all()?
                .to_vec1::<f32>()?;
            for k in 0..b {
                current[k].copy_from_slice(&next[k * px..(k + 1) * px]);
                outputs[k].push(upsample_to_u8(&current[k], r, s));
            }
        }
        Ok(())
    }

    fn check(&self, request: &PixelRolloutRequest<'_>) -> Result<()> {
        let cfg = self.net.config();
        let (s, a, f) = (cfg.frame_size, cfg.action_dim, request.frames);
        if f < 2 {
            return Err(input_err("frames", format!("must be >= 2, got {f}")));
        }
        if request.first_frame.len() != s * s * 3 {
            return Err(input_err(
                "first_frame",
                format!(
                    "must be {s}x{s} RGB ({} bytes), got {} bytes",
                    s * s * 3,
                    request.first_frame.len()
                ),
            ));
        }
        if request.task as usize >= cfg.num_tasks {
            return Err(input_err(
                "task",
                format!("must be < {}, got {}", cfg.num_tasks, request.task),
            ));
        }
        for c in request.candidates {
            if c.action_video.len() != f * s * s * 3 {
                return Err(input_err(
                    "action_video",
                    format!("must hold {f} frames of {s}x{s} RGB"),
                ));
            }
            if c.joints.len() != f * a {
                return Err(input_err("joints", format!("must hold {f} rows of {a}")));
            }
        }
        Ok(())
    }
}

/// A `VarBuilder` over a safetensors file (read whole: the workspace forbids `unsafe`, which
/// candle's memory-mapped loader needs, and the file is a few MB).
fn load_weights(path: &Path, device: &Device) -> Result<VarBuilder<'static>> {
    let tensors = candle_core::safetensors::load(path, device)?;
    Ok(VarBuilder::from_tensors(tensors, DType::F32, device))
}
