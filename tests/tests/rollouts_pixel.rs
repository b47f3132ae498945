//! End-to-end: `Rollouts.GenerateRollouts` on a tiny random pixel-space world model
//! (`pelican_tests::fixtures::write_tiny_pixel_world_model`): the second backbone behind the
//! same handle, chosen by the checkpoint's `config.json`; and graceful shutdown draining a
//! rollout that is in flight.

use futures::StreamExt;
use pelican_embodiment::registry::bundled_robots_dir;
use pelican_engine::backend::BackendConfig;
use pelican_engine::embodiment::Embodiments;
use pelican_engine::world_model::{WorldModelHandle, WorldModelQueueConfig, load_backbone};
use pelican_proto::v1;
use pelican_proto::v1::rollouts_client::RolloutsClient;
use pelican_tests::TestServer;
use pelican_tests::fixtures::{
    SIZE, TASKS, initial_frame, panda_trajectory, small_camera, write_tiny_pixel_world_model,
};
use pelican_tests::gate::GatedBackbone;
use tonic::Code;

fn request(emb: &Embodiments, candidates: usize, rows: usize) -> v1::GenerateRolloutsRequest {
    v1::GenerateRolloutsRequest {
        initial_frame: Some(initial_frame(SIZE)),
        instruction: TASKS[0].into(),
        robot: "franka_panda".into(),
        camera: Some(small_camera(emb)),
        candidates: (0..candidates).map(|m| panda_trajectory(m, rows)).collect(),
        seed: 3,
        frame_format: v1::ImageFormat::RawRgb8 as i32,
        sampling_steps: 0,
    }
}

async fn generate(
    client: &mut RolloutsClient<tonic::transport::Channel>,
    request: v1::GenerateRolloutsRequest,
) -> Result<Vec<(u32, Vec<Vec<u8>>)>, tonic::Status> {
    let mut stream = client.generate_rollouts(request).await?.into_inner();
    let mut out = Vec::new();
    while let Some(candidate) = stream.next().await {
        let candidate = candidate?;
        assert_eq!(candidate.models.len(), 1, "a pixel model has no tokenizer");
        assert_eq!(candidate.models[0].component, "world_model");
        let frames = candidate
            .frames
            .into_iter()
            .map(|f| match f.data {
                Some(v1::image::Data::Raw(raw)) => {
                    assert_eq!((raw.width, raw.height), (SIZE, SIZE));
                    raw.rgb8
                }
                other => panic!("expected raw frames, got {other:?}"),
            })
            .collect();
        out.push((candidate.candidate_index, frames));
    }
    out.sort_by_key(|c| c.0);
    Ok(out)
}

#[tokio::test]
async fn the_pixel_backbone_streams_rollouts_steered_by_the_actions() {
    let checkpoint = tempfile::tempdir().unwrap();
    write_tiny_pixel_world_model(checkpoint.path());
    let emb = Embodiments::load(&bundled_robots_dir()).unwrap();
    let handle = WorldModelHandle::load(checkpoint.path(), &WorldModelQueueConfig::default())
        .expect("load the tiny pixel checkpoint");
    let server = TestServer::start_rollouts(handle, emb.clone()).await;
    let mut client = RolloutsClient::new(server.channel().await);

    // Any row count from 2 works (one frame per step); frame 0 is the initial frame itself.
    for rows in [2, 3, 5] {
        let out = generate(&mut client, request(&emb, 3, rows)).await.unwrap();
        assert_eq!(out.iter().map(|c| c.0).collect::<Vec<_>>(), vec![0, 1, 2]);
        let Some(v1::image::Data::Raw(first)) = initial_frame(SIZE).data else {
            unreachable!()
        };
        for (_, frames) in &out {
            assert_eq!(frames.len(), rows);
            assert_eq!(frames[0], first.rgb8, "frame 0 is the initial frame");
            assert_ne!(
                frames[rows - 1],
                first.rgb8,
                "the model predicts, not copies"
            );
        }
        assert_ne!(
            out[0].1[rows - 1],
            out[2].1[rows - 1],
            "different actions, different rollouts"
        );
    }
    // Deterministic: the same request gives the same frames.
    let a = generate(&mut client, request(&emb, 2, 5)).await.unwrap();
    let b = generate(&mut client, request(&emb, 2, 5)).await.unwrap();
    assert_eq!(a, b);

    // The model takes only its own frame size; a single row is not a rollout.
    let mut bad = request(&emb, 1, 5);
    bad.initial_frame = Some(initial_frame(SIZE / 2));
    let status = generate(&mut client, bad).await.unwrap_err();
    assert_eq!(status.code(), Code::InvalidArgument, "{status:?}");
    assert!(status.message().contains("`initial_frame`"), "{status:?}");
    let status = generate(&mut client, request(&emb, 1, 1))
        .await
        .unwrap_err();
    assert_eq!(status.code(), Code::InvalidArgument, "{status:?}");
    server.shutdown().await.unwrap();
}

#[tokio::test]
async fn shutdown_drains_calls_in_flight() {
    let checkpoint = tempfile::tempdir().unwrap();
    write_tiny_pixel_world_model(checkpoint.path());
    let emb = Embodiments::load(&bundled_robots_dir()).unwrap();
    let queue = WorldModelQueueConfig::default();
    let inner = load_backbone(
        checkpoint.path(),
        &BackendConfig::default(),
        queue.max_batch,
    );
    let (backbone, gate) = GatedBackbone::new(inner.unwrap(), 0);
    let gate = std::sync::Arc::new(gate);
    let handle = WorldModelHandle::start(Box::new(backbone), &queue).unwrap();
    let mut server = TestServer::start_rollouts(handle, emb.clone()).await;
    let mut client = RolloutsClient::new(server.channel().await);
    let call = tokio::spawn(async move { generate(&mut client, request(&emb, 3, 4)).await });

    // The call reached the model thread; it cannot finish before the gate opens.
    gate.wait_entered().await;
    server.signal_shutdown();
    tokio::task::yield_now().await;
    assert!(!call.is_finished(), "the gated call is still in flight");

    gate.open();
    let out = call
        .await
        .unwrap()
        .expect("the in-flight call completes during shutdown");
    assert_eq!(out.iter().map(|c| c.0).collect::<Vec<_>>(), vec![0, 1, 2]);
    assert!(out.iter().all(|(_, frames)| frames.len() == 4));
    server.join().await.unwrap();
}
