//! Scale-out under faults (docs/ARCHITECTURE.md, "Runs at scale"): a private PostgreSQL, two
//! `pelican serve --store` coordinators and three `pelican worker` processes, all real
//! processes of the `pelican` binary on the tiny models. One evaluation run of 3 policies x 20
//! conditions (60 items) is started on coordinator A and watched from coordinator B while
//!
//! 1. worker 1 is SIGKILLed while it holds a claimed item,
//! 2. worker 2 is SIGSTOPped while it holds one, kept stopped past its lease until another worker
//!    has taken the item over, then SIGCONTed (its late heartbeat or write must be refused),
//! 3. worker 3 is SIGTERMed while it holds an item (it must finish that item and exit 0),
//! 4. coordinator A, which started the run, is SIGKILLed,
//!
//! and a fourth worker, loaded with other evaluator heads, runs beside them the whole time (it
//! must claim nothing, and say why).
//!
//! The run must complete (seen through B's WatchEvaluation), every item scored exactly once,
//! finalised once, with results identical to a single-process `pelican eval` of the same suite
//! and seed (SQLite store, in-process backends).
//!
//! Built as a test of the pelican-cli package (its `Cargo.toml` points here) so that it runs the
//! freshly built `pelican` binary. Skips where PostgreSQL is not installed unless
//! `PELICAN_REQUIRE_POSTGRES=1` (CI).

