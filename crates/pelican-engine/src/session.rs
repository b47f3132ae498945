//! Imagination sessions (report Sec. 4.8; docs/ARCHITECTURE.md, "Imagination sessions"): a
//! policy acts in the world model chunk by chunk. A [`Session`] keeps the backbone's state
//! between chunks ([`SessionState`]), so a chunk costs only its new frames and a session's
//! frames for chunks c1..cn equal one rollout of the chunks concatenated; after any chunk the
//! evaluator can score the prefix so far, and the dense reward over the scored prefixes comes
//! with it (`pelican_stats::reward::dense_return`).
//!
//! Limits: per server the open sessions ([`SessionConfig::open`], overloaded beyond it);
//! per session the chunks, the frames (the first included, at most the evaluator's longest
//! video so every prefix can be scored), the rows per chunk and the working memory, admitted
//! against the server's memory budget on open for the session's whole frame limit and held
//! until the [`Session`] is dropped. The idle limit is the caller's to enforce between
//! messages ([`Sessions::idle_error`]). Dropping a [`Session`] frees its place at once.

use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use image::RgbImage;
use pelican_embodiment::{Camera, Robot};
use pelican_models::evaluator::{Checklist, RgbFrame, Score};
use pelican_stats::reward::{RewardConfig, dense_return};
use tokio::sync::{OwnedSemaphorePermit, Semaphore};

use crate::components::Component;
use crate::embodiment::{CameraInput, Embodiments, MAX_ACTION_ROWS, TrajectoryInput};
use crate::error::EngineError;
use crate::evaluator::{self, EvaluatorHandle, ScoreInput, ValidScoreRollouts};
use crate::imagination::ValidJudgeSettings;
use crate::memory::MemoryPermit;
use crate::model_version::ModelVersion;
use crate::validation::{FieldPath, check_in_range};
use crate::world_model::{
    MAX_INSTRUCTION_BYTES, RolloutTimings, SessionChunkJob, SessionState, WorldModelHandle,
};

/// Default most open sessions per server.
pub const DEFAULT_MAX_OPEN: usize = 16;
/// Default most chunks per session.
pub const DEFAULT_MAX_CHUNKS: usize = 64;
/// Most frames of a session, the first included: the evaluator's longest video, so that every
/// prefix can be scored.
pub const MAX_SESSION_FRAMES: usize = evaluator::MAX_FRAMES;
/// Default longest wait for a client's next message.
pub const DEFAULT_IDLE: Duration = Duration::from_secs(60);
/// How far row 0 of a chunk may be from the previous chunk's last row, per value (radians,
/// metres, gripper opening).
pub const CONTINUATION_TOLERANCE: f64 = 1e-6;
/// Retry hint when every session place is taken.
const RETRY_AFTER_MS: u64 = 1000;

/// A server's open sessions and their limit. Cheap to clone; clones share the count (whoever
/// holds one can watch it), as clones of a `MemoryBudget` share the budget.
#[derive(Debug, Clone)]
pub struct OpenSessions {
    places: Arc<Semaphore>,
    max: usize,
}

impl OpenSessions {
    /// At most `max` sessions open at once.
    pub fn new(max: usize) -> Self {
        Self {
            places: Arc::new(Semaphore::new(max)),
            max,
        }
    }

    /// Sessions open now.
    pub fn count(&self) -> usize {
        self.max - self.places.available_permits()
    }

    /// Most sessions open at once.
    pub fn max(&self) -> usize {
        self.max
    }

    fn take(&self) -> Result<OwnedSemaphorePermit, EngineError> {
        let place =
            self.places
                .clone()
                .try_acquire_owned()
                .map_err(|_| EngineError::Overloaded {
                    what: "open imagination sessions (the server's limit)".into(),
                    limit: self.max,
                    retry_after_ms: RETRY_AFTER_MS,
                })?;
        metrics::gauge!(OPEN_SESSIONS).set(self.count() as f64);
        Ok(place)
    }
}

/// Gauge of the sessions open now.
pub const OPEN_SESSIONS: &str = "pelican_sessions_open";

