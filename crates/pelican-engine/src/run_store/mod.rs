//! Durable storage of evaluation runs behind one interface, [`RunStore`], with two
//! implementations (docs/ARCHITECTURE.md, "Runs at scale"):
//!
//! - [`sqlite`]: `DATA_DIR/runs.sqlite`, the embedded default. The process that starts a run
//!   executes it; a killed run is resumed.
//! - [`postgres`]: a PostgreSQL database (`--store postgres://...`) shared by coordinators and
//!   workers on several machines. A run is also a table of work items that workers claim under a
//!   lease ([`postgres::PostgresStore::claim`]), so no process owns a run and any coordinator
//!   answers for it.
//!
//! Both keep the same rows (a run, one result per (policy, condition) item, the first result
//! of an item kept) and version their schema with ordered migrations; a store written by a
//! newer pelican is refused with [`StoreError::SchemaVersion`]. The same conformance tests run
//! against both (`tests/tests/run_store.rs`).

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{SystemTime, UNIX_EPOCH};

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::components::Component;
use crate::error::EngineError;
use crate::model_version::ModelVersion;

pub mod postgres;
pub mod sqlite;

pub use postgres::PostgresStore;
pub use sqlite::{DATABASE_FILE, SqliteStore};

/// Where runs are stored: the `--store` flag.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum StoreLocation {
    /// `DATA_DIR/runs.sqlite` (the default: `--store` not given, or `sqlite:DIR`).
    Sqlite(PathBuf),
    /// A PostgreSQL connection string (`postgres://user@host:port/db`, or the key=value form).
    Postgres(String),
}

impl StoreLocation {
    /// Parses `--store`: `postgres://...` / `postgresql://...` name a PostgreSQL database,
    /// `sqlite:DIR` a data folder; `default_dir` is the data folder when nothing is given.
    pub fn parse(store: Option<&str>, default_dir: &Path) -> Result<Self, StoreError> {
        let Some(text) = store.map(str::trim).filter(|s| !s.is_empty()) else {
            return Ok(Self::Sqlite(default_dir.to_path_buf()));
        };
        if text.starts_with("postgres://") || text.starts_with("postgresql://") {
            return Ok(Self::Postgres(text.to_string()));
        }
        if let Some(dir) = text.strip_prefix("sqlite:") {
            return Ok(Self::Sqlite(PathBuf::from(dir)));
        }
        Err(StoreError::Open {
            location: text.to_string(),
            reason: "--store takes `postgres://USER@HOST:PORT/DB` (PostgreSQL) or \
                     `sqlite:DIR` (a data folder)"
                .into(),
        })
    }

    /// Human-readable, without a password.
    pub fn describe(&self) -> String {
        match self {
            Self::Sqlite(dir) => dir.join(DATABASE_FILE).display().to_string(),
            Self::Postgres(url) => postgres::redact(url),
        }
    }

    pub fn is_shared(&self) -> bool {
        matches!(self, Self::Postgres(_))
    }
}

/// An opened store: the interface, and the work queue when the store has one.
#[derive(Debug, Clone)]
pub enum OpenedStore {
    Sqlite(Arc<SqliteStore>),
    Postgres(Arc<PostgresStore>),
}

impl OpenedStore {
    /// Opens (creating or migrating the schema when needed) the store at `location`.
    pub fn open(location: &StoreLocation) -> Result<Self, StoreError> {
        Ok(match location {
            StoreLocation::Sqlite(dir) => Self::Sqlite(Arc::new(SqliteStore::open(dir)?)),
            StoreLocation::Postgres(url) => Self::Postgres(Arc::new(PostgresStore::connect(url)?)),
        })
    }

    pub fn store(&self) -> Arc<dyn RunStore> {
        match self {
            Self::Sqlite(s) => s.clone(),
            Self::Postgres(s) => s.clone(),
        }
    }

    /// The work queue, for a store shared by workers.
    pub fn queue(&self) -> Option<&Arc<PostgresStore>> {
        match self {
            Self::Sqlite(_) => None,
            Self::Postgres(s) => Some(s),
        }
    }
}

