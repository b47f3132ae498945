//! Balanced interactive serving (`pelican serve --workers`): a coordinator without models sends
//! each SelectAction (and GenerateRollouts) whole to one of two workers, answers exactly what a
//! worker answers for the same request, keeps answering when a worker goes away (the failed call is sent to the other,
//! the dead worker leaves the rotation), refuses with UNAVAILABLE naming the workers when none is
//! healthy, and stops the worker's work when the caller goes away. (That the client's deadline
//! goes with the call is a unit test of `pelican_server::remote`.)

use std::sync::Arc;
use std::time::Duration;

use pelican_embodiment::registry::bundled_robots_dir;
use pelican_engine::backend::BackendConfig;
use pelican_engine::embodiment::Embodiments;
use pelican_engine::evaluator::{EvaluatorHandle, EvaluatorQueueConfig};
use pelican_engine::world_model::{WorldModelHandle, WorldModelQueueConfig, load_backbone};
use pelican_proto::v1;
use pelican_proto::v1::rollouts_client::RolloutsClient;
use pelican_proto::v1::selection_client::SelectionClient;
use pelican_server::{Backends, ServerConfig};
use pelican_tests::TestServer;
use pelican_tests::fixtures::{
    ROWS, select_request, tiny_evaluator_paths, write_tiny_heads, write_tiny_world_model,
};
use pelican_tests::gate::GatedBackbone;
use tonic::Code;

/// Writes the models every worker loads (workers of one pool serve the same models).
fn write_models(dir: &std::path::Path) {
    std::fs::create_dir_all(dir.join("world_model")).unwrap();
    write_tiny_world_model(&dir.join("world_model"));
    std::fs::create_dir_all(dir.join("heads")).unwrap();
    write_tiny_heads(&dir.join("heads"));
}

async fn worker(dir: &std::path::Path) -> TestServer {
    let checkpoint = dir.join("world_model");
    let heads = dir.join("heads");
    TestServer::start_with(
        ServerConfig::default(),
        Backends {
            world_model: Some(
                WorldModelHandle::load(&checkpoint, &WorldModelQueueConfig::default()).unwrap(),
            ),
            evaluator: Some(
                EvaluatorHandle::load(
                    &tiny_evaluator_paths(&heads),
                    &EvaluatorQueueConfig::default(),
                )
                .unwrap(),
            ),
            embodiments: Some(Embodiments::load(&bundled_robots_dir()).unwrap()),
        },
    )
    .await
}

fn request(emb: &Embodiments, seed: u64) -> v1::SelectActionRequest {
    select_request(emb, 3, ROWS, seed)
}

