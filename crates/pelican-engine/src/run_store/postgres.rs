//! The shared run store: a PostgreSQL database (`--store postgres://...`) that coordinators
//! (`pelican serve`) and workers (`pelican worker`) on several machines use together
//! (docs/ARCHITECTURE.md, "Runs at scale").
//!
//! ```text
//! pelican_schema (version)                      one row: the schema version
//! runs    (id PK, ..., models JSON, models_sha256, state, owner = 'queue', finalized_by)
//! items   (run_id, policy, condition, state pending|claimed|done, attempt, worker,
//!          lease_until, heartbeat, PRIMARY KEY (run_id, policy, condition))
//! results (run_id, policy, condition, ... the SQLite columns ..., attempt, worker,
//!          PRIMARY KEY (run_id, policy, condition))
//! ```
//!
//! The work-queue protocol, each step one statement or one transaction:
//!
//! - **enqueue**: a run and all its items are inserted in one transaction, so a run is never
//!   visible with part of its items.
//! - **claim**: `SELECT ... FOR UPDATE SKIP LOCKED` picks items that are pending or whose lease
//!   expired, of running runs whose models hash to the worker's; the update raises `attempt`
//!   and sets `lease_until = now() + lease` by the database's clock (no clock skew between
//!   machines). Concurrent claimers skip each other's rows instead of waiting.
//! - **heartbeat**: extends the lease while `attempt` is still the claimer's; false once
//!   another worker has taken the item over (or the run was cancelled), and the claimer drops
//!   the work.
//! - **complete**: one transaction marks the item done *only if* it is still claimed at the
//!   claimer's attempt (the fence) and inserts the result `ON CONFLICT DO NOTHING`. A worker
//!   paused past its lease whose item was re-claimed finds the fence closed and writes nothing,
//!   so an item is scored exactly once.
//! - **finalise**: the run becomes `succeeded` by a conditional update (state still running, no
//!   item not done); exactly one caller sees the row change and records itself in
//!   `finalized_by`.
//!
//! One connection per process behind a mutex: the store's statements are short (milliseconds)
//! next to an item (seconds), so they do not queue behind each other in practice; a closed
//! connection (the server restarted) is reopened on the next call.

use std::sync::{Mutex, MutexGuard};
use std::time::Duration;

use postgres::{Client, NoTls, Row};

use super::{
    NewRun, QUEUE_OWNER, RunRecord, RunState, RunStore, StoreError, StoredResult, models_sha256,
    unix_now,
};
use crate::model_version::ModelVersion;

/// The schema's migrations, in order: migration i brings the version from i to i + 1. Never
/// edited once released; a change is a new entry.
const MIGRATIONS: &[&str] = &[SCHEMA_V1];
/// Schema version this pelican writes.
pub const SCHEMA_VERSION: i64 = MIGRATIONS.len() as i64;
/// Key of the advisory lock that serialises migrations of concurrent processes.
const MIGRATION_LOCK: i64 = 0x7065_6c69_6361_6e31; // "pelican1"

const SCHEMA_V1: &str = "
CREATE TABLE runs (
    id            TEXT PRIMARY KEY,
    suite_name    TEXT NOT NULL,
    suite_text    TEXT NOT NULL,
    suite_sha256  TEXT NOT NULL,
    suite_dir     TEXT NOT NULL,
    inputs_sha256 TEXT NOT NULL,
    state         TEXT NOT NULL
                  CHECK (state IN ('pending', 'running', 'succeeded', 'failed', 'cancelled')),
    error         TEXT,
    total         BIGINT NOT NULL,
    models        TEXT NOT NULL,
    models_sha256 TEXT NOT NULL,
    owner         TEXT,
    created       BIGINT NOT NULL,
    updated       BIGINT NOT NULL,
    finished      BIGINT,
    finalized_by  TEXT
);
CREATE TABLE items (
    run_id      TEXT NOT NULL REFERENCES runs(id) ON DELETE CASCADE,
    policy      TEXT NOT NULL,
    condition   BIGINT NOT NULL,
    state       TEXT NOT NULL DEFAULT 'pending' CHECK (state IN ('pending', 'claimed', 'done')),
    attempt     INTEGER NOT NULL DEFAULT 0,
    worker      TEXT,
    lease_until TIMESTAMPTZ,
    heartbeat   TIMESTAMPTZ,
    PRIMARY KEY (run_id, policy, condition)
);
CREATE INDEX items_open ON items (run_id) WHERE state <> 'done';
CREATE TABLE results (
    run_id            TEXT NOT NULL REFERENCES runs(id) ON DELETE CASCADE,
    policy            TEXT NOT NULL,
    condition         BIGINT NOT NULL,
    task              TEXT NOT NULL,
    seed              BIGINT NOT NULL,
    q                 DOUBLE PRECISION NOT NULL,
    p                 DOUBLE PRECISION NOT NULL,
    a                 DOUBLE PRECISION NOT NULL,
    u                 DOUBLE PRECISION NOT NULL,
    success           BOOLEAN NOT NULL,
    reference_success BOOLEAN NOT NULL,
    lambda            DOUBLE PRECISION NOT NULL,
    tau_succ          DOUBLE PRECISION NOT NULL,
    elapsed_ms        DOUBLE PRECISION NOT NULL,
    created           BIGINT NOT NULL,
    attempt           INTEGER NOT NULL,
    worker            TEXT,
    PRIMARY KEY (run_id, policy, condition)
);
";

