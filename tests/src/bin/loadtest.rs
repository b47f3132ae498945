//! `loadtest`: overload behaviour of a real pelican server, in-process, on the tiny fixture
//! models (a random tiny world model and the tiny Qwen3-VL evaluator) with small queues.
//!
//! Phase 1 fires, in a few rounds, a fixed number of concurrent SelectAction and ScoreRollouts
//! calls, well past the queues' capacity, some of them (in the first round) with a short
//! deadline. Phase 2 fires another batch and signals shutdown while calls are in flight. Then
//! it prints one JSON object and exits 0 when every check held:
//!
//! - some calls are accepted and some are refused with RESOURCE_EXHAUSTED carrying a
//!   `retry-after` hint (the queues really were overrun);
//! - no call is lost: every call ends with OK, RESOURCE_EXHAUSTED or (short deadlines only)
//!   an expired deadline before the time limit. An expired deadline is DEADLINE_EXCEEDED when
//!   the server's answer arrives first, or CANCELLED "Timeout expired" when tonic's client-side
//!   timer for the same deadline fires first; both are counted;
//! - short-deadline calls end by their deadline plus a slack;
//! - peak RSS (VmHWM) stays under a bound;
//! - after the shutdown signal every call in flight still completes, and the server stops.
//!
//! ```sh
//! cargo run --release -p pelican-tests --bin loadtest -- --select 32 --score 32
//! ```

use std::path::PathBuf;
use std::time::{Duration, Instant};

use pelican_embodiment::registry::bundled_robots_dir;
use pelican_engine::embodiment::Embodiments;
use pelican_engine::evaluator::{EvaluatorHandle, EvaluatorQueueConfig};
use pelican_engine::world_model::{WorldModelHandle, WorldModelQueueConfig};
use pelican_proto::v1;
use pelican_proto::v1::evaluator_client::EvaluatorClient;
use pelican_proto::v1::selection_client::SelectionClient;
use pelican_server::{Backends, ServerConfig};
use pelican_tests::TestServer;
use pelican_tests::fixtures::{
    ROWS, SIZE, TASKS, initial_frame, panda_trajectory, small_camera, tiny_evaluator_paths,
    write_tiny_heads, write_tiny_world_model,
};
use serde_json::{Value, json};
use tokio::task::JoinSet;
use tonic::Code;
use tonic::transport::Channel;

/// Sizes and bounds of one run.
#[derive(Debug, Clone)]
struct Settings {
    /// Concurrent SelectAction calls per round of phase 1.
    select: usize,
    /// Concurrent ScoreRollouts calls per round of phase 1.
    score: usize,
    /// Rounds of phase 1; each waits for the previous one to end.
    rounds: usize,
    /// Of each kind, how many carry the short deadline.
    short: usize,
    /// The short deadline.
    short_deadline: Duration,
    /// Deadline of every other call.
    long_deadline: Duration,
    /// How late a short-deadline call may end and still count as honoured (scheduling on a
    /// loaded machine, decoding, the response trip).
    slack: Duration,
    /// Calls of each kind in the shutdown phase.
    shutdown_calls: usize,
    /// Candidates per SelectAction.
    candidates: usize,
    /// Videos per ScoreRollouts and frames per video.
    videos: usize,
    frames: usize,
    /// Queue capacities and batch sizes of the two backends.
    world_model_queue: usize,
    evaluator_queue: usize,
    batch: usize,
    /// Client connections the calls are spread over.
    connections: usize,
    /// Bound on the process's peak resident memory.
    max_rss_mb: u64,
    /// The whole run stops by then, counting unfinished calls as lost.
    time_limit: Duration,
}

impl Default for Settings {
    fn default() -> Self {
        Self {
            select: 16,
            score: 16,
            rounds: 4,
            short: 4,
            short_deadline: Duration::from_millis(300),
            long_deadline: Duration::from_secs(120),
            slack: Duration::from_millis(1000),
            shutdown_calls: 4,
            candidates: 4,
            videos: 2,
            frames: 8,
            world_model_queue: 2,
            evaluator_queue: 2,
            batch: 4,
            connections: 4,
            max_rss_mb: 2048,
            time_limit: Duration::from_secs(300),
        }
    }
}

