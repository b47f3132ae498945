//! End-to-end: `Rollouts.GenerateRollouts` on the tiny random world-model checkpoint of
//! `pelican_tests::fixtures` (a `DitConfig::tiny()` DiT with unified 28-d actions and a fitted
//! `PatchTokenizer`).

use std::time::Instant;

use futures::StreamExt;
use pelican_embodiment::registry::bundled_robots_dir;
use pelican_engine::EngineError;
use pelican_engine::embodiment::Embodiments;
use pelican_engine::validation::FieldPath;
use pelican_engine::world_model::{
    RolloutsInput, ValidGenerateRollouts, WorldModelHandle, WorldModelQueueConfig,
};
use pelican_proto::v1;
use pelican_proto::v1::rollouts_client::RolloutsClient;
use pelican_server::{Backends, ServerConfig};
use pelican_tests::TestServer;
use pelican_tests::fixtures::{
    ROWS, SIZE, TASKS, initial_frame, panda_trajectory, small_camera,
    write_tiny_world_model as write_checkpoint,
};
use tonic::Code;
use tonic_health::pb::HealthCheckRequest;
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::health_client::HealthClient;

fn request(emb: &Embodiments, candidates: usize, seed: u64) -> v1::GenerateRolloutsRequest {
    v1::GenerateRolloutsRequest {
        initial_frame: Some(initial_frame(SIZE)),
        instruction: TASKS[1].into(),
        robot: "franka_panda".into(),
        camera: Some(small_camera(emb)),
        candidates: (0..candidates).map(|m| panda_trajectory(m, ROWS)).collect(),
        seed,
        frame_format: v1::ImageFormat::RawRgb8 as i32,
        sampling_steps: 0,
    }
}

/// grpc.health.v1 status of the Rollouts service.
async fn rollouts_health(channel: &tonic::transport::Channel) -> i32 {
    HealthClient::new(channel.clone())
        .check(HealthCheckRequest {
            service: "pelican.v1.Rollouts".into(),
        })
        .await
        .unwrap()
        .into_inner()
        .status
}

/// Candidates of one call, sorted by index: (index, frames as raw RGB8).
async fn generate(
    client: &mut RolloutsClient<tonic::transport::Channel>,
    request: v1::GenerateRolloutsRequest,
) -> Result<Vec<(u32, Vec<v1::RawImage>)>, tonic::Status> {
    let mut stream = client.generate_rollouts(request).await?.into_inner();
    let mut out = Vec::new();
    while let Some(candidate) = stream.next().await {
        let candidate = candidate?;
        assert_eq!(
            candidate.models.len(),
            2,
            "world model and tokenizer versions"
        );
        let timings = candidate.timings.expect("timings");
        assert!(timings.rollout_ms > 0.0 && timings.total_ms >= timings.rollout_ms);
        let frames = candidate
            .frames
            .into_iter()
            .map(|f| match f.data {
                Some(v1::image::Data::Raw(raw)) => raw,
                other => panic!("expected raw frames, got {other:?}"),
            })
            .collect();
        out.push((candidate.candidate_index, frames));
    }
    out.sort_by_key(|c| c.0);
    Ok(out)
}

fn assert_invalid(result: Result<Vec<(u32, Vec<v1::RawImage>)>, tonic::Status>, field: &str) {
    let status = result.expect_err("the request is invalid");
    assert_eq!(status.code(), Code::InvalidArgument, "{status:?}");
    assert!(
        status.message().contains(&format!("`{field}`")),
        "expected `{field}` in {:?}",
        status.message()
    );
}

