//! Interactive calls sent to workers (`pelican serve --workers ADDR,...`; docs/ARCHITECTURE.md,
//! "Backends" and "Runs at scale").
//!
//! Each SelectAction or GenerateRollouts call goes whole to one worker (its candidates share the
//! first-frame encoding and batch there), chosen by tower's power-of-two-choices balancer on load
//! (requests in flight per worker). Workers enter the balancer when their `grpc.health.v1`
//! check of the service answers SERVING and leave it when it does not (checked every
//! [`HEALTH_INTERVAL`]). A call whose worker fails at the transport (killed, unreachable) takes
//! that worker out at once and is sent once more to another: both calls are idempotent (the same
//! request, seed included, gives the same answer, which is also the selection cache's key). The
//! client's deadline goes with the call as `grpc-timeout` (what is left of it), and a cancelled
//! call drops the forwarded one, which resets its HTTP/2 stream and cancels it on the worker.

use std::collections::HashMap;
use std::convert::Infallible;
use std::sync::{Arc, Mutex};
use std::task::{Context, Poll};
use std::time::{Duration, Instant};

use futures::future::BoxFuture;
use pelican_proto::v1;
use tokio::sync::mpsc;
use tokio_stream::wrappers::UnboundedReceiverStream;
use tonic::body::Body;
use tonic::transport::{Channel, Endpoint};
use tonic::{Request, Response, Status};
use tower::BoxError;
use tower::balance::p2c::Balance;
use tower::discover::Change;
use tower::load::{CompleteOnResponse, PendingRequests};
use tower::util::BoxCloneSyncService;

/// How often each worker's health is checked.
pub const HEALTH_INTERVAL: Duration = Duration::from_millis(500);

type Http = BoxCloneSyncService<http::Request<Body>, http::Response<Body>, BoxError>;
type Member = PendingRequests<Tagged>;

/// A transport failure of one worker, tagged with its address so the caller can take it out.
#[derive(Debug, thiserror::Error)]
#[error("worker {addr}: {source}")]
pub struct WorkerError {
    pub addr: String,
    #[source]
    pub source: BoxError,
}

/// A failed forwarded call, as a concrete error type: tonic's generated client needs its
/// service's error to convert into a boxed error for every lifetime, which a boxed error
/// itself does not satisfy in a `Send` future.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct ForwardError(#[source] BoxError);

/// The balancer as a service with a concrete error type (see [`ForwardError`]).
#[derive(Clone)]
pub struct Forward(Http);

impl tower::Service<http::Request<Body>> for Forward {
    type Response = http::Response<Body>;
    type Error = ForwardError;
    type Future = BoxFuture<'static, Result<Self::Response, ForwardError>>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), ForwardError>> {
        self.0.poll_ready(cx).map_err(ForwardError)
    }

    fn call(&mut self, request: http::Request<Body>) -> Self::Future {
        let call = self.0.call(request);
        Box::pin(async move { call.await.map_err(ForwardError) })
    }
}

/// A worker's channel whose errors name the worker.
#[derive(Debug, Clone)]
pub struct Tagged {
    addr: String,
    channel: Channel,
}

impl tower::Service<http::Request<Body>> for Tagged {
    type Response = http::Response<Body>;
    type Error = BoxError;
    type Future = BoxFuture<'static, Result<Self::Response, BoxError>>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), BoxError>> {
        let addr = &self.addr;
        self.channel.poll_ready(cx).map_err(|e| {
            Box::new(WorkerError {
                addr: addr.clone(),
                source: e.into(),
            }) as BoxError
        })
    }

    fn call(&mut self, request: http::Request<Body>) -> Self::Future {
        let addr = self.addr.clone();
        let call = self.channel.call(request);
        Box::pin(async move {
            call.await.map_err(|e| {
                Box::new(WorkerError {
                    addr,
                    source: e.into(),
                }) as BoxError
            })
        })
    }
}

struct Shared {
    changes: mpsc::UnboundedSender<Result<Change<String, Member>, Infallible>>,
    /// Whether each worker is in the balancer now.
    healthy: Mutex<HashMap<String, bool>>,
    channels: HashMap<String, Channel>,
}

impl Shared {
    fn set(&self, addr: &str, healthy: bool) {
        let mut states = self
            .healthy
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        let was = states.insert(addr.to_string(), healthy).unwrap_or(false);
        if was == healthy {
            return;
        }
        let change = if healthy {
            let channel = self.channels[addr].clone();
            let member = PendingRequests::new(
                Tagged {
                    addr: addr.to_string(),
                    channel,
                },
                CompleteOnResponse::default(),
            );
            Change::Insert(addr.to_string(), member)
        } else {
            Change::Remove(addr.to_string())
        };
        tracing::info!(worker = %addr, healthy, "worker balancer membership changed");
        let _ = self.changes.send(Ok(change));
    }
}

