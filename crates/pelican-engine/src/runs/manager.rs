//! Runs as a service: start (or resume) a run on a tokio task with the loaded backends, follow
//! its progress, cancel it, and read any stored run. The server's `Evaluation` RPCs and
//! `pelican eval` both go through a [`RunManager`], so a run behaves the same in-process and
//! on a server.
//!
//! The store (`DATA_DIR/runs.sqlite`) is opened on first use, so a server that never runs an
//! evaluation creates no files; reading a run from a data folder without a database answers
//! NOT_FOUND.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use tokio::sync::watch;

use crate::components::Component;
use crate::embodiment::Embodiments;
use crate::error::EngineError;
use crate::evaluator::EvaluatorHandle;
use crate::imagination::Imagination;
use crate::model_version::ModelVersion;
use crate::run_store::{
    self, NewRun, OpenedStore, PostgresStore, RunRecord, RunState, RunStore, StoreLocation,
};
use crate::runs::judge::{ConditionJudge, ModelJudge};
use crate::runs::plan::RunPlan;
use crate::runs::runner::{self, Finish, RunnerOptions};
use crate::runs::summary::{RunSummary, Tally};
use crate::suite::ValidSuite;
use crate::validation::FieldPath;
use crate::world_model::WorldModelHandle;

pub use crate::runs::ids::{MAX_RUN_ID_BYTES, check_run_id, new_run_id};
pub use crate::runs::source::SuiteSource;

/// How long [`RunManager::cancel`] waits for the run's task to stop.
const CANCEL_WAIT: Duration = Duration::from_secs(30);

/// What runs need loaded.
#[derive(Debug, Clone, Default)]
pub struct RunBackends {
    pub world_model: Option<WorldModelHandle>,
    pub evaluator: Option<EvaluatorHandle>,
    pub embodiments: Option<Embodiments>,
}

/// Where runs live and how they execute.
#[derive(Debug, Clone)]
pub struct RunManagerConfig {
    /// Folder of `runs.sqlite`.
    pub data_dir: PathBuf,
    /// Folder of named suites (`NAME.toml`); their relative paths resolve beside them.
    pub suites_dir: PathBuf,
    /// The one folder inline suites (`suite_toml`) may name datasets under (`pelican serve
    /// --suite-root`); `None`: `data_dir`. One root, not several, so a relative path means one
    /// folder and the check of it needs no search.
    pub suite_root: Option<PathBuf>,
    /// Items judged at once.
    pub concurrency: usize,
    /// A run still going after this long fails with DEADLINE_EXCEEDED (finished results stay).
    pub max_duration: Option<Duration>,
    /// A shared store (`--store postgres://...`): runs become work items that `pelican worker`
    /// processes claim, and this process only creates, reads, watches and cancels them. `None`
    /// or SQLite: `data_dir/runs.sqlite`, runs executed here.
    pub store: Option<StoreLocation>,
}

impl Default for RunManagerConfig {
    fn default() -> Self {
        Self {
            data_dir: PathBuf::from("data"),
            suites_dir: PathBuf::from("eval_suites"),
            suite_root: None,
            concurrency: runner::DEFAULT_CONCURRENCY,
            max_duration: None,
            store: None,
        }
    }
}

impl RunManagerConfig {
    /// The folder inline suites resolve under: `suite_root`, else `data_dir`.
    pub fn inline_root(&self) -> &Path {
        self.suite_root.as_deref().unwrap_or(&self.data_dir)
    }

    /// Where runs are stored.
    pub fn store_location(&self) -> StoreLocation {
        self.store
            .clone()
            .unwrap_or_else(|| StoreLocation::Sqlite(self.data_dir.clone()))
    }
}

/// How often a watcher of a run on a shared store reads it (runs there change in other
/// processes, so there is nothing to be notified by).
pub const SHARED_WATCH_INTERVAL: Duration = Duration::from_millis(250);

struct Active {
    status: watch::Receiver<RunSummary>,
    cancel: watch::Sender<bool>,
}

struct Inner {
    config: RunManagerConfig,
    backends: RunBackends,
    store: Mutex<Option<OpenedStore>>,
    active: Mutex<HashMap<String, Active>>,
}

/// Starts, follows and cancels runs. Cheap to clone.
#[derive(Clone)]
pub struct RunManager {
    inner: Arc<Inner>,
}

impl std::fmt::Debug for RunManager {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RunManager")
            .field("data_dir", &self.inner.config.data_dir)
            .field("suites_dir", &self.inner.config.suites_dir)
            .field("suite_root", &self.inner.config.inline_root())
            .finish_non_exhaustive()
    }
}

