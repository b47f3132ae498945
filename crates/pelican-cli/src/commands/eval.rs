//! `pelican eval`: run an evaluation suite (report Sec. 4.6) and gate on it.
//!
//! In-process by default: loads the world model and the evaluator (the demo models fill every
//! model flag not given), runs the suite through the same run manager the server uses, with
//! every finished item stored in `DATA_DIR/runs.sqlite` as it completes, so a killed run
//! resumes with `--resume RUN_ID`. With `--server ADDR` the run executes on that server
//! (StartEvaluation + WatchEvaluation) and the report is built from its answers.
//!
//! Exit codes: 0 every gate passed (or there are none), 1 a gate failed, 2 an error (bad suite,
//! missing models, a run that failed or was cancelled).

use std::path::{Path, PathBuf};
use std::time::Duration;

use futures::StreamExt;
use pelican_engine::EngineError;
use pelican_engine::evaluator::{EvaluatorHandle, EvaluatorPaths, EvaluatorQueueConfig};
use pelican_engine::model_version::ModelVersion;
use pelican_engine::run_store::{RunState, SqliteStore};
use pelican_engine::runs::gates::GateOutcome;
use pelican_engine::runs::manager::stored_summary;
use pelican_engine::runs::pairwise::{
    PairwiseOutcome, PairwisePolicy, PairwiseRanking, PairwiseStats,
};
use pelican_engine::runs::summary::{
    PolicyStats, RankingStats, ReferenceSource, RunStatistics, RunSummary,
};
use pelican_engine::runs::{RunBackends, RunManager, RunManagerConfig, SuiteSource};
use pelican_engine::suite::ValidSuite;
use pelican_engine::world_model::{WorldModelHandle, WorldModelQueueConfig};
use pelican_proto::v1;
use pelican_stats::{
    BootstrapConfig, Correlation, Interval, MetricInterval, PairwiseModel, RankingIntervals,
};

use crate::cli::EvalArgs;
use crate::error::CliError;

pub fn run(args: EvalArgs) -> Result<(), CliError> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .map_err(CliError::Runtime)?;
    match &args.server {
        Some(addr) => {
            let addr = addr.clone();
            runtime.block_on(remote(&args, &addr))
        }
        None => {
            let backends = load_backends(&args)?;
            runtime.block_on(local(&args, backends))
        }
    }
}

/// Model folders from the flags, the demo models filling the ones not given.
fn load_backends(args: &EvalArgs) -> Result<RunBackends, CliError> {
    let backend = args.backend.config();
    super::backend::check(&backend, pelican_engine::components::Component::WorldModel)?;
    let defaults = (!args.no_default_models)
        .then(|| super::demo_models::DemoModels::find(args.models.as_deref()))
        .flatten();
    let evaluator_paths = match (&args.evaluator, &defaults) {
        (Some(model_dir), _) => Some(EvaluatorPaths {
            model_dir: model_dir.clone(),
            adapter_dir: args.evaluator_adapter.clone(),
            heads_dir: args.evaluator_heads.clone(),
        }),
        (None, Some(demo)) => demo.evaluator_paths(),
        (None, None) => None,
    };
    let world_model_dir = match (&args.world_model, &defaults) {
        (Some(dir), _) => Some(dir.clone()),
        (None, Some(demo)) => demo.world_model_dir(),
        (None, None) => None,
    };
    let missing = |flag: &str, what: &str| CliError::Input {
        path: PathBuf::from(flag),
        reason: format!(
            "an evaluation run needs {what}: pass {flag} DIR (or train the demo models with \
             `bash models/demo/train.sh`, or run on a server with --server ADDR)"
        ),
    };
    let world_model_dir =
        world_model_dir.ok_or_else(|| missing("--world-model", "a world-model checkpoint"))?;
    let evaluator_paths =
        evaluator_paths.ok_or_else(|| missing("--evaluator", "an evaluator checkpoint"))?;
    let embodiments = pelican_engine::embodiment::Embodiments::load(
        &super::embodiment::robots_dir(args.robots.as_deref()),
    )?;
    Ok(RunBackends {
        world_model: Some(WorldModelHandle::load(
            &world_model_dir,
            &WorldModelQueueConfig {
                backend,
                ..WorldModelQueueConfig::default()
            },
        )?),
        evaluator: Some(EvaluatorHandle::load(
            &evaluator_paths,
            &EvaluatorQueueConfig {
                backend,
                ..EvaluatorQueueConfig::default()
            },
        )?),
        embodiments: Some(embodiments),
    })
}

fn max_duration(args: &EvalArgs) -> Result<Option<Duration>, CliError> {
    match args.timeout {
        None => Ok(None),
        Some(s) if s.is_finite() && s > 0.0 => Ok(Some(Duration::from_secs_f64(s))),
        Some(s) => Err(CliError::Input {
            path: PathBuf::from("--timeout"),
            reason: format!("must be a number of seconds > 0, got {s}"),
        }),
    }
}

