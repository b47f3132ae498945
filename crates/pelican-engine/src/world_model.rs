//! The world-model rollout job (report Sec. 3, 3.4): from one initial frame and `M` candidate
//! action trajectories, render each candidate's skeleton action video (Sec. 3.2), pack its rows
//! into the unified 28-d layout, encode the first frame once and every action video with the
//! tokenizer, roll out all candidates batched, decode, and hand each candidate over as soon as
//! it is finished. The model runs on its own thread behind a bounded queue.
//!
//! Checkpoint folder layout (what [`WorldModelHandle::load`] reads):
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
//!
//! Frame count: the tokenizer groups `1 + 4 k` frames into `1 + k` latents (temporal factor 4),
//! so a trajectory needs `1 + 4 k` rows (k >= 1); the rollout returns one frame per row, frame
//! 0 being the decoded initial frame.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc as std_mpsc;
use std::time::{Duration, Instant};

use candle_core::{Device, Tensor};
use image::RgbImage;
use pelican_embodiment::chunk::interpolate_chunk;
use pelican_embodiment::{ActionRows, Camera, Clamp, Robot, UNIFIED_DIM, render_action_video};
use pelican_models::tokenizer::{VideoTokenizer, load_tokenizer};
use pelican_models::world_model::flow::DEFAULT_SHIFT;
use pelican_models::world_model::rollout::{
    CandidateActions, RolloutMode, RolloutOptions, RolloutRequest, rollout,
};
use pelican_models::world_model::{TextInput, TextSource, WorldModel, WorldModelError};
use tokio::sync::{mpsc, watch};

use crate::components::Component;
use crate::embodiment::{
    CameraInput, Embodiments, MAX_ACTION_ROWS, TrajectoryInput, ValidTrajectory,
};
use crate::error::EngineError;
use crate::model_version::ModelVersion;
use crate::validation::{FieldPath, ValidationError, check_count};

/// Most candidates in one request.
pub const MAX_CANDIDATES: usize = 32;
/// Longest instruction in bytes.
pub const MAX_INSTRUCTION_BYTES: usize = 2048;
/// Most sampling steps of the bidirectional sampler.
pub const MAX_SAMPLING_STEPS: u32 = 200;
/// Most pixels of one request's action videos, candidates x rows x width x height (2^29:
/// e.g. 32 candidates of 33 rows at 480x640 fit). Every candidate's action video is rendered
/// at the camera's size before encoding, so this bounds the memory one request can claim on
/// the model thread.
pub const MAX_ROLLOUT_PIXELS: u64 = 1 << 29;
/// File of the task instructions, in task-id order.
pub const TASKS_FILE: &str = "tasks.json";
/// Sub-folder of the tokenizer.
pub const TOKENIZER_DIR: &str = "tokenizer";

/// A rollout request as the caller gave it (the initial frame already decoded).
#[derive(Debug, Clone)]
pub struct RolloutsInput {
    pub initial_frame: RgbImage,
    pub instruction: String,
    pub robot: String,
    pub camera: CameraInput,
    pub candidates: Vec<TrajectoryInput>,
    pub seed: u64,
    /// 0: the causal student; otherwise Euler steps of the bidirectional model.
    pub sampling_steps: u32,
}

/// A rollout request whose model-independent limits hold: a known robot and camera, a frame of
/// the camera's size, a non-empty instruction, 1..=32 valid trajectories of one row count.
#[derive(Debug, Clone)]
pub struct ValidGenerateRollouts {
    initial_frame: RgbImage,
    instruction: String,
    robot: Robot,
    camera: Camera,
    candidates: Vec<ValidTrajectory>,
    seed: u64,
    sampling_steps: u32,
}

