//! Server assembly: services with message-size limits, grpc.health.v1 driven by what is
//! loaded, reflection v1, optional Prometheus metrics, and graceful shutdown that finishes the
//! calls in flight.

use std::future::Future;

use pelican_proto::v1;
use tokio::net::TcpListener;
use tokio_stream::wrappers::TcpListenerStream;
use tonic::server::NamedService;
use tonic::transport::Server;

use crate::config::ServerConfig;
use crate::services::embodiments::EmbodimentsService;
use crate::services::evaluation::EvaluationService;
use crate::services::evaluator::EvaluatorService;
use crate::services::imagination::ImaginationService;
use crate::services::rollouts::RolloutsService;
use crate::services::selection::SelectionService;

/// The loaded backends a server serves. Absent ones make their services NOT_SERVING and their
/// RPCs UNAVAILABLE with the flag that would load them.
#[derive(Debug, Clone, Default)]
pub struct Backends {
    pub evaluator: Option<pelican_engine::evaluator::EvaluatorHandle>,
    pub embodiments: Option<pelican_engine::embodiment::Embodiments>,
    pub world_model: Option<pelican_engine::world_model::WorldModelHandle>,
}

impl Backends {
    /// World model and evaluator together, when both are loaded (selection and runs need both).
    pub fn imagination(&self) -> Option<pelican_engine::imagination::Imagination> {
        match (&self.world_model, &self.evaluator) {
            (Some(w), Some(e)) => Some(pelican_engine::imagination::Imagination::new(
                w.clone(),
                e.clone(),
            )),
            _ => None,
        }
    }
}

