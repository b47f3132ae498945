//! End-to-end: evaluation runs through `Evaluation.{StartEvaluation, GetEvaluation,
//! WatchEvaluation, CancelEvaluation}` on a server with the tiny world-model checkpoint and the
//! tiny evaluator fixture, over episode datasets written here in the episode
//! format. Checks the stream of progress, the final numbers against a recomputation from the
//! per-condition store, cancel and resume (same numbers as an uninterrupted run), suites by name,
//! and every refusal by status code and field.

use std::path::Path;

use futures::StreamExt;
use pelican_embodiment::registry::bundled_robots_dir;
use pelican_engine::embodiment::Embodiments;
use pelican_engine::evaluator::{EvaluatorHandle, EvaluatorQueueConfig};
use pelican_engine::run_store::{RunStore, SqliteStore};
use pelican_engine::runs::RunManagerConfig;
use pelican_engine::runs::pairwise::{PairwiseInputs, PairwiseOutcome, pairwise_stats};
use pelican_engine::world_model::{WorldModelHandle, WorldModelQueueConfig};
use pelican_proto::v1;
use pelican_proto::v1::evaluation_client::EvaluationClient;
use pelican_server::{Backends, ServerConfig};
use pelican_tests::TestServer;
use pelican_tests::fixtures::{
    ROWS, tiny_evaluator_paths, write_episode_dataset, write_tiny_heads, write_tiny_world_model,
};
use tonic::Code;
use tonic::transport::Channel;

const POLICIES: [&str; 2] = ["slow", "fast"];
const CONDITIONS: usize = 3;

/// Writes one policy's episodes: `CONDITIONS + 1` episodes (see
/// [`pelican_tests::fixtures::write_episode_dataset`]).
fn write_dataset(dir: &Path, policy: usize) {
    write_episode_dataset(dir, POLICIES[policy], policy, CONDITIONS + 1, ROWS);
}

/// A suite over both policies' datasets under `data` ("" for an inline suite: relative to the
/// server's suite root, which is the data folder).
fn suite_text(data: &Path, gates: &str) -> String {
    let policies: String = POLICIES
        .iter()
        .map(|p| {
            format!(
                "[[policies]]\nname = \"{p}\"\nepisodes = \"{}\"\n",
                data.join(p).display()
            )
        })
        .collect();
    format!(
        "name = \"rpc\"\nrobot = \"franka_panda\"\nconditions = {CONDITIONS}\nseed = 3\n\
         [bootstrap]\nresamples = 100\n{policies}{gates}"
    )
}

struct Fixture {
    server: TestServer,
    dir: tempfile::TempDir,
}

async fn start() -> Fixture {
    let dir = tempfile::tempdir().unwrap();
    let checkpoint = dir.path().join("world_model");
    std::fs::create_dir_all(&checkpoint).unwrap();
    write_tiny_world_model(&checkpoint);
    let heads = dir.path().join("heads");
    std::fs::create_dir_all(&heads).unwrap();
    write_tiny_heads(&heads);
    for (i, p) in POLICIES.iter().enumerate() {
        write_dataset(&dir.path().join("data").join(p), i);
    }
    let suites = dir.path().join("suites");
    std::fs::create_dir_all(&suites).unwrap();
    std::fs::write(
        suites.join("named.toml"),
        suite_text(&dir.path().join("data"), ""),
    )
    .unwrap();
    let world_model =
        WorldModelHandle::load(&checkpoint, &WorldModelQueueConfig::default()).unwrap();
    let evaluator = EvaluatorHandle::load(
        &tiny_evaluator_paths(&heads),
        &EvaluatorQueueConfig::default(),
    )
    .unwrap();
    let server = TestServer::start_with(
        ServerConfig {
            runs: RunManagerConfig {
                data_dir: dir.path().join("store"),
                suites_dir: suites,
                suite_root: Some(dir.path().join("data")),
                ..RunManagerConfig::default()
            },
            ..ServerConfig::default()
        },
        Backends {
            world_model: Some(world_model),
            evaluator: Some(evaluator),
            embodiments: Some(Embodiments::load(&bundled_robots_dir()).unwrap()),
        },
    )
    .await;
    Fixture { server, dir }
}