/// The limits sessions run under.
#[derive(Debug, Clone)]
pub struct SessionConfig {
    /// Sessions open at once on the server (default [`DEFAULT_MAX_OPEN`]).
    pub open: OpenSessions,
    /// Chunks per session.
    pub max_chunks: usize,
    /// Frames per session, the first included; at most [`MAX_SESSION_FRAMES`].
    pub max_frames: usize,
    /// Longest wait for the client's next message.
    pub idle: Duration,
}

impl Default for SessionConfig {
    fn default() -> Self {
        Self {
            open: OpenSessions::new(DEFAULT_MAX_OPEN),
            max_chunks: DEFAULT_MAX_CHUNKS,
            max_frames: MAX_SESSION_FRAMES,
            idle: DEFAULT_IDLE,
        }
    }
}

/// A session's opening as the caller gave it (the first frame already decoded).
#[derive(Debug, Clone)]
pub struct SessionInput {
    pub initial_frame: RgbImage,
    pub instruction: String,
    pub robot: String,
    pub camera: CameraInput,
    pub seed: u64,
    /// 0: the server's limit.
    pub max_frames: u32,
    pub score_each_chunk: bool,
    pub checklist: Checklist,
    pub lambda: Option<f64>,
    pub tau_succ: Option<f64>,
    pub gamma: Option<f64>,
    pub beta: Option<f64>,
}

/// Sessions on one world model (and, for scoring, one evaluator). Cheap to clone; clones
/// share the count of open sessions.
#[derive(Debug, Clone)]
pub struct Sessions {
    world_model: WorldModelHandle,
    evaluator: Option<EvaluatorHandle>,
    embodiments: Embodiments,
    limits: SessionConfig,
}

/// The limits one open session runs under.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct OpenLimits {
    pub max_chunks: usize,
    pub max_frames: usize,
    pub max_rows_per_chunk: usize,
    pub idle: Duration,
    /// Working memory admitted, in bytes (0 without a memory budget).
    pub memory_bytes: u64,
}

/// The evaluator's judgement of a prefix and the dense reward so far.
#[derive(Debug, Clone, PartialEq)]
pub struct PrefixScores {
    pub score: Score,
    pub prefix_frames: usize,
    /// `R` over the scored prefixes (report Sec. 4.8).
    pub dense_reward: f64,
    pub scored_prefixes: usize,
    pub lambda: f64,
    pub tau_succ: f64,
}

/// One chunk's answer.
#[derive(Debug, Clone)]
pub struct ChunkOutcome {
    /// 0 for the first chunk.
    pub index: usize,
    /// One predicted frame per row after row 0.
    pub frames: Vec<RgbImage>,
    /// Index of `frames[0]` in the session's video (frame 0 is the first frame).
    pub first_frame_index: usize,
    pub scores: Option<PrefixScores>,
    pub timings: RolloutTimings,
    /// Time in the evaluator (queue included); zero when not scored.
    pub scoring: Duration,
}

impl Sessions {
    pub fn new(
        world_model: WorldModelHandle,
        evaluator: Option<EvaluatorHandle>,
        embodiments: Embodiments,
        limits: SessionConfig,
    ) -> Result<Self, EngineError> {
        if limits.open.max() == 0
            || limits.max_chunks == 0
            || !(2..=MAX_SESSION_FRAMES).contains(&limits.max_frames)
            || limits.idle.is_zero()
        {
            return Err(EngineError::Internal(format!(
                "session limits need max_open, max_chunks and idle above 0 and max_frames in \
                 2..={MAX_SESSION_FRAMES}, got {limits:?}"
            )));
        }
        Ok(Self {
            world_model,
            evaluator,
            embodiments,
            limits,
        })
    }

    pub fn limits(&self) -> &SessionConfig {
        &self.limits
    }

    /// Sessions open now.
    pub fn open_count(&self) -> usize {
        self.limits.open.count()
    }

    /// The models a session's answers depend on.
    pub fn models(&self) -> Vec<ModelVersion> {
        let mut models = self.world_model.versions().to_vec();
        models.extend(self.evaluator.iter().map(|e| e.version().clone()));
        models
    }

