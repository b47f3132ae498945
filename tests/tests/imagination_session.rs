//! End-to-end: `Imagination.Session` (docs/ARCHITECTURE.md, "Imagination sessions") on the
//! tiny random pixel-space world model and the tiny evaluator: frames per chunk, equality with
//! one GenerateRollouts of the concatenated chunks, scores and the dense reward when asked,
//! every limit, the latent DiT's sessions from its KV cache (equal to one rollout, chunks of
//! whole latent frames), and a disconnecting client freeing its session.

use std::time::{Duration, Instant};

use futures::StreamExt;
use pelican_embodiment::registry::bundled_robots_dir;
use pelican_engine::embodiment::Embodiments;
use pelican_engine::evaluator::{EvaluatorHandle, EvaluatorQueueConfig};
use pelican_engine::memory::MemoryBudget;
use pelican_engine::session::{OpenSessions, SessionConfig};
use pelican_engine::world_model::{WorldModelHandle, WorldModelQueueConfig};
use pelican_proto::v1;
use pelican_proto::v1::evaluator_client::EvaluatorClient;
use pelican_proto::v1::imagination_client::ImaginationClient;
use pelican_proto::v1::rollouts_client::RolloutsClient;
use pelican_proto::v1::session_request::Kind as Req;
use pelican_proto::v1::session_response::Kind as Resp;
use pelican_server::{Backends, ServerConfig};
use pelican_stats::reward::{RewardConfig, dense_return};
use pelican_tests::TestServer;
use pelican_tests::fixtures::{
    SIZE, TASKS, initial_frame, panda_trajectory, small_camera, tiny_evaluator_paths,
    write_tiny_heads, write_tiny_pixel_world_model, write_tiny_world_model,
};
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Code, Status, Streaming};

const PANDA_JOINTS: usize = 8;

/// Rows `from..to` of the Panda trajectory `panda_trajectory(0, to)` (URDF order).
fn rows(from: usize, to: usize) -> v1::ActionTrajectory {
    let mut t = panda_trajectory(0, to);
    t.values = t.values[from * PANDA_JOINTS..to * PANDA_JOINTS].to_vec();
    t
}

fn open_message(emb: &Embodiments) -> v1::SessionOpen {
    v1::SessionOpen {
        initial_frame: Some(initial_frame(SIZE)),
        instruction: TASKS[0].into(),
        robot: "franka_panda".into(),
        camera: Some(small_camera(emb)),
        seed: 3,
        frame_format: v1::ImageFormat::RawRgb8 as i32,
        ..Default::default()
    }
}

fn raw(image: &v1::Image) -> Vec<u8> {
    match &image.data {
        Some(v1::image::Data::Raw(raw)) => {
            assert_eq!((raw.width, raw.height), (SIZE, SIZE));
            raw.rgb8.clone()
        }
        other => panic!("expected raw frames, got {other:?}"),
    }
}

/// One session call: the client's side of the stream.
struct Client {
    tx: Option<mpsc::Sender<v1::SessionRequest>>,
    rx: Streaming<v1::SessionResponse>,
}

impl Client {
    async fn start(server: &TestServer) -> Self {
        let mut client = ImaginationClient::new(server.channel().await);
        let (tx, requests) = mpsc::channel(4);
        let rx = client
            .session(ReceiverStream::new(requests))
            .await
            .expect("the call starts")
            .into_inner();
        Self { tx: Some(tx), rx }
    }

    async fn send(&mut self, kind: Req) -> Result<Resp, Status> {
        self.tx
            .as_ref()
            .expect("stream open")
            .send(v1::SessionRequest { kind: Some(kind) })
            .await
            .expect("the request stream is open");
        self.answer().await
    }

    async fn answer(&mut self) -> Result<Resp, Status> {
        match self.rx.next().await {
            Some(Ok(v1::SessionResponse { kind: Some(kind) })) => Ok(kind),
            Some(Ok(other)) => panic!("an answer without a kind: {other:?}"),
            Some(Err(status)) => Err(status),
            None => panic!("the stream ended without an answer"),
        }
    }

