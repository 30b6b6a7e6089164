//! Bad requests to the model services get INVALID_ARGUMENT naming the
//! field, never a panic, and the services keep serving.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use cordvip_bundle::testing::{TinySpec, runtime_or_skip};
use cordvip_e2e::{model_flags, start_encoder, start_policy, tiny_bundle};
use cordvip_proto::convert::encode_f32;
use cordvip_proto::v1;
use cordvip_proto::v1::encoder_service_client::EncoderServiceClient;
use cordvip_proto::v1::policy_service_client::PolicyServiceClient;
use tonic::Code;

fn assert_invalid<T: std::fmt::Debug>(result: Result<T, tonic::Status>, needle: &str) {
    let status = result.expect_err("the call should fail");
    assert_eq!(status.code(), Code::InvalidArgument, "{status:?}");
    assert!(
        status.message().contains(needle),
        "message {:?} should name {needle:?}",
        status.message()
    );
}

fn request(condition: v1::FloatArray) -> v1::PredictRequest {
    v1::PredictRequest {
        condition: Some(condition),
        ..Default::default()
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn policy_refuses_bad_conditions_and_noise() {
    let Some(runtime) = runtime_or_skip() else {
        return;
    };
    let spec = TinySpec::default();
    let bundle = tiny_bundle(&spec);
    let server = start_policy(&model_flags(bundle.path(), &runtime, &[])).await;
    let mut client = PolicyServiceClient::new(server.channel().await);
    let c = spec.condition_dim();

    assert_invalid(
        client.predict(v1::PredictRequest::default()).await,
        "PredictRequest.condition: is required",
    );
    assert_invalid(
        client
            .predict(request(encode_f32(&[c - 1], &vec![0.0; c - 1])))
            .await,
        "PredictRequest.condition: expected shape [60]",
    );
    let mut nan = vec![0.0; c];
    nan[5] = f32::NAN;
    assert_invalid(
        client.predict(request(encode_f32(&[c], &nan))).await,
        "value 5 is not finite",
    );
    assert_invalid(
        client
            .predict(v1::PredictRequest {
                initial_noise: Some(encode_f32(
                    &[spec.horizon + 1, 22],
                    &vec![0.0; (spec.horizon + 1) * 22],
                )),
                ..request(encode_f32(&[c], &vec![0.0; c]))
            })
            .await,
        "PredictRequest.initial_noise",
    );
    // Still serving; [1, C] is accepted as one condition.
    client
        .predict(request(encode_f32(&[1, c], &vec![0.0; c])))
        .await
        .unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn encoder_refuses_bad_frames_and_windows() {
    let Some(runtime) = runtime_or_skip() else {
        return;
    };
    let spec = TinySpec::default();
    let bundle = tiny_bundle(&spec);
    let server = start_encoder(&model_flags(
        bundle.path(),
        &runtime,
        &["--max-frames", "4"],
    ))
    .await;
    let mut client = EncoderServiceClient::new(server.channel().await);
    let good_frame = v1::EncoderFrame {
        hand_points: Some(encode_f32(
            &[spec.hand_points, 3],
            &vec![0.0; spec.hand_points * 3],
        )),
        object_points: Some(encode_f32(
            &[spec.object_points, 3],
            &vec![0.0; spec.object_points * 3],
        )),
        ..Default::default()
    };
    let frames = |frames: Vec<v1::EncoderFrame>| v1::EncodeFramesRequest {
        frames,
        ..Default::default()
    };

    assert_invalid(
        client.encode_frames(frames(vec![])).await,
        "EncodeFramesRequest.frames: holds no frames",
    );
    assert_invalid(
        client
            .encode_frames(frames(vec![good_frame.clone(); 5]))
            .await,
        "at most 4 per call",
    );
    let mut missing = good_frame.clone();
    missing.object_points = None;
    assert_invalid(
        client
            .encode_frames(frames(vec![good_frame.clone(), missing]))
            .await,
        "EncodeFramesRequest.frames[1].object_points: is required",
    );
    let mut short = good_frame.clone();
    short.hand_points = Some(encode_f32(&[15, 3], &[0.0; 45]));
    assert_invalid(
        client.encode_frames(frames(vec![short])).await,
        "EncodeFramesRequest.frames[0].hand_points: expected shape [16, 3]",
    );

    let features = v1::FrameFeatures {
        features: Some(encode_f32(&[8], &[0.0; 8])),
    };
    let window = |window: Vec<v1::FrameFeatures>, joints: v1::FloatArray| v1::FuseWindowRequest {
        window,
        joint_states: Some(joints),
        with_contact_map: false,
        ..Default::default()
    };
    let joints = encode_f32(&[2, 22], &[0.0; 44]);
    assert_invalid(
        client
            .fuse_window(window(vec![features.clone(); 3], joints.clone()))
            .await,
        "FuseWindowRequest.window: holds 3 frames; this model's window is n_obs_steps = 2",
    );
    assert_invalid(
        client
            .fuse_window(window(
                vec![
                    features.clone(),
                    v1::FrameFeatures {
                        features: Some(encode_f32(&[7], &[0.0; 7])),
                    },
                ],
                joints.clone(),
            ))
            .await,
        "FuseWindowRequest.window[1].features: expected shape [8]",
    );
    assert_invalid(
        client
            .fuse_window(window(
                vec![features.clone(); 2],
                encode_f32(&[1, 22], &[0.0; 22]),
            ))
            .await,
        "FuseWindowRequest.joint_states: expected shape [2, 22]",
    );
    let mut nan = [0.0f32; 44];
    nan[3] = f32::INFINITY;
    assert_invalid(
        client
            .fuse_window(window(
                vec![features.clone(); 2],
                encode_f32(&[2, 22], &nan),
            ))
            .await,
        "FuseWindowRequest.joint_states: value 3 is not finite",
    );
    // Still serving.
    client
        .encode_frames(frames(vec![good_frame]))
        .await
        .unwrap();
    client
        .fuse_window(window(vec![features; 2], joints))
        .await
        .unwrap();
}
