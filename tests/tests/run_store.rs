//! The run store's contract, checked against both implementations (docs/ARCHITECTURE.md, "Runs
//! at scale"): the same conformance cases on SQLite and on a private PostgreSQL server, then the
//! PostgreSQL work queue (claims under SKIP LOCKED, lease expiry and take-over, the attempt
//! fence, release, exactly-once finalisation, cancellation, the models filter) and the refusals
//! of bad configuration (unreachable server, newer schema).
//!
//! PostgreSQL cases skip where PostgreSQL is not installed unless `PELICAN_REQUIRE_POSTGRES=1`
//! (CI), see `pelican_tests::private_postgres`.

use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

use pelican_engine::model_version::ModelVersion;
use pelican_engine::run_store::postgres::Completion;
use pelican_engine::run_store::{
    NewRun, PostgresStore, QUEUE_OWNER, RunState, RunStore, SqliteStore, StoreError, StoreLocation,
    StoredResult, models_sha256, process_identity,
};
use pelican_tests::private_postgres::PrivatePostgres;

fn models(tag: &str) -> Vec<ModelVersion> {
    vec![
        ModelVersion {
            component: "world_model".into(),
            name: "wm".into(),
            sha256: format!("{tag}1"),
        },
        ModelVersion {
            component: "evaluator".into(),
            name: "ev".into(),
            sha256: format!("{tag}2"),
        },
    ]
}

fn new_run<'a>(id: &'a str, models: &'a [ModelVersion], total: u64) -> NewRun<'a> {
    NewRun {
        id,
        suite_name: "demo",
        suite_text: "name = \"demo\"",
        suite_sha256: "ab",
        suite_dir: Path::new("/suites"),
        inputs_sha256: "ef",
        total,
        models,
    }
}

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
        elapsed_ms: 12.25,
    }
}

/// The cases every store must pass.
fn conformance(store: &dyn RunStore) {
    let m = models("a");
    store.create_run(&new_run("r1", &m, 4)).unwrap();
    assert!(matches!(
        store.create_run(&new_run("r1", &m, 4)),
        Err(StoreError::Exists(_))
    ));
    let run = store.get_run("r1").unwrap();
    assert_eq!(run.state, RunState::Pending);
    assert_eq!(run.models, m);
    assert_eq!(run.total, 4);
    assert_eq!(run.suite_dir, Path::new("/suites"));
    assert_eq!(run.inputs_sha256, "ef");
    store.mark_running("r1", &process_identity(), &m).unwrap();
    let run = store.get_run("r1").unwrap();
    assert_eq!(run.state, RunState::Running);
    assert_eq!(run.owner.as_deref(), Some(process_identity().as_str()));

    // Results: the first write of an item is kept, bit for bit.
    assert!(store.insert_result("r1", &result("b", 1, 0.125)).unwrap());
    assert!(store.insert_result("r1", &result("a", 0, 0.9)).unwrap());
    assert!(
        store
            .insert_result("r1", &result("B", 0, 0.1 + 0.2))
            .unwrap()
    );
    assert!(!store.insert_result("r1", &result("a", 0, 0.2)).unwrap());
    let rows = store.results("r1").unwrap();
    // Byte order of policy names, then condition (uppercase before lowercase).
    assert_eq!(
        rows,
        vec![
            result("B", 0, 0.1 + 0.2),
            result("a", 0, 0.9),
            result("b", 1, 0.125)
        ]
    );
    assert_eq!(store.result_count("r1").unwrap(), 3);
    assert!(store.insert_result("nope", &result("a", 0, 0.9)).is_err());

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
    assert!(matches!(
        store.finish("nope", RunState::Cancelled, None),
        Err(StoreError::NotFound(_))
    ));
    store.create_run(&new_run("r2", &m, 1)).unwrap();
    let ids = store.run_ids().unwrap();
    assert_eq!(ids.len(), 2);
    assert!(ids.contains(&"r1".to_string()) && ids.contains(&"r2".to_string()));
}

#[test]
fn sqlite_store_conforms() {
    let dir = tempfile::tempdir().unwrap();
    conformance(&SqliteStore::open(dir.path()).unwrap());
}

#[test]
fn postgres_store_conforms_and_migrates_once() {
    let Some(pg) = PrivatePostgres::start() else {
        return;
    };
    let url = pg.create_database("conformance");
    let store = PostgresStore::connect(&url).unwrap();
    assert_eq!(
        store.schema_version().unwrap(),
        pelican_engine::run_store::postgres::SCHEMA_VERSION
    );
    conformance(&store);
    // A second process connecting finds the schema in place and changes nothing.
    let again = PostgresStore::connect(&url).unwrap();
    assert_eq!(again.result_count("r1").unwrap(), 3);
    assert!(store.location().contains("127.0.0.1"));
}

struct Queue {
    _pg: PrivatePostgres,
    url: String,
    store: Arc<PostgresStore>,
}