/// The operations every run store offers. Calls are short and blocking: call them from
/// `spawn_blocking` in async code.
pub trait RunStore: Send + Sync + std::fmt::Debug {
    /// Where the store is (a file or a redacted URL), for messages.
    fn location(&self) -> String;
    /// Creates a run in state `pending`; [`StoreError::Exists`] if the id is taken.
    fn create_run(&self, run: &NewRun<'_>) -> Result<(), StoreError>;
    /// The run `id`, if stored.
    fn run(&self, id: &str) -> Result<Option<RunRecord>, StoreError>;
    /// Ids of every stored run, newest first.
    fn run_ids(&self) -> Result<Vec<String>, StoreError>;
    /// Marks the run as running by `owner` (clearing any earlier error) and records the
    /// models it runs with.
    fn mark_running(
        &self,
        id: &str,
        owner: &str,
        models: &[ModelVersion],
    ) -> Result<(), StoreError>;
    /// Records a terminal state (and the error of a failed run).
    fn finish(&self, id: &str, state: RunState, error: Option<&str>) -> Result<(), StoreError>;
    /// Stores one finished item in its own transaction. Returns false (and changes nothing)
    /// when the item was already stored: the first result of an item is the one kept.
    fn insert_result(&self, run_id: &str, result: &StoredResult) -> Result<bool, StoreError>;
    /// Every stored result of a run, ordered by policy name then condition.
    fn results(&self, run_id: &str) -> Result<Vec<StoredResult>, StoreError>;
    /// Number of stored results of a run.
    fn result_count(&self, run_id: &str) -> Result<u64, StoreError>;

    /// The run `id`, or [`StoreError::NotFound`].
    fn get_run(&self, id: &str) -> Result<RunRecord, StoreError> {
        self.run(id)?
            .ok_or_else(|| StoreError::NotFound(id.to_string()))
    }
}

/// Owner of a run whose items are on a shared store's work queue: no single process runs it,
/// so it is never "interrupted" by a process dying (its items' leases expire instead).
pub const QUEUE_OWNER: &str = "queue";

/// A stable identity of a set of models: SHA-256 over their JSON in component order. A worker
/// claims only items of runs whose models hash to its own.
pub fn models_sha256(models: &[ModelVersion]) -> String {
    let mut sorted = models.to_vec();
    sorted.sort_by(|a, b| {
        (&a.component, &a.name, &a.sha256).cmp(&(&b.component, &b.name, &b.sha256))
    });
    let json = serde_json::to_string(&sorted).unwrap_or_default();
    hex::encode(Sha256::digest(json.as_bytes()))
}

/// Failures of the run store.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// The store cannot be opened or reached (a missing folder, an unreachable server, a bad
    /// URL, a refused password).
    #[error("cannot open the run store {location}: {reason}")]
    Open { location: String, reason: String },
    /// The store's schema was written by a newer pelican (or by something else).
    #[error(
        "the run store {location} has schema version {found}; this pelican reads versions up to \
         {supported}: upgrade pelican, or point --store at a store this version made"
    )]
    SchemaVersion {
        location: String,
        found: i64,
        supported: i64,
    },
    #[error("run store: {0}")]
    Sqlite(#[from] rusqlite::Error),
    /// A PostgreSQL failure, with the server's own message when it sent one.
    #[error("run store (PostgreSQL): {0}")]
    Postgres(String),
    #[error("run store: run `{0}` already exists")]
    Exists(String),
    #[error("run store: run `{0}` not found")]
    NotFound(String),
    #[error("run store: corrupt row of run `{run}`: {reason}")]
    Corrupt { run: String, reason: String },
    /// The operation needs a work queue (a PostgreSQL store); the SQLite store runs items in
    /// the process that started the run.
    #[error("{0}")]
    NoQueue(String),
}

impl From<StoreError> for EngineError {
    fn from(error: StoreError) -> Self {
        match error {
            StoreError::Open { .. }
            | StoreError::SchemaVersion { .. }
            | StoreError::Postgres(_) => EngineError::Unavailable {
                component: Component::EvaluationRuns,
                reason: error.to_string(),
            },
            StoreError::NotFound(name) => EngineError::NotFound { kind: "run", name },
            StoreError::NoQueue(reason) => EngineError::FailedPrecondition { reason },
            StoreError::Exists(_) | StoreError::Sqlite(_) | StoreError::Corrupt { .. } => {
                EngineError::Internal(error.to_string())
            }
        }
    }
}

/// Lifecycle of a run as stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RunState {
    /// Created, not started yet.
    Pending,
    /// A process is working on it (or was, if it died: see [`RunRecord::is_interrupted`]).
    Running,
    /// Every item finished and the statistics were computed (gates may still have failed).
    Succeeded,
    /// Stopped by an error; finished results stay stored and the run can be resumed.
    Failed,
    /// Stopped on request; finished results stay stored and the run can be resumed.
    Cancelled,
}