/// The summary of a stored run. `active_here` says whether the caller is running it (a
/// record that says running is otherwise interrupted when its process is gone).
pub fn stored_summary(
    store: &dyn RunStore,
    id: &str,
) -> Result<(RunRecord, ValidSuite, RunSummary), EngineError> {
    let record = store.get_run(id)?;
    let suite = ValidSuite::parse(&record.suite_text, &record.suite_dir).map_err(|e| {
        EngineError::Internal(format!(
            "the stored suite of run `{id}` does not parse: {e}"
        ))
    })?;
    let results = store.results(id)?;
    let tally = Tally::of(&suite, &results)?;
    let interrupted = record.is_interrupted();
    let summary = summary_of(&record, &tally, interrupted)?;
    Ok((record, suite, summary))
}

fn summary_of(
    record: &RunRecord,
    tally: &Tally,
    interrupted: bool,
) -> Result<RunSummary, EngineError> {
    let error = match (&record.error, interrupted) {
        (Some(e), _) => Some(e.clone()),
        (None, true) => Some(format!(
            "interrupted: the process that ran it stopped; resume it (resume_run_id / \
             `pelican eval --resume {}`)",
            record.id
        )),
        (None, false) => None,
    };
    Ok(RunSummary {
        run_id: record.id.clone(),
        suite_name: record.suite_name.clone(),
        suite_sha256: record.suite_sha256.clone(),
        inputs_sha256: record.inputs_sha256.clone(),
        state: record.state,
        error,
        interrupted,
        models: record.models.clone(),
        created: record.created,
        finished: record.finished,
        statistics: tally.statistics()?,
    })
}

impl RunManager {
    pub fn new(config: RunManagerConfig, backends: RunBackends) -> Self {
        Self {
            inner: Arc::new(Inner {
                config,
                backends,
                store: Mutex::new(None),
                active: Mutex::new(HashMap::new()),
            }),
        }
    }

    pub fn data_dir(&self) -> &Path {
        &self.inner.config.data_dir
    }

    /// The store, opened (and created) on first use. Blocking.
    fn opened(&self) -> Result<OpenedStore, EngineError> {
        let mut slot = self
            .inner
            .store
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        if let Some(store) = slot.as_ref() {
            return Ok(store.clone());
        }
        let store = OpenedStore::open(&self.inner.config.store_location())?;
        *slot = Some(store.clone());
        Ok(store)
    }

    fn store(&self) -> Result<Arc<dyn RunStore>, EngineError> {
        Ok(self.opened()?.store())
    }

    /// The work queue when runs live on a shared store. Blocking (opens the store).
    fn queue(&self) -> Result<Option<Arc<PostgresStore>>, EngineError> {
        if !self.is_shared() {
            return Ok(None);
        }
        Ok(self.opened()?.queue().cloned())
    }

    /// Whether runs live on a shared store (and are executed by workers).
    pub fn is_shared(&self) -> bool {
        self.inner.config.store_location().is_shared()
    }

    /// The store if its database exists; reading never creates one. Blocking.
    fn existing_store(&self, id: &str) -> Result<Arc<dyn RunStore>, EngineError> {
        if self.is_shared() {
            return self.store();
        }
        let opened = self
            .inner
            .store
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .is_some();
        let file = self.inner.config.data_dir.join(run_store::DATABASE_FILE);
        if !opened && !file.is_file() {
            return Err(EngineError::NotFound {
                kind: "run",
                name: id.to_string(),
            });
        }
        self.store()
    }

    fn judge(&self) -> Result<ModelJudge, EngineError> {
        let backends = &self.inner.backends;
        let world_model = backends
            .world_model
            .clone()
            .ok_or_else(|| EngineError::Unavailable {
                component: Component::WorldModel,
                reason: "evaluation runs imagine every policy's trajectories: start the server \
                         with `--world-model DIR` (a world-model checkpoint folder)"
                    .into(),
            })?;
        let evaluator = backends
            .evaluator
            .clone()
            .ok_or_else(|| EngineError::Unavailable {
                component: Component::Evaluator,
                reason: "evaluation runs score every imagined rollout: start the server with \
                         `--evaluator DIR` (a Qwen3-VL evaluator folder)"
                    .into(),
            })?;
        let embodiments = backends
            .embodiments
            .clone()
            .ok_or_else(|| EngineError::Unavailable {
                component: Component::Embodiment,
                reason: "start the server with `--robots DIR` (a robot registry folder)".into(),
            })?;
        Ok(ModelJudge::new(
            Imagination::new(world_model, evaluator),
            embodiments,
        ))
    }

