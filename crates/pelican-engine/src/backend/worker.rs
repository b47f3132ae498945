//! A bounded, batching queue in front of one backend thread.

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

type Reply<W> = oneshot::Sender<Result<Completed<<W as Work>::Output>, EngineError>>;

struct Job<W: Work> {
    work: W,
    reply: Reply<W>,
    deadline: Option<Instant>,
    enqueued: Instant,
    _permit: tokio::sync::OwnedSemaphorePermit,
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
    permit: tokio::sync::OwnedSemaphorePermit,
    queue: Arc<Semaphore>,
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
            permit,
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
        let Reservation { permit, queue } = reservation;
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
            _permit: permit,
        };
        self.sender
            .send(job)
            .map_err(|_| EngineError::Unavailable {
                component: self.config.component,
                reason: format!("the {} backend thread has stopped", self.config.name),
            })?;
        answer.await.map_err(|_| {
            EngineError::Internal(format!(
                "the {} backend dropped a request without answering",
                self.config.name
            ))
        })?
    }
}

fn run_thread<B: BatchBackend>(
    mut backend: B,
    mut receiver: mpsc::UnboundedReceiver<Job<B::Work>>,
    health: watch::Sender<bool>,
    name: &str,
) {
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
        // Work still waiting behind this batch (what admission control bounds).
        metrics::gauge!("pelican_queue_depth", "backend" => name.to_string())
            .set(pending.len() as f64);
        if batch.is_empty() {
            continue;
        }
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
        health.send_replace(healthy);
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
                _permit,
                ..
            } = job;
            // Free the admission slot before answering, so a caller that got its answer
            // can submit again at once.
            drop(_permit);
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
            metrics::counter!("pelican_dropped_total", "backend" => name.to_string(), "why" => "cancelled").increment(1);
        } else if job.expired(now) {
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
mod tests {
    use std::sync::Mutex;

    use super::*;
    use crate::components::Component;

    /// Work for the queue tests: a number to square, a group that decides compatibility, and
    /// an optional gate the backend waits on so tests control when a batch finishes.
    struct Square {
        value: u64,
        group: u8,
    }

    impl Work for Square {
        type Output = u64;
        fn cost(&self) -> usize {
            1
        }
        fn compatible(&self, other: &Self) -> bool {
            self.group == other.group
        }
    }

    /// Squares numbers and records each batch; blocks on `gate` before every batch.
    struct Squarer {
        started: Arc<std::sync::atomic::AtomicUsize>,
        batches: Arc<Mutex<Vec<Vec<u64>>>>,
        gate: std::sync::mpsc::Receiver<()>,
        budget: usize,
    }

    impl BatchBackend for Squarer {
        type Work = Square;
        fn max_batch_cost(&self) -> usize {
            self.budget
        }
        fn run(
            &mut self,
            batch: &[&Square],
            stop: &dyn Fn() -> bool,
        ) -> Vec<Result<u64, EngineError>> {
            self.started
                .fetch_add(1, std::sync::atomic::Ordering::SeqCst);
            let _ = self.gate.recv();
            self.batches
                .lock()
                .unwrap()
                .push(batch.iter().map(|w| w.value).collect());
            batch
                .iter()
                .map(|w| {
                    if stop() {
                        Err(EngineError::Cancelled {
                            stage: "square".into(),
                        })
                    } else {
                        Ok(w.value * w.value)
                    }
                })
                .collect()
        }
    }

    type Started = Arc<std::sync::atomic::AtomicUsize>;
    type Batches = Arc<Mutex<Vec<Vec<u64>>>>;
    type Gate = std::sync::mpsc::Sender<()>;

    fn worker(capacity: usize, budget: usize) -> (BatchWorker<Square>, Batches, Gate) {
        let (w, b, o, _) = worker_with_start(capacity, budget);
        (w, b, o)
    }

    fn worker_with_start(
        capacity: usize,
        budget: usize,
    ) -> (BatchWorker<Square>, Batches, Gate, Started) {
        let batches = Arc::new(Mutex::new(Vec::new()));
        let started: Started = Arc::default();
        let (open, gate) = std::sync::mpsc::channel();
        let backend = Squarer {
            started: started.clone(),
            batches: batches.clone(),
            gate,
            budget,
        };
        let worker = BatchWorker::spawn(
            backend,
            WorkerConfig {
                name: "square".into(),
                component: Component::Evaluator,
                capacity,
                retry_after: Duration::from_millis(250),
            },
        )
        .unwrap();
        (worker, batches, open, started)
    }

    /// Waits until the backend has started `n` batches (it then blocks on the gate).
    async fn wait_started(started: &Started, n: usize) {
        while started.load(std::sync::atomic::Ordering::SeqCst) < n {
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
    }

    async fn wait_in_flight(worker: &BatchWorker<Square>, n: usize) {
        while worker.in_flight() < n {
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
    }

    #[tokio::test]
    async fn batches_compatible_work_within_budget() {
        let (worker, batches, open, started) = worker_with_start(16, 3);
        // The first job occupies the backend (blocked on the gate) while the rest queue up.
        let first = tokio::spawn({
            let w = worker.clone();
            async move { w.submit(Square { value: 1, group: 0 }, None).await }
        });
        wait_started(&started, 1).await;
        let mut rest = Vec::new();
        for (value, group) in [(2, 0), (3, 1), (4, 0), (5, 0), (6, 0)] {
            let w = worker.clone();
            rest.push(tokio::spawn(async move {
                w.submit(Square { value, group }, None).await
            }));
            wait_in_flight(&worker, rest.len() + 1).await;
        }
        for _ in 0..4 {
            open.send(()).unwrap();
        }
        assert_eq!(first.await.unwrap().unwrap().output, 1);
        let outputs: Vec<u64> = futures_join(rest).await;
        assert_eq!(outputs, vec![4, 9, 16, 25, 36]);
        let batches = batches.lock().unwrap().clone();
        // Group 0 jobs 2, 4, 5 fill the budget of 3; job 3 (group 1) and job 6 wait.
        assert_eq!(batches, vec![vec![1], vec![2, 4, 5], vec![3], vec![6]]);
    }

    async fn futures_join(
        handles: Vec<tokio::task::JoinHandle<Result<Completed<u64>, EngineError>>>,
    ) -> Vec<u64> {
        let mut out = Vec::new();
        for h in handles {
            out.push(h.await.unwrap().unwrap().output);
        }
        out
    }

    #[tokio::test]
    async fn full_queue_is_overloaded_with_a_retry_hint() {
        let (worker, _batches, open) = worker(2, 1);
        let a = tokio::spawn({
            let w = worker.clone();
            async move { w.submit(Square { value: 1, group: 0 }, None).await }
        });
        let b = tokio::spawn({
            let w = worker.clone();
            async move { w.submit(Square { value: 2, group: 0 }, None).await }
        });
        wait_in_flight(&worker, 2).await;
        let err = worker
            .submit(Square { value: 3, group: 0 }, None)
            .await
            .unwrap_err();
        let EngineError::Overloaded {
            limit,
            retry_after_ms,
            ..
        } = err
        else {
            panic!("expected Overloaded, got {err:?}");
        };
        assert_eq!(limit, 2);
        assert_eq!(retry_after_ms, 250);
        open.send(()).unwrap();
        open.send(()).unwrap();
        assert_eq!(a.await.unwrap().unwrap().output, 1);
        assert_eq!(b.await.unwrap().unwrap().output, 4);
        // Capacity is released once answered.
        assert_eq!(worker.in_flight(), 0);
    }

    #[tokio::test]
    async fn reservations_hold_places_until_submitted_or_dropped() {
        let (worker, _batches, open) = worker(2, 1);
        let first = worker.reserve().unwrap();
        let second = worker.reserve().unwrap();
        assert_eq!(worker.in_flight(), 2);
        assert!(matches!(
            worker.reserve(),
            Err(EngineError::Overloaded { limit: 2, .. })
        ));
        drop(second);
        assert_eq!(worker.in_flight(), 1);
        let (other, _b, _o) = self::worker(1, 1);
        let foreign = other.reserve().unwrap();
        let err = worker
            .submit_reserved(foreign, Square { value: 9, group: 0 }, None)
            .await
            .unwrap_err();
        assert!(matches!(err, EngineError::Internal(_)), "{err:?}");
        open.send(()).unwrap();
        let done = worker
            .submit_reserved(first, Square { value: 3, group: 0 }, None)
            .await
            .unwrap();
        assert_eq!(done.output, 9);
        assert_eq!(worker.in_flight(), 0);
    }

    #[tokio::test]
    async fn cancelled_and_expired_work_is_skipped() {
        let (worker, batches, open, started) = worker_with_start(8, 1);
        let blocker = tokio::spawn({
            let w = worker.clone();
            async move { w.submit(Square { value: 1, group: 0 }, None).await }
        });
        wait_started(&started, 1).await;
        // A client that gives up while queued.
        let cancelled = tokio::spawn({
            let w = worker.clone();
            async move { w.submit(Square { value: 2, group: 0 }, None).await }
        });
        wait_in_flight(&worker, 2).await;
        cancelled.abort();
        // A request whose deadline passes while queued.
        let expired = tokio::spawn({
            let w = worker.clone();
            async move {
                w.submit(
                    Square { value: 3, group: 0 },
                    Some(Instant::now() + Duration::from_millis(20)),
                )
                .await
            }
        });
        tokio::time::sleep(Duration::from_millis(60)).await;
        let kept = tokio::spawn({
            let w = worker.clone();
            async move { w.submit(Square { value: 4, group: 0 }, None).await }
        });
        wait_in_flight(&worker, 3).await;
        open.send(()).unwrap();
        open.send(()).unwrap();
        assert_eq!(blocker.await.unwrap().unwrap().output, 1);
        assert!(matches!(
            expired.await.unwrap(),
            Err(EngineError::DeadlineExceeded { .. })
        ));
        assert_eq!(kept.await.unwrap().unwrap().output, 16);
        assert_eq!(batches.lock().unwrap().clone(), vec![vec![1], vec![4]]);
    }
}
