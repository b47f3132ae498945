//! Unit tests of plans, the runner and the statistics with a deterministic, test-only judge
//! (the real one is exercised end to end with the tiny models in `tests/` and the CLI tests).

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use pelican_embodiment::registry::bundled_robots_dir;
use pelican_stats::{BootstrapConfig, ReferenceOutcomes};
use tokio::sync::watch;

use crate::embodiment::Embodiments;
use crate::error::EngineError;
use crate::model_version::ModelVersion;
use crate::run_store::{NewRun, RunStore, SqliteStore, StoredResult};
use crate::runs::fixtures::{TestEpisode, panda_rows, write_dataset};
use crate::runs::judge::{ConditionJudge, JudgedOutcome};
use crate::runs::plan::{RunPlan, ValidCondition};
use crate::runs::runner::{Finish, RunnerOptions, execute};
use crate::runs::summary::Tally;
use crate::suite::ValidSuite;

const FRAMES: usize = 5;
const SIZE: u32 = 16;
const CONDITIONS: usize = 10;

/// Ground truth of policy `p` in `0..3`: the simulator solves the first 3, 6 or 9 of the 10
/// conditions (reference rates 0.3, 0.6, 0.9).
fn ground_truth(p: usize, c: usize) -> bool {
    match p {
        0 => c < 3,
        1 => c < 6,
        _ => c < 9,
    }
}

/// The fake evaluator's q: agrees with the ground truth except where `(c + p) % 7 == 0`
/// (estimated rates 0.3, 0.7, 0.8).
fn fake_q(p: usize, c: usize) -> f64 {
    let truth = ground_truth(p, c);
    let flip = (c + p).is_multiple_of(7);
    let base = if truth != flip { 0.8 } else { 0.2 };
    base + 0.01 * c as f64
}

/// Writes one dataset per policy with the same seeds, and a suite over them.
fn write_suite(dir: &Path, gates: &str, extra: &str) -> std::path::PathBuf {
    for p in 0..3 {
        let episodes: Vec<TestEpisode> = (0..CONDITIONS + 2)
            .map(|c| TestEpisode {
                seed: 2_000_000 + c as i64,
                policy: 0,
                success: ground_truth(p, c),
                joints: panda_rows(1.0 + p as f32, FRAMES),
                shade: c as u8,
            })
            .collect();
        write_dataset(
            &dir.join(format!("data/p{p}")),
            ("pick", "pick up the cube"),
            &[&format!("p{p}")],
            SIZE,
            FRAMES,
            &episodes,
        );
    }
    let text = format!(
        r#"
name = "unit"
robot = "franka_panda"
conditions = {CONDITIONS}
seed = 11
{extra}
[bootstrap]
resamples = 300
confidence = 0.9

[[policies]]
name = "p0"
episodes = "data/p0"
[[policies]]
name = "p1"
episodes = "data/p1"
[[policies]]
name = "p2"
episodes = "data/p2"
{gates}
"#
    );
    let path = dir.join("suite.toml");
    std::fs::write(&path, text).unwrap();
    path
}

fn embodiments() -> Embodiments {
    Embodiments::load(&bundled_robots_dir()).unwrap()
}

/// Deterministic judge: q from [`fake_q`]; counts calls; optionally fails or sleeps.
struct FakeJudge {
    calls: AtomicUsize,
    fail_on: Option<(usize, usize)>,
    delay: Duration,
    /// Calls (counted from 0) refused for now, as a full memory budget refuses them.
    refuse_calls: std::ops::Range<usize>,
}

impl FakeJudge {
    fn new() -> Self {
        Self {
            calls: AtomicUsize::new(0),
            fail_on: None,
            delay: Duration::ZERO,
            refuse_calls: 0..0,
        }
    }
}

impl ConditionJudge for FakeJudge {
    async fn judge(
        &self,
        condition: &ValidCondition,
        _deadline: Option<Instant>,
    ) -> Result<JudgedOutcome, EngineError> {
        let call = self.calls.fetch_add(1, Ordering::SeqCst);
        if self.refuse_calls.contains(&call) {
            return Err(EngineError::MemoryExhausted {
                needed: "1 MiB".into(),
                in_use: "6 GiB".into(),
                budget: "6 GiB".into(),
                retry_after_ms: 1,
            });
        }
        if !self.delay.is_zero() {
            tokio::time::sleep(self.delay).await;
        }
        let (p, c) = (condition.policy(), condition.condition());
        if self.fail_on == Some((p, c)) {
            return Err(EngineError::Internal(format!("judge failed on {p}/{c}")));
        }
        let q = fake_q(p, c);
        Ok(JudgedOutcome {
            q,
            p: 0.5,
            a: 0.9,
            u: 0.9 * (q + 0.5 * (1.0 - q) * 0.5),
            success: q >= 0.5,
            lambda: 0.5,
            tau_succ: 0.5,
        })
    }

