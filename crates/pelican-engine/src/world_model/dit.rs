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
use pelican_models::world_model::causal::ChunkSolver;
use pelican_models::world_model::flow::DEFAULT_SHIFT;
use pelican_models::world_model::rollout::{
    CandidateActions, CausalSession, RolloutMode, RolloutOptions, RolloutRequest, rollout,
};
use pelican_models::world_model::{TextInput, TextSource, WorldModel, WorldModelError};

use super::backbone::{
    ChunkFrames, FinishedCandidate, RolloutJob, RolloutTimings, SessionChunkJob, SessionState,
    WorldModelBackbone, unavailable,
};
use super::frames::{frames_to_tensor, internal, rollout_error, tensor_to_frames};
use super::limits::{MemoryModel, ModelLimits};
use super::{TASKS_FILE, TOKENIZER_DIR};
use crate::backend::config::BackendConfig;
use crate::components::Component;
use crate::embodiment::ValidTrajectory;
use crate::error::EngineError;
use crate::model_version::ModelVersion;
use crate::validation::FieldPath;

/// The DiT, its tokenizer and what they accept.
pub struct DitBackbone {
    model: WorldModel,
    tokenizer: Box<dyn VideoTokenizer>,
    device: Device,
    max_batch: usize,
    limits: ModelLimits,
    versions: Vec<ModelVersion>,
}

/// What a DiT session keeps between chunks: the encoded first frame, the causal rollout (its
/// KV cache and noise stream; created on the first chunk, which brings the seed) and every
/// row so far (URDF order), from which each chunk's action conditions are rebuilt.
#[derive(Debug)]
pub struct DitSession {
    first_latent: Tensor,
    rollout: Option<CausalSession>,
    rows: Vec<Vec<f64>>,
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
        self.pack_rows(robot, trajectory.rows())
    }

    fn pack_rows(&self, robot: &Robot, rows: &[Vec<f64>]) -> Result<Tensor, EngineError> {
        let rows = robot
            .mapping()
            .pack(robot.model(), rows, Clamp::Reject)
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

    fn open_session(&self, first_frame: &RgbImage) -> Result<SessionState, EngineError> {
        let first_latent = self
            .encode(std::slice::from_ref(first_frame))?
            .squeeze(0)
            .map_err(internal)?;
        Ok(SessionState::Dit(Box::new(DitSession {
            first_latent,
            rollout: None,
            rows: Vec::new(),
        })))
    }

    /// A chunk of the causal student: the rows so far and the chunk's are rendered, packed
    /// and encoded as one action sequence (the tokenizer is causal in time, so earlier frames'
    /// action latents do not change), the rollout is extended by the chunk's latent frames
    /// from its KV cache, and the new latent frames are decoded. The student predicts
    /// `temporal_factor` frames per latent frame, so a chunk brings a multiple of it.
    fn continue_session(
        &self,
        state: &mut SessionState,
        job: &SessionChunkJob,
    ) -> Result<ChunkFrames, EngineError> {
        let queued = job.submitted.elapsed();
        let SessionState::Dit(session) = state else {
            return Err(EngineError::Internal(
                "a session opened on another backbone reached the DiT".into(),
            ));
        };
        let factor = self.tokenizer.temporal_factor();
        let new_rows = job.rows.len().saturating_sub(1);
        if new_rows == 0 || !new_rows.is_multiple_of(factor) {
            return Err(FieldPath::root("chunk")
                .field("actions")
                .field("values")
                .error(format!(
                    "the latent DiT predicts {factor} frames per latent frame, so a chunk needs \
                     a multiple of {factor} rows after row 0; got {new_rows}"
                ))
                .into());
        }
        let mut rows = session.rows.clone();
        if rows.is_empty() {
            rows.push(job.rows[0].clone());
        }
        rows.extend(job.rows[1..].iter().cloned());

        let started = Instant::now();
        let video = render_action_video(
            &job.robot,
            &job.camera,
            ActionRows::Native(&rows),
            Clamp::Reject,
        )
        .map_err(|e| EngineError::Internal(format!("rendering validated rows: {e}")))?;
        let render = started.elapsed();
        let started = Instant::now();
        let cfg = self.model.config();
        let actions = pelican_models::world_model::ActionConditions {
            values: match &cfg.action {
                Some(_) => Some(
                    self.pack_rows(&job.robot, &rows)?
                        .unsqueeze(0)
                        .map_err(internal)?,
                ),
                None => None,
            },
            video_latents: match &cfg.context {
                Some(_) => Some(self.encode(&video)?),
                None => None,
            },
        };
        let encode = started.elapsed();

        let rollout_started = Instant::now();
        let causal = match &mut session.rollout {
            Some(r) => r,
            None => session.rollout.insert(
                CausalSession::new(
                    &self.model,
                    &session.first_latent,
                    job.seed,
                    ChunkSolver::student(),
                    None,
                )
                .map_err(rollout_error)?,
            ),
        };
        let total = 1 + (rows.len() - 1) / factor;
        let text = TextInput::Tasks(vec![job.task]);
        causal
            .extend(
                &self.model,
                &text,
                &actions,
                total,
                job.deadline,
                Some(&job.cancel),
            )
            .map_err(rollout_error)?;
        let rollout = rollout_started.elapsed();
        let started = Instant::now();
        let decoded = self
            .tokenizer
            .decode(causal.latents())
            .map_err(rollout_error)?;
        let mut frames = tensor_to_frames(&decoded).map_err(internal)?;
        let decode = started.elapsed();
        if frames.len() != rows.len() {
            return Err(EngineError::Internal(format!(
                "the tokenizer decoded {} frames for {} rows",
                frames.len(),
                rows.len()
            )));
        }
        let frames = frames.split_off(frames.len() - new_rows);
        session.rows = rows;
        Ok(ChunkFrames {
            frames,
            timings: RolloutTimings {
                queued,
                render,
                encode,
                rollout,
                decode,
            },
        })
    }
}
