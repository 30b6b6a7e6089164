//! `--metrics-listen`: a served service answers `GET /metrics` with its
//! RPC counts and stage histograms (and the policy its batch sizes and
//! queue depth), over a plain HTTP/1.1 request.

// Test helpers fail the test by panicking, as assertions do.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::net::SocketAddr;

use cordvip_bundle::testing::{TinySpec, runtime_or_skip};
use cordvip_e2e::{
    PointCloudServer, free_port, http_get, joints_all, model_flags, start_policy, tiny_bundle,
};
use cordvip_proto::convert::encode_f32;
use cordvip_proto::v1;
use cordvip_proto::v1::point_cloud_service_client::PointCloudServiceClient;
use cordvip_proto::v1::policy_service_client::PolicyServiceClient;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn metrics_show_the_calls_made_and_their_stages() {
    let metrics_addr = SocketAddr::from(([127, 0, 0, 1], free_port()));
    let listen = metrics_addr.to_string();
    let mut server = PointCloudServer::start(&["--metrics-listen", listen.as_str()]).await;
    server.wait_serving(cordvip_pointcloud::SERVICE_NAME).await;

    let mut client = PointCloudServiceClient::new(server.channel().await);
    client
        .hand_cloud(v1::HandCloudRequest {
            joint_positions: Some(encode_f32(&[22], &joints_all(0.1))),
            mode: 0,
            num_points: 64,
        })
        .await
        .unwrap();
    // A refused call is counted as an error with its code.
    let refused = client
        .hand_cloud(v1::HandCloudRequest {
            joint_positions: Some(encode_f32(&[21], &[0.0; 21])),
            mode: 0,
            num_points: 64,
        })
        .await
        .unwrap_err();
    assert_eq!(refused.code(), tonic::Code::InvalidArgument);

    let reply = http_get(metrics_addr, "/metrics").await;
    assert!(reply.starts_with("HTTP/1.1 200 OK\r\n"), "{reply}");
    assert!(
        reply.contains(cordvip_telemetry::METRICS_CONTENT_TYPE),
        "{reply}"
    );
    let service = cordvip_pointcloud::TELEMETRY_NAME;
    let method = "cordvip.v1.PointCloudService/HandCloud";
    for expected in [
        format!("rpc_requests_total{{service=\"{service}\",method=\"{method}\",code=\"Ok\"}} 1"),
        format!(
            "rpc_requests_total{{service=\"{service}\",method=\"{method}\",code=\"InvalidArgument\"}} 1"
        ),
        format!(
            "rpc_errors_total{{service=\"{service}\",method=\"{method}\",code=\"InvalidArgument\"}} 1"
        ),
        format!("rpc_duration_seconds_count{{service=\"{service}\",method=\"{method}\"}} 2"),
        // Only the good call reached the engine.
        format!("stage_latency_seconds_count{{service=\"{service}\",stage=\"hand_cloud\"}} 1"),
        format!(
            "stage_latency_seconds_bucket{{le=\"+Inf\",service=\"{service}\",stage=\"hand_cloud\"}} 1"
        ),
    ] {
        assert!(
            reply.contains(&expected),
            "missing {expected:?} in\n{reply}"
        );
    }

    server.stop().await.unwrap();
    // The metrics endpoint stops with the server.
    assert!(tokio::net::TcpStream::connect(metrics_addr).await.is_err());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn policy_metrics_show_batches_queue_and_ddim_stages_but_not_the_warm_up() {
    let Some(runtime) = runtime_or_skip() else {
        return;
    };
    let spec = TinySpec::default();
    let bundle = tiny_bundle(&spec);
    let metrics_addr = SocketAddr::from(([127, 0, 0, 1], free_port()));
    let listen = metrics_addr.to_string();
    let server = start_policy(&model_flags(
        bundle.path(),
        &runtime,
        &["--metrics-listen", listen.as_str()],
    ))
    .await;
    let condition = vec![0.1; spec.condition_dim()];
    PolicyServiceClient::new(server.channel().await)
        .predict(v1::PredictRequest {
            condition: Some(encode_f32(&[condition.len()], &condition)),
            noise_seed: 7,
            initial_noise: None,
            session_id: "metrics".into(),
            seq: 1,
            ..Default::default()
        })
        .await
        .unwrap();

    let reply = http_get(metrics_addr, "/metrics").await;
    let service = cordvip_policy::TELEMETRY_NAME;
    let steps = spec.manifest().scheduler.num_inference_steps;
    for expected in [
        format!(
            "rpc_requests_total{{service=\"{service}\",method=\"cordvip.v1.PolicyService/Predict\",code=\"Ok\"}} 1"
        ),
        format!("batch_size_count{{service=\"{service}\"}} 1"),
        format!("batch_size_sum{{service=\"{service}\"}} 1.0"),
        format!("queue_depth{{service=\"{service}\"}} 0"),
        format!("stage_latency_seconds_count{{service=\"{service}\",stage=\"queue_wait\"}} 1"),
        // One loop: the warm-up prediction ran before metrics were on.
        format!("stage_latency_seconds_count{{service=\"{service}\",stage=\"ddim_loop\"}} 1"),
        format!("stage_latency_seconds_count{{service=\"{service}\",stage=\"denoiser\"}} {steps}"),
    ] {
        assert!(
            reply.contains(&expected),
            "missing {expected:?} in\n{reply}"
        );
    }
    server.stop().await.unwrap();
}