async fn local(args: &EvalArgs, backends: RunBackends) -> Result<(), CliError> {
    let manager = RunManager::new(
        RunManagerConfig {
            data_dir: args.data_dir.clone(),
            suites_dir: PathBuf::from("."),
            suite_root: None,
            concurrency: args.concurrency.max(1),
            max_duration: max_duration(args)?,
            store: None,
        },
        backends,
    );
    let id = manager
        .start(
            args.suite.clone().map(SuiteSource::File),
            args.resume.clone(),
        )
        .await?;
    announce(&id, args);
    let mut updates = manager.watch(&id).await?;
    let bar = Progress::new();
    while updates.changed().await.is_ok() {
        let summary = updates.borrow_and_update().clone();
        bar.show(&summary.statistics);
        if summary.state.is_terminal() {
            break;
        }
    }
    bar.finish();
    // The report comes from the store, exactly as `pelican report` would regenerate it.
    let data_dir = args.data_dir.clone();
    let run_id = id.clone();
    let (_, suite, summary) = tokio::task::spawn_blocking(move || {
        let store = SqliteStore::open(&data_dir).map_err(EngineError::from)?;
        stored_summary(&store, &run_id)
    })
    .await
    .map_err(|e| CliError::Model(format!("run store task: {e}")))??;
    let report = write(&summary, Some(&suite), &args.out)?;
    conclude(&summary, &report)
}

fn announce(id: &str, args: &EvalArgs) {
    let place = match &args.server {
        Some(addr) => format!("--server {addr}"),
        None => format!("--data-dir {}", args.data_dir.display()),
    };
    eprintln!(
        "pelican eval: run {id}; if it stops, resume it with `pelican eval --resume {id} {place} \
         --out {}`",
        args.out.display()
    );
}

/// The progress bar on stderr; where stderr is not a terminal (CI logs) it is hidden and a
/// plain line is written every 10 s instead ([`crate::progress`]).
struct Progress {
    bar: indicatif::ProgressBar,
    heartbeat: crate::progress::Heartbeat,
}

