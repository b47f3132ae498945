//! The claim loop of `pelican worker` (docs/ARCHITECTURE.md, "Runs at scale"): claims work items
//! of runs on a shared store, judges them with this process's models, keeps each claim's lease
//! alive while it works, writes each result fenced by its attempt, and finalises a run when its
//! last item is done.
//!
//! Failure model: a worker that dies stops heartbeating and its claims' leases expire, so other
//! workers claim the items again (with a higher attempt); a worker that was paused past its lease
//! finds, on waking, that its heartbeat or its completion is refused by the fence, drops the
//! item and writes nothing. A worker never claims an item of a run started with other models
//! (the claim filters on the hash of the models), and never scores an item whose episodes hash
//! differently here than when the run was created.
//!
//! Drain (SIGTERM): no new claims; items in flight finish within the drain timeout and the rest
//! are released (pending again at once), then the loop returns.

use std::collections::{HashMap, HashSet};
use std::future::Future;
use std::sync::Arc;
use std::time::{Duration, Instant};

use futures::StreamExt;
use futures::stream::FuturesUnordered;

use crate::embodiment::Embodiments;
use crate::error::EngineError;
use crate::model_version::ModelVersion;
use crate::run_store::postgres::{Claim, Completion, PostgresStore};
use crate::run_store::{RunStore, models_sha256};
use crate::runs::judge::ConditionJudge;
use crate::runs::manager::describe_models as describe;
use crate::runs::plan::RunPlan;
use crate::runs::runner::{blocking, judge_one, stored_result};
use crate::suite::ValidSuite;

/// Default lease of a claimed item: long enough for a slow item's heartbeats (every third of
/// it) to survive a stall of a few seconds, short enough that a dead worker's item is taken over
/// soon.
pub const DEFAULT_LEASE: Duration = Duration::from_secs(30);
/// Default wait between claims when there was nothing to claim.
pub const DEFAULT_POLL: Duration = Duration::from_millis(500);
/// Default time a draining worker lets its items in flight finish.
pub const DEFAULT_DRAIN_TIMEOUT: Duration = Duration::from_secs(60);

/// How a worker claims and works.
#[derive(Debug, Clone)]
pub struct WorkerConfig {
    /// Recorded with each claim and result (default: host name and process identity).
    pub worker_id: String,
    pub lease: Duration,
    pub poll_interval: Duration,
    /// Items judged at once (>= 1).
    pub concurrency: usize,
    pub drain_timeout: Duration,
}

impl WorkerConfig {
    pub fn new(worker_id: String) -> Self {
        Self {
            worker_id,
            lease: DEFAULT_LEASE,
            poll_interval: DEFAULT_POLL,
            concurrency: super::runner::DEFAULT_CONCURRENCY,
            drain_timeout: DEFAULT_DRAIN_TIMEOUT,
        }
    }
}

/// What a worker did, counted per outcome.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct WorkerStats {
    /// Results stored.
    pub stored: u64,
    /// Completions refused by the fence (another worker had taken the item over).
    pub fenced: u64,
    /// Items dropped because a heartbeat found the claim gone (or the run stopped).
    pub lost: u64,
    /// Claims given back: items of runs this worker cannot serve, and unfinished items at the
    /// end of a drain.
    pub released: u64,
    /// Items whose judging failed (the run is failed with the error).
    pub failed: u64,
    /// Runs this worker finalised.
    pub finalized: u64,
}

enum ItemEnd {
    Stored { finalized: bool },
    Fenced,
    Lost,
    Failed(EngineError),
}

/// The worker's identity by default: `HOST/pid:start`.
pub fn default_worker_id() -> String {
    let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .map(|h| h.trim().to_string())
        .filter(|h| !h.is_empty())
        .or_else(|| std::env::var("HOSTNAME").ok())
        .unwrap_or_else(|| "worker".into());
    format!("{host}/{}", crate::run_store::process_identity())
}

