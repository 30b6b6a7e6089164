//! One trace across a process boundary: a caller's W3C `traceparent` in
//! gRPC metadata becomes the parent of the point-cloud service's server
//! span, the stage spans are that span's children, and all of it reaches
//! an OTLP collector (an in-process OTLP/gRPC receiver on loopback). The
//! same step's policy call continues the trace through the batcher's
//! worker thread down to each denoiser call. And one control step sent on
//! a Session stream, with the edge agent's step context in the
//! observation, is one trace through the gateway (its step span, a span
//! per stage) and every backend behind it (each server span a child of
//! the stage that called it).
//!
//! The tracing subscriber is global, so this file is one test (one
//! process, one `init`), run in parts one after the other.

// Test helpers fail the test by panicking, as assertions do.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use cordvip_bundle::RuntimeConfig;
use cordvip_bundle::testing::{TinySpec, runtime_or_skip};
use cordvip_e2e::stack::{Stack, hello, observation, open_session, to_gateway};
use cordvip_e2e::{
    PointCloudServer, joints_all, model_flags, pointcloud_config, start_policy, tiny_bundle,
};
use cordvip_proto::convert::encode_f32;
use cordvip_proto::v1;
use cordvip_proto::v1::edge_to_gateway::Message as Up;
use cordvip_proto::v1::gateway_to_edge::Message as Down;
use cordvip_proto::v1::point_cloud_service_client::PointCloudServiceClient;
use cordvip_proto::v1::policy_service_client::PolicyServiceClient;
use cordvip_telemetry::TelemetryGuard;
use opentelemetry_proto::tonic::collector::trace::v1::trace_service_server::{
    TraceService, TraceServiceServer,
};
use opentelemetry_proto::tonic::collector::trace::v1::{
    ExportTraceServiceRequest, ExportTraceServiceResponse,
};
use opentelemetry_proto::tonic::common::v1::any_value::Value;
use opentelemetry_proto::tonic::trace::v1::Span;
use opentelemetry_proto::tonic::trace::v1::span::SpanKind;
use tokio_stream::StreamExt;

/// The caller's trace and span, as an edge agent or gateway would send.
const TRACE_ID: &str = "4bf92f3577b34da6a3ce929d0e0e4736";
const CALLER_SPAN_ID: &str = "00f067aa0ba902b7";
/// The edge agent's control step (its `edge.step` span) whose observation
/// goes through the gateway: a trace of its own.
const STEP_TRACE_ID: &str = "0af7651916cd43dd8448eb211c80319c";
const EDGE_STEP_SPAN_ID: &str = "b7ad6b7169203331";

/// A span as received, with the `service.name` of its resource.
#[derive(Debug, Clone)]
struct Received {
    service_name: String,
    span: Span,
}

/// An OTLP trace receiver that keeps everything it is sent.
#[derive(Debug, Clone, Default)]
struct Collector {
    received: Arc<Mutex<Vec<Received>>>,
}

#[tonic::async_trait]
impl TraceService for Collector {
    async fn export(
        &self,
        request: tonic::Request<ExportTraceServiceRequest>,
    ) -> Result<tonic::Response<ExportTraceServiceResponse>, tonic::Status> {
        let mut received = self.received.lock().unwrap();
        for resource_spans in request.into_inner().resource_spans {
            let service_name = resource_spans
                .resource
                .iter()
                .flat_map(|r| &r.attributes)
                .find(|kv| kv.key == "service.name")
                .and_then(|kv| kv.value.as_ref()?.value.as_ref())
                .map(|value| match value {
                    Value::StringValue(name) => name.clone(),
                    other => format!("{other:?}"),
                })
                .unwrap_or_default();
            for scope_spans in resource_spans.scope_spans {
                for span in scope_spans.spans {
                    received.push(Received {
                        service_name: service_name.clone(),
                        span,
                    });
                }
            }
        }
        Ok(tonic::Response::new(ExportTraceServiceResponse {
            partial_success: None,
        }))
    }
}

impl Collector {
    fn named(&self, name: &str) -> Vec<Received> {
        self.received
            .lock()
            .unwrap()
            .iter()
            .filter(|r| r.span.name == name)
            .cloned()
            .collect()
    }

