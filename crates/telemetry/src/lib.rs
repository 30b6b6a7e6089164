//! What every CordViP process reports about itself, set up in one place.
//!
//! - **Logs**: `tracing` events formatted to stderr, filtered by an
//!   EnvFilter (the CLI's `--log`).
//! - **Traces**: `tracing` spans become OpenTelemetry spans through
//!   tracing-opentelemetry and go to an OTLP/gRPC collector in batches,
//!   with the resource `service.name` set to the service's name. Only when
//!   an endpoint is configured ([`TelemetryArgs`]); otherwise no
//!   OpenTelemetry layer is installed, nothing is exported and spans cost
//!   what a plain `tracing` span costs. Context crosses services as W3C
//!   Trace Context (`traceparent`/`tracestate`) in gRPC metadata: clients
//!   call [`inject_context`] (or use [`TraceContextInterceptor`]), and
//!   every server gets [`GrpcServerLayer`] (applied by `cordvip_rpc::serve`),
//!   which opens one server span per call under the caller's context. A
//!   call that carries many steps (a Session stream) carries each step's
//!   context in its message instead ([`trace_context_fields`],
//!   [`set_parent_from_fields`]), so a control step is one trace from the
//!   edge agent through every service.
//! - **Metrics**: one [`Metrics`] per server (per-stage latency and
//!   errors, RPC counts, errors and durations, queue depth, requests in
//!   flight and shed, open sessions, batch sizes) in Prometheus'
//!   OpenMetrics text at `GET /metrics` on its own address
//!   ([`serve_metrics`]), served with the hyper that tonic already brings.
//!
//! [`init`] installs the global subscriber once per process; the spans of
//! services embedded in that process share it.

mod config;
mod error;
mod grpc_server;
mod metrics;
mod propagation;
mod subscriber;
#[cfg(any(test, feature = "test-support"))]
pub mod test_support;

pub use config::{
    DEFAULT_EXPORT_TIMEOUT, DEFAULT_TRACE_SAMPLE_RATIO, OTEL_ENDPOINT_ENV, TelemetryArgs,
};
pub use error::TelemetryError;
pub use grpc_server::{GrpcServerLayer, GrpcServerService};
pub use metrics::{
    GaugeGuard, METRICS_CONTENT_TYPE, Metrics, StageTimer, percentile, serve_metrics,
};
pub use propagation::{
    TraceContextInterceptor, add_link, inject_context, set_parent_from_fields, trace_context_fields,
};
pub use subscriber::{TelemetryGuard, init};