/// Failures to start or run the server.
#[derive(Debug, thiserror::Error)]
pub enum ServerError {
    #[error("cannot build the reflection service: {0}")]
    Reflection(#[from] tonic_reflection::server::Error),
    #[error("cannot start the Prometheus exporter on {addr}: {reason}")]
    Metrics { addr: String, reason: String },
    #[error("gRPC transport failed: {0}")]
    Transport(#[from] tonic::transport::Error),
    #[error(transparent)]
    Tls(#[from] crate::tls::TlsError),
    #[error("invalid imagination-session limits: {0}")]
    Sessions(String),
    #[error("--workers: {0}")]
    Workers(String),
}

/// Installs the Prometheus exporter (plain HTTP on its own port, as operators expect for gRPC
/// services), with histogram buckets for latencies ([`crate::rpc_metrics::install`]). Call once
/// per process, inside a tokio runtime.
pub fn install_metrics(addr: std::net::SocketAddr) -> Result<(), ServerError> {
    crate::rpc_metrics::install(addr).map_err(|reason| ServerError::Metrics {
        addr: addr.to_string(),
        reason,
    })?;
    metrics::gauge!("pelican_build_info", "version" => env!("CARGO_PKG_VERSION")).set(1.0);
    Ok(())
}

/// Serves the pelican API on `listener` until `shutdown` resolves, then stops accepting calls
/// and waits for the calls in flight to finish.
pub async fn serve(
    config: ServerConfig,
    backends: Backends,
    listener: TcpListener,
    shutdown: impl Future<Output = ()> + Send,
) -> Result<(), ServerError> {
    if let Some(addr) = config.metrics_addr {
        install_metrics(addr)?;
    }
    let limit = config.max_message_bytes;

    let (health_reporter, health_service) = tonic_health::server::health_reporter();
    // Only services whose backend is loaded report SERVING; load balancers and clients can
    // wait on the model services.
    health_reporter
        .set_serving::<v1::evaluation_server::EvaluationServer<EvaluationService>>()
        .await;
    type EmbodimentsServer = v1::embodiments_server::EmbodimentsServer<EmbodimentsService>;
    if backends.embodiments.is_some() {
        health_reporter.set_serving::<EmbodimentsServer>().await;
    } else {
        set_not_serving::<EmbodimentsServer>(&health_reporter).await;
    }
    type RolloutsServer = v1::rollouts_server::RolloutsServer<RolloutsService>;
    // Rollouts need the world model and the robot registry (to render action videos).
    match (&backends.world_model, &backends.embodiments) {
        (Some(handle), Some(_)) => {
            health_reporter.set_serving::<RolloutsServer>().await;
            follow_health::<RolloutsServer>(health_reporter.clone(), handle.health());
        }
        _ => set_not_serving::<RolloutsServer>(&health_reporter).await,
    }
    type EvaluatorServer = v1::evaluator_server::EvaluatorServer<EvaluatorService>;
    match &backends.evaluator {
        Some(handle) => {
            health_reporter.set_serving::<EvaluatorServer>().await;
            follow_health::<EvaluatorServer>(health_reporter.clone(), handle.health());
        }
        None => set_not_serving::<EvaluatorServer>(&health_reporter).await,
    }
    type SelectionServer = v1::selection_server::SelectionServer<SelectionService>;
    let selector = backends.imagination().map(|imagination| {
        pelican_engine::selection::Selector::new(
            imagination,
            std::sync::Arc::new(pelican_engine::selection::SelectionCache::default()),
        )
    });
    match &selector {
        Some(selector) => {
            health_reporter.set_serving::<SelectionServer>().await;
            follow_health::<SelectionServer>(
                health_reporter.clone(),
                selector.imagination().world_model().health(),
            );
        }
        None => set_not_serving::<SelectionServer>(&health_reporter).await,
    }

    // Imagination sessions need the world model and the robot registry; the evaluator only
    // for scores.
    type ImaginationServer = v1::imagination_server::ImaginationServer<ImaginationService>;
    let sessions = match (&backends.world_model, &backends.embodiments) {
        (Some(world_model), Some(embodiments)) => Some(
            pelican_engine::session::Sessions::new(
                world_model.clone(),
                backends.evaluator.clone(),
                embodiments.clone(),
                config.sessions.clone(),
            )
            .map_err(|e| ServerError::Sessions(e.to_string()))?,
        ),
        _ => None,
    };
    match &sessions {
        Some(_) => {
            health_reporter.set_serving::<ImaginationServer>().await;
            if let Some(handle) = &backends.world_model {
                follow_health::<ImaginationServer>(health_reporter.clone(), handle.health());
            }
        }
        None => set_not_serving::<ImaginationServer>(&health_reporter).await,
    }

    // Evaluation runs execute in this process on the same backends (the store opens on the
    // first run, so a server that never runs one creates no files).
    let runs = pelican_engine::runs::RunManager::new(
        config.runs.clone(),
        pelican_engine::runs::RunBackends {
            world_model: backends.world_model.clone(),
            evaluator: backends.evaluator.clone(),
            embodiments: backends.embodiments.clone(),
        },
    );

    // With --workers, interactive calls go to the workers instead of this process's backends.
    let pool = if config.workers.is_empty() {
        None
    } else {
        let pool = crate::remote::WorkerPool::new(&config.workers).map_err(ServerError::Workers)?;
        follow_pool::<SelectionServer>(health_reporter.clone(), pool.clone());
        follow_pool::<RolloutsServer>(health_reporter.clone(), pool.clone());
        tracing::info!(workers = ?config.workers, "interactive calls balanced across workers");
        Some(pool)
    };
    let local_rollouts = pool.is_none().then(|| {
        v1::rollouts_server::RolloutsServer::new(RolloutsService::new(
            backends.world_model.clone(),
            backends.embodiments.clone(),
        ))
        .max_decoding_message_size(limit)
        .max_encoding_message_size(limit)
    });
    let local_selection = pool.is_none().then(|| {
        v1::selection_server::SelectionServer::new(SelectionService::new(
            selector,
            backends.embodiments.clone(),
        ))
        .max_decoding_message_size(limit)
        .max_encoding_message_size(limit)
    });
    let forwarded_rollouts = pool.clone().map(|pool| {
        v1::rollouts_server::RolloutsServer::new(
            crate::services::forwarded::ForwardedRollouts::new(pool),
        )
        .max_decoding_message_size(limit)
        .max_encoding_message_size(limit)
    });
    let forwarded_selection = pool.map(|pool| {
        v1::selection_server::SelectionServer::new(
            crate::services::forwarded::ForwardedSelection::new(pool),
        )
        .max_decoding_message_size(limit)
        .max_encoding_message_size(limit)
    });

    let reflection = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(pelican_proto::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .build_v1()?;

    let local = listener.local_addr().ok();
    tracing::info!(addr = ?local, max_message_bytes = limit, "pelican serving");

    if !config.auth_tokens.is_empty() {
        tracing::info!(tokens = ?config.auth_tokens, "bearer-token authentication on");
    }
    let mut builder = Server::builder();
    if let Some(tls) = &config.tls {
        tracing::info!(
            client_certs_required = tls.requires_client_certs(),
            "TLS on"
        );
        builder = builder
            .tls_config(tls.server_tls_config())
            .map_err(|e| tls.setup_error(&e))?;
    }
    // Metrics outermost: calls the auth layer refuses are measured too.
    builder
        .layer(crate::rpc_metrics::MetricsLayer)
        .layer(crate::auth::AuthLayer::new(config.auth_tokens.clone()))
        .layer(crate::deadline::DeadlineLayer)
        .add_service(health_service)
        .add_service(reflection)
        .add_service(
            v1::evaluation_server::EvaluationServer::new(EvaluationService::new(runs))
                .max_decoding_message_size(limit)
                .max_encoding_message_size(limit),
        )
        .add_service(
            v1::embodiments_server::EmbodimentsServer::new(EmbodimentsService::new(
                backends.embodiments.clone(),
            ))
            .max_decoding_message_size(limit)
            .max_encoding_message_size(limit),
        )
        .add_optional_service(local_rollouts)
        .add_optional_service(forwarded_rollouts)
        .add_service(
            v1::evaluator_server::EvaluatorServer::new(EvaluatorService::new(
                backends.evaluator.clone(),
            ))
            .max_decoding_message_size(limit)
            .max_encoding_message_size(limit),
        )
        .add_optional_service(local_selection)
        .add_optional_service(forwarded_selection)
        .add_service(
            v1::imagination_server::ImaginationServer::new(ImaginationService::new(sessions))
                .max_decoding_message_size(limit)
                .max_encoding_message_size(limit),
        )
        .serve_with_incoming_shutdown(TcpListenerStream::new(listener), shutdown)
        .await?;
    tracing::info!("pelican stopped; in-flight calls finished");
    Ok(())
}

async fn set_not_serving<S: NamedService>(reporter: &tonic_health::server::HealthReporter) {
    reporter.set_not_serving::<S>().await;
}

/// Mirrors a backend's health (published after every batch) into grpc.health.v1.
fn follow_health<S: NamedService>(
    reporter: tonic_health::server::HealthReporter,
    mut health: tokio::sync::watch::Receiver<bool>,
) {
    tokio::spawn(async move {
        while health.changed().await.is_ok() {
            let healthy = *health.borrow_and_update();
            if healthy {
                reporter.set_serving::<S>().await;
            } else {
                reporter.set_not_serving::<S>().await;
            }
        }
    });
}

/// Reports a forwarded service SERVING while at least one worker is in the balancer.
fn follow_pool<S: NamedService>(
    reporter: tonic_health::server::HealthReporter,
    pool: crate::remote::WorkerPool,
) {
    tokio::spawn(async move {
        let mut last = None;
        loop {
            let up = !pool.healthy().is_empty();
            if last != Some(up) {
                if up {
                    reporter.set_serving::<S>().await;
                } else {
                    reporter.set_not_serving::<S>().await;
                }
                last = Some(up);
            }
            tokio::time::sleep(crate::remote::HEALTH_INTERVAL).await;
        }
    });
}
