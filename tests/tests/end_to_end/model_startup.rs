//! A model service refuses, at start and with a message naming the cause,
//! a bundle it cannot serve; and it serves a real exported bundle when one
//! is given (`CORDVIP_TEST_BUNDLE`, from `cordvip-train export`).

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;

use clap::Parser;
use cordvip_bundle::manifest::SCHEMA_VERSION;
use cordvip_bundle::testing::{TinySpec, runtime_or_skip};
use cordvip_e2e::{TEST_BUNDLE_ENV, model_flags, start_encoder, start_policy, tiny_bundle};
use cordvip_proto::convert::{Tensor, encode_f32, encode_pose};
use cordvip_proto::v1;
use cordvip_proto::v1::encoder_service_client::EncoderServiceClient;
use cordvip_proto::v1::policy_service_client::PolicyServiceClient;
use nalgebra::Isometry3;

#[derive(Parser)]
struct PolicyFlags {
    #[command(flatten)]
    config: cordvip_policy::PolicyConfig,
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_bundle_from_a_newer_writer_is_refused_at_start() {
    let Some(runtime) = runtime_or_skip() else {
        return;
    };
    let bundle = tiny_bundle(&TinySpec::default());
    let path = bundle.path().join("manifest.json");
    let text = std::fs::read_to_string(&path).unwrap();
    let current = format!("\"schema_version\": {SCHEMA_VERSION}");
    let newer = format!("\"schema_version\": {}", SCHEMA_VERSION + 1);
    assert!(text.contains(&current), "{text}");
    std::fs::write(&path, text.replace(&current, &newer)).unwrap();
    let error = policy_refusal(model_flags(bundle.path(), &runtime, &[])).await;
    assert!(
        error.contains(&format!(
            "schema_version {} is not supported",
            SCHEMA_VERSION + 1
        )),
        "{error}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn more_ddim_steps_than_training_had_are_refused_at_start() {
    let Some(runtime) = runtime_or_skip() else {
        return;
    };
    let bundle = tiny_bundle(&TinySpec::default());
    let flags = model_flags(bundle.path(), &runtime, &["--ddim-steps", "101"]);
    let error = policy_refusal(flags).await;
    assert!(
        error.contains("--ddim-steps 101: scheduler.num_inference_steps must be in 1..=100"),
        "{error}"
    );
}

/// What the policy service says when it refuses to start with `flags`.
async fn policy_refusal(flags: Vec<String>) -> String {
    let config = PolicyFlags::try_parse_from(std::iter::once("policy".to_owned()).chain(flags))
        .unwrap()
        .config;
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    // A bundle that loads would serve until the timeout: fail, do not hang.
    let serving = cordvip_policy::serve(listener, config, std::future::pending());
    let error = tokio::time::timeout(std::time::Duration::from_secs(60), serving)
        .await
        .expect("the policy service started where it must refuse")
        .unwrap_err()
        .to_string();
    assert!(error.contains("policy service cannot start"), "{error}");
    error
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_exported_bundle_serves_frames_to_actions() {
    let Some(dir) = std::env::var_os(TEST_BUNDLE_ENV).map(PathBuf::from) else {
        eprintln!("SKIPPED: set {TEST_BUNDLE_ENV} to a `cordvip-train export` bundle to run this");
        return;
    };
    let Some(runtime) = runtime_or_skip() else {
        return;
    };
    let manifest = cordvip_bundle::Manifest::read_dir(&dir).unwrap();
    let o = &manifest.observation;
    let encoder = start_encoder(&model_flags(&dir, &runtime, &[])).await;
    let policy = start_policy(&model_flags(&dir, &runtime, &[])).await;
    let mut encoder_client = EncoderServiceClient::new(encoder.channel().await);
    let mut policy_client = PolicyServiceClient::new(policy.channel().await);

    let cloud = |n: usize| {
        encode_f32(
            &[n, 3],
            &(0..n * 3)
                .map(|i| (i as f32 * 0.37).sin() * 0.05)
                .collect::<Vec<_>>(),
        )
    };
    let frame = v1::EncoderFrame {
        hand_points: (o.hand_points > 0).then(|| cloud(o.hand_points)),
        object_points: (o.object_points > 0).then(|| cloud(o.object_points)),
        scene_points: (o.scene_points > 0).then(|| cloud(o.scene_points)),
        object_in_base: Some(encode_pose(&Isometry3::identity())),
    };
    let frames = encoder_client
        .encode_frames(v1::EncodeFramesRequest {
            frames: vec![frame; o.n_obs_steps],
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner()
        .frames;
    let fused = encoder_client
        .fuse_window(v1::FuseWindowRequest {
            window: frames,
            joint_states: Some(encode_f32(
                &[o.n_obs_steps, 22],
                &vec![0.1; o.n_obs_steps * 22],
            )),
            with_contact_map: manifest.has_contact(),
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    let reply = policy_client
        .predict(v1::PredictRequest {
            condition: fused.condition,
            noise_seed: 7,
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    let actions = Tensor::decode("actions", reply.action_prediction.as_ref()).unwrap();
    assert_eq!(actions.shape, [manifest.action.horizon, 22]);
    assert_eq!(reply.execute_from as usize, manifest.action.execute_from);
}
