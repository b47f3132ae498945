//! The pixel-space convolutional world model (`pelican_models::pixel`) as a
//! [`WorldModelBackbone`] (docs/ARCHITECTURE.md, "World-model backbones"): render each
//! candidate's action video at the camera's size, pack its rows into the unified layout, and
//! roll all candidates out batched from the first frame, one frame at a time; each candidate is
//! handed over as soon as its batch is done. No tokenizer: frames stay pixels.
//!
//! Checkpoint folder layout:
//!
//! ```text
//! DIR/
//!   config.json           PixelConfig, with "backbone": "pixel_unet"
//!   model.safetensors     the network's weights
//!   tasks.json            ["instruction of task 0", ...]
//! ```

use std::path::Path;
use std::time::{Duration, Instant};

use image::RgbImage;
use pelican_embodiment::{ActionRows, Camera, Clamp, Robot, UNIFIED_DIM, render_action_video};
use pelican_models::pixel::{
    PixelCandidate, PixelRolloutOptions, PixelRolloutRequest, PixelWorldModel,
};
use pelican_models::world_model::WorldModelError;

use super::TASKS_FILE;
use super::backbone::{
    ChunkFrames, FinishedCandidate, RolloutJob, RolloutTimings, SessionChunkJob, SessionState,
    WorldModelBackbone, unavailable,
};
use super::frames::rollout_error;
use super::limits::{MemoryModel, ModelLimits};
use crate::backend::config::BackendConfig;
use crate::components::Component;
use crate::error::EngineError;
use crate::model_version::ModelVersion;

/// The pixel-space model and what it accepts.
pub struct PixelBackbone {
    model: PixelWorldModel,
    max_batch: usize,
    limits: ModelLimits,
    versions: Vec<ModelVersion>,
}

impl PixelBackbone {
    /// Loads the checkpoint on `backend`'s device, candidates batched `max_batch` at a time.
    pub fn load(
        dir: &Path,
        backend: &BackendConfig,
        max_batch: usize,
    ) -> Result<Self, EngineError> {
        let (device, _dtype) = backend.resolve(Component::WorldModel)?;
        let model = PixelWorldModel::load(dir, &device).map_err(|e| unavailable(dir, e))?;
        let cfg = model.config();
        if cfg.action_dim != UNIFIED_DIM {
            return Err(unavailable(
                dir,
                format!(
                    "action_dim is {}, the service packs actions into the unified {UNIFIED_DIM}-d layout",
                    cfg.action_dim
                ),
            ));
        }
        let path = dir.join(TASKS_FILE);
        let text = std::fs::read_to_string(&path).map_err(|e| unavailable(&path, e))?;
        let tasks: Vec<String> = serde_json::from_str(&text).map_err(|e| unavailable(&path, e))?;
        if tasks.len() != cfg.num_tasks {
            return Err(unavailable(
                &path,
                format!(
                    "{} instructions for a task table of {}",
                    tasks.len(),
                    cfg.num_tasks
                ),
            ));
        }
        let limits = ModelLimits {
            tasks,
            // One frame per step: any row count from 2 on (1 + 1 k, k >= 1).
            temporal_factor: 1,
            spatial_factor: 1,
            frame_size: Some(cfg.frame_size as u32),
            // Measured: 53 B per predicted pixel (64x64, M = 1 and 8), frames and tensors
            // included; with a 1.5x margin. Convolutions hold no clip-wide attention.
            memory: MemoryModel {
                bytes_per_pixel: 40,
                bytes_per_token_pair: 0,
                pixels_per_token: 1,
            },
        };
        let versions = vec![ModelVersion::of_dirs("world_model", &[dir])?];
        Ok(Self {
            model,
            max_batch: max_batch.max(1),
            limits,
            versions,
        })
    }
}

/// One trajectory's action video (frames concatenated, u8) and unified joint rows (f32).
fn render_and_pack(
    robot: &Robot,
    camera: &Camera,
    rows: &[Vec<f64>],
) -> Result<(Vec<u8>, Vec<f32>), EngineError> {
    let frames = render_action_video(robot, camera, ActionRows::Native(rows), Clamp::Reject)
        .map_err(|e| EngineError::Internal(format!("rendering validated rows: {e}")))?;
    let video = frames
        .iter()
        .flat_map(|f| f.as_raw().iter().copied())
        .collect();
    let unified = robot
        .mapping()
        .pack(robot.model(), rows, Clamp::Reject)
        .map_err(|e| EngineError::Internal(format!("packing validated rows: {e}")))?;
    Ok((video, unified.iter().flatten().map(|&v| v as f32).collect()))
}

