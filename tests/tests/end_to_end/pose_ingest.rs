//! Poses pushed through `IngestPoses` (as a FoundationPose process would)
//! override the built-in tracker: the next `Track` reply reports them as
//! EXTERNAL, later frames refine from them, they re-initialise a track
//! that lost its object, and a bad pose mid-stream fails naming its field
//! while the poses before it stay applied.

// Test helpers fail the test by panicking, as assertions do.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::time::Duration;

use cordvip_e2e::start_pose_tracker;
use cordvip_pose_tracker::testing::{
    encode_time, l_block_frame, l_block_model, pose_error, resting_pose, test_time,
};
use cordvip_proto::convert::{decode_pose, encode_pose};
use cordvip_proto::v1;
use cordvip_proto::v1::pose_tracker_service_client::PoseTrackerServiceClient;
use nalgebra::Isometry3;
use tonic::Code;
use tonic::transport::Channel;

const NOISE_SIGMA_M: f64 = 0.0007;
const CALL_TIMEOUT: Duration = Duration::from_secs(30);

type Server = cordvip_e2e::TestServer<cordvip_pose_tracker::ServeError>;

async fn client_with_l_block(server: &Server) -> PoseTrackerServiceClient<Channel> {
    let mut client = PoseTrackerServiceClient::new(server.channel().await);
    client
        .register_object(v1::RegisterTrackedObjectRequest {
            model: Some(l_block_model("l_block")),
        })
        .await
        .unwrap();
    client
}

fn external(session: &str, pose: &Isometry3<f64>, seconds: f64) -> v1::ExternalPose {
    v1::ExternalPose {
        session_id: session.into(),
        object_id: "l_block".into(),
        object_in_base: Some(encode_pose(pose)),
        time: Some(encode_time(test_time(seconds))),
        score: 0.9,
    }
}

async fn ingest(
    client: &mut PoseTrackerServiceClient<Channel>,
    poses: Vec<v1::ExternalPose>,
) -> Result<u64, tonic::Status> {
    tokio::time::timeout(CALL_TIMEOUT, client.ingest_poses(tokio_stream::iter(poses)))
        .await
        .expect("IngestPoses answers in time")
        .map(|reply| reply.into_inner().accepted)
}