    fn models(&self) -> Vec<ModelVersion> {
        vec![ModelVersion {
            component: "evaluator".into(),
            name: "fake".into(),
            sha256: "00".repeat(32),
        }]
    }
}

struct Fixture {
    _dir: tempfile::TempDir,
    plan: RunPlan,
    store: Arc<dyn RunStore>,
}

fn fixture(gates: &str, extra: &str) -> Fixture {
    let dir = tempfile::tempdir().unwrap();
    let path = write_suite(dir.path(), gates, extra);
    let suite = ValidSuite::from_file(&path).unwrap();
    let plan = RunPlan::load(suite, &embodiments()).unwrap();
    let store = Arc::new(SqliteStore::open(&dir.path().join("store")).unwrap());
    Fixture {
        _dir: dir,
        plan,
        store,
    }
}

fn create(fixture: &Fixture, id: &str) {
    let suite = fixture.plan.suite();
    fixture
        .store
        .create_run(&NewRun {
            id,
            suite_name: suite.name(),
            suite_text: suite.text(),
            suite_sha256: suite.sha256(),
            suite_dir: suite.base_dir(),
            inputs_sha256: fixture.plan.inputs_sha256(),
            total: suite.total_items() as u64,
            models: &[],
        })
        .unwrap();
}

async fn run(
    fixture: &Fixture,
    id: &str,
    judge: &FakeJudge,
    stop_after: Option<usize>,
) -> Result<Finish, EngineError> {
    let (cancel_tx, mut cancel) = watch::channel(false);
    let mut seen = 0;
    let mut on_result = |_: &StoredResult| {
        seen += 1;
        if stop_after.is_some_and(|n| seen >= n) {
            let _ = cancel_tx.send(true);
        }
    };
    execute(
        &fixture.plan,
        judge,
        &fixture.store,
        id,
        RunnerOptions::default(),
        &mut cancel,
        &mut on_result,
    )
    .await
}

#[test]
fn plan_pairs_conditions_and_derives_shared_seeds() {
    let f = fixture("", "");
    let items = f.plan.items();
    assert_eq!(items.len(), 3 * CONDITIONS);
    assert_eq!(f.plan.tasks().len(), 1);
    assert_eq!(f.plan.tasks()[0].instruction, "pick up the cube");
    assert_eq!(
        f.plan.tasks()[0].checklist.success,
        vec!["the cube is lifted".to_string()]
    );
    // Condition c of every policy: same episode seed, same rollout seed.
    for c in 0..CONDITIONS {
        let seeds: Vec<(i64, u64)> = (0..3)
            .map(|p| {
                let item = &items[p * CONDITIONS + c];
                assert_eq!((item.policy(), item.condition()), (p, c));
                (item.seed(), item.rollout_seed())
            })
            .collect();
        assert!(seeds.windows(2).all(|w| w[0] == w[1]), "{seeds:?}");
    }
    assert_ne!(items[0].rollout_seed(), items[1].rollout_seed());
    assert_eq!(
        items[CONDITIONS + 4].reference_success(),
        ground_truth(1, 4)
    );
    assert_eq!(items[0].rows().len(), FRAMES);
}

#[test]
fn the_inputs_fingerprint_follows_the_episodes() {
    let dir = tempfile::tempdir().unwrap();
    let path = write_suite(dir.path(), "", "");
    let load = || {
        RunPlan::load(ValidSuite::from_file(&path).unwrap(), &embodiments())
            .unwrap()
            .inputs_sha256()
            .to_string()
    };
    let before = load();
    assert_eq!(before.len(), 64);
    assert_eq!(load(), before, "stable");
    // Another ground truth for one episode of p1: other inputs.
    let episodes: Vec<TestEpisode> = (0..CONDITIONS + 2)
        .map(|c| TestEpisode {
            seed: 2_000_000 + c as i64,
            policy: 0,
            success: c != 0 && ground_truth(1, c),
            joints: panda_rows(2.0, FRAMES),
            shade: c as u8,
        })
        .collect();
    std::fs::remove_dir_all(dir.path().join("data/p1")).unwrap();
    write_dataset(
        &dir.path().join("data/p1"),
        ("pick", "pick up the cube"),
        &["p1"],
        SIZE,
        FRAMES,
        &episodes,
    );
    assert_ne!(load(), before);
}