impl ValidGenerateRollouts {
    pub fn new(embodiments: &Embodiments, input: RolloutsInput) -> Result<Self, EngineError> {
        let RolloutsInput {
            initial_frame,
            instruction,
            robot,
            camera,
            candidates,
            seed,
            sampling_steps,
        } = input;
        let instruction_field = FieldPath::root("instruction");
        if instruction.is_empty() {
            return Err(instruction_field.error("must not be empty").into());
        }
        if instruction.len() > MAX_INSTRUCTION_BYTES {
            return Err(instruction_field
                .error(format!(
                    "must be at most {MAX_INSTRUCTION_BYTES} bytes, got {}",
                    instruction.len()
                ))
                .into());
        }
        if sampling_steps > MAX_SAMPLING_STEPS {
            return Err(FieldPath::root("sampling_steps")
                .error(format!(
                    "must be at most {MAX_SAMPLING_STEPS}, got {sampling_steps}"
                ))
                .into());
        }
        let robot = embodiments
            .robot(&FieldPath::root("robot"), &robot)?
            .clone();
        let camera = embodiments.camera(&FieldPath::root("camera"), &robot, camera)?;
        let (w, h) = initial_frame.dimensions();
        if (w, h) != (camera.width(), camera.height()) {
            return Err(FieldPath::root("initial_frame")
                .error(format!(
                    "must be the camera's size {}x{}, got {w}x{h}",
                    camera.width(),
                    camera.height()
                ))
                .into());
        }
        let root = FieldPath::root("candidates");
        check_count(&root, candidates.len(), 1, MAX_CANDIDATES)?;
        let mut valid: Vec<ValidTrajectory> = Vec::with_capacity(candidates.len());
        for (i, trajectory) in candidates.into_iter().enumerate() {
            let field = root.index(i);
            let t = embodiments.trajectory(&field, &robot, trajectory)?;
            let rows = valid.first().map(|first| first.rows().len());
            if let Some(expected) = rows.filter(|&n| n != t.rows().len()) {
                return Err(field
                    .field("values")
                    .error(format!(
                        "every candidate must have the same number of rows: candidates[0] has \
                         {expected}, this one has {}",
                        t.rows().len()
                    ))
                    .into());
            }
            valid.push(t);
        }
        let request = Self {
            initial_frame,
            instruction,
            robot,
            camera,
            candidates: valid,
            seed,
            sampling_steps,
        };
        request.check_pixels(&root)?;
        Ok(request)
    }

    /// The action videos of all candidates stay within [`MAX_ROLLOUT_PIXELS`].
    fn check_pixels(&self, field: &FieldPath) -> Result<(), ValidationError> {
        let (m, rows) = (self.num_candidates() as u64, self.rows() as u64);
        let (w, h) = (
            u64::from(self.camera.width()),
            u64::from(self.camera.height()),
        );
        let pixels = m * rows * w * h;
        if pixels > MAX_ROLLOUT_PIXELS {
            return Err(field.error(format!(
                "candidates x rows x width x height must be at most {MAX_ROLLOUT_PIXELS} pixels \
                 (action videos are rendered at the camera's size), got {m} x {rows} x {w} x {h} \
                 = {pixels}"
            )));
        }
        Ok(())
    }

    pub fn num_candidates(&self) -> usize {
        self.candidates.len()
    }

    /// Rows per candidate (all candidates have the same count).
    pub fn rows(&self) -> usize {
        self.candidates[0].rows().len()
    }

    pub fn robot(&self) -> &Robot {
        &self.robot
    }

    pub fn camera(&self) -> &Camera {
        &self.camera
    }

    pub fn initial_frame(&self) -> &RgbImage {
        &self.initial_frame
    }