    /// The error that ends a session whose client sent nothing for [`SessionConfig::idle`].
    pub fn idle_error(&self) -> EngineError {
        EngineError::SessionLimit {
            reason: format!(
                "the session was idle for longer than its limit of {} ms between messages \
                 (the server's idle limit); it was closed and its memory freed",
                self.limits.idle.as_millis()
            ),
        }
    }

    /// Checks the opening, takes a session place and the session's memory, and computes the
    /// starting state on the model thread.
    pub async fn open(
        &self,
        input: SessionInput,
        deadline: Option<Instant>,
    ) -> Result<Session, EngineError> {
        let SessionInput {
            initial_frame,
            instruction,
            robot,
            camera,
            seed,
            max_frames,
            score_each_chunk,
            checklist,
            lambda,
            tau_succ,
            gamma,
            beta,
        } = input;
        let root = FieldPath::root("open");
        let instruction_field = root.field("instruction");
        if instruction.is_empty() || instruction.len() > MAX_INSTRUCTION_BYTES {
            return Err(instruction_field
                .error(format!(
                    "must be 1..={MAX_INSTRUCTION_BYTES} bytes, got {}",
                    instruction.len()
                ))
                .into());
        }
        let robot = self
            .embodiments
            .robot(&root.field("robot"), &robot)?
            .clone();
        let camera = self
            .embodiments
            .camera(&root.field("camera"), &robot, camera)?;
        let frame_field = root.field("initial_frame");
        let size = initial_frame.dimensions();
        if size != (camera.width(), camera.height()) {
            return Err(frame_field
                .error(format!(
                    "must be the camera's size {}x{}, got {}x{}",
                    camera.width(),
                    camera.height(),
                    size.0,
                    size.1
                ))
                .into());
        }
        let model = self.world_model.limits();
        model.check_frame(&frame_field, size)?;
        let task = model.task(&instruction_field, &instruction)?;
        let max_frames = match max_frames {
            0 => self.limits.max_frames,
            n => {
                let n = n as usize;
                if !(2..=self.limits.max_frames).contains(&n) {
                    return Err(root
                        .field("max_frames")
                        .error(format!(
                            "must be 0 (the server's limit) or in 2..={} (the server's limit of \
                             frames per session, the first frame included), got {n}",
                            self.limits.max_frames
                        ))
                        .into());
                }
                n
            }
        };
        let judge =
            ValidJudgeSettings::new(&instruction, checklist, lambda, tau_succ).map_err(|e| {
                // The evaluator's field names, placed under `open`.
                EngineError::Invalid(crate::ValidationError::new(
                    format!("open.{}", e.field),
                    e.reason,
                ))
            })?;
        let reward = RewardConfig {
            gamma: match gamma {
                Some(g) => check_in_range(&root.field("gamma"), g, 0.0, 1.0)?,
                None => RewardConfig::default().gamma,
            },
            beta: match beta {
                Some(b) if b.is_finite() && b >= 0.0 => b,
                Some(b) => {
                    return Err(root
                        .field("beta")
                        .error(format!("must be a finite number >= 0, got {b}"))
                        .into());
                }
                None => RewardConfig::default().beta,
            },
        };
        if score_each_chunk {
            self.evaluator()?;
        }
        let place = SessionPlace {
            _permit: self.limits.open.take()?,
            open: self.limits.open.clone(),
        };
        let chunk_rows = max_frames.min(MAX_ACTION_ROWS);
        let cost = model.session_memory_cost(size, max_frames, chunk_rows);
        let memory = match self.world_model.memory() {
            Some(budget) => Some(budget.admit(&cost)?),
            None => None,
        };
        let limits = OpenLimits {
            max_chunks: self.limits.max_chunks,
            max_frames,
            max_rows_per_chunk: chunk_rows,
            idle: self.limits.idle,
            memory_bytes: memory.as_ref().map_or(0, |_| cost.bytes),
        };
        let state = self
            .world_model
            .open_session(initial_frame.clone(), deadline)
            .await?;
        Ok(Session {
            _place: place,
            _memory: memory,
            world_model: self.world_model.clone(),
            evaluator: self.evaluator.clone(),
            embodiments: self.embodiments.clone(),
            robot,
            camera,
            task,
            seed,
            instruction,
            judge,
            score_each_chunk,
            reward,
            limits,
            state: Some(state),
            frames: vec![initial_frame],
            last_row: None,
            chunks: 0,
            progress: Vec::new(),
            validity: Vec::new(),
        })
    }

