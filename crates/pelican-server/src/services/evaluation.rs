//! `pelican.v1.Evaluation`.

use std::pin::Pin;
use std::time::Instant;

use futures::Stream;
use pelican_engine::EngineError;
use pelican_engine::components::Component;
use pelican_proto::v1;
use pelican_proto::v1::evaluation_server::Evaluation;
use tonic::{Request, Response, Status};

use crate::{convert, observe, status};

#[derive(Debug, Default, Clone)]
pub struct EvaluationService;

type RunStream = Pin<Box<dyn Stream<Item = Result<v1::EvaluationRun, Status>> + Send + 'static>>;

fn runs_not_built<T>() -> Result<T, Status> {
    Err(status::to_status(EngineError::NotImplemented(
        Component::EvaluationRuns,
    )))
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

    async fn start_evaluation(
        &self,
        _request: Request<v1::StartEvaluationRequest>,
    ) -> Result<Response<v1::StartEvaluationResponse>, Status> {
        runs_not_built()
    }

    async fn get_evaluation(
        &self,
        _request: Request<v1::GetEvaluationRequest>,
    ) -> Result<Response<v1::EvaluationRun>, Status> {
        runs_not_built()
    }

    type WatchEvaluationStream = RunStream;

    async fn watch_evaluation(
        &self,
        _request: Request<v1::WatchEvaluationRequest>,
    ) -> Result<Response<Self::WatchEvaluationStream>, Status> {
        runs_not_built()
    }

    async fn cancel_evaluation(
        &self,
        _request: Request<v1::CancelEvaluationRequest>,
    ) -> Result<Response<v1::EvaluationRun>, Status> {
        runs_not_built()
    }
}
