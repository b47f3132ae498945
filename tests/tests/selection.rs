//! End-to-end: `Selection.SelectAction` on the tiny world-model checkpoint and the tiny
//! evaluator fixture. Selection must equal GenerateRollouts followed by ScoreRollouts on the
//! same frames, choose by the rule, answer repeats from the cache, and refuse bad input by name.

use futures::StreamExt;
use pelican_embodiment::registry::bundled_robots_dir;
use pelican_engine::embodiment::Embodiments;
use pelican_engine::evaluator::{EvaluatorHandle, EvaluatorQueueConfig};
use std::sync::Arc;

use pelican_engine::backend::BackendConfig;
use pelican_engine::world_model::{
    WorldModelBackbone, WorldModelHandle, WorldModelQueueConfig, load_backbone,
};
use pelican_proto::v1;
use pelican_proto::v1::evaluator_client::EvaluatorClient;
use pelican_proto::v1::rollouts_client::RolloutsClient;
use pelican_proto::v1::selection_client::SelectionClient;
use pelican_server::{Backends, ServerConfig};
use pelican_tests::TestServer;
use pelican_tests::fixtures::{
    ROWS, SIZE, TASKS, checklist, initial_frame, panda_trajectory, select_request, small_camera,
    tiny_evaluator_paths, write_tiny_heads, write_tiny_world_model,
};
use pelican_tests::gate::{GateControl, GatedBackbone};
use tonic::Code;

struct Fixture {
    server: TestServer,
    emb: Embodiments,
    _dirs: (tempfile::TempDir, tempfile::TempDir),
}

async fn start(world_model_batch: usize) -> Fixture {
    start_gated(world_model_batch, None).await.0
}

/// The fixture, its world model held by a [`GatedBackbone`] that lets `pass` candidates of
/// each job through before waiting at the gate, when `pass` is given.
async fn start_gated(
    world_model_batch: usize,
    pass: Option<usize>,
) -> (Fixture, Option<Arc<GateControl>>) {
    let checkpoint = tempfile::tempdir().unwrap();
    write_tiny_world_model(checkpoint.path());
    let heads = tempfile::tempdir().unwrap();
    write_tiny_heads(heads.path());
    let emb = Embodiments::load(&bundled_robots_dir()).unwrap();
    let queue = WorldModelQueueConfig {
        capacity: 8,
        max_batch: world_model_batch,
        ..Default::default()
    };
    let backbone = load_backbone(
        checkpoint.path(),
        &BackendConfig::default(),
        world_model_batch,
    )
    .unwrap();
    let (backbone, gate) = match pass {
        Some(pass) => {
            let (gated, gate) = GatedBackbone::new(backbone, pass);
            (
                Box::new(gated) as Box<dyn WorldModelBackbone>,
                Some(Arc::new(gate)),
            )
        }
        None => (backbone, None),
    };
    let world_model = WorldModelHandle::start(backbone, &queue).unwrap();
    let evaluator = EvaluatorHandle::load(
        &tiny_evaluator_paths(heads.path()),
        &EvaluatorQueueConfig::default(),
    )
    .unwrap();
    let server = TestServer::start_with(
        ServerConfig::default(),
        Backends {
            world_model: Some(world_model),
            evaluator: Some(evaluator),
            embodiments: Some(emb.clone()),
        },
    )
    .await;
    (
        Fixture {
            server,
            emb,
            _dirs: (checkpoint, heads),
        },
        gate,
    )
}

fn argmax(candidates: &[v1::CandidateResult]) -> u32 {
    let mut best = (0u32, f64::NEG_INFINITY);
    for c in candidates.iter().filter(|c| c.finished) {
        let u = c.scores.as_ref().unwrap().u;
        if u > best.1 {
            best = (c.index, u);
        }
    }
    best.0
}