    fn evaluator(&self) -> Result<&EvaluatorHandle, EngineError> {
        evaluator_of(self.evaluator.as_ref())
    }
}

fn evaluator_of(evaluator: Option<&EvaluatorHandle>) -> Result<&EvaluatorHandle, EngineError> {
    evaluator.ok_or_else(|| EngineError::Unavailable {
        component: Component::Evaluator,
        reason: "scoring a session's prefix needs a server with an evaluator (`pelican serve \
                 --evaluator DIR`, or the embedded default models)"
            .into(),
    })
}

/// A session's place among the server's open sessions; freed when dropped.
#[derive(Debug)]
struct SessionPlace {
    _permit: OwnedSemaphorePermit,
    open: OpenSessions,
}

impl Drop for SessionPlace {
    fn drop(&mut self) {
        // The permit is released after this body: the count still holds this session.
        metrics::gauge!(OPEN_SESSIONS).set(self.open.count().saturating_sub(1) as f64);
    }
}

/// One open session. Dropping it frees its place and its memory.
#[derive(Debug)]
pub struct Session {
    _place: SessionPlace,
    _memory: Option<MemoryPermit>,
    world_model: WorldModelHandle,
    evaluator: Option<EvaluatorHandle>,
    embodiments: Embodiments,
    robot: Robot,
    camera: Camera,
    task: u32,
    seed: u64,
    instruction: String,
    judge: ValidJudgeSettings,
    score_each_chunk: bool,
    reward: RewardConfig,
    limits: OpenLimits,
    /// `None` after a chunk failed on the model thread; the session cannot go on.
    state: Option<SessionState>,
    /// The first frame and every predicted frame.
    frames: Vec<RgbImage>,
    /// The last row of the last chunk, URDF order.
    last_row: Option<Vec<f64>>,
    chunks: usize,
    /// `p_j` and `a_j` of the scored prefixes.
    progress: Vec<f64>,
    validity: Vec<f64>,
}

impl Session {
    pub fn limits(&self) -> &OpenLimits {
        &self.limits
    }

    /// Chunks run.
    pub fn chunks(&self) -> usize {
        self.chunks
    }

    /// The first frame and every frame predicted so far.
    pub fn frames(&self) -> &[RgbImage] {
        &self.frames
    }

