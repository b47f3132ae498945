//! [`WorldModelHandle`]: a world-model backbone on the shared backend worker
//! (`crate::backend::worker`), which gives it the evaluator's admission, cancellation,
//! deadlines, health, metrics and tracing. A request is one unit of work that stays whole on
//! the backbone (its candidates share the first-frame encoding and batch, docs/ARCHITECTURE.md,
//! "Backends"); its candidates stream back on a channel as they finish.

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use tokio::sync::{mpsc, watch};

use super::backbone::{
    ChunkFrames, FinishedCandidate, RolloutJob, SessionChunkJob, SessionState, WorldModelBackbone,
    load_backbone,
};
use super::limits::ModelLimits;
use super::request::ValidGenerateRollouts;
use crate::backend::config::BackendConfig;
use crate::backend::worker::{BatchBackend, BatchWorker, Pending, Work, WorkerConfig};
use crate::components::Component;
use crate::error::EngineError;
use crate::memory::{MemoryBudget, MemoryPermit};
use crate::model_version::ModelVersion;

/// Settings of the world-model queue.
#[derive(Debug, Clone)]
pub struct WorldModelQueueConfig {
    /// Requests admitted (queued or running); more are refused as overloaded.
    pub capacity: usize,
    /// Candidates per network batch.
    pub max_batch: usize,
    /// Device and dtype of the backbone.
    pub backend: BackendConfig,
    /// The memory budget each request is admitted against (shared with whoever holds a
    /// clone); `None` admits by queue capacity alone.
    pub memory: Option<MemoryBudget>,
}

impl Default for WorldModelQueueConfig {
    fn default() -> Self {
        Self {
            capacity: 8,
            max_batch: 8,
            backend: BackendConfig::default(),
            memory: Some(MemoryBudget::for_this_machine()),
        }
    }
}

/// One request on the worker's queue: a rollout job and where its candidates go, or one step
/// of an imagination session (docs/ARCHITECTURE.md, "Imagination sessions").
enum RolloutWork {
    Rollout {
        job: RolloutJob,
        out: mpsc::Sender<Result<FinishedCandidate, EngineError>>,
    },
    /// A session's first frame -> its starting state.
    OpenSession {
        first_frame: image::RgbImage,
        deadline: Option<Instant>,
    },
    /// One chunk; the state goes to the model thread and comes back with the frames.
    SessionChunk {
        job: SessionChunkJob,
        state: Mutex<Option<SessionState>>,
    },
}

/// What the model thread answers for one work item.
#[derive(Debug)]
enum WorkOutput {
    /// The rollout's candidates went out on its channel.
    Rollout,
    Opened(SessionState),
    Chunk(SessionState, ChunkFrames),
}

impl Work for RolloutWork {
    type Output = WorkOutput;

    fn cost(&self) -> usize {
        1
    }

    /// Requests never share a batch: a request's candidates are batched by the backbone.
    fn compatible(&self, _other: &Self) -> bool {
        false
    }
}

/// The worker's view of a backbone.
struct BackboneBackend(Box<dyn WorldModelBackbone>);

impl BatchBackend for BackboneBackend {
    type Work = RolloutWork;

    fn max_batch_cost(&self) -> usize {
        1
    }

    fn run(
        &mut self,
        batch: &[&RolloutWork],
        stop: &dyn Fn() -> bool,
    ) -> Vec<Result<WorkOutput, EngineError>> {
        batch.iter().map(|work| self.run_one(work, stop)).collect()
    }
}

/// Every backbone starts only work whose deadline has not passed in the queue.
fn check_queue_deadline(deadline: Option<Instant>) -> Result<(), EngineError> {
    if deadline.is_some_and(|d| Instant::now() >= d) {
        return Err(EngineError::DeadlineExceeded {
            stage: "world-model queue".into(),
        });
    }
    Ok(())
}