    pub fn instruction(&self) -> &str {
        &self.instruction
    }

    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// Candidate rows in the robot's URDF joint order.
    pub fn candidate_rows(&self) -> impl ExactSizeIterator<Item = &[Vec<f64>]> + '_ {
        self.candidates.iter().map(|c| c.rows())
    }

    /// Resamples every candidate to `rows` rows (report Sec. 4.7: a policy's chunk is
    /// interpolated to the world model's frame count): linear interpolation along the
    /// polyline from the first row (the current state) through the others, so joint limits
    /// that held for the given rows hold for the new ones.
    pub fn resample(self, rows: usize) -> Result<Self, EngineError> {
        let field = FieldPath::root("interpolate_to");
        check_count(&field, rows, 2, MAX_ACTION_ROWS)?;
        let candidates = self
            .candidates
            .iter()
            .enumerate()
            .map(|(i, c)| {
                let native = c.rows();
                interpolate_chunk(&native[0], &native[1..], rows)
                    .map(ValidTrajectory::from_checked_rows)
                    .map_err(|e| {
                        EngineError::Invalid(
                            FieldPath::root("candidates")
                                .index(i)
                                .error(format!("cannot interpolate: {e}")),
                        )
                    })
            })
            .collect::<Result<Vec<_>, _>>()?;
        let resampled = Self { candidates, ..self };
        resampled.check_pixels(&field)?;
        Ok(resampled)
    }

    /// Feeds everything that determines the rollouts into `hasher` (content-addressed caches).
    pub fn fingerprint(&self, hasher: &mut sha2::Sha256) {
        use sha2::Digest;
        let (w, h) = self.initial_frame.dimensions();
        hasher.update(w.to_le_bytes());
        hasher.update(h.to_le_bytes());
        hasher.update(self.initial_frame.as_raw());
        for text in [self.instruction.as_str(), self.robot.name()] {
            hasher.update((text.len() as u64).to_le_bytes());
            hasher.update(text.as_bytes());
        }
        // Debug formatting of f64 round-trips exactly, so equal specs hash equally.
        let camera = format!("{:?}", self.camera.spec());
        hasher.update((camera.len() as u64).to_le_bytes());
        hasher.update(camera.as_bytes());
        hasher.update((self.candidates.len() as u64).to_le_bytes());
        for c in &self.candidates {
            hasher.update((c.rows().len() as u64).to_le_bytes());
            for v in c.rows().iter().flatten() {
                hasher.update(v.to_bits().to_le_bytes());
            }
        }
        hasher.update(self.seed.to_le_bytes());
        hasher.update(self.sampling_steps.to_le_bytes());
    }
}

/// Stage timings of one finished candidate. Rendering and encoding are shared by the request.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RolloutTimings {
    pub queued: Duration,
    pub render: Duration,
    pub encode: Duration,
    /// From the start of the rollout until this candidate's latents were ready, decoding of
    /// earlier candidates excluded.
    pub rollout: Duration,
    pub decode: Duration,
}

/// One finished candidate.
#[derive(Debug, Clone)]
pub struct FinishedCandidate {
    /// Index into the request's candidates.
    pub index: usize,
    /// One frame per action row, frame 0 being the decoded initial frame.
    pub frames: Vec<RgbImage>,
    pub timings: RolloutTimings,
}

/// What the model thread needs to know before a request is queued.
#[derive(Debug, Clone)]
struct ModelLimits {
    tasks: Vec<String>,
    temporal_factor: usize,
    spatial_factor: usize,
}

impl ModelLimits {
    /// Model-dependent checks: row count, frame size and instruction; returns the task id.
    fn check(&self, request: &ValidGenerateRollouts) -> Result<u32, ValidationError> {
        let r = self.temporal_factor;
        let rows = request.rows();
        if rows < 1 + r || !(rows - 1).is_multiple_of(r) {
            return Err(FieldPath::root("candidates")
                .index(0)
                .field("values")
                .error(format!(
                    "the world model needs 1 + {r} k rows (k >= 1: {}, {}, ...), got {rows}",
                    1 + r,
                    1 + 2 * r
                )));
        }
        let s = self.spatial_factor as u32;
        let (w, h) = request.initial_frame.dimensions();
        if !w.is_multiple_of(s) || !h.is_multiple_of(s) {
            return Err(FieldPath::root("initial_frame").error(format!(
                "width and height must be multiples of {s} for the tokenizer, got {w}x{h}"
            )));
        }
        self.tasks
            .iter()
            .position(|t| *t == request.instruction)
            .map(|i| i as u32)
            .ok_or_else(|| {
                FieldPath::root("instruction").error(format!(
                    "must be one of the {} tasks this checkpoint was trained on: {:?}",
                    self.tasks.len(),
                    self.tasks
                ))
            })
    }
}