    fn active(&self) -> std::sync::MutexGuard<'_, HashMap<String, Active>> {
        self.inner
            .active
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// Starts a new run of `suite`, or resumes `resume` (with `suite` to check that it is the
    /// same suite, or `None` to use the stored one). Returns the run id once the run's task is
    /// started; suite and dataset errors are returned here, before any model work.
    pub async fn start(
        &self,
        suite: Option<SuiteSource>,
        resume: Option<String>,
    ) -> Result<String, EngineError> {
        if let Some(id) = &resume {
            check_run_id("resume_run_id", id)?;
        }
        let judge = self.judge()?;
        let models = judge.models();
        let embodiments = self
            .inner
            .backends
            .embodiments
            .clone()
            .ok_or_else(|| EngineError::Internal("embodiments checked above".into()))?;
        let manager = self.clone();
        let prepared = tokio::task::spawn_blocking(move || {
            manager.prepare(suite, resume, &models, &embodiments)
        })
        .await
        .map_err(|e| EngineError::Internal(format!("run preparation task: {e}")))??;
        let Prepared {
            id,
            plan,
            store,
            summary,
        } = prepared;
        if self.is_shared() {
            tracing::info!(run = %id, items = plan.items().len(), "evaluation run queued for workers");
            return Ok(id);
        }
        let (status_tx, status) = watch::channel(summary);
        let (cancel, cancel_rx) = watch::channel(false);
        {
            let mut active = self.active();
            if active.contains_key(&id) {
                return Err(EngineError::FailedPrecondition {
                    reason: format!("run `{id}` is already running"),
                });
            }
            active.insert(id.clone(), Active { status, cancel });
        }
        let manager = self.clone();
        let run_id = id.clone();
        tokio::spawn(async move {
            manager
                .drive(run_id, plan, judge, store, status_tx, cancel_rx)
                .await;
        });
        Ok(id)
    }

    /// Blocking part of [`Self::start`]: suite, store record, plan.
    fn prepare(
        &self,
        source: Option<SuiteSource>,
        resume: Option<String>,
        models: &[ModelVersion],
        embodiments: &Embodiments,
    ) -> Result<Prepared, EngineError> {
        let suite = source.map(|s| self.load_suite(s)).transpose()?;
        let store = self.store()?;
        let (id, suite, stored_inputs) = match resume {
            Some(id) => {
                let record = store.get_run(&id)?;
                if self.active().contains_key(&id) {
                    return Err(EngineError::FailedPrecondition {
                        reason: format!("run `{id}` is already running"),
                    });
                }
                if record.state == RunState::Running && !record.is_interrupted() {
                    return Err(EngineError::FailedPrecondition {
                        reason: format!(
                            "run `{id}` is being run by another process ({})",
                            record.owner.as_deref().unwrap_or("unknown")
                        ),
                    });
                }
                if !record.models.is_empty() && record.models != models {
                    return Err(EngineError::FailedPrecondition {
                        reason: format!(
                            "run `{id}` was started with other models ({}); this one has {}: \
                             resuming would mix their numbers, start a new run instead",
                            describe_models(&record.models),
                            describe_models(models)
                        ),
                    });
                }
                let stored =
                    ValidSuite::parse(&record.suite_text, &record.suite_dir).map_err(|e| {
                        EngineError::Internal(format!("the stored suite of `{id}`: {e}"))
                    })?;
                if let Some(given) = &suite
                    && given.sha256() != stored.sha256()
                {
                    return Err(EngineError::FailedPrecondition {
                        reason: format!(
                            "run `{id}` evaluates suite `{}` (sha256 {}), not the given suite \
                             `{}` (sha256 {}): the suite changed since the run started",
                            stored.name(),
                            stored.sha256(),
                            given.name(),
                            given.sha256()
                        ),
                    });
                }
                (id, stored, Some(record.inputs_sha256))
            }
            None => {
                let suite = suite.ok_or_else(|| {
                    EngineError::Invalid(
                        FieldPath::root("suite")
                            .error("is required: give suite_name or suite_toml, or resume_run_id"),
                    )
                })?;
                (new_run_id(), suite, None)
            }
        };
        let plan = RunPlan::load(suite, embodiments)?;
        if let Some(stored) = stored_inputs
            && stored != plan.inputs_sha256()
        {
            return Err(EngineError::FailedPrecondition {
                reason: format!(
                    "run `{id}` evaluated other episodes (inputs sha256 {stored}, now {}): the \
                     datasets changed since the run started, start a new run instead",
                    plan.inputs_sha256()
                ),
            });
        }
        let suite = plan.suite();
        let new_run = NewRun {
            id: &id,
            suite_name: suite.name(),
            suite_text: suite.text(),
            suite_sha256: suite.sha256(),
            suite_dir: suite.base_dir(),
            inputs_sha256: plan.inputs_sha256(),
            total: suite.total_items() as u64,
            models,
        };
        match self.queue()? {
            // On a shared store the run goes onto the work queue; workers execute it.
            Some(queue) => {
                if store.run(&id)?.is_none() {
                    let items: Vec<(String, u64)> = plan
                        .items()
                        .iter()
                        .map(|c| (c.policy_name().to_string(), c.condition() as u64))
                        .collect();
                    queue.enqueue_run(&new_run, &items)?;
                } else {
                    queue.reopen_run(&id)?;
                }
            }
            None => {
                if store.run(&id)?.is_none() {
                    store.create_run(&new_run)?;
                }
                store.mark_running(&id, &run_store::process_identity(), models)?;
            }
        }
        let record = store.get_run(&id)?;
        let tally = Tally::of(suite, &store.results(&id)?)?;
        let summary = summary_of(&record, &tally, false)?;
        Ok(Prepared {
            id,
            plan,
            store,
            summary,
        })
    }