/// One claimed item: what a worker must present to heartbeat, complete or release it.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct Claim {
    pub run_id: String,
    pub policy: String,
    pub condition: u64,
    /// The claim's attempt number: the fence of its writes.
    pub attempt: i32,
    pub worker: String,
}

/// What [`PostgresStore::complete`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Completion {
    /// The result is stored and the item done.
    Stored,
    /// The claim was no longer the item's (its lease expired and another worker took it, or the
    /// item is done): nothing was written.
    Fenced,
}

/// One item as stored (for inspection and tests).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ItemRow {
    pub policy: String,
    pub condition: u64,
    /// `pending`, `claimed` or `done`.
    pub state: String,
    pub attempt: i32,
    pub worker: Option<String>,
}

/// The locked connection (present: [`PostgresStore::client`] makes sure).
struct ClientGuard<'a>(MutexGuard<'a, Option<Client>>);

impl std::ops::Deref for ClientGuard<'_> {
    type Target = Client;
    fn deref(&self) -> &Client {
        self.0.as_ref().expect("connected by PostgresStore::client")
    }
}

impl std::ops::DerefMut for ClientGuard<'_> {
    fn deref_mut(&mut self) -> &mut Client {
        self.0.as_mut().expect("connected by PostgresStore::client")
    }
}

/// Who wrote a stored result (for inspection and tests).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ResultAttempt {
    pub policy: String,
    pub condition: u64,
    pub attempt: i32,
    pub worker: Option<String>,
}

/// The PostgreSQL run store and work queue.
pub struct PostgresStore {
    url: String,
    /// Always `Some` until drop (see the `Drop` impl).
    client: Mutex<Option<Client>>,
}

impl Drop for PostgresStore {
    /// The blocking client closes its connection on a runtime of its own, which panics on a
    /// thread that drives async tasks; a store dropped there (a server shutting down) hands its
    /// client to a plain thread to close.
    fn drop(&mut self) {
        let client = self
            .client
            .get_mut()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .take();
        if let Some(client) = client {
            if tokio::runtime::Handle::try_current().is_ok() {
                let _ = std::thread::Builder::new()
                    .name("pelican-pg-close".into())
                    .spawn(move || drop(client));
            } else {
                drop(client);
            }
        }
    }
}

impl std::fmt::Debug for PostgresStore {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PostgresStore")
            .field("url", &redact(&self.url))
            .finish_non_exhaustive()
    }
}

/// `url` without its password, for messages and logs.
pub fn redact(url: &str) -> String {
    let Some((scheme, rest)) = url.split_once("://") else {
        return url.to_string();
    };
    match rest.split_once('@') {
        Some((user_info, host)) => {
            let user = user_info.split(':').next().unwrap_or_default();
            let hidden = if user_info.contains(':') { ":***" } else { "" };
            format!("{scheme}://{user}{hidden}@{host}")
        }
        None => url.to_string(),
    }
}

/// A PostgreSQL error with the server's message, detail and hint when it sent them (the
/// driver's own `Display` says only "db error").
fn pg_error(error: postgres::Error) -> StoreError {
    StoreError::Postgres(describe(&error))
}