async fn start_run(
    client: &mut EvaluationClient<Channel>,
    suite: Option<v1::start_evaluation_request::Suite>,
    resume: &str,
) -> Result<String, tonic::Status> {
    Ok(client
        .start_evaluation(v1::StartEvaluationRequest {
            suite,
            resume_run_id: resume.into(),
        })
        .await?
        .into_inner()
        .run_id)
}

/// Every message of WatchEvaluation until the stream ends.
async fn watch(client: &mut EvaluationClient<Channel>, run_id: &str) -> Vec<v1::EvaluationRun> {
    let mut stream = client
        .watch_evaluation(v1::WatchEvaluationRequest {
            run_id: run_id.into(),
        })
        .await
        .unwrap()
        .into_inner();
    let mut out = Vec::new();
    while let Some(run) = stream.next().await {
        out.push(run.unwrap());
    }
    out
}

fn state(run: &v1::EvaluationRun) -> v1::RunState {
    v1::RunState::try_from(run.state).unwrap()
}

#[tokio::test]
async fn runs_stream_progress_finish_with_statistics_and_resume_after_cancel() {
    let f = start().await;
    let mut client = EvaluationClient::new(f.server.channel().await);
    let inline = v1::start_evaluation_request::Suite::SuiteToml(suite_text(
        Path::new(""),
        "[[gates]]\nkind = \"min_success\"\npolicy = \"fast\"\nmin = 0.0\n\
         [[gates]]\nkind = \"no_regression\"\ncandidate = \"fast\"\nbaseline = \"slow\"\n",
    ));

    let run_id = start_run(&mut client, Some(inline.clone()), "")
        .await
        .unwrap();
    let updates = watch(&mut client, &run_id).await;
    let last = updates.last().unwrap().clone();
    assert_eq!(state(&last), v1::RunState::Succeeded, "{last:?}");
    let total = (POLICIES.len() * CONDITIONS) as u64;
    assert_eq!((last.completed, last.total), (total, total));
    // Progress is monotone and every intermediate message is RUNNING.
    assert!(updates.windows(2).all(|w| w[0].completed <= w[1].completed));
    for run in &updates[..updates.len() - 1] {
        assert_eq!(state(run), v1::RunState::Running);
    }
    assert_eq!(last.suite_name, "rpc");
    assert_eq!(last.suite_sha256.len(), 64);
    assert_eq!(last.models.len(), 3, "world model, tokenizer, evaluator");
    assert_eq!(last.gates.len(), 2);
    assert!(last.gates[0].passed, "{:?}", last.gates[0]);
    assert!(
        last.gates[1].detail.contains("McNemar"),
        "{:?}",
        last.gates[1]
    );
    assert!(last.error.is_empty());

    // The numbers are those of the stored per-condition results.
    let store = SqliteStore::open(&f.dir.path().join("store")).unwrap();
    let results = store.results(&run_id).unwrap();
    assert_eq!(results.len() as u64, total);
    for (i, name) in POLICIES.iter().enumerate() {
        let mine: Vec<_> = results.iter().filter(|r| r.policy == *name).collect();
        let z = mine.iter().filter(|r| r.success).count() as f64 / CONDITIONS as f64;
        let truth = mine.iter().filter(|r| r.reference_success).count() as f64 / CONDITIONS as f64;
        let p = &last.policies[i];
        assert_eq!(p.name, *name);
        assert_eq!(p.estimated_success_rate, z);
        assert_eq!(p.reference_success_rate, truth);
        let expected_truth = (0..CONDITIONS)
            .filter(|c| (c + i).is_multiple_of(2))
            .count() as f64;
        assert_eq!(truth, expected_truth / CONDITIONS as f64);
        let wilson = p.estimated_wilson.unwrap();
        assert!(wilson.lower <= z && z <= wilson.upper);
        for r in &mine {
            assert!((0.0..=1.0).contains(&r.q) && (0.0..=1.0).contains(&r.u));
            assert_eq!(r.success, r.q >= r.tau_succ);
        }
    }
    let metrics = last.metrics.unwrap();
    assert!(metrics.mmrv >= 0.0 && metrics.mae_pp >= 0.0);
    assert!(
        metrics.intervals.is_some(),
        "paired bootstrap over conditions"
    );

    // The pairwise (Bradley-Terry) ranking is that of the stored q (docs/ARCHITECTURE.md,
    // "Reward, GRPO and Bradley-Terry"): the engine's computation on the same results.
    let pairwise = last
        .pairwise
        .clone()
        .expect("a finished run has a pairwise ranking");
    assert_eq!(pairwise.judgements, CONDITIONS as u64);
    assert_eq!(pairwise.decisive + pairwise.ties, pairwise.judgements);
    let names: Vec<String> = POLICIES.iter().map(|n| n.to_string()).collect();
    let scores: Vec<Vec<f64>> = POLICIES
        .iter()
        .map(|name| {
            let mut mine: Vec<_> = results.iter().filter(|r| r.policy == *name).collect();
            mine.sort_by_key(|r| r.condition);
            mine.iter().map(|r| r.q).collect()
        })
        .collect();
    let estimated: Vec<f64> = last
        .policies
        .iter()
        .map(|p| p.estimated_success_rate)
        .collect();
    let expected = pairwise_stats(&PairwiseInputs {
        names: &names,
        scores: &scores,
        estimated: &estimated,
        reference: None,
        tie_margin: pairwise.tie_margin,
        confidence: pairwise.confidence,
    })
    .unwrap();
    match &expected.outcome {
        PairwiseOutcome::NotRankable { reason } => {
            assert_eq!(&pairwise.not_rankable, reason);
            assert!(pairwise.policies.is_empty());
        }
        PairwiseOutcome::Ranked(r) => {
            assert!(pairwise.not_rankable.is_empty(), "{pairwise:?}");
            let wire: Vec<(&str, f64)> = pairwise
                .policies
                .iter()
                .map(|p| (p.name.as_str(), p.log_strength))
                .collect();
            let engine: Vec<(&str, f64)> = r
                .policies
                .iter()
                .map(|p| (p.name.as_str(), p.log_strength))
                .collect();
            assert_eq!(wire, engine);
        }
    }

    // GetEvaluation answers the same as the last watched state; watching a finished run
    // yields it once.
    let got = client
        .get_evaluation(v1::GetEvaluationRequest {
            run_id: run_id.clone(),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(got, last);
    assert_eq!(watch(&mut client, &run_id).await, vec![last.clone()]);
    // Cancelling a finished run changes nothing.
    let cancelled = client
        .cancel_evaluation(v1::CancelEvaluationRequest {
            run_id: run_id.clone(),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(cancelled, last);

    // Cancel a second run of the same suite right away, then resume it: it ends with exactly
    // the numbers of the uninterrupted run (same seeds, one item per request).
    let second = start_run(&mut client, Some(inline.clone()), "")
        .await
        .unwrap();
    assert_ne!(second, run_id);
    let stopped = client
        .cancel_evaluation(v1::CancelEvaluationRequest {
            run_id: second.clone(),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(state(&stopped), v1::RunState::Cancelled, "{stopped:?}");
    assert!(stopped.completed < total, "cancelled before the end");
    let resumed = start_run(&mut client, None, &second).await.unwrap();
    assert_eq!(resumed, second);
    let after = watch(&mut client, &second).await.pop().unwrap();
    assert_eq!(state(&after), v1::RunState::Succeeded);
    assert_eq!(after.completed, total);
    assert_eq!(after.policies, last.policies);
    assert_eq!(after.metrics, last.metrics);
    assert_eq!(after.gates, last.gates);
    assert_eq!(after.pairwise, last.pairwise);
    let a = store.results(&run_id).unwrap();
    let b = store.results(&second).unwrap();
    let key = |r: &pelican_engine::run_store::StoredResult| {
        (
            r.policy.clone(),
            r.condition,
            r.q.to_bits(),
            r.p.to_bits(),
            r.u.to_bits(),
        )
    };
    assert_eq!(
        a.iter().map(key).collect::<Vec<_>>(),
        b.iter().map(key).collect::<Vec<_>>()
    );

    // A suite by name from the server's suite folder.
    let named = start_run(
        &mut client,
        Some(v1::start_evaluation_request::Suite::SuiteName(
            "named".into(),
        )),
        "",
    )
    .await
    .unwrap();
    let done = watch(&mut client, &named).await.pop().unwrap();
    assert_eq!(state(&done), v1::RunState::Succeeded);
    assert_eq!(
        done.policies, last.policies,
        "same suite values, same numbers"
    );
    assert!(done.gates.is_empty());

    // Resuming with another suite is refused.
    let other = v1::start_evaluation_request::Suite::SuiteToml(suite_text(
        Path::new(""),
        "[[gates]]\nkind = \"max_mmrv\"\nmax = 0.5\n",
    ));
    let status = start_run(&mut client, Some(other), &named)
        .await
        .unwrap_err();
    assert_eq!(status.code(), Code::FailedPrecondition, "{status:?}");
    assert!(status.message().contains("suite changed"), "{status:?}");

    // Resuming after the episodes changed is refused too: the suite text is the same, but the
    // run would mix results of old and new episodes.
    write_dataset(&f.dir.path().join("data").join(POLICIES[0]), 1);
    let status = start_run(&mut client, None, &named).await.unwrap_err();
    assert_eq!(status.code(), Code::FailedPrecondition, "{status:?}");
    assert!(status.message().contains("datasets changed"), "{status:?}");
}

#[tokio::test]
async fn bad_requests_are_refused_by_name() {
    let f = start().await;
    let mut client = EvaluationClient::new(f.server.channel().await);
    let data = Path::new("");
    let cases = [
        (
            suite_text(data, "").replace("conditions = 3", "conditions = 0"),
            "`conditions`: must be within [1, 10000], got 0",
        ),
        (
            suite_text(
                data,
                "[[gates]]\nkind = \"min_success\"\npolicy = \"nope\"\nmin = 0.5\n",
            ),
            "`gates[0].policy`: must name a policy of the suite",
        ),
        (
            suite_text(data, "").replace("conditions = 3", "conditions = 9"),
            "`policies[0].episodes[0]`: `conditions` is 9 but",
        ),
        ("name = [".to_string(), "`suite`: invalid TOML"),
    ];
    for (text, expected) in cases {
        let status = start_run(
            &mut client,
            Some(v1::start_evaluation_request::Suite::SuiteToml(text)),
            "",
        )
        .await
        .unwrap_err();
        assert_eq!(status.code(), Code::InvalidArgument, "{status:?}");
        assert!(
            status.message().contains(expected),
            "expected {expected:?} in {:?}",
            status.message()
        );
    }
    let status = start_run(
        &mut client,
        Some(v1::start_evaluation_request::Suite::SuiteName(
            "absent".into(),
        )),
        "",
    )
    .await
    .unwrap_err();
    assert_eq!(status.code(), Code::NotFound, "{status:?}");
    let status = start_run(
        &mut client,
        Some(v1::start_evaluation_request::Suite::SuiteName(
            "../escape".into(),
        )),
        "",
    )
    .await
    .unwrap_err();
    assert_eq!(status.code(), Code::InvalidArgument, "{status:?}");
    assert!(status.message().contains("`suite_name`"), "{status:?}");
    let status = start_run(&mut client, None, "").await.unwrap_err();
    assert_eq!(status.code(), Code::InvalidArgument);
    assert!(status.message().contains("`suite`"), "{status:?}");
    let status = start_run(&mut client, None, "r-unknown").await.unwrap_err();
    assert_eq!(status.code(), Code::NotFound, "{status:?}");
    let status = client
        .get_evaluation(v1::GetEvaluationRequest {
            run_id: "x y".into(),
        })
        .await
        .unwrap_err();
    assert_eq!(status.code(), Code::InvalidArgument);
    assert!(status.message().contains("`run_id`"), "{status:?}");
}

/// Issue #19 item 3: an inline suite cannot probe the server's disk. An absolute path that
/// holds a valid dataset, one that does not exist, a `..` back to a dataset and a symlink out
/// of the root all get INVALID_ARGUMENT with the same bytes, naming the key; before the fix the
/// first started a run and the second said the folder was missing.
#[tokio::test]
async fn inline_suites_cannot_name_paths_outside_the_suite_root() {
    let f = start().await;
    let mut client = EvaluationClient::new(f.server.channel().await);
    let data = f.dir.path().join("data");
    let outside = f.dir.path().join("outside");
    write_dataset(&outside, 0);
    let with_first = |episodes: &str| {
        suite_text(Path::new(""), "").replacen(
            "episodes = \"slow\"",
            &format!("episodes = \"{episodes}\""),
            1,
        )
    };
    let refusal = |text: String| {
        let mut client = client.clone();
        async move {
            let status = start_run(
                &mut client,
                Some(v1::start_evaluation_request::Suite::SuiteToml(text)),
                "",
            )
            .await
            .unwrap_err();
            assert_eq!(status.code(), Code::InvalidArgument, "{status:?}");
            status.message().to_string()
        }
    };
    let existing = refusal(with_first(&data.join("slow").display().to_string())).await;
    let missing = refusal(with_first(&data.join("no_such").display().to_string())).await;
    assert_eq!(existing.as_bytes(), missing.as_bytes());
    assert!(
        existing.starts_with("`policies[0].episodes[0]`: must be a path relative to"),
        "{existing}"
    );
    assert!(!existing.contains(&*data.to_string_lossy()), "{existing}");
    assert_eq!(refusal(with_first("/etc")).await, existing);
    assert_eq!(refusal(with_first("../data/slow")).await, existing);
    assert_eq!(refusal(with_first("slow/../../outside")).await, existing);
    #[cfg(unix)]
    {
        std::os::unix::fs::symlink(&outside, data.join("link")).unwrap();
        assert_eq!(refusal(with_first("link")).await, existing);
        assert_eq!(refusal(with_first("link/no_such")).await, existing);
    }
    // A relative path under the root still runs (named suites, the operator's own files, keep
    // their absolute paths: the test above).
    let ok = start_run(
        &mut client,
        Some(v1::start_evaluation_request::Suite::SuiteToml(with_first(
            "./slow",
        ))),
        "",
    )
    .await
    .unwrap();
    assert_eq!(
        state(&watch(&mut client, &ok).await.pop().unwrap()),
        v1::RunState::Succeeded
    );
}

#[tokio::test]
async fn without_models_runs_are_unavailable_naming_the_flag() {
    let server = TestServer::start(ServerConfig::default()).await;
    let mut client = EvaluationClient::new(server.channel().await);
    let status = start_run(
        &mut client,
        Some(v1::start_evaluation_request::Suite::SuiteName(
            "demo".into(),
        )),
        "",
    )
    .await
    .unwrap_err();
    assert_eq!(status.code(), Code::Unavailable);
    assert!(status.message().contains("--world-model"), "{status:?}");
    // Reading runs never creates a store: an unknown run is NOT_FOUND.
    let status = client
        .get_evaluation(v1::GetEvaluationRequest {
            run_id: "r1".into(),
        })
        .await
        .unwrap_err();
    assert_eq!(status.code(), Code::NotFound);
}