const USAGE: &str = "usage: loadtest [--select N] [--score N] [--rounds N] [--short N] \
[--short-deadline-ms N] \
[--long-deadline-ms N] [--slack-ms N] [--shutdown-calls N] [--candidates N] [--videos N] \
[--frames N] [--world-model-queue N] [--evaluator-queue N] [--batch N] [--connections N] \
[--max-rss-mb N] [--time-limit-s N]";

fn parse_args() -> Result<Settings, String> {
    let mut s = Settings::default();
    let mut args = std::env::args().skip(1);
    while let Some(flag) = args.next() {
        if flag == "--help" || flag == "-h" {
            return Err(USAGE.into());
        }
        let value = args
            .next()
            .ok_or_else(|| format!("{flag} needs a value\n{USAGE}"))?;
        let n: u64 = value
            .parse()
            .map_err(|_| format!("{flag}: expected a whole number, got {value:?}"))?;
        let count = n as usize;
        match flag.as_str() {
            "--select" => s.select = count,
            "--score" => s.score = count,
            "--rounds" => s.rounds = count.max(1),
            "--short" => s.short = count,
            "--short-deadline-ms" => s.short_deadline = Duration::from_millis(n),
            "--long-deadline-ms" => s.long_deadline = Duration::from_millis(n),
            "--slack-ms" => s.slack = Duration::from_millis(n),
            "--shutdown-calls" => s.shutdown_calls = count,
            "--candidates" => s.candidates = count.max(1),
            "--videos" => s.videos = count.max(1),
            "--frames" => s.frames = count.max(2),
            "--world-model-queue" => s.world_model_queue = count.max(1),
            "--evaluator-queue" => s.evaluator_queue = count.max(1),
            "--batch" => s.batch = count.max(1),
            "--connections" => s.connections = count.max(1),
            "--max-rss-mb" => s.max_rss_mb = n,
            "--time-limit-s" => s.time_limit = Duration::from_secs(n),
            other => return Err(format!("unknown flag {other}\n{USAGE}")),
        }
    }
    if s.short > s.select.min(s.score) {
        return Err("--short must not exceed --select or --score".into());
    }
    Ok(s)
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Select,
    Score,
}

/// How one call ended.
#[derive(Debug, Clone)]
struct Outcome {
    kind: Kind,
    deadline: Duration,
    short: bool,
    /// Since the call was issued.
    latency: Duration,
    ended: Instant,
    code: Code,
    message: String,
    /// `retry-after` of a RESOURCE_EXHAUSTED answer, in seconds.
    retry_after: Option<String>,
}

/// Everything a call needs, cheap to clone into tasks.
#[derive(Clone)]
struct Caller {
    channels: Vec<Channel>,
    emb: Embodiments,
    settings: Settings,
}

fn checklist() -> v1::Checklist {
    v1::Checklist {
        success_criteria: vec!["the cube is lifted".into()],
        failure_modes: vec!["the gripper misses the cube".into()],
    }
}

impl Caller {
    /// One call of `kind` number `i` with `deadline`; `seed` keeps SelectAction out of the
    /// result cache so every call does real work.
    async fn call(self, kind: Kind, i: usize, deadline: Duration, short: bool) -> Outcome {
        let channel = self.channels[i % self.channels.len()].clone();
        let started = Instant::now();
        let result: Result<(), tonic::Status> = match kind {
            Kind::Select => {
                let mut request = tonic::Request::new(v1::SelectActionRequest {
                    initial_frame: Some(initial_frame(SIZE)),
                    instruction: TASKS[0].into(),
                    checklist: Some(checklist()),
                    robot: "franka_panda".into(),
                    camera: Some(small_camera(&self.emb)),
                    candidates: (0..self.settings.candidates)
                        .map(|m| panda_trajectory(m, ROWS))
                        .collect(),
                    lambda: Some(0.5),
                    seed: 1_000_000 + i as u64,
                    ..Default::default()
                });
                request.set_timeout(deadline);
                SelectionClient::new(channel)
                    .select_action(request)
                    .await
                    .map(|_| ())
            }
            Kind::Score => {
                let frames: Vec<v1::Image> = (0..self.settings.frames)
                    .map(|_| initial_frame(SIZE))
                    .collect();
                let mut request = tonic::Request::new(v1::ScoreRolloutsRequest {
                    videos: (0..self.settings.videos)
                        .map(|_| v1::Video {
                            frames: frames.clone(),
                            fps: 4.0,
                        })
                        .collect(),
                    instruction: TASKS[0].into(),
                    checklist: Some(checklist()),
                    lambda: Some(0.5),
                    tau_succ: None,
                });
                request.set_timeout(deadline);
                EvaluatorClient::new(channel)
                    .score_rollouts(request)
                    .await
                    .map(|_| ())
            }
        };
        let latency = started.elapsed();
        let (code, message, retry_after) = match result {
            Ok(()) => (Code::Ok, String::new(), None),
            Err(status) => (
                status.code(),
                status.message().to_string(),
                status
                    .metadata()
                    .get("retry-after")
                    .and_then(|v| v.to_str().ok())
                    .map(str::to_string),
            ),
        };
        Outcome {
            kind,
            deadline,
            short,
            latency,
            ended: Instant::now(),
            code,
            message,
            retry_after,
        }
    }
}