#[test]
fn plan_errors_name_the_suite_key() {
    let dir = tempfile::tempdir().unwrap();
    let path = write_suite(dir.path(), "", "");
    let text = std::fs::read_to_string(&path).unwrap();
    let load = |text: &str| {
        let suite = ValidSuite::parse(text, dir.path()).unwrap();
        RunPlan::load(suite, &embodiments())
            .unwrap_err()
            .to_string()
    };
    // More conditions than episodes.
    let err = load(&text.replace("conditions = 10", "conditions = 13"));
    assert!(
        err.starts_with("`policies[0].episodes[0]`") && err.contains("holds 12 episodes"),
        "{err}"
    );
    // A dataset that does not exist.
    let err = load(&text.replace("data/p1", "data/nope"));
    assert!(err.starts_with("`policies[1].episodes[0]`"), "{err}");
    // Unpaired conditions: p2's episodes have other seeds.
    let episodes: Vec<TestEpisode> = (0..CONDITIONS)
        .map(|c| TestEpisode {
            seed: 5 + c as i64,
            policy: 0,
            success: true,
            joints: panda_rows(1.0, FRAMES),
            shade: 0,
        })
        .collect();
    write_dataset(
        &dir.path().join("data/other"),
        ("pick", "pick up the cube"),
        &["p2"],
        SIZE,
        FRAMES,
        &episodes,
    );
    let err = load(&text.replace("data/p2", "data/other"));
    assert!(
        err.starts_with("`policies[2].episodes[0]`") && err.contains("same initial conditions"),
        "{err}"
    );
    // Another robot.
    let err = load(&text.replace("franka_panda", "ur5e"));
    assert!(err.starts_with("`robot`"), "{err}");
    // An unknown robot.
    let err = load(&text.replace("franka_panda", "nope"));
    assert!(
        err.starts_with("`robot`") && err.contains("registry"),
        "{err}"
    );
    // A dataset of two policies needs dataset_policy.
    write_dataset(
        &dir.path().join("data/mixed"),
        ("pick", "pick up the cube"),
        &["x", "y"],
        SIZE,
        FRAMES,
        &episodes,
    );
    let err = load(&text.replace("data/p2", "data/mixed"));
    assert!(err.starts_with("`policies[2].dataset_policy`"), "{err}");
}

/// The run's numbers equal pelican-stats applied directly to the judged outcomes.
#[tokio::test]
async fn statistics_match_pelican_stats_directly() {
    let gates = r#"
[[gates]]
kind = "no_regression"
candidate = "p0"
baseline = "p2"
[[gates]]
kind = "no_regression"
name = "p2 not worse than p1"
candidate = "p2"
baseline = "p1"
[[gates]]
kind = "min_rank_agreement"
metric = "spearman"
min = 0.9
[[gates]]
kind = "max_mmrv"
max = 0.5
[[gates]]
kind = "min_success"
policy = "p2"
min = 0.6
"#;
    let f = fixture(gates, "");
    create(&f, "r1");
    let judge = FakeJudge::new();
    assert_eq!(
        run(&f, "r1", &judge, None).await.unwrap(),
        Finish::Completed
    );
    assert_eq!(judge.calls.load(Ordering::SeqCst), 3 * CONDITIONS);
    let results = f.store.results("r1").unwrap();
    assert_eq!(results.len(), 3 * CONDITIONS);
    let stats = Tally::of(f.plan.suite(), &results)
        .unwrap()
        .statistics()
        .unwrap();
    assert!(stats.complete);

    let z: Vec<Vec<f64>> = (0..3)
        .map(|p| {
            (0..CONDITIONS)
                .map(|c| f64::from(u8::from(fake_q(p, c) >= 0.5)))
                .collect()
        })
        .collect();
    let truth: Vec<Vec<f64>> = (0..3)
        .map(|p| {
            (0..CONDITIONS)
                .map(|c| f64::from(u8::from(ground_truth(p, c))))
                .collect()
        })
        .collect();
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let estimated: Vec<f64> = z.iter().map(|v| mean(v)).collect();
    let reference: Vec<f64> = truth.iter().map(|v| mean(v)).collect();
    for (p, policy) in stats.policies.iter().enumerate() {
        assert_eq!(policy.estimated_success_rate, Some(estimated[p]));
        assert_eq!(policy.reference_success_rate, Some(reference[p]));
        let k = z[p].iter().filter(|&&v| v == 1.0).count() as u64;
        assert_eq!(
            policy.estimated_wilson,
            Some(pelican_stats::wilson_interval(k, CONDITIONS as u64, 0.9).unwrap())
        );
        let q: Vec<f64> = (0..CONDITIONS).map(|c| fake_q(p, c)).collect();
        assert!((policy.mean_q.unwrap() - mean(&q)).abs() < 1e-12);
        assert_eq!(policy.tasks.len(), 1);
        assert_eq!(policy.tasks[0].task, "pick");
    }
    let ranking = stats.ranking.as_ref().unwrap();
    assert_eq!(
        ranking.metrics,
        pelican_stats::ranking_metrics(&estimated, &reference).unwrap()
    );
    let config = BootstrapConfig {
        resamples: 300,
        confidence: 0.9,
        seed: 11,
    };
    assert_eq!(
        ranking.intervals.unwrap(),
        pelican_stats::paired_bootstrap(&z, ReferenceOutcomes::PerCondition(&truth), &config)
            .unwrap()
    );
    assert_eq!(ranking.bootstrap, Some(config));

    // Gates: p0 (3/10 estimated) vs p2 (8/10) is a regression (5 discordant conditions, all
    // for p2: p = 1/32); p2 vs p1 (7/10) is not (1 vs 2 discordant: p = 7/8).
    let verdicts: Vec<(&str, bool)> = stats
        .gates
        .iter()
        .map(|g| (g.name.as_str(), g.passed))
        .collect();
    assert_eq!(
        verdicts,
        vec![
            ("no_regression(p0 vs p2)", false),
            ("p2 not worse than p1", true),
            (
                "min_rank_agreement(spearman)",
                ranking.metrics.spearman.unwrap().value >= 0.9
            ),
            ("max_mmrv", ranking.metrics.mmrv <= 0.5),
            ("min_success(p2)", estimated[2] >= 0.6),
        ]
    );
    assert!(!stats.gates_passed());
    // Overlapping Wilson intervals of neighbours are reported by name.
    for pair in &stats.unresolved_pairs {
        let find = |n: &str| stats.policies.iter().find(|p| p.name == n).unwrap();
        let (hi, lo) = (find(&pair.higher), find(&pair.lower));
        assert!(hi.estimated_success_rate >= lo.estimated_success_rate);
        assert!(hi.estimated_wilson.unwrap().lower <= lo.estimated_wilson.unwrap().upper);
    }
    assert_eq!(stats.ranking_unresolved, !stats.unresolved_pairs.is_empty());
}

