//! A bounded, batching queue in front of one backend thread, shared by every model (the
//! evaluator and the world-model backbones): admission, batching, cancellation, deadlines,
//! health, metrics, and the caller's tracing span carried onto the model thread.

use std::collections::VecDeque;
use std::sync::Arc;
use std::time::{Duration, Instant};

use tokio::sync::{Semaphore, mpsc, oneshot, watch};

use crate::error::EngineError;

/// A unit of work for a backend.
pub trait Work: Send + 'static {
    /// What the backend returns for this work.
    type Output: Send + 'static;
    /// Share of the backend's batch budget this work takes (e.g. videos in a scoring request).
    fn cost(&self) -> usize;
    /// Whether `other` can run in the same batch as `self` (e.g. same instruction and model
    /// settings).
    fn compatible(&self, other: &Self) -> bool;
}

/// A model that processes batches of work on its own thread.
pub trait BatchBackend: Send + 'static {
    type Work: Work;
    /// Most total [`Work::cost`] in one batch.
    fn max_batch_cost(&self) -> usize;
    /// Runs one batch; returns one result per work item, in order. `stop` becomes true when
    /// every client of the batch went away or passed its deadline: long backends poll it between
    /// steps and return [`EngineError::Cancelled`] early.
    fn run(
        &mut self,
        batch: &[&Self::Work],
        stop: &dyn Fn() -> bool,
    ) -> Vec<Result<<Self::Work as Work>::Output, EngineError>>;
}

/// The answer to one submitted work item.
#[derive(Debug)]
pub struct Completed<O> {
    pub output: O,
    /// Time spent waiting in the queue.
    pub queued: Duration,
    /// Time of the batch that ran it.
    pub run: Duration,
    /// Work items in that batch.
    pub batch_size: usize,
}

type Answer<W> = Result<Completed<<W as Work>::Output>, EngineError>;
type Reply<W> = oneshot::Sender<Answer<W>>;
/// Where the answer to an [`BatchWorker::enqueue`]d work item arrives.
pub type Pending<W> = oneshot::Receiver<Answer<W>>;

struct Job<W: Work> {
    work: W,
    reply: Reply<W>,
    deadline: Option<Instant>,
    enqueued: Instant,
    /// The submitter's span, entered on the model thread so that the lines a request logs
    /// there stay with the request's other lines.
    span: tracing::Span,
    slot: Slot,
}

impl<W: Work> Job<W> {
    fn abandoned(&self) -> bool {
        self.reply.is_closed()
    }

    fn expired(&self, now: Instant) -> bool {
        self.deadline.is_some_and(|d| now >= d)
    }
}

/// A place in a worker's queue, taken before a request is prepared (e.g. its images decoded),
/// so that an overloaded server refuses a call before spending memory and CPU on it, and the
/// memory of prepared requests is bounded by the queue's capacity. Dropping it frees the place.
#[derive(Debug)]
pub struct Reservation {
    slot: Slot,
    queue: Arc<Semaphore>,
}

/// The queue-depth gauge of a backend: requests admitted (waiting or running), the number
/// [`BatchWorker::in_flight`] returns, by component (the worker's name).
pub const QUEUE_DEPTH: &str = "pelican_queue_depth";

/// One admitted request's place in the queue: its permit, and its share of [`QUEUE_DEPTH`].
/// Taking a place adds 1 to the gauge and dropping it (answered, failed, withdrawn) takes 1
/// away, so the gauge follows `in_flight()` exactly: reading the semaphore and setting the
/// gauge from two threads could leave a stale value standing while the queue is idle.
#[derive(Debug)]
struct Slot {
    _permit: tokio::sync::OwnedSemaphorePermit,
    config: Arc<WorkerConfig>,
}

impl Slot {
    fn new(permit: tokio::sync::OwnedSemaphorePermit, config: Arc<WorkerConfig>) -> Self {
        metrics::gauge!(QUEUE_DEPTH, "component" => config.name.clone()).increment(1.0);
        Self {
            _permit: permit,
            config,
        }
    }
}

impl Drop for Slot {
    fn drop(&mut self) {
        metrics::gauge!(QUEUE_DEPTH, "component" => self.config.name.clone()).decrement(1.0);
    }
}

/// Settings of a worker.
#[derive(Debug, Clone)]
pub struct WorkerConfig {
    /// Name used in errors, logs and metrics, e.g. "evaluator".
    pub name: String,
    /// The component this backend provides, named when it is unavailable.
    pub component: crate::components::Component,
    /// Most requests admitted (queued or running) at once.
    pub capacity: usize,
    /// Retry hint given to callers turned away.
    pub retry_after: Duration,
}

