//! End-to-end: the Prometheus endpoint of a real server, scraped over HTTP after a few calls
//! (issue #19, item 7). Request latency per RPC and stage latency are histograms with buckets
//! (they used to be summaries, which cannot be aggregated), the call counts match the calls
//! made, and the queue-depth gauge and the admitted / refused counters are exported.
//!
//! Its own test binary: the metrics recorder is global and can be installed once per process.

use std::collections::BTreeMap;
use std::io::{Read, Write};
use std::net::SocketAddr;
use std::time::{Duration, Instant};

use pelican_engine::evaluator::{EvaluatorHandle, EvaluatorQueueConfig};
use pelican_proto::v1;
use pelican_proto::v1::evaluator_client::EvaluatorClient;
use pelican_server::{Backends, ServerConfig};
use pelican_tests::TestServer;
use pelican_tests::fixtures::{tiny_evaluator_paths, write_tiny_heads};
use tonic::Code;

/// A 20-frame 40x32 video (the evaluator samples 16 frames).
fn video() -> v1::Video {
    let (w, h) = (40u32, 32u32);
    v1::Video {
        frames: (0..20u8)
            .map(|t| v1::Image {
                data: Some(v1::image::Data::Raw(v1::RawImage {
                    width: w,
                    height: h,
                    rgb8: vec![t.wrapping_mul(11); (w * h * 3) as usize],
                })),
            })
            .collect(),
        fps: 10.0,
    }
}

fn request(video: v1::Video) -> v1::ScoreRolloutsRequest {
    v1::ScoreRolloutsRequest {
        videos: vec![video],
        instruction: "pick up the cube".into(),
        ..Default::default()
    }
}

/// A free loopback port for the exporter (it binds the address itself, so it cannot be told
/// to take port 0 and report back).
fn free_addr() -> SocketAddr {
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    listener.local_addr().unwrap()
}

/// `GET /metrics` over HTTP/1.0 (no chunked encoding), retried while the exporter starts.
fn scrape(addr: SocketAddr) -> String {
    let until = Instant::now() + Duration::from_secs(30);
    loop {
        match std::net::TcpStream::connect(addr) {
            Ok(mut stream) => {
                stream
                    .write_all(b"GET /metrics HTTP/1.0\r\nHost: localhost\r\n\r\n")
                    .unwrap();
                let mut text = String::new();
                stream.read_to_string(&mut text).unwrap();
                assert!(text.starts_with("HTTP/1."), "{text}");
                assert!(text.contains(" 200 "), "{text}");
                return text;
            }
            Err(e) if Instant::now() < until => {
                eprintln!("exporter not up yet: {e}");
                std::thread::sleep(Duration::from_millis(50));
            }
            Err(e) => panic!("cannot reach the metrics endpoint {addr}: {e}"),
        }
    }
}

/// The samples of metric `name`: (labels, value), from Prometheus text lines
/// `name{k="v",...} value`.
fn samples(text: &str, name: &str) -> Vec<(BTreeMap<String, String>, f64)> {
    let mut out = Vec::new();
    for line in text.lines() {
        let Some(rest) = line.strip_prefix(name) else {
            continue;
        };
        let (labels, value) = match rest.strip_prefix('{') {
            Some(rest) => {
                let (labels, value) = rest.split_once('}').expect("closed label set");
                (labels, value)
            }
            None if rest.starts_with(' ') => ("", rest),
            None => continue, // another metric whose name starts with this one
        };
        let labels = labels
            .split("\",")
            .filter(|kv| !kv.is_empty())
            .map(|kv| {
                let (k, v) = kv.split_once("=\"").expect("k=\"v\"");
                (k.to_string(), v.trim_end_matches('"').to_string())
            })
            .collect();
        out.push((labels, value.trim().parse().expect("a number")));
    }
    out
}

fn has(labels: &BTreeMap<String, String>, want: &[(&str, &str)]) -> bool {
    want.iter()
        .all(|(k, v)| labels.get(*k).map(String::as_str) == Some(*v))
}

