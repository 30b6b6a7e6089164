use std::convert::Infallible;

use http_body_util::{BodyExt, Full};
use opentelemetry::trace::{SpanId, Status, TraceId};
use opentelemetry::{Key, Value};
use opentelemetry_sdk::trace::SpanData;
use tower_layer::Layer;
use tower_service::Service;

use super::*;
use crate::test_support::{capture_spans, span_named};

const TRACE: &str = "4bf92f3577b34da6a3ce929d0e0e4736";
const CALLER_SPAN: &str = "00f067aa0ba902b7";

type Reply = http::Response<
    http_body_util::combinators::WithTrailers<
        Full<Bytes>,
        std::future::Ready<Option<Result<http::HeaderMap, Infallible>>>,
    >,
>;

/// A handler that does its work in a `work` span and answers with `code`,
/// in the headers (as tonic does for errors) or in the trailers.
#[derive(Clone)]
struct Handler {
    code: tonic::Code,
    in_headers: bool,
}

impl Service<http::Request<()>> for Handler {
    type Response = Reply;
    type Error = Infallible;
    type Future = std::future::Ready<Result<Reply, Infallible>>;

    fn poll_ready(&mut self, _: &mut TaskContext<'_>) -> Poll<Result<(), Infallible>> {
        Poll::Ready(Ok(()))
    }

    fn call(&mut self, _: http::Request<()>) -> Self::Future {
        drop(tracing::info_span!("work").entered());
        let status = http::HeaderMap::from_iter([(
            http::HeaderName::from_static("grpc-status"),
            http::HeaderValue::from(self.code as i32),
        )]);
        let trailers = if self.in_headers {
            None
        } else {
            Some(Ok(status.clone()))
        };
        let mut response = http::Response::new(
            Full::new(Bytes::from_static(b"reply")).with_trailers(std::future::ready(trailers)),
        );
        if self.in_headers {
            *response.headers_mut() = status;
        }
        std::future::ready(Ok(response))
    }
}

fn request(path: &str, traceparent: Option<&str>) -> http::Request<()> {
    let mut request = http::Request::builder().uri(path).body(()).unwrap();
    if let Some(traceparent) = traceparent {
        request
            .headers_mut()
            .insert("traceparent", traceparent.parse().unwrap());
    }
    request
}

/// Calls `handler` through the layer and reads the whole reply.
fn call_through_layer(metrics: &Metrics, handler: Handler, request: http::Request<()>) {
    let runtime = tokio::runtime::Builder::new_current_thread()
        .build()
        .unwrap();
    runtime.block_on(async {
        let mut service = GrpcServerLayer::with_metrics(metrics.clone()).layer(handler);
        std::future::poll_fn(|cx| service.poll_ready(cx))
            .await
            .unwrap();
        let response = service.call(request).await.unwrap();
        response.into_body().collect().await.unwrap();
    });
}

fn attribute(span: &SpanData, key: &str) -> Option<Value> {
    span.attributes
        .iter()
        .find(|kv| kv.key == Key::from(key.to_owned()))
        .map(|kv| kv.value.clone())
}

#[test]
fn a_call_gets_a_server_span_under_the_callers_context() {
    let metrics = Metrics::new("test");
    let ((), spans) = capture_spans(|| {
        call_through_layer(
            &metrics,
            Handler {
                code: tonic::Code::Ok,
                in_headers: false,
            },
            request(
                "/cordvip.v1.PointCloudService/HandCloud",
                Some(&format!("00-{TRACE}-{CALLER_SPAN}-01")),
            ),
        );
    });
    let server = span_named(&spans, "cordvip.v1.PointCloudService/HandCloud");
    assert_eq!(
        server.span_context.trace_id(),
        TraceId::from_hex(TRACE).unwrap()
    );
    assert_eq!(
        server.parent_span_id,
        SpanId::from_hex(CALLER_SPAN).unwrap()
    );
    assert_eq!(server.span_kind, opentelemetry::trace::SpanKind::Server);
    assert_eq!(attribute(server, "rpc.system"), Some("grpc".into()));
    assert_eq!(
        attribute(server, "rpc.service"),
        Some("cordvip.v1.PointCloudService".into())
    );
    assert_eq!(attribute(server, "rpc.method"), Some("HandCloud".into()));
    assert_eq!(
        attribute(server, "rpc.grpc.status_code"),
        Some(0_i64.into())
    );
    assert_eq!(server.status, Status::Unset);
    let work = span_named(&spans, "work");
    assert_eq!(work.parent_span_id, server.span_context.span_id());
    assert_eq!(work.span_context.trace_id(), server.span_context.trace_id());
    assert!(metrics.encode().contains(
        "rpc_requests_total{service=\"test\",method=\"cordvip.v1.PointCloudService/HandCloud\",code=\"Ok\"} 1"
    ));
}

