//! `pelican.v1.Evaluation`: RankPolicies on given rates, and evaluation runs (report Sec. 4.6)
//! executed in the server on its world model and evaluator: StartEvaluation (a suite by name
//! from the suite folder, or inline TOML; or a run to resume), GetEvaluation, WatchEvaluation
//! (the run's state after every finished item until it ends) and CancelEvaluation.

use std::pin::Pin;
use std::time::Instant;

use futures::Stream;
use pelican_engine::EngineError;
use pelican_engine::ranking::RankingReport;
use pelican_engine::run_store::RunState;
use pelican_engine::runs::pairwise::{PairwiseOutcome, PairwiseStats};
use pelican_engine::runs::summary::RunSummary;
use pelican_engine::runs::{RunManager, SuiteSource};
use pelican_engine::validation::FieldPath;
use pelican_proto::v1;
use pelican_proto::v1::evaluation_server::Evaluation;
use pelican_stats::PairwiseModel;
use tonic::{Request, Response, Status};

use crate::{convert, observe, status};

#[derive(Debug, Clone)]
pub struct EvaluationService {
    runs: RunManager,
}

impl EvaluationService {
    pub fn new(runs: RunManager) -> Self {
        Self { runs }
    }
}

type RunStream = Pin<Box<dyn Stream<Item = Result<v1::EvaluationRun, Status>> + Send + 'static>>;

/// Engine run state -> wire state. A run whose process stopped (interrupted) is FAILED with an
/// error saying how to resume it: nothing will change until someone does.
fn run_state(summary: &RunSummary) -> v1::RunState {
    match summary.state {
        RunState::Running if summary.interrupted => v1::RunState::Failed,
        RunState::Pending => v1::RunState::Pending,
        RunState::Running => v1::RunState::Running,
        RunState::Succeeded => v1::RunState::Succeeded,
        RunState::Failed => v1::RunState::Failed,
        RunState::Cancelled => v1::RunState::Cancelled,
    }
}

/// The wire form of a run. Undefined per-policy numbers (no finished condition yet) are 0 on
/// the wire, where proto3 has no absent doubles; `completed` tells them apart.
pub fn run_message(summary: RunSummary) -> v1::EvaluationRun {
    let state = run_state(&summary);
    let RunSummary {
        run_id,
        suite_name,
        suite_sha256,
        // Not on the wire (EvaluationRun has no field for it); reports and manifests carry it.
        inputs_sha256: _,
        state: _,
        error,
        interrupted: _,
        models,
        created: _,
        finished: _,
        statistics,
    } = summary;
    let policies = statistics
        .policies
        .iter()
        .map(|p| v1::PolicyRanking {
            name: p.name.clone(),
            estimated_success_rate: p.estimated_success_rate.unwrap_or(0.0),
            reference_success_rate: p.reference_success_rate.unwrap_or(0.0),
            estimated_rank: p.estimated_rank.unwrap_or(0.0),
            reference_rank: p.reference_rank.unwrap_or(0.0),
            estimated_wilson: p.estimated_wilson.map(convert::interval),
        })
        .collect();
    let metrics = statistics.ranking.as_ref().and_then(|r| {
        // Reuse the RankPolicies conversion (metrics plus bootstrap intervals).
        convert::rank_response(RankingReport {
            metrics: r.metrics,
            intervals: r.intervals,
            bootstrap: r.bootstrap.unwrap_or_default(),
            policies: Vec::new(),
        })
        .metrics
    });
    let gates = statistics
        .gates
        .iter()
        .map(|g| v1::GateResult {
            name: g.name.clone(),
            passed: g.passed,
            detail: g.detail.clone(),
        })
        .collect();
    v1::EvaluationRun {
        run_id,
        suite_name,
        suite_sha256,
        state: state as i32,
        completed: statistics.completed,
        total: statistics.total,
        policies,
        metrics,
        ranking_unresolved: statistics.ranking_unresolved,
        gates,
        error: error.unwrap_or_default(),
        models: models.iter().map(convert::model_version).collect(),
        pairwise: statistics.pairwise.as_ref().map(pairwise_message),
    }
}

/// The wire form of the pairwise ranking (docs/ARCHITECTURE.md, "Reward, GRPO and
/// Bradley-Terry"); `not_rankable` carries the reason when there is no estimate.
fn pairwise_message(p: &PairwiseStats) -> v1::PairwiseRanking {
    let mut out = v1::PairwiseRanking {
        tie_margin: p.tie_margin,
        confidence: p.confidence,
        judgements: p.judgements,
        decisive: p.decisive,
        ties: p.ties,
        ..v1::PairwiseRanking::default()
    };
    match &p.outcome {
        PairwiseOutcome::NotRankable { reason } => out.not_rankable = reason.clone(),
        PairwiseOutcome::Ranked(r) => {
            let correlation = |c: pelican_stats::Correlation| v1::Correlation {
                value: c.value,
                p_value: c.p_value,
            };
            out.davidson = match r.model {
                PairwiseModel::BradleyTerry => false,
                PairwiseModel::Davidson => true,
            };
            out.tie_parameter = r.tie_parameter.unwrap_or(0.0);
            out.log_likelihood = r.log_likelihood;
            out.kendall_estimated = r.kendall_estimated.map(correlation);
            out.kendall_reference = r.kendall_reference.map(correlation);
            out.policies = r
                .policies
                .iter()
                .map(|s| v1::PairwiseStrength {
                    name: s.name.clone(),
                    log_strength: s.log_strength,
                    standard_error: s.standard_error,
                    interval: Some(convert::interval(s.interval)),
                    rank: u32::try_from(s.rank).unwrap_or(u32::MAX),
                    best_rank: u32::try_from(s.best_rank).unwrap_or(u32::MAX),
                    worst_rank: u32::try_from(s.worst_rank).unwrap_or(u32::MAX),
                })
                .collect();
        }
    }
    out
}