fn value(text: &str, name: &str, want: &[(&str, &str)]) -> Option<f64> {
    let found: Vec<f64> = samples(text, name)
        .into_iter()
        .filter(|(l, _)| has(l, want))
        .map(|(_, v)| v)
        .collect();
    assert!(found.len() <= 1, "{name} {want:?} matches {found:?}");
    found.first().copied()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn metrics_export_histograms_with_buckets_per_rpc_and_stage() {
    let heads = tempfile::tempdir().unwrap();
    write_tiny_heads(heads.path());
    let evaluator = EvaluatorHandle::load(
        &tiny_evaluator_paths(heads.path()),
        &EvaluatorQueueConfig::default(),
    )
    .unwrap();
    let metrics_addr = free_addr();
    let server = TestServer::start_with(
        ServerConfig {
            metrics_addr: Some(metrics_addr),
            ..ServerConfig::default()
        },
        Backends {
            evaluator: Some(evaluator),
            ..Backends::default()
        },
    )
    .await;
    let mut client = EvaluatorClient::new(server.channel().await);
    const CALLS: usize = 3;
    for _ in 0..CALLS {
        client.score_rollouts(request(video())).await.unwrap();
    }
    let mut short = video();
    short.frames.truncate(1);
    let err = client.score_rollouts(request(short)).await.unwrap_err();
    assert_eq!(err.code(), Code::InvalidArgument);

    let text = tokio::task::spawn_blocking(move || scrape(metrics_addr))
        .await
        .unwrap();
    let rpc = [
        ("service", "pelican.v1.Evaluator"),
        ("method", "ScoreRollouts"),
    ];
    let ok = [rpc[0], rpc[1], ("code", "OK")];

    // Request latency: one bucket line per bound, cumulative, +Inf = the calls made.
    let buckets: Vec<(String, f64)> = samples(&text, "pelican_grpc_request_seconds_bucket")
        .into_iter()
        .filter(|(l, _)| has(l, &ok))
        .map(|(l, v)| (l["le"].clone(), v))
        .collect();
    assert_eq!(
        buckets.len(),
        pelican_server::rpc_metrics::LATENCY_BUCKETS.len() + 1,
        "{buckets:?}\n{text}"
    );
    assert!(buckets.iter().any(|(le, _)| le == "0.001"), "{buckets:?}");
    assert!(buckets.iter().any(|(le, _)| le == "60"), "{buckets:?}");
    assert!(buckets.windows(2).all(|w| w[0].1 <= w[1].1), "{buckets:?}");
    let inf = buckets.iter().find(|(le, _)| le == "+Inf").unwrap().1;
    assert_eq!(inf, CALLS as f64, "{text}");
    assert_eq!(
        value(&text, "pelican_grpc_request_seconds_count", &ok),
        Some(CALLS as f64)
    );
    let invalid = [rpc[0], rpc[1], ("code", "InvalidArgument"), ("le", "+Inf")];
    assert_eq!(
        value(&text, "pelican_grpc_request_seconds_bucket", &invalid),
        Some(1.0),
        "{text}"
    );
    assert!(
        !text
            .lines()
            .any(|l| l.starts_with("pelican_grpc_request_seconds{") && l.contains("quantile=")),
        "latency must not be a summary:\n{text}"
    );

    // Stage latency: the evaluator's batches, bucketed too.
    let stage = samples(&text, "pelican_stage_seconds_bucket");
    assert!(
        stage
            .iter()
            .any(|(l, v)| has(l, &[("stage", "evaluator"), ("le", "+Inf")]) && *v >= 1.0),
        "{text}"
    );

    // Admission: every good call admitted, the bad one refused as invalid; the queue is empty
    // again once every call has its answer.
    assert_eq!(
        value(&text, "pelican_admitted_total", &rpc),
        Some(CALLS as f64),
        "{text}"
    );
    let refused = [rpc[0], rpc[1], ("reason", "invalid")];
    assert_eq!(
        value(&text, "pelican_refused_total", &refused),
        Some(1.0),
        "{text}"
    );
    assert_eq!(
        value(&text, "pelican_queue_depth", &[("component", "evaluator")]),
        Some(0.0),
        "{text}"
    );
    server.shutdown().await.unwrap();
}