fn queue(name: &str) -> Option<Queue> {
    let pg = PrivatePostgres::start()?;
    let url = pg.create_database(name);
    let store = Arc::new(PostgresStore::connect(&url).unwrap());
    Some(Queue {
        _pg: pg,
        url,
        store,
    })
}

fn items(policies: &[&str], conditions: u64) -> Vec<(String, u64)> {
    policies
        .iter()
        .flat_map(|p| (0..conditions).map(move |c| (p.to_string(), c)))
        .collect()
}

const LEASE: Duration = Duration::from_secs(30);

#[test]
fn claims_are_disjoint_and_expired_leases_are_taken_over_behind_a_fence() {
    let Some(q) = queue("claims") else { return };
    let m = models("a");
    let sha = models_sha256(&m);
    q.store
        .enqueue_run(&new_run("r1", &m, 6), &items(&["p", "q"], 3))
        .unwrap();
    let record = q.store.get_run("r1").unwrap();
    assert_eq!(
        (record.state, record.owner.as_deref()),
        (RunState::Running, Some(QUEUE_OWNER))
    );
    assert!(
        !record.is_interrupted(),
        "queued runs have no owner process"
    );

    // Two workers claiming at once from two connections never get the same item.
    let other = PostgresStore::connect(&q.url).unwrap();
    let (a, b) = std::thread::scope(|s| {
        let a = s.spawn(|| q.store.claim("w1", &sha, 3, LEASE).unwrap());
        let b = s.spawn(|| other.claim("w2", &sha, 3, LEASE).unwrap());
        (a.join().unwrap(), b.join().unwrap())
    });
    assert_eq!(a.len() + b.len(), 6);
    let mut keys: Vec<_> = a
        .iter()
        .chain(&b)
        .map(|c| (c.policy.clone(), c.condition))
        .collect();
    keys.sort();
    keys.dedup();
    assert_eq!(keys.len(), 6, "an item was claimed twice");
    assert!(a.iter().chain(&b).all(|c| c.attempt == 1));
    assert!(q.store.claim("w3", &sha, 6, LEASE).unwrap().is_empty());

    // w1 completes its first item; its heartbeat of another still holds.
    assert_eq!(
        q.store
            .complete(&a[0], &result(&a[0].policy, a[0].condition, 0.75))
            .unwrap(),
        Completion::Stored
    );
    assert!(q.store.heartbeat(&a[1], LEASE).unwrap());
    // A done item's claim is fenced: a second completion writes nothing.
    assert_eq!(
        q.store
            .complete(&a[0], &result(&a[0].policy, a[0].condition, 0.1))
            .unwrap(),
        Completion::Fenced
    );

    // w2 stalls: its leases expire (0.3 s) and w3 takes its items over at attempt 2.
    for claim in &b {
        assert!(
            q.store
                .heartbeat(claim, Duration::from_millis(300))
                .unwrap()
        );
    }
    std::thread::sleep(Duration::from_millis(600));
    let taken = q.store.claim("w3", &sha, 6, LEASE).unwrap();
    assert_eq!(taken.len(), b.len());
    assert!(taken.iter().all(|c| c.attempt == 2 && c.worker == "w3"));
    // The stalled worker wakes: its heartbeat and its completion are both refused.
    let stale = &b[0];
    assert!(!q.store.heartbeat(stale, LEASE).unwrap());
    assert_eq!(
        q.store
            .complete(stale, &result(&stale.policy, stale.condition, 0.01))
            .unwrap(),
        Completion::Fenced
    );
    // The new claimer's result is the one stored.
    let mine = taken
        .iter()
        .find(|c| c.policy == stale.policy && c.condition == stale.condition)
        .unwrap();
    assert_eq!(
        q.store
            .complete(mine, &result(&mine.policy, mine.condition, 0.5))
            .unwrap(),
        Completion::Stored
    );
    let stored = q.store.results("r1").unwrap();
    let row = stored
        .iter()
        .find(|r| r.policy == stale.policy && r.condition == stale.condition)
        .unwrap();
    assert_eq!(row.q, 0.5);
    let attempts = q.store.result_attempts("r1").unwrap();
    assert!(attempts.iter().any(|r| r.policy == mine.policy
        && r.condition == mine.condition
        && r.attempt == 2
        && r.worker.as_deref() == Some("w3")));

    // Released items are claimable at once, at the next attempt.
    assert!(q.store.release(&a[1]).unwrap());
    assert!(
        !q.store.release(&a[1]).unwrap(),
        "a released claim is no longer held"
    );
    let again = q.store.claim("w4", &sha, 1, LEASE).unwrap();
    assert_eq!(again.len(), 1);
    assert_eq!(
        (
            again[0].policy.clone(),
            again[0].condition,
            again[0].attempt
        ),
        (a[1].policy.clone(), a[1].condition, 2)
    );
}

