//! A gateway serves one model: while its policy replicas serve different
//! bundles it stays NOT_SERVING, and a step is refused as UNAVAILABLE with
//! both replicas and their models named. The DDIM step count it tells is
//! its policy's.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::time::Duration;

use cordvip_bundle::testing::{TinySpec, runtime_or_skip, write_manifest};
use cordvip_e2e::stack::{observation, spawn_gateway_over, start_gateway_over};
use cordvip_e2e::{
    PointCloudServer, TestServer, model_flags, start_encoder, start_policy, tiny_bundle,
};
use cordvip_proto::v1;
use cordvip_proto::v1::gateway_client::GatewayClient;
use cordvip_rpc::ClientTransport;
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::{HealthCheckRequest, health_client::HealthClient};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn policy_replicas_of_different_models_keep_the_gateway_not_serving() {
    let Some(runtime) = runtime_or_skip() else {
        return;
    };
    let spec = TinySpec::default();
    let bundle = tiny_bundle(&spec);
    let other_bundle = tiny_bundle(&spec);
    let mut other = spec.manifest();
    other.model_id = "tiny-test-0002".into();
    write_manifest(other_bundle.path(), &other).unwrap();

    let pointcloud = PointCloudServer::start(&[]).await;
    let encoder = start_encoder(&model_flags(bundle.path(), &runtime, &[])).await;
    let same = start_policy(&model_flags(bundle.path(), &runtime, &[])).await;
    let different = start_policy(&model_flags(other_bundle.path(), &runtime, &[])).await;
    let mut flags = backend_flags(
        &pointcloud,
        &encoder,
        &format!("{},{}", same.addr, different.addr),
    );
    flags.extend(["--discovery-refresh-secs".to_owned(), "0.2".to_owned()]);
    let gateway = spawn_gateway_over(&flags, ClientTransport::plaintext()).await;

    // Give warm-up several rounds: it must keep refusing, not give in.
    tokio::time::sleep(Duration::from_secs(2)).await;
    let mut health = HealthClient::new(gateway.channel().await);
    let status = health
        .check(HealthCheckRequest {
            service: cordvip_gateway::SERVICE_NAME.into(),
        })
        .await
        .unwrap()
        .into_inner()
        .status;
    assert_eq!(status, ServingStatus::NotServing as i32);

    let refused = GatewayClient::new(gateway.channel().await)
        .act(v1::ActRequest {
            observations: vec![observation("s", 1, 0.1, -0.1)],
        })
        .await
        .unwrap_err();
    assert_eq!(refused.code(), tonic::Code::Unavailable, "{refused:?}");
    let message = refused.message();
    assert!(
        message.contains("policy replicas serve different models"),
        "{message}"
    );
    for named in [
        same.addr.to_string(),
        different.addr.to_string(),
        "tiny-test-0001".to_owned(),
        "tiny-test-0002".to_owned(),
    ] {
        assert!(message.contains(&named), "{named} not in {message}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_gateway_tells_the_ddim_steps_its_policy_runs() {
    let Some(runtime) = runtime_or_skip() else {
        return;
    };
    let bundle = tiny_bundle(&TinySpec::default());
    let pointcloud = PointCloudServer::start(&[]).await;
    let encoder = start_encoder(&model_flags(bundle.path(), &runtime, &[])).await;
    let policy = start_policy(&model_flags(
        bundle.path(),
        &runtime,
        &["--ddim-steps", "25"],
    ))
    .await;
    let flags = backend_flags(&pointcloud, &encoder, &policy.addr.to_string());
    let gateway = start_gateway_over(&flags, ClientTransport::plaintext()).await;
    let info = GatewayClient::new(gateway.channel().await)
        .model_info(v1::ModelInfoRequest {})
        .await
        .unwrap()
        .into_inner();
    // The encoder reads 10 from the same manifest.
    assert_eq!(
        (info.model_id.as_str(), info.ddim_steps),
        ("tiny-test-0001", 25)
    );
}

/// The gateway's flags naming its backends; `policies` is the comma-joined
/// list of policy replicas.
fn backend_flags(
    pointcloud: &PointCloudServer,
    encoder: &TestServer<cordvip_encoder::ServeError>,
    policies: &str,
) -> Vec<String> {
    vec![
        "--pointcloud".to_owned(),
        pointcloud.addr.to_string(),
        "--encoder".to_owned(),
        encoder.addr.to_string(),
        "--policy".to_owned(),
        policies.to_owned(),
    ]
}