fn is_final(run: &v1::EvaluationRun) -> bool {
    matches!(
        v1::RunState::try_from(run.state),
        Ok(v1::RunState::Succeeded | v1::RunState::Failed | v1::RunState::Cancelled)
    )
}

#[tonic::async_trait]
impl Evaluation for EvaluationService {
    #[tracing::instrument(skip_all, fields(rpc = "RankPolicies"))]
    async fn rank_policies(
        &self,
        request: Request<v1::RankPoliciesRequest>,
    ) -> Result<Response<v1::RankPoliciesResponse>, Status> {
        let started = Instant::now();
        let request = request.into_inner();
        let result = async {
            let valid = convert::rank_request(request)
                .map_err(|e| status::to_status(EngineError::Invalid(e)))?;
            // The bootstrap is CPU-bound: keep it off the async workers.
            let report =
                tokio::task::spawn_blocking(move || pelican_engine::ranking::rank_policies(&valid))
                    .await
                    .map_err(|e| {
                        status::to_status(EngineError::Internal(format!("ranking task: {e}")))
                    })?
                    .map_err(status::to_status)?;
            Ok(Response::new(convert::rank_response(report)))
        }
        .await;
        observe::record("RankPolicies", started, &result);
        result
    }

    #[tracing::instrument(skip_all, fields(rpc = "StartEvaluation"))]
    async fn start_evaluation(
        &self,
        request: Request<v1::StartEvaluationRequest>,
    ) -> Result<Response<v1::StartEvaluationResponse>, Status> {
        let started = Instant::now();
        let v1::StartEvaluationRequest {
            suite,
            resume_run_id,
        } = request.into_inner();
        let result = async {
            let source = match suite {
                Some(v1::start_evaluation_request::Suite::SuiteName(name)) => {
                    Some(SuiteSource::Name(name))
                }
                Some(v1::start_evaluation_request::Suite::SuiteToml(text)) => {
                    Some(SuiteSource::Inline(text))
                }
                None => None,
            };
            let resume = (!resume_run_id.is_empty()).then_some(resume_run_id);
            if source.is_none() && resume.is_none() {
                return Err(EngineError::Invalid(FieldPath::root("suite").error(
                    "is required: set suite_name or suite_toml (or resume_run_id to resume a run)",
                )));
            }
            let run_id = self.runs.start(source, resume).await?;
            tracing::info!(run = %run_id, "evaluation run started");
            Ok(v1::StartEvaluationResponse { run_id })
        }
        .await
        .map(Response::new)
        .map_err(status::to_status);
        observe::record("StartEvaluation", started, &result);
        result
    }

    #[tracing::instrument(skip_all, fields(rpc = "GetEvaluation"))]
    async fn get_evaluation(
        &self,
        request: Request<v1::GetEvaluationRequest>,
    ) -> Result<Response<v1::EvaluationRun>, Status> {
        let started = Instant::now();
        let v1::GetEvaluationRequest { run_id } = request.into_inner();
        let result = self
            .runs
            .get(&run_id)
            .await
            .map(|s| Response::new(run_message(s)))
            .map_err(status::to_status);
        observe::record("GetEvaluation", started, &result);
        result
    }

    type WatchEvaluationStream = RunStream;

    #[tracing::instrument(skip_all, fields(rpc = "WatchEvaluation"))]
    async fn watch_evaluation(
        &self,
        request: Request<v1::WatchEvaluationRequest>,
    ) -> Result<Response<Self::WatchEvaluationStream>, Status> {
        let started = Instant::now();
        let v1::WatchEvaluationRequest { run_id } = request.into_inner();
        let result = self
            .runs
            .watch(&run_id)
            .await
            .map(|rx| {
                // One message per change (the current state first); the stream ends after a
                // final state, or when the run's task is gone.
                let stream = futures::stream::unfold((rx, false), |(mut rx, done)| async move {
                    if done || rx.changed().await.is_err() {
                        return None;
                    }
                    let run = run_message(rx.borrow_and_update().clone());
                    let done = is_final(&run);
                    Some((Ok(run), (rx, done)))
                });
                Response::new(Box::pin(stream) as RunStream)
            })
            .map_err(status::to_status);
        observe::record("WatchEvaluation", started, &result);
        result
    }

    #[tracing::instrument(skip_all, fields(rpc = "CancelEvaluation"))]
    async fn cancel_evaluation(
        &self,
        request: Request<v1::CancelEvaluationRequest>,
    ) -> Result<Response<v1::EvaluationRun>, Status> {
        let started = Instant::now();
        let v1::CancelEvaluationRequest { run_id } = request.into_inner();
        let result = self
            .runs
            .cancel(&run_id)
            .await
            .map(|s| Response::new(run_message(s)))
            .map_err(status::to_status);
        observe::record("CancelEvaluation", started, &result);
        result
    }
}
