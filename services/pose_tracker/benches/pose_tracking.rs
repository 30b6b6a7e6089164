//! Per-object tracking rate on one core at 640 × 480, with the accuracy
//! beside it, std only.
//!
//! `cargo bench -p cordvip-pose-tracker --bench pose_tracking [-- --quick]`
//! (or `CORDVIP_BENCH_QUICK=1`). Frames of the L-block moving along the
//! tests' pick-and-turn path are rendered first (not timed); then one
//! track follows them on the calling thread, one `Track` step per frame
//! (crop + ICP + gating, the service's work per object without the RPC),
//! again with the hand stand-in sliding across the object, and once more
//! with the block gripped and carried under a gripper whose surface is
//! given as the hand's (the joints' case: the hand left out of the crop,
//! hypotheses moved with the palm). The table gives the median and p99
//! per frame, the rate that median allows, and the pose error against the
//! rendered truth over the frames reported TRACKED or CARRIED.

// A benchmark whose set-up fails has nothing to measure; stop loudly.
#![allow(clippy::expect_used, clippy::unwrap_used)]

use std::sync::Arc;
use std::time::Instant;

use clap::Parser;
use cordvip_geometry::hand_surface::HandSurface;
use cordvip_geometry::object_cloud::ObjectModel;
use cordvip_pose_tracker::PoseTrackerConfig;
use cordvip_pose_tracker::testing::{
    INTRINSICS, camera_in_base, carry, gripper, hand_in_front, hand_sweep_across_m, l_block,
    l_block_depth_frame, pick_and_turn, pose_error, resting_pose, test_time,
};
use cordvip_pose_tracker::tracker::{
    DepthFrame, Track, TrackStatus, TrackedModel, TrackerSettings,
};
use cordvip_telemetry::percentile;
use nalgebra::Isometry3;

const FULL_FRAMES: usize = 120;
const QUICK_FRAMES: usize = 24;
const FULL_REPEATS: usize = 5;
const QUICK_REPEATS: usize = 1;
/// Frames per second of the rendered motion (a RealSense's rate).
const FRAME_RATE_HZ: f64 = 30.0;

#[derive(Parser)]
struct Flags {
    #[command(flatten)]
    config: PoseTrackerConfig,
}

struct Sequence {
    name: &'static str,
    frames: Vec<DepthFrame>,
    truth: Vec<Isometry3<f64>>,
    /// The hand's surface per frame, when the sequence gives the joints.
    hands: Vec<Option<HandSurface>>,
}

fn sequence(name: &'static str, count: usize, with_hand: bool) -> Sequence {
    let camera = camera_in_base();
    let duration_secs = count as f64 / FRAME_RATE_HZ;
    let mut frames = Vec::with_capacity(count);
    let mut truth = Vec::with_capacity(count);
    for i in 0..count {
        let s = i as f64 / FRAME_RATE_HZ;
        let pose = pick_and_turn(s, duration_secs);
        let hands = if with_hand {
            let across_m = hand_sweep_across_m(s / duration_secs);
            vec![hand_in_front(&pose, &camera, across_m)]
        } else {
            Vec::new()
        };
        frames.push(l_block_depth_frame(&pose, hands, test_time(s), i as u64));
        truth.push(pose);
    }
    Sequence {
        name,
        frames,
        truth,
        hands: (0..count).map(|_| None).collect(),
    }
}

/// The block gripped (the jaws closed on it, a plate over it hiding it
/// from the camera) and carried along [`carry`], with the gripper's
/// surface given as the hand's.
fn gripped_sequence(name: &'static str, count: usize) -> Sequence {
    let rest = resting_pose(0.3);
    let mut sequence = Sequence {
        name,
        frames: Vec::with_capacity(count),
        truth: Vec::with_capacity(count),
        hands: Vec::with_capacity(count),
    };
    for i in 0..count {
        let pose = carry(&rest, i as f64 / (count - 1).max(1) as f64);
        let (solids, surface) = gripper(&pose, 0.002);
        let time = test_time(i as f64 / FRAME_RATE_HZ);
        sequence
            .frames
            .push(l_block_depth_frame(&pose, solids, time, i as u64));
        sequence.truth.push(pose);
        sequence.hands.push(Some(surface));
    }
    sequence
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let quick = args.iter().any(|a| a == "--quick")
        || std::env::var("CORDVIP_BENCH_QUICK").is_ok_and(|v| v == "1");
    let (count, repeats) = if quick {
        (QUICK_FRAMES, QUICK_REPEATS)
    } else {
        (FULL_FRAMES, FULL_REPEATS)
    };
    let config = Flags::parse_from(["bench"]).config;
    let settings = TrackerSettings::from_config(&config).unwrap();
    let model = Arc::new(
        TrackedModel::new(
            ObjectModel::from_mesh(l_block()).unwrap(),
            config.model_points,
            config.seed,
        )
        .unwrap(),
    );
    println!(
        "pose tracking, one core, {}×{} uint16 depth, {} model points, ≤ {} scene points, {} frames × {} runs",
        INTRINSICS.width,
        INTRINSICS.height,
        config.model_points,
        config.max_scene_points,
        count,
        repeats
    );
    println!(
        "| sequence | median per frame | p99 | rate at median | tracked, carried | mean error | max error |"
    );
    println!("|---|---|---|---|---|---|---|");
    for sequence in [
        sequence("moving, unoccluded", count, false),
        sequence("moving, hand hiding up to 60 %", count, true),
        gripped_sequence("gripped and carried, hidden (joints given)", count),
    ] {
        let mut times = Vec::with_capacity(count * repeats);
        let mut errors = Vec::new();
        let (mut tracked, mut carried) = (0, 0);
        for _ in 0..repeats {
            let mut track = Track::start("l_block", model.clone(), sequence.truth[0], None);
            errors.clear();
            (tracked, carried) = (0, 0);
            for ((frame, truth), hand) in sequence
                .frames
                .iter()
                .zip(&sequence.truth)
                .zip(&sequence.hands)
            {
                let started = Instant::now();
                let estimate =
                    std::hint::black_box(track.step(frame, hand.as_ref(), &settings).unwrap());
                times.push(started.elapsed());
                match estimate.status {
                    TrackStatus::Tracked => tracked += 1,
                    TrackStatus::Carried => carried += 1,
                    _ => continue,
                }
                errors.push(pose_error(&estimate.object_in_base, truth));
            }
        }
        times.sort();
        let median = percentile(&times, 0.5).unwrap_or_default();
        let n = errors.len().max(1) as f64;
        let mean_m = errors.iter().map(|e| e.0).sum::<f64>() / n;
        let mean_rad = errors.iter().map(|e| e.1).sum::<f64>() / n;
        let max_m = errors.iter().map(|e| e.0).fold(0.0, f64::max);
        let max_rad = errors.iter().map(|e| e.1).fold(0.0, f64::max);
        println!(
            "| {} | {:.2} ms | {:.2} ms | {:.0} Hz | {}, {} of {} | {:.2} mm, {:.2}° | {:.2} mm, {:.2}° |",
            sequence.name,
            median.as_secs_f64() * 1e3,
            percentile(&times, 0.99).unwrap_or_default().as_secs_f64() * 1e3,
            1.0 / median.as_secs_f64(),
            tracked,
            carried,
            sequence.frames.len(),
            mean_m * 1e3,
            mean_rad.to_degrees(),
            max_m * 1e3,
            max_rad.to_degrees(),
        );
    }
}