fn describe(error: &postgres::Error) -> String {
    match error.as_db_error() {
        Some(db) => {
            let mut text = format!("{}: {}", db.severity(), db.message());
            if let Some(detail) = db.detail() {
                text.push_str(&format!(" ({detail})"));
            }
            text
        }
        None => {
            let mut text = error.to_string();
            let mut source = std::error::Error::source(error);
            while let Some(cause) = source {
                text.push_str(&format!(": {cause}"));
                source = cause.source();
            }
            text
        }
    }
}

impl From<postgres::Error> for StoreError {
    fn from(error: postgres::Error) -> Self {
        pg_error(error)
    }
}

impl PostgresStore {
    /// Connects to `url` and brings the schema to [`SCHEMA_VERSION`] (under an advisory lock,
    /// so processes starting together migrate once). A database whose schema is newer than
    /// this pelican's is refused with [`StoreError::SchemaVersion`].
    pub fn connect(url: &str) -> Result<Self, StoreError> {
        let mut client = open_client(url)?;
        migrate(&mut client, url)?;
        Ok(Self {
            url: url.to_string(),
            client: Mutex::new(Some(client)),
        })
    }

    /// The connection, reopened first when the server closed it.
    fn client(&self) -> Result<ClientGuard<'_>, StoreError> {
        let mut guard = self
            .client
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        if guard.as_ref().is_none_or(Client::is_closed) {
            *guard = Some(open_client(&self.url)?);
        }
        Ok(ClientGuard(guard))
    }

    /// The schema version stored in the database.
    pub fn schema_version(&self) -> Result<i64, StoreError> {
        let row = self
            .client()?
            .query_one("SELECT version FROM pelican_schema", &[])?;
        Ok(i64::from(row.get::<_, i32>(0)))
    }

    /// Creates `run` in state `running` (owner [`QUEUE_OWNER`]) together with its work items,
    /// in one transaction.
    pub fn enqueue_run(&self, run: &NewRun<'_>, items: &[(String, u64)]) -> Result<(), StoreError> {
        let mut client = self.client()?;
        let mut tx = client.transaction()?;
        insert_run(&mut tx, run, RunState::Running, Some(QUEUE_OWNER))?;
        let statement = tx.prepare(
            "INSERT INTO items (run_id, policy, condition) VALUES ($1, $2, $3)
             ON CONFLICT DO NOTHING",
        )?;
        for (policy, condition) in items {
            tx.execute(&statement, &[&run.id, policy, &(*condition as i64)])?;
        }
        tx.commit()?;
        Ok(())
    }

    /// Claims up to `max` items for `worker`: pending ones, and claimed ones whose lease
    /// expired (their worker died or stalled), of running runs whose models hash to
    /// `models_sha256`. Oldest run first, then condition order.
    pub fn claim(
        &self,
        worker: &str,
        models_sha256: &str,
        max: usize,
        lease: Duration,
    ) -> Result<Vec<Claim>, StoreError> {
        if max == 0 {
            return Ok(Vec::new());
        }
        let rows = self.client()?.query(
            "WITH picked AS (
                 SELECT i.run_id, i.policy, i.condition
                 FROM items i JOIN runs r ON r.id = i.run_id
                 WHERE r.state = 'running' AND r.models_sha256 = $1
                   AND (i.state = 'pending' OR (i.state = 'claimed' AND i.lease_until < now()))
                 ORDER BY r.created, i.run_id, i.condition, i.policy
                 LIMIT $2
                 FOR UPDATE OF i SKIP LOCKED)
             UPDATE items i
             SET state = 'claimed', attempt = i.attempt + 1, worker = $3,
                 lease_until = now() + make_interval(secs => $4), heartbeat = now()
             FROM picked p
             WHERE i.run_id = p.run_id AND i.policy = p.policy AND i.condition = p.condition
             RETURNING i.run_id, i.policy, i.condition, i.attempt",
            &[&models_sha256, &(max as i64), &worker, &lease.as_secs_f64()],
        )?;
        Ok(rows
            .iter()
            .map(|row| Claim {
                run_id: row.get(0),
                policy: row.get(1),
                condition: row.get::<_, i64>(2).max(0) as u64,
                attempt: row.get(3),
                worker: worker.to_string(),
            })
            .collect())
    }

    /// Extends the claim's lease. False when the claim is no longer the item's (another worker
    /// re-claimed it after the lease expired, or it is done) or its run stopped running: the
    /// claimer must drop the work.
    pub fn heartbeat(&self, claim: &Claim, lease: Duration) -> Result<bool, StoreError> {
        let changed = self.client()?.execute(
            "UPDATE items i SET lease_until = now() + make_interval(secs => $5), heartbeat = now()
             FROM runs r
             WHERE r.id = i.run_id AND r.state = 'running'
               AND i.run_id = $1 AND i.policy = $2 AND i.condition = $3
               AND i.attempt = $4 AND i.state = 'claimed'",
            &[
                &claim.run_id,
                &claim.policy,
                &(claim.condition as i64),
                &claim.attempt,
                &lease.as_secs_f64(),
            ],
        )?;
        Ok(changed == 1)
    }

    /// Stores the claim's result and marks its item done, in one transaction fenced by the
    /// attempt number (see the module doc).
    pub fn complete(&self, claim: &Claim, result: &StoredResult) -> Result<Completion, StoreError> {
        let mut client = self.client()?;
        let mut tx = client.transaction()?;
        let fenced_in = tx.execute(
            "UPDATE items SET state = 'done', lease_until = NULL
             WHERE run_id = $1 AND policy = $2 AND condition = $3
               AND attempt = $4 AND state = 'claimed'",
            &[
                &claim.run_id,
                &claim.policy,
                &(claim.condition as i64),
                &claim.attempt,
            ],
        )?;
        if fenced_in != 1 {
            tx.rollback()?;
            return Ok(Completion::Fenced);
        }
        insert_result_row(&mut tx, &claim.run_id, result, claim.attempt, &claim.worker)?;
        tx.commit()?;
        Ok(Completion::Stored)
    }

    /// Gives a claim back (a draining worker's unfinished item): the item is pending again at
    /// once, without waiting for its lease. False if the claim was no longer the item's.
    pub fn release(&self, claim: &Claim) -> Result<bool, StoreError> {
        let changed = self.client()?.execute(
            "UPDATE items SET state = 'pending', worker = NULL, lease_until = NULL
             WHERE run_id = $1 AND policy = $2 AND condition = $3
               AND attempt = $4 AND state = 'claimed'",
            &[
                &claim.run_id,
                &claim.policy,
                &(claim.condition as i64),
                &claim.attempt,
            ],
        )?;
        Ok(changed == 1)
    }

    /// Fails a running run with `error` (an item failed in a way a retry would not fix). False
    /// when the run was not running any more.
    pub fn fail_run(&self, run_id: &str, error: &str) -> Result<bool, StoreError> {
        let now = unix_now();
        let changed = self.client()?.execute(
            "UPDATE runs SET state = 'failed', error = $2, updated = $3, finished = $3
             WHERE id = $1 AND state = 'running'",
            &[&run_id, &error, &now],
        )?;
        Ok(changed == 1)
    }

    /// Cancels a pending or running run (workers stop claiming its items; a claimer's next
    /// heartbeat fails). False when it had already ended.
    pub fn cancel_run(&self, run_id: &str) -> Result<bool, StoreError> {
        let now = unix_now();
        let changed = self.client()?.execute(
            "UPDATE runs SET state = 'cancelled', updated = $2, finished = $2
             WHERE id = $1 AND state IN ('pending', 'running')",
            &[&run_id, &now],
        )?;
        Ok(changed == 1)
    }

    /// Puts a stopped run (failed, cancelled) back on the queue: state running, its unfinished
    /// items pending again. Its stored results stay.
    pub fn reopen_run(&self, run_id: &str) -> Result<(), StoreError> {
        let now = unix_now();
        let mut client = self.client()?;
        let mut tx = client.transaction()?;
        let changed = tx.execute(
            "UPDATE runs SET state = 'running', error = NULL, owner = $2, updated = $3,
                 finished = NULL
             WHERE id = $1",
            &[&run_id, &QUEUE_OWNER, &now],
        )?;
        if changed == 0 {
            return Err(StoreError::NotFound(run_id.to_string()));
        }
        tx.execute(
            "UPDATE items SET state = 'pending', worker = NULL, lease_until = NULL
             WHERE run_id = $1 AND state = 'claimed'",
            &[&run_id],
        )?;
        tx.commit()?;
        Ok(())
    }

    /// Marks the run succeeded if it is running and every item is done. Exactly one caller of
    /// all processes gets true for a run (the conditional update changes the row once); `by`
    /// is recorded as the finaliser.
    pub fn try_finalize(&self, run_id: &str, by: &str) -> Result<bool, StoreError> {
        let now = unix_now();
        let changed = self.client()?.execute(
            "UPDATE runs SET state = 'succeeded', error = NULL, updated = $2, finished = $2,
                 finalized_by = $3
             WHERE id = $1 AND state = 'running'
               AND NOT EXISTS (SELECT 1 FROM items WHERE run_id = $1 AND state <> 'done')",
            &[&run_id, &now, &by],
        )?;
        Ok(changed == 1)
    }

    /// Who finalised the run, once it was.
    pub fn finalized_by(&self, run_id: &str) -> Result<Option<String>, StoreError> {
        let row = self
            .client()?
            .query_opt("SELECT finalized_by FROM runs WHERE id = $1", &[&run_id])?;
        Ok(row.and_then(|r| r.get(0)))
    }

    /// Running runs with unfinished items whose models are not `models_sha256`, with their
    /// models: what a worker with other models must not score.
    pub fn runs_with_other_models(
        &self,
        models_sha256: &str,
    ) -> Result<Vec<(String, Vec<ModelVersion>)>, StoreError> {
        let rows = self.client()?.query(
            "SELECT r.id, r.models FROM runs r
             WHERE r.state = 'running' AND r.models_sha256 <> $1
               AND EXISTS (SELECT 1 FROM items i WHERE i.run_id = r.id AND i.state <> 'done')
             ORDER BY r.created, r.id",
            &[&models_sha256],
        )?;
        rows.iter()
            .map(|row| {
                let id: String = row.get(0);
                let models: String = row.get(1);
                let models = serde_json::from_str(&models).map_err(|e| StoreError::Corrupt {
                    run: id.clone(),
                    reason: format!("models: {e}"),
                })?;
                Ok((id, models))
            })
            .collect()
    }

    /// Every item of a run, in (policy, condition) order.
    pub fn items(&self, run_id: &str) -> Result<Vec<ItemRow>, StoreError> {
        let rows = self.client()?.query(
            "SELECT policy, condition, state, attempt, worker FROM items WHERE run_id = $1
             ORDER BY policy COLLATE \"C\", condition",
            &[&run_id],
        )?;
        Ok(rows
            .iter()
            .map(|row| ItemRow {
                policy: row.get(0),
                condition: row.get::<_, i64>(1).max(0) as u64,
                state: row.get(2),
                attempt: row.get(3),
                worker: row.get(4),
            })
            .collect())
    }

    /// The attempt and worker each stored result was written by, in (policy, condition) order.
    pub fn result_attempts(&self, run_id: &str) -> Result<Vec<ResultAttempt>, StoreError> {
        let rows = self.client()?.query(
            "SELECT policy, condition, attempt, worker FROM results WHERE run_id = $1
             ORDER BY policy COLLATE \"C\", condition",
            &[&run_id],
        )?;
        Ok(rows
            .iter()
            .map(|row| ResultAttempt {
                policy: row.get(0),
                condition: row.get::<_, i64>(1).max(0) as u64,
                attempt: row.get(2),
                worker: row.get(3),
            })
            .collect())
    }
}