/// Settings of the world-model queue.
#[derive(Debug, Clone)]
pub struct WorldModelQueueConfig {
    /// Requests waiting behind the running one; more are refused as overloaded.
    pub capacity: usize,
    /// Candidates per network batch.
    pub max_batch: usize,
}

impl Default for WorldModelQueueConfig {
    fn default() -> Self {
        Self {
            capacity: 8,
            max_batch: 8,
        }
    }
}

struct Job {
    request: ValidGenerateRollouts,
    task: u32,
    deadline: Option<Instant>,
    cancel: Arc<AtomicBool>,
    submitted: Instant,
    out: mpsc::Sender<Result<FinishedCandidate, EngineError>>,
}

/// Candidates of one request, in completion order. Dropping it stops the work.
#[derive(Debug)]
pub struct RolloutStream {
    rx: mpsc::Receiver<Result<FinishedCandidate, EngineError>>,
    cancel: Arc<AtomicBool>,
}

impl RolloutStream {
    /// The next finished candidate, an error that ends the request, or `None` when all are done.
    pub async fn next(&mut self) -> Option<Result<FinishedCandidate, EngineError>> {
        self.rx.recv().await
    }
}

impl Drop for RolloutStream {
    fn drop(&mut self) {
        self.cancel.store(true, Ordering::Relaxed);
    }
}

/// A loaded world model and tokenizer on their own thread. Cheap to clone.
#[derive(Debug, Clone)]
pub struct WorldModelHandle {
    jobs: std_mpsc::SyncSender<Job>,
    /// Requests queued and not yet taken by the model thread (the `pelican_queue_depth` gauge).
    waiting: Arc<std::sync::atomic::AtomicUsize>,
    limits: Arc<ModelLimits>,
    versions: Vec<ModelVersion>,
    health: watch::Receiver<bool>,
    capacity: usize,
}

