//! Configuration of a running server.

use std::net::SocketAddr;

/// Default largest gRPC message the server accepts or sends: enough for a 32-candidate
/// SelectAction with a 480x640 PNG `initial_frame`, small enough to bound memory per call.
pub const DEFAULT_MAX_MESSAGE_BYTES: usize = 64 * 1024 * 1024;

#[derive(Debug, Clone)]
pub struct ServerConfig {
    /// Largest decoded or encoded message, in bytes; larger requests are refused by tonic
    /// with OUT_OF_RANGE, naming the size and the limit, before any handler runs.
    pub max_message_bytes: usize,
    /// Where Prometheus metrics are served (plain HTTP, `/metrics`); None disables them.
    pub metrics_addr: Option<SocketAddr>,
    /// Bearer tokens every call (except health checks) must present; empty = no auth.
    pub auth_tokens: crate::auth::Tokens,
    /// TLS on the gRPC port (and mutual TLS when it names a client CA); None = plain text,
    /// for loopback use or behind a TLS-terminating proxy.
    pub tls: Option<crate::tls::TlsConfig>,
    /// Evaluation runs: the data folder of `runs.sqlite`, the folder of named suites, and how
    /// runs execute.
    pub runs: pelican_engine::runs::RunManagerConfig,
    /// Imagination sessions: open sessions per server, chunks, frames and idle time per
    /// session (docs/ARCHITECTURE.md, "Imagination sessions").
    pub sessions: pelican_engine::session::SessionConfig,
    /// Workers (`host:port`) that answer SelectAction and GenerateRollouts for this server,
    /// balanced by power-of-two-choices on load (`pelican serve --workers`); empty = this
    /// process's own backends answer them.
    pub workers: Vec<String>,
}

impl Default for ServerConfig {
    fn default() -> Self {
        Self {
            max_message_bytes: DEFAULT_MAX_MESSAGE_BYTES,
            metrics_addr: None,
            auth_tokens: crate::auth::Tokens::default(),
            tls: None,
            runs: pelican_engine::runs::RunManagerConfig::default(),
            sessions: pelican_engine::session::SessionConfig::default(),
            workers: Vec::new(),
        }
    }
}