    fn load_suite(&self, source: SuiteSource) -> Result<ValidSuite, EngineError> {
        let config = &self.inner.config;
        source.load(&config.suites_dir, config.inline_root())
    }

    /// The run's task: executes, stores the terminal state, publishes the final summary.
    async fn drive(
        &self,
        id: String,
        plan: RunPlan,
        judge: ModelJudge,
        store: Arc<dyn RunStore>,
        status: watch::Sender<RunSummary>,
        mut cancel: watch::Receiver<bool>,
    ) {
        let options = RunnerOptions {
            concurrency: self.inner.config.concurrency,
            deadline: self.inner.config.max_duration.map(|d| Instant::now() + d),
        };
        let mut tally = match store.results(&id) {
            Ok(results) => Tally::of(plan.suite(), &results),
            Err(e) => Err(e.into()),
        };
        let outcome = match &mut tally {
            Ok(tally) => {
                let mut publish = |result: &crate::run_store::StoredResult| {
                    if tally.add(result).unwrap_or(false)
                        && let Ok(statistics) = tally.statistics()
                    {
                        status.send_modify(|s| s.statistics = statistics);
                    }
                };
                runner::execute(
                    &plan,
                    &judge,
                    &store,
                    &id,
                    options,
                    &mut cancel,
                    &mut publish,
                )
                .await
            }
            Err(e) => Err(EngineError::Internal(e.to_string())),
        };
        let (state, error) = match outcome {
            Ok(Finish::Completed) => (RunState::Succeeded, None),
            Ok(Finish::Cancelled) => (RunState::Cancelled, None),
            Err(e) => {
                tracing::warn!(run = %id, error = %e, "evaluation run failed");
                (RunState::Failed, Some(e.to_string()))
            }
        };
        let finished = {
            let store = store.clone();
            let id = id.clone();
            tokio::task::spawn_blocking(move || -> Result<RunSummary, EngineError> {
                store.finish(&id, state, error.as_deref())?;
                Ok(stored_summary(store.as_ref(), &id)?.2)
            })
            .await
        };
        match finished {
            Ok(Ok(summary)) => {
                status.send_replace(summary);
            }
            Ok(Err(e)) => {
                tracing::error!(run = %id, error = %e, "cannot record the end of a run");
                status.send_modify(|s| {
                    s.state = RunState::Failed;
                    s.error = Some(format!("cannot record the end of the run: {e}"));
                });
            }
            Err(e) => {
                tracing::error!(run = %id, error = %e, "run store task failed");
                status.send_modify(|s| {
                    s.state = RunState::Failed;
                    s.error = Some("the run store task failed; see the server log".into());
                });
            }
        }
        self.active().remove(&id);
    }