impl WorldModelBackbone for PixelBackbone {
    fn name(&self) -> &'static str {
        "pixel"
    }

    fn limits(&self) -> &ModelLimits {
        &self.limits
    }

    fn versions(&self) -> &[ModelVersion] {
        &self.versions
    }

    fn run(
        &self,
        job: &RolloutJob,
        emit: &mut dyn FnMut(FinishedCandidate) -> Result<(), EngineError>,
    ) -> Result<(), EngineError> {
        let queued = job.submitted.elapsed();
        let request = &job.request;
        let started = Instant::now();
        let mut videos: Vec<Vec<u8>> = Vec::with_capacity(request.num_candidates());
        let mut joints: Vec<Vec<f32>> = Vec::with_capacity(request.num_candidates());
        for rows in request.candidate_rows() {
            let (video, unified) = render_and_pack(request.robot(), request.camera(), rows)?;
            videos.push(video);
            joints.push(unified);
        }
        let render = started.elapsed();
        let candidates: Vec<PixelCandidate<'_>> = videos
            .iter()
            .zip(&joints)
            .map(|(v, j)| PixelCandidate {
                action_video: v,
                joints: j,
            })
            .collect();
        let pixel_request = PixelRolloutRequest {
            first_frame: request.initial_frame().as_raw(),
            candidates: &candidates,
            frames: request.rows(),
            task: job.task,
        };
        let options = PixelRolloutOptions {
            max_batch: self.max_batch,
            deadline: job.deadline,
            cancel: Some(job.cancel.clone()),
        };
        let s = self.model.config().frame_size as u32;
        let rollout_started = Instant::now();
        let mut stopped_by_emit: Option<EngineError> = None;
        let result = self.model.rollout(&pixel_request, &options, &mut |done| {
            let frames = frames_from_raw(s, done.frames).ok_or(WorldModelError::Input {
                field: "frames",
                reason: "a predicted frame has the wrong size".into(),
            })?;
            let finished = FinishedCandidate {
                index: done.index,
                frames,
                timings: pixel_timings(queued, render, rollout_started),
            };
            emit(finished).map_err(|e| {
                stopped_by_emit = Some(e);
                WorldModelError::Cancelled { steps_done: 0 }
            })
        });
        match (result, stopped_by_emit) {
            (Ok(()), _) => Ok(()),
            (Err(_), Some(e)) => Err(e),
            (Err(other), None) => Err(rollout_error(other)),
        }
    }

    fn open_session(&self, first_frame: &RgbImage) -> Result<SessionState, EngineError> {
        self.model
            .session_state(first_frame.as_raw())
            .map(SessionState::Pixel)
            .map_err(rollout_error)
    }

    fn continue_session(
        &self,
        state: &mut SessionState,
        job: &SessionChunkJob,
    ) -> Result<ChunkFrames, EngineError> {
        let queued = job.submitted.elapsed();
        let SessionState::Pixel(state) = state else {
            return Err(EngineError::Internal(
                "a session opened on another backbone reached the pixel model".into(),
            ));
        };
        let started = Instant::now();
        let (video, joints) = render_and_pack(&job.robot, &job.camera, &job.rows)?;
        let render = started.elapsed();
        let options = PixelRolloutOptions {
            max_batch: 1,
            deadline: job.deadline,
            cancel: Some(job.cancel.clone()),
        };
        let rollout_started = Instant::now();
        let chunk = PixelCandidate {
            action_video: &video,
            joints: &joints,
        };
        let raw = self
            .model
            .continue_session(state, &chunk, job.rows.len(), job.task, &options)
            .map_err(rollout_error)?;
        let s = self.model.config().frame_size as u32;
        let frames = frames_from_raw(s, raw)
            .ok_or_else(|| EngineError::Internal("a predicted frame has the wrong size".into()))?;
        Ok(ChunkFrames {
            frames,
            timings: pixel_timings(queued, render, rollout_started),
        })
    }
}

/// The model's `s` x `s` RGB8 frames as images; `None` if one has the wrong size.
fn frames_from_raw(s: u32, raw: Vec<Vec<u8>>) -> Option<Vec<RgbImage>> {
    raw.into_iter()
        .map(|raw| RgbImage::from_raw(s, s, raw))
        .collect()
}

/// A pixel rollout's timings: no tokenizer, so no encode or decode stage; the rollout runs
/// from `rollout_started` to now.
fn pixel_timings(queued: Duration, render: Duration, rollout_started: Instant) -> RolloutTimings {
    RolloutTimings {
        queued,
        render,
        encode: Duration::ZERO,
        rollout: rollout_started.elapsed(),
        decode: Duration::ZERO,
    }
}