fn open_client(url: &str) -> Result<Client, StoreError> {
    let mut config: postgres::Config =
        url.parse().map_err(|e: postgres::Error| StoreError::Open {
            location: redact(url),
            reason: format!("not a PostgreSQL connection string: {}", describe(&e)),
        })?;
    if config.get_connect_timeout().is_none() {
        config.connect_timeout(Duration::from_secs(10));
    }
    config
        .application_name("pelican")
        .connect(NoTls)
        .map_err(|e| StoreError::Open {
            location: redact(url),
            reason: describe(&e),
        })
}

/// Brings the schema to [`SCHEMA_VERSION`], one transaction per migration step, under an
/// advisory lock.
fn migrate(client: &mut Client, url: &str) -> Result<(), StoreError> {
    let mut tx = client.transaction()?;
    tx.execute("SELECT pg_advisory_xact_lock($1)", &[&MIGRATION_LOCK])?;
    tx.batch_execute("CREATE TABLE IF NOT EXISTS pelican_schema (version INTEGER NOT NULL)")?;
    let found = match tx.query_opt("SELECT version FROM pelican_schema", &[])? {
        Some(row) => i64::from(row.get::<_, i32>(0)),
        None => {
            tx.execute("INSERT INTO pelican_schema (version) VALUES (0)", &[])?;
            0
        }
    };
    if found > SCHEMA_VERSION {
        return Err(StoreError::SchemaVersion {
            location: redact(url),
            found,
            supported: SCHEMA_VERSION,
        });
    }
    for (from, migration) in MIGRATIONS.iter().enumerate().skip(found.max(0) as usize) {
        tx.batch_execute(migration).map_err(|e| StoreError::Open {
            location: redact(url),
            reason: format!("migration to schema version {}: {}", from + 1, describe(&e)),
        })?;
        tx.execute(
            "UPDATE pelican_schema SET version = $1",
            &[&((from + 1) as i32)],
        )?;
    }
    tx.commit()?;
    Ok(())
}