#[tokio::test]
async fn generate_rollouts_streams_every_candidate() {
    let checkpoint = tempfile::tempdir().unwrap();
    write_checkpoint(checkpoint.path());
    let emb = Embodiments::load(&bundled_robots_dir()).unwrap();
    let handle = WorldModelHandle::load(checkpoint.path(), &WorldModelQueueConfig::default())
        .expect("load the tiny checkpoint");
    let server = TestServer::start_rollouts(handle, emb.clone()).await;
    let channel = server.channel().await;
    let health = rollouts_health(&channel).await;
    assert_eq!(health, ServingStatus::Serving as i32);

    let mut client = RolloutsClient::new(channel);
    let a = generate(&mut client, request(&emb, 3, 7)).await.unwrap();
    assert_eq!(a.iter().map(|c| c.0).collect::<Vec<_>>(), vec![0, 1, 2]);
    for (_, frames) in &a {
        assert_eq!(frames.len(), ROWS, "one frame per action row");
        for f in frames {
            assert_eq!((f.width, f.height), (SIZE, SIZE));
            assert_eq!(f.rgb8.len(), (SIZE * SIZE * 3) as usize);
        }
    }
    assert_ne!(
        a[0].1[ROWS - 1].rgb8,
        a[1].1[ROWS - 1].rgb8,
        "actions steer the rollout"
    );
    let b = generate(&mut client, request(&emb, 3, 7)).await.unwrap();
    assert_eq!(a, b, "same seed, same frames");
    let c = generate(&mut client, request(&emb, 3, 8)).await.unwrap();
    assert_ne!(
        a[0].1[ROWS - 1].rgb8,
        c[0].1[ROWS - 1].rgb8,
        "another seed, other frames"
    );

    // PNG frames decode to the raw ones of the same request. (A candidate's frames are not
    // compared across batches of other sizes: the batched GEMMs may round differently.)
    let raw = generate(&mut client, request(&emb, 1, 7)).await.unwrap();
    let mut png = request(&emb, 1, 7);
    png.frame_format = v1::ImageFormat::Png as i32;
    let mut stream = client.generate_rollouts(png).await.unwrap().into_inner();
    let first = stream.next().await.unwrap().unwrap();
    assert!(stream.next().await.is_none());
    let Some(v1::image::Data::Encoded(bytes)) = &first.frames[ROWS - 1].data else {
        panic!("expected PNG frames");
    };
    let decoded = image::load_from_memory(bytes).unwrap().to_rgb8();
    assert_eq!(decoded.into_raw(), raw[0].1[ROWS - 1].rgb8);

    let mut bad = request(&emb, 2, 0);
    bad.candidates[1] = panda_trajectory(1, ROWS + 4);
    assert_invalid(generate(&mut client, bad).await, "candidates[1].values");
    let mut bad = request(&emb, 2, 0);
    bad.candidates = vec![panda_trajectory(0, 4), panda_trajectory(1, 4)];
    assert_invalid(generate(&mut client, bad).await, "candidates[0].values");
    let mut bad = request(&emb, 1, 0);
    bad.initial_frame = Some(initial_frame(SIZE / 2));
    assert_invalid(generate(&mut client, bad).await, "initial_frame");
    let mut bad = request(&emb, 1, 0);
    bad.instruction = "fold the towel".into();
    assert_invalid(generate(&mut client, bad).await, "instruction");
    assert_invalid(
        generate(&mut client, request(&emb, 0, 0)).await,
        "candidates",
    );
    assert_invalid(
        generate(&mut client, request(&emb, 33, 0)).await,
        "candidates",
    );
    let mut bad = request(&emb, 1, 0);
    bad.candidates[0].values[3] = 0.5; // Panda joint 4 must stay below 0
    assert_invalid(generate(&mut client, bad).await, "candidates[0].values");
    server.shutdown().await.unwrap();
}

#[tokio::test]
async fn generate_rollouts_without_a_world_model_is_unavailable() {
    let emb = Embodiments::load(&bundled_robots_dir()).unwrap();
    let server = TestServer::start_with(
        ServerConfig::default(),
        Backends {
            embodiments: Some(emb.clone()),
            ..Backends::default()
        },
    )
    .await;
    let channel = server.channel().await;
    let health = rollouts_health(&channel).await;
    assert_eq!(health, ServingStatus::NotServing as i32);
    let status = generate(&mut RolloutsClient::new(channel), request(&emb, 1, 0))
        .await
        .unwrap_err();
    assert_eq!(status.code(), Code::Unavailable);
    assert!(
        status.message().contains("--world-model DIR"),
        "{}",
        status.message()
    );
    server.shutdown().await.unwrap();
}

/// The engine's validated request for `request(emb, candidates, seed)`.
fn valid_request(emb: &Embodiments, candidates: usize, seed: u64) -> ValidGenerateRollouts {
    let wire = request(emb, candidates, seed);
    let camera_field = FieldPath::root("camera");
    let frame = image::RgbImage::from_raw(
        SIZE,
        SIZE,
        (0..SIZE * SIZE * 3).map(|i| (i % 251) as u8).collect(),
    )
    .unwrap();
    ValidGenerateRollouts::new(
        emb,
        RolloutsInput {
            initial_frame: frame,
            instruction: wire.instruction,
            robot: wire.robot,
            camera: pelican_server::convert::camera(&camera_field, wire.camera.unwrap()).unwrap(),
            candidates: wire
                .candidates
                .into_iter()
                .map(pelican_server::convert::trajectory)
                .collect(),
            seed,
            sampling_steps: 0,
        },
    )
    .unwrap()
}

#[tokio::test]
async fn deadlines_and_dropped_streams_stop_a_request() {
    let checkpoint = tempfile::tempdir().unwrap();
    write_checkpoint(checkpoint.path());
    let emb = Embodiments::load(&bundled_robots_dir()).unwrap();
    let handle = WorldModelHandle::load(
        checkpoint.path(),
        &WorldModelQueueConfig {
            capacity: 2,
            max_batch: 1,
            ..Default::default()
        },
    )
    .unwrap();
    let mut expired = handle
        .generate(valid_request(&emb, 2, 0), Some(Instant::now()))
        .unwrap();
    let first = expired.next().await.expect("one message");
    assert!(
        matches!(first, Err(EngineError::DeadlineExceeded { .. })),
        "{first:?}"
    );
    assert!(expired.next().await.is_none(), "nothing after the error");

    // A client that goes away after the first candidate; the thread moves on to the next
    // request, which gets the same frames as a request on its own.
    let mut abandoned = handle.generate(valid_request(&emb, 32, 5), None).unwrap();
    let one = abandoned.next().await.unwrap().unwrap();
    drop(abandoned);
    let mut fresh = handle.generate(valid_request(&emb, 1, 5), None).unwrap();
    let again = fresh.next().await.unwrap().unwrap();
    assert!(fresh.next().await.is_none());
    assert_eq!(one.index, 0);
    assert_eq!(again.index, 0);
    assert_eq!(
        one.frames, again.frames,
        "candidate 0 does not depend on the others"
    );
    assert!(*handle.health().borrow(), "the model thread is still up");
}