    /// The spans called `name` in `trace` (warm-up runs make spans of the
    /// same names in traces of their own).
    fn in_trace(&self, trace: &str, name: &str) -> Vec<Span> {
        self.named(name)
            .into_iter()
            .map(|r| r.span)
            .filter(|span| hex(&span.trace_id) == trace)
            .collect()
    }

    /// The one span called `name` in `trace`.
    fn one(&self, trace: &str, name: &str) -> Span {
        let spans = self.in_trace(trace, name);
        assert_eq!(spans.len(), 1, "{name}: {spans:?}");
        spans.into_iter().next().unwrap()
    }

    /// Flushes until every span in `names` has arrived in `trace`; fails
    /// after 30 s.
    async fn wait_for(&self, telemetry: &TelemetryGuard, trace: &str, names: &[&str]) {
        let deadline = tokio::time::Instant::now() + Duration::from_secs(30);
        while names
            .iter()
            .any(|name| self.in_trace(trace, name).is_empty())
        {
            assert!(
                tokio::time::Instant::now() < deadline,
                "spans {names:?} not all received within 30 s: {:?}",
                self.received.lock().unwrap()
            );
            telemetry.flush().await.unwrap();
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }
}

fn traced<T>(message: T) -> tonic::Request<T> {
    let mut request = tonic::Request::new(message);
    request.metadata_mut().insert(
        "traceparent",
        format!("00-{TRACE_ID}-{CALLER_SPAN_ID}-01")
            .parse()
            .unwrap(),
    );
    request
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn string_attribute(span: &Span, key: &str) -> Option<String> {
    span.attributes
        .iter()
        .find(|kv| kv.key == key)
        .and_then(|kv| match kv.value.as_ref()?.value.as_ref()? {
            Value::StringValue(s) => Some(s.clone()),
            _ => None,
        })
}

fn int_attribute(span: &Span, key: &str) -> Option<i64> {
    span.attributes
        .iter()
        .find(|kv| kv.key == key)
        .and_then(|kv| match kv.value.as_ref()?.value.as_ref()? {
            Value::IntValue(v) => Some(*v),
            _ => None,
        })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_callers_trace_continues_through_every_service() {
    let collector = Collector::default();
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let collector_addr = listener.local_addr().unwrap();
    let receiver = tokio::spawn(
        tonic::transport::Server::builder()
            .add_service(TraceServiceServer::new(collector.clone()))
            .serve_with_incoming(tokio_stream::wrappers::TcpListenerStream::new(listener)),
    );

    let endpoint = format!("http://{collector_addr}");
    let flags = ["--otlp-endpoint", endpoint.as_str()];
    let telemetry = cordvip_telemetry::init(
        cordvip_pointcloud::TELEMETRY_NAME,
        &pointcloud_config(&flags).telemetry,
        "warn",
    )
    .unwrap();
    assert!(telemetry.is_exporting());

    a_call_continues_through_the_pointcloud_service(&collector, &telemetry, &flags).await;
    if let Some(runtime) = runtime_or_skip() {
        a_call_continues_through_the_policy_batcher(&collector, &telemetry, &runtime).await;
        a_session_step_is_one_trace_through_the_gateway(&collector, &telemetry, &runtime).await;
    }

    drop(telemetry);
    receiver.abort();
}

async fn a_call_continues_through_the_pointcloud_service(
    collector: &Collector,
    telemetry: &TelemetryGuard,
    flags: &[&str],
) {
    let mut server = PointCloudServer::start(flags).await;
    server.wait_serving(cordvip_pointcloud::SERVICE_NAME).await;

    let request = traced(v1::HandCloudRequest {
        joint_positions: Some(encode_f32(
            &[2, 22],
            &[joints_all(0.1), joints_all(0.2)].concat(),
        )),
        mode: v1::HandSamplingMode::Fps as i32,
        num_points: 128,
    });
    let mut client = PointCloudServiceClient::new(server.channel().await);
    client.hand_cloud(request).await.unwrap();

    let rpc_name = "cordvip.v1.PointCloudService/HandCloud";
    collector
        .wait_for(telemetry, TRACE_ID, &[rpc_name, "hand_cloud"])
        .await;
    let rpcs = collector.named(rpc_name);
    assert_eq!(rpcs.len(), 1, "{rpcs:?}");
    let rpc = &rpcs[0];
    assert_eq!(rpc.service_name, cordvip_pointcloud::TELEMETRY_NAME);
    assert_eq!(hex(&rpc.span.trace_id), TRACE_ID);
    assert_eq!(hex(&rpc.span.parent_span_id), CALLER_SPAN_ID);
    assert_eq!(rpc.span.kind, SpanKind::Server as i32);
    assert_eq!(
        string_attribute(&rpc.span, "rpc.system").as_deref(),
        Some("grpc")
    );
    assert_eq!(
        string_attribute(&rpc.span, "rpc.service").as_deref(),
        Some("cordvip.v1.PointCloudService")
    );
    assert_eq!(
        string_attribute(&rpc.span, "rpc.method").as_deref(),
        Some("HandCloud")
    );
    assert_eq!(int_attribute(&rpc.span, "rpc.grpc.status_code"), Some(0));

    let stages = collector.named("hand_cloud");
    assert_eq!(stages.len(), 1, "{stages:?}");
    let stage = &stages[0].span;
    assert_eq!(hex(&stage.trace_id), TRACE_ID);
    assert_eq!(stage.parent_span_id, rpc.span.span_id);
    // tracing-opentelemetry writes unsigned fields as strings.
    assert_eq!(string_attribute(stage, "frames").as_deref(), Some("2"));
    assert!(stage.start_time_unix_nano >= rpc.span.start_time_unix_nano);
    assert!(stage.end_time_unix_nano <= rpc.span.end_time_unix_nano);

    // Health checks (wait_serving polled them) are not traced.
    assert!(collector.named("grpc.health.v1.Health/Check").is_empty());

    server.stop().await.unwrap();
}

/// The same control step's policy call, as a gateway would make it: the
/// same trace continues through a second service and its batcher. (One
/// process has one resource, so these spans also carry the point-cloud
/// service's name here.)
async fn a_call_continues_through_the_policy_batcher(
    collector: &Collector,
    telemetry: &TelemetryGuard,
    runtime: &RuntimeConfig,
) {
    let spec = TinySpec::default();
    let bundle = tiny_bundle(&spec);
    let policy = start_policy(&model_flags(bundle.path(), runtime, &[])).await;
    let condition = vec![0.1; spec.condition_dim()];
    PolicyServiceClient::new(policy.channel().await)
        .predict(traced(v1::PredictRequest {
            condition: Some(encode_f32(&[condition.len()], &condition)),
            noise_seed: 7,
            initial_noise: None,
            session_id: "session-a".into(),
            seq: 3,
            ..Default::default()
        }))
        .await
        .unwrap();
    let predict_rpc = "cordvip.v1.PolicyService/Predict";
    let stages = [
        "predict",
        "queue_wait",
        "policy_batch",
        "condition_film",
        "ddim_loop",
        "denoiser",
    ];
    collector
        .wait_for(
            telemetry,
            TRACE_ID,
            &[&[predict_rpc][..], &stages[..]].concat(),
        )
        .await;
    let one = |name: &str| collector.one(TRACE_ID, name);
    let rpc = one(predict_rpc);
    assert_eq!(hex(&rpc.parent_span_id), CALLER_SPAN_ID);
    let predict = one("predict");
    assert_eq!(predict.parent_span_id, rpc.span_id);
    assert_eq!(
        string_attribute(&predict, "session_id").as_deref(),
        Some("session-a")
    );
    assert_eq!(string_attribute(&predict, "seq").as_deref(), Some("3"));
    assert_eq!(one("queue_wait").parent_span_id, predict.span_id);
    let batch = one("policy_batch");
    assert_eq!(batch.parent_span_id, predict.span_id);
    assert_eq!(one("condition_film").parent_span_id, batch.span_id);
    let ddim_loop = one("ddim_loop");
    assert_eq!(ddim_loop.parent_span_id, batch.span_id);
    let steps = collector.in_trace(TRACE_ID, "denoiser");
    assert_eq!(steps.len(), spec.manifest().scheduler.num_inference_steps);
    assert!(steps.iter().all(|s| s.parent_span_id == ddim_loop.span_id));
    policy.stop().await.unwrap();
}

async fn next(stream: &mut tonic::Streaming<v1::GatewayToEdge>) -> Down {
    tokio::time::timeout(Duration::from_secs(20), stream.next())
        .await
        .expect("the gateway answers within 20 s")
        .expect("the stream stays open")
        .unwrap()
        .message
        .unwrap()
}

/// An edge agent's control step on a Session stream: the gateway's step
/// span continues the trace named by the observation's `trace_context`
/// (the stream's own metadata carries none), each stage is a span under
/// it naming the replica, and each backend's server span is a child of
/// the stage span that called it.
async fn a_session_step_is_one_trace_through_the_gateway(
    collector: &Collector,
    telemetry: &TelemetryGuard,
    runtime: &RuntimeConfig,
) {
    let stack = Stack::start(runtime, 1, &[]).await;
    let mut gateway = stack.client().await;
    stack.register_cup(&mut gateway).await;
    let (send, mut incoming) = open_session(&mut gateway, hello()).await;
    let Down::Accepted(accepted) = next(&mut incoming).await else {
        panic!("expected SessionAccepted");
    };
    let mut step = observation("edge-1", 1, 0.05, -0.1);
    step.trace_context = HashMap::from([(
        "traceparent".to_owned(),
        format!("00-{STEP_TRACE_ID}-{EDGE_STEP_SPAN_ID}-01"),
    )]);
    send.send(to_gateway(Up::Observation(step))).await.unwrap();
    match next(&mut incoming).await {
        Down::Chunk(chunk) => assert_eq!(chunk.answers_seq, 1),
        other => panic!("expected the chunk for seq 1, got {other:?}"),
    }

    let rpcs = [
        "cordvip.v1.PointCloudService/InteractionCloud",
        "cordvip.v1.EncoderService/EncodeFrames",
        "cordvip.v1.EncoderService/FuseWindow",
        "cordvip.v1.PolicyService/Predict",
    ];
    let stages = ["gateway.step", "pointcloud", "encoder", "policy"];
    collector
        .wait_for(telemetry, STEP_TRACE_ID, &[&rpcs[..], &stages[..]].concat())
        .await;
    let step = collector.one(STEP_TRACE_ID, "gateway.step");
    assert_eq!(hex(&step.parent_span_id), EDGE_STEP_SPAN_ID);
    assert_eq!(
        string_attribute(&step, "session_id").as_deref(),
        Some("edge-1")
    );
    assert_eq!(string_attribute(&step, "seq").as_deref(), Some("1"));
    assert_eq!(string_attribute(&step, "model_id"), Some(accepted.model_id));
    // Stage span (name, timing) → the backend's server span, on a replica.
    let calls: [(&str, &str, &str, SocketAddr); 4] = [
        ("pointcloud", "pointcloud", rpcs[0], stack.pointcloud.addr),
        ("encoder", "encoder_frames", rpcs[1], stack.encoder.addr),
        ("encoder", "window_fusion", rpcs[2], stack.encoder.addr),
        ("policy", "policy", rpcs[3], stack.policies[0].addr),
    ];
    for (name, timing, rpc, replica) in calls {
        let stages: Vec<Span> = collector
            .in_trace(STEP_TRACE_ID, name)
            .into_iter()
            .filter(|s| string_attribute(s, "timing").as_deref() == Some(timing))
            .collect();
        assert_eq!(stages.len(), 1, "{name} ({timing}): {stages:?}");
        let stage = &stages[0];
        assert_eq!(stage.parent_span_id, step.span_id, "{name} ({timing})");
        assert_eq!(
            string_attribute(stage, "replica"),
            Some(replica.to_string()),
            "{name} ({timing})"
        );
        let server = collector.one(STEP_TRACE_ID, rpc);
        assert_eq!(server.kind, SpanKind::Server as i32, "{rpc}");
        assert_eq!(server.parent_span_id, stage.span_id, "{rpc}");
    }
    drop(send);
}
