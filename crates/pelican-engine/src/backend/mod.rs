//! Backends on their own threads (the text-embeddings-inference pattern), one design for every
//! model (docs/ARCHITECTURE.md, "Backends").
//!
//! candle forward passes block for hundreds of milliseconds, so a model never runs on the async
//! runtime: it lives on one dedicated OS thread, owned by a [`worker::BatchWorker`], and the async
//! world reaches it only through a bounded queue. The queue
//! - admits at most `capacity` requests (a semaphore); beyond that [`crate::EngineError::Overloaded`]
//!   with a retry hint, so memory stays bounded under overload;
//! - batches compatible requests up to the backend's batch budget;
//! - drops a request whose client went away (its reply channel closed) or whose deadline passed,
//!   before it costs compute, and lets a running backend poll the same conditions between steps;
//! - publishes health after every batch on a watch channel (fed to grpc.health.v1);
//! - carries each request's tracing span onto the model thread.
//!
//! Module map:
//! - [`worker`]: the generic queue + thread, [`worker::BatchBackend`] and [`worker::Work`].
//! - [`config`]: [`config::BackendConfig`], the device and dtype a backend runs on.

pub mod config;
pub mod worker;

pub use config::{BackendConfig, DTypeSpec, DeviceSpec};