    /// Runs one chunk (row 0 the current state, docs/ARCHITECTURE.md, "Imagination
    /// sessions") and, when `score` (or the session's `score_each_chunk`) asks, scores the
    /// prefix.
    pub async fn step(
        &mut self,
        actions: TrajectoryInput,
        score: bool,
        deadline: Option<Instant>,
    ) -> Result<ChunkOutcome, EngineError> {
        let chunk_field = FieldPath::root("chunk");
        if self.chunks >= self.limits.max_chunks {
            return Err(chunk_field
                .error(format!(
                    "this session already ran {} chunks, the server's limit of chunks per \
                     session; close it and open another",
                    self.limits.max_chunks
                ))
                .into());
        }
        let field = chunk_field.field("actions");
        let trajectory = self.embodiments.trajectory(&field, &self.robot, actions)?;
        let mut rows = trajectory.rows().to_vec();
        let values = field.field("values");
        if rows.len() < 2 {
            return Err(values
                .error(format!(
                    "a chunk needs 2..={MAX_ACTION_ROWS} rows (row 0 is the state it starts \
                     from, each later row one new frame), got {}",
                    rows.len()
                ))
                .into());
        }
        if let Some(last) = &self.last_row {
            let worst = rows[0]
                .iter()
                .zip(last)
                .enumerate()
                .map(|(j, (a, b))| (j, (a - b).abs()))
                .fold((0, 0.0f64), |acc, x| if x.1 > acc.1 { x } else { acc });
            if worst.1 > CONTINUATION_TOLERANCE {
                return Err(values
                    .error(format!(
                        "row 0 must equal the last row of the previous chunk (each value \
                         within {CONTINUATION_TOLERANCE}, URDF joint order): joint {} is {} \
                         but the previous chunk ended at {}",
                        worst.0, rows[0][worst.0], last[worst.0]
                    ))
                    .into());
            }
            // The model continues from exactly where the last chunk ended.
            rows[0] = last.clone();
        }
        let new_frames = rows.len() - 1;
        // A latent backbone predicts `temporal_factor` frames per latent frame (the pixel
        // model 1): checked here so that a refused chunk leaves the session usable.
        let factor = self.world_model.limits().temporal_factor.max(1);
        if !new_frames.is_multiple_of(factor) {
            return Err(values
                .error(format!(
                    "this world model predicts {factor} frames per latent frame, so a chunk \
                     needs a multiple of {factor} rows after row 0; got {new_frames}"
                ))
                .into());
        }
        if self.frames.len() + new_frames > self.limits.max_frames {
            return Err(values
                .error(format!(
                    "this chunk's {new_frames} new frames would bring the session to {} frames, \
                     more than its limit of {} (the first frame included; `open.max_frames` \
                     or the server's limit)",
                    self.frames.len() + new_frames,
                    self.limits.max_frames
                ))
                .into());
        }
        let score = score || self.score_each_chunk;
        if score {
            evaluator_of(self.evaluator.as_ref())?;
        }
        let state = self
            .state
            .take()
            .ok_or_else(|| EngineError::FailedPrecondition {
                reason: "an earlier chunk of this session failed; open a new session".into(),
            })?;
        let last_row = rows[rows.len() - 1].clone();
        let job = SessionChunkJob {
            rows,
            robot: self.robot.clone(),
            camera: self.camera.clone(),
            task: self.task,
            seed: self.seed,
            deadline,
            cancel: Arc::new(AtomicBool::new(false)),
            submitted: Instant::now(),
        };
        let (state, out) = self.world_model.continue_session(state, job).await?;
        if out.frames.len() != new_frames {
            return Err(EngineError::Internal(format!(
                "the world model returned {} frames for a chunk of {new_frames} new rows",
                out.frames.len()
            )));
        }
        self.state = Some(state);
        self.last_row = Some(last_row);
        let index = self.chunks;
        self.chunks += 1;
        let first_frame_index = self.frames.len();
        self.frames.extend(out.frames.iter().cloned());
        let started = Instant::now();
        let scores = match score {
            true => Some(self.score_prefix(deadline).await?),
            false => None,
        };
        Ok(ChunkOutcome {
            index,
            frames: out.frames,
            first_frame_index,
            scores,
            timings: out.timings,
            scoring: if score {
                started.elapsed()
            } else {
                Duration::ZERO
            },
        })
    }

    async fn score_prefix(
        &mut self,
        deadline: Option<Instant>,
    ) -> Result<PrefixScores, EngineError> {
        let evaluator = evaluator_of(self.evaluator.as_ref())?;
        let video = self
            .frames
            .iter()
            .map(|f| {
                RgbFrame::new(f.width() as usize, f.height() as usize, f.as_raw().clone())
                    .map_err(|e| EngineError::Internal(format!("predicted frame: {e}")))
            })
            .collect::<Result<Vec<_>, _>>()?;
        let request = ValidScoreRollouts::new(ScoreInput {
            videos: vec![video],
            instruction: self.instruction.clone(),
            checklist: self.judge.checklist().clone(),
            lambda: self.judge.lambda(),
            tau_succ: self.judge.tau_succ(),
        })?;
        let report = evaluator.score(request, deadline).await?;
        let score = report.scores.first().copied().ok_or_else(|| {
            EngineError::Internal("the evaluator returned no score for one video".into())
        })?;
        self.progress.push(score.p);
        self.validity.push(score.a);
        let dense_reward = dense_return(&self.progress, &self.validity, score.q, &self.reward)
            .map_err(|e| EngineError::Internal(format!("dense reward of evaluator scores: {e}")))?;
        Ok(PrefixScores {
            score,
            prefix_frames: self.frames.len(),
            dense_reward,
            scored_prefixes: self.progress.len(),
            lambda: report.lambda,
            tau_succ: report.tau_succ,
        })
    }
}