/// Claims and judges items until `shutdown` resolves, then drains. Store errors while claiming
/// are logged and retried (the database may be restarting); only a store that cannot be used at
/// all ends the loop with an error.
pub async fn run_worker<J: ConditionJudge + 'static>(
    queue: Arc<PostgresStore>,
    judge: Arc<J>,
    embodiments: Embodiments,
    config: WorkerConfig,
    shutdown: impl Future<Output = ()>,
) -> Result<WorkerStats, EngineError> {
    let models = judge.models();
    let sha = models_sha256(&models);
    let concurrency = config.concurrency.max(1);
    tracing::info!(
        worker = %config.worker_id,
        store = %queue.location(),
        models = %describe(&models),
        lease_s = config.lease.as_secs_f64(),
        concurrency,
        "worker claiming evaluation items"
    );
    let mut stats = WorkerStats::default();
    let mut plans: HashMap<String, Result<Arc<RunPlan>, String>> = HashMap::new();
    let mut warned: HashSet<String> = HashSet::new();
    let mut in_flight = FuturesUnordered::new();
    let mut active: HashSet<Claim> = HashSet::new();
    tokio::pin!(shutdown);
    let mut drain_until: Option<Instant> = None;
    let mut idle = false;
    let mut polls: u64 = 0;
    loop {
        if drain_until.is_none() && in_flight.len() < concurrency && !idle {
            polls += 1;
            if polls % 20 == 1 {
                warn_other_models(&queue, &sha, &models, &mut warned).await;
            }
            let want = concurrency - in_flight.len();
            let claims = {
                let queue = queue.clone();
                let (worker, sha, lease) = (config.worker_id.clone(), sha.clone(), config.lease);
                blocking(move || Ok(queue.claim(&worker, &sha, want, lease)?)).await
            };
            match claims {
                Ok(claims) => {
                    idle = claims.is_empty();
                    for claim in claims {
                        let plan =
                            plan_for(&queue, &claim.run_id, &models, &embodiments, &mut plans)
                                .await;
                        let index = plan.as_ref().ok().and_then(|plan| {
                            plan.items().iter().position(|c| {
                                c.policy_name() == claim.policy
                                    && c.condition() as u64 == claim.condition
                            })
                        });
                        match (plan, index) {
                            (Ok(plan), Some(index)) => {
                                active.insert(claim.clone());
                                in_flight.push(work_item(
                                    queue.clone(),
                                    judge.clone(),
                                    plan,
                                    index,
                                    claim,
                                    config.lease,
                                ));
                            }
                            (plan, _) => {
                                let reason = plan.err().unwrap_or_else(|| {
                                    format!(
                                        "the run's plan has no item ({}, {})",
                                        claim.policy, claim.condition
                                    )
                                });
                                tracing::error!(run = %claim.run_id, %reason,
                                    "cannot work on this run's item; released it");
                                release(&queue, &claim).await;
                                stats.released += 1;
                            }
                        }
                    }
                }
                Err(error) => {
                    tracing::warn!(%error, "cannot claim items; retrying");
                    idle = true;
                }
            }
            continue;
        }
        if drain_until.is_some() && in_flight.is_empty() {
            break;
        }
        let drain_deadline = async {
            match drain_until {
                Some(at) => tokio::time::sleep_until(at.into()).await,
                None => std::future::pending().await,
            }
        };
        tokio::select! {
            Some((claim, end)) = in_flight.next() => {
                active.remove(&claim);
                // A slot is free: claim again at once.
                idle = false;
                match end {
                    ItemEnd::Stored { finalized } => {
                        stats.stored += 1;
                        if finalized {
                            stats.finalized += 1;
                            tracing::info!(run = %claim.run_id, "evaluation run finalised");
                        }
                        metrics::counter!("pelican_worker_items_total", "outcome" => "stored").increment(1);
                    }
                    ItemEnd::Fenced => {
                        stats.fenced += 1;
                        tracing::warn!(run = %claim.run_id, policy = %claim.policy,
                            condition = claim.condition, attempt = claim.attempt,
                            "result not written: the item's lease had expired and another worker took it over (fenced)");
                        metrics::counter!("pelican_worker_items_total", "outcome" => "fenced").increment(1);
                    }
                    ItemEnd::Lost => {
                        stats.lost += 1;
                        tracing::warn!(run = %claim.run_id, policy = %claim.policy,
                            condition = claim.condition, attempt = claim.attempt,
                            "lease lost: the item was taken over or its run stopped; dropped the work");
                        metrics::counter!("pelican_worker_items_total", "outcome" => "lost").increment(1);
                    }
                    ItemEnd::Failed(error) => {
                        stats.failed += 1;
                        tracing::error!(run = %claim.run_id, policy = %claim.policy,
                            condition = claim.condition, %error, "item failed; the run is failed");
                        metrics::counter!("pelican_worker_items_total", "outcome" => "failed").increment(1);
                    }
                }
            }
            () = tokio::time::sleep(config.poll_interval), if idle && drain_until.is_none() => {
                idle = false;
            }
            () = &mut shutdown, if drain_until.is_none() => {
                tracing::info!(in_flight = in_flight.len(), "draining: no new claims");
                drain_until = Some(Instant::now() + config.drain_timeout);
            }
            () = drain_deadline => {
                tracing::warn!(in_flight = in_flight.len(), "drain timeout: releasing unfinished items");
                drop(in_flight);
                for claim in active.drain() {
                    release(&queue, &claim).await;
                    stats.released += 1;
                }
                break;
            }
        }
    }
    tracing::info!(?stats, "worker stopped");
    Ok(stats)
}