fn unavailable(dir: &Path, reason: impl std::fmt::Display) -> EngineError {
    EngineError::Unavailable {
        component: Component::WorldModel,
        reason: format!("cannot load {}: {reason}", dir.display()),
    }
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

impl WorldModelHandle {
    /// Loads the checkpoint and its tokenizer (f32 on CPU) and starts the model thread.
    pub fn load(dir: &Path, queue: &WorldModelQueueConfig) -> Result<Self, EngineError> {
        let device = Device::Cpu;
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
        if queue.capacity == 0 || queue.max_batch == 0 {
            return Err(EngineError::Internal(
                "world-model queue capacity and max_batch must be >= 1".into(),
            ));
        }
        let limits = Arc::new(ModelLimits {
            tasks,
            temporal_factor: tokenizer.temporal_factor(),
            spatial_factor: tokenizer.spatial_factor(),
        });
        let versions = vec![
            ModelVersion::of_dirs("world_model", &[dir])?,
            ModelVersion::of_dirs("tokenizer", &[&tokenizer_dir])?,
        ];
        let (jobs, receiver) = std_mpsc::sync_channel::<Job>(queue.capacity);
        let (health_tx, health) = watch::channel(true);
        let waiting = Arc::new(std::sync::atomic::AtomicUsize::new(0));
        let runner = ModelThread {
            model,
            tokenizer,
            max_batch: queue.max_batch,
            waiting: waiting.clone(),
        };
        std::thread::Builder::new()
            .name("world-model".into())
            .spawn(move || runner.serve(receiver, health_tx))
            .map_err(|e| {
                EngineError::Internal(format!("cannot start the world-model thread: {e}"))
            })?;
        tracing::info!(model = %dir.display(), sha256 = %versions[0].sha256, "world model loaded");
        Ok(Self {
            jobs,
            waiting,
            limits,
            versions,
            health,
            capacity: queue.capacity,
        })
    }

    /// The world model's and the tokenizer's identities.
    pub fn versions(&self) -> &[ModelVersion] {
        &self.versions
    }

    pub fn health(&self) -> watch::Receiver<bool> {
        self.health.clone()
    }

    /// Queues `request`; candidates arrive on the returned stream as they finish. Work stops
    /// at `deadline` or when the stream is dropped.
    pub fn generate(
        &self,
        request: ValidGenerateRollouts,
        deadline: Option<Instant>,
    ) -> Result<RolloutStream, EngineError> {
        let task = self.limits.check(&request)?;
        let (out, rx) = mpsc::channel(request.num_candidates() + 1);
        let cancel = Arc::new(AtomicBool::new(false));
        let job = Job {
            request,
            task,
            deadline,
            cancel: cancel.clone(),
            submitted: Instant::now(),
            out,
        };
        // Counted before sending so the model thread never sees the count go below zero.
        self.waiting.fetch_add(1, Ordering::Relaxed);
        let sent = self.jobs.try_send(job);
        if sent.is_err() {
            self.waiting.fetch_sub(1, Ordering::Relaxed);
        }
        metrics::gauge!("pelican_queue_depth", "backend" => "world-model")
            .set(self.waiting.load(Ordering::Relaxed) as f64);
        sent.map_err(|e| match e {
            std_mpsc::TrySendError::Full(_) => EngineError::Overloaded {
                what: "world-model queue".into(),
                limit: self.capacity,
                retry_after_ms: 1000,
            },
            std_mpsc::TrySendError::Disconnected(_) => EngineError::Unavailable {
                component: Component::WorldModel,
                reason: "the world-model thread has stopped".into(),
            },
        })?;
        Ok(RolloutStream { rx, cancel })
    }
}

/// Publishes `false` when the model thread ends, however it ends.
struct HealthGuard(watch::Sender<bool>);

impl Drop for HealthGuard {
    fn drop(&mut self) {
        let _ = self.0.send(false);
    }
}

struct ModelThread {
    model: WorldModel,
    tokenizer: Box<dyn VideoTokenizer>,
    max_batch: usize,
    waiting: Arc<std::sync::atomic::AtomicUsize>,
}

impl ModelThread {
    fn serve(self, jobs: std_mpsc::Receiver<Job>, health: watch::Sender<bool>) {
        let _guard = HealthGuard(health);
        while let Ok(job) = jobs.recv() {
            let left = self
                .waiting
                .fetch_sub(1, Ordering::Relaxed)
                .saturating_sub(1);
            metrics::gauge!("pelican_queue_depth", "backend" => "world-model").set(left as f64);
            if job.cancel.load(Ordering::Relaxed) || job.out.is_closed() {
                continue;
            }
            let out = job.out.clone();
            if let Err(error) = self.run(job) {
                // The receiver may be gone (client cancelled); nothing else to tell then.
                let _ = out.blocking_send(Err(error));
            }
        }
    }

    fn run(&self, job: Job) -> Result<(), EngineError> {
        let queued = job.submitted.elapsed();
        if job.deadline.is_some_and(|d| Instant::now() >= d) {
            return Err(EngineError::DeadlineExceeded {
                stage: "world-model queue".into(),
            });
        }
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
        let mut send_failed = false;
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
                if job.out.blocking_send(Ok(finished)).is_err() {
                    send_failed = true;
                    job.cancel.store(true, Ordering::Relaxed);
                    return Err(WorldModelError::Cancelled { steps_done: 0 });
                }
                Ok(())
            },
        );
        match result {
            Ok(_) => Ok(()),
            Err(_) if send_failed => Err(EngineError::Cancelled {
                stage: "rollout".into(),
            }),
            Err(e) => Err(rollout_error(e)),
        }
    }

    /// Frames (all of one size) -> latents `[1, C_z, T_lat, H / 8, W / 8]`.
    fn encode(&self, frames: &[RgbImage]) -> Result<Tensor, EngineError> {
        let video = frames_to_tensor(frames)?;
        self.tokenizer.encode(&video).map_err(rollout_error)
    }

    /// URDF-order rows -> unified values `[T + 1, 28]`.
    fn pack(&self, robot: &Robot, trajectory: &ValidTrajectory) -> Result<Tensor, EngineError> {
        let rows = robot
            .mapping()
            .pack(robot.model(), trajectory.rows(), Clamp::Reject)
            .map_err(|e| EngineError::Internal(format!("packing validated rows: {e}")))?;
        let flat: Vec<f32> = rows.iter().flatten().map(|&v| v as f32).collect();
        Tensor::from_vec(flat, (rows.len(), UNIFIED_DIM), &Device::Cpu).map_err(internal)
    }
}

