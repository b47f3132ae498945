//! `Selection` and `Rollouts` on a coordinator with `--workers`: each call is sent whole to one
//! worker of the [`WorkerPool`] (see [`crate::remote`]), and its answer relayed unchanged.

use std::pin::Pin;

use futures::{Stream, StreamExt};
use pelican_proto::v1;
use tonic::{Request, Response, Status};

use crate::remote::WorkerPool;

/// SelectAction, answered by a worker.
#[derive(Debug, Clone)]
pub struct ForwardedSelection {
    pool: WorkerPool,
}

impl ForwardedSelection {
    pub fn new(pool: WorkerPool) -> Self {
        Self { pool }
    }
}

#[tonic::async_trait]
impl v1::selection_server::Selection for ForwardedSelection {
    #[tracing::instrument(skip_all, fields(rpc = "SelectAction", forwarded = true))]
    async fn select_action(
        &self,
        request: Request<v1::SelectActionRequest>,
    ) -> Result<Response<v1::SelectActionResponse>, Status> {
        self.pool.select_action(request).await
    }
}

/// GenerateRollouts, streamed from a worker.
#[derive(Debug, Clone)]
pub struct ForwardedRollouts {
    pool: WorkerPool,
}

impl ForwardedRollouts {
    pub fn new(pool: WorkerPool) -> Self {
        Self { pool }
    }
}

type Relayed = Pin<Box<dyn Stream<Item = Result<v1::RolloutCandidate, Status>> + Send + 'static>>;

#[tonic::async_trait]
impl v1::rollouts_server::Rollouts for ForwardedRollouts {
    type GenerateRolloutsStream = Relayed;

    #[tracing::instrument(skip_all, fields(rpc = "GenerateRollouts", forwarded = true))]
    async fn generate_rollouts(
        &self,
        request: Request<v1::GenerateRolloutsRequest>,
    ) -> Result<Response<Self::GenerateRolloutsStream>, Status> {
        let response = self.pool.generate_rollouts(request).await?;
        let (metadata, stream, extensions) = response.into_parts();
        let relayed: Relayed = Box::pin(stream.map(|item| item));
        Ok(Response::from_parts(metadata, relayed, extensions))
    }
}