async fn track(
    client: &mut PoseTrackerServiceClient<Channel>,
    session: &str,
    truth: &Isometry3<f64>,
    seconds: f64,
) -> (v1::TrackStatus, Isometry3<f64>, v1::ObjectPose) {
    let reply = tokio::time::timeout(
        CALL_TIMEOUT,
        client.track(v1::TrackRequest {
            session_id: session.into(),
            frame: Some(l_block_frame(
                truth,
                Vec::new(),
                test_time(seconds),
                NOISE_SIGMA_M,
            )),
            joint_state: None,
        }),
    )
    .await
    .expect("Track answers in time")
    .unwrap()
    .into_inner();
    assert_eq!(reply.poses.len(), 1);
    let pose = reply.poses.into_iter().next().unwrap();
    (
        v1::TrackStatus::try_from(pose.status).unwrap(),
        decode_pose("reply", pose.object_in_base.as_ref()).unwrap(),
        pose,
    )
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_ingested_pose_is_reported_external_then_refined_from() {
    let server = start_pose_tracker(&[]).await;
    let mut client = client_with_l_block(&server).await;
    let truth = resting_pose(0.4);
    // No StartTrack: the estimator's first pose opens the session. Its
    // estimate is 6 mm and a few degrees off, as a network's may be.
    let mut estimate = truth;
    estimate.translation.vector.x += 0.006;
    estimate.rotation =
        nalgebra::UnitQuaternion::from_euler_angles(0.0, 0.03, 0.05) * truth.rotation;
    assert_eq!(
        ingest(&mut client, vec![external("ingest", &estimate, 0.0)])
            .await
            .unwrap(),
        1
    );

    let (status, pose, reply) = track(&mut client, "ingest", &truth, 0.0).await;
    assert_eq!(status, v1::TrackStatus::External);
    assert!(pose_error(&pose, &estimate).0 < 1e-9, "reported as given");
    assert_eq!(reply.time, Some(encode_time(test_time(0.0))));
    assert!(
        reply.inlier_ratio > 0.0,
        "its fit on the frame is reported: {reply:?}"
    );

    let (status, pose, _) = track(&mut client, "ingest", &truth, 0.1).await;
    assert_eq!(status, v1::TrackStatus::Tracked);
    let (m, rad) = pose_error(&pose, &truth);
    assert!(
        m < 0.002 && rad < 1.5f64.to_radians(),
        "refined from it: {m} m {rad} rad"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ingest_overrides_tracking_and_reinitialises_a_lost_track() {
    let server = start_pose_tracker(&[]).await;
    let mut client = client_with_l_block(&server).await;
    let here = resting_pose(0.4);
    client
        .start_track(v1::StartTrackRequest {
            session_id: "lost".into(),
            object_id: "l_block".into(),
            initial_object_in_base: Some(encode_pose(&here)),
            first_frame_box: None,
        })
        .await
        .unwrap();
    let (status, _, _) = track(&mut client, "lost", &here, 0.0).await;
    assert_eq!(status, v1::TrackStatus::Tracked);
    // The object is carried 25 cm away while the tracker is not looking:
    // its crop holds only table, so it holds the old pose.
    let mut there = resting_pose(-0.5);
    there.translation.vector.x += 0.25;
    let (status, pose, _) = track(&mut client, "lost", &there, 0.1).await;
    assert_eq!(status, v1::TrackStatus::Held);
    assert!(pose_error(&pose, &here).0 < 0.003);
    // The estimator finds it again.
    assert_eq!(
        ingest(&mut client, vec![external("lost", &there, 0.15)])
            .await
            .unwrap(),
        1
    );
    let (status, pose, _) = track(&mut client, "lost", &there, 0.2).await;
    assert_eq!(status, v1::TrackStatus::External);
    assert!(pose_error(&pose, &there).0 < 1e-9);
    for (i, seconds) in [0.3, 0.4].into_iter().enumerate() {
        let (status, pose, _) = track(&mut client, "lost", &there, seconds).await;
        assert_eq!(status, v1::TrackStatus::Tracked, "frame {i} after ingest");
        let (m, rad) = pose_error(&pose, &there);
        assert!(m < 0.002 && rad < 1.5f64.to_radians(), "{m} m {rad} rad");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_bad_pose_mid_stream_names_its_field_and_keeps_the_earlier_ones() {
    let server = start_pose_tracker(&[]).await;
    let mut client = client_with_l_block(&server).await;
    let first = resting_pose(0.1);
    let second = resting_pose(0.2);
    let mut bad = external("stream", &second, 0.2);
    bad.object_in_base
        .as_mut()
        .unwrap()
        .translation_m
        .as_mut()
        .unwrap()
        .y = f64::NAN;
    let status = ingest(
        &mut client,
        vec![
            external("stream", &first, 0.0),
            external("stream", &second, 0.1),
            bad,
        ],
    )
    .await
    .unwrap_err();
    assert_eq!(status.code(), Code::InvalidArgument, "{status:?}");
    assert!(
        status.message().contains("ExternalPose[2].object_in_base"),
        "{status:?}"
    );
    assert!(
        status.message().contains("2 earlier poses were applied"),
        "{status:?}"
    );
    let (state, pose, _) = track(&mut client, "stream", &second, 0.3).await;
    assert_eq!(state, v1::TrackStatus::External);
    assert!(
        pose_error(&pose, &second).0 < 1e-9,
        "the last good pose pushed is in effect"
    );

    let mut unknown = external("stream", &first, 0.4);
    unknown.object_id = "teapot".into();
    let status = ingest(&mut client, vec![unknown]).await.unwrap_err();
    assert_eq!(status.code(), Code::NotFound, "{status:?}");
    assert!(status.message().contains("teapot"), "{status:?}");

    let mut untimed = external("stream", &first, 0.4);
    untimed.time = None;
    let status = ingest(&mut client, vec![untimed]).await.unwrap_err();
    assert_eq!(status.code(), Code::InvalidArgument);
    assert!(
        status.message().contains("ExternalPose[0].time"),
        "{status:?}"
    );

    let mut nameless = external("", &first, 0.4);
    nameless.session_id.clear();
    let status = ingest(&mut client, vec![nameless]).await.unwrap_err();
    assert!(
        status.message().contains("ExternalPose[0].session_id"),
        "{status:?}"
    );
    assert_eq!(ingest(&mut client, Vec::new()).await.unwrap(), 0);
}