/// Inserts `run` in `state` with `owner`; [`StoreError::Exists`] if its id is taken.
fn insert_run(
    client: &mut impl postgres::GenericClient,
    run: &NewRun<'_>,
    state: RunState,
    owner: Option<&str>,
) -> Result<(), StoreError> {
    let models = serde_json::to_string(run.models).map_err(|e| StoreError::Corrupt {
        run: run.id.to_string(),
        reason: e.to_string(),
    })?;
    let now = unix_now();
    let inserted = client.execute(
        "INSERT INTO runs (id, suite_name, suite_text, suite_sha256, suite_dir, inputs_sha256,
             state, error, total, models, models_sha256, owner, created, updated, finished)
         VALUES ($1, $2, $3, $4, $5, $6, $7, NULL, $8, $9, $10, $11, $12, $12, NULL)
         ON CONFLICT (id) DO NOTHING",
        &[
            &run.id,
            &run.suite_name,
            &run.suite_text,
            &run.suite_sha256,
            &run.suite_dir.to_string_lossy().as_ref(),
            &run.inputs_sha256,
            &state.as_str(),
            &(run.total as i64),
            &models,
            &models_sha256(run.models),
            &owner,
            &now,
        ],
    )?;
    if inserted == 0 {
        return Err(StoreError::Exists(run.id.to_string()));
    }
    Ok(())
}

