//! Labels stay bounded and refusals are classified by code; the layer's recording is checked
//! end to end through a real server and a scrape (tests/tests/metrics.rs).

use super::*;

#[test]
fn served_methods_get_their_labels_and_other_paths_one_label() {
    assert_eq!(
        labels_of("/pelican.v1.Selection/SelectAction"),
        ("pelican.v1.Selection", "SelectAction")
    );
    assert_eq!(
        labels_of("/pelican.v1.Evaluation/WatchEvaluation"),
        ("pelican.v1.Evaluation", "WatchEvaluation")
    );
    assert_eq!(
        labels_of("/grpc.health.v1.Health/Check"),
        ("grpc.health.v1.Health", "Check")
    );
    assert_eq!(
        labels_of("/grpc.reflection.v1.ServerReflection/ServerReflectionInfo"),
        (
            "grpc.reflection.v1.ServerReflection",
            "ServerReflectionInfo"
        )
    );
    for path in [
        "/pelican.v1.Selection/Nope",
        "/x/y",
        "/",
        "/../../etc/passwd",
    ] {
        assert_eq!(labels_of(path), ("unknown", "unknown"), "{path}");
    }
}

#[test]
fn every_service_of_the_api_is_known() {
    let services: std::collections::BTreeSet<&str> =
        known_methods().values().map(|(s, _)| *s).collect();
    for service in [
        "pelican.v1.Embodiments",
        "pelican.v1.Rollouts",
        "pelican.v1.Evaluator",
        "pelican.v1.Selection",
        "pelican.v1.Evaluation",
        "pelican.v1.Imagination",
    ] {
        assert!(services.contains(service), "{service} in {services:?}");
    }
}

#[test]
fn refusals_are_named_by_reason() {
    assert_eq!(refusal_reason(Code::ResourceExhausted), Some("overloaded"));
    assert_eq!(refusal_reason(Code::InvalidArgument), Some("invalid"));
    assert_eq!(refusal_reason(Code::OutOfRange), Some("invalid"));
    assert_eq!(
        refusal_reason(Code::Unauthenticated),
        Some("unauthenticated")
    );
    assert_eq!(refusal_reason(Code::Unavailable), Some("unavailable"));
    for taken in [
        Code::Ok,
        Code::NotFound,
        Code::FailedPrecondition,
        Code::DeadlineExceeded,
        Code::Cancelled,
        Code::Internal,
    ] {
        assert_eq!(refusal_reason(taken), None, "{taken:?}");
    }
    assert_eq!(code_label(Code::Ok), "OK");
    assert_eq!(code_label(Code::InvalidArgument), "InvalidArgument");
}

#[test]
fn buckets_span_a_millisecond_to_a_minute_in_order() {
    assert_eq!(LATENCY_BUCKETS[0], 0.001);
    assert_eq!(*LATENCY_BUCKETS.last().unwrap(), 60.0);
    assert!(LATENCY_BUCKETS.windows(2).all(|w| w[0] < w[1]));
    assert!(BATCH_BUCKETS.windows(2).all(|w| w[0] < w[1]));
}
