//! The client's deadline, from the `grpc-timeout` header, as an `Instant` the engine can check
//! between stages, and [`DeadlineLayer`], which answers a unary call whose deadline passed with
//! DEADLINE_EXCEEDED.
//!
//! tonic's transport enforces `grpc-timeout` too, but answers an expired call with CANCELLED
//! ("Timeout expired"), which tells a client its call was cancelled rather than late, and the
//! two race: the load test saw both codes for one kind of call. The layer sits inside tonic's
//! timer and fires [`EARLY`] before it, so an expired call always gets DEADLINE_EXCEEDED.

use std::task::{Context, Poll};
use std::time::{Duration, Instant};

use futures::future::BoxFuture;

/// How much earlier than tonic's own timer the layer answers; a couple of timer ticks, so the
/// layer's timer has always fired when tonic's does (the layer's future is polled first).
pub const EARLY: Duration = Duration::from_millis(2);

/// Deadline of `request`, if the client set one.
pub fn of<T>(request: &tonic::Request<T>) -> Option<Instant> {
    let value = request.metadata().get("grpc-timeout")?.to_str().ok()?;
    parse(value).map(|d| Instant::now() + d)
}

/// Parses a `grpc-timeout` value: up to 8 digits and a unit (H, M, S, m, u, n).
pub fn parse(value: &str) -> Option<Duration> {
    if value.len() < 2 || value.len() > 9 {
        return None;
    }
    let (digits, unit) = value.split_at(value.len() - 1);
    let amount: u64 = digits.parse().ok()?;
    Some(match unit {
        "H" => Duration::from_secs(amount * 3600),
        "M" => Duration::from_secs(amount * 60),
        "S" => Duration::from_secs(amount),
        "m" => Duration::from_millis(amount),
        "u" => Duration::from_micros(amount),
        "n" => Duration::from_nanos(amount),
        _ => return None,
    })
}

/// Answers DEADLINE_EXCEEDED for calls whose `grpc-timeout` runs out before the handler
/// answers (dropping the handler's future, which stops its work). Streams are bounded by the
/// engine, which ends them with DEADLINE_EXCEEDED itself.
#[derive(Debug, Clone, Copy, Default)]
pub struct DeadlineLayer;

impl<S> tower::Layer<S> for DeadlineLayer {
    type Service = Deadline<S>;

    fn layer(&self, inner: S) -> Self::Service {
        Deadline { inner }
    }
}

/// The service produced by [`DeadlineLayer`].
#[derive(Debug, Clone)]
pub struct Deadline<S> {
    inner: S,
}

impl<S, B, R> tower::Service<http::Request<B>> for Deadline<S>
where
    S: tower::Service<http::Request<B>, Response = http::Response<R>> + Send + 'static,
    S::Future: Send + 'static,
    R: Default + Send + 'static,
    B: Send + 'static,
{
    type Response = http::Response<R>;
    type Error = S::Error;
    type Future = BoxFuture<'static, Result<Self::Response, Self::Error>>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, request: http::Request<B>) -> Self::Future {
        let timeout = request
            .headers()
            .get("grpc-timeout")
            .and_then(|v| v.to_str().ok())
            .and_then(parse);
        let future = self.inner.call(request);
        let Some(timeout) = timeout else {
            return Box::pin(future);
        };
        let until = tokio::time::Instant::now() + timeout.saturating_sub(EARLY);
        Box::pin(async move {
            match tokio::time::timeout_at(until, future).await {
                Ok(answer) => answer,
                Err(_) => {
                    metrics::counter!("pelican_deadline_exceeded_total").increment(1);
                    Ok(tonic::Status::deadline_exceeded(format!(
                        "the call's deadline of {} ms passed before it finished",
                        timeout.as_millis()
                    ))
                    .into_http::<R>())
                }
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_grpc_timeout_units() {
        assert_eq!(parse("5S"), Some(Duration::from_secs(5)));
        assert_eq!(parse("250m"), Some(Duration::from_millis(250)));
        assert_eq!(parse("2H"), Some(Duration::from_secs(7200)));
        assert_eq!(parse("10x"), None);
        assert_eq!(parse("S"), None);
        assert_eq!(parse("123456789S"), None);
    }

    fn slow(
        delay: Duration,
    ) -> impl tower::Service<
        http::Request<()>,
        Response = http::Response<tonic::body::Body>,
        Error = std::convert::Infallible,
        Future = impl Send,
    > + Send {
        tower::service_fn(move |_request: http::Request<()>| async move {
            tokio::time::sleep(delay).await;
            Ok(http::Response::new(tonic::body::Body::default()))
        })
    }

    fn request(timeout: Option<&str>) -> http::Request<()> {
        let mut builder = http::Request::builder().uri("/pelican.v1.Selection/SelectAction");
        if let Some(t) = timeout {
            builder = builder.header("grpc-timeout", t);
        }
        builder.body(()).unwrap()
    }

    fn grpc_status(response: &http::Response<tonic::body::Body>) -> Option<&str> {
        response.headers().get("grpc-status")?.to_str().ok()
    }

    #[tokio::test]
    async fn expired_calls_get_deadline_exceeded() {
        use tower::{Layer, ServiceExt};
        // A handler that never answers: the only way to a response is the deadline, so the
        // test checks the behaviour without timing it (no wall-clock bound that load breaks).
        let never = tower::service_fn(|_request: http::Request<()>| async {
            std::future::pending::<
                Result<http::Response<tonic::body::Body>, std::convert::Infallible>,
            >()
            .await
        });
        let response = DeadlineLayer
            .layer(never)
            .oneshot(request(Some("50m")))
            .await
            .unwrap();
        assert_eq!(grpc_status(&response), Some("4"));
        // In time, or without a deadline, the handler's answer passes through.
        for timeout in [Some("5S"), None] {
            let response = DeadlineLayer
                .layer(slow(Duration::from_millis(10)))
                .oneshot(request(timeout))
                .await
                .unwrap();
            assert_eq!(grpc_status(&response), None, "{timeout:?}");
        }
    }
}
