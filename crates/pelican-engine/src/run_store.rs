//! Durable storage of evaluation runs: `DATA_DIR/runs.sqlite` (SQLite in WAL mode, bundled by
//! rusqlite, so no system library is needed).
//!
//! ```text
//! runs     (id PK, suite_name, suite_text, suite_sha256, suite_dir, inputs_sha256, state,
//!           error, total, models JSON, owner, created, updated, finished)
//! results  (run_id, policy, condition, task, seed, q, p, a, u, success, reference_success,
//!           lambda, tau_succ, elapsed_ms, created, PRIMARY KEY (run_id, policy, condition))
//! ```
//!
//! Durability: every finished (policy, condition) item is written in its own transaction the
//! moment it completes. With `journal_mode = WAL` and `synchronous = NORMAL`, a committed
//! transaction survives the process being killed (SIGKILL, OOM) because it is in the WAL file
//! in the OS page cache; only a power loss can drop the last few commits, and it never corrupts
//! the database. A resumed run skips every stored item, and the primary key with
//! `INSERT OR IGNORE` makes a second write of an item a no-op, so a resume can neither lose nor
//! duplicate a result.
//!
//! Ownership: a running run records the identity of the process running it (pid and the
//! kernel's start time of that pid), so a reader can tell a live run from one whose process
//! died (`RunRecord::is_interrupted`).

use std::path::{Path, PathBuf};
use std::sync::{Mutex, MutexGuard};
use std::time::{SystemTime, UNIX_EPOCH};

use rusqlite::{Connection, OptionalExtension, params};
use serde::{Deserialize, Serialize};

use crate::components::Component;
use crate::error::EngineError;
use crate::model_version::ModelVersion;

/// File name of the database inside the data folder.
pub const DATABASE_FILE: &str = "runs.sqlite";
/// Schema version stored in `PRAGMA user_version`.
const SCHEMA_VERSION: i64 = 1;

const SCHEMA: &str = "
CREATE TABLE IF NOT EXISTS runs (
    id            TEXT PRIMARY KEY,
    suite_name    TEXT NOT NULL,
    suite_text    TEXT NOT NULL,
    suite_sha256  TEXT NOT NULL,
    suite_dir     TEXT NOT NULL,
    inputs_sha256 TEXT NOT NULL,
    state         TEXT NOT NULL
                  CHECK (state IN ('pending', 'running', 'succeeded', 'failed', 'cancelled')),
    error         TEXT,
    total         INTEGER NOT NULL,
    models        TEXT NOT NULL,
    owner         TEXT,
    created       INTEGER NOT NULL,
    updated       INTEGER NOT NULL,
    finished      INTEGER
);
CREATE TABLE IF NOT EXISTS results (
    run_id             TEXT NOT NULL REFERENCES runs(id),
    policy             TEXT NOT NULL,
    condition          INTEGER NOT NULL,
    task               TEXT NOT NULL,
    seed               INTEGER NOT NULL,
    q                  REAL NOT NULL,
    p                  REAL NOT NULL,
    a                  REAL NOT NULL,
    u                  REAL NOT NULL,
    success            INTEGER NOT NULL CHECK (success IN (0, 1)),
    reference_success  INTEGER NOT NULL CHECK (reference_success IN (0, 1)),
    lambda             REAL NOT NULL,
    tau_succ           REAL NOT NULL,
    elapsed_ms         REAL NOT NULL,
    created            INTEGER NOT NULL,
    PRIMARY KEY (run_id, policy, condition)
) WITHOUT ROWID;
";

/// Failures of the run store.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("cannot open the run store {path}: {reason}")]
    Open { path: PathBuf, reason: String },
    #[error("run store: {0}")]
    Sqlite(#[from] rusqlite::Error),
    #[error("run store: run `{0}` already exists")]
    Exists(String),
    #[error("run store: run `{0}` not found")]
    NotFound(String),
    #[error("run store: corrupt row of run `{run}`: {reason}")]
    Corrupt { run: String, reason: String },
}