#[test]
fn an_error_status_in_the_headers_is_recorded_and_server_faults_mark_the_span() {
    let metrics = Metrics::new("test");
    let ((), spans) = capture_spans(|| {
        for code in [tonic::Code::InvalidArgument, tonic::Code::Internal] {
            call_through_layer(
                &metrics,
                Handler {
                    code,
                    in_headers: true,
                },
                request("/cordvip.v1.PolicyService/Predict", None),
            );
        }
    });
    let calls: Vec<_> = spans
        .iter()
        .filter(|s| s.name == "cordvip.v1.PolicyService/Predict")
        .collect();
    assert_eq!(calls.len(), 2);
    // Without a caller's context each call is a root of its own trace.
    assert!(calls.iter().all(|s| s.parent_span_id == SpanId::INVALID));
    assert_eq!(
        attribute(calls[0], "rpc.grpc.status_code"),
        Some(3_i64.into())
    );
    assert_eq!(calls[0].status, Status::Unset);
    assert_eq!(
        attribute(calls[1], "rpc.grpc.status_code"),
        Some(13_i64.into())
    );
    assert!(matches!(calls[1].status, Status::Error { .. }));
    let text = metrics.encode();
    for code in ["InvalidArgument", "Internal"] {
        assert!(
            text.contains(&format!(
                "rpc_errors_total{{service=\"test\",method=\"cordvip.v1.PolicyService/Predict\",code=\"{code}\"}} 1"
            )),
            "{text}"
        );
    }
}

#[test]
fn health_checks_are_counted_but_not_traced() {
    let metrics = Metrics::new("test");
    let ((), spans) = capture_spans(|| {
        call_through_layer(
            &metrics,
            Handler {
                code: tonic::Code::Ok,
                in_headers: false,
            },
            request("/grpc.health.v1.Health/Check", None),
        );
    });
    assert!(
        spans
            .iter()
            .all(|s| s.name != "grpc.health.v1.Health/Check"),
        "{spans:?}"
    );
    assert!(metrics.encode().contains(
        "rpc_requests_total{service=\"test\",method=\"grpc.health.v1.Health/Check\",code=\"Ok\"} 1"
    ));
}

#[test]
fn a_reply_dropped_before_its_status_counts_as_cancelled() {
    let metrics = Metrics::new("test");
    let runtime = tokio::runtime::Builder::new_current_thread()
        .build()
        .unwrap();
    // Under a capturing subscriber although no span is checked: hitting the
    // layer's span callsites first with no subscriber at all would cache
    // their interest as "never" while a parallel test that captures them
    // may be between its interest rebuild and its call.
    capture_spans(|| {
        runtime.block_on(async {
            let mut service = GrpcServerLayer::with_metrics(metrics.clone()).layer(Handler {
                code: tonic::Code::Ok,
                in_headers: false,
            });
            let response = service
                .call(request("/cordvip.v1.EncoderService/FuseWindow", None))
                .await
                .unwrap();
            drop(response);
        });
    });
    assert!(metrics.encode().contains(
        "rpc_requests_total{service=\"test\",method=\"cordvip.v1.EncoderService/FuseWindow\",code=\"Cancelled\"} 1"
    ));
}