    /// The current state of a run.
    pub async fn get(&self, id: &str) -> Result<RunSummary, EngineError> {
        check_run_id("run_id", id)?;
        if let Some(active) = self.active().get(id)
            && !self.is_shared()
        {
            return Ok(active.status.borrow().clone());
        }
        let manager = self.clone();
        let id = id.to_string();
        tokio::task::spawn_blocking(move || {
            let store = manager.existing_store(&id)?;
            Ok(stored_summary(store.as_ref(), &id)?.2)
        })
        .await
        .map_err(|e| EngineError::Internal(format!("run store task: {e}")))?
    }

    /// A receiver of the run's summaries: the current one, then one per change until the run
    /// ends (the sender is dropped then). A run that is not active here yields its stored
    /// state once.
    pub async fn watch(&self, id: &str) -> Result<watch::Receiver<RunSummary>, EngineError> {
        check_run_id("run_id", id)?;
        if let Some(active) = self.active().get(id) {
            let mut rx = active.status.clone();
            rx.mark_changed();
            return Ok(rx);
        }
        let summary = self.get(id).await?;
        if self.is_shared() && !summary.state.is_terminal() {
            return Ok(self.poll_shared(id.to_string(), summary));
        }
        let (_tx, mut rx) = watch::channel(summary);
        rx.mark_changed();
        Ok(rx)
    }

    /// Follows a run on a shared store by reading it every [`SHARED_WATCH_INTERVAL`]: workers
    /// in other processes write its results, so any coordinator can watch any run. Each change
    /// of progress or state is sent; the sender is dropped when the run ends or every receiver
    /// is gone.
    fn poll_shared(&self, id: String, first: RunSummary) -> watch::Receiver<RunSummary> {
        let (tx, mut rx) = watch::channel(first);
        rx.mark_changed();
        let manager = self.clone();
        tokio::spawn(async move {
            let mut ticker = tokio::time::interval(SHARED_WATCH_INTERVAL);
            ticker.tick().await;
            loop {
                tokio::select! {
                    _ = ticker.tick() => {}
                    () = tx.closed() => return,
                }
                let summary = match manager.get(&id).await {
                    Ok(summary) => summary,
                    Err(error) => {
                        // The store is unreachable for now: keep the last state, try again.
                        tracing::warn!(run = %id, %error, "cannot read a watched run");
                        continue;
                    }
                };
                let terminal = summary.state.is_terminal();
                tx.send_if_modified(|current| {
                    let changed = current.state != summary.state
                        || current.statistics.completed != summary.statistics.completed
                        || current.error != summary.error;
                    if changed {
                        *current = summary;
                    }
                    changed
                });
                if terminal {
                    return;
                }
            }
        });
        rx
    }

    /// Stops a run; its finished results stay stored and it can be resumed. Cancelling a run
    /// that already ended returns it unchanged.
    pub async fn cancel(&self, id: &str) -> Result<RunSummary, EngineError> {
        check_run_id("run_id", id)?;
        let active = self
            .active()
            .get(id)
            .map(|a| (a.cancel.clone(), a.status.clone()));
        if let Some((cancel, mut status)) = active {
            let _ = cancel.send(true);
            let ended = tokio::time::timeout(CANCEL_WAIT, async {
                loop {
                    if status.borrow_and_update().state.is_terminal() {
                        return;
                    }
                    if status.changed().await.is_err() {
                        return;
                    }
                }
            })
            .await;
            if ended.is_err() {
                return Err(EngineError::DeadlineExceeded {
                    stage: format!("waiting for run `{id}` to stop"),
                });
            }
            return Ok(status.borrow().clone());
        }
        let manager = self.clone();
        let id = id.to_string();
        tokio::task::spawn_blocking(move || {
            let store = manager.existing_store(&id)?;
            let record = store.get_run(&id)?;
            if let Some(queue) = manager.queue()? {
                queue.cancel_run(&id)?;
            } else if record.state == RunState::Pending || record.is_interrupted() {
                store.finish(&id, RunState::Cancelled, None)?;
            }
            Ok(stored_summary(store.as_ref(), &id)?.2)
        })
        .await
        .map_err(|e| EngineError::Internal(format!("run store task: {e}")))?
    }
}

struct Prepared {
    id: String,
    plan: RunPlan,
    store: Arc<dyn RunStore>,
    summary: RunSummary,
}

pub(crate) fn describe_models(models: &[ModelVersion]) -> String {
    models
        .iter()
        .map(|m| {
            format!(
                "{} {} {}",
                m.component,
                m.name,
                &m.sha256[..m.sha256.len().min(12)]
            )
        })
        .collect::<Vec<_>>()
        .join(", ")
}
