//! Bad input to the pose tracker gets a precise status naming the field
//! (or the unknown object or session), never a panic, and the server
//! keeps serving afterwards.

// Test helpers fail the test by panicking, as assertions do.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use cordvip_e2e::start_pose_tracker;
use cordvip_pose_tracker::testing::{
    INTRINSICS, camera_in_base, encode_time, l_block_frame, l_block_model, resting_pose,
    rgbd_frame, test_time,
};
use cordvip_proto::convert::{encode_f32, encode_pose};
use cordvip_proto::v1;
use cordvip_proto::v1::pose_tracker_service_client::PoseTrackerServiceClient;
use tonic::Code;
use tonic::transport::Channel;

fn assert_status<T: std::fmt::Debug>(result: Result<T, tonic::Status>, code: Code, needle: &str) {
    let status = result.expect_err("the call should fail");
    assert_eq!(status.code(), code, "{status:?}");
    assert!(
        status.message().contains(needle),
        "message {:?} should name {needle:?}",
        status.message()
    );
}

fn start_request(session: &str, object: &str) -> v1::StartTrackRequest {
    v1::StartTrackRequest {
        session_id: session.into(),
        object_id: object.into(),
        initial_object_in_base: Some(encode_pose(&resting_pose(0.0))),
        first_frame_box: None,
    }
}

fn good_frame(seconds: f64) -> v1::RgbdFrame {
    l_block_frame(&resting_pose(0.0), Vec::new(), test_time(seconds), 0.0)
}

async fn registered(
    server: &cordvip_e2e::TestServer<cordvip_pose_tracker::ServeError>,
) -> PoseTrackerServiceClient<Channel> {
    let mut client = PoseTrackerServiceClient::new(server.channel().await);
    client
        .register_object(v1::RegisterTrackedObjectRequest {
            model: Some(l_block_model("l_block")),
        })
        .await
        .unwrap();
    client
        .start_track(start_request("s", "l_block"))
        .await
        .unwrap();
    client
}