impl From<StoreError> for EngineError {
    fn from(error: StoreError) -> Self {
        match error {
            StoreError::Open { .. } => EngineError::Unavailable {
                component: Component::EvaluationRuns,
                reason: error.to_string(),
            },
            StoreError::NotFound(name) => EngineError::NotFound { kind: "run", name },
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
                .is_none_or(|o| o == process_identity() || !owner_alive(o))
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

/// The run store of one data folder. Cheap to share behind an `Arc`; calls are short and
/// blocking (call them from `spawn_blocking` in async code).
#[derive(Debug)]
pub struct RunStore {
    path: PathBuf,
    connection: Mutex<Connection>,
}

impl RunStore {
    /// Opens (creating when missing) `data_dir/runs.sqlite`.
    pub fn open(data_dir: &Path) -> Result<Self, StoreError> {
        let path = data_dir.join(DATABASE_FILE);
        let open_error = |reason: String| StoreError::Open {
            path: path.clone(),
            reason,
        };
        std::fs::create_dir_all(data_dir).map_err(|e| open_error(e.to_string()))?;
        let connection = Connection::open(&path).map_err(|e| open_error(e.to_string()))?;
        connection
            .busy_timeout(std::time::Duration::from_secs(10))
            .map_err(|e| open_error(e.to_string()))?;
        let mode: String = connection
            .query_row("PRAGMA journal_mode = WAL", [], |row| row.get(0))
            .map_err(|e| open_error(e.to_string()))?;
        if !mode.eq_ignore_ascii_case("wal") {
            return Err(open_error(format!(
                "the file system does not support WAL mode (journal_mode is {mode})"
            )));
        }
        connection
            .execute_batch("PRAGMA synchronous = NORMAL; PRAGMA foreign_keys = ON;")
            .map_err(|e| open_error(e.to_string()))?;
        let version: i64 = connection
            .query_row("PRAGMA user_version", [], |row| row.get(0))
            .map_err(|e| open_error(e.to_string()))?;
        if version > SCHEMA_VERSION {
            return Err(open_error(format!(
                "schema version {version} is newer than this pelican's {SCHEMA_VERSION}"
            )));
        }
        connection
            .execute_batch(SCHEMA)
            .and_then(|()| {
                connection.execute_batch(&format!("PRAGMA user_version = {SCHEMA_VERSION}"))
            })
            .map_err(|e| open_error(e.to_string()))?;
        Ok(Self {
            path,
            connection: Mutex::new(connection),
        })
    }

    /// The database file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn connection(&self) -> MutexGuard<'_, Connection> {
        // A panic while holding the lock cannot leave SQLite inconsistent (a transaction
        // that did not commit is rolled back), so a poisoned lock is still usable.
        self.connection
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// Creates a run in state `pending`.
    pub fn create_run(&self, run: &NewRun<'_>) -> Result<(), StoreError> {
        let models = serde_json::to_string(run.models).map_err(|e| StoreError::Corrupt {
            run: run.id.to_string(),
            reason: e.to_string(),
        })?;
        let now = unix_now();
        let inserted = self.connection().execute(
            "INSERT OR IGNORE INTO runs (id, suite_name, suite_text, suite_sha256, suite_dir,
                 inputs_sha256, state, error, total, models, owner, created, updated, finished)
             VALUES (?1, ?2, ?3, ?4, ?5, ?6, 'pending', NULL, ?7, ?8, NULL, ?9, ?9, NULL)",
            params![
                run.id,
                run.suite_name,
                run.suite_text,
                run.suite_sha256,
                run.suite_dir.to_string_lossy(),
                run.inputs_sha256,
                run.total as i64,
                models,
                now
            ],
        )?;
        if inserted == 0 {
            return Err(StoreError::Exists(run.id.to_string()));
        }
        Ok(())
    }

    /// The run `id`, if stored.
    pub fn run(&self, id: &str) -> Result<Option<RunRecord>, StoreError> {
        let row = self
            .connection()
            .query_row(
                "SELECT id, suite_name, suite_text, suite_sha256, suite_dir, state, error, total,
                        models, owner, created, updated, finished, inputs_sha256
                 FROM runs WHERE id = ?1",
                params![id],
                |row| {
                    Ok((
                        row.get::<_, String>(0)?,
                        row.get::<_, String>(1)?,
                        row.get::<_, String>(2)?,
                        row.get::<_, String>(3)?,
                        row.get::<_, String>(4)?,
                        row.get::<_, String>(5)?,
                        row.get::<_, Option<String>>(6)?,
                        row.get::<_, i64>(7)?,
                        row.get::<_, String>(8)?,
                        row.get::<_, Option<String>>(9)?,
                        row.get::<_, i64>(10)?,
                        row.get::<_, i64>(11)?,
                        row.get::<_, Option<i64>>(12)?,
                        row.get::<_, String>(13)?,
                    ))
                },
            )
            .optional()?;
        let Some((
            id,
            suite_name,
            suite_text,
            suite_sha256,
            suite_dir,
            state,
            error,
            total,
            models,
            owner,
            created,
            updated,
            finished,
            inputs_sha256,
        )) = row
        else {
            return Ok(None);
        };
        let corrupt = |reason: String| StoreError::Corrupt {
            run: id.clone(),
            reason,
        };
        let state = RunState::parse(&state).ok_or_else(|| corrupt(format!("state `{state}`")))?;
        let models: Vec<ModelVersion> =
            serde_json::from_str(&models).map_err(|e| corrupt(format!("models: {e}")))?;
        Ok(Some(RunRecord {
            suite_name,
            suite_text,
            suite_sha256,
            suite_dir: PathBuf::from(suite_dir),
            inputs_sha256,
            state,
            error,
            total: total.max(0) as u64,
            models,
            owner,
            created,
            updated,
            finished,
            id,
        }))
    }

    /// The run `id`, or [`StoreError::NotFound`].
    pub fn get_run(&self, id: &str) -> Result<RunRecord, StoreError> {
        self.run(id)?
            .ok_or_else(|| StoreError::NotFound(id.to_string()))
    }

    /// Ids of every stored run, newest first.
    pub fn run_ids(&self) -> Result<Vec<String>, StoreError> {
        let connection = self.connection();
        let mut statement =
            connection.prepare("SELECT id FROM runs ORDER BY created DESC, id DESC")?;
        let ids = statement
            .query_map([], |row| row.get::<_, String>(0))?
            .collect::<Result<Vec<_>, _>>()?;
        Ok(ids)
    }

    /// Marks the run as running in this process (clearing any earlier error) and records the
    /// models it runs with.
    pub fn mark_running(&self, id: &str, models: &[ModelVersion]) -> Result<(), StoreError> {
        let models = serde_json::to_string(models).map_err(|e| StoreError::Corrupt {
            run: id.to_string(),
            reason: e.to_string(),
        })?;
        let changed = self.connection().execute(
            "UPDATE runs SET state = 'running', error = NULL, owner = ?2, models = ?3,
                 updated = ?4, finished = NULL
             WHERE id = ?1",
            params![id, process_identity(), models, unix_now()],
        )?;
        if changed == 0 {
            return Err(StoreError::NotFound(id.to_string()));
        }
        Ok(())
    }

    /// Records a terminal state (and the error of a failed run).
    pub fn finish(&self, id: &str, state: RunState, error: Option<&str>) -> Result<(), StoreError> {
        let now = unix_now();
        let changed = self.connection().execute(
            "UPDATE runs SET state = ?2, error = ?3, owner = NULL, updated = ?4, finished = ?4
             WHERE id = ?1",
            params![id, state.as_str(), error, now],
        )?;
        if changed == 0 {
            return Err(StoreError::NotFound(id.to_string()));
        }
        Ok(())
    }

    /// Stores one finished item in its own transaction. Returns false (and changes nothing)
    /// when the item was already stored: the first result of an item is the one kept.
    pub fn insert_result(&self, run_id: &str, result: &StoredResult) -> Result<bool, StoreError> {
        let mut connection = self.connection();
        let tx = connection.transaction()?;
        let now = unix_now();
        let inserted = tx.execute(
            "INSERT OR IGNORE INTO results (run_id, policy, condition, task, seed, q, p, a, u,
                 success, reference_success, lambda, tau_succ, elapsed_ms, created)
             VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, ?15)",
            params![
                run_id,
                result.policy,
                result.condition as i64,
                result.task,
                result.seed,
                result.q,
                result.p,
                result.a,
                result.u,
                result.success,
                result.reference_success,
                result.lambda,
                result.tau_succ,
                result.elapsed_ms,
                now
            ],
        )?;
        tx.execute(
            "UPDATE runs SET updated = ?2 WHERE id = ?1",
            params![run_id, now],
        )?;
        tx.commit()?;
        Ok(inserted == 1)
    }