/// Nearest-rank percentile of sorted milliseconds.
fn percentile(sorted: &[f64], p: f64) -> Option<f64> {
    if sorted.is_empty() {
        return None;
    }
    let rank = ((p / 100.0) * sorted.len() as f64).ceil() as usize;
    Some(sorted[rank.clamp(1, sorted.len()) - 1])
}

fn ms(d: Duration) -> f64 {
    (d.as_secs_f64() * 1e5).round() / 100.0
}

/// tonic's client enforces `grpc-timeout` itself and reports its own timer as CANCELLED
/// "Timeout expired".
fn client_timer_expired(o: &Outcome) -> bool {
    o.code == Code::Cancelled && o.message == "Timeout expired"
}

/// A call is lost when it did not end with an answer the caller can act on.
fn lost(o: &Outcome) -> bool {
    let answered = matches!(o.code, Code::Ok | Code::ResourceExhausted);
    let expired = o.short && (o.code == Code::DeadlineExceeded || client_timer_expired(o));
    !(answered || expired)
}

fn summary(outcomes: &[Outcome], kind: Kind) -> Value {
    let of_kind: Vec<&Outcome> = outcomes.iter().filter(|o| o.kind == kind).collect();
    let mut accepted: Vec<f64> = of_kind
        .iter()
        .filter(|o| o.code == Code::Ok)
        .map(|o| ms(o.latency))
        .collect();
    accepted.sort_by(f64::total_cmp);
    let count = |code: Code| of_kind.iter().filter(|o| o.code == code).count();
    json!({
        "calls": of_kind.len(),
        "accepted": accepted.len(),
        "resource_exhausted": count(Code::ResourceExhausted),
        "deadline_exceeded": count(Code::DeadlineExceeded),
        "lost": of_kind.iter().filter(|o| lost(o)).count(),
        "p50_ms": percentile(&accepted, 50.0),
        "p99_ms": percentile(&accepted, 99.0),
        "max_ms": accepted.last(),
    })
}

/// `VmHWM` / `VmRSS` of this process in MiB (Linux), if readable.
fn memory_mb(field: &str) -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with(field))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024)
}

/// A scratch folder for the fixture checkpoints, removed on drop.
struct Scratch(PathBuf);