/// The workers interactive calls go to.
#[derive(Clone)]
pub struct WorkerPool {
    balanced: Http,
    shared: Arc<Shared>,
}

impl std::fmt::Debug for WorkerPool {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("WorkerPool")
            .field("workers", &self.shared.channels.keys().collect::<Vec<_>>())
            .finish_non_exhaustive()
    }
}

impl WorkerPool {
    /// A pool over `addrs` (`host:port` or `http://host:port`); connections are made lazily and
    /// each worker joins the balancer once its health check passes. Needs a tokio runtime.
    pub fn new(addrs: &[String]) -> Result<Self, String> {
        if addrs.is_empty() {
            return Err("--workers names no worker".into());
        }
        let mut channels = HashMap::new();
        for addr in addrs {
            let uri = if addr.contains("://") {
                addr.clone()
            } else {
                format!("http://{addr}")
            };
            let endpoint = Endpoint::from_shared(uri.clone())
                .map_err(|e| format!("--workers: `{addr}` is not an address: {e}"))?
                .connect_timeout(Duration::from_secs(2))
                .tcp_nodelay(true);
            channels.insert(addr.clone(), endpoint.connect_lazy());
        }
        let (tx, rx) = mpsc::unbounded_channel();
        let balance = Balance::new(UnboundedReceiverStream::new(rx));
        let buffered = tower::buffer::Buffer::new(balance, 1024);
        let shared = Arc::new(Shared {
            changes: tx,
            healthy: Mutex::new(HashMap::new()),
            channels,
        });
        for (addr, channel) in &shared.channels {
            tokio::spawn(watch_health(
                Arc::downgrade(&shared),
                addr.clone(),
                channel.clone(),
            ));
        }
        Ok(Self {
            balanced: BoxCloneSyncService::new(buffered),
            shared,
        })
    }

    /// Workers in the balancer now.
    pub fn healthy(&self) -> Vec<String> {
        let states = self
            .shared
            .healthy
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        let mut up: Vec<String> = states
            .iter()
            .filter(|(_, h)| **h)
            .map(|(a, _)| a.clone())
            .collect();
        up.sort();
        up
    }

    /// Sends SelectAction to a worker (and once more to another if that worker fails).
    pub async fn select_action(
        &self,
        request: Request<v1::SelectActionRequest>,
    ) -> Result<Response<v1::SelectActionResponse>, Status> {
        self.forward(request, |service, outgoing| async move {
            v1::selection_client::SelectionClient::new(service)
                .max_decoding_message_size(usize::MAX)
                .max_encoding_message_size(usize::MAX)
                .select_action(outgoing)
                .await
        })
        .await
    }

    /// Sends GenerateRollouts to a worker and relays its stream; retried on another worker only
    /// when the first fails before answering.
    pub async fn generate_rollouts(
        &self,
        request: Request<v1::GenerateRolloutsRequest>,
    ) -> Result<Response<tonic::Streaming<v1::RolloutCandidate>>, Status> {
        self.forward(request, |service, outgoing| async move {
            v1::rollouts_client::RolloutsClient::new(service)
                .max_decoding_message_size(usize::MAX)
                .max_encoding_message_size(usize::MAX)
                .generate_rollouts(outgoing)
                .await
        })
        .await
    }

    /// One call through the balancer with the caller's metadata and deadline, sent once more
    /// (to another worker: the failed one is out of the balancer by then) when its worker fails
    /// at the transport. Answers a worker gave, errors included, are relayed as they are.
    async fn forward<T: Clone, R, F, Fut>(
        &self,
        request: Request<T>,
        call: F,
    ) -> Result<Response<R>, Status>
    where
        F: Fn(Forward, Request<T>) -> Fut,
        Fut: std::future::Future<Output = Result<Response<R>, Status>>,
    {
        let deadline = crate::deadline::of(&request);
        let (metadata, _, message) = request.into_parts();
        self.any_healthy()?;
        let mut last = None;
        for _ in 0..2 {
            let outgoing = outgoing(&metadata, message.clone(), deadline)?;
            match within(deadline, call(Forward(self.balanced.clone()), outgoing)).await {
                Err(status) => match self.failed_worker(&status) {
                    Some(addr) => {
                        tracing::warn!(worker = %addr, %status, "worker failed; retrying the call on another");
                        last = Some(status);
                    }
                    None => return Err(status),
                },
                ok => return ok,
            }
        }
        Err(last.unwrap_or_else(|| Status::unavailable("no worker answered")))
    }

