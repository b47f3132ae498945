//! End-to-end: a real server on 127.0.0.1:0, called through the generated clients.

use pelican_proto::v1;
use pelican_proto::v1::evaluation_client::EvaluationClient;
use pelican_server::ServerConfig;
use pelican_tests::TestServer;
use tonic::Code;
use tonic_health::pb::HealthCheckRequest;
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::health_client::HealthClient;

fn policy(name: &str, estimated: f64, reference: f64) -> v1::PolicyOutcomes {
    v1::PolicyOutcomes {
        name: name.into(),
        estimated_success_rate: estimated,
        reference_success_rate: reference,
        ..Default::default()
    }
}

fn five_policies() -> Vec<v1::PolicyOutcomes> {
    let estimated = [0.2, 0.4, 0.6, 0.8, 0.9];
    let reference = [0.25, 0.35, 0.7, 0.65, 0.95];
    (0..5)
        .map(|i| policy(&format!("ckpt_{i}"), estimated[i], reference[i]))
        .collect()
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol
}

#[tokio::test]
async fn health_reports_backends_that_are_loaded() {
    let server = TestServer::start(ServerConfig::default()).await;
    let mut health = HealthClient::new(server.channel().await);
    let status = |service: &str| HealthCheckRequest {
        service: service.into(),
    };
    let evaluation = health.check(status("pelican.v1.Evaluation")).await.unwrap();
    assert_eq!(
        evaluation.into_inner().status,
        ServingStatus::Serving as i32
    );
    for model_service in [
        "pelican.v1.Rollouts",
        "pelican.v1.Evaluator",
        "pelican.v1.Selection",
        "pelican.v1.Imagination",
    ] {
        let reply = health.check(status(model_service)).await.unwrap();
        assert_eq!(
            reply.into_inner().status,
            ServingStatus::NotServing as i32,
            "{model_service}"
        );
    }
    let unknown = health.check(status("pelican.v1.Nope")).await.unwrap_err();
    assert_eq!(unknown.code(), Code::NotFound);
    server.shutdown().await.unwrap();
}

#[tokio::test]
async fn reflection_lists_every_service() {
    use tonic_reflection::pb::v1::ServerReflectionRequest;
    use tonic_reflection::pb::v1::server_reflection_client::ServerReflectionClient;
    use tonic_reflection::pb::v1::server_reflection_request::MessageRequest;
    use tonic_reflection::pb::v1::server_reflection_response::MessageResponse;

    let server = TestServer::start(ServerConfig::default()).await;
    let mut client = ServerReflectionClient::new(server.channel().await);
    let request = ServerReflectionRequest {
        host: String::new(),
        message_request: Some(MessageRequest::ListServices(String::new())),
    };
    let mut replies = client
        .server_reflection_info(tokio_stream::iter(vec![request]))
        .await
        .unwrap()
        .into_inner();
    let reply = replies.message().await.unwrap().expect("one reply");
    let Some(MessageResponse::ListServicesResponse(list)) = reply.message_response else {
        panic!("unexpected reflection reply: {reply:?}");
    };
    let names: Vec<String> = list.service.into_iter().map(|s| s.name).collect();
    for expected in [
        "pelican.v1.Embodiments",
        "pelican.v1.Rollouts",
        "pelican.v1.Evaluator",
        "pelican.v1.Selection",
        "pelican.v1.Evaluation",
        "pelican.v1.Imagination",
        "grpc.health.v1.Health",
    ] {
        assert!(
            names.iter().any(|n| n == expected),
            "{expected} missing from {names:?}"
        );
    }
    server.shutdown().await.unwrap();
}

