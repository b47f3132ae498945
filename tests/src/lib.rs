//! Helpers shared by the end-to-end tests in `tests/tests/`: a real pelican server on an
//! ephemeral loopback port, in-process, with a handle that shuts it down gracefully, and the
//! tiny model [`fixtures`] the model RPCs are tested with, a [`gate`] that holds a real
//! backbone's work where a test wants it, and a [`private_postgres`] server for the shared run
//! store's tests.

pub mod fixtures;
pub mod gate;
pub mod private_postgres;

use std::net::SocketAddr;

use pelican_server::{Backends, ServerConfig};
use tokio::sync::oneshot;
use tokio::task::JoinHandle;
use tonic::transport::Channel;

/// A running server. Dropping it without [`TestServer::shutdown`] aborts the server task.
#[derive(Debug)]
pub struct TestServer {
    pub addr: SocketAddr,
    stop: Option<oneshot::Sender<()>>,
    task: Option<JoinHandle<Result<(), pelican_server::ServerError>>>,
}

impl TestServer {
    /// Starts a server with `config` and no model backends on 127.0.0.1:0.
    pub async fn start(config: ServerConfig) -> Self {
        Self::start_with(config, Backends::default()).await
    }

    /// Starts a server with `config` and `backends` on 127.0.0.1:0.
    pub async fn start_with(config: ServerConfig, backends: Backends) -> Self {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
            .await
            .expect("bind an ephemeral loopback port");
        let addr = listener.local_addr().expect("local address");
        let (stop, stopped) = oneshot::channel::<()>();
        let task = tokio::spawn(pelican_server::serve(
            config,
            backends,
            listener,
            async move {
                let _ = stopped.await;
            },
        ));
        Self {
            addr,
            stop: Some(stop),
            task: Some(task),
        }
    }

    /// Starts a server with default config serving Rollouts on `world_model` and `embodiments`.
    pub async fn start_rollouts(
        world_model: pelican_engine::world_model::WorldModelHandle,
        embodiments: pelican_engine::embodiment::Embodiments,
    ) -> Self {
        Self::start_with(
            ServerConfig::default(),
            Backends {
                world_model: Some(world_model),
                embodiments: Some(embodiments),
                ..Backends::default()
            },
        )
        .await
    }

    /// A channel to the server, connected lazily.
    pub async fn channel(&self) -> Channel {
        Channel::from_shared(format!("http://{}", self.addr))
            .expect("valid uri")
            .connect()
            .await
            .expect("connect to the test server")
    }

    /// Asks the server to stop, then waits until it has drained in-flight calls and returned.
    pub async fn shutdown(mut self) -> Result<(), pelican_server::ServerError> {
        self.signal_shutdown();
        self.join().await
    }

    /// Sends the shutdown signal without waiting.
    pub fn signal_shutdown(&mut self) {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
    }

    /// Waits for the server task to end.
    pub async fn join(mut self) -> Result<(), pelican_server::ServerError> {
        match self.task.take() {
            Some(task) => task.await.expect("server task does not panic"),
            None => Ok(()),
        }
    }
}

impl Drop for TestServer {
    fn drop(&mut self) {
        if let Some(task) = self.task.take() {
            task.abort();
        }
    }
}
