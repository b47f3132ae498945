//! Prometheus metrics people can aggregate (issue #19, item 7): the exporter with real
//! histogram buckets, and [`MetricsLayer`], which measures every gRPC call once, outermost, so
//! calls refused before any handler (bad tokens, unknown methods, oversized messages) are
//! counted like the rest.
//!
//! Latencies are histograms, not summaries: a summary's quantiles cannot be added across
//! servers or over time, bucket counts can (`histogram_quantile(0.99, sum by (le, method)
//! (rate(pelican_grpc_request_seconds_bucket[5m])))`). The metric names are listed in
//! docs/ARCHITECTURE.md ("Metrics").
//!
//! A call's latency runs from the request reaching the layer to the end of its response body,
//! where gRPC puts the status (trailers), so a stream is measured to its last message and
//! labelled with its final code; a call the client abandons is labelled `Cancelled`.

use std::collections::HashMap;
use std::pin::Pin;
use std::sync::OnceLock;
use std::task::{Context, Poll};
use std::time::Instant;

use futures::future::BoxFuture;
use metrics_exporter_prometheus::{Matcher, PrometheusBuilder};
use tonic::Code;

/// Request latency by `service`, `method` and `code`.
pub const REQUEST_SECONDS: &str = "pelican_grpc_request_seconds";
/// Calls by `service`, `method` and `code` (the histogram's `_count`, kept for dashboards that
/// read it).
pub const REQUESTS_TOTAL: &str = "pelican_grpc_requests_total";
/// Calls the server took on, by `service` and `method`.
pub const ADMITTED_TOTAL: &str = "pelican_admitted_total";
/// Calls turned away, by `service`, `method` and `reason` (see [`refusal_reason`]).
pub const REFUSED_TOTAL: &str = "pelican_refused_total";

/// Latency buckets in seconds, 1 ms to 60 s: an evaluator call on the tiny models takes
/// milliseconds, a Best-of-N call on the demo models seconds, an evaluation run's stages up to
/// a minute; roughly 2.5x apart so quantiles stay within a bucket's width of the truth.
pub const LATENCY_BUCKETS: [f64; 15] = [
    0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0, 60.0,
];
/// Work items per backend batch (`pelican_batch_size`); queues admit at most a few dozen.
pub const BATCH_BUCKETS: [f64; 8] = [1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0, 128.0];

/// The exporter: every `*_seconds` histogram (request latency, `pelican_stage_seconds`) with
/// [`LATENCY_BUCKETS`], batch sizes with [`BATCH_BUCKETS`], served as text on `addr`
/// (`/metrics`). The recorder is global, so this works once per process.
pub fn install(addr: std::net::SocketAddr) -> Result<(), String> {
    PrometheusBuilder::new()
        .with_http_listener(addr)
        .set_buckets_for_metric(Matcher::Suffix("_seconds".into()), &LATENCY_BUCKETS)
        .and_then(|b| {
            b.set_buckets_for_metric(Matcher::Full("pelican_batch_size".into()), &BATCH_BUCKETS)
        })
        .map_err(|e| e.to_string())?
        .install()
        .map_err(|e| e.to_string())?;
    metrics::describe_histogram!(
        REQUEST_SECONDS,
        metrics::Unit::Seconds,
        "gRPC call latency to the end of the response, by service, method and status code"
    );
    metrics::describe_counter!(
        REQUESTS_TOTAL,
        "gRPC calls by service, method and status code"
    );
    metrics::describe_counter!(ADMITTED_TOTAL, "gRPC calls taken on, by service and method");
    metrics::describe_counter!(
        REFUSED_TOTAL,
        "gRPC calls turned away, by service, method and reason (overloaded, invalid, \
         unauthenticated, unavailable, unimplemented)"
    );
    metrics::describe_histogram!(
        "pelican_stage_seconds",
        metrics::Unit::Seconds,
        "time of one pipeline stage (a backend batch, a selection stage), by stage"
    );
    metrics::describe_gauge!(
        "pelican_queue_depth",
        "requests admitted to a model backend's queue (waiting or running), by component"
    );
    Ok(())
}