#[tokio::test]
async fn rank_policies_matches_scipy() {
    let server = TestServer::start(ServerConfig::default()).await;
    let mut client = EvaluationClient::new(server.channel().await);
    let reply = client
        .rank_policies(v1::RankPoliciesRequest {
            policies: five_policies(),
            bootstrap: None,
        })
        .await
        .unwrap()
        .into_inner();
    let metrics = reply.metrics.unwrap();
    // scipy 1.17: pearsonr, spearmanr, kendalltau of the same vectors.
    let pearson = metrics.pearson.unwrap();
    assert!(
        close(pearson.value, 0.9381929100634516, 1e-9),
        "{pearson:?}"
    );
    assert!(
        close(pearson.p_value, 0.018273571949946648, 1e-6),
        "{pearson:?}"
    );
    let spearman = metrics.spearman.unwrap();
    assert!(close(spearman.value, 0.9, 1e-9), "{spearman:?}");
    assert!(
        close(spearman.p_value, 0.03738607346849874, 1e-6),
        "{spearman:?}"
    );
    let kendall = metrics.kendall.unwrap();
    assert!(close(kendall.value, 0.8, 1e-9), "{kendall:?}");
    // Exact null distribution: 5 of 120 permutations have at most one inversion.
    assert!(
        close(kendall.p_value, 2.0 * 5.0 / 120.0, 1e-9),
        "{kendall:?}"
    );
    // Policies 2 and 3 are swapped: each is charged |0.7 - 0.65|; mean over 5 policies.
    assert!(close(metrics.mmrv, 0.02, 1e-12), "{}", metrics.mmrv);
    assert!(close(metrics.mae_pp, 8.0, 1e-9), "{}", metrics.mae_pp);
    assert!(metrics.intervals.is_none());
    assert_eq!(reply.policies.len(), 5);
    assert_eq!(reply.policies[4].estimated_rank, 1.0);
    assert_eq!(reply.policies[2].reference_rank, 2.0);
    server.shutdown().await.unwrap();
}

#[tokio::test]
async fn rank_policies_reports_undefined_as_absent_and_intervals_with_outcomes() {
    let server = TestServer::start(ServerConfig::default()).await;
    let mut client = EvaluationClient::new(server.channel().await);
    // Constant estimates: correlations are undefined, not 0.
    let reply = client
        .rank_policies(v1::RankPoliciesRequest {
            policies: vec![
                policy("a", 0.5, 0.2),
                policy("b", 0.5, 0.6),
                policy("c", 0.5, 0.9),
            ],
            bootstrap: None,
        })
        .await
        .unwrap()
        .into_inner();
    let metrics = reply.metrics.unwrap();
    assert!(metrics.pearson.is_none() && metrics.spearman.is_none() && metrics.kendall.is_none());

    // Per-condition outcomes: rates come from them, intervals and Wilson bounds appear.
    let outcomes = [
        vec![0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0],
        vec![1.0, 0.0, 1.0, 0.0, 1.0, 0.0, 1.0, 0.0],
        vec![1.0, 1.0, 1.0, 0.0, 1.0, 1.0, 1.0, 1.0],
    ];
    let policies = outcomes
        .iter()
        .zip([0.2, 0.5, 0.9])
        .enumerate()
        .map(|(i, (o, r))| v1::PolicyOutcomes {
            name: format!("p{i}"),
            reference_success_rate: r,
            estimated_outcomes: o.clone(),
            ..Default::default()
        })
        .collect();
    let request = v1::RankPoliciesRequest {
        policies,
        bootstrap: Some(v1::BootstrapOptions {
            resamples: 500,
            confidence: 0.9,
            seed: 11,
        }),
    };
    let first = client
        .rank_policies(request.clone())
        .await
        .unwrap()
        .into_inner();
    let second = client.rank_policies(request).await.unwrap().into_inner();
    assert_eq!(first, second, "seeded bootstrap is deterministic");
    let intervals = first.metrics.unwrap().intervals.unwrap();
    assert_eq!(intervals.resamples, 500);
    assert_eq!(intervals.confidence, 0.9);
    let mae = intervals.mae_pp.unwrap().interval.unwrap();
    assert!(mae.lower <= mae.upper);
    assert!(close(first.policies[0].estimated_success_rate, 0.25, 1e-12));
    let wilson = first.policies[0].estimated_wilson.unwrap();
    assert!(wilson.lower > 0.0 && wilson.lower < 0.25 && wilson.upper > 0.25);
    server.shutdown().await.unwrap();
}

