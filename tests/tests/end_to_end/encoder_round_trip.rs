//! The encoder service over a real (tiny, Rust-written) bundle: ModelInfo
//! from the manifest, EncodeFrames normalizes each declared input and runs
//! frame_encoder batched, FuseWindow normalizes joint states and returns
//! the condition and, when asked, the contact maps.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use cordvip_bundle::testing::{TinySpec, runtime_or_skip};
use cordvip_e2e::{model_flags, start_encoder, tiny_bundle};
use cordvip_proto::convert::{Tensor, encode_f32, encode_pose};
use cordvip_proto::v1;
use cordvip_proto::v1::encoder_service_client::EncoderServiceClient;
use nalgebra::{Isometry3, Vector3};
use tonic::Code;

fn cloud(n: usize, phase: f32) -> Vec<f32> {
    (0..n * 3)
        .map(|i| (i as f32 * 0.7 + phase).sin() * 0.1)
        .collect()
}

fn close(a: &[f32], b: &[f32]) {
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(b) {
        assert!((x - y).abs() < 1e-5, "{x} vs {y}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn frames_are_encoded_and_windows_fused_as_the_manifest_says() {
    let Some(runtime) = runtime_or_skip() else {
        return;
    };
    let spec = TinySpec::default();
    let bundle = tiny_bundle(&spec);
    let manifest = spec.manifest();
    let server = start_encoder(&model_flags(bundle.path(), &runtime, &[])).await;
    let mut client = EncoderServiceClient::new(server.channel().await);

    let info = client
        .model_info(v1::ModelInfoRequest {})
        .await
        .unwrap()
        .into_inner();
    assert_eq!(info, manifest.model_info());
    assert_eq!(info.n_obs_steps, 2);
    assert_eq!(info.hand_sampling_mode, "fps");

    // Three frames in one call: one frame_encoder batch.
    let raw: Vec<(Vec<f32>, Vec<f32>)> = (0..3)
        .map(|f| {
            (
                cloud(spec.hand_points, f as f32),
                cloud(spec.object_points, 10.0 + f as f32),
            )
        })
        .collect();
    let frames = raw
        .iter()
        .map(|(hand, object)| v1::EncoderFrame {
            hand_points: Some(encode_f32(&[spec.hand_points, 3], hand)),
            object_points: Some(encode_f32(&[spec.object_points, 3], object)),
            ..Default::default()
        })
        .collect();
    let reply = client
        .encode_frames(v1::EncodeFramesRequest {
            frames,
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(reply.frames.len(), 3);
    let mut features = Vec::new();
    for ((hand, object), got) in raw.iter().zip(&reply.frames) {
        let (mut hand, mut object) = (hand.clone(), object.clone());
        manifest
            .normalizer
            .hand_point_cloud
            .as_ref()
            .unwrap()
            .normalize(&mut hand);
        manifest
            .normalizer
            .object_point_cloud
            .as_ref()
            .unwrap()
            .normalize(&mut object);
        let got = Tensor::decode("features", got.features.as_ref()).unwrap();
        assert_eq!(got.shape, [spec.frame_feature_dim]);
        close(&got.values, &spec.reference_frame_features(&hand, &object));
        features.push(got.values);
    }

    // Fuse the last two frames: condition = features ++ normalized joints.
    let joints: Vec<f32> = (0..2 * 22).map(|i| i as f32 * 0.05 - 0.5).collect();
    let window: Vec<v1::FrameFeatures> = features[1..]
        .iter()
        .map(|f| v1::FrameFeatures {
            features: Some(encode_f32(&[f.len()], f)),
        })
        .collect();
    let reply = client
        .fuse_window(v1::FuseWindowRequest {
            window: window.clone(),
            joint_states: Some(encode_f32(&[2, 22], &joints)),
            with_contact_map: true,
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    let condition = Tensor::decode("condition", reply.condition.as_ref()).unwrap();
    assert_eq!(condition.shape, [spec.condition_dim()]);
    let mut normalized = joints.clone();
    manifest.normalizer.joint_state.normalize(&mut normalized);
    let expected: Vec<f32> = features[1..]
        .concat()
        .into_iter()
        .chain(normalized)
        .collect();
    close(&condition.values, &expected);
    let contact = Tensor::decode("contact", reply.contact.as_ref()).unwrap();
    assert_eq!(contact.shape, [2, spec.object_points]);
    close(
        &contact.values,
        &spec.reference_contact(&features[1..].concat()),
    );

    // Without asking, no contact.
    let reply = client
        .fuse_window(v1::FuseWindowRequest {
            window,
            joint_states: Some(encode_f32(&[2, 22], &joints)),
            with_contact_map: false,
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    assert!(reply.contact.is_none());
    server.stop().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_state_based_bundle_encodes_the_normalized_pose_and_has_no_contact() {
    let Some(runtime) = runtime_or_skip() else {
        return;
    };
    let spec = TinySpec::state_based();
    let bundle = tiny_bundle(&spec);
    let manifest = spec.manifest();
    let server = start_encoder(&model_flags(bundle.path(), &runtime, &[])).await;
    let mut client = EncoderServiceClient::new(server.channel().await);

    let pose = Isometry3::new(Vector3::new(0.4, -0.1, 0.2), Vector3::new(0.0, 0.0, 0.3));
    let reply = client
        .encode_frames(v1::EncodeFramesRequest {
            frames: vec![v1::EncoderFrame {
                object_in_base: Some(encode_pose(&pose)),
                ..Default::default()
            }],
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    let got = Tensor::decode("features", reply.frames[0].features.as_ref()).unwrap();
    let q = pose.rotation.quaternion();
    let mut want = [
        0.4, -0.1, 0.2, q.w as f32, q.i as f32, q.j as f32, q.k as f32,
    ];
    manifest
        .normalizer
        .object_pose
        .as_ref()
        .unwrap()
        .normalize(&mut want);
    close(&got.values, &want);

    let status = client
        .fuse_window(v1::FuseWindowRequest {
            window: vec![
                v1::FrameFeatures {
                    features: Some(encode_f32(&[7], &want))
                };
                2
            ],
            joint_states: Some(encode_f32(&[2, 22], &[0.0; 44])),
            with_contact_map: true,
            ..Default::default()
        })
        .await
        .unwrap_err();
    assert_eq!(status.code(), Code::FailedPrecondition, "{status:?}");
    assert!(status.message().contains("no contact head"), "{status:?}");
}
