//! The gRPC face of pelican (API v1, `proto/pelican/v1/`).
//!
//! Module map:
//! - [`auth`]: bearer-token authentication as a tower layer (health stays open).
//! - [`config`]: [`ServerConfig`], every knob of a running server.
//! - [`server`]: assembles services, health, reflection and limits; serves until shutdown and
//!   drains in-flight calls.
//! - [`services`]: one file per proto service; each handler validates into the engine's
//!   `Valid*` types, calls the engine and converts the answer.
//! - [`convert`]: proto <-> engine conversions, destructuring every proto message exhaustively so
//!   a new field fails to compile until it is handled.
//! - [`status`]: the one exhaustive mapping from engine errors to `tonic::Status`.
//! - [`images`]: wire images <-> RGB8 frames, with size limits and a decoded-byte budget.
//! - [`deadline`]: the client's `grpc-timeout` as an engine deadline, and a layer that answers
//!   expired calls DEADLINE_EXCEEDED (tonic alone would say CANCELLED).
//! - [`observe`]: the log line of every finished call, shared by the handlers.
//! - [`rpc_metrics`]: the Prometheus exporter with histogram buckets, and the outermost layer
//!   that measures every call (latency by method and code, admitted and refused counts).
//! - [`remote`]: [`remote::WorkerPool`], interactive calls sent whole to `pelican worker`
//!   processes through tower's power-of-two-choices balancer, with health-based membership and
//!   one retry on another worker.
//! - [`shutdown`]: SIGINT / SIGTERM as a future.
//! - [`tls`]: TLS and mutual TLS settings, checked from their PEM files at start-up.

pub mod auth;
pub mod config;
pub mod convert;
pub mod deadline;
pub mod images;
pub mod observe;
pub mod remote;
pub mod rpc_metrics;
pub mod server;
pub mod services;
pub mod shutdown;
pub mod status;
pub mod tls;

pub use config::ServerConfig;
pub use server::{Backends, ServerError, serve};
