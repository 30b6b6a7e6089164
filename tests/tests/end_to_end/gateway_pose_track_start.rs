//! Given object poses start the pose tracker's tracks only when they are
//! needed: a client that sends poses with every depth frame costs the
//! tracker no call, the first frame of depth alone starts the tracks from
//! the newest given poses and is tracked, and a window of given frames
//! starts them once.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use cordvip_bundle::testing::runtime_or_skip;
use cordvip_e2e::stack::{Stack, l_block_observation};
use cordvip_e2e::start_pose_tracker;
use cordvip_pose_tracker::testing::resting_pose;
use cordvip_proto::v1;
use cordvip_proto::v1::gateway_client::GatewayClient;
use nalgebra::{Isometry3, Translation3};
use tonic::transport::Channel;

/// The block 3 mm further along x at each step, well inside the tracker's
/// velocity bound.
fn block_at(seq: u64) -> Isometry3<f64> {
    Translation3::new(0.003 * seq as f64, 0.0, 0.0) * resting_pose(0.0)
}

fn observation(session: &str, seq: u64, with_poses: bool) -> v1::Observation {
    let joints = vec![0.05; cordvip_proto::JOINT_COUNT];
    l_block_observation(session, seq, &block_at(seq), joints, with_poses)
}

/// The pose-tracker stages of one step: (track starts, tracked frames).
async fn tracker_calls(
    gateway: &mut GatewayClient<Channel>,
    observations: Vec<v1::Observation>,
) -> (usize, usize) {
    let reply = gateway
        .act(v1::ActRequest { observations })
        .await
        .expect("a step")
        .into_inner();
    assert!(reply.chunk.is_some(), "{reply:?}");
    let count = |stage: &str| reply.timings.iter().filter(|t| t.stage == stage).count();
    (count("pose_tracker_start"), count("pose_tracker"))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn given_poses_start_the_tracks_only_when_depth_comes_alone() {
    let Some(runtime) = runtime_or_skip() else {
        return;
    };
    let tracker = start_pose_tracker(&[]).await;
    let tracker_addr = tracker.addr.to_string();
    let stack = Stack::start(&runtime, 1, &["--pose-tracker", &tracker_addr]).await;
    let mut gateway = stack.client().await;
    stack.register_l_block(&mut gateway).await;

    for seq in 1..=3 {
        let calls = tracker_calls(&mut gateway, vec![observation("given", seq, true)]).await;
        assert_eq!(calls, (0, 0), "step {seq}: poses given, nothing to track");
    }
    let calls = tracker_calls(&mut gateway, vec![observation("given", 4, false)]).await;
    assert_eq!(calls, (1, 1), "depth alone: the tracks start, then track");
    let calls = tracker_calls(&mut gateway, vec![observation("given", 5, false)]).await;
    assert_eq!(calls, (0, 1), "the tracks run on");

    // A whole window (no session state kept) starts the tracks once, from
    // its newest frame, so that a later step of depth alone follows them.
    let n_obs = stack.spec.n_obs_steps;
    let window = (1..=n_obs as u64)
        .map(|seq| observation("windowed", seq, true))
        .collect();
    assert_eq!(tracker_calls(&mut gateway, window).await, (1, 0));
    let next = observation("windowed", n_obs as u64 + 1, false);
    assert_eq!(tracker_calls(&mut gateway, vec![next]).await, (0, 1));
}
