//! Domain errors of the engine. The server maps each variant to one gRPC status code in a single
//! exhaustive `match` (`pelican-server`'s `status` module), so adding a variant fails to compile
//! until its mapping is decided.

use crate::components::Component;
use crate::validation::ValidationError;

#[derive(Debug, thiserror::Error)]
pub enum EngineError {
    /// The request broke a documented limit.
    #[error(transparent)]
    Invalid(#[from] ValidationError),
    /// The component the request needs is not part of this build yet.
    #[error("{0} is not implemented in this build of pelican")]
    NotImplemented(Component),
    /// The component exists but its backend is not loaded (e.g. no model folder given).
    #[error("{component} is not loaded: {reason}")]
    Unavailable {
        component: Component,
        reason: String,
    },
    /// The queue is full; the caller should retry after the hinted delay.
    #[error("{what} is at capacity ({limit}); retry in {retry_after_ms} ms")]
    Overloaded {
        what: String,
        limit: usize,
        retry_after_ms: u64,
    },
    /// The server's memory budget is taken by calls in flight; the caller should retry.
    #[error(
        "the server's memory budget of {budget} is in use ({in_use} in use; this call needs \
         {needed}); retry in {retry_after_ms} ms"
    )]
    MemoryExhausted {
        needed: String,
        in_use: String,
        budget: String,
        retry_after_ms: u64,
    },
    /// A long-lived call (an imagination session) reached one of its server-side limits and was
    /// ended; the message names the limit.
    #[error("{reason}")]
    SessionLimit { reason: String },
    /// The client's deadline passed before the work finished.
    #[error("deadline exceeded during {stage}")]
    DeadlineExceeded { stage: String },
    /// An anytime budget ended before any candidate finished the stage named; the work was
    /// stopped and nothing can be answered.
    #[error(
        "the anytime budget of {budget_ms} ms ended before any of the {requested} candidates \
         finished {stage}; give a larger budget_ms, or 0 to wait for every candidate"
    )]
    BudgetExhausted {
        budget_ms: u64,
        requested: usize,
        stage: &'static str,
    },
    /// The client went away; the work it started was stopped.
    #[error("cancelled by the client during {stage}")]
    Cancelled { stage: String },
    /// A requested object (run, robot, suite) does not exist.
    #[error("{kind} `{name}` not found")]
    NotFound { kind: &'static str, name: String },
    /// The request is valid but the state it acts on forbids it (e.g. resuming a run with
    /// other models than it started with, or one that is already running).
    #[error("{reason}")]
    FailedPrecondition { reason: String },
    /// A bug or an environment failure; the message is for the operator's logs.
    #[error("internal error: {0}")]
    Internal(String),
}