    async fn open(&mut self, open: v1::SessionOpen) -> Result<v1::SessionOpened, Status> {
        match self.send(Req::Open(open)).await? {
            Resp::Opened(opened) => Ok(opened),
            other @ (Resp::Chunk(_) | Resp::Closed(_)) => panic!("expected opened, got {other:?}"),
        }
    }

    async fn chunk(
        &mut self,
        actions: v1::ActionTrajectory,
        score: bool,
    ) -> Result<v1::SessionChunkResult, Status> {
        let chunk = v1::SessionChunk {
            actions: Some(actions),
            score,
        };
        match self.send(Req::Chunk(chunk)).await? {
            Resp::Chunk(result) => Ok(result),
            other @ (Resp::Opened(_) | Resp::Closed(_)) => {
                panic!("expected a chunk result, got {other:?}")
            }
        }
    }

    async fn close(&mut self) -> v1::SessionClosed {
        let closed = match self.send(Req::Close(v1::SessionClose {})).await.unwrap() {
            Resp::Closed(closed) => closed,
            other @ (Resp::Opened(_) | Resp::Chunk(_)) => panic!("expected closed, got {other:?}"),
        };
        assert!(
            self.rx.next().await.is_none(),
            "the stream ends after close"
        );
        closed
    }
}

/// The raw frames of one GenerateRollouts of `candidate` from the sessions' opening (same
/// first frame, instruction, camera and seed as [`open_message`]).
async fn one_rollout(
    server: &TestServer,
    emb: &Embodiments,
    candidate: v1::ActionTrajectory,
) -> Vec<Vec<u8>> {
    let mut rollouts = RolloutsClient::new(server.channel().await);
    let mut stream = rollouts
        .generate_rollouts(v1::GenerateRolloutsRequest {
            initial_frame: Some(initial_frame(SIZE)),
            instruction: TASKS[0].into(),
            robot: "franka_panda".into(),
            camera: Some(small_camera(emb)),
            candidates: vec![candidate],
            seed: 3,
            frame_format: v1::ImageFormat::RawRgb8 as i32,
            sampling_steps: 0,
        })
        .await
        .unwrap()
        .into_inner();
    let candidate = stream.next().await.unwrap().unwrap();
    candidate.frames.iter().map(raw).collect()
}

fn pixel_handle(dir: &std::path::Path, memory: Option<MemoryBudget>) -> WorldModelHandle {
    WorldModelHandle::load(
        dir,
        &WorldModelQueueConfig {
            memory,
            ..WorldModelQueueConfig::default()
        },
    )
    .expect("load the tiny pixel checkpoint")
}

fn evaluator(heads: &std::path::Path) -> EvaluatorHandle {
    write_tiny_heads(heads);
    EvaluatorHandle::load(
        &tiny_evaluator_paths(heads),
        &EvaluatorQueueConfig::default(),
    )
    .expect("load the tiny evaluator")
}

async fn start(
    world_model: WorldModelHandle,
    evaluator: Option<EvaluatorHandle>,
    emb: &Embodiments,
    sessions: SessionConfig,
) -> TestServer {
    TestServer::start_with(
        ServerConfig {
            sessions,
            ..ServerConfig::default()
        },
        Backends {
            world_model: Some(world_model),
            evaluator,
            embodiments: Some(emb.clone()),
        },
    )
    .await
}

