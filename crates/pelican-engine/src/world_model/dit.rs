//! The report's latent DiT (Sec. 3, 3.4) with its video tokenizer as a [`WorldModelBackbone`]:
//! render each candidate's skeleton action video (Sec. 3.2), pack its rows into the unified
//! 28-d layout, encode the first frame once and every action video with the tokenizer, roll
//! out all candidates batched, decode, and hand each candidate over as soon as it is finished.
//!
//! Checkpoint folder layout (what [`DitBackbone::load`] reads; file names in
//! `pelican_data::checkpoint`):
//!
//! ```text
//! DIR/
//!   config.json           DitConfig (pelican_models::world_model::checkpoint)
//!   model.safetensors     trainable parameters
//!   buffers.safetensors   MoE selection biases
//!   tasks.json            ["instruction of task 0", ...]: one entry per task of a task-table
//!                         text condition; a request's instruction must be one of them
//!   tokenizer/            a folder `pelican_models::tokenizer::load_tokenizer` reads
//!                         (PatchTokenizer `tokenizer.json` or a Wan2.1 VAE folder)
//! ```

use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use candle_core::{Device, Tensor};
use image::RgbImage;
use pelican_embodiment::{ActionRows, Clamp, Robot, UNIFIED_DIM, render_action_video};
use pelican_models::tokenizer::{VideoTokenizer, load_tokenizer};
use pelican_models::world_model::flow::DEFAULT_SHIFT;
use pelican_models::world_model::rollout::{
    CandidateActions, RolloutMode, RolloutOptions, RolloutRequest, rollout,
};
use pelican_models::world_model::{TextInput, TextSource, WorldModel, WorldModelError};

use super::backbone::{
    FinishedCandidate, RolloutJob, RolloutTimings, WorldModelBackbone, unavailable,
};
use super::frames::{frames_to_tensor, internal, rollout_error, tensor_to_frames};
use super::limits::{MemoryModel, ModelLimits};
use super::{TASKS_FILE, TOKENIZER_DIR};
use crate::backend::config::BackendConfig;
use crate::components::Component;
use crate::embodiment::ValidTrajectory;
use crate::error::EngineError;
use crate::model_version::ModelVersion;

/// The DiT, its tokenizer and what they accept.
pub struct DitBackbone {
    model: WorldModel,
    tokenizer: Box<dyn VideoTokenizer>,
    device: Device,
    max_batch: usize,
    limits: ModelLimits,
    versions: Vec<ModelVersion>,
}

fn read_tasks(dir: &Path, num_tasks: usize) -> Result<Vec<String>, EngineError> {
    let path = dir.join(TASKS_FILE);
    let text = std::fs::read_to_string(&path).map_err(|e| unavailable(&path, e))?;
    let tasks: Vec<String> = serde_json::from_str(&text).map_err(|e| unavailable(&path, e))?;
    if tasks.len() != num_tasks {
        return Err(unavailable(
            &path,
            format!(
                "{} instructions for a task table of {num_tasks}",
                tasks.len()
            ),
        ));
    }
    Ok(tasks)
}

impl DitBackbone {
    /// Loads the checkpoint and its tokenizer on `backend`'s device, candidates batched
    /// `max_batch` at a time.
    pub fn load(
        dir: &Path,
        backend: &BackendConfig,
        max_batch: usize,
    ) -> Result<Self, EngineError> {
        let (device, _dtype) = backend.resolve(Component::WorldModel)?;
        let model = pelican_models::world_model::checkpoint::load_model(dir, &device, false)
            .map_err(|e| unavailable(dir, e))?;
        let tokenizer_dir: PathBuf = dir.join(TOKENIZER_DIR);
        let tokenizer =
            load_tokenizer(&tokenizer_dir, &device).map_err(|e| unavailable(&tokenizer_dir, e))?;
        let cfg = model.config();
        if tokenizer.latent_channels() != cfg.latent_channels {
            return Err(unavailable(
                dir,
                format!(
                    "the tokenizer has {} latent channels, the model {}",
                    tokenizer.latent_channels(),
                    cfg.latent_channels
                ),
            ));
        }
        if let Some(action) = &cfg.action
            && action.action_dim != UNIFIED_DIM
        {
            return Err(unavailable(
                dir,
                format!(
                    "action_dim is {}, the service packs actions into the unified {UNIFIED_DIM}-d layout",
                    action.action_dim
                ),
            ));
        }
        let tasks = match &cfg.text {
            TextSource::TaskTable { num_tasks, .. } => read_tasks(dir, *num_tasks)?,
            TextSource::External { .. } => {
                return Err(unavailable(
                    dir,
                    "the text condition needs an external text encoder, which this build does not have",
                ));
            }
        };
        let limits = ModelLimits {
            tasks,
            temporal_factor: tokenizer.temporal_factor(),
            spatial_factor: tokenizer.spatial_factor(),
            frame_size: None,
            // Fitted to peak RSS of this build: 105 B per predicted pixel (64x64 and 256x256
            // cameras, M = 1 and 8, 17 rows); the attention term covers a 1024x1024 camera
            // (1 candidate, 5 rows: 11.3 GB measured, 16.7 GB estimated) and overestimates
            // 256x256 at M = 8 by 3.6x (1.9 GB measured).
            memory: MemoryModel {
                bytes_per_pixel: 115,
                bytes_per_token_pair: 38,
                pixels_per_token: 256,
            },
        };
        let versions = vec![
            ModelVersion::of_dirs("world_model", &[dir])?,
            ModelVersion::of_dirs("tokenizer", &[&tokenizer_dir])?,
        ];
        Ok(Self {
            model,
            tokenizer,
            device,
            max_batch,
            limits,
            versions,
        })
    }