use std::net::{SocketAddr, TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use futures::StreamExt;
use pelican_engine::run_store::postgres::PostgresStore;
use pelican_engine::run_store::{RunStore, SqliteStore, StoredResult};
use pelican_proto::v1;
use pelican_proto::v1::evaluation_client::EvaluationClient;
use pelican_tests::fixtures::{
    ROWS, tiny_evaluator_dir, write_episode_dataset, write_tiny_heads, write_tiny_world_model,
};
use pelican_tests::private_postgres::PrivatePostgres;

const POLICIES: [&str; 3] = ["slow", "medium", "fast"];
const CONDITIONS: usize = 20;
/// Short, so a stopped or killed worker's items move on within the test.
const LEASE: &str = "1500ms";
const LEASE_S: f64 = 1.5;

/// A child process killed (and reaped) on drop, with its log file.
struct Node {
    name: String,
    child: Child,
    log: PathBuf,
    addr: SocketAddr,
}

impl Node {
    fn pid(&self) -> i32 {
        self.child.id() as i32
    }

    fn signal(&self, signal: &str) {
        let status = Command::new("kill")
            .args([&format!("-{signal}"), &self.pid().to_string()])
            .status()
            .expect("kill");
        assert!(status.success(), "kill -{signal} {}", self.name);
    }

    fn log_text(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }
}

impl Drop for Node {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn free_addr() -> SocketAddr {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("free port")
}

struct Models {
    world_model: PathBuf,
    heads: PathBuf,
}

impl Models {
    fn flags(&self) -> Vec<String> {
        vec![
            "--no-default-models".into(),
            "--world-model".into(),
            self.world_model.display().to_string(),
            "--evaluator".into(),
            tiny_evaluator_dir().join("model").display().to_string(),
            "--evaluator-adapter".into(),
            tiny_evaluator_dir().join("adapter").display().to_string(),
            "--evaluator-heads".into(),
            self.heads.display().to_string(),
        ]
    }
}

/// The files every scale-out scenario uses: the tiny models, one dataset per policy and a
/// folder for the processes' logs, in a temporary folder.
struct Files {
    dir: tempfile::TempDir,
    models: Models,
    data: PathBuf,
    logs: PathBuf,
}

fn files() -> Files {
    let dir = tempfile::tempdir().unwrap();
    let models = Models {
        world_model: dir.path().join("world_model"),
        heads: dir.path().join("heads"),
    };
    std::fs::create_dir_all(&models.world_model).unwrap();
    write_tiny_world_model(&models.world_model);
    std::fs::create_dir_all(&models.heads).unwrap();
    write_tiny_heads(&models.heads);
    let data = dir.path().join("data");
    for (i, p) in POLICIES.iter().enumerate() {
        write_episode_dataset(&data.join(p), p, i, CONDITIONS + 1, ROWS);
    }
    let logs = dir.path().join("logs");
    std::fs::create_dir_all(&logs).unwrap();
    Files {
        dir,
        models,
        data,
        logs,
    }
}

fn spawn(name: &str, dir: &Path, args: &[String]) -> Node {
    let addr = free_addr();
    let log = dir.join(format!("{name}.log"));
    let file = std::fs::File::create(&log).expect("log file");
    let mut all: Vec<String> = args.to_vec();
    all.extend(["--addr".into(), addr.to_string()]);
    let child = Command::new(env!("CARGO_BIN_EXE_pelican"))
        .args(&all)
        .env("RUST_LOG", "info")
        .env_remove("PELICAN_STORE")
        .stdout(Stdio::null())
        .stderr(file)
        .spawn()
        .expect("spawn pelican");
    Node {
        name: name.to_string(),
        child,
        log,
        addr,
    }
}

/// Waits until the node listens (it binds after loading its models and checking the store).
fn wait_listening(node: &mut Node) {
    let start = Instant::now();
    while TcpStream::connect_timeout(&node.addr, Duration::from_millis(200)).is_err() {
        if let Ok(Some(status)) = node.child.try_wait() {
            panic!("{} exited with {status}:\n{}", node.name, node.log_text());
        }
        assert!(
            start.elapsed() < Duration::from_secs(120),
            "{} did not start:\n{}",
            node.name,
            node.log_text()
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// Polls until some item of `run` is claimed by `worker`; returns (policy, condition, attempt).
fn wait_for_claim(store: &PostgresStore, run: &str, worker: &str) -> Option<(String, u64, i32)> {
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(60) {
        let claimed = store
            .items(run)
            .expect("items")
            .into_iter()
            .find(|i| i.state == "claimed" && i.worker.as_deref() == Some(worker));
        if let Some(item) = claimed {
            return Some((item.policy, item.condition, item.attempt));
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    None
}

fn suite_text(data_prefix: &str) -> String {
    let policies: String = POLICIES
        .iter()
        .map(|p| format!("[[policies]]\nname = \"{p}\"\nepisodes = \"{data_prefix}{p}\"\n"))
        .collect();
    format!(
        "name = \"fault\"\nrobot = \"franka_panda\"\nconditions = {CONDITIONS}\nseed = 11\n\
         sampling_steps = 24\n[bootstrap]\nresamples = 200\n{policies}"
    )
}

/// Starts the scenario's suite (inline, paths relative to the coordinator's suite root).
async fn start_suite(client: &mut EvaluationClient<tonic::transport::Channel>) -> String {
    client
        .start_evaluation(v1::StartEvaluationRequest {
            suite: Some(v1::start_evaluation_request::Suite::SuiteToml(suite_text(
                "",
            ))),
            resume_run_id: String::new(),
        })
        .await
        .unwrap()
        .into_inner()
        .run_id
}

fn key(r: &StoredResult) -> (String, u64) {
    (r.policy.clone(), r.condition)
}

/// Synchronous, with a runtime only for the gRPC calls: the store is read with the blocking
/// PostgreSQL client, which must not run on an async worker thread.
#[test]
fn a_run_survives_killed_and_stalled_workers_and_a_killed_coordinator() {
    let rt = tokio::runtime::Runtime::new().unwrap();
    let Some(pg) = PrivatePostgres::start() else {
        return;
    };
    let url = pg.create_database("fault");
    let Files {
        dir,
        models,
        data,
        logs,
    } = files();

    // The single-process reference: the same suite, seed and models, SQLite, in-process.
    let reference_suite = data.join("reference.toml");
    std::fs::write(&reference_suite, suite_text("")).unwrap();
    let reference_started = Instant::now();
    let mut eval = vec![
        "eval".to_string(),
        "--suite".into(),
        reference_suite.display().to_string(),
        "--data-dir".into(),
        dir.path().join("reference").display().to_string(),
        "--out".into(),
        dir.path().join("reference_report").display().to_string(),
    ];
    eval.extend(models.flags());
    let output = Command::new(env!("CARGO_BIN_EXE_pelican"))
        .args(&eval)
        .output()
        .unwrap();
    assert!(
        output.status.success(),
        "reference eval failed:\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let reference_s = reference_started.elapsed().as_secs_f64();
    let reference_store = SqliteStore::open(&dir.path().join("reference")).unwrap();
    let reference_id = reference_store.run_ids().unwrap().remove(0);
    let reference = reference_store.results(&reference_id).unwrap();
    assert_eq!(reference.len(), POLICIES.len() * CONDITIONS);

    // The cluster.
    let store_flags = |extra: &[&str]| -> Vec<String> {
        let mut v: Vec<String> = extra.iter().map(|s| s.to_string()).collect();
        v.extend(["--store".into(), url.clone()]);
        v.extend(models.flags());
        v
    };
    let coordinator = |name: &str| {
        let mut args = store_flags(&["serve"]);
        args.extend([
            "--suite-root".into(),
            data.display().to_string(),
            "--data-dir".into(),
            dir.path().join(name).display().to_string(),
        ]);
        spawn(name, &logs, &args)
    };
    let worker = |name: &str| {
        let mut args = store_flags(&["worker"]);
        args.extend([
            "--worker-id".into(),
            name.to_string(),
            "--lease".into(),
            LEASE.into(),
            "--poll-interval".into(),
            "100ms".into(),
            "--data-dir".into(),
            dir.path().join(name).display().to_string(),
        ]);
        spawn(name, &logs, &args)
    };
    let mut a = coordinator("coordinator_a");
    let mut b = coordinator("coordinator_b");
    let mut workers: Vec<Node> = ["w1", "w2", "w3"].iter().map(|n| worker(n)).collect();
    // A fourth worker with other evaluator heads (one more file: another hash) must not claim.
    let other_heads = dir.path().join("other_heads");
    std::fs::create_dir_all(&other_heads).unwrap();
    write_tiny_heads(&other_heads);
    std::fs::write(other_heads.join("NOTES.txt"), "another checkpoint\n").unwrap();
    let mut other_args = store_flags(&["worker"]);
    let heads_at = other_args
        .iter()
        .position(|a| a == "--evaluator-heads")
        .unwrap();
    other_args[heads_at + 1] = other_heads.display().to_string();
    other_args.extend([
        "--worker-id".into(),
        "w_other".into(),
        "--poll-interval".into(),
        "100ms".into(),
    ]);
    let mut other = spawn("w_other", &logs, &other_args);
    wait_listening(&mut other);
    wait_listening(&mut a);
    wait_listening(&mut b);
    for w in &mut workers {
        wait_listening(w);
    }
    let queue = PostgresStore::connect(&url).unwrap();

    let run_id = rt.block_on(async {
        let mut client_a = EvaluationClient::connect(format!("http://{}", a.addr))
            .await
            .unwrap();
        start_suite(&mut client_a).await
    });
    let started = Instant::now();

    // B watches the run A started.
    let (mut client_b, mut watch) = rt.block_on(async {
        let mut client_b = EvaluationClient::connect(format!("http://{}", b.addr))
            .await
            .unwrap();
        let watch = client_b
            .watch_evaluation(v1::WatchEvaluationRequest {
                run_id: run_id.clone(),
            })
            .await
            .unwrap()
            .into_inner();
        (client_b, watch)
    });
    let watcher = rt.spawn(async move {
        let mut seen = Vec::new();
        while let Some(message) = watch.next().await {
            let message = message.expect("watch message");
            let done = message.state() != v1::RunState::Running
                && message.state() != v1::RunState::Pending;
            seen.push((message.state(), message.completed));
            if done {
                break;
            }
        }
        seen
    });

    // 1. SIGKILL worker 1 while it holds an item.
    let store = &queue;
    let run = run_id.clone();
    let killed = wait_for_claim(store, &run, "w1").expect("w1 claimed an item");
    workers[0].signal("KILL");
    let killed_after = started.elapsed().as_secs_f64();

    // 2. SIGSTOP worker 2 while it holds an item, past its lease, until the item was taken over.
    let stalled = wait_for_claim(store, &run, "w2").expect("w2 claimed an item");
    workers[1].signal("STOP");
    let taken_over = {
        let start = Instant::now();
        loop {
            let item = store
                .items(&run)
                .unwrap()
                .into_iter()
                .find(|i| i.policy == stalled.0 && i.condition == stalled.1)
                .unwrap();
            if item.attempt > stalled.2 && item.worker.as_deref() != Some("w2") {
                break item;
            }
            assert!(
                start.elapsed() < Duration::from_secs(60),
                "the stalled worker's item was never taken over"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    };
    // Keep it stopped a little longer, then let it wake up into a closed fence.
    std::thread::sleep(Duration::from_secs_f64(LEASE_S));
    workers[1].signal("CONT");

    // SIGTERM worker 3 while it holds an item: it drains (finishes the item) and exits 0.
    let draining = wait_for_claim(store, &run, "w3").expect("w3 claimed an item");
    workers[2].signal("TERM");
    let drained = {
        let start = Instant::now();
        loop {
            if let Some(status) = workers[2].child.try_wait().unwrap() {
                break status;
            }
            assert!(
                start.elapsed() < Duration::from_secs(90),
                "w3 did not stop after SIGTERM:\n{}",
                workers[2].log_text()
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    };
    assert!(
        drained.success(),
        "w3 exited with {drained}:\n{}",
        workers[2].log_text()
    );

    // 4. SIGKILL the coordinator that started the run.
    a.signal("KILL");
    let _ = a.child.wait();

    let seen = rt
        .block_on(async { tokio::time::timeout(Duration::from_secs(600), watcher).await })
        .expect("the run did not finish within 10 minutes")
        .unwrap();
    let elapsed = started.elapsed().as_secs_f64();
    let (last_state, last_completed) = *seen.last().expect("watch messages");
    assert_eq!(
        last_state,
        v1::RunState::Succeeded,
        "watched states {seen:?}; logs:\n{}\n{}",
        workers[1].log_text(),
        workers[2].log_text()
    );
    assert_eq!(last_completed as usize, POLICIES.len() * CONDITIONS);
    assert!(
        seen.len() > 2,
        "the watch saw progress, not only the end: {seen:?}"
    );

    // Every item done, scored once; the faults really happened.
    let items = queue.items(&run_id).unwrap();
    assert_eq!(items.len(), POLICIES.len() * CONDITIONS);
    assert!(items.iter().all(|i| i.state == "done"));
    let killed_item = items
        .iter()
        .find(|i| i.policy == killed.0 && i.condition == killed.1)
        .unwrap();
    let attempts = queue.result_attempts(&run_id).unwrap();
    let killed_result = attempts
        .iter()
        .find(|r| r.policy == killed.0 && r.condition == killed.1)
        .unwrap();
    assert_ne!(
        killed_result.worker.as_deref(),
        Some("w1"),
        "the killed worker's item was written by it: {killed_item:?}"
    );
    let stalled_result = attempts
        .iter()
        .find(|r| r.policy == stalled.0 && r.condition == stalled.1)
        .unwrap();
    assert_eq!(stalled_result.attempt, taken_over.attempt);
    assert_ne!(stalled_result.worker.as_deref(), Some("w2"));
    // The stalled worker, once woken, dropped or was refused its item (and went on working).
    let w2_log = workers[1].log_text();
    assert!(
        w2_log.contains("lease lost") || w2_log.contains("fenced"),
        "w2 never noticed it lost its item:\n{w2_log}"
    );
    assert!(queue.finalized_by(&run_id).unwrap().is_some());
    // The drained worker finished the item it held when told to stop.
    let drained_result = attempts
        .iter()
        .find(|r| r.policy == draining.0 && r.condition == draining.1)
        .unwrap();
    assert_eq!(
        (drained_result.worker.as_deref(), drained_result.attempt),
        (Some("w3"), draining.2),
        "w3's item at SIGTERM"
    );
    assert!(workers[2].log_text().contains("draining"));
    // The worker with other models claimed nothing and said why.
    assert!(
        attempts
            .iter()
            .all(|r| r.worker.as_deref() != Some("w_other"))
    );
    assert!(
        other
            .log_text()
            .contains("not claiming this run's items: it was started with other models"),
        "{}",
        other.log_text()
    );

    // The results are those of the single-process run, bit for bit.
    let mut results = queue.results(&run_id).unwrap();
    results.sort_by_key(key);
    let mut reference = reference;
    reference.sort_by_key(key);
    assert_eq!(results.len(), reference.len());
    for (got, want) in results.iter().zip(&reference) {
        assert_eq!(key(got), key(want));
        assert_eq!(
            (
                got.q,
                got.p,
                got.a,
                got.u,
                got.success,
                got.reference_success
            ),
            (
                want.q,
                want.p,
                want.a,
                want.u,
                want.success,
                want.reference_success
            ),
            "item {:?}",
            key(got)
        );
    }

    // B answers for the run with the same summary as any store reader.
    let summary = rt
        .block_on(client_b.get_evaluation(v1::GetEvaluationRequest {
            run_id: run_id.clone(),
        }))
        .unwrap()
        .into_inner();
    assert_eq!(summary.state(), v1::RunState::Succeeded);
    // A coordinator on the shared store stops cleanly on SIGTERM.
    b.signal("TERM");
    let stopped = b.child.wait().unwrap();
    assert!(
        stopped.success(),
        "coordinator B: {stopped}\n{}",
        b.log_text()
    );
    eprintln!(
        "fault test: 60 items in {elapsed:.1} s on 3 workers with the faults (reference, one \
         process: {reference_s:.1} s); w1 killed at {killed_after:.1} s holding {killed:?}, w2 \
         stopped holding {stalled:?}, taken over at attempt {}",
        taken_over.attempt
    );
}

/// Scaling figures (not a check; run by hand): items per second of the same 60-item suite with
/// 1, 2 and 3 workers on this machine, one coordinator, no faults.
/// `cargo test -p pelican-cli --test fault_tolerance scaling -- --ignored --nocapture`
#[test]
#[ignore = "a measurement: run by hand for the figures in the README's deployment section"]
fn scaling_with_one_two_and_three_workers() {
    let Some(pg) = PrivatePostgres::start() else {
        return;
    };
    let rt = tokio::runtime::Runtime::new().unwrap();
    let Files {
        dir: _dir,
        models,
        data,
        logs,
    } = files();
    for n in 1..=3 {
        let url = pg.create_database(&format!("scale{n}"));
        let flags = |extra: &[&str]| -> Vec<String> {
            let mut v: Vec<String> = extra.iter().map(|s| s.to_string()).collect();
            v.extend(["--store".into(), url.clone()]);
            v.extend(models.flags());
            v
        };
        let mut args = flags(&["serve"]);
        args.extend(["--suite-root".into(), data.display().to_string()]);
        let mut coordinator = spawn(&format!("c{n}"), &logs, &args);
        let mut workers: Vec<Node> = (0..n)
            .map(|i| {
                let mut args = flags(&["worker"]);
                args.extend(["--poll-interval".into(), "50ms".into()]);
                spawn(&format!("s{n}w{i}"), &logs, &args)
            })
            .collect();
        wait_listening(&mut coordinator);
        for w in &mut workers {
            wait_listening(w);
        }
        let started = Instant::now();
        let state = rt.block_on(async {
            let mut client = EvaluationClient::connect(format!("http://{}", coordinator.addr))
                .await
                .unwrap();
            let run_id = start_suite(&mut client).await;
            let mut watch = client
                .watch_evaluation(v1::WatchEvaluationRequest { run_id })
                .await
                .unwrap()
                .into_inner();
            let mut last = v1::RunState::Unspecified;
            while let Some(Ok(message)) = watch.next().await {
                last = message.state();
            }
            last
        });
        let seconds = started.elapsed().as_secs_f64();
        assert_eq!(state, v1::RunState::Succeeded);
        let items = POLICIES.len() * CONDITIONS;
        eprintln!(
            "scaling: {n} worker(s): {items} items in {seconds:.1} s = {:.2} items/s",
            items as f64 / seconds
        );
    }
}

/// Bad configuration stops a process before any work, naming what is wrong.
#[test]
fn an_unreachable_store_or_a_worker_without_one_is_refused_at_start() {
    let closed = free_addr();
    let url = format!("postgres://pelican:hunter2@{closed}/runs");
    for command in ["serve", "worker"] {
        let output = Command::new(env!("CARGO_BIN_EXE_pelican"))
            .args([command, "--no-default-models", "--store", &url])
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert_eq!(output.status.code(), Some(2), "{command}: {stderr}");
        assert!(
            stderr.contains("cannot open the run store"),
            "{command}: {stderr}"
        );
        assert!(stderr.contains(&closed.to_string()), "{command}: {stderr}");
        assert!(
            !stderr.contains("hunter2"),
            "{command} leaked the password: {stderr}"
        );
    }
    let output = Command::new(env!("CARGO_BIN_EXE_pelican"))
        .args(["worker", "--no-default-models"])
        .env_remove("PELICAN_STORE")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("--store") && stderr.contains("postgres://"),
        "{stderr}"
    );
}

/// Percentile `q` (0..=1) of sorted `values` (nearest rank).
fn percentile(sorted: &[f64], q: f64) -> f64 {
    let rank = ((q * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len());
    sorted[rank - 1]
}

/// SelectAction calls answered by a worker, from its log.
fn answered(node: &Node) -> usize {
    node.log_text()
        .lines()
        .filter(|l| l.contains("SelectAction") && l.contains("request finished"))
        .count()
}

/// The balancing figures (not a check; run by hand): SelectAction latency percentiles through a
/// coordinator with `--workers` over two `pelican worker` processes, first both at full speed,
/// then with one slowed (stopped 150 ms of every 200 ms by SIGSTOP/SIGCONT), 4 callers x 25
/// calls each, distinct seeds (no cache hits).
/// `cargo test -p pelican-cli --test fault_tolerance balancing -- --ignored --nocapture`
#[test]
#[ignore = "a measurement: run by hand for the figures in the README's deployment section"]
fn balancing_with_one_slowed_worker() {
    use pelican_engine::embodiment::Embodiments;
    use pelican_tests::fixtures::select_request;
    let Some(pg) = PrivatePostgres::start() else {
        return;
    };
    let url = pg.create_database("balancing");
    let rt = tokio::runtime::Runtime::new().unwrap();
    let Files {
        dir: _dir,
        models,
        logs,
        ..
    } = files();
    let mut workers: Vec<Node> = ["fast", "slowed"]
        .iter()
        .map(|name| {
            let mut args = vec!["worker".to_string(), "--store".into(), url.clone()];
            args.extend(models.flags());
            spawn(name, &logs, &args)
        })
        .collect();
    for w in &mut workers {
        wait_listening(w);
    }
    let mut coordinator_args = vec!["serve".to_string(), "--no-default-models".into()];
    coordinator_args.extend([
        "--workers".into(),
        format!("{},{}", workers[0].addr, workers[1].addr),
    ]);
    let mut coordinator = spawn("coordinator", &logs, &coordinator_args);
    wait_listening(&mut coordinator);
    std::thread::sleep(Duration::from_secs(2));
    let emb = Embodiments::load(&pelican_embodiment::registry::bundled_robots_dir()).unwrap();
    let request = move |seed: u64| select_request(&emb, 4, ROWS, seed);
    let request = std::sync::Arc::new(request);
    let phase = |name: &str, first_seed: u64| {
        let before = (answered(&workers[0]), answered(&workers[1]));
        let latencies = rt.block_on(async {
            let channel =
                tonic::transport::Channel::from_shared(format!("http://{}", coordinator.addr))
                    .unwrap()
                    .connect()
                    .await
                    .unwrap();
            let mut callers = Vec::new();
            for caller in 0..4u64 {
                let channel = channel.clone();
                let request = request.clone();
                callers.push(tokio::spawn(async move {
                    let mut client =
                        pelican_proto::v1::selection_client::SelectionClient::new(channel);
                    let mut times = Vec::new();
                    for call in 0..25u64 {
                        let started = Instant::now();
                        client
                            .select_action(request(first_seed + caller * 1000 + call))
                            .await
                            .unwrap();
                        times.push(started.elapsed().as_secs_f64() * 1e3);
                    }
                    times
                }));
            }
            let mut all = Vec::new();
            for caller in callers {
                all.extend(caller.await.unwrap());
            }
            all
        });
        let mut sorted = latencies;
        sorted.sort_by(f64::total_cmp);
        std::thread::sleep(Duration::from_millis(300));
        let after = (answered(&workers[0]), answered(&workers[1]));
        eprintln!(
            "balancing, {name}: {} calls, p50 {:.0} ms, p95 {:.0} ms, p99 {:.0} ms, max {:.0} ms; \
             answered by the fast worker {}, by the other {}",
            sorted.len(),
            percentile(&sorted, 0.5),
            percentile(&sorted, 0.95),
            percentile(&sorted, 0.99),
            sorted[sorted.len() - 1],
            after.0 - before.0,
            after.1 - before.1
        );
    };
    phase("both workers at full speed", 1);
    // Slow the second worker: stopped 150 ms of every 200 ms.
    let slowed_pid = workers[1].pid();
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let duty = {
        let stop = stop.clone();
        std::thread::spawn(move || {
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                let _ = Command::new("kill")
                    .args(["-STOP", &slowed_pid.to_string()])
                    .status();
                std::thread::sleep(Duration::from_millis(150));
                let _ = Command::new("kill")
                    .args(["-CONT", &slowed_pid.to_string()])
                    .status();
                std::thread::sleep(Duration::from_millis(50));
            }
        })
    };
    phase("one worker slowed (stopped 75 % of the time)", 100_000);
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    duty.join().unwrap();
}