    /// UNAVAILABLE, naming the workers, when none is in the balancer (instead of waiting).
    fn any_healthy(&self) -> Result<(), Status> {
        if self.healthy().is_empty() {
            let mut all: Vec<&String> = self.shared.channels.keys().collect();
            all.sort();
            return Err(Status::unavailable(format!(
                "no healthy worker: none of {all:?} answers its health check as SERVING"
            )));
        }
        Ok(())
    }

    /// The worker a failed call went to, taken out of the balancer, when the failure was its
    /// transport's (not an answer the worker gave).
    fn failed_worker(&self, status: &Status) -> Option<String> {
        let mut source = std::error::Error::source(status);
        while let Some(error) = source {
            if let Some(worker) = error.downcast_ref::<WorkerError>() {
                self.shared.set(&worker.addr, false);
                return Some(worker.addr.clone());
            }
            source = error.source();
        }
        None
    }
}

/// The forwarded request: the caller's metadata (its bearer token, its trace headers), the same
/// message, and what is left of its deadline.
fn outgoing<T>(
    metadata: &tonic::metadata::MetadataMap,
    message: T,
    deadline: Option<Instant>,
) -> Result<Request<T>, Status> {
    let mut headers = metadata.clone().into_headers();
    headers.remove("grpc-timeout");
    let mut request = Request::from_parts(
        tonic::metadata::MetadataMap::from_headers(headers),
        tonic::Extensions::default(),
        message,
    );
    if let Some(at) = deadline {
        let left = at.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return Err(Status::deadline_exceeded(
                "the deadline passed before a worker was chosen",
            ));
        }
        request.set_timeout(left);
    }
    Ok(request)
}

/// The call, bounded by the client's deadline (the balancer waits while no worker is ready).
async fn within<T>(
    deadline: Option<Instant>,
    call: impl std::future::Future<Output = Result<Response<T>, Status>>,
) -> Result<Response<T>, Status> {
    match deadline {
        Some(at) => tokio::time::timeout(at.saturating_duration_since(Instant::now()), call)
            .await
            .unwrap_or_else(|_| Err(Status::deadline_exceeded("no worker answered in time"))),
        None => call.await,
    }
}

/// Checks one worker's Selection service health every [`HEALTH_INTERVAL`] and keeps its
/// balancer membership in step; ends when the pool is dropped.
async fn watch_health(shared: std::sync::Weak<Shared>, addr: String, channel: Channel) {
    let mut client = tonic_health::pb::health_client::HealthClient::new(channel);
    loop {
        let mut request = Request::new(tonic_health::pb::HealthCheckRequest {
            service: v1::selection_server::SERVICE_NAME.to_string(),
        });
        request.set_timeout(HEALTH_INTERVAL * 2);
        let healthy = matches!(
            client.check(request).await,
            Ok(response) if response.get_ref().status
                == tonic_health::pb::health_check_response::ServingStatus::Serving as i32
        );
        let Some(shared) = shared.upgrade() else {
            return;
        };
        shared.set(&addr, healthy);
        drop(shared);
        tokio::time::sleep(HEALTH_INTERVAL).await;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn forwarded_calls_carry_the_metadata_and_what_is_left_of_the_deadline() {
        let mut incoming = Request::new(());
        incoming
            .metadata_mut()
            .insert("authorization", "Bearer t0k3n".parse().unwrap());
        incoming
            .metadata_mut()
            .insert("grpc-timeout", "5S".parse().unwrap());
        let deadline = crate::deadline::of(&incoming);
        std::thread::sleep(Duration::from_millis(20));
        let (metadata, _, ()) = incoming.into_parts();
        let out = outgoing(&metadata, 7u32, deadline).unwrap();
        assert_eq!(*out.get_ref(), 7);
        assert_eq!(out.metadata().get("authorization").unwrap(), "Bearer t0k3n");
        let left = crate::deadline::parse(
            out.metadata()
                .get("grpc-timeout")
                .unwrap()
                .to_str()
                .unwrap(),
        )
        .unwrap();
        assert!(
            left < Duration::from_secs(5) && left > Duration::from_secs(4),
            "{left:?}"
        );
        // Without a deadline none is invented; a passed one is refused before any worker.
        assert!(
            outgoing(&metadata, 1u8, None)
                .unwrap()
                .metadata()
                .get("grpc-timeout")
                .is_none()
        );
        let passed = Some(Instant::now() - Duration::from_millis(1));
        assert_eq!(
            outgoing(&metadata, 1u8, passed).unwrap_err().code(),
            tonic::Code::DeadlineExceeded
        );
    }
}