    /// Every stored result of a run, ordered by policy name then condition.
    pub fn results(&self, run_id: &str) -> Result<Vec<StoredResult>, StoreError> {
        let connection = self.connection();
        let mut statement = connection.prepare(
            "SELECT policy, condition, task, seed, q, p, a, u, success, reference_success,
                    lambda, tau_succ, elapsed_ms
             FROM results WHERE run_id = ?1 ORDER BY policy, condition",
        )?;
        let rows = statement
            .query_map(params![run_id], |row| {
                Ok(StoredResult {
                    policy: row.get(0)?,
                    condition: row.get::<_, i64>(1)?.max(0) as u64,
                    task: row.get(2)?,
                    seed: row.get(3)?,
                    q: row.get(4)?,
                    p: row.get(5)?,
                    a: row.get(6)?,
                    u: row.get(7)?,
                    success: row.get(8)?,
                    reference_success: row.get(9)?,
                    lambda: row.get(10)?,
                    tau_succ: row.get(11)?,
                    elapsed_ms: row.get(12)?,
                })
            })?
            .collect::<Result<Vec<_>, _>>()?;
        Ok(rows)
    }

    /// Number of stored results of a run.
    pub fn result_count(&self, run_id: &str) -> Result<u64, StoreError> {
        let count: i64 = self.connection().query_row(
            "SELECT COUNT(*) FROM results WHERE run_id = ?1",
            params![run_id],
            |row| row.get(0),
        )?;
        Ok(count.max(0) as u64)
    }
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

#[cfg(test)]
mod tests {
    use super::*;