/// Handle to a backend thread. Cheap to clone.
pub struct BatchWorker<W: Work> {
    config: Arc<WorkerConfig>,
    sender: mpsc::UnboundedSender<Job<W>>,
    permits: Arc<Semaphore>,
    health: watch::Receiver<bool>,
}

impl<W: Work> Clone for BatchWorker<W> {
    fn clone(&self) -> Self {
        Self {
            config: self.config.clone(),
            sender: self.sender.clone(),
            permits: self.permits.clone(),
            health: self.health.clone(),
        }
    }
}

impl<W: Work> std::fmt::Debug for BatchWorker<W> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BatchWorker")
            .field("name", &self.config.name)
            .field("capacity", &self.config.capacity)
            .field("available", &self.permits.available_permits())
            .finish()
    }
}

impl<W: Work> BatchWorker<W> {
    /// Moves `backend` onto a new OS thread and returns the handle to its queue. The thread ends
    /// when every handle is dropped.
    pub fn spawn<B>(backend: B, config: WorkerConfig) -> Result<Self, EngineError>
    where
        B: BatchBackend<Work = W>,
    {
        let (sender, receiver) = mpsc::unbounded_channel();
        let (health_tx, health) = watch::channel(true);
        let permits = Arc::new(Semaphore::new(config.capacity));
        let name = config.name.clone();
        std::thread::Builder::new()
            .name(format!("pelican-{name}"))
            .spawn(move || run_thread(backend, receiver, health_tx, &name))
            .map_err(|e| EngineError::Internal(format!("cannot start the backend thread: {e}")))?;
        Ok(Self {
            config: Arc::new(config),
            sender,
            permits,
            health,
        })
    }

    /// Health after the last batch: false when the backend last failed internally.
    pub fn health(&self) -> watch::Receiver<bool> {
        self.health.clone()
    }

    /// Requests currently admitted (queued or running).
    pub fn in_flight(&self) -> usize {
        self.config.capacity - self.permits.available_permits()
    }

    /// Takes a place in the queue, or `Overloaded` with the retry hint when it is full.
    pub fn reserve(&self) -> Result<Reservation, EngineError> {
        let permit =
            self.permits
                .clone()
                .try_acquire_owned()
                .map_err(|_| EngineError::Overloaded {
                    what: format!("{} queue", self.config.name),
                    limit: self.config.capacity,
                    retry_after_ms: self.config.retry_after.as_millis() as u64,
                })?;
        Ok(Reservation {
            slot: Slot::new(permit, self.config.clone()),
            queue: self.permits.clone(),
        })
    }

    /// Queues `work` and waits for its result. Turned away at once with `Overloaded` when the
    /// queue is full. Dropping the returned future (client cancellation) withdraws the work:
    /// the backend skips it if it has not started and sees `stop` if it has.
    pub async fn submit(
        &self,
        work: W,
        deadline: Option<Instant>,
    ) -> Result<Completed<W::Output>, EngineError> {
        let reservation = self.reserve()?;
        self.submit_reserved(reservation, work, deadline).await
    }

    /// [`BatchWorker::submit`] in a place taken earlier with [`BatchWorker::reserve`].
    pub async fn submit_reserved(
        &self,
        reservation: Reservation,
        work: W,
        deadline: Option<Instant>,
    ) -> Result<Completed<W::Output>, EngineError> {
        let answer = self.enqueue(reservation, work, deadline)?;
        answer.await.map_err(|_| {
            EngineError::Internal(format!(
                "the {} backend dropped a request without answering",
                self.config.name
            ))
        })?
    }

    /// Queues `work` in a reserved place without waiting: the answer arrives on the returned
    /// channel, and dropping that channel withdraws the work as dropping `submit`'s future
    /// does. For callers that stream partial results through the work item itself (the
    /// world model's candidates). The current tracing span goes with the work.
    pub fn enqueue(
        &self,
        reservation: Reservation,
        work: W,
        deadline: Option<Instant>,
    ) -> Result<Pending<W>, EngineError> {
        let Reservation { slot, queue } = reservation;
        if !Arc::ptr_eq(&queue, &self.permits) {
            return Err(EngineError::Internal(format!(
                "a reservation of another queue was submitted to the {} queue",
                self.config.name
            )));
        }
        let (reply, answer) = oneshot::channel();
        let job = Job {
            work,
            reply,
            deadline,
            enqueued: Instant::now(),
            span: tracing::Span::current(),
            slot,
        };
        self.sender
            .send(job)
            .map_err(|_| EngineError::Unavailable {
                component: self.config.component,
                reason: format!("the {} backend thread has stopped", self.config.name),
            })?;
        Ok(answer)
    }
}

