//! The gateway gives the pose tracker each observation's joints with its
//! depth frame (`TrackRequest.joint_state`), which the tracker needs to
//! pose the hand: between the real gateway and the real tracker sits a
//! pass-through peer that keeps what the gateway sent.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::sync::{Arc, Mutex};

use cordvip_bundle::testing::runtime_or_skip;
use cordvip_e2e::stack::{Stack, l_block_observation};
use cordvip_e2e::start_pose_tracker;
use cordvip_pose_tracker::testing::resting_pose;
use cordvip_proto::v1;
use cordvip_proto::v1::pose_tracker_service_client::PoseTrackerServiceClient;
use cordvip_proto::v1::pose_tracker_service_server::{
    PoseTrackerService, PoseTrackerServiceServer,
};
use tonic::transport::Channel;
use tonic::{Request, Response, Status, Streaming};

/// Forwards every call to the real tracker and keeps the joints of each
/// Track request. Written here because only this test needs to see the
/// gateway's requests.
struct KeepsJoints {
    tracker: PoseTrackerServiceClient<Channel>,
    joints: Arc<Mutex<Vec<Option<v1::JointState>>>>,
}

#[tonic::async_trait]
impl PoseTrackerService for KeepsJoints {
    async fn register_object(
        &self,
        request: Request<v1::RegisterTrackedObjectRequest>,
    ) -> Result<Response<v1::RegisterTrackedObjectReply>, Status> {
        self.tracker
            .clone()
            .register_object(request.into_inner())
            .await
    }

    async fn start_track(
        &self,
        request: Request<v1::StartTrackRequest>,
    ) -> Result<Response<v1::StartTrackReply>, Status> {
        self.tracker.clone().start_track(request.into_inner()).await
    }

    async fn track(
        &self,
        request: Request<v1::TrackRequest>,
    ) -> Result<Response<v1::TrackReply>, Status> {
        let request = request.into_inner();
        self.joints
            .lock()
            .unwrap()
            .push(request.joint_state.clone());
        self.tracker.clone().track(request).await
    }

    async fn ingest_poses(
        &self,
        _request: Request<Streaming<v1::ExternalPose>>,
    ) -> Result<Response<v1::IngestPosesReply>, Status> {
        Err(Status::unimplemented("not used by this test"))
    }

    async fn end_track(
        &self,
        request: Request<v1::EndTrackRequest>,
    ) -> Result<Response<v1::EndTrackReply>, Status> {
        self.tracker.clone().end_track(request.into_inner()).await
    }
}

/// Joints of step `seq`: every one different, so a reordering shows.
fn joints_at(seq: u64) -> Vec<f64> {
    (0..cordvip_proto::JOINT_COUNT)
        .map(|i| 0.01 * i as f64 + 0.001 * seq as f64)
        .collect()
}

fn observation(seq: u64, with_pose: bool) -> v1::Observation {
    l_block_observation("joints", seq, &resting_pose(0.0), joints_at(seq), with_pose)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn each_tracked_frame_reaches_the_tracker_with_its_joints() {
    let Some(runtime) = runtime_or_skip() else {
        return;
    };
    let tracker = start_pose_tracker(&[]).await;
    let joints = Arc::new(Mutex::new(Vec::new()));
    let peer = KeepsJoints {
        tracker: PoseTrackerServiceClient::new(tracker.channel().await),
        joints: Arc::clone(&joints),
    };
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let peer_addr = listener.local_addr().unwrap().to_string();
    tokio::spawn(
        tonic::transport::Server::builder()
            .add_service(PoseTrackerServiceServer::new(peer))
            .serve_with_incoming(tonic::transport::server::TcpIncoming::from(listener)),
    );
    let stack = Stack::start(&runtime, 1, &["--pose-tracker", &peer_addr]).await;
    let mut gateway = stack.client().await;
    stack.register_l_block(&mut gateway).await;

    // The first step gives the pose (the track starts from it); the next
    // two give depth alone and are tracked.
    for (seq, with_pose) in [(1, true), (2, false), (3, false)] {
        let reply = gateway
            .act(v1::ActRequest {
                observations: vec![observation(seq, with_pose)],
            })
            .await
            .expect("a step")
            .into_inner();
        assert!(reply.chunk.is_some(), "step {seq}: {reply:?}");
    }
    let sent: Vec<Vec<f64>> = joints
        .lock()
        .unwrap()
        .iter()
        .map(|j| {
            j.as_ref()
                .expect("a Track request without joints")
                .position_rad
                .clone()
        })
        .collect();
    assert_eq!(sent, [joints_at(2), joints_at(3)]);
}
