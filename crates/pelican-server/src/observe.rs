//! The log line of every finished call, shared by the handlers. Request metrics are not
//! recorded here but by [`crate::rpc_metrics::MetricsLayer`], outermost, so every call is
//! counted once, including those refused before a handler runs and those no handler logs.

use std::time::Instant;

use tonic::Status;

/// Logs the outcome of one call of `rpc` that started at `started`.
pub fn record<T>(rpc: &'static str, started: Instant, result: &Result<T, Status>) {
    let seconds = started.elapsed().as_secs_f64();
    match result {
        Ok(_) => tracing::info!(rpc, code = "OK", seconds, "request finished"),
        Err(status) => {
            tracing::info!(
                rpc,
                code = ?status.code(),
                seconds,
                message = status.message(),
                "request failed"
            )
        }
    }
}