/// Waits until the coordinator's Selection health says `serving`.
async fn wait_health(addr: std::net::SocketAddr, serving: bool) {
    let channel = tonic::transport::Channel::from_shared(format!("http://{addr}"))
        .unwrap()
        .connect()
        .await
        .unwrap();
    let mut health = tonic_health::pb::health_client::HealthClient::new(channel);
    let want = if serving {
        tonic_health::pb::health_check_response::ServingStatus::Serving
    } else {
        tonic_health::pb::health_check_response::ServingStatus::NotServing
    } as i32;
    for _ in 0..100 {
        let status = health
            .check(tonic_health::pb::HealthCheckRequest {
                service: v1::selection_server::SERVICE_NAME.into(),
            })
            .await
            .map(|r| r.into_inner().status);
        if status.is_ok_and(|s| s == want) {
            return;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    panic!("the coordinator's Selection health never became {serving}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn calls_go_to_healthy_workers_and_survive_one_going_away() {
    let models = tempfile::tempdir().unwrap();
    write_models(models.path());
    let w1 = worker(models.path()).await;
    let w2 = worker(models.path()).await;
    let emb = Embodiments::load(&bundled_robots_dir()).unwrap();
    let coordinator = TestServer::start_with(
        ServerConfig {
            workers: vec![w1.addr.to_string(), w2.addr.to_string()],
            ..ServerConfig::default()
        },
        Backends::default(),
    )
    .await;
    wait_health(coordinator.addr, true).await;

    // What a worker answers directly is what the coordinator answers.
    let mut direct = SelectionClient::new(w1.channel().await);
    let want = direct
        .select_action(request(&emb, 7))
        .await
        .unwrap()
        .into_inner();
    let mut client = SelectionClient::new(coordinator.channel().await);
    for _ in 0..4 {
        let got = client
            .select_action(request(&emb, 7))
            .await
            .unwrap()
            .into_inner();
        assert_eq!(got.chosen_index, want.chosen_index);
        assert_eq!(got.candidates, want.candidates);
    }

    // GenerateRollouts streams through the coordinator the same frames as from a worker.
    let rollouts = v1::GenerateRolloutsRequest {
        candidates: select_request(&emb, 2, ROWS, 21).candidates,
        initial_frame: select_request(&emb, 1, ROWS, 21).initial_frame,
        instruction: select_request(&emb, 1, ROWS, 21).instruction,
        robot: "franka_panda".into(),
        camera: select_request(&emb, 1, ROWS, 21).camera,
        seed: 21,
        ..Default::default()
    };
    let frames = |mut stream: tonic::Streaming<v1::RolloutCandidate>| async move {
        let mut all = Vec::new();
        while let Some(candidate) = stream.message().await.unwrap() {
            all.push((candidate.candidate_index, candidate.frames));
        }
        all.sort_by_key(|(i, _)| *i);
        all
    };
    let mut direct_rollouts = RolloutsClient::new(w1.channel().await);
    let want = frames(
        direct_rollouts
            .generate_rollouts(rollouts.clone())
            .await
            .unwrap()
            .into_inner(),
    )
    .await;
    let mut coordinator_rollouts = RolloutsClient::new(coordinator.channel().await);
    let got = frames(
        coordinator_rollouts
            .generate_rollouts(rollouts)
            .await
            .unwrap()
            .into_inner(),
    )
    .await;
    assert_eq!(got.len(), 2);
    assert_eq!(got, want);

    // Worker 1 goes away: every call still answers (a call sent to it is sent to worker 2).
    w1.shutdown().await.unwrap();
    for seed in 0..6 {
        let answer = client.select_action(request(&emb, 100 + seed)).await;
        assert!(answer.is_ok(), "call {seed} failed: {answer:?}");
    }

    // No worker left: UNAVAILABLE naming the workers, once health notices.
    w2.shutdown().await.unwrap();
    wait_health(coordinator.addr, false).await;
    let error = client.select_action(request(&emb, 9)).await.unwrap_err();
    assert_eq!(error.code(), Code::Unavailable, "{error:?}");
    assert!(error.message().contains("no healthy worker"), "{error:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_caller_that_goes_away_stops_the_work_on_the_worker() {
    let models = tempfile::tempdir().unwrap();
    write_models(models.path());
    // The worker's world model holds every job at a gate before it starts.
    let backbone = load_backbone(
        &models.path().join("world_model"),
        &BackendConfig::default(),
        8,
    )
    .unwrap();
    let (gated, gate) = GatedBackbone::new(backbone, 0);
    let gate = Arc::new(gate);
    let emb = Embodiments::load(&bundled_robots_dir()).unwrap();
    let worker = TestServer::start_with(
        ServerConfig::default(),
        Backends {
            world_model: Some(
                WorldModelHandle::start(Box::new(gated), &WorldModelQueueConfig::default())
                    .unwrap(),
            ),
            evaluator: Some(
                EvaluatorHandle::load(
                    &tiny_evaluator_paths(&models.path().join("heads")),
                    &EvaluatorQueueConfig::default(),
                )
                .unwrap(),
            ),
            embodiments: Some(emb.clone()),
        },
    )
    .await;
    let coordinator = TestServer::start_with(
        ServerConfig {
            workers: vec![worker.addr.to_string()],
            ..ServerConfig::default()
        },
        Backends::default(),
    )
    .await;
    wait_health(coordinator.addr, true).await;
    let mut client = SelectionClient::new(coordinator.channel().await);
    let call = tokio::spawn(async move { client.select_action(request(&emb, 5)).await });
    // The job reached the worker's model thread; then the caller goes away.
    gate.wait_entered().await;
    call.abort();
    assert!(call.await.unwrap_err().is_cancelled());
    // Give the resets time to travel caller -> coordinator -> worker, then let the job go on.
    tokio::time::sleep(Duration::from_millis(500)).await;
    gate.open();
    let control = gate.clone();
    let cancelled = tokio::task::spawn_blocking(move || control.cancelled_at_release())
        .await
        .unwrap();
    assert!(
        cancelled,
        "the worker kept working for a caller that had gone"
    );
}