    /// Frames (all of one size) -> latents `[1, C_z, T_lat, H / 8, W / 8]`.
    fn encode(&self, frames: &[RgbImage]) -> Result<Tensor, EngineError> {
        let video = frames_to_tensor(frames)?
            .to_device(&self.device)
            .map_err(internal)?;
        self.tokenizer.encode(&video).map_err(rollout_error)
    }

    /// URDF-order rows -> unified values `[T + 1, 28]`.
    fn pack(&self, robot: &Robot, trajectory: &ValidTrajectory) -> Result<Tensor, EngineError> {
        let rows = robot
            .mapping()
            .pack(robot.model(), trajectory.rows(), Clamp::Reject)
            .map_err(|e| EngineError::Internal(format!("packing validated rows: {e}")))?;
        let flat: Vec<f32> = rows.iter().flatten().map(|&v| v as f32).collect();
        Tensor::from_vec(flat, (rows.len(), UNIFIED_DIM), &self.device).map_err(internal)
    }
}

impl WorldModelBackbone for DitBackbone {
    fn name(&self) -> &'static str {
        "dit"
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
        let videos = request
            .candidates
            .iter()
            .map(|t| {
                render_action_video(
                    &request.robot,
                    &request.camera,
                    ActionRows::Native(t.rows()),
                    Clamp::Reject,
                )
                .map_err(|e| EngineError::Internal(format!("rendering validated rows: {e}")))
            })
            .collect::<Result<Vec<_>, _>>()?;
        let render = started.elapsed();

        let started = Instant::now();
        let cfg = self.model.config();
        let first = std::slice::from_ref(&request.initial_frame);
        let first_latent = self.encode(first)?.squeeze(0).map_err(internal)?;
        let mut candidates = Vec::with_capacity(videos.len());
        for (trajectory, video) in request.candidates.iter().zip(&videos) {
            let values = match &cfg.action {
                Some(_) => Some(self.pack(&request.robot, trajectory)?),
                None => None,
            };
            let video_latents = match &cfg.context {
                Some(_) => Some(self.encode(video)?.squeeze(0).map_err(internal)?),
                None => None,
            };
            candidates.push(CandidateActions {
                values,
                video_latents,
            });
        }
        let encode = started.elapsed();

        let mode = match request.sampling_steps {
            0 => RolloutMode::default(),
            steps => RolloutMode::Bidirectional {
                steps: steps as usize,
                shift: DEFAULT_SHIFT,
            },
        };
        let text = TextInput::Tasks(vec![job.task]);
        let latent_frames = 1 + (request.rows() - 1) / self.tokenizer.temporal_factor();
        let rollout_request = RolloutRequest {
            first_latent: &first_latent,
            candidates: &candidates,
            text: &text,
            latent_frames,
            seed: request.seed,
        };
        let options = RolloutOptions {
            mode,
            max_batch: self.max_batch,
            deadline: job.deadline,
            cancel: Some(job.cancel.clone()),
            decode: false,
        };
        let rollout_started = Instant::now();
        let mut decoding = Duration::ZERO;
        let mut emit_error = None;
        let result = rollout(
            &self.model,
            Some(self.tokenizer.as_ref()),
            &rollout_request,
            &options,
            &mut |candidate| {
                let rollout = rollout_started.elapsed().saturating_sub(decoding);
                let decode_started = Instant::now();
                let decoded = self.tokenizer.decode(&candidate.latents.unsqueeze(0)?)?;
                let frames = tensor_to_frames(&decoded)?;
                let decode = decode_started.elapsed();
                decoding += decode;
                let finished = FinishedCandidate {
                    index: candidate.index,
                    frames,
                    timings: RolloutTimings {
                        queued,
                        render,
                        encode,
                        rollout,
                        decode,
                    },
                };
                if let Err(e) = emit(finished) {
                    emit_error = Some(e);
                    job.cancel.store(true, Ordering::Relaxed);
                    return Err(WorldModelError::Cancelled { steps_done: 0 });
                }
                Ok(())
            },
        );
        match (result, emit_error) {
            (_, Some(e)) => Err(e),
            (Ok(_), None) => Ok(()),
            (Err(e), None) => Err(rollout_error(e)),
        }
    }
}