async fn track(
    client: &mut PoseTrackerServiceClient<Channel>,
    frame: v1::RgbdFrame,
) -> Result<v1::TrackReply, tonic::Status> {
    client
        .track(v1::TrackRequest {
            session_id: "s".into(),
            frame: Some(frame),
            joint_state: None,
        })
        .await
        .map(tonic::Response::into_inner)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn depth_frames_must_match_their_encoding_size_and_intrinsics() {
    let server = start_pose_tracker(&[]).await;
    let mut client = registered(&server).await;
    let edit = |change: &dyn Fn(&mut v1::RgbdFrame)| {
        let mut frame = good_frame(0.0);
        change(&mut frame);
        frame
    };
    let cases: Vec<(v1::RgbdFrame, &str)> = vec![
        (
            edit(&|f| {
                f.depth.as_mut().unwrap().data.pop();
            }),
            "TrackRequest.frame.depth.data",
        ),
        (
            edit(&|f| f.depth.as_mut().unwrap().encoding = 0),
            "TrackRequest.frame.depth.encoding",
        ),
        (
            edit(&|f| f.depth.as_mut().unwrap().uint16_unit_m = 0.0),
            "TrackRequest.frame.depth.uint16_unit_m",
        ),
        (
            edit(&|f| f.depth.as_mut().unwrap().width = 320),
            "is 320x480 but the intrinsics are for 640x480",
        ),
        (
            edit(&|f| f.intrinsics.as_mut().unwrap().fx = 0.0),
            "TrackRequest.frame.intrinsics.fx",
        ),
        (
            edit(&|f| f.intrinsics.as_mut().unwrap().fy = f64::NAN),
            "TrackRequest.frame.intrinsics.fy",
        ),
        (
            edit(&|f| f.intrinsics.as_mut().unwrap().cx = 5000.0),
            "TrackRequest.frame.intrinsics.cx",
        ),
        (
            edit(&|f| f.intrinsics.as_mut().unwrap().width = 0),
            "TrackRequest.frame.intrinsics.width",
        ),
        (
            edit(&|f| f.intrinsics = None),
            "TrackRequest.frame.intrinsics",
        ),
        (edit(&|f| f.depth = None), "TrackRequest.frame.depth"),
        (
            edit(&|f| {
                f.camera_in_base
                    .as_mut()
                    .unwrap()
                    .rotation
                    .as_mut()
                    .unwrap()
                    .w = f64::NAN;
            }),
            "TrackRequest.frame.camera_in_base",
        ),
        (
            edit(&|f| f.capture_time = None),
            "TrackRequest.frame.capture_time",
        ),
        (
            edit(&|f| f.capture_time.as_mut().unwrap().nanos = -1),
            "TrackRequest.frame.capture_time.nanos",
        ),
    ];
    for (frame, needle) in cases {
        assert_status(
            track(&mut client, frame).await,
            Code::InvalidArgument,
            needle,
        );
    }
    // A float32 frame of the wrong size names float32.
    let float = edit(&|f| {
        let depth = f.depth.as_mut().unwrap();
        depth.encoding = v1::DepthEncoding::Float32M as i32;
    });
    assert_status(
        track(&mut client, float).await,
        Code::InvalidArgument,
        "float32 depth",
    );
    // Still serving, and frames must arrive in capture order.
    track(&mut client, good_frame(1.0)).await.unwrap();
    assert_status(
        track(&mut client, good_frame(1.0)).await,
        Code::InvalidArgument,
        "TrackRequest.frame.capture_time",
    );
    let reply = track(&mut client, good_frame(2.0)).await.unwrap();
    assert_eq!(reply.poses[0].time, Some(encode_time(test_time(2.0))));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unknown_objects_sessions_and_tracks_are_not_found() {
    let server = start_pose_tracker(&[]).await;
    let mut client = registered(&server).await;
    assert_status(
        client.start_track(start_request("s", "teapot")).await,
        Code::NotFound,
        "unknown object \"teapot\"",
    );
    let frame = rgbd_frame(
        &vec![0u16; INTRINSICS.pixel_count()],
        &INTRINSICS,
        &camera_in_base(),
        test_time(0.0),
    );
    assert_status(
        client
            .track(v1::TrackRequest {
                session_id: "nobody".into(),
                frame: Some(frame),
                joint_state: None,
            })
            .await,
        Code::NotFound,
        "unknown session \"nobody\"",
    );
    assert_status(
        client
            .end_track(v1::EndTrackRequest {
                session_id: "s".into(),
                object_id: "teapot".into(),
            })
            .await,
        Code::NotFound,
        "does not track object \"teapot\"",
    );
    // Ending the last track ends the session.
    client
        .end_track(v1::EndTrackRequest {
            session_id: "s".into(),
            object_id: "l_block".into(),
        })
        .await
        .unwrap();
    assert_status(
        track(&mut client, good_frame(0.0)).await,
        Code::NotFound,
        "unknown session \"s\"",
    );
    assert_status(
        client
            .end_track(v1::EndTrackRequest {
                session_id: "s".into(),
                object_id: String::new(),
            })
            .await,
        Code::NotFound,
        "unknown session",
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn poses_ids_boxes_and_models_are_checked() {
    let server = start_pose_tracker(&[]).await;
    let mut client = registered(&server).await;
    let mut nan = start_request("s", "l_block");
    nan.initial_object_in_base
        .as_mut()
        .unwrap()
        .translation_m
        .as_mut()
        .unwrap()
        .z = f64::NAN;
    assert_status(
        client.start_track(nan).await,
        Code::InvalidArgument,
        "StartTrackRequest.initial_object_in_base",
    );
    let mut no_pose = start_request("s", "l_block");
    no_pose.initial_object_in_base = None;
    assert_status(
        client.start_track(no_pose).await,
        Code::InvalidArgument,
        "--initial-pose",
    );
    let mut inverted = start_request("s", "l_block");
    inverted.first_frame_box = Some(v1::PixelBox {
        x_min: 300,
        y_min: 10,
        x_max: 200,
        y_max: 20,
    });
    assert_status(
        client.start_track(inverted).await,
        Code::InvalidArgument,
        "StartTrackRequest.first_frame_box",
    );
    assert_status(
        client.start_track(start_request("", "l_block")).await,
        Code::InvalidArgument,
        "StartTrackRequest.session_id",
    );
    let models: Vec<(v1::ObjectModel, &str)> = vec![
        (
            v1::ObjectModel {
                object_id: "empty".into(),
                geometry: None,
            },
            "RegisterTrackedObjectRequest.model.geometry",
        ),
        (
            v1::ObjectModel {
                object_id: "garbage".into(),
                geometry: Some(v1::object_model::Geometry::Mesh(v1::MeshData {
                    format: v1::MeshFormat::Stl as i32,
                    data: b"not an stl".to_vec(),
                    scale: 1.0,
                })),
            },
            "RegisterTrackedObjectRequest.model.mesh",
        ),
        (
            v1::ObjectModel {
                object_id: "flat".into(),
                geometry: Some(v1::object_model::Geometry::Points(encode_f32(
                    &[2, 2],
                    &[0.0; 4],
                ))),
            },
            "RegisterTrackedObjectRequest.model.points",
        ),
        (
            v1::ObjectModel {
                object_id: String::new(),
                geometry: Some(v1::object_model::Geometry::Points(encode_f32(
                    &[1, 3],
                    &[0.0; 3],
                ))),
            },
            "RegisterTrackedObjectRequest.model.object_id",
        ),
    ];
    for (model, needle) in models {
        assert_status(
            client
                .register_object(v1::RegisterTrackedObjectRequest { model: Some(model) })
                .await,
            Code::InvalidArgument,
            needle,
        );
    }
    track(&mut client, good_frame(0.0)).await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn joints_that_place_the_hand_are_checked() {
    let server = start_pose_tracker(&[]).await;
    let mut client = registered(&server).await;
    let with_joints = |seconds: f64, positions: Vec<f64>| v1::TrackRequest {
        session_id: "s".into(),
        frame: Some(good_frame(seconds)),
        joint_state: Some(v1::JointState {
            position_rad: positions,
            velocity_rad_per_sec: Vec::new(),
        }),
    };
    assert_status(
        client.track(with_joints(0.0, vec![0.0; 5])).await,
        Code::InvalidArgument,
        "TrackRequest.joint_state.position_rad",
    );
    let mut nan = vec![0.0; 22];
    nan[17] = f64::NAN;
    assert_status(
        client.track(with_joints(0.0, nan)).await,
        Code::InvalidArgument,
        "TrackRequest.joint_state.position_rad",
    );
    // The hand at the zero configuration is far from the block: tracked.
    let reply = client
        .track(with_joints(0.0, vec![0.0; 22]))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(reply.poses.len(), 1);
    assert_ne!(reply.poses[0].status, v1::TrackStatus::Carried as i32);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sessions_and_objects_are_bounded() {
    let server = start_pose_tracker(&["--max-sessions", "1", "--max-objects", "1"]).await;
    let mut client = registered(&server).await;
    assert_status(
        client.start_track(start_request("other", "l_block")).await,
        Code::ResourceExhausted,
        "--max-sessions",
    );
    assert_status(
        client
            .register_object(v1::RegisterTrackedObjectRequest {
                model: Some(l_block_model("second")),
            })
            .await,
        Code::ResourceExhausted,
        "--max-objects",
    );
    // Replacing the registered model is not a new object.
    client
        .register_object(v1::RegisterTrackedObjectRequest {
            model: Some(l_block_model("l_block")),
        })
        .await
        .unwrap();
    // Ending the session frees its place.
    client
        .end_track(v1::EndTrackRequest {
            session_id: "s".into(),
            object_id: String::new(),
        })
        .await
        .unwrap();
    client
        .start_track(start_request("other", "l_block"))
        .await
        .unwrap();
}
