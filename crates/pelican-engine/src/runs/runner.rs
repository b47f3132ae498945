//! Executes a plan's pending items: judges them with bounded concurrency, stores each result in
//! its own transaction the moment it is known, reports it, and stops on cancellation, at the
//! deadline, or at the first error (finished results stay stored either way, so the run can be
//! resumed). Refusals for now (a full queue or memory budget) are waited out, not errors.

use std::collections::HashSet;
use std::sync::Arc;
use std::time::{Duration, Instant};

use futures::StreamExt;
use futures::stream::FuturesUnordered;
use tokio::sync::watch;

use crate::error::EngineError;
use crate::run_store::{RunStore, StoredResult};
use crate::runs::judge::{ConditionJudge, JudgedOutcome};
use crate::runs::plan::{RunPlan, ValidCondition};

/// Default items in flight: two, so the evaluator scores one item while the world model rolls
/// out the next (see `ModelJudge`).
pub const DEFAULT_CONCURRENCY: usize = 2;

/// How to execute.
#[derive(Debug, Clone, Copy)]
pub struct RunnerOptions {
    /// Items judged at once (>= 1).
    pub concurrency: usize,
    /// The whole run must finish by then.
    pub deadline: Option<Instant>,
}

impl Default for RunnerOptions {
    fn default() -> Self {
        Self {
            concurrency: DEFAULT_CONCURRENCY,
            deadline: None,
        }
    }
}

/// How an execution ended without an error.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Finish {
    /// Every item of the plan is stored.
    Completed,
    /// Stopped on request; what finished is stored.
    Cancelled,
}

/// Judges every item of `plan` not yet stored for `run_id`. `on_result` sees each newly stored
/// result; `cancel` turning true stops the run (in-flight work is dropped, which stops it).
pub async fn execute<J: ConditionJudge>(
    plan: &RunPlan,
    judge: &J,
    store: &Arc<dyn RunStore>,
    run_id: &str,
    options: RunnerOptions,
    cancel: &mut watch::Receiver<bool>,
    on_result: &mut (dyn FnMut(&StoredResult) + Send),
) -> Result<Finish, EngineError> {
    let stored = {
        let store = store.clone();
        let id = run_id.to_string();
        blocking(move || store.results(&id).map_err(EngineError::from)).await?
    };
    let done: HashSet<(String, u64)> = stored
        .into_iter()
        .map(|r| (r.policy, r.condition))
        .collect();
    let mut pending = plan
        .items()
        .iter()
        .filter(|c| !done.contains(&(c.policy_name().to_string(), c.condition() as u64)));
    let concurrency = options.concurrency.max(1);
    let mut in_flight = FuturesUnordered::new();
    for condition in pending.by_ref().take(concurrency) {
        in_flight.push(judge_one(judge, condition, options.deadline));
    }
    let deadline = async {
        match options.deadline {
            Some(at) => tokio::time::sleep_until(at.into()).await,
            None => std::future::pending().await,
        }
    };
    tokio::pin!(deadline);
    // False once the cancel sender is gone: nobody can cancel any more.
    let mut cancellable = true;
    loop {
        if *cancel.borrow() {
            return Ok(Finish::Cancelled);
        }
        let next = tokio::select! {
            next = in_flight.next() => next,
            changed = cancel.changed(), if cancellable => {
                cancellable = changed.is_ok();
                continue;
            }
            () = &mut deadline => {
                return Err(EngineError::DeadlineExceeded {
                    stage: "evaluation run".into(),
                });
            }
        };
        let Some((condition, outcome, elapsed)) = next else {
            return Ok(Finish::Completed);
        };
        let result = stored_result(condition, &outcome?, elapsed);
        let inserted = {
            let store = store.clone();
            let id = run_id.to_string();
            let row = result.clone();
            blocking(move || store.insert_result(&id, &row).map_err(EngineError::from)).await?
        };
        if inserted {
            on_result(&result);
        }
        if let Some(condition) = pending.next() {
            in_flight.push(judge_one(judge, condition, options.deadline));
        }
    }
}

/// The row of one judged item.
pub(crate) fn stored_result(
    condition: &ValidCondition,
    outcome: &JudgedOutcome,
    elapsed: Duration,
) -> StoredResult {
    StoredResult {
        policy: condition.policy_name().to_string(),
        condition: condition.condition() as u64,
        task: condition.task().name.clone(),
        seed: condition.seed(),
        q: outcome.q,
        p: outcome.p,
        a: outcome.a,
        u: outcome.u,
        success: outcome.success,
        reference_success: condition.reference_success(),
        lambda: outcome.lambda,
        tau_succ: outcome.tau_succ,
        elapsed_ms: elapsed.as_secs_f64() * 1e3,
    }
}

/// Times an item is retried after a refusal for now (a full queue or memory budget, e.g.
/// while interactive SelectAction calls hold the backends) before the run fails with it.
pub const MAX_TRANSIENT_RETRIES: u32 = 100;
/// Shortest wait before such a retry, whatever the refusal's hint.
const MIN_RETRY_WAIT: Duration = Duration::from_millis(20);

/// Judges one item and measures how long it took. A refusal for now (`Overloaded`,
/// `MemoryExhausted`) is not the item's fault: the item waits the refusal's hint and is tried
/// again, up to [`MAX_TRANSIENT_RETRIES`] times, so a run sharing the backends with
/// interactive calls slows down instead of failing. The run's deadline and cancellation still
/// stop it (dropping this future drops the wait).
pub(crate) async fn judge_one<'a, J: ConditionJudge>(
    judge: &'a J,
    condition: &'a ValidCondition,
    deadline: Option<Instant>,
) -> (
    &'a ValidCondition,
    Result<JudgedOutcome, EngineError>,
    Duration,
) {
    let started = Instant::now();
    let mut retries = 0;
    let outcome = loop {
        let outcome = judge.judge(condition, deadline).await;
        if retries < MAX_TRANSIENT_RETRIES
            && let Err(
                EngineError::Overloaded { retry_after_ms, .. }
                | EngineError::MemoryExhausted { retry_after_ms, .. },
            ) = &outcome
        {
            retries += 1;
            tokio::time::sleep(Duration::from_millis(*retry_after_ms).max(MIN_RETRY_WAIT)).await;
            continue;
        }
        break outcome;
    };
    (condition, outcome, started.elapsed())
}

/// Runs short blocking store work off the async workers.
pub(crate) async fn blocking<T: Send + 'static>(
    work: impl FnOnce() -> Result<T, EngineError> + Send + 'static,
) -> Result<T, EngineError> {
    tokio::task::spawn_blocking(work)
        .await
        .map_err(|e| EngineError::Internal(format!("run store task: {e}")))?
}
