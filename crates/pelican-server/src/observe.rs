//! Request metrics and logs shared by every handler: one counter by RPC and status code and one
//! latency histogram by RPC, so dashboards see every call the same way.

use std::time::Instant;

use tonic::Status;

/// Records the outcome of one call of `rpc` that started at `started`.
pub fn record<T>(rpc: &'static str, started: Instant, result: &Result<T, Status>) {
    let code = match result {
        Ok(_) => "OK".to_string(),
        Err(status) => format!("{:?}", status.code()),
    };
    let seconds = started.elapsed().as_secs_f64();
    metrics::counter!("pelican_grpc_requests_total", "rpc" => rpc, "code" => code.clone())
        .increment(1);
    metrics::histogram!("pelican_grpc_request_seconds", "rpc" => rpc).record(seconds);
    match result {
        Ok(_) => tracing::info!(rpc, code, seconds, "request finished"),
        Err(status) => {
            tracing::info!(
                rpc,
                code,
                seconds,
                message = status.message(),
                "request failed"
            )
        }
    }
}
