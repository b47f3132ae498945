//! Tests of the shared backend worker: batching, admission, reservations, cancellation,
//! deadlines and the span carried onto the model thread.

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
    fn run(&mut self, batch: &[&Square], stop: &dyn Fn() -> bool) -> Vec<Result<u64, EngineError>> {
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

/// Records the id of the span current on the model thread while it runs a batch.
struct SpanProbe(Arc<Mutex<Vec<Option<tracing::Id>>>>);

impl BatchBackend for SpanProbe {
    type Work = Square;
    fn max_batch_cost(&self) -> usize {
        1
    }
    fn run(
        &mut self,
        batch: &[&Square],
        _stop: &dyn Fn() -> bool,
    ) -> Vec<Result<u64, EngineError>> {
        self.0.lock().unwrap().push(tracing::Span::current().id());
        batch.iter().map(|w| Ok(w.value)).collect()
    }
}

#[tokio::test]
async fn the_callers_span_is_entered_on_the_model_thread() {
    // Spans get ids only under a subscriber; the model thread sees the global one.
    let _ = tracing::subscriber::set_global_default(tracing_subscriber::registry());
    let seen = Arc::new(Mutex::new(Vec::new()));
    let worker = BatchWorker::spawn(
        SpanProbe(seen.clone()),
        WorkerConfig {
            name: "probe".into(),
            component: Component::Evaluator,
            capacity: 4,
            retry_after: Duration::from_millis(250),
        },
    )
    .unwrap();
    let span = tracing::info_span!("request", id = 7);
    let reservation = worker.reserve().unwrap();
    let answer = span
        .in_scope(|| worker.enqueue(reservation, Square { value: 3, group: 0 }, None))
        .unwrap();
    assert_eq!(answer.await.unwrap().unwrap().output, 3);
    assert!(span.id().is_some());
    assert_eq!(seen.lock().unwrap().clone(), vec![span.id()]);
}
