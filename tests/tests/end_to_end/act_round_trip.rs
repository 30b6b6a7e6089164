//! The gateway's Act over the real stage services: each step's chunk is
//! exactly what the stages give when called by hand (point-cloud →
//! encoder → policy with the gateway's noise seed), the window slides over
//! the session's observations, and a repeated observation is answered with
//! the same chunk rather than a second step.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use cordvip_bundle::testing::runtime_or_skip;
use cordvip_e2e::stack::{CUP, Stack, observation};
use cordvip_proto::convert::{Tensor, encode_f32};
use cordvip_proto::v1;
use cordvip_proto::v1::encoder_service_client::EncoderServiceClient;
use cordvip_proto::v1::point_cloud_service_client::PointCloudServiceClient;
use cordvip_proto::v1::policy_service_client::PolicyServiceClient;
use tonic::Code;

/// The chunk's actions, `[horizon, 22]` values.
fn actions(reply: &v1::ActReply) -> Vec<f32> {
    Tensor::decode("actions", reply.chunk.as_ref().unwrap().actions.as_ref())
        .unwrap()
        .values
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_step_is_the_composition_of_the_stage_services() {
    let Some(runtime) = runtime_or_skip() else {
        return;
    };
    let stack = Stack::start(&runtime, 1, &[]).await;
    let mut gateway = stack.client().await;
    let registered = stack.register_cup(&mut gateway).await;
    assert_eq!(registered.object_id, CUP);

    let info = gateway
        .model_info(v1::ModelInfoRequest {})
        .await
        .unwrap()
        .into_inner();
    assert_eq!(info.n_obs_steps, 2);
    assert_eq!(
        info.frame_inputs,
        ["hand_point_cloud", "object_point_cloud"]
    );

    let first = observation("robot-a", 1, 0.1, -0.10);
    let reply = gateway
        .act(v1::ActRequest {
            observations: vec![first.clone()],
        })
        .await
        .unwrap()
        .into_inner();
    let chunk = reply.chunk.as_ref().unwrap();
    assert_eq!(chunk.answers_seq, 1);
    assert_eq!(chunk.session_id, "robot-a");
    assert_eq!(chunk.actions.as_ref().unwrap().shape, [8, 22]);
    assert_eq!((chunk.execute_from, chunk.execute_count), (1, 4));
    let stages: Vec<&str> = reply.timings.iter().map(|t| t.stage.as_str()).collect();
    for stage in [
        "pointcloud",
        "encoder_frames",
        "window_fusion",
        "policy",
        "total",
    ] {
        assert!(stages.contains(&stage), "{stage} missing from {stages:?}");
    }
    // Step n_obs - 1 is due when the newest observation was captured.
    let period = chunk.step_period.unwrap();
    assert_eq!((period.seconds, period.nanos), (0, 200_000_000));
    let capture = first.capture_time.unwrap();
    let due = chunk.first_step_time.unwrap();
    let lead_ns =
        (capture.seconds - due.seconds) * 1_000_000_000 + i64::from(capture.nanos - due.nanos);
    assert_eq!(lead_ns, 200_000_000);

    // The same step by hand, over the stage services directly.
    let mut pointcloud = PointCloudServiceClient::new(stack.pointcloud.channel().await);
    let mut encoder = EncoderServiceClient::new(stack.encoder.channel().await);
    let mut policy = PolicyServiceClient::new(stack.policies[0].channel().await);
    let clouds = pointcloud
        .interaction_cloud(v1::InteractionCloudRequest {
            joint_positions: Some(encode_f32(&[1, 22], &[0.1; 22])),
            objects: vec![v1::ObjectTrack {
                object_id: CUP.into(),
                object_in_base: vec![first.object_poses[0].object_in_base.unwrap()],
                num_points: stack.spec.object_points as u32,
            }],
            mode: v1::HandSamplingMode::Fps as i32,
            hand_points: stack.spec.hand_points as u32,
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    let squeeze = |array: Option<v1::FloatArray>| {
        let t = Tensor::decode_clouds("cloud", array.as_ref()).unwrap();
        encode_f32(&t.shape[1..], &t.values)
    };
    let features = encoder
        .encode_frames(v1::EncodeFramesRequest {
            frames: vec![v1::EncoderFrame {
                hand_points: Some(squeeze(clouds.hand_points)),
                object_points: Some(squeeze(clouds.object_points)),
                ..Default::default()
            }],
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner()
        .frames;
    let condition = encoder
        .fuse_window(v1::FuseWindowRequest {
            window: vec![features[0].clone(), features[0].clone()],
            joint_states: Some(encode_f32(&[2, 22], &[0.1; 44])),
            with_contact_map: false,
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner()
        .condition;
    let by_hand = policy
        .predict(v1::PredictRequest {
            condition,
            noise_seed: cordvip_gateway::noise_seed("robot-a", "episode-1", 1),
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    let by_hand = Tensor::decode("p", by_hand.action_prediction.as_ref())
        .unwrap()
        .values;
    assert_eq!(
        actions(&reply),
        by_hand,
        "the gateway adds nothing to the stages' maths"
    );

    // The same observation again: the same chunk, no second step.
    let again = gateway
        .act(v1::ActRequest {
            observations: vec![first.clone()],
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(again.chunk, reply.chunk);

    // A new observation slides the window: a different chunk.
    let second = gateway
        .act(v1::ActRequest {
            observations: vec![observation("robot-a", 2, 0.3, -0.05)],
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(second.chunk.as_ref().unwrap().answers_seq, 2);
    assert_ne!(actions(&second), actions(&reply));

    // An older observation is refused.
    let stale = gateway
        .act(v1::ActRequest {
            observations: vec![observation("robot-a", 1, 0.1, -0.10)],
        })
        .await
        .unwrap_err();
    assert_eq!(stale.code(), Code::FailedPrecondition, "{stale:?}");
    assert!(stale.message().contains(".seq"), "{}", stale.message());

    // A whole window in one request is used as is, without a session.
    let window = gateway
        .act(v1::ActRequest {
            observations: vec![
                observation("", 0, 0.1, -0.10),
                observation("", 0, 0.3, -0.05),
            ],
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(
        window
            .chunk
            .as_ref()
            .unwrap()
            .actions
            .as_ref()
            .unwrap()
            .shape,
        [8, 22]
    );
}