impl BackboneBackend {
    fn run_one(
        &mut self,
        work: &RolloutWork,
        stop: &dyn Fn() -> bool,
    ) -> Result<WorkOutput, EngineError> {
        match work {
            RolloutWork::Rollout { job, out } => {
                if stop() {
                    job.cancel.store(true, Ordering::Relaxed);
                }
                check_queue_deadline(job.deadline)?;
                self.0.run(job, &mut |candidate| {
                    out.blocking_send(Ok(candidate)).map_err(|_| {
                        job.cancel.store(true, Ordering::Relaxed);
                        EngineError::Cancelled {
                            stage: "rollout".into(),
                        }
                    })
                })?;
                Ok(WorkOutput::Rollout)
            }
            RolloutWork::OpenSession {
                first_frame,
                deadline,
            } => {
                check_queue_deadline(*deadline)?;
                Ok(WorkOutput::Opened(self.0.open_session(first_frame)?))
            }
            RolloutWork::SessionChunk { job, state } => {
                if stop() {
                    job.cancel.store(true, Ordering::Relaxed);
                }
                check_queue_deadline(job.deadline)?;
                let mut state = state
                    .lock()
                    .map_err(|_| EngineError::Internal("session state lock poisoned".into()))?
                    .take()
                    .ok_or_else(|| EngineError::Internal("a session chunk without state".into()))?;
                let frames = self.0.continue_session(&mut state, job)?;
                Ok(WorkOutput::Chunk(state, frames))
            }
        }
    }
}

/// Candidates of one request, in completion order. Dropping it stops the work.
#[derive(Debug)]
pub struct RolloutStream {
    rx: mpsc::Receiver<Result<FinishedCandidate, EngineError>>,
    done: Option<Pending<RolloutWork>>,
    cancel: Arc<AtomicBool>,
    memory: Option<MemoryPermit>,
}

impl RolloutStream {
    /// The request's memory admission, for a caller that keeps the frames after the stream
    /// is gone (the permit is released when the returned value is dropped).
    pub fn take_memory(&mut self) -> Option<MemoryPermit> {
        self.memory.take()
    }

    /// The next finished candidate, an error that ends the request, or `None` when all are done.
    pub async fn next(&mut self) -> Option<Result<FinishedCandidate, EngineError>> {
        if let Some(candidate) = self.rx.recv().await {
            return Some(candidate);
        }
        // Every candidate is out and the job has ended: its outcome is the last word.
        match self.done.take()?.await {
            Ok(Ok(_)) => None,
            Ok(Err(error)) => Some(Err(error)),
            Err(_) => Some(Err(EngineError::Internal(
                "the world-model backend dropped a request without answering".into(),
            ))),
        }
    }
}

fn unexpected_output() -> EngineError {
    EngineError::Internal("the world-model backend answered another kind of work".into())
}

/// Sets a cancel flag when dropped.
struct CancelOnDrop(Arc<AtomicBool>);

impl Drop for CancelOnDrop {
    fn drop(&mut self) {
        self.0.store(true, Ordering::Relaxed);
    }
}

impl Drop for RolloutStream {
    fn drop(&mut self) {
        self.cancel.store(true, Ordering::Relaxed);
    }
}

/// A loaded world model on its own thread behind the shared worker. Cheap to clone.
#[derive(Debug, Clone)]
pub struct WorldModelHandle {
    worker: BatchWorker<RolloutWork>,
    limits: Arc<ModelLimits>,
    versions: Vec<ModelVersion>,
    memory: Option<MemoryBudget>,
}

impl WorldModelHandle {
    /// Loads the checkpoint folder's backbone (chosen by its `config.json`) on the queue
    /// config's device and starts the model thread.
    pub fn load(dir: &Path, queue: &WorldModelQueueConfig) -> Result<Self, EngineError> {
        if queue.capacity == 0 || queue.max_batch == 0 {
            return Err(EngineError::Internal(
                "world-model queue capacity and max_batch must be >= 1".into(),
            ));
        }
        let backbone = load_backbone(dir, &queue.backend, queue.max_batch)?;
        tracing::info!(
            model = %dir.display(),
            backbone = backbone.name(),
            backend = %queue.backend,
            sha256 = %backbone.versions().first().map_or("", |v| v.sha256.as_str()),
            "world model loaded"
        );
        Self::start(backbone, queue)
    }