impl Scratch {
    fn new() -> std::io::Result<Self> {
        let dir = std::env::temp_dir().join(format!("pelican-loadtest-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("world_model"))?;
        std::fs::create_dir_all(dir.join("heads"))?;
        Ok(Self(dir))
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

async fn connect(server: &TestServer, n: usize) -> Result<Vec<Channel>, String> {
    let mut channels = Vec::with_capacity(n);
    for _ in 0..n {
        let channel = Channel::from_shared(format!("http://{}", server.addr))
            .map_err(|e| e.to_string())?
            .connect()
            .await
            .map_err(|e| format!("connect: {e}"))?;
        channels.push(channel);
    }
    Ok(channels)
}

/// Waits for every task, or until `until`; unfinished tasks are aborted and counted.
async fn collect(mut tasks: JoinSet<Outcome>, until: Instant) -> (Vec<Outcome>, usize) {
    let mut done = Vec::new();
    // A call task that panicked got no answer either.
    let mut panicked = 0;
    loop {
        let left = until.saturating_duration_since(Instant::now());
        match tokio::time::timeout(left, tasks.join_next()).await {
            Ok(Some(Ok(outcome))) => done.push(outcome),
            Ok(Some(Err(_))) => panicked += 1,
            Ok(None) => return (done, panicked),
            Err(_) => break,
        }
    }
    let unfinished = tasks.len() + panicked;
    tasks.abort_all();
    (done, unfinished)
}

async fn run(s: Settings) -> Result<(Value, bool), String> {
    let run_started = Instant::now();
    let until = run_started + s.time_limit;
    let scratch = Scratch::new().map_err(|e| format!("scratch folder: {e}"))?;
    write_tiny_world_model(&scratch.0.join("world_model"));
    write_tiny_heads(&scratch.0.join("heads"));
    let emb = Embodiments::load(&bundled_robots_dir()).map_err(|e| e.to_string())?;
    let world_model = WorldModelHandle::load(
        &scratch.0.join("world_model"),
        &WorldModelQueueConfig {
            capacity: s.world_model_queue,
            max_batch: s.batch,
            ..Default::default()
        },
    )
    .map_err(|e| e.to_string())?;
    let evaluator = EvaluatorHandle::load(
        &tiny_evaluator_paths(&scratch.0.join("heads")),
        &EvaluatorQueueConfig {
            capacity: s.evaluator_queue,
            max_batch: s.batch,
            ..Default::default()
        },
    )
    .map_err(|e| e.to_string())?;
    let mut server = TestServer::start_with(
        ServerConfig::default(),
        Backends {
            world_model: Some(world_model),
            evaluator: Some(evaluator),
            embodiments: Some(emb.clone()),
        },
    )
    .await;
    let caller = Caller {
        channels: connect(&server, s.connections).await?,
        emb,
        settings: s.clone(),
    };
    let rss_loaded = memory_mb("VmRSS:");

    // Phase 1: rounds of concurrent calls, each round past capacity.
    let phase1_started = Instant::now();
    let mut overload = Vec::new();
    let mut unfinished = 0;
    for round in 0..s.rounds {
        let mut tasks = JoinSet::new();
        for (kind, n) in [(Kind::Select, s.select), (Kind::Score, s.score)] {
            for i in 0..n {
                let short = round == 0 && i < s.short;
                let deadline = if short {
                    s.short_deadline
                } else {
                    s.long_deadline
                };
                tasks.spawn(caller.clone().call(kind, round * 1000 + i, deadline, short));
            }
        }
        let (done, left) = collect(tasks, until).await;
        overload.extend(done);
        unfinished += left;
    }
    let phase1_ms = ms(phase1_started.elapsed());

    // Phase 2: a smaller batch, then the shutdown signal while calls are in flight.
    let mut tasks = JoinSet::new();
    for kind in [Kind::Select, Kind::Score] {
        for i in 0..s.shutdown_calls {
            tasks.spawn(
                caller
                    .clone()
                    .call(kind, 10_000 + i, s.long_deadline, false),
            );
        }
    }
    // Long enough for the calls to reach the server and their queues, short of finishing.
    tokio::time::sleep(Duration::from_millis(50)).await;
    let signalled = Instant::now();
    server.signal_shutdown();
    let (drained, drain_unfinished) = collect(tasks, until).await;
    let stopped = tokio::time::timeout(
        until.saturating_duration_since(Instant::now()),
        server.join(),
    )
    .await;
    let drain_ms = ms(signalled.elapsed());
    let server_stopped = matches!(stopped, Ok(Ok(())));
    // Calls still running when the signal came: each must still get its answer.
    let in_flight: Vec<&Outcome> = drained.iter().filter(|o| o.ended > signalled).collect();

    // Checks.
    let all: Vec<&Outcome> = overload.iter().collect();
    let accepted = all.iter().filter(|o| o.code == Code::Ok).count();
    let exhausted: Vec<&&Outcome> = all
        .iter()
        .filter(|o| o.code == Code::ResourceExhausted)
        .collect();
    let mut hints: Vec<String> = exhausted
        .iter()
        .filter_map(|o| o.retry_after.clone())
        .collect();
    hints.sort();
    hints.dedup();
    let every_refusal_has_a_hint = exhausted.iter().all(|o| o.retry_after.is_some());
    let lost_calls: Vec<&&Outcome> = all.iter().filter(|o| lost(o)).collect();
    let lost_count = lost_calls.len() + unfinished;
    let short: Vec<&&Outcome> = all.iter().filter(|o| o.short).collect();
    let worst_overrun = short
        .iter()
        .map(|o| o.latency.saturating_sub(o.deadline))
        .max()
        .unwrap_or_default();
    let deadlines_honoured = short.len() == 2 * s.short && worst_overrun <= s.slack;
    let shutdown_lost = drained.iter().filter(|o| lost(o)).count() + drain_unfinished;
    let completed_in_flight = in_flight.iter().filter(|o| o.code == Code::Ok).count();
    let peak_rss = memory_mb("VmHWM:");
    let rss_bounded = peak_rss.is_some_and(|p| p <= s.max_rss_mb);
    let overloaded = accepted > 0 && !exhausted.is_empty();

    let checks = json!({
        "queues_overrun": overloaded,
        "retry_hint_on_every_refusal": every_refusal_has_a_hint,
        "no_lost_call": lost_count == 0,
        "deadlines_honoured": deadlines_honoured,
        "rss_bounded": rss_bounded,
        "shutdown_drained": shutdown_lost == 0 && completed_in_flight > 0 && server_stopped,
    });
    let ok = checks
        .as_object()
        .is_some_and(|c| c.values().all(|v| v.as_bool() == Some(true)));
    let examples: Vec<Value> = overload
        .iter()
        .chain(&drained)
        .filter(|o| lost(o))
        .take(5)
        .map(|o| {
            json!({
                "kind": format!("{:?}", o.kind),
                "code": format!("{:?}", o.code),
                "message": o.message,
            })
        })
        .collect();
    let report = json!({
        "settings": {
            "rounds": s.rounds,
            "select_calls_per_round": s.select,
            "score_calls_per_round": s.score,
            "short_deadline_calls_per_rpc": s.short,
            "short_deadline_ms": ms(s.short_deadline),
            "long_deadline_ms": ms(s.long_deadline),
            "slack_ms": ms(s.slack),
            "candidates_per_select": s.candidates,
            "videos_per_score": s.videos,
            "frames_per_video": s.frames,
            "world_model_queue": s.world_model_queue,
            "evaluator_queue": s.evaluator_queue,
            "batch": s.batch,
            "connections": s.connections,
        },
        "overload": {
            "calls": all.len() + unfinished,
            "accepted": accepted,
            "resource_exhausted": exhausted.len(),
            "retry_after_s_seen": hints,
            "lost": lost_count,
            "select_action": summary(&overload, Kind::Select),
            "score_rollouts": summary(&overload, Kind::Score),
            "wall_ms": phase1_ms,
        },
        "deadlines": {
            "calls": short.len(),
            "deadline_ms": ms(s.short_deadline),
            "deadline_exceeded_by_server": short
                .iter()
                .filter(|o| o.code == Code::DeadlineExceeded)
                .count(),
            "expired_by_client_timer": short.iter().filter(|o| client_timer_expired(o)).count(),
            "answered_in_time": short
                .iter()
                .filter(|o| matches!(o.code, Code::Ok | Code::ResourceExhausted))
                .count(),
            "worst_overrun_ms": ms(worst_overrun),
            "slack_ms": ms(s.slack),
        },
        "memory": {
            "rss_after_load_mb": rss_loaded,
            "peak_rss_mb": peak_rss,
            "max_rss_mb": s.max_rss_mb,
        },
        "shutdown": {
            "calls": 2 * s.shutdown_calls,
            "in_flight_at_signal": in_flight.len() + drain_unfinished,
            "in_flight_completed_ok": completed_in_flight,
            "resource_exhausted": drained.iter().filter(|o| o.code == Code::ResourceExhausted).count(),
            "lost": shutdown_lost,
            "server_stopped": server_stopped,
            "drain_ms": drain_ms,
        },
        "lost_examples": examples,
        "checks": checks,
        "ok": ok,
        "wall_ms": ms(run_started.elapsed()),
    });
    drop(scratch);
    Ok((report, ok))
}

fn main() -> std::process::ExitCode {
    let settings = match parse_args() {
        Ok(s) => s,
        Err(message) => {
            eprintln!("{message}");
            return std::process::ExitCode::from(2);
        }
    };
    let runtime = match tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
    {
        Ok(r) => r,
        Err(e) => {
            eprintln!("cannot start the async runtime: {e}");
            return std::process::ExitCode::from(2);
        }
    };
    match runtime.block_on(run(settings)) {
        Ok((report, ok)) => {
            println!(
                "{}",
                serde_json::to_string_pretty(&report).unwrap_or_default()
            );
            if ok {
                std::process::ExitCode::SUCCESS
            } else {
                std::process::ExitCode::from(1)
            }
        }
        Err(message) => {
            eprintln!("loadtest: {message}");
            std::process::ExitCode::from(2)
        }
    }
}