#[tokio::test]
async fn selection_equals_rollouts_then_scoring_and_chooses_the_best_utility() {
    let f = start(8).await;
    let channel = f.server.channel().await;
    let mut selection = SelectionClient::new(channel.clone());
    let reply = selection
        .select_action(select_request(&f.emb, 3, ROWS, 11))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(reply.candidates.len(), 3);
    assert_eq!(reply.finished_candidates, 3);
    assert!(!reply.from_cache);
    assert_eq!(
        reply.models.len(),
        3,
        "world model, tokenizer and evaluator versions"
    );
    assert_eq!(reply.chosen_index, argmax(&reply.candidates));
    let timings = reply.timings.unwrap();
    assert!(timings.rollout_ms > 0.0 && timings.score_ms > 0.0);
    assert!(timings.total_ms >= timings.rollout_ms);
    for c in &reply.candidates {
        let s = c.scores.as_ref().unwrap();
        let u = s.a * (s.q + 0.5 * (1.0 - s.q) * s.p);
        assert!((s.u - u).abs() < 1e-12, "utility of {s:?}");
        assert!(c.predicted_frames.is_empty(), "frames only when asked for");
    }

    // The same work through the two lower-level RPCs gives the same scores.
    let mut stream = RolloutsClient::new(channel.clone())
        .generate_rollouts(v1::GenerateRolloutsRequest {
            initial_frame: Some(initial_frame(SIZE)),
            instruction: TASKS[0].into(),
            robot: "franka_panda".into(),
            camera: Some(small_camera(&f.emb)),
            candidates: (0..3).map(|m| panda_trajectory(m, ROWS)).collect(),
            seed: 11,
            frame_format: v1::ImageFormat::RawRgb8 as i32,
            sampling_steps: 0,
        })
        .await
        .unwrap()
        .into_inner();
    let mut videos = vec![None, None, None];
    while let Some(c) = stream.next().await {
        let c = c.unwrap();
        videos[c.candidate_index as usize] = Some(v1::Video {
            frames: c.frames,
            fps: 4.0,
        });
    }
    let scored = EvaluatorClient::new(channel.clone())
        .score_rollouts(v1::ScoreRolloutsRequest {
            videos: videos.into_iter().map(Option::unwrap).collect(),
            instruction: TASKS[0].into(),
            checklist: Some(checklist()),
            lambda: Some(0.5),
            tau_succ: None,
        })
        .await
        .unwrap()
        .into_inner();
    for (c, s) in reply.candidates.iter().zip(&scored.scores) {
        let mine = c.scores.as_ref().unwrap();
        for (a, b) in [(mine.q, s.q), (mine.p, s.p), (mine.a, s.a), (mine.u, s.u)] {
            assert!((a - b).abs() <= 1e-6, "selection {mine:?} vs scoring {s:?}");
        }
    }

    // A repeat is answered from the cache with the same scores; another seed is not.
    let again = selection
        .select_action(select_request(&f.emb, 3, ROWS, 11))
        .await
        .unwrap()
        .into_inner();
    assert!(again.from_cache);
    assert_eq!(again.candidates, reply.candidates);
    assert_eq!(again.chosen_index, reply.chosen_index);
    let other = selection
        .select_action(select_request(&f.emb, 3, ROWS, 12))
        .await
        .unwrap()
        .into_inner();
    assert!(!other.from_cache);
    assert_ne!(
        other.candidates, reply.candidates,
        "another seed, other rollouts"
    );
    f.server.shutdown().await.unwrap();
}

#[tokio::test]
async fn rules_interpolation_and_frames() {
    let f = start(2).await;
    let channel = f.server.channel().await;
    let mut selection = SelectionClient::new(channel);

    // Three rows are not 1 + 4k; interpolation to 5 makes them fit, and frames come back.
    let mut short = select_request(&f.emb, 2, 3, 5);
    let status = selection.select_action(short.clone()).await.unwrap_err();
    assert_eq!(status.code(), Code::InvalidArgument);
    assert!(
        status.message().contains("`candidates[0].values`"),
        "{}",
        status.message()
    );
    short.interpolate_to = ROWS as u32;
    short.return_frames = true;
    short.frame_format = v1::ImageFormat::RawRgb8 as i32;
    let reply = selection.select_action(short).await.unwrap().into_inner();
    assert_eq!(reply.finished_candidates, 2);
    for c in &reply.candidates {
        assert_eq!(c.predicted_frames.len(), ROWS);
    }

    // Top-1 is argmax; k and temperature are checked by name.
    let mut top = select_request(&f.emb, 4, ROWS, 3);
    top.rule = Some(v1::SelectionRule {
        rule: Some(v1::selection_rule::Rule::TopK(v1::TopK { k: 1 })),
    });
    let reply = selection
        .select_action(top.clone())
        .await
        .unwrap()
        .into_inner();
    assert_eq!(reply.chosen_index, argmax(&reply.candidates));
    for (rule, field) in [
        (
            v1::selection_rule::Rule::TopK(v1::TopK { k: 0 }),
            "`rule.top_k.k`",
        ),
        (
            v1::selection_rule::Rule::TopK(v1::TopK { k: 5 }),
            "`rule.top_k.k`",
        ),
        (
            v1::selection_rule::Rule::Softmax(v1::Softmax { temperature: 0.0 }),
            "`rule.softmax.temperature`",
        ),
        (
            v1::selection_rule::Rule::Softmax(v1::Softmax {
                temperature: f64::NAN,
            }),
            "`rule.softmax.temperature`",
        ),
    ] {
        let mut bad = top.clone();
        bad.rule = Some(v1::SelectionRule { rule: Some(rule) });
        let status = selection.select_action(bad).await.unwrap_err();
        assert_eq!(status.code(), Code::InvalidArgument);
        assert!(status.message().contains(field), "{}", status.message());
    }
    let mut bad = top.clone();
    bad.checklist = Some(v1::Checklist {
        success_criteria: vec![String::new()],
        failure_modes: vec![],
    });
    let status = selection.select_action(bad).await.unwrap_err();
    assert!(
        status.message().contains("`checklist.success_criteria[0]`"),
        "{}",
        status.message()
    );

    // The first frame is `initial_frame` and the returned frames' encoding `frame_format` in
    // SelectAction as in GenerateRollouts (issue #19, item 5: the frame was `observation` here);
    // every refusal of a bad first frame names the field by that name.
    let good = select_request(&f.emb, 2, ROWS, 1);
    let mut missing = good.clone();
    missing.initial_frame = None;
    let mut undecodable = good.clone();
    undecodable.initial_frame = Some(v1::Image {
        data: Some(v1::image::Data::Encoded(b"not an image".to_vec())),
    });
    let mut wrong_size = good.clone();
    wrong_size.initial_frame = Some(initial_frame(SIZE / 2));
    for (case, bad) in [
        ("missing", missing),
        ("undecodable", undecodable),
        ("wrong size", wrong_size),
    ] {
        let status = selection.select_action(bad).await.unwrap_err();
        assert_eq!(status.code(), Code::InvalidArgument, "{case}: {status:?}");
        // `initial_frame` itself or a part of it, e.g. `initial_frame.encoded`.
        let rest = status.message().strip_prefix("`initial_frame");
        assert!(
            rest.is_some_and(|r| r.starts_with('`') || r.starts_with('.')),
            "{case}: {}",
            status.message()
        );
        assert!(
            !status.message().contains("observation"),
            "{case}: {}",
            status.message()
        );
    }
    let mut encoding = good;
    encoding.frame_format = 99;
    let status = selection.select_action(encoding).await.unwrap_err();
    assert_eq!(status.code(), Code::InvalidArgument);
    assert!(
        status.message().starts_with("`frame_format`"),
        "{}",
        status.message()
    );

    f.server.shutdown().await.unwrap();
}