/// Given reference rates replace the ground truth (and the bootstrap holds them fixed).
#[tokio::test]
async fn suite_reference_rates_are_used_as_rates() {
    let dir = tempfile::tempdir().unwrap();
    let path = write_suite(dir.path(), "", "");
    let text = std::fs::read_to_string(&path).unwrap().replace(
        "episodes = \"data/p1\"",
        "episodes = \"data/p1\"\nreference_success_rate = 0.55",
    );
    let suite = ValidSuite::parse(&text, dir.path()).unwrap();
    let f = Fixture {
        plan: RunPlan::load(suite, &embodiments()).unwrap(),
        store: Arc::new(SqliteStore::open(&dir.path().join("store")).unwrap()),
        _dir: dir,
    };
    create(&f, "r1");
    run(&f, "r1", &FakeJudge::new(), None).await.unwrap();
    let stats = Tally::of(f.plan.suite(), &f.store.results("r1").unwrap())
        .unwrap()
        .statistics()
        .unwrap();
    let reference: Vec<f64> = stats
        .policies
        .iter()
        .map(|p| p.reference_success_rate.unwrap())
        .collect();
    assert_eq!(reference, vec![0.3, 0.55, 0.9]);
    let estimated: Vec<f64> = stats
        .policies
        .iter()
        .map(|p| p.estimated_success_rate.unwrap())
        .collect();
    assert_eq!(
        stats.ranking.unwrap().metrics,
        pelican_stats::ranking_metrics(&estimated, &reference).unwrap()
    );
}