async fn rank_error(
    client: &mut EvaluationClient<tonic::transport::Channel>,
    policies: Vec<v1::PolicyOutcomes>,
) -> tonic::Status {
    client
        .rank_policies(v1::RankPoliciesRequest {
            policies,
            bootstrap: None,
        })
        .await
        .expect_err("request must be rejected")
}

#[tokio::test]
async fn invalid_rank_requests_name_the_field_and_limit() {
    let server = TestServer::start(ServerConfig::default()).await;
    let mut client = EvaluationClient::new(server.channel().await);

    let status = rank_error(&mut client, vec![]).await;
    assert_eq!(status.code(), Code::InvalidArgument);
    assert_eq!(
        status.message(),
        "`policies`: needs at least 2 entries, got 0"
    );

    let status = rank_error(
        &mut client,
        vec![policy("a", 0.1, 0.2), policy("b", 1.5, 0.3)],
    )
    .await;
    assert_eq!(status.code(), Code::InvalidArgument);
    assert_eq!(
        status.message(),
        "`policies[1].estimated_success_rate`: must be within [0, 1], got 1.5"
    );

    let status = rank_error(
        &mut client,
        vec![policy("a", 0.1, f64::NAN), policy("b", 0.2, 0.3)],
    )
    .await;
    assert_eq!(status.code(), Code::InvalidArgument);
    assert!(
        status
            .message()
            .starts_with("`policies[0].reference_success_rate`"),
        "{}",
        status.message()
    );
    assert!(status.message().contains("finite"), "{}", status.message());

    let status = rank_error(
        &mut client,
        vec![policy("a", 0.1, -0.01), policy("b", 0.2, 0.3)],
    )
    .await;
    assert_eq!(status.code(), Code::InvalidArgument);
    assert!(status.message().contains("[0, 1]"), "{}", status.message());

    // Length mismatch of per-condition outcomes between policies.
    let mut a = policy("a", 0.0, 0.2);
    a.estimated_outcomes = vec![1.0, 0.0, 1.0];
    let mut b = policy("b", 0.0, 0.4);
    b.estimated_outcomes = vec![1.0, 0.0];
    let status = rank_error(&mut client, vec![a.clone(), b]).await;
    assert_eq!(status.code(), Code::InvalidArgument);
    assert!(
        status
            .message()
            .starts_with("`policies[1].estimated_outcomes`"),
        "{}",
        status.message()
    );
    assert!(
        status.message().contains("same number of conditions"),
        "{}",
        status.message()
    );

    // Outcomes for some policies only.
    let status = rank_error(&mut client, vec![a, policy("b", 0.3, 0.4)]).await;
    assert_eq!(status.code(), Code::InvalidArgument);
    assert!(
        status.message().contains("every policy or for none"),
        "{}",
        status.message()
    );

    // Outcome outside [0, 1].
    let mut c = policy("c", 0.0, 0.2);
    c.estimated_outcomes = vec![1.0, 2.0];
    let mut d = policy("d", 0.0, 0.4);
    d.estimated_outcomes = vec![1.0, 0.0];
    let status = rank_error(&mut client, vec![c, d]).await;
    assert_eq!(
        status.message(),
        "`policies[0].estimated_outcomes[1]`: must be within [0, 1], got 2"
    );
    server.shutdown().await.unwrap();
}