/// One claimed item: judge it while heartbeating, then write it fenced and try to finalise.
async fn work_item<J: ConditionJudge + 'static>(
    queue: Arc<PostgresStore>,
    judge: Arc<J>,
    plan: Arc<RunPlan>,
    index: usize,
    claim: Claim,
    lease: Duration,
) -> (Claim, ItemEnd) {
    let condition = &plan.items()[index];
    let judging = judge_one(judge.as_ref(), condition, None);
    let heartbeat = keep_alive(queue.clone(), claim.clone(), lease);
    let (outcome, elapsed) = tokio::select! {
        (_, outcome, elapsed) = judging => (outcome, elapsed),
        () = heartbeat => return (claim, ItemEnd::Lost),
    };
    let outcome = match outcome {
        Ok(outcome) => outcome,
        Err(error) => {
            let reason = format!(
                "item ({}, condition {}) failed on worker {}: {error}",
                claim.policy, claim.condition, claim.worker
            );
            let (q, c) = (queue.clone(), claim.clone());
            let _ = blocking(move || {
                q.release(&c)?;
                q.fail_run(&c.run_id, &reason)?;
                Ok(())
            })
            .await;
            return (claim, ItemEnd::Failed(error));
        }
    };
    let result = stored_result(condition, &outcome, elapsed);
    let (q, c) = (queue.clone(), claim.clone());
    let written = blocking(move || {
        let completion = q.complete(&c, &result)?;
        let finalized = completion == Completion::Stored && q.try_finalize(&c.run_id, &c.worker)?;
        Ok((completion, finalized))
    })
    .await;
    match written {
        Ok((Completion::Stored, finalized)) => (claim, ItemEnd::Stored { finalized }),
        Ok((Completion::Fenced, _)) => (claim, ItemEnd::Fenced),
        // The result could not be written (the store is unreachable): the claim's lease will
        // expire and another attempt scores the item again.
        Err(error) => (claim, ItemEnd::Failed(error)),
    }
}

/// Resolves when the claim is no longer this worker's; until then extends its lease every third
/// of it. A heartbeat that cannot reach the store is retried at the next beat (the lease may
/// still hold).
async fn keep_alive(queue: Arc<PostgresStore>, claim: Claim, lease: Duration) {
    let beat = (lease / 3).max(Duration::from_millis(50));
    loop {
        tokio::time::sleep(beat).await;
        let (q, c) = (queue.clone(), claim.clone());
        match blocking(move || Ok(q.heartbeat(&c, lease)?)).await {
            Ok(true) => {}
            Ok(false) => return,
            Err(error) => tracing::warn!(run = %claim.run_id, %error, "heartbeat failed"),
        }
    }
}

/// The checked plan of a run, loaded once per run: the stored suite parsed, its episodes read
/// here and hashed. Refused (an error string, remembered) when the run's models or episodes are
/// not this worker's.
async fn plan_for(
    queue: &Arc<PostgresStore>,
    run_id: &str,
    models: &[ModelVersion],
    embodiments: &Embodiments,
    plans: &mut HashMap<String, Result<Arc<RunPlan>, String>>,
) -> Result<Arc<RunPlan>, String> {
    if let Some(plan) = plans.get(run_id) {
        return plan.clone();
    }
    let (q, id, models, embodiments) = (
        queue.clone(),
        run_id.to_string(),
        models.to_vec(),
        embodiments.clone(),
    );
    let loaded = blocking(move || {
        let record = q.get_run(&id)?;
        if record.models != models {
            return Err(EngineError::FailedPrecondition {
                reason: format!(
                    "run `{id}` was started with models {}; this worker has {}",
                    describe(&record.models),
                    describe(&models)
                ),
            });
        }
        let suite = ValidSuite::parse(&record.suite_text, &record.suite_dir).map_err(|e| {
            EngineError::Internal(format!(
                "the stored suite of run `{id}` does not parse: {e}"
            ))
        })?;
        let plan = RunPlan::load(suite, &embodiments)?;
        if plan.inputs_sha256() != record.inputs_sha256 {
            return Err(EngineError::FailedPrecondition {
                reason: format!(
                    "run `{id}` evaluates episodes with sha256 {}, but this worker reads {} \
                     from the same paths: its datasets differ from the coordinator's",
                    record.inputs_sha256,
                    plan.inputs_sha256()
                ),
            });
        }
        Ok(Arc::new(plan))
    })
    .await;
    // A store that cannot be reached now is not remembered (the next claim tries again);
    // refusals of the run (other models, other episodes, a bad suite) are.
    let remember = !matches!(&loaded, Err(EngineError::Unavailable { .. }));
    let loaded = loaded.map_err(|e| e.to_string());
    if remember {
        plans.insert(run_id.to_string(), loaded.clone());
    }
    loaded
}

/// Logs, once per run, each running run whose models differ from this worker's.
async fn warn_other_models(
    queue: &Arc<PostgresStore>,
    sha: &str,
    models: &[ModelVersion],
    warned: &mut HashSet<String>,
) {
    let (q, sha) = (queue.clone(), sha.to_string());
    let Ok(others) = blocking(move || Ok(q.runs_with_other_models(&sha)?)).await else {
        return;
    };
    for (run, theirs) in others {
        if warned.insert(run.clone()) {
            tracing::warn!(
                run = %run,
                run_models = %describe(&theirs),
                worker_models = %describe(models),
                "not claiming this run's items: it was started with other models"
            );
        }
    }
}

async fn release(queue: &Arc<PostgresStore>, claim: &Claim) {
    let (q, c) = (queue.clone(), claim.clone());
    if let Err(error) = blocking(move || Ok(q.release(&c)?)).await {
        tracing::warn!(run = %claim.run_id, %error, "cannot release a claim; its lease will expire");
    }
}