fn insert_result_row(
    tx: &mut postgres::Transaction<'_>,
    run_id: &str,
    result: &StoredResult,
    attempt: i32,
    worker: &str,
) -> Result<u64, StoreError> {
    let now = unix_now();
    let inserted = tx.execute(
        "INSERT INTO results (run_id, policy, condition, task, seed, q, p, a, u, success,
             reference_success, lambda, tau_succ, elapsed_ms, created, attempt, worker)
         VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11, $12, $13, $14, $15, $16, $17)
         ON CONFLICT (run_id, policy, condition) DO NOTHING",
        &[
            &run_id,
            &result.policy,
            &(result.condition as i64),
            &result.task,
            &result.seed,
            &result.q,
            &result.p,
            &result.a,
            &result.u,
            &result.success,
            &result.reference_success,
            &result.lambda,
            &result.tau_succ,
            &result.elapsed_ms,
            &now,
            &attempt,
            &worker,
        ],
    )?;
    tx.execute(
        "UPDATE runs SET updated = $2 WHERE id = $1",
        &[&run_id, &now],
    )?;
    Ok(inserted)
}

fn record_of(row: &Row) -> Result<RunRecord, StoreError> {
    let id: String = row.get(0);
    let corrupt = |reason: String| StoreError::Corrupt {
        run: id.clone(),
        reason,
    };
    let state: String = row.get(5);
    let state = RunState::parse(&state).ok_or_else(|| corrupt(format!("state `{state}`")))?;
    let models: String = row.get(8);
    let models: Vec<ModelVersion> =
        serde_json::from_str(&models).map_err(|e| corrupt(format!("models: {e}")))?;
    let suite_dir: String = row.get(4);
    Ok(RunRecord {
        suite_name: row.get(1),
        suite_text: row.get(2),
        suite_sha256: row.get(3),
        suite_dir: suite_dir.into(),
        state,
        error: row.get(6),
        total: row.get::<_, i64>(7).max(0) as u64,
        models,
        owner: row.get(9),
        created: row.get(10),
        updated: row.get(11),
        finished: row.get(12),
        inputs_sha256: row.get(13),
        id,
    })
}