#[tokio::test]
async fn rpcs_without_backend_answer_unavailable_naming_the_component() {
    let server = TestServer::start(ServerConfig::default()).await;
    let channel = server.channel().await;
    let status = v1::selection_client::SelectionClient::new(channel.clone())
        .select_action(v1::SelectActionRequest::default())
        .await
        .unwrap_err();
    // Selection is built; without both model backends it is unavailable, naming the flags.
    assert_eq!(status.code(), Code::Unavailable);
    assert!(
        status.message().contains("Best-of-N selection")
            && status.message().contains("--world-model")
            && status.message().contains("--evaluator"),
        "{}",
        status.message()
    );
    let status = v1::rollouts_client::RolloutsClient::new(channel.clone())
        .generate_rollouts(v1::GenerateRolloutsRequest::default())
        .await
        .unwrap_err();
    // Rollouts is built; without a checkpoint it is unavailable, naming the flag.
    assert_eq!(status.code(), Code::Unavailable);
    assert!(
        status.message().contains("--world-model DIR"),
        "{}",
        status.message()
    );
    // Evaluation runs are built: a request without a suite is refused by name.
    let status = EvaluationClient::new(channel)
        .start_evaluation(v1::StartEvaluationRequest::default())
        .await
        .unwrap_err();
    assert_eq!(status.code(), Code::InvalidArgument, "{}", status.message());
    assert!(status.message().contains("suite"), "{}", status.message());
    server.shutdown().await.unwrap();
}

#[tokio::test]
async fn messages_above_the_limit_are_refused() {
    let server = TestServer::start(ServerConfig {
        max_message_bytes: 1024,
        ..ServerConfig::default()
    })
    .await;
    let mut client = EvaluationClient::new(server.channel().await);
    let policies = (0..200)
        .map(|i| policy(&format!("policy_{i:04}"), 0.5, 0.5))
        .collect();
    let status = client
        .rank_policies(v1::RankPoliciesRequest {
            policies,
            bootstrap: None,
        })
        .await
        .unwrap_err();
    // tonic refuses an oversized message before any handler runs, with OUT_OF_RANGE and a
    // message that names the size and the limit.
    assert_eq!(status.code(), Code::OutOfRange, "{status:?}");
    assert!(
        status.message().contains("the limit is: 1024 bytes"),
        "{}",
        status.message()
    );
    server.shutdown().await.unwrap();
}

#[tokio::test]
async fn bearer_tokens_guard_every_call_but_health() {
    let server = TestServer::start(ServerConfig {
        auth_tokens: pelican_server::auth::Tokens::from_list("ci-token-1,ci-token-2", "test")
            .unwrap(),
        ..ServerConfig::default()
    })
    .await;
    let channel = server.channel().await;
    let request = || v1::RankPoliciesRequest {
        policies: five_policies(),
        bootstrap: None,
    };
    let with_header = |value: Option<&str>| {
        let mut r = tonic::Request::new(request());
        if let Some(v) = value {
            r.metadata_mut().insert("authorization", v.parse().unwrap());
        }
        r
    };
    let mut client = EvaluationClient::new(channel.clone());
    let mut messages = Vec::new();
    for header in [
        None,
        Some("Bearer wrong"),
        Some("Basic ci-token-1"),
        Some("Bearer ci-token-"),
    ] {
        let status = client.rank_policies(with_header(header)).await.unwrap_err();
        assert_eq!(status.code(), Code::Unauthenticated, "{header:?}");
        messages.push(status.message().to_string());
    }
    // One message whatever failed, so callers learn nothing about which part was wrong.
    assert!(
        messages
            .iter()
            .all(|m| m == pelican_server::auth::UNAUTHENTICATED_MESSAGE)
    );
    for token in ["Bearer ci-token-1", "Bearer ci-token-2"] {
        let reply = client
            .rank_policies(with_header(Some(token)))
            .await
            .unwrap();
        assert_eq!(reply.into_inner().policies.len(), 5);
    }
    // Health checks need no token.
    let health = HealthClient::new(channel)
        .check(HealthCheckRequest {
            service: "pelican.v1.Evaluation".into(),
        })
        .await
        .unwrap();
    assert_eq!(health.into_inner().status, ServingStatus::Serving as i32);
    server.shutdown().await.unwrap();
}