impl RunState {
    pub fn as_str(self) -> &'static str {
        match self {
            RunState::Pending => "pending",
            RunState::Running => "running",
            RunState::Succeeded => "succeeded",
            RunState::Failed => "failed",
            RunState::Cancelled => "cancelled",
        }
    }

    fn parse(text: &str) -> Option<Self> {
        Some(match text {
            "pending" => RunState::Pending,
            "running" => RunState::Running,
            "succeeded" => RunState::Succeeded,
            "failed" => RunState::Failed,
            "cancelled" => RunState::Cancelled,
            _ => return None,
        })
    }

    /// Succeeded, failed or cancelled: nothing more happens unless it is resumed.
    pub fn is_terminal(self) -> bool {
        matches!(
            self,
            RunState::Succeeded | RunState::Failed | RunState::Cancelled
        )
    }
}

/// A new run to create.
#[derive(Debug, Clone)]
pub struct NewRun<'a> {
    pub id: &'a str,
    pub suite_name: &'a str,
    pub suite_text: &'a str,
    pub suite_sha256: &'a str,
    pub suite_dir: &'a Path,
    /// Hash of the episodes' contents the run evaluates (`RunPlan::inputs_sha256`).
    pub inputs_sha256: &'a str,
    pub total: u64,
    pub models: &'a [ModelVersion],
}

/// One stored run.
#[derive(Debug, Clone, PartialEq)]
pub struct RunRecord {
    pub id: String,
    pub suite_name: String,
    pub suite_text: String,
    pub suite_sha256: String,
    /// Folder relative dataset paths of the suite resolve against.
    pub suite_dir: PathBuf,
    /// Hash of the episodes' contents the run evaluates.
    pub inputs_sha256: String,
    pub state: RunState,
    pub error: Option<String>,
    pub total: u64,
    pub models: Vec<ModelVersion>,
    /// Identity of the process running it (see [`process_identity`]).
    pub owner: Option<String>,
    /// Unix seconds.
    pub created: i64,
    pub updated: i64,
    pub finished: Option<i64>,
}

impl RunRecord {
    /// True when the record says running but no process works on it: the owner is gone
    /// (killed, crashed), or it is this process, which tracks the runs it executes in memory
    /// (`RunManager`) and so reads a record only for runs it does not execute. Such a run
    /// does not progress until it is resumed.
    pub fn is_interrupted(&self) -> bool {
        self.state == RunState::Running
            && self
                .owner
                .as_deref()
                .is_none_or(|o| o != QUEUE_OWNER && (o == process_identity() || !owner_alive(o)))
    }
}

/// One finished item.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StoredResult {
    pub policy: String,
    /// Condition index within the policy (task-major: dataset j's conditions come j-th).
    pub condition: u64,
    pub task: String,
    /// The episode's initial-condition seed.
    pub seed: i64,
    pub q: f64,
    pub p: f64,
    pub a: f64,
    pub u: f64,
    /// The evaluator's success decision z = 1[q >= tau_succ].
    pub success: bool,
    /// The simulator's ground truth for the same episode.
    pub reference_success: bool,
    pub lambda: f64,
    pub tau_succ: f64,
    pub elapsed_ms: f64,
}

/// Unix seconds now.
pub fn unix_now() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs() as i64)
        .unwrap_or(0)
}

/// This process as `pid:start`, where `start` is the kernel's start time of the pid (field 22
/// of `/proc/self/stat`, Linux), so a reused pid is not mistaken for the original process.
/// Elsewhere `start` is 0 and liveness cannot be checked.
pub fn process_identity() -> String {
    let pid = std::process::id();
    format!("{pid}:{}", start_time(pid).unwrap_or(0))
}

/// Whether the process named by a [`process_identity`] string still runs. Unknown (non-Linux,
/// unreadable) counts as alive, so a live run is never reported as interrupted by mistake.
pub fn owner_alive(owner: &str) -> bool {
    if owner == process_identity() {
        return true;
    }
    let Some((pid, start)) = owner.split_once(':') else {
        return true;
    };
    let (Ok(pid), Ok(start)) = (pid.parse::<u32>(), start.parse::<u64>()) else {
        return true;
    };
    if !Path::new("/proc/self/stat").exists() {
        return true;
    }
    start_time(pid) == Some(start)
}

/// Start time (clock ticks since boot) of `pid` from `/proc/PID/stat`; None if it is gone.
fn start_time(pid: u32) -> Option<u64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // The command name (field 2) is in parentheses and may hold spaces: count after it.
    let after = stat.rsplit_once(')')?.1;
    after.split_whitespace().nth(19)?.parse().ok()
}