    /// Starts the model thread on an already loaded backbone.
    pub fn start(
        backbone: Box<dyn WorldModelBackbone>,
        queue: &WorldModelQueueConfig,
    ) -> Result<Self, EngineError> {
        let limits = Arc::new(backbone.limits().clone());
        let versions = backbone.versions().to_vec();
        let worker = BatchWorker::spawn(
            BackboneBackend(backbone),
            WorkerConfig {
                name: "world-model".into(),
                component: Component::WorldModel,
                capacity: queue.capacity,
                retry_after: Duration::from_millis(1000),
            },
        )?;
        Ok(Self {
            worker,
            limits,
            versions,
            memory: queue.memory.clone(),
        })
    }

    /// The world model's and the tokenizer's identities.
    pub fn versions(&self) -> &[ModelVersion] {
        &self.versions
    }

    pub fn health(&self) -> watch::Receiver<bool> {
        self.worker.health()
    }

    /// What the loaded model accepts.
    pub fn limits(&self) -> &ModelLimits {
        &self.limits
    }

    /// The server-wide memory budget requests are admitted against, if any.
    pub fn memory(&self) -> Option<&MemoryBudget> {
        self.memory.as_ref()
    }

    /// A session's starting state from its first frame (checked against [`ModelLimits`] by
    /// the caller), computed on the model thread.
    pub async fn open_session(
        &self,
        first_frame: image::RgbImage,
        deadline: Option<Instant>,
    ) -> Result<SessionState, EngineError> {
        let work = RolloutWork::OpenSession {
            first_frame,
            deadline,
        };
        match self.worker.submit(work, deadline).await?.output {
            WorkOutput::Opened(state) => Ok(state),
            WorkOutput::Rollout | WorkOutput::Chunk(..) => Err(unexpected_output()),
        }
    }

    /// Runs one session chunk from `state` on the model thread; returns the moved state and
    /// the chunk's frames. Dropping the future withdraws the chunk (and loses the state).
    pub async fn continue_session(
        &self,
        state: SessionState,
        job: SessionChunkJob,
    ) -> Result<(SessionState, ChunkFrames), EngineError> {
        let deadline = job.deadline;
        let cancel = job.cancel.clone();
        // Dropped with the future: the chunk stops between frames.
        let _stop = CancelOnDrop(cancel);
        let work = RolloutWork::SessionChunk {
            job,
            state: Mutex::new(Some(state)),
        };
        match self.worker.submit(work, deadline).await?.output {
            WorkOutput::Chunk(state, frames) => Ok((state, frames)),
            WorkOutput::Rollout | WorkOutput::Opened(_) => Err(unexpected_output()),
        }
    }

    /// Queues `request`; candidates arrive on the returned stream as they finish. Work stops
    /// at `deadline` or when the stream is dropped. The caller's tracing span goes with it
    /// onto the model thread.
    pub fn generate(
        &self,
        request: ValidGenerateRollouts,
        deadline: Option<Instant>,
    ) -> Result<RolloutStream, EngineError> {
        let task = self.limits.check(&request)?;
        // Admitted from the shapes before any work: what can never fit is invalid, what does
        // not fit now is overloaded.
        let memory = match &self.memory {
            Some(budget) => Some(budget.admit(&self.limits.memory_cost(&request))?),
            None => None,
        };
        let reservation = self.worker.reserve()?;
        let (out, rx) = mpsc::channel(request.num_candidates() + 1);
        let cancel = Arc::new(AtomicBool::new(false));
        let work = RolloutWork::Rollout {
            job: RolloutJob {
                request,
                task,
                deadline,
                cancel: cancel.clone(),
                submitted: Instant::now(),
            },
            out,
        };
        let done = self.worker.enqueue(reservation, work, deadline)?;
        Ok(RolloutStream {
            rx,
            done: Some(done),
            cancel,
            memory,
        })
    }
}
