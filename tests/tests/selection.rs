//! End-to-end: `Selection.SelectAction` on the tiny world-model checkpoint and the tiny
//! evaluator fixture. Selection must equal GenerateRollouts followed by ScoreRollouts on the
//! same frames, choose by the rule, answer repeats from the cache, and refuse bad input by name.

use futures::StreamExt;
use pelican_embodiment::registry::bundled_robots_dir;
use pelican_engine::embodiment::Embodiments;
use pelican_engine::evaluator::{EvaluatorHandle, EvaluatorQueueConfig};
use pelican_engine::world_model::{WorldModelHandle, WorldModelQueueConfig};
use pelican_proto::v1;
use pelican_proto::v1::evaluator_client::EvaluatorClient;
use pelican_proto::v1::rollouts_client::RolloutsClient;
use pelican_proto::v1::selection_client::SelectionClient;
use pelican_server::{Backends, ServerConfig};
use pelican_tests::TestServer;
use pelican_tests::fixtures::{
    ROWS, SIZE, TASKS, initial_frame, panda_trajectory, small_camera, tiny_evaluator_paths,
    write_tiny_heads, write_tiny_world_model,
};
use tonic::Code;

struct Fixture {
    server: TestServer,
    emb: Embodiments,
    _dirs: (tempfile::TempDir, tempfile::TempDir),
}

async fn start(world_model_batch: usize) -> Fixture {
    let checkpoint = tempfile::tempdir().unwrap();
    write_tiny_world_model(checkpoint.path());
    let heads = tempfile::tempdir().unwrap();
    write_tiny_heads(heads.path());
    let emb = Embodiments::load(&bundled_robots_dir()).unwrap();
    let world_model = WorldModelHandle::load(
        checkpoint.path(),
        &WorldModelQueueConfig {
            capacity: 8,
            max_batch: world_model_batch,
            ..Default::default()
        },
    )
    .unwrap();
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
    Fixture {
        server,
        emb,
        _dirs: (checkpoint, heads),
    }
}

fn checklist() -> v1::Checklist {
    v1::Checklist {
        success_criteria: vec!["the cube is lifted".into()],
        failure_modes: vec!["the gripper misses the cube".into()],
    }
}

fn select_request(
    emb: &Embodiments,
    candidates: usize,
    rows: usize,
    seed: u64,
) -> v1::SelectActionRequest {
    v1::SelectActionRequest {
        observation: Some(initial_frame(SIZE)),
        instruction: TASKS[0].into(),
        checklist: Some(checklist()),
        robot: "franka_panda".into(),
        camera: Some(small_camera(emb)),
        candidates: (0..candidates).map(|m| panda_trajectory(m, rows)).collect(),
        lambda: Some(0.5),
        seed,
        ..Default::default()
    }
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
            format: v1::ImageFormat::RawRgb8 as i32,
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
async fn rules_interpolation_frames_and_budget() {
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

    // Anytime: a 1 ms budget over 10 candidates in batches of 2 answers with the first
    // finished batch, marks the rest unfinished, and is not cached.
    let mut hurry = select_request(&f.emb, 10, ROWS, 9);
    hurry.budget_ms = 1;
    let reply = selection
        .select_action(hurry.clone())
        .await
        .unwrap()
        .into_inner();
    assert!(
        (1..10).contains(&reply.finished_candidates),
        "finished {}",
        reply.finished_candidates
    );
    let finished: Vec<_> = reply.candidates.iter().filter(|c| c.finished).collect();
    assert_eq!(finished.len() as u32, reply.finished_candidates);
    assert!(
        reply
            .candidates
            .iter()
            .filter(|c| !c.finished)
            .all(|c| c.scores.is_none())
    );
    assert!(reply.candidates[reply.chosen_index as usize].finished);
    let again = selection.select_action(hurry).await.unwrap().into_inner();
    assert!(!again.from_cache, "partial answers are not cached");
    f.server.shutdown().await.unwrap();
}
