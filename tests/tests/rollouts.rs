//! End-to-end: `Rollouts.GenerateRollouts` on a tiny random world-model checkpoint built here
//! (a `DitConfig::tiny()` DiT with unified 28-d actions and a fitted `PatchTokenizer`).

use std::path::Path;
use std::time::Instant;

use candle_core::{Device, Tensor};
use futures::StreamExt;
use pelican_embodiment::CameraSpec;
use pelican_embodiment::registry::bundled_robots_dir;
use pelican_engine::EngineError;
use pelican_engine::embodiment::Embodiments;
use pelican_engine::validation::FieldPath;
use pelican_engine::world_model::{
    RolloutsInput, TASKS_FILE, TOKENIZER_DIR, ValidGenerateRollouts, WorldModelHandle,
    WorldModelQueueConfig,
};
use pelican_models::tokenizer::PatchTokenizer;
use pelican_models::tokenizer::patch::PatchTokenizerConfig;
use pelican_models::world_model::{DitConfig, Params, WorldModel};
use pelican_proto::v1;
use pelican_proto::v1::rollouts_client::RolloutsClient;
use pelican_server::{Backends, ServerConfig};
use pelican_tests::TestServer;
use tonic::Code;
use tonic_health::pb::HealthCheckRequest;
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::health_client::HealthClient;

const SIZE: u32 = 64;
const ROWS: usize = 5;
const TASKS: [&str; 3] = ["pick up the cube", "open the drawer", "push the block"];

/// Writes a random tiny checkpoint with the layout `WorldModelHandle::load` reads.
fn write_checkpoint(dir: &Path) {
    let mut cfg = DitConfig::tiny();
    let action = cfg.action.as_mut().expect("tiny has action values");
    action.action_dim = 28;
    action.delta_scale = vec![1.0; 28];
    let model = WorldModel::new(&cfg, &Params::new(3, &Device::Cpu)).expect("tiny model");
    // Random values everywhere, so zero-initialised pathways (FiLM, context, AdaLN) act on
    // the output as after training.
    {
        let data = model.params().varmap().data().lock().expect("varmap");
        for var in data.values() {
            let noise = Tensor::randn(0f32, 0.05, var.dims(), &Device::Cpu).expect("noise");
            var.set(&(var.as_tensor() + noise).expect("add"))
                .expect("set");
        }
    }
    pelican_models::train::save_model(dir, &model).expect("save the model");
    std::fs::write(dir.join(TASKS_FILE), serde_json_tasks()).expect("tasks.json");
    let videos: Vec<Tensor> = (0..3)
        .map(|_| {
            Tensor::rand(
                -1f32,
                1f32,
                (1, 3, ROWS, SIZE as usize, SIZE as usize),
                &Device::Cpu,
            )
            .expect("video")
        })
        .collect();
    let tokenizer = PatchTokenizer::fit(
        PatchTokenizerConfig {
            latent_channels: cfg.latent_channels,
            ..PatchTokenizerConfig::default()
        },
        &videos,
    )
    .expect("fit the tokenizer");
    tokenizer
        .save(&dir.join(TOKENIZER_DIR))
        .expect("save the tokenizer");
}

fn serde_json_tasks() -> String {
    let quoted: Vec<String> = TASKS.iter().map(|t| format!("\"{t}\"")).collect();
    format!("[{}]", quoted.join(", "))
}

/// The Panda's first registry camera scaled to SIZE x SIZE pixels.
fn small_camera(emb: &Embodiments) -> v1::Camera {
    let robot = emb.registry().get("franka_panda").unwrap();
    let spec: CameraSpec = robot.cameras().values().next().unwrap().spec().clone();
    let (sx, sy) = (
        f64::from(SIZE) / f64::from(spec.width),
        f64::from(SIZE) / f64::from(spec.height),
    );
    v1::Camera {
        registry_name: String::new(),
        intrinsics: Some(v1::CameraIntrinsics {
            fx: spec.fx * sx,
            fy: spec.fy * sy,
            cx: spec.cx * sx,
            cy: spec.cy * sy,
            width: SIZE,
            height: SIZE,
        }),
        t_cam: spec.t_cam,
        distortion: spec.distortion.unwrap_or_default(),
    }
}

/// Panda rows in URDF joint order; candidate `m` sweeps joints 1 and 4 at its own speed
/// (joint 4 stays below its upper limit -0.07 for up to 5 rows).
fn panda_trajectory(m: usize, rows: usize) -> v1::ActionTrajectory {
    let values = (0..rows)
        .flat_map(|t| {
            let s = t as f64 * 0.05 * (1 + m % 8) as f64;
            [s, -0.3, 0.0, -2.0 + s, 0.0, 1.8, 0.8, 0.03]
        })
        .collect();
    v1::ActionTrajectory {
        layout: v1::ActionLayout::UrdfJointOrder as i32,
        row_width: 8,
        values,
        clamp_to_limits: false,
    }
}

fn initial_frame(size: u32) -> v1::Image {
    v1::Image {
        data: Some(v1::image::Data::Raw(v1::RawImage {
            width: size,
            height: size,
            rgb8: (0..size * size * 3).map(|i| (i % 251) as u8).collect(),
        })),
    }
}

fn request(emb: &Embodiments, candidates: usize, seed: u64) -> v1::GenerateRolloutsRequest {
    v1::GenerateRolloutsRequest {
        initial_frame: Some(initial_frame(SIZE)),
        instruction: TASKS[1].into(),
        robot: "franka_panda".into(),
        camera: Some(small_camera(emb)),
        candidates: (0..candidates).map(|m| panda_trajectory(m, ROWS)).collect(),
        seed,
        format: v1::ImageFormat::RawRgb8 as i32,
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
    let server = TestServer::start_with(
        ServerConfig::default(),
        Backends {
            world_model: Some(handle),
            embodiments: Some(emb.clone()),
            ..Backends::default()
        },
    )
    .await;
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

    // PNG frames decode to the raw ones.
    let mut png = request(&emb, 1, 7);
    png.format = v1::ImageFormat::Png as i32;
    let mut stream = client.generate_rollouts(png).await.unwrap().into_inner();
    let first = stream.next().await.unwrap().unwrap();
    assert!(stream.next().await.is_none());
    let Some(v1::image::Data::Encoded(bytes)) = &first.frames[ROWS - 1].data else {
        panic!("expected PNG frames");
    };
    let decoded = image::load_from_memory(bytes).unwrap().to_rgb8();
    assert_eq!(decoded.into_raw(), a[0].1[ROWS - 1].rgb8);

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
