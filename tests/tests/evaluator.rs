//! End-to-end: `Evaluator.ScoreRollouts` served from the tiny Qwen3-VL fixture checkpoint (whose
//! forward pass is proven against transformers in pelican-models), called through the
//! generated client; the RPC's scores equal the library's on the same frames.

use candle_core::{DType, Device};
use pelican_engine::evaluator::{EvaluatorHandle, EvaluatorQueueConfig};
use pelican_models::evaluator::heads::ScoreOverrides;
use pelican_models::evaluator::{Checklist, Evaluator, EvaluatorConfig, RgbFrame};
use pelican_proto::v1;
use pelican_proto::v1::evaluator_client::EvaluatorClient;
use pelican_server::{Backends, ServerConfig};
use pelican_tests::TestServer;
use pelican_tests::fixtures::{
    tiny_evaluator_dir, tiny_evaluator_paths as paths, write_tiny_heads as write_heads,
};
use tonic::Code;
use tonic_health::pb::HealthCheckRequest;
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::health_client::HealthClient;

/// A synthetic `frames`-frame video of 40x32 frames: a square that moves right.
fn video(frames: usize, shade: u8) -> Vec<RgbFrame> {
    (0..frames)
        .map(|t| {
            let (w, h) = (40usize, 32usize);
            let mut data = vec![shade / 4; w * h * 3];
            for y in 10..20 {
                for x in (2 + t)..(12 + t).min(w) {
                    let i = (y * w + x) * 3;
                    data[i] = shade;
                    data[i + 1] = 255 - shade;
                    data[i + 2] = 90;
                }
            }
            RgbFrame::new(w, h, data).unwrap()
        })
        .collect()
}

fn wire(video: &[RgbFrame]) -> v1::Video {
    v1::Video {
        frames: video
            .iter()
            .map(|f| v1::Image {
                data: Some(v1::image::Data::Raw(v1::RawImage {
                    width: f.width as u32,
                    height: f.height as u32,
                    rgb8: f.data.clone(),
                })),
            })
            .collect(),
        fps: 10.0,
    }
}

const INSTRUCTION: &str = "put the red cube on the plate";

fn checklist() -> Checklist {
    Checklist {
        success: vec!["the cube rests on the plate".into()],
        failure: vec!["the cube falls off the table".into()],
    }
}

#[tokio::test]
async fn score_rollouts_serves_the_loaded_evaluator() {
    let heads = tempfile::tempdir().unwrap();
    write_heads(heads.path());
    let handle = EvaluatorHandle::load(&paths(heads.path()), &EvaluatorQueueConfig::default())
        .expect("load the fixture evaluator");
    let server = TestServer::start_with(
        ServerConfig::default(),
        Backends {
            evaluator: Some(handle),
            ..Backends::default()
        },
    )
    .await;
    let channel = server.channel().await;

    let status = HealthClient::new(channel.clone())
        .check(HealthCheckRequest {
            service: "pelican.v1.Evaluator".into(),
        })
        .await
        .unwrap()
        .into_inner()
        .status;
    assert_eq!(status, ServingStatus::Serving as i32);

    let videos = [video(20, 200), video(24, 60)];
    let mut client = EvaluatorClient::new(channel);
    let reply = client
        .score_rollouts(v1::ScoreRolloutsRequest {
            videos: videos.iter().map(|v| wire(v)).collect(),
            instruction: INSTRUCTION.into(),
            checklist: Some(v1::Checklist {
                success_criteria: checklist().success,
                failure_modes: checklist().failure,
            }),
            lambda: Some(0.25),
            tau_succ: None,
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(reply.scores.len(), 2);
    assert_eq!(reply.lambda, 0.25);
    assert_eq!(reply.tau_succ, 0.5);
    assert_eq!(reply.model.as_ref().unwrap().sha256.len(), 64);

    // The same frames through the library directly.
    let direct = Evaluator::load(
        &tiny_evaluator_dir().join("model"),
        Some(&tiny_evaluator_dir().join("adapter")),
        heads.path(),
        EvaluatorConfig::default(),
        DType::F32,
        &Device::Cpu,
    )
    .unwrap()
    .score(
        &videos,
        INSTRUCTION,
        &checklist(),
        &ScoreOverrides {
            lambda: Some(0.25),
            tau_succ: None,
        },
    )
    .unwrap();
    for (wire, lib) in reply.scores.iter().zip(&direct) {
        for (a, b) in [
            (wire.q, lib.q),
            (wire.p, lib.p),
            (wire.a, lib.a),
            (wire.u, lib.u),
        ] {
            assert!((a - b).abs() <= 1e-6, "rpc {wire:?} vs library {lib:?}");
        }
        assert_eq!(wire.success, lib.z);
        let u = wire.a * (wire.q + 0.25 * (1.0 - wire.q) * wire.p);
        assert!((u - wire.u).abs() <= 1e-9);
        for v in [wire.q, wire.p, wire.a] {
            assert!((0.0..=1.0).contains(&v));
        }
    }
    // Different videos get different scores (the model looks at the frames).
    assert_ne!(reply.scores[0].q, reply.scores[1].q);

    // Invalid input names the field.
    let err = client
        .score_rollouts(v1::ScoreRolloutsRequest {
            videos: vec![wire(&videos[0][..1])],
            instruction: INSTRUCTION.into(),
            ..Default::default()
        })
        .await
        .unwrap_err();
    assert_eq!(err.code(), Code::InvalidArgument);
    assert!(
        err.message().starts_with("`videos[0].frames`"),
        "{}",
        err.message()
    );
    let err = client
        .score_rollouts(v1::ScoreRolloutsRequest {
            videos: vec![wire(&videos[0])],
            instruction: INSTRUCTION.into(),
            tau_succ: Some(f64::NAN),
            ..Default::default()
        })
        .await
        .unwrap_err();
    assert_eq!(err.code(), Code::InvalidArgument);
    assert!(err.message().starts_with("`tau_succ`"), "{}", err.message());
    server.shutdown().await.unwrap();
}

#[tokio::test]
async fn score_rollouts_without_evaluator_is_unavailable() {
    let server = TestServer::start(ServerConfig::default()).await;
    let err = EvaluatorClient::new(server.channel().await)
        .score_rollouts(v1::ScoreRolloutsRequest::default())
        .await
        .unwrap_err();
    assert_eq!(err.code(), Code::Unavailable);
    assert!(err.message().contains("--evaluator"), "{}", err.message());
    server.shutdown().await.unwrap();
}
