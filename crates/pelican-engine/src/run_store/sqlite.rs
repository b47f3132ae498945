//! The embedded default run store: `DATA_DIR/runs.sqlite` (SQLite in WAL mode, bundled by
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

use rusqlite::{Connection, OptionalExtension, params};

use super::{NewRun, RunRecord, RunState, RunStore, StoreError, StoredResult, unix_now};
use crate::model_version::ModelVersion;

/// File name of the database inside the data folder.
pub const DATABASE_FILE: &str = "runs.sqlite";
/// The schema's migrations, in order: migration i brings `PRAGMA user_version` from i to
/// i + 1. A new column or table is a new entry; an entry is never edited once released.
const MIGRATIONS: &[&str] = &[SCHEMA_V1];
/// Schema version this pelican writes (`PRAGMA user_version`).
pub const SCHEMA_VERSION: i64 = MIGRATIONS.len() as i64;

const SCHEMA_V1: &str = "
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

/// The run store of one data folder. Cheap to share behind an `Arc`; calls are short and
/// blocking (call them from `spawn_blocking` in async code).
#[derive(Debug)]
pub struct SqliteStore {
    path: PathBuf,
    connection: Mutex<Connection>,
}

impl SqliteStore {
    /// Opens (creating when missing, migrating when older) `data_dir/runs.sqlite`.
    pub fn open(data_dir: &Path) -> Result<Self, StoreError> {
        let path = data_dir.join(DATABASE_FILE);
        let open_error = |reason: String| StoreError::Open {
            location: path.display().to_string(),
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
            return Err(StoreError::SchemaVersion {
                location: path.display().to_string(),
                found: version,
                supported: SCHEMA_VERSION,
            });
        }
        for (from, migration) in MIGRATIONS.iter().enumerate().skip(version.max(0) as usize) {
            // One transaction per step: a crash mid-migration leaves the previous version.
            connection
                .execute_batch(&format!(
                    "BEGIN IMMEDIATE; {migration}; PRAGMA user_version = {}; COMMIT;",
                    from + 1
                ))
                .map_err(|e| {
                    open_error(format!("migration to schema version {}: {e}", from + 1))
                })?;
        }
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
}

impl RunStore for SqliteStore {
    fn location(&self) -> String {
        self.path.display().to_string()
    }

    /// Creates a run in state `pending`.
    fn create_run(&self, run: &NewRun<'_>) -> Result<(), StoreError> {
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
    fn run(&self, id: &str) -> Result<Option<RunRecord>, StoreError> {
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

    /// Ids of every stored run, newest first.
    fn run_ids(&self) -> Result<Vec<String>, StoreError> {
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
    fn mark_running(
        &self,
        id: &str,
        owner: &str,
        models: &[ModelVersion],
    ) -> Result<(), StoreError> {
        let models = serde_json::to_string(models).map_err(|e| StoreError::Corrupt {
            run: id.to_string(),
            reason: e.to_string(),
        })?;
        let changed = self.connection().execute(
            "UPDATE runs SET state = 'running', error = NULL, owner = ?2, models = ?3,
                 updated = ?4, finished = NULL
             WHERE id = ?1",
            params![id, owner, models, unix_now()],
        )?;
        if changed == 0 {
            return Err(StoreError::NotFound(id.to_string()));
        }
        Ok(())
    }

    /// Records a terminal state (and the error of a failed run).
    fn finish(&self, id: &str, state: RunState, error: Option<&str>) -> Result<(), StoreError> {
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
    fn insert_result(&self, run_id: &str, result: &StoredResult) -> Result<bool, StoreError> {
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
    fn results(&self, run_id: &str) -> Result<Vec<StoredResult>, StoreError> {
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
    fn result_count(&self, run_id: &str) -> Result<u64, StoreError> {
        let count: i64 = self.connection().query_row(
            "SELECT COUNT(*) FROM results WHERE run_id = ?1",
            params![run_id],
            |row| row.get(0),
        )?;
        Ok(count.max(0) as u64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::run_store::{owner_alive, process_identity};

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

    // The store's contract (round trips, unique runs, first result kept) is checked against
    // both stores by tests/tests/run_store.rs; here what only SQLite has.

    #[test]
    fn store_survives_reopening_in_wal_mode() {
        let dir = tempfile::tempdir().unwrap();
        {
            let store = SqliteStore::open(dir.path()).unwrap();
            store.create_run(&new_run("r1", &[])).unwrap();
            store.insert_result("r1", &result("b", 3, 0.7)).unwrap();
        }
        let store = SqliteStore::open(dir.path()).unwrap();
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

    #[test]
    fn a_newer_schema_is_refused_with_both_versions() {
        let dir = tempfile::tempdir().unwrap();
        drop(SqliteStore::open(dir.path()).unwrap());
        let connection = Connection::open(dir.path().join(DATABASE_FILE)).unwrap();
        connection
            .execute_batch(&format!("PRAGMA user_version = {}", SCHEMA_VERSION + 7))
            .unwrap();
        drop(connection);
        let error = SqliteStore::open(dir.path()).unwrap_err();
        assert!(
            matches!(error, StoreError::SchemaVersion { found, supported, .. }
                if found == SCHEMA_VERSION + 7 && supported == SCHEMA_VERSION),
            "{error}"
        );
        assert!(error.to_string().contains("schema version"), "{error}");
    }
}