/// Waits for `call`, failing (instead of hanging) if the budget was not honoured: the gate
/// never opens while the call runs, so only the budget can end it.
async fn within_budget<T>(call: impl std::future::Future<Output = T>) -> T {
    tokio::time::timeout(std::time::Duration::from_secs(60), call)
        .await
        .expect("the anytime budget ends the call while the world model is held")
}

#[tokio::test]
async fn an_anytime_budget_answers_with_what_finished_and_cancels_the_rest() {
    // Batches of two; the first batch of each job goes out, the rest waits at the gate.
    let (f, gate) = start_gated(2, Some(2)).await;
    let gate = gate.unwrap();
    let mut selection = SelectionClient::new(f.server.channel().await);
    // A budget far above what the tiny model needs for one batch, far below "never".
    let mut hurry = select_request(&f.emb, 10, ROWS, 9);
    hurry.budget_ms = 10_000;
    let reply = within_budget(selection.select_action(hurry.clone()))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(reply.finished_candidates, 2);
    let finished: Vec<u32> = reply
        .candidates
        .iter()
        .filter(|c| c.finished)
        .map(|c| c.index)
        .collect();
    assert_eq!(finished, vec![0, 1]);
    assert!(
        reply
            .candidates
            .iter()
            .filter(|c| !c.finished)
            .all(|c| c.scores.is_none())
    );
    assert!(reply.chosen_index < 2, "chosen among the finished");
    // The work still running when the budget ended was cancelled.
    gate.open();
    assert!(gate.cancelled_at_release());

    // A partial answer is not cached: the same request is imagined again.
    let again = within_budget(selection.select_action(hurry))
        .await
        .unwrap()
        .into_inner();
    assert!(!again.from_cache, "partial answers are not cached");
    assert_eq!(again.finished_candidates, 2);
    gate.open();
    assert!(gate.cancelled_at_release());
    f.server.shutdown().await.unwrap();
}

#[tokio::test]
async fn a_budget_that_ends_before_any_candidate_is_deadline_exceeded() {
    let (f, gate) = start_gated(2, Some(0)).await;
    let gate = gate.unwrap();
    let mut selection = SelectionClient::new(f.server.channel().await);
    for m in [1, 10] {
        let mut hurry = select_request(&f.emb, m, ROWS, 4);
        hurry.budget_ms = 200;
        let status = within_budget(selection.select_action(hurry))
            .await
            .unwrap_err();
        assert_eq!(status.code(), Code::DeadlineExceeded, "{status:?}");
        assert!(
            status.message().contains("budget of 200 ms")
                && status
                    .message()
                    .contains(&format!("any of the {m} candidates"))
                && status.message().contains("budget_ms"),
            "{}",
            status.message()
        );
        gate.open();
        assert!(gate.cancelled_at_release(), "the work was stopped");
    }
    f.server.shutdown().await.unwrap();
}