#[test]
fn a_run_is_finalised_exactly_once_by_concurrent_workers() {
    let Some(q) = queue("finalise") else { return };
    let m = models("a");
    let sha = models_sha256(&m);
    q.store
        .enqueue_run(&new_run("r1", &m, 4), &items(&["p"], 4))
        .unwrap();
    let claims = q.store.claim("w1", &sha, 4, LEASE).unwrap();
    for claim in &claims[..3] {
        q.store
            .complete(claim, &result(&claim.policy, claim.condition, 0.9))
            .unwrap();
    }
    assert!(
        !q.store.try_finalize("r1", "w1").unwrap(),
        "an item is still open"
    );
    q.store
        .complete(&claims[3], &result("p", claims[3].condition, 0.9))
        .unwrap();
    let connections: Vec<PostgresStore> = (0..8)
        .map(|_| PostgresStore::connect(&q.url).unwrap())
        .collect();
    let winners: usize = std::thread::scope(|s| {
        let handles: Vec<_> = connections
            .iter()
            .enumerate()
            .map(|(i, c)| s.spawn(move || c.try_finalize("r1", &format!("w{i}")).unwrap()))
            .collect();
        handles
            .into_iter()
            .map(|h| usize::from(h.join().unwrap()))
            .sum()
    });
    assert_eq!(winners, 1);
    let run = q.store.get_run("r1").unwrap();
    assert_eq!(run.state, RunState::Succeeded);
    assert!(q.store.finalized_by("r1").unwrap().is_some());
    assert!(!q.store.try_finalize("r1", "late").unwrap());
}

#[test]
fn workers_claim_only_runs_of_their_models_and_stop_on_cancel() {
    let Some(q) = queue("models") else { return };
    let (ma, mb) = (models("a"), models("b"));
    q.store
        .enqueue_run(&new_run("ra", &ma, 2), &items(&["p"], 2))
        .unwrap();
    q.store
        .enqueue_run(&new_run("rb", &mb, 2), &items(&["p"], 2))
        .unwrap();
    let claims = q.store.claim("wa", &models_sha256(&ma), 10, LEASE).unwrap();
    assert_eq!(claims.len(), 2);
    assert!(claims.iter().all(|c| c.run_id == "ra"));
    let others = q.store.runs_with_other_models(&models_sha256(&ma)).unwrap();
    assert_eq!(others, vec![("rb".to_string(), mb.clone())]);

    // Cancelled: no more claims, and holders lose their claims at the next heartbeat.
    assert!(q.store.cancel_run("ra").unwrap());
    assert!(!q.store.heartbeat(&claims[0], LEASE).unwrap());
    assert!(q.store.release(&claims[0]).unwrap());
    assert!(
        q.store
            .claim("wa", &models_sha256(&ma), 10, LEASE)
            .unwrap()
            .is_empty()
    );
    assert_eq!(q.store.get_run("ra").unwrap().state, RunState::Cancelled);
    // Reopened: the unfinished items are pending again.
    q.store.reopen_run("ra").unwrap();
    assert_eq!(
        q.store
            .claim("wa", &models_sha256(&ma), 10, LEASE)
            .unwrap()
            .len(),
        2
    );
    // A failed item fails the run once.
    assert!(q.store.fail_run("rb", "boom").unwrap());
    assert!(!q.store.fail_run("rb", "again").unwrap());
    assert_eq!(
        q.store.get_run("rb").unwrap().error.as_deref(),
        Some("boom")
    );
}

#[test]
fn bad_configuration_is_refused_with_the_location() {
    // Nothing listens on this port.
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let url = format!("postgres://pelican:secret@127.0.0.1:{port}/runs");
    let error = PostgresStore::connect(&url).unwrap_err();
    let text = error.to_string();
    assert!(matches!(error, StoreError::Open { .. }), "{text}");
    assert!(text.contains(&format!("127.0.0.1:{port}")), "{text}");
    assert!(!text.contains("secret"), "the password leaked: {text}");

    let error = StoreLocation::parse(Some("mysql://db/runs"), Path::new("data")).unwrap_err();
    assert!(error.to_string().contains("postgres://"), "{error}");
    assert_eq!(
        StoreLocation::parse(None, Path::new("data")).unwrap(),
        StoreLocation::Sqlite("data".into())
    );

    let Some(pg) = PrivatePostgres::start() else {
        return;
    };
    let url = pg.create_database("newer");
    drop(PostgresStore::connect(&url).unwrap());
    let mut client = postgres::Client::connect(&url, postgres::NoTls).unwrap();
    client
        .batch_execute("UPDATE pelican_schema SET version = 99")
        .unwrap();
    let error = PostgresStore::connect(&url).unwrap_err();
    assert!(
        matches!(error, StoreError::SchemaVersion { found: 99, .. }),
        "{error}"
    );
    assert!(error.to_string().contains("schema version 99"), "{error}");
}