    fn result(policy: &str, condition: u64, q: f64) -> StoredResult {
        StoredResult {
            policy: policy.into(),
            condition,
            task: "pick".into(),
            seed: 2_000_000 + condition as i64,
            q,
            p: 0.5,
            a: 0.9,
            u: 0.7,
            success: q >= 0.5,
            reference_success: condition.is_multiple_of(2),
            lambda: 0.5,
            tau_succ: 0.5,
            elapsed_ms: 12.0,
        }
    }

    fn new_run<'a>(id: &'a str, models: &'a [ModelVersion]) -> NewRun<'a> {
        NewRun {
            id,
            suite_name: "demo",
            suite_text: "name = \"demo\"",
            suite_sha256: "ab",
            suite_dir: Path::new("/suites"),
            inputs_sha256: "ef",
            total: 4,
            models,
        }
    }

    #[test]
    fn runs_round_trip_and_are_unique() {
        let dir = tempfile::tempdir().unwrap();
        let store = RunStore::open(dir.path()).unwrap();
        let models = vec![ModelVersion {
            component: "evaluator".into(),
            name: "tiny".into(),
            sha256: "cd".into(),
        }];
        store.create_run(&new_run("r1", &models)).unwrap();
        assert!(matches!(
            store.create_run(&new_run("r1", &models)),
            Err(StoreError::Exists(_))
        ));
        let run = store.get_run("r1").unwrap();
        assert_eq!(run.state, RunState::Pending);
        assert_eq!(run.models, models);
        assert_eq!(run.suite_dir, PathBuf::from("/suites"));
        store.mark_running("r1", &models).unwrap();
        let run = store.get_run("r1").unwrap();
        assert_eq!(run.state, RunState::Running);
        assert_eq!(run.owner.as_deref(), Some(process_identity().as_str()));
        // Read from the store by the process that owns it: its task is not running it.
        assert!(run.is_interrupted());
        store
            .finish("r1", RunState::Failed, Some("deadline exceeded"))
            .unwrap();
        let run = store.get_run("r1").unwrap();
        assert_eq!(
            (run.state, run.error.as_deref()),
            (RunState::Failed, Some("deadline exceeded"))
        );
        assert!(run.finished.is_some());
        assert!(matches!(
            store.get_run("nope"),
            Err(StoreError::NotFound(_))
        ));
        assert_eq!(store.run_ids().unwrap(), vec!["r1".to_string()]);
    }

    #[test]
    fn writing_an_item_twice_keeps_one_row() {
        let dir = tempfile::tempdir().unwrap();
        let store = RunStore::open(dir.path()).unwrap();
        store.create_run(&new_run("r1", &[])).unwrap();
        assert!(store.insert_result("r1", &result("a", 0, 0.9)).unwrap());
        assert!(store.insert_result("r1", &result("a", 1, 0.1)).unwrap());
        // The same item again, even with other numbers: ignored, the first stays.
        assert!(!store.insert_result("r1", &result("a", 0, 0.2)).unwrap());
        let rows = store.results("r1").unwrap();
        assert_eq!(rows.len(), 2);
        assert_eq!(rows[0], result("a", 0, 0.9));
        assert_eq!(store.result_count("r1").unwrap(), 2);
        // Results need their run.
        assert!(store.insert_result("r2", &result("a", 0, 0.9)).is_err());
    }

    #[test]
    fn store_survives_reopening_in_wal_mode() {
        let dir = tempfile::tempdir().unwrap();
        {
            let store = RunStore::open(dir.path()).unwrap();
            store.create_run(&new_run("r1", &[])).unwrap();
            store.insert_result("r1", &result("b", 3, 0.7)).unwrap();
        }
        let store = RunStore::open(dir.path()).unwrap();
        assert_eq!(store.results("r1").unwrap(), vec![result("b", 3, 0.7)]);
        let mode: String = store
            .connection()
            .query_row("PRAGMA journal_mode", [], |r| r.get(0))
            .unwrap();
        assert_eq!(mode, "wal");
    }

    #[test]
    fn dead_owners_are_interrupted() {
        let me = process_identity();
        assert!(owner_alive(&me));
        if Path::new("/proc/self/stat").exists() {
            let pid = std::process::id();
            assert!(!owner_alive(&format!("{pid}:1")), "another start time");
            assert!(!owner_alive("4194304:5"), "no such pid");
        }
        let record = RunRecord {
            id: "r".into(),
            suite_name: "s".into(),
            suite_text: String::new(),
            suite_sha256: String::new(),
            suite_dir: PathBuf::new(),
            inputs_sha256: String::new(),
            state: RunState::Running,
            error: None,
            total: 1,
            models: vec![],
            owner: None,
            created: 0,
            updated: 0,
            finished: None,
        };
        assert!(record.is_interrupted());
    }
}