fn internal(e: candle_core::Error) -> EngineError {
    EngineError::Internal(format!("world model tensors: {e}"))
}

fn rollout_error(e: WorldModelError) -> EngineError {
    match e {
        WorldModelError::Cancelled { .. } => EngineError::Cancelled {
            stage: "rollout".into(),
        },
        WorldModelError::DeadlineExceeded { .. } => EngineError::DeadlineExceeded {
            stage: "rollout".into(),
        },
        other @ (WorldModelError::Candle(_)
        | WorldModelError::Config { .. }
        | WorldModelError::Input { .. }
        | WorldModelError::Io { .. }
        | WorldModelError::Json { .. }
        | WorldModelError::Checkpoint { .. }) => {
            EngineError::Internal(format!("world model: {other}"))
        }
    }
}

/// RGB8 frames -> `[1, 3, T, H, W]` in `[-1, 1]` (the tokenizer's input range).
pub fn frames_to_tensor(frames: &[RgbImage]) -> Result<Tensor, EngineError> {
    let (w, h) = frames
        .first()
        .map(|f| f.dimensions())
        .ok_or_else(|| EngineError::Internal("no frames to encode".into()))?;
    let (w, h, t) = (w as usize, h as usize, frames.len());
    let mut data = vec![0f32; 3 * t * h * w];
    for (ti, frame) in frames.iter().enumerate() {
        for (i, px) in frame.pixels().enumerate() {
            for c in 0..3 {
                data[((c * t + ti) * h * w) + i] = f32::from(px[c]) / 127.5 - 1.0;
            }
        }
    }
    Tensor::from_vec(data, (1, 3, t, h, w), &Device::Cpu).map_err(internal)
}