/// Why a call answered `code` counts as refused, or `None` when the server took it on. A
/// refusal is answered before the work it asks for, so it is always known from the response
/// head (gRPC's trailers-only form).
pub fn refusal_reason(code: Code) -> Option<&'static str> {
    match code {
        Code::ResourceExhausted => Some("overloaded"),
        Code::InvalidArgument | Code::OutOfRange => Some("invalid"),
        Code::Unauthenticated => Some("unauthenticated"),
        Code::Unavailable => Some("unavailable"),
        Code::Unimplemented => Some("unimplemented"),
        // Taken on: answered, or failed or stopped after the server started the work.
        Code::Ok
        | Code::Cancelled
        | Code::Unknown
        | Code::DeadlineExceeded
        | Code::NotFound
        | Code::AlreadyExists
        | Code::PermissionDenied
        | Code::FailedPrecondition
        | Code::Aborted
        | Code::Internal
        | Code::DataLoss => None,
    }
}

/// The `code` label: the gRPC code name as Prometheus gRPC exporters write it (`OK`,
/// `InvalidArgument`, ...).
fn code_label(code: Code) -> String {
    if code == Code::Ok {
        "OK".to_string()
    } else {
        format!("{code:?}")
    }
}

/// `(service, method)` labels of a request path. Only methods this server serves get their
/// own labels; any other path is `unknown`, so a client cannot grow the label set.
pub fn labels_of(path: &str) -> (&'static str, &'static str) {
    known_methods()
        .get(path)
        .copied()
        .unwrap_or(("unknown", "unknown"))
}

/// Every `/service/method` path served: the pelican API, health and reflection, read from
/// their descriptor sets so the list cannot drift from what is registered.
fn known_methods() -> &'static HashMap<String, (&'static str, &'static str)> {
    static KNOWN: OnceLock<HashMap<String, (&'static str, &'static str)>> = OnceLock::new();
    KNOWN.get_or_init(|| {
        let mut map = HashMap::new();
        for set in [
            pelican_proto::FILE_DESCRIPTOR_SET,
            tonic_health::pb::FILE_DESCRIPTOR_SET,
            tonic_reflection::pb::v1::FILE_DESCRIPTOR_SET,
        ] {
            for (service, method) in descriptor::methods(set) {
                let path = format!("/{service}/{method}");
                // Leaked once per process (a static), a few hundred bytes.
                let service: &'static str = Box::leak(service.into_boxed_str());
                let method: &'static str = Box::leak(method.into_boxed_str());
                map.insert(path, (service, method));
            }
        }
        map
    })
}

/// The few fields of `google.protobuf.FileDescriptorSet` that name services and methods,
/// decoded with prost directly (no prost-types dependency for four fields).
mod descriptor {
    #[derive(Clone, PartialEq, prost::Message)]
    struct FileSet {
        #[prost(message, repeated, tag = "1")]
        file: Vec<File>,
    }
    #[derive(Clone, PartialEq, prost::Message)]
    struct File {
        #[prost(string, optional, tag = "2")]
        package: Option<String>,
        #[prost(message, repeated, tag = "6")]
        service: Vec<Service>,
    }
    #[derive(Clone, PartialEq, prost::Message)]
    struct Service {
        #[prost(string, optional, tag = "1")]
        name: Option<String>,
        #[prost(message, repeated, tag = "2")]
        method: Vec<Method>,
    }
    #[derive(Clone, PartialEq, prost::Message)]
    struct Method {
        #[prost(string, optional, tag = "1")]
        name: Option<String>,
    }

    /// `(package.Service, Method)` of every method in an encoded descriptor set; an
    /// undecodable set yields none (its calls are then labelled `unknown`).
    pub(super) fn methods(encoded: &[u8]) -> Vec<(String, String)> {
        let Ok(set) = <FileSet as prost::Message>::decode(encoded) else {
            return Vec::new();
        };
        let mut out = Vec::new();
        for file in set.file {
            let package = file.package.unwrap_or_default();
            for service in file.service {
                let name = service.name.unwrap_or_default();
                let full = if package.is_empty() {
                    name
                } else {
                    format!("{package}.{name}")
                };
                for method in service.method {
                    out.push((full.clone(), method.name.unwrap_or_default()));
                }
            }
        }
        out
    }
}

/// One call being measured. Recorded exactly once: at the trailers, at the end of the body,
/// or when dropped (a call dropped before its status is known was abandoned: `Cancelled`).
struct Call {
    service: &'static str,
    method: &'static str,
    started: Instant,
    /// The status in the response head (a trailers-only answer, how refusals come).
    head_code: Option<Code>,
    admission_counted: bool,
    finished: bool,
}

