//! The server-wide memory budget (issue: a 50 KB GenerateRollouts with a 1024x1024 camera took
//! the server from 0.3 to 3 GB): each request's working memory is computed from its shapes
//! before any work and admitted against the budget; what can never fit is INVALID_ARGUMENT
//! naming the fields and the budget, what does not fit now RESOURCE_EXHAUSTED with a retry
//! hint, and the memory comes back when the call ends.

use std::io::Cursor;
use std::sync::Arc;

use futures::StreamExt;
use pelican_embodiment::registry::bundled_robots_dir;
use pelican_engine::backend::BackendConfig;
use pelican_engine::embodiment::Embodiments;
use pelican_engine::memory::MemoryBudget;
use pelican_engine::world_model::{WorldModelHandle, WorldModelQueueConfig, load_backbone};
use pelican_proto::v1;
use pelican_proto::v1::rollouts_client::RolloutsClient;
use pelican_server::services::rollouts::rollouts_request;
use pelican_tests::TestServer;
use pelican_tests::fixtures::{
    ROWS, SIZE, TASKS, initial_frame, panda_trajectory, small_camera, write_tiny_world_model,
};
use pelican_tests::gate::GatedBackbone;
use tonic::Code;

fn request(emb: &Embodiments, candidates: usize) -> v1::GenerateRolloutsRequest {
    v1::GenerateRolloutsRequest {
        initial_frame: Some(initial_frame(SIZE)),
        instruction: TASKS[0].into(),
        robot: "franka_panda".into(),
        camera: Some(small_camera(emb)),
        candidates: (0..candidates).map(|m| panda_trajectory(m, ROWS)).collect(),
        seed: 1,
        frame_format: v1::ImageFormat::RawRgb8 as i32,
        sampling_steps: 0,
    }
}

/// The hostile client's case: a 1024x1024 camera and a matching PNG first frame (a few KB on
/// the wire), one candidate.
fn big_camera_request(emb: &Embodiments) -> v1::GenerateRolloutsRequest {
    let side = 1024;
    let mut camera = small_camera(emb);
    let k = f64::from(side) / f64::from(SIZE);
    let i = camera.intrinsics.as_mut().unwrap();
    (i.fx, i.fy, i.cx, i.cy) = (i.fx * k, i.fy * k, i.cx * k, i.cy * k);
    (i.width, i.height) = (side, side);
    let mut png = Vec::new();
    image::RgbImage::from_pixel(side, side, image::Rgb([90, 120, 150]))
        .write_to(&mut Cursor::new(&mut png), image::ImageFormat::Png)
        .unwrap();
    v1::GenerateRolloutsRequest {
        initial_frame: Some(v1::Image {
            data: Some(v1::image::Data::Encoded(png)),
        }),
        camera: Some(camera),
        ..request(emb, 1)
    }
}

async fn collect(
    client: &mut RolloutsClient<tonic::transport::Channel>,
    request: v1::GenerateRolloutsRequest,
) -> Result<usize, tonic::Status> {
    let mut stream = client.generate_rollouts(request).await?.into_inner();
    let mut n = 0;
    while let Some(candidate) = stream.next().await {
        candidate?;
        n += 1;
    }
    Ok(n)
}

/// Waits until every permit is back (the server drops a finished stream just after the
/// client has read its end).
async fn released(budget: &MemoryBudget) {
    for _ in 0..2000 {
        if budget.in_use() == 0 {
            return;
        }
        tokio::time::sleep(std::time::Duration::from_millis(5)).await;
    }
    panic!(
        "{} bytes still admitted after the calls ended",
        budget.in_use()
    );
}

#[tokio::test]
async fn requests_are_admitted_against_the_memory_budget_from_their_shapes() {
    let checkpoint = tempfile::tempdir().unwrap();
    write_tiny_world_model(checkpoint.path());
    let emb = Embodiments::load(&bundled_robots_dir()).unwrap();
    let backbone = load_backbone(checkpoint.path(), &BackendConfig::default(), 8).unwrap();
    // A budget that holds one two-candidate request but not two.
    let (valid, _) = rollouts_request(&emb, request(&emb, 2)).unwrap();
    let one = backbone.limits().memory_cost(&valid).bytes;
    let budget = MemoryBudget::new(one * 3 / 2);
    let (gated, gate) = GatedBackbone::new(backbone, 0);
    let gate = Arc::new(gate);
    let handle = WorldModelHandle::start(
        Box::new(gated),
        &WorldModelQueueConfig {
            memory: Some(budget.clone()),
            ..Default::default()
        },
    )
    .unwrap();
    let server = TestServer::start_rollouts(handle, emb.clone()).await;
    let mut client = RolloutsClient::new(server.channel().await);

    // What can never fit is refused before any work, naming the fields and the budget.
    let status = collect(&mut client, big_camera_request(&emb))
        .await
        .unwrap_err();
    assert_eq!(status.code(), Code::InvalidArgument, "{status:?}");
    let message = status.message();
    assert!(message.starts_with("`candidates`"), "{message}");
    assert!(
        message.contains("1 candidates x 5 frames of 1024x1024 pixels (`camera`)")
            && message.contains("--memory-budget"),
        "{message}"
    );
    assert_eq!(budget.in_use(), 0, "nothing was admitted");

    // One request holds its memory while the model works on it (held at the gate)...
    let mut first_client = client.clone();
    let first = tokio::spawn({
        let r = request(&emb, 2);
        async move { collect(&mut first_client, r).await }
    });
    gate.wait_entered().await;
    assert!(budget.in_use() >= one, "{} in use", budget.in_use());
    // ...so a second that fits the budget but not what is left is turned away for now.
    let status = collect(&mut client, request(&emb, 2)).await.unwrap_err();
    assert_eq!(status.code(), Code::ResourceExhausted, "{status:?}");
    assert!(status.message().contains("memory budget"), "{status:?}");
    assert!(status.metadata().get("retry-after").is_some());

    // When the first call ends its memory comes back and the same request is admitted.
    gate.open();
    assert_eq!(first.await.unwrap().unwrap(), 2);
    released(&budget).await;
    let second = tokio::spawn({
        let mut c = client.clone();
        let r = request(&emb, 2);
        async move { collect(&mut c, r).await }
    });
    gate.wait_entered().await;
    gate.open();
    assert_eq!(second.await.unwrap().unwrap(), 2);
    released(&budget).await;
    server.shutdown().await.unwrap();
}