fn result_of(row: &Row) -> StoredResult {
    StoredResult {
        policy: row.get(0),
        condition: row.get::<_, i64>(1).max(0) as u64,
        task: row.get(2),
        seed: row.get(3),
        q: row.get(4),
        p: row.get(5),
        a: row.get(6),
        u: row.get(7),
        success: row.get(8),
        reference_success: row.get(9),
        lambda: row.get(10),
        tau_succ: row.get(11),
        elapsed_ms: row.get(12),
    }
}

impl RunStore for PostgresStore {
    fn location(&self) -> String {
        redact(&self.url)
    }

    fn create_run(&self, run: &NewRun<'_>) -> Result<(), StoreError> {
        insert_run(&mut *self.client()?, run, RunState::Pending, None)
    }

    fn run(&self, id: &str) -> Result<Option<RunRecord>, StoreError> {
        let row = self.client()?.query_opt(
            "SELECT id, suite_name, suite_text, suite_sha256, suite_dir, state, error, total,
                    models, owner, created, updated, finished, inputs_sha256
             FROM runs WHERE id = $1",
            &[&id],
        )?;
        row.as_ref().map(record_of).transpose()
    }

    fn run_ids(&self) -> Result<Vec<String>, StoreError> {
        let rows = self
            .client()?
            .query("SELECT id FROM runs ORDER BY created DESC, id DESC", &[])?;
        Ok(rows.iter().map(|row| row.get(0)).collect())
    }

    fn mark_running(
        &self,
        id: &str,
        owner: &str,
        models: &[ModelVersion],
    ) -> Result<(), StoreError> {
        let json = serde_json::to_string(models).map_err(|e| StoreError::Corrupt {
            run: id.to_string(),
            reason: e.to_string(),
        })?;
        let changed = self.client()?.execute(
            "UPDATE runs SET state = 'running', error = NULL, owner = $2, models = $3,
                 models_sha256 = $4, updated = $5, finished = NULL
             WHERE id = $1",
            &[&id, &owner, &json, &models_sha256(models), &unix_now()],
        )?;
        if changed == 0 {
            return Err(StoreError::NotFound(id.to_string()));
        }
        Ok(())
    }

    fn finish(&self, id: &str, state: RunState, error: Option<&str>) -> Result<(), StoreError> {
        let now = unix_now();
        let changed = self.client()?.execute(
            "UPDATE runs SET state = $2, error = $3, owner = NULL, updated = $4, finished = $4
             WHERE id = $1",
            &[&id, &state.as_str(), &error, &now],
        )?;
        if changed == 0 {
            return Err(StoreError::NotFound(id.to_string()));
        }
        Ok(())
    }

    fn insert_result(&self, run_id: &str, result: &StoredResult) -> Result<bool, StoreError> {
        let mut client = self.client()?;
        let mut tx = client.transaction()?;
        let inserted = insert_result_row(&mut tx, run_id, result, 0, QUEUE_OWNER)?;
        tx.execute(
            "UPDATE items SET state = 'done', lease_until = NULL
             WHERE run_id = $1 AND policy = $2 AND condition = $3",
            &[&run_id, &result.policy, &(result.condition as i64)],
        )?;
        tx.commit()?;
        Ok(inserted == 1)
    }

    fn results(&self, run_id: &str) -> Result<Vec<StoredResult>, StoreError> {
        let rows = self.client()?.query(
            "SELECT policy, condition, task, seed, q, p, a, u, success, reference_success,
                    lambda, tau_succ, elapsed_ms
             FROM results WHERE run_id = $1 ORDER BY policy COLLATE \"C\", condition",
            &[&run_id],
        )?;
        Ok(rows.iter().map(result_of).collect())
    }

    fn result_count(&self, run_id: &str) -> Result<u64, StoreError> {
        let row = self
            .client()?
            .query_one("SELECT COUNT(*) FROM results WHERE run_id = $1", &[&run_id])?;
        Ok(row.get::<_, i64>(0).max(0) as u64)
    }
}

#[cfg(test)]
mod tests {
    use super::redact;

    #[test]
    fn passwords_never_reach_messages() {
        assert_eq!(
            redact("postgres://pelican:s3cret@db.internal:5432/runs"),
            "postgres://pelican:***@db.internal:5432/runs"
        );
        assert_eq!(
            redact("postgres://pelican@db:5432/runs"),
            "postgres://pelican@db:5432/runs"
        );
        assert_eq!(redact("postgresql://db/runs"), "postgresql://db/runs");
    }
}