impl Call {
    /// Counts the call as admitted or refused, once: at the response head, or at the end for a
    /// call that never got one.
    fn count_admission(&mut self, code: Option<Code>) {
        if std::mem::replace(&mut self.admission_counted, true) {
            return;
        }
        let (service, method) = (self.service, self.method);
        match code.and_then(refusal_reason) {
            Some(reason) => metrics::counter!(
                REFUSED_TOTAL, "service" => service, "method" => method, "reason" => reason
            )
            .increment(1),
            None => metrics::counter!(ADMITTED_TOTAL, "service" => service, "method" => method)
                .increment(1),
        }
    }

    fn finish(&mut self, code: Code) {
        if std::mem::replace(&mut self.finished, true) {
            return;
        }
        self.count_admission(Some(code));
        let (service, method, code) = (self.service, self.method, code_label(code));
        let seconds = self.started.elapsed().as_secs_f64();
        metrics::histogram!(
            REQUEST_SECONDS, "service" => service, "method" => method, "code" => code.clone()
        )
        .record(seconds);
        metrics::counter!(
            REQUESTS_TOTAL, "service" => service, "method" => method, "code" => code
        )
        .increment(1);
    }
}

impl Drop for Call {
    fn drop(&mut self) {
        let code = self.head_code.unwrap_or(Code::Cancelled);
        self.finish(code);
    }
}

fn grpc_status(headers: &http::HeaderMap) -> Option<Code> {
    let value = headers.get("grpc-status")?.to_str().ok()?;
    value.parse::<i32>().ok().map(Code::from_i32)
}

/// A response body that records its call when the status goes by.
struct Observed {
    inner: tonic::body::Body,
    call: Call,
}

impl http_body::Body for Observed {
    type Data = <tonic::body::Body as http_body::Body>::Data;
    type Error = <tonic::body::Body as http_body::Body>::Error;

    fn poll_frame(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<http_body::Frame<Self::Data>, Self::Error>>> {
        let this = self.get_mut();
        let polled = Pin::new(&mut this.inner).poll_frame(cx);
        match &polled {
            Poll::Ready(Some(Ok(frame))) => {
                if let Some(trailers) = frame.trailers_ref() {
                    this.call
                        .finish(grpc_status(trailers).unwrap_or(Code::Unknown));
                }
            }
            Poll::Ready(Some(Err(status))) => this.call.finish(status.code()),
            Poll::Ready(None) => {
                let code = this.call.head_code.unwrap_or(Code::Unknown);
                this.call.finish(code);
            }
            Poll::Pending => {}
        }
        polled
    }

    fn is_end_stream(&self) -> bool {
        self.inner.is_end_stream()
    }

    fn size_hint(&self) -> http_body::SizeHint {
        self.inner.size_hint()
    }
}

/// Measures every call it wraps (see the module documentation). Goes outermost.
#[derive(Debug, Clone, Copy, Default)]
pub struct MetricsLayer;

impl<S> tower::Layer<S> for MetricsLayer {
    type Service = Metered<S>;

    fn layer(&self, inner: S) -> Self::Service {
        Metered { inner }
    }
}

/// The service produced by [`MetricsLayer`].
#[derive(Debug, Clone)]
pub struct Metered<S> {
    inner: S,
}

impl<S, B> tower::Service<http::Request<B>> for Metered<S>
where
    S: tower::Service<http::Request<B>, Response = http::Response<tonic::body::Body>>
        + Send
        + 'static,
    S::Future: Send + 'static,
    B: Send + 'static,
{
    type Response = http::Response<tonic::body::Body>;
    type Error = S::Error;
    type Future = BoxFuture<'static, Result<Self::Response, Self::Error>>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, request: http::Request<B>) -> Self::Future {
        let (service, method) = labels_of(request.uri().path());
        // Made before the handler runs, so a call dropped before its response is recorded too.
        let mut call = Call {
            service,
            method,
            started: Instant::now(),
            head_code: None,
            admission_counted: false,
            finished: false,
        };
        let future = self.inner.call(request);
        Box::pin(async move {
            let response = future.await?;
            call.head_code = grpc_status(response.headers());
            call.count_admission(call.head_code);
            Ok(response.map(|inner| tonic::body::Body::new(Observed { inner, call })))
        })
    }
}

#[cfg(test)]
#[path = "rpc_metrics_tests.rs"]
mod tests;
