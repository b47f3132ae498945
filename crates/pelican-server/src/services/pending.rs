//! Services whose engines are not part of this build yet. They are registered so that clients
//! see the whole API (and reflection lists it), and every RPC answers UNIMPLEMENTED with a
//! message naming the missing component instead of inventing an answer.

use pelican_engine::EngineError;
use pelican_engine::components::Component;
use pelican_proto::v1;
use tonic::{Request, Response, Status};

use crate::status;

fn not_built<T>(component: Component) -> Result<T, Status> {
    Err(status::to_status(EngineError::NotImplemented(component)))
}

#[derive(Debug, Default, Clone)]
pub struct PendingSelection;

#[tonic::async_trait]
impl v1::selection_server::Selection for PendingSelection {
    async fn select_action(
        &self,
        _request: Request<v1::SelectActionRequest>,
    ) -> Result<Response<v1::SelectActionResponse>, Status> {
        not_built(Component::Selection)
    }
}