/// Cancelled part-way, then resumed: only the missing items are judged, nothing is stored
/// twice, and the numbers equal an uninterrupted run's.
#[tokio::test]
async fn resume_judges_only_missing_items_and_matches_an_uninterrupted_run() {
    let f = fixture("", "");
    create(&f, "full");
    run(&f, "full", &FakeJudge::new(), None).await.unwrap();

    create(&f, "cut");
    let first = FakeJudge::new();
    assert_eq!(
        run(&f, "cut", &first, Some(7)).await.unwrap(),
        Finish::Cancelled
    );
    let stored = f.store.result_count("cut").unwrap() as usize;
    assert!((7..=8).contains(&stored), "{stored} stored");
    let partial = Tally::of(f.plan.suite(), &f.store.results("cut").unwrap())
        .unwrap()
        .statistics()
        .unwrap();
    assert!(!partial.complete && partial.gates.is_empty());
    assert_eq!(partial.completed as usize, stored);

    let second = FakeJudge::new();
    assert_eq!(
        run(&f, "cut", &second, None).await.unwrap(),
        Finish::Completed
    );
    assert_eq!(second.calls.load(Ordering::SeqCst), 3 * CONDITIONS - stored);
    let resumed = f.store.results("cut").unwrap();
    assert_eq!(resumed.len(), 3 * CONDITIONS);
    let strip = |rows: Vec<StoredResult>| -> Vec<StoredResult> {
        rows.into_iter()
            .map(|r| StoredResult {
                elapsed_ms: 0.0,
                ..r
            })
            .collect()
    };
    assert_eq!(
        strip(resumed.clone()),
        strip(f.store.results("full").unwrap())
    );
    let stats = |rows: &[StoredResult]| {
        Tally::of(f.plan.suite(), rows)
            .unwrap()
            .statistics()
            .unwrap()
    };
    assert_eq!(stats(&resumed), stats(&f.store.results("full").unwrap()));
    // A third pass has nothing to do.
    let third = FakeJudge::new();
    run(&f, "cut", &third, None).await.unwrap();
    assert_eq!(third.calls.load(Ordering::SeqCst), 0);
}

#[tokio::test]
async fn a_failing_item_stops_the_run_and_keeps_earlier_results() {
    let f = fixture("", "");
    create(&f, "r1");
    let mut judge = FakeJudge::new();
    judge.fail_on = Some((1, 3));
    let err = run(&f, "r1", &judge, None).await.unwrap_err();
    assert!(err.to_string().contains("judge failed on 1/3"), "{err}");
    let stored = f.store.results("r1").unwrap();
    assert!(stored.len() >= CONDITIONS, "{} stored", stored.len());
    assert!(!stored.iter().any(|r| r.policy == "p1" && r.condition == 3));
}

#[tokio::test]
async fn items_refused_for_now_are_retried_and_the_run_completes() {
    let f = fixture("", "");
    create(&f, "busy");
    let mut judge = FakeJudge::new();
    // The first five calls find the memory budget taken (by interactive calls, say).
    judge.refuse_calls = 0..5;
    run(&f, "busy", &judge, None).await.unwrap();
    assert_eq!(
        f.store.result_count("busy").unwrap(),
        (3 * CONDITIONS) as u64
    );
    assert_eq!(judge.calls.load(Ordering::SeqCst), 3 * CONDITIONS + 5);
    // Same numbers as a run that was never refused.
    create(&f, "calm");
    run(&f, "calm", &FakeJudge::new(), None).await.unwrap();
    let q = |id: &str| -> Vec<(String, u64, f64)> {
        let mut v: Vec<_> = f
            .store
            .results(id)
            .unwrap()
            .into_iter()
            .map(|r| (r.policy, r.condition, r.q))
            .collect();
        v.sort_by(|a, b| (&a.0, a.1).cmp(&(&b.0, b.1)));
        v
    };
    assert_eq!(q("busy"), q("calm"));
}

#[tokio::test]
async fn an_item_refused_past_the_retry_limit_fails_the_run() {
    let f = fixture("", "");
    create(&f, "full");
    let mut judge = FakeJudge::new();
    judge.refuse_calls = 0..usize::MAX;
    let err = run(&f, "full", &judge, None).await.unwrap_err();
    assert!(matches!(err, EngineError::MemoryExhausted { .. }), "{err}");
    assert!(judge.calls.load(Ordering::SeqCst) > super::runner::MAX_TRANSIENT_RETRIES as usize);
}

#[tokio::test]
async fn the_deadline_stops_a_slow_run() {
    let f = fixture("", "");
    create(&f, "r1");
    let mut judge = FakeJudge::new();
    judge.delay = Duration::from_millis(40);
    let (_cancel_tx, mut cancel) = watch::channel(false);
    let err = execute(
        &f.plan,
        &judge,
        &f.store,
        "r1",
        RunnerOptions {
            concurrency: 1,
            deadline: Some(Instant::now() + Duration::from_millis(150)),
        },
        &mut cancel,
        &mut |_| {},
    )
    .await
    .unwrap_err();
    assert!(matches!(err, EngineError::DeadlineExceeded { .. }), "{err}");
    // How many items finish before the deadline depends on the machine's load (none on a busy
    // one); what must hold is that the run stopped short of the end.
    let stored = f.store.result_count("r1").unwrap();
    assert!(stored < (3 * CONDITIONS) as u64, "{stored}");
}
