//! The pose tracker follows an object on rendered depth over a real
//! socket: a moving object within 5 mm and 3°, a hand hiding up to 60 % of
//! it held or recovered (never diverging), a 2 cm / 15° start converging,
//! and motion beyond the velocity bound flagged instead of accepted.

// Test helpers fail the test by panicking, as assertions do.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::time::Duration;

use cordvip_e2e::start_pose_tracker;
use cordvip_pose_tracker::testing::{
    INTRINSICS, camera_in_base, hand_in_front, hand_sweep_across_m, l_block_frame, l_block_model,
    occluded_share, pick_and_turn, pose_error, resting_pose, test_time,
};
use cordvip_proto::convert::{decode_pose, encode_pose};
use cordvip_proto::v1;
use cordvip_proto::v1::pose_tracker_service_client::PoseTrackerServiceClient;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use tonic::transport::Channel;

/// Depth noise of the rendered frames (an L515 at half a metre).
const NOISE_SIGMA_M: f64 = 0.0007;
const CALL_TIMEOUT: Duration = Duration::from_secs(30);

async fn client_with_l_block(
    server: &cordvip_e2e::TestServer<cordvip_pose_tracker::ServeError>,
) -> PoseTrackerServiceClient<Channel> {
    let mut client = PoseTrackerServiceClient::new(server.channel().await);
    let reply = client
        .register_object(v1::RegisterTrackedObjectRequest {
            model: Some(l_block_model("l_block")),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(reply.object_id, "l_block");
    assert!(reply.model_points > 1000);
    client
}

async fn start(
    client: &mut PoseTrackerServiceClient<Channel>,
    session: &str,
    pose: &Isometry3<f64>,
) {
    client
        .start_track(v1::StartTrackRequest {
            session_id: session.into(),
            object_id: "l_block".into(),
            initial_object_in_base: Some(encode_pose(pose)),
            first_frame_box: None,
        })
        .await
        .unwrap();
}

async fn track(
    client: &mut PoseTrackerServiceClient<Channel>,
    session: &str,
    frame: v1::RgbdFrame,
) -> v1::ObjectPose {
    let reply = tokio::time::timeout(
        CALL_TIMEOUT,
        client.track(v1::TrackRequest {
            session_id: session.into(),
            frame: Some(frame),
            joint_state: None,
        }),
    )
    .await
    .expect("Track answers in time")
    .unwrap()
    .into_inner();
    assert_eq!(reply.poses.len(), 1);
    reply.poses.into_iter().next().unwrap()
}

fn pose_of(reply: &v1::ObjectPose) -> Isometry3<f64> {
    decode_pose("reply", reply.object_in_base.as_ref()).unwrap()
}

fn status(reply: &v1::ObjectPose) -> v1::TrackStatus {
    v1::TrackStatus::try_from(reply.status).unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_moving_object_is_tracked_within_5_mm_and_3_degrees() {
    let server = start_pose_tracker(&[]).await;
    let mut client = client_with_l_block(&server).await;
    // 30 frames at 15 Hz: 2 s of a pick-and-turn (8 cm up, 12 cm across,
    // 60° turn, 25° tilt).
    let (frames, rate_hz) = (30, 15.0);
    let duration_secs = frames as f64 / rate_hz;
    start(&mut client, "moving", &pick_and_turn(0.0, duration_secs)).await;
    let (mut sum_m, mut sum_rad, mut worst_m, mut worst_rad) = (0.0, 0.0, 0.0f64, 0.0f64);
    for i in 0..frames {
        let s = i as f64 / rate_hz;
        let truth = pick_and_turn(s, duration_secs);
        let reply = track(
            &mut client,
            "moving",
            l_block_frame(&truth, Vec::new(), test_time(s), NOISE_SIGMA_M),
        )
        .await;
        assert_eq!(
            status(&reply),
            v1::TrackStatus::Tracked,
            "frame {i}: {reply:?}"
        );
        assert!(reply.inlier_ratio > 0.3, "frame {i}: {reply:?}");
        assert_eq!(
            reply.time,
            Some(cordvip_pose_tracker::testing::encode_time(test_time(s)))
        );
        let (m, rad) = pose_error(&pose_of(&reply), &truth);
        sum_m += m;
        sum_rad += rad;
        worst_m = worst_m.max(m);
        worst_rad = worst_rad.max(rad);
    }
    let (mean_m, mean_rad) = (sum_m / frames as f64, sum_rad / frames as f64);
    eprintln!(
        "moving: mean {:.2} mm {:.2}°, worst {:.2} mm {:.2}°",
        mean_m * 1e3,
        mean_rad.to_degrees(),
        worst_m * 1e3,
        worst_rad.to_degrees()
    );
    assert!(mean_m < 0.005, "mean translation error {mean_m} m");
    assert!(
        mean_rad < 3f64.to_radians(),
        "mean rotation error {mean_rad} rad"
    );
    assert!(
        worst_m < 0.01 && worst_rad < 6f64.to_radians(),
        "worst {worst_m} m {worst_rad} rad"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_hand_hiding_up_to_60_percent_is_held_or_tracked_and_never_diverges() {
    let server = start_pose_tracker(&[]).await;
    let mut client = client_with_l_block(&server).await;
    let camera = camera_in_base();
    // The object turns slowly on the table while a hand sweeps across in
    // front of it and away again.
    let (frames, rate_hz) = (30, 10.0);
    let truth_at = |i: usize| resting_pose(0.2 + 0.01 * i as f64);
    let across_at = |i: usize| hand_sweep_across_m(i as f64 / (frames - 1) as f64);
    start(&mut client, "occluded", &truth_at(0)).await;
    let mut last_good = truth_at(0);
    let (mut held, mut worst_share, mut tracked_after) = (0, 0.0f64, 0);
    for i in 0..frames {
        let s = i as f64 / rate_hz;
        let truth = truth_at(i);
        let hands = || vec![hand_in_front(&truth, &camera, across_at(i))];
        let share = occluded_share(&truth, hands, &INTRINSICS, &camera);
        worst_share = worst_share.max(share);
        let reply = track(
            &mut client,
            "occluded",
            l_block_frame(&truth, hands(), test_time(s), NOISE_SIGMA_M),
        )
        .await;
        let pose = pose_of(&reply);
        match status(&reply) {
            v1::TrackStatus::Tracked => {
                let (m, rad) = pose_error(&pose, &truth);
                assert!(
                    m < 0.008 && rad < 5f64.to_radians(),
                    "frame {i} ({:.0} % hidden) tracked {:.1} mm {:.1}° off",
                    share * 100.0,
                    m * 1e3,
                    rad.to_degrees()
                );
                last_good = pose;
                if i >= 25 {
                    tracked_after += 1;
                }
            }
            v1::TrackStatus::Held => {
                held += 1;
                assert_eq!(
                    pose, last_good,
                    "frame {i}: a hold returns the last good pose"
                );
            }
            other => panic!("frame {i}: unexpected {other:?}"),
        }
    }
    eprintln!(
        "occlusion: worst {:.0} % hidden, {held} held",
        worst_share * 100.0
    );
    assert!(
        (0.55..=0.65).contains(&worst_share),
        "the sweep should hide up to 60 %, hid {worst_share}"
    );
    assert!(
        tracked_after >= 3,
        "tracking resumes once the hand has left (frames 25..30: {tracked_after} tracked)"
    );
    let (m, rad) = pose_error(&last_good, &truth_at(frames - 1));
    assert!(
        m < 0.005 && rad < 3f64.to_radians(),
        "ends {m} m {rad} rad off"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_2_cm_15_degree_initial_error_converges() {
    let server = start_pose_tracker(&[]).await;
    let mut client = client_with_l_block(&server).await;
    let truth = resting_pose(0.5);
    for (session, axis) in [
        ("tilted", Vector3::new(1.0, 0.5, 0.2)),
        ("spun", Vector3::z()),
    ] {
        let axis = nalgebra::Unit::new_normalize(axis);
        let offset = Vector3::new(0.014, -0.011, 0.008);
        let start_pose = Isometry3::from_parts(
            Translation3::from(truth.translation.vector + offset),
            UnitQuaternion::from_axis_angle(&axis, 15f64.to_radians()) * truth.rotation,
        );
        let (m0, rad0) = pose_error(&start_pose, &truth);
        assert!(m0 > 0.019 && rad0 > 0.26);
        start(&mut client, session, &start_pose).await;
        let mut reply = None;
        for i in 0..3 {
            let s = i as f64 * 0.1;
            reply = Some(
                track(
                    &mut client,
                    session,
                    l_block_frame(&truth, Vec::new(), test_time(s), NOISE_SIGMA_M),
                )
                .await,
            );
        }
        let reply = reply.unwrap();
        assert_eq!(
            status(&reply),
            v1::TrackStatus::Tracked,
            "{session}: {reply:?}"
        );
        let (m, rad) = pose_error(&pose_of(&reply), &truth);
        eprintln!(
            "{session}: {:.2} mm {:.2}° after 3 frames",
            m * 1e3,
            rad.to_degrees()
        );
        assert!(
            m < 0.003 && rad < 1.5f64.to_radians(),
            "{session}: {m} m {rad} rad"
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn motion_faster_than_the_bound_is_flagged_not_accepted() {
    // 5 cm/s allowed; the object slides at 7.5 cm/s.
    let server = start_pose_tracker(&["--max-speed-m-per-sec", "0.05"]).await;
    let mut client = client_with_l_block(&server).await;
    let rate_hz = 15.0;
    let truth_at = |i: usize| {
        let mut pose = resting_pose(0.3);
        pose.translation.vector.x += 0.005 * i as f64;
        pose
    };
    start(&mut client, "fast", &truth_at(0)).await;
    let mut accepted = (truth_at(0), None::<f64>);
    let mut flagged = 0;
    for i in 0..8 {
        let s = i as f64 / rate_hz;
        let reply = track(
            &mut client,
            "fast",
            l_block_frame(&truth_at(i), Vec::new(), test_time(s), NOISE_SIGMA_M),
        )
        .await;
        let pose = pose_of(&reply);
        match status(&reply) {
            v1::TrackStatus::Tracked => {
                // An accepted pose never implies more than the bound (plus
                // the init tolerance for the very first refinement).
                let (m, _) = pose_error(&pose, &accepted.0);
                match accepted.1 {
                    Some(t) => assert!(
                        m <= 0.05 * (s - t) + 1e-9,
                        "frame {i}: {m} m in {} s",
                        s - t
                    ),
                    None => assert!(m <= 0.04, "frame {i}: first refinement moved {m} m"),
                }
                accepted = (pose, Some(s));
            }
            v1::TrackStatus::JumpFlagged => flagged += 1,
            v1::TrackStatus::Held => assert_eq!(pose, accepted.0),
            other => panic!("frame {i}: unexpected {other:?}"),
        }
    }
    assert!(flagged >= 3, "{flagged} frames flagged");
}