impl Progress {
    fn new() -> Self {
        let bar = indicatif::ProgressBar::new(0);
        bar.set_style(
            indicatif::ProgressStyle::with_template(
                "{elapsed_precise} [{bar:30}] {pos}/{len} items {msg}",
            )
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        let heartbeat = crate::progress::heartbeat(&bar, "pelican eval");
        Self { bar, heartbeat }
    }

    fn show(&self, stats: &RunStatistics) {
        self.bar.set_length(stats.total);
        self.bar.set_position(stats.completed);
        let rates: Vec<String> = stats
            .policies
            .iter()
            .map(|p| match p.estimated_success_rate {
                Some(r) => format!("{} {r:.2}", p.name),
                None => format!("{} -", p.name),
            })
            .collect();
        self.bar.set_message(rates.join("  "));
    }

    fn finish(self) {
        drop(self.heartbeat);
        self.bar.finish_and_clear();
    }
}

/// Writes the report into `out`; returns the HTML page's path.
fn write(
    summary: &RunSummary,
    suite: Option<&ValidSuite>,
    out: &Path,
) -> Result<PathBuf, CliError> {
    let (report, manifest) = pelican_engine::runs::report::run_report(summary, suite);
    Ok(pelican_report::write_report(out, &report, &manifest)?.html)
}

/// Prints the outcome (a JSON line on stdout) and turns it into the exit code.
pub fn conclude(summary: &RunSummary, report: &Path) -> Result<(), CliError> {
    let stats = &summary.statistics;
    let line = serde_json::json!({
        "run_id": summary.run_id,
        "state": summary.state.as_str(),
        "completed": stats.completed,
        "total": stats.total,
        "gates": stats.gates.iter().map(|g| serde_json::json!({
            "name": g.name, "passed": g.passed, "detail": g.detail,
        })).collect::<Vec<_>>(),
        "report": report.display().to_string(),
    });
    println!("{line}");
    for gate in &stats.gates {
        eprintln!(
            "{} {}: {}",
            if gate.passed { "pass" } else { "FAIL" },
            gate.name,
            gate.detail
        );
    }
    if summary.state != RunState::Succeeded || summary.interrupted {
        return Err(CliError::RunEnded {
            run_id: summary.run_id.clone(),
            state: summary.state.as_str().to_string(),
            error: summary.error.clone().unwrap_or_default(),
        });
    }
    let failed: Vec<&str> = stats
        .gates
        .iter()
        .filter(|g| !g.passed)
        .map(|g| g.name.as_str())
        .collect();
    if failed.is_empty() {
        Ok(())
    } else {
        Err(CliError::GatesFailed {
            failed: failed.len(),
            total: stats.gates.len(),
            names: failed.join(", "),
            report: report.to_path_buf(),
        })
    }
}

async fn remote(args: &EvalArgs, addr: &str) -> Result<(), CliError> {
    let rpc = |e: tonic::Status| CliError::Rpc(format!("{:?}: {}", e.code(), e.message()));
    let (suite, suite_toml) = match &args.suite {
        Some(path) => {
            // Sent as written: the server resolves an inline suite's dataset paths under its
            // suite root and refuses absolute ones, so a client cannot probe its disk. Checked
            // here first so a malformed file fails before the call.
            let text = std::fs::read_to_string(path).map_err(|source| CliError::Read {
                path: path.to_path_buf(),
                source,
            })?;
            let base = path.parent().unwrap_or(Path::new("."));
            let suite = ValidSuite::parse(&text, base)?;
            (Some(suite), Some(text))
        }
        None => (None, None),
    };
    let endpoint =
        tonic::transport::Endpoint::from_shared(addr.to_string()).map_err(|e| CliError::Input {
            path: PathBuf::from("--server"),
            reason: format!("{addr:?} is not a valid address: {e}"),
        })?;
    let channel = endpoint
        .connect()
        .await
        .map_err(|e| CliError::Rpc(format!("cannot reach {addr}: {e}")))?;
    let mut client = v1::evaluation_client::EvaluationClient::new(channel);
    let started = client
        .start_evaluation(v1::StartEvaluationRequest {
            suite: suite_toml.map(v1::start_evaluation_request::Suite::SuiteToml),
            resume_run_id: args.resume.clone().unwrap_or_default(),
        })
        .await
        .map_err(rpc)?
        .into_inner();
    let id = started.run_id;
    announce(&id, args);
    let mut stream = client
        .watch_evaluation(v1::WatchEvaluationRequest { run_id: id.clone() })
        .await
        .map_err(rpc)?
        .into_inner();
    let bar = Progress::new();
    let mut last = None;
    while let Some(run) = stream.next().await {
        let run = run.map_err(rpc)?;
        let summary = summary_of_run(&run, suite.as_ref());
        bar.show(&summary.statistics);
        last = Some(summary);
    }
    bar.finish();
    let summary = match last {
        Some(s) if s.state.is_terminal() => s,
        _ => {
            let run = client
                .get_evaluation(v1::GetEvaluationRequest { run_id: id })
                .await
                .map_err(rpc)?
                .into_inner();
            summary_of_run(&run, suite.as_ref())
        }
    };
    let report = write(&summary, suite.as_ref(), &args.out)?;
    conclude(&summary, &report)
}

/// A server's `EvaluationRun` as a summary for the report. The wire form has no per-task
/// numbers, means or per-policy condition counts; those stay empty.
fn summary_of_run(run: &v1::EvaluationRun, suite: Option<&ValidSuite>) -> RunSummary {
    let state = match v1::RunState::try_from(run.state) {
        Ok(v1::RunState::Succeeded) => RunState::Succeeded,
        Ok(v1::RunState::Failed) => RunState::Failed,
        Ok(v1::RunState::Cancelled) => RunState::Cancelled,
        Ok(v1::RunState::Running) => RunState::Running,
        Ok(v1::RunState::Pending | v1::RunState::Unspecified) | Err(_) => RunState::Pending,
    };
    let confidence = suite.map_or(0.95, |s| s.bootstrap().confidence);
    let complete = state == RunState::Succeeded && run.completed == run.total;
    let per_policy = if run.policies.is_empty() {
        0
    } else {
        run.total / run.policies.len() as u64
    };
    let known = |rate: f64| (run.completed > 0).then_some(rate);
    let policies = run
        .policies
        .iter()
        .map(|p| {
            let given = suite
                .and_then(|s| s.policy_index(&p.name))
                .and_then(|i| suite.map(|s| s.policies()[i].reference_success_rate))
                .flatten();
            PolicyStats {
                name: p.name.clone(),
                conditions: if complete { per_policy } else { 0 },
                successes: 0,
                estimated_success_rate: known(p.estimated_success_rate),
                estimated_wilson: p.estimated_wilson.map(|i| Interval {
                    lower: i.lower,
                    upper: i.upper,
                }),
                reference_success_rate: known(p.reference_success_rate),
                reference_source: if given.is_some() {
                    ReferenceSource::Suite
                } else {
                    ReferenceSource::Episodes
                },
                reference_successes: 0,
                mean_q: None,
                mean_p: None,
                mean_a: None,
                mean_u: None,
                estimated_rank: (p.estimated_rank > 0.0).then_some(p.estimated_rank),
                reference_rank: (p.reference_rank > 0.0).then_some(p.reference_rank),
                tasks: Vec::new(),
            }
        })
        .collect();
    let ranking = run.metrics.as_ref().map(|m| {
        let correlation = |c: &Option<v1::Correlation>| {
            c.as_ref().map(|c| Correlation {
                value: c.value,
                p_value: c.p_value,
            })
        };
        let intervals = m.intervals.as_ref().map(|i| {
            let metric = |mi: &Option<v1::MetricInterval>| MetricInterval {
                interval: mi.as_ref().and_then(|mi| mi.interval).map(|v| Interval {
                    lower: v.lower,
                    upper: v.upper,
                }),
                defined_resamples: mi.as_ref().map_or(0, |mi| mi.defined_resamples as usize),
            };
            (
                RankingIntervals {
                    pearson: metric(&i.pearson),
                    spearman: metric(&i.spearman),
                    kendall: metric(&i.kendall),
                    mmrv: metric(&i.mmrv),
                    mae_pp: metric(&i.mae_pp),
                },
                BootstrapConfig {
                    resamples: i.resamples as usize,
                    confidence: i.confidence,
                    seed: suite.map_or(0, |s| s.bootstrap().seed),
                },
            )
        });
        RankingStats {
            metrics: pelican_stats::RankingMetrics {
                pearson: correlation(&m.pearson),
                spearman: correlation(&m.spearman),
                kendall: correlation(&m.kendall),
                mmrv: m.mmrv,
                mae_pp: m.mae_pp,
            },
            intervals: intervals.map(|(i, _)| i),
            bootstrap: intervals.map(|(_, b)| b),
        }
    });
    let gates = run
        .gates
        .iter()
        .map(|g| GateOutcome {
            name: g.name.clone(),
            kind: suite
                .and_then(|s| s.gates().iter().find(|sg| sg.name == g.name))
                .map_or(String::new(), |sg| sg.gate.kind().to_string()),
            passed: g.passed,
            detail: g.detail.clone(),
        })
        .collect();
    RunSummary {
        run_id: run.run_id.clone(),
        suite_name: run.suite_name.clone(),
        suite_sha256: run.suite_sha256.clone(),
        inputs_sha256: String::new(),
        state,
        error: (!run.error.is_empty()).then(|| run.error.clone()),
        interrupted: false,
        models: run
            .models
            .iter()
            .map(|m| ModelVersion {
                component: m.component.clone(),
                name: m.name.clone(),
                sha256: m.sha256.clone(),
            })
            .collect(),
        created: pelican_engine::run_store::unix_now(),
        finished: None,
        statistics: RunStatistics {
            completed: run.completed,
            total: run.total,
            complete,
            lambda: None,
            tau_succ: None,
            confidence,
            tasks: Vec::new(),
            policies,
            ranking,
            ranking_unresolved: run.ranking_unresolved,
            unresolved_pairs: Vec::new(),
            gates,
            pairwise: run.pairwise.as_ref().map(pairwise_from_wire),
        },
    }
}

/// The server's pairwise ranking back in the engine's form (docs/ARCHITECTURE.md, "Reward,
/// GRPO and Bradley-Terry").
fn pairwise_from_wire(p: &v1::PairwiseRanking) -> PairwiseStats {
    let correlation = |c: &Option<v1::Correlation>| {
        c.as_ref().map(|c| Correlation {
            value: c.value,
            p_value: c.p_value,
        })
    };
    let outcome = if p.not_rankable.is_empty() {
        PairwiseOutcome::Ranked(PairwiseRanking {
            model: if p.davidson {
                PairwiseModel::Davidson
            } else {
                PairwiseModel::BradleyTerry
            },
            tie_parameter: p.davidson.then_some(p.tie_parameter),
            log_likelihood: p.log_likelihood,
            policies: p
                .policies
                .iter()
                .map(|s| PairwisePolicy {
                    name: s.name.clone(),
                    log_strength: s.log_strength,
                    standard_error: s.standard_error,
                    interval: s.interval.map_or(
                        Interval {
                            lower: f64::NAN,
                            upper: f64::NAN,
                        },
                        |i| Interval {
                            lower: i.lower,
                            upper: i.upper,
                        },
                    ),
                    rank: s.rank as usize,
                    best_rank: s.best_rank as usize,
                    worst_rank: s.worst_rank as usize,
                })
                .collect(),
            kendall_estimated: correlation(&p.kendall_estimated),
            kendall_reference: correlation(&p.kendall_reference),
        })
    } else {
        PairwiseOutcome::NotRankable {
            reason: p.not_rankable.clone(),
        }
    };
    PairwiseStats {
        tie_margin: p.tie_margin,
        confidence: p.confidence,
        judgements: p.judgements,
        decisive: p.decisive,
        ties: p.ties,
        outcome,
    }
}
