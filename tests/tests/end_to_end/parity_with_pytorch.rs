//! The same observation window and initial noise through PyTorch (the
//! training package's EMA model, eager) and through the Rust encoder and
//! policy services over gRPC give the same actions.
//!
//! `cargo xtask test` trains a tiny model for a few steps, exports it and
//! writes the PyTorch reference (`cordvip-train reference`), then passes
//! both here through `CORDVIP_TEST_BUNDLE` and `CORDVIP_TEST_REFERENCE`.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;

use cordvip_bundle::testing::runtime_or_skip;
use cordvip_e2e::{TEST_BUNDLE_ENV, model_flags, start_encoder, start_policy};
use cordvip_proto::convert::{Tensor, encode_f32};
use cordvip_proto::v1;
use cordvip_proto::v1::encoder_service_client::EncoderServiceClient;
use cordvip_proto::v1::policy_service_client::PolicyServiceClient;
use serde_json::Value;

/// The bound on actions after unnormalization.
const ACTION_TOLERANCE: f32 = 1e-4;
const REFERENCE_ENV: &str = "CORDVIP_TEST_REFERENCE";

fn floats(value: &Value) -> Vec<f32> {
    match value {
        Value::Array(items) => items.iter().flat_map(floats).collect(),
        other => vec![other.as_f64().expect("a number") as f32],
    }
}

fn worst(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn rust_services_reproduce_the_pytorch_actions() {
    let (Some(bundle), Some(reference)) = (
        std::env::var_os(TEST_BUNDLE_ENV).map(PathBuf::from),
        std::env::var_os(REFERENCE_ENV).map(PathBuf::from),
    ) else {
        assert!(
            std::env::var_os("CORDVIP_REQUIRE_ORT").is_none(),
            "{TEST_BUNDLE_ENV} and {REFERENCE_ENV} must be set when CORDVIP_REQUIRE_ORT is (cargo xtask test sets both)"
        );
        eprintln!("SKIPPED: set {TEST_BUNDLE_ENV} and {REFERENCE_ENV} (cargo xtask test does)");
        return;
    };
    let Some(runtime) = runtime_or_skip() else {
        return;
    };
    let reference: Value =
        serde_json::from_str(&std::fs::read_to_string(&reference).unwrap()).unwrap();
    let manifest = cordvip_bundle::Manifest::read_dir(&bundle).unwrap();
    assert_eq!(
        reference["model_id"].as_str(),
        Some(manifest.model_id.as_str())
    );
    let o = &manifest.observation;
    let inputs = &reference["inputs"];
    let hand = floats(&inputs["hand_point_cloud"]);
    let object = floats(&inputs["object_point_cloud"]);
    let (n, m) = (o.hand_points, o.object_points);
    let frames: Vec<v1::EncoderFrame> = (0..o.n_obs_steps)
        .map(|t| v1::EncoderFrame {
            hand_points: Some(encode_f32(&[n, 3], &hand[t * n * 3..(t + 1) * n * 3])),
            object_points: Some(encode_f32(&[m, 3], &object[t * m * 3..(t + 1) * m * 3])),
            scene_points: None,
            object_in_base: None,
        })
        .collect();

    let encoder = start_encoder(&model_flags(&bundle, &runtime, &[])).await;
    let policy = start_policy(&model_flags(&bundle, &runtime, &[])).await;
    let mut encoder_client = EncoderServiceClient::new(encoder.channel().await);
    let mut policy_client = PolicyServiceClient::new(policy.channel().await);

    let features = encoder_client
        .encode_frames(v1::EncodeFramesRequest {
            frames,
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner()
        .frames;
    let fused = encoder_client
        .fuse_window(v1::FuseWindowRequest {
            window: features,
            joint_states: Some(encode_f32(
                &[o.n_obs_steps, 22],
                &floats(&inputs["joint_state"]),
            )),
            with_contact_map: false,
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    let condition = Tensor::decode("condition", fused.condition.as_ref()).unwrap();
    let condition_error = worst(&condition.values, &floats(&reference["condition"]));
    assert!(
        condition_error <= 1e-4,
        "condition differs by {condition_error}"
    );

    let horizon = manifest.action.horizon;
    let reply = policy_client
        .predict(v1::PredictRequest {
            condition: fused.condition,
            initial_noise: Some(encode_f32(
                &[horizon, 22],
                &floats(&reference["initial_noise"]),
            )),
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    let actions = Tensor::decode("actions", reply.action_prediction.as_ref()).unwrap();
    let action_error = worst(&actions.values, &floats(&reference["action_trajectory"]));
    eprintln!(
        "PyTorch vs Rust services: condition {condition_error:.2e}, actions {action_error:.2e}"
    );
    assert!(
        action_error <= ACTION_TOLERANCE,
        "actions differ by {action_error} (bound {ACTION_TOLERANCE})"
    );
    assert_eq!(
        reply.execute_from as u64,
        reference["execute_from"].as_u64().unwrap()
    );
    let executed = floats(&reference["executed_actions"]);
    assert_eq!(reply.execute_count as usize * 22, executed.len());
}