/// Waits (at most 5 s) until `open` shows `count` open sessions.
async fn wait_open_count(open: &OpenSessions, count: usize) {
    let until = Instant::now() + Duration::from_secs(5);
    while open.count() != count {
        assert!(
            Instant::now() < until,
            "{} sessions open, expected {count}",
            open.count()
        );
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn chunks_stream_their_frames_equal_to_one_rollout_of_the_concatenation_with_scores() {
    let checkpoint = tempfile::tempdir().unwrap();
    write_tiny_pixel_world_model(checkpoint.path());
    let heads = tempfile::tempdir().unwrap();
    let emb = Embodiments::load(&bundled_robots_dir()).unwrap();
    let config = SessionConfig::default();
    let open = config.open.clone();
    let server = start(
        pixel_handle(checkpoint.path(), None),
        Some(evaluator(heads.path())),
        &emb,
        config,
    )
    .await;

    // Chunks of 3, 4 and 2 rows: rows 0-2, 2-5 and 5-6 of one 7-row trajectory.
    let chunks = [(0, 3), (2, 6), (5, 7)];
    let run = |score: [bool; 3]| {
        let server = &server;
        let emb = &emb;
        let open = &open;
        async move {
            let mut client = Client::start(server).await;
            let opened = client.open(open_message(emb)).await.unwrap();
            let limits = opened.limits.unwrap();
            assert_eq!((limits.max_chunks, limits.max_frames), (64, 512));
            assert_eq!(limits.idle_timeout_ms, 60_000);
            assert_eq!(open.count(), 1);
            let mut results = Vec::new();
            for (&(from, to), score) in chunks.iter().zip(score) {
                results.push(client.chunk(rows(from, to), score).await.unwrap());
            }
            let closed = client.close().await;
            assert_eq!((closed.chunks, closed.frames), (3, 7));
            results
        }
    };
    let results = run([true, false, true]).await;
    wait_open_count(&open, 0).await;
    // Frames per chunk: rows - 1, numbered on from the first frame (frame 0).
    let counts: Vec<(u32, usize, u32)> = results
        .iter()
        .map(|r| (r.chunk_index, r.frames.len(), r.first_frame_index))
        .collect();
    assert_eq!(counts, vec![(0, 2, 1), (1, 3, 3), (2, 1, 6)]);
    let session_frames: Vec<Vec<u8>> = results
        .iter()
        .flat_map(|r| r.frames.iter().map(raw))
        .collect();

    // One GenerateRollouts of the concatenated trajectory gives the same frames.
    let rollout = one_rollout(&server, &emb, rows(0, 7)).await;
    assert_eq!(rollout.len(), 7);
    assert_eq!(
        rollout[1..],
        session_frames[..],
        "a session equals one rollout"
    );
    assert_ne!(rollout[6], rollout[0], "the model predicts, not copies");

    // The same inputs give the same frames.
    let again = run([false, false, false]).await;
    let again: Vec<Vec<u8>> = again
        .iter()
        .flat_map(|r| r.frames.iter().map(raw))
        .collect();
    assert_eq!(again, session_frames);

    // Scores come only when asked; the dense reward runs over the scored prefixes.
    assert!(results[1].scores.is_none());
    let first = results[0].scores.unwrap();
    let third = results[2].scores.unwrap();
    assert_eq!((first.prefix_frames, first.scored_prefixes), (3, 1));
    assert_eq!((third.prefix_frames, third.scored_prefixes), (7, 2));
    let (s1, s3) = (first.scores.unwrap(), third.scores.unwrap());
    let reward = RewardConfig::default();
    let expected = dense_return(&[s1.p, s3.p], &[s1.a, s3.a], s3.q, &reward).unwrap();
    assert!((third.dense_reward - expected).abs() < 1e-12);
    let expected = dense_return(&[s1.p], &[s1.a], s1.q, &reward).unwrap();
    assert!((first.dense_reward - expected).abs() < 1e-12);
    // The prefix's scores are ScoreRollouts' scores of the same video.
    let mut video: Vec<v1::Image> = vec![initial_frame(SIZE)];
    video.extend(results.iter().flat_map(|r| r.frames.iter().cloned()));
    let mut scorer = EvaluatorClient::new(server.channel().await);
    let scored = scorer
        .score_rollouts(v1::ScoreRolloutsRequest {
            videos: vec![v1::Video {
                frames: video,
                fps: 0.0,
            }],
            instruction: TASKS[0].into(),
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    let direct = &scored.scores[0];
    assert!((direct.q - s3.q).abs() < 1e-9 && (direct.p - s3.p).abs() < 1e-9);
    assert!((direct.a - s3.a).abs() < 1e-9);
    server.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn each_limit_is_refused_naming_it() {
    let checkpoint = tempfile::tempdir().unwrap();
    write_tiny_pixel_world_model(checkpoint.path());
    let emb = Embodiments::load(&bundled_robots_dir()).unwrap();
    // A budget that holds one 100-frame session but not two, and never a 512-frame one.
    let probe = pixel_handle(checkpoint.path(), None);
    let hundred = probe
        .limits()
        .session_memory_cost((SIZE, SIZE), 100, 100)
        .bytes;
    let budget = MemoryBudget::new(hundred * 3 / 2);
    let config = SessionConfig {
        open: OpenSessions::new(2),
        max_chunks: 2,
        idle: Duration::from_millis(400),
        ..SessionConfig::default()
    };
    let open = config.open.clone();
    let server = start(
        pixel_handle(checkpoint.path(), Some(budget)),
        None,
        &emb,
        config,
    )
    .await;

    // Memory: 512 frames (the server's limit) are more than the whole budget.
    let mut client = Client::start(&server).await;
    let status = client.open(open_message(&emb)).await.unwrap_err();
    assert_eq!(status.code(), Code::InvalidArgument, "{status:?}");
    assert!(status.message().contains("`open.max_frames`"), "{status:?}");
    assert!(status.message().contains("memory budget"), "{status:?}");

    let small = |frames: u32| v1::SessionOpen {
        max_frames: frames,
        ..open_message(&emb)
    };
    // Chunks per session.
    let mut client = Client::start(&server).await;
    let opened = client.open(small(100)).await.unwrap();
    assert_eq!(opened.limits.unwrap().memory_bytes, hundred);
    client.chunk(rows(0, 2), false).await.unwrap();
    client.chunk(rows(1, 3), false).await.unwrap();
    let status = client.chunk(rows(2, 4), false).await.unwrap_err();
    assert_eq!(status.code(), Code::InvalidArgument, "{status:?}");
    assert!(status.message().contains("`chunk`"), "{status:?}");
    assert!(status.message().contains("limit of chunks"), "{status:?}");
    drop(client);
    wait_open_count(&open, 0).await;

    // Memory: a second 100-frame session does not fit while the first is open.
    let mut first = Client::start(&server).await;
    first.open(small(100)).await.unwrap();
    let mut second = Client::start(&server).await;
    let status = second.open(small(100)).await.unwrap_err();
    assert_eq!(status.code(), Code::ResourceExhausted, "{status:?}");
    assert!(status.message().contains("memory budget"), "{status:?}");
    assert!(status.metadata().get("retry-after").is_some());

    // Open sessions per server: two are open, a third is refused.
    let mut second = Client::start(&server).await;
    second.open(small(4)).await.unwrap();
    let mut third = Client::start(&server).await;
    let status = third.open(small(4)).await.unwrap_err();
    assert_eq!(status.code(), Code::ResourceExhausted, "{status:?}");
    assert!(
        status.message().contains("open imagination sessions"),
        "{status:?}"
    );
    drop(first);

    // Frames per session: 4 frames hold one chunk of 3 rows, not a second one.
    second.chunk(rows(0, 3), false).await.unwrap();
    let status = second.chunk(rows(2, 5), false).await.unwrap_err();
    assert_eq!(status.code(), Code::InvalidArgument, "{status:?}");
    assert!(
        status.message().contains("`chunk.actions.values`"),
        "{status:?}"
    );
    assert!(status.message().contains("to 5 frames"), "{status:?}");
    assert!(status.message().contains("limit of 4"), "{status:?}");
    drop(second);
    wait_open_count(&open, 0).await;

    // The continuation rule, a one-row chunk, a chunk before open, a bad max_frames.
    let mut client = Client::start(&server).await;
    let status = client.chunk(rows(0, 2), false).await.unwrap_err();
    assert_eq!(status.code(), Code::InvalidArgument, "{status:?}");
    assert!(status.message().contains("must be `open`"), "{status:?}");
    let mut client = Client::start(&server).await;
    let status = client.open(small(1)).await.unwrap_err();
    assert!(status.message().contains("`open.max_frames`"), "{status:?}");
    let mut client = Client::start(&server).await;
    client.open(small(10)).await.unwrap();
    client.chunk(rows(0, 3), false).await.unwrap();
    let status = client.chunk(rows(1, 3), false).await.unwrap_err();
    assert_eq!(status.code(), Code::InvalidArgument, "{status:?}");
    assert!(status.message().contains("row 0 must equal"), "{status:?}");
    let mut client = Client::start(&server).await;
    client.open(small(10)).await.unwrap();
    let status = client.chunk(rows(0, 1), false).await.unwrap_err();
    assert!(
        status.message().contains("needs 2..=256 rows"),
        "{status:?}"
    );
    // Scores need an evaluator.
    let mut client = Client::start(&server).await;
    client.open(small(10)).await.unwrap();
    let status = client.chunk(rows(0, 2), true).await.unwrap_err();
    assert_eq!(status.code(), Code::Unavailable, "{status:?}");

    // Idle time: past the limit the session ends, naming it, and its place is free.
    let mut client = Client::start(&server).await;
    client.open(small(10)).await.unwrap();
    tokio::time::sleep(Duration::from_millis(600)).await;
    let status = client.answer().await.unwrap_err();
    assert_eq!(status.code(), Code::ResourceExhausted, "{status:?}");
    assert!(status.message().contains("idle"), "{status:?}");
    assert!(status.message().contains("400 ms"), "{status:?}");
    drop(client);
    wait_open_count(&open, 0).await;
    server.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_client_that_disconnects_frees_its_session_at_once() {
    let checkpoint = tempfile::tempdir().unwrap();
    write_tiny_pixel_world_model(checkpoint.path());
    let emb = Embodiments::load(&bundled_robots_dir()).unwrap();
    let config = SessionConfig {
        open: OpenSessions::new(1),
        ..SessionConfig::default()
    };
    let open = config.open.clone();
    let budget = MemoryBudget::new(1 << 30);
    let server = start(
        pixel_handle(checkpoint.path(), Some(budget.clone())),
        None,
        &emb,
        config,
    )
    .await;
    let mut client = Client::start(&server).await;
    client.open(open_message(&emb)).await.unwrap();
    client.chunk(rows(0, 3), false).await.unwrap();
    assert_eq!(open.count(), 1);
    assert!(budget.in_use() > 0);
    // Drop both halves of the call without `close`: the client goes away.
    drop(client);
    wait_open_count(&open, 0).await;
    assert_eq!(budget.in_use(), 0, "the session's memory is released");
    // The one place is free again.
    let mut client = Client::start(&server).await;
    client.open(open_message(&emb)).await.unwrap();
    // Ending the request stream without `close` ends the session too.
    client.tx = None;
    assert!(client.rx.next().await.is_none());
    wait_open_count(&open, 0).await;
    server.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_dit_continues_from_its_kv_cache_and_equals_one_rollout() {
    let checkpoint = tempfile::tempdir().unwrap();
    write_tiny_world_model(checkpoint.path());
    let emb = Embodiments::load(&bundled_robots_dir()).unwrap();
    let config = SessionConfig::default();
    let open = config.open.clone();
    let handle = WorldModelHandle::load(checkpoint.path(), &WorldModelQueueConfig::default())
        .expect("load the tiny DiT checkpoint");
    let server = start(handle, None, &emb, config).await;

    // Two chunks of 4 new rows each (one latent frame each): rows 0-4 and 4-8.
    let mut client = Client::start(&server).await;
    client.open(open_message(&emb)).await.unwrap();
    let first = client.chunk(rows(0, 5), false).await.unwrap();
    let second = client.chunk(rows(4, 9), false).await.unwrap();
    assert_eq!(
        (first.frames.len(), first.first_frame_index),
        (4, 1),
        "a chunk returns its new frames"
    );
    assert_eq!((second.frames.len(), second.first_frame_index), (4, 5));
    // A chunk whose new rows do not fill whole latent frames is refused by name.
    let status = client.chunk(rows(8, 11), false).await.unwrap_err();
    assert_eq!(status.code(), Code::InvalidArgument, "{status:?}");
    assert!(
        status.message().contains("chunk.actions.values"),
        "{status:?}"
    );
    assert!(status.message().contains("multiple of 4"), "{status:?}");
    drop(client);
    wait_open_count(&open, 0).await;
    let session_frames: Vec<Vec<u8>> = first.frames.iter().chain(&second.frames).map(raw).collect();

    // One GenerateRollouts of the concatenated rows gives the same frames.
    let rollout = one_rollout(&server, &emb, rows(0, 9)).await;
    assert_eq!(rollout.len(), 9);
    assert_eq!(
        rollout[1..],
        session_frames[..],
        "a DiT session equals one rollout"
    );
    server.shutdown().await.unwrap();
}