/// `[1, 3, T, H, W]` in `[-1, 1]` -> RGB8 frames (rounded to the nearest level).
pub fn tensor_to_frames(video: &Tensor) -> Result<Vec<RgbImage>, candle_core::Error> {
    let (_, _, t, h, w) = video.dims5()?;
    let data = video.flatten_all()?.to_vec1::<f32>()?;
    let to_u8 = |v: f32| ((v.clamp(-1.0, 1.0) + 1.0) * 127.5).round() as u8;
    Ok((0..t)
        .map(|ti| {
            RgbImage::from_fn(w as u32, h as u32, |x, y| {
                let i = y as usize * w + x as usize;
                image::Rgb([0, 1, 2].map(|c| to_u8(data[(c * t + ti) * h * w + i])))
            })
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_round_trip_through_the_tokenizer_range() {
        let a = RgbImage::from_fn(8, 4, |x, y| image::Rgb([x as u8 * 30, y as u8 * 60, 255]));
        let b = RgbImage::from_fn(8, 4, |x, _| image::Rgb([0, 128, x as u8]));
        let t = frames_to_tensor(&[a.clone(), b.clone()]).unwrap();
        assert_eq!(t.dims(), &[1, 3, 2, 4, 8]);
        let back = tensor_to_frames(&t).unwrap();
        assert_eq!(back, vec![a, b]);
    }

    /// The Panda's first registry camera scaled to `size x size` pixels.
    fn scaled_camera(emb: &Embodiments, size: u32) -> pelican_embodiment::CameraSpec {
        let robot = emb.registry().get("franka_panda").unwrap();
        let spec = robot.cameras().values().next().unwrap().spec().clone();
        let (sx, sy) = (
            f64::from(size) / f64::from(spec.width),
            f64::from(size) / f64::from(spec.height),
        );
        pelican_embodiment::CameraSpec {
            fx: spec.fx * sx,
            fy: spec.fy * sy,
            cx: spec.cx * sx,
            cy: spec.cy * sy,
            width: size,
            height: size,
            ..spec
        }
    }

    #[test]
    fn row_counts_follow_the_temporal_factor() {
        let limits = ModelLimits {
            tasks: vec!["pick".into()],
            temporal_factor: 4,
            spatial_factor: 8,
        };
        let emb = Embodiments::load(&pelican_embodiment::registry::bundled_robots_dir()).unwrap();
        let request = |rows: usize, instruction: &str| {
            let values = (0..rows)
                .flat_map(|_| [0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8, 0.03])
                .collect();
            ValidGenerateRollouts::new(
                &emb,
                RolloutsInput {
                    initial_frame: RgbImage::new(64, 64),
                    instruction: instruction.into(),
                    robot: "franka_panda".into(),
                    camera: CameraInput::Spec(scaled_camera(&emb, 64)),
                    candidates: vec![TrajectoryInput {
                        layout: Some(crate::embodiment::Layout::UrdfJointOrder),
                        row_width: 8,
                        values,
                        clamp_to_limits: false,
                    }],
                    seed: 0,
                    sampling_steps: 0,
                },
            )
            .unwrap()
        };
        assert_eq!(limits.check(&request(5, "pick")).unwrap(), 0);
        assert_eq!(limits.check(&request(9, "pick")).unwrap(), 0);
        for rows in [1, 4, 6] {
            let err = limits.check(&request(rows, "pick")).unwrap_err();
            assert_eq!(err.field, "candidates[0].values", "{rows} rows");
        }
        let err = limits.check(&request(5, "place")).unwrap_err();
        assert_eq!(err.field, "instruction");
    }

    #[test]
    fn action_video_pixels_are_bounded() {
        let emb = Embodiments::load(&pelican_embodiment::registry::bundled_robots_dir()).unwrap();
        let request = |size: u32, candidates: usize, rows: usize| {
            let values: Vec<f64> = (0..rows)
                .flat_map(|_| [0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8, 0.03])
                .collect();
            ValidGenerateRollouts::new(
                &emb,
                RolloutsInput {
                    initial_frame: RgbImage::new(size, size),
                    instruction: "pick".into(),
                    robot: "franka_panda".into(),
                    camera: CameraInput::Spec(scaled_camera(&emb, size)),
                    candidates: (0..candidates)
                        .map(|_| TrajectoryInput {
                            layout: Some(crate::embodiment::Layout::UrdfJointOrder),
                            row_width: 8,
                            values: values.clone(),
                            clamp_to_limits: false,
                        })
                        .collect(),
                    seed: 0,
                    sampling_steps: 0,
                },
            )
        };
        // 32 x 64 x 512 x 512 = 2^29 pixels: at the limit.
        request(512, 32, 64).unwrap();
        let err = request(512, 32, 65).unwrap_err().to_string();
        assert!(err.starts_with("`candidates`"), "{err}");
        assert!(err.contains(&MAX_ROLLOUT_PIXELS.to_string()), "{err}");
        // Interpolation multiplies the rows: checked again.
        let small = request(2048, 1, 2).unwrap();
        let err = small.resample(256).unwrap_err().to_string();
        assert!(err.starts_with("`interpolate_to`"), "{err}");
    }
}