/// Publishes `false` when the backend thread ends, however it ends (a panicking model
/// included), so health checks stop reporting a backend that is gone.
struct HealthOnExit(watch::Sender<bool>);

impl Drop for HealthOnExit {
    fn drop(&mut self) {
        self.0.send_replace(false);
    }
}

fn run_thread<B: BatchBackend>(
    mut backend: B,
    mut receiver: mpsc::UnboundedReceiver<Job<B::Work>>,
    health: watch::Sender<bool>,
    name: &str,
) {
    let health = HealthOnExit(health);
    let mut pending: VecDeque<Job<B::Work>> = VecDeque::new();
    loop {
        if pending.is_empty() {
            match receiver.blocking_recv() {
                Some(job) => pending.push_back(job),
                None => return,
            }
        }
        while let Ok(job) = receiver.try_recv() {
            pending.push_back(job);
        }
        let batch = next_batch(&mut pending, backend.max_batch_cost(), name);
        if batch.is_empty() {
            continue;
        }
        // One request: its own span. Several: a batch span under the first request's that
        // names the others, so each request's lines can still be followed.
        let span = match batch.as_slice() {
            [one] => one.span.clone(),
            [first, rest @ ..] => {
                let span = tracing::info_span!(parent: &first.span, "batch", backend = name, size = batch.len());
                for job in rest {
                    span.follows_from(&job.span);
                }
                span
            }
            [] => tracing::Span::none(),
        };
        let _entered = span.enter();
        let started = Instant::now();
        let works: Vec<&B::Work> = batch.iter().map(|j| &j.work).collect();
        let stop = || {
            let now = Instant::now();
            batch.iter().all(|j| j.abandoned() || j.expired(now))
        };
        let results = backend.run(&works, &stop);
        let run = started.elapsed();
        let healthy = !results
            .iter()
            .any(|r| matches!(r, Err(EngineError::Internal(_))));
        health.0.send_replace(healthy);
        metrics::histogram!("pelican_batch_size", "backend" => name.to_string())
            .record(batch.len() as f64);
        metrics::histogram!("pelican_stage_seconds", "stage" => name.to_string())
            .record(run.as_secs_f64());
        let batch_size = batch.len();
        let mut results = results.into_iter();
        for job in batch {
            let result = results.next().unwrap_or_else(|| {
                Err(EngineError::Internal(format!(
                    "the {name} backend returned fewer results than work items"
                )))
            });
            let Job {
                reply,
                enqueued,
                slot,
                ..
            } = job;
            // Free the admission slot before answering, so a caller that got its answer
            // can submit again at once.
            drop(slot);
            let queued = started.saturating_duration_since(enqueued);
            // A closed reply means the client left; nothing to tell it.
            let _ = reply.send(result.map(|output| Completed {
                output,
                queued,
                run,
                batch_size,
            }));
        }
    }
}

/// Takes the oldest live job and every compatible live job behind it, within the cost budget.
/// Jobs whose client left are dropped; jobs past their deadline are answered with
/// `DeadlineExceeded`; neither costs compute.
fn next_batch<W: Work>(pending: &mut VecDeque<Job<W>>, budget: usize, name: &str) -> Vec<Job<W>> {
    let now = Instant::now();
    let mut live = VecDeque::with_capacity(pending.len());
    for job in pending.drain(..) {
        if job.abandoned() {
            job.span
                .in_scope(|| tracing::debug!(backend = name, "dropped: the client left"));
            metrics::counter!("pelican_dropped_total", "backend" => name.to_string(), "why" => "cancelled").increment(1);
        } else if job.expired(now) {
            job.span.in_scope(|| {
                tracing::debug!(backend = name, "dropped: deadline passed in the queue")
            });
            metrics::counter!("pelican_dropped_total", "backend" => name.to_string(), "why" => "deadline").increment(1);
            let _ = job.reply.send(Err(EngineError::DeadlineExceeded {
                stage: format!("{name} queue"),
            }));
        } else {
            live.push_back(job);
        }
    }
    let Some(first) = live.pop_front() else {
        return Vec::new();
    };
    let mut cost = first.work.cost();
    let mut batch = vec![first];
    for job in live {
        let fits = cost + job.work.cost() <= budget.max(1);
        if fits && batch[0].work.compatible(&job.work) {
            cost += job.work.cost();
            batch.push(job);
        } else {
            pending.push_back(job);
        }
    }
    batch
}

#[cfg(test)]
#[path = "worker_tests.rs"]
mod tests;
