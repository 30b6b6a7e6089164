//! The edge agent against a scripted gateway over a real socket:
//! observations stream at the configured rate with increasing sequence
//! numbers and real RGB-D frames, the robot follows the chunks that come
//! back, steps already due when their chunk arrives are never executed, and
//! `--action-delay-steps` makes every step due later by whole periods.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::sync::Arc;
use std::time::Duration;

use cordvip_e2e::scripted_gateway::{
    Reply, RunningAgent, ScriptedGateway, chunk_for, test_agent_flags,
};
use cordvip_proto::JOINT_COUNT;
use cordvip_proto::v1;

const WAIT: Duration = Duration::from_secs(15);
const SHOULDER_PAN: usize = 16;

fn observed(observation: &v1::Observation) -> [f32; JOINT_COUNT] {
    let q = &observation
        .joint_state
        .as_ref()
        .expect("joint state")
        .position_rad;
    std::array::from_fn(|j| q[j] as f32)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn observations_stream_in_order_and_the_robot_follows_the_chunks() {
    // Every answer: shoulder_pan 0.1 rad past where the robot started, for
    // 8 steps 50 ms apart from 100 ms after capture; the rest stays.
    let goal_offset = 0.1f32;
    let start_pan = Arc::new(std::sync::Mutex::new(None::<f32>));
    let start = Arc::clone(&start_pan);
    let gateway = ScriptedGateway::start(Arc::new(move |observation| {
        let mut step = observed(observation);
        let pan0 = *start.lock().unwrap().get_or_insert(step[SHOULDER_PAN]);
        step[SHOULDER_PAN] = pan0 + goal_offset;
        Reply::Chunk(chunk_for(observation, &[step; 8], 0.1, 0.05))
    }))
    .await;
    let agent = RunningAgent::start(&test_agent_flags(&gateway.url(), &[]), |cell| cell);
    let start_rad = agent.cell.position_rad().unwrap();

    let log = gateway
        .wait_for("20 observations", WAIT, |log| log.observations.len() >= 20)
        .await;
    let cell = agent.cell.clone();
    let report = agent.stop().await;

    let seqs = log.seqs();
    assert_eq!(
        seqs,
        (1..=seqs.len() as u64).collect::<Vec<_>>(),
        "seq increases by one"
    );
    assert_eq!(log.hellos.len(), 1);
    assert_eq!(log.hellos[0].last_sent_seq, 0, "a new session");
    let first = &log.observations[0].observation;
    assert_eq!(first.session_id, log.hellos[0].session_id);
    assert!(!first.episode_id.is_empty());
    let captures: Vec<f64> = log
        .observations
        .iter()
        .map(|r| {
            let t = r.observation.capture_time.unwrap();
            t.seconds as f64 + f64::from(t.nanos) * 1e-9
        })
        .collect();
    assert!(
        captures.windows(2).all(|w| w[1] > w[0]),
        "capture times increase"
    );
    for received in &log.observations {
        let o = &received.observation;
        assert_eq!(
            o.joint_state.as_ref().unwrap().position_rad.len(),
            JOINT_COUNT
        );
        assert_eq!(
            o.joint_state.as_ref().unwrap().velocity_rad_per_sec.len(),
            JOINT_COUNT
        );
        let depth = o.rgbd[0].depth.as_ref().expect("a depth image");
        assert_eq!(depth.data.len(), (depth.width * depth.height * 2) as usize);
        assert!(
            o.object_poses.is_empty(),
            "the bare kinematic cell knows no objects"
        );
    }

    // The robot went where the chunks said, and only there.
    let final_rad = cell.position_rad().unwrap();
    let pan_goal = start_rad[SHOULDER_PAN] + f64::from(goal_offset);
    assert!(
        (final_rad[SHOULDER_PAN] - pan_goal).abs() < 1e-3,
        "shoulder_pan ended at {}, the chunks aim at {pan_goal}",
        final_rad[SHOULDER_PAN]
    );
    for j in (0..JOINT_COUNT).filter(|&j| j != SHOULDER_PAN) {
        assert!(
            (final_rad[j] - start_rad[j]).abs() < 1e-5,
            "joint {j} moved"
        );
    }
    // Interpolated at the servo rate: a monotone ramp through many
    // intermediate targets, not a jump.
    let pan: Vec<f64> = cell
        .commands()
        .unwrap()
        .iter()
        .map(|(_, q)| q[SHOULDER_PAN])
        .collect();
    assert!(
        pan.windows(2).all(|w| w[1] >= w[0] - 1e-9),
        "shoulder_pan never turns back"
    );
    let between = pan
        .iter()
        .filter(|&&q| q > start_rad[SHOULDER_PAN] + 1e-4 && q < pan_goal - 1e-4)
        .count();
    assert!(between >= 5, "only {between} intermediate targets");
    assert!(report.session.chunks_received >= 19, "{:?}", report.session);
    assert_eq!(report.session.chunks_rejected, 0);
    assert!(report.servo.chunks_usable >= 19, "{:?}", report.servo);
    assert_eq!(report.servo.watchdog_holds, 0);
    assert!(report.last_sent_seq >= seqs.len() as u64);
    assert_eq!(report.session.observations_sent, report.last_sent_seq);
}

/// A gateway whose every chunk has four steps already due before the
/// observation was captured, pointing the wrong way (shoulder_pan -0.3 rad
/// from its start), then four pointing +0.05 rad: step i is due at
/// capture - 0.2 s + i * 0.05 s.
async fn gateway_with_late_first_steps() -> ScriptedGateway {
    let start_pan = Arc::new(std::sync::Mutex::new(None::<f32>));
    ScriptedGateway::start(Arc::new(move |observation| {
        let q = observed(observation);
        let pan0 = *start_pan.lock().unwrap().get_or_insert(q[SHOULDER_PAN]);
        let steps: Vec<[f32; JOINT_COUNT]> = (0..8)
            .map(|i| {
                let mut step = q;
                step[SHOULDER_PAN] = if i < 4 { pan0 - 0.3 } else { pan0 + 0.05 };
                step
            })
            .collect();
        Reply::Chunk(chunk_for(observation, &steps, -0.2, 0.05))
    }))
    .await
}

/// What an agent with `agent_flags` commanded over ten observations of
/// that gateway.
struct PanTargets {
    start_rad: f64,
    lowest_rad: f64,
    highest_rad: f64,
    steps_late: u64,
    chunks_received: u64,
}

async fn pan_targets(agent_flags: &[&str]) -> PanTargets {
    let gateway = gateway_with_late_first_steps().await;
    let agent = RunningAgent::start(&test_agent_flags(&gateway.url(), agent_flags), |cell| cell);
    let start_rad = agent.cell.position_rad().unwrap();
    gateway
        .wait_for("10 observations", WAIT, |log| log.observations.len() >= 10)
        .await;
    let cell = agent.cell.clone();
    let report = agent.stop().await;
    let pan: Vec<f64> = cell
        .commands()
        .unwrap()
        .iter()
        .map(|(_, target)| target[SHOULDER_PAN])
        .collect();
    assert!(!pan.is_empty());
    PanTargets {
        start_rad: start_rad[SHOULDER_PAN],
        lowest_rad: pan.iter().copied().fold(f64::INFINITY, f64::min),
        highest_rad: pan.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        steps_late: report.servo.steps_late,
        chunks_received: report.session.chunks_received,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn steps_already_due_when_their_chunk_arrives_are_never_executed() {
    // Executing any late step would move shoulder_pan below its start.
    let plain = pan_targets(&[]).await;
    assert!(
        plain.lowest_rad >= plain.start_rad - 1e-9,
        "a late step was executed: shoulder_pan was commanded to {}, below its start {}",
        plain.lowest_rad,
        plain.start_rad
    );
    assert!(
        (plain.highest_rad - (plain.start_rad + 0.05)).abs() < 1e-3,
        "the on-time steps were executed (highest {})",
        plain.highest_rad
    );
    assert!(plain.steps_late >= 4 * 9, "{} late steps", plain.steps_late);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_action_delay_moves_every_step_later_by_whole_periods() {
    // --action-delay-steps 4 at 20 Hz: every step due 0.2 s later, so the
    // steps that were late are due from the capture on and, but for the
    // first (due at the capture itself), executed.
    let delayed = pan_targets(&["--action-delay-steps", "4"]).await;
    assert!(
        delayed.lowest_rad < delayed.start_rad - 0.1,
        "the delayed steps were not executed: shoulder_pan went no lower than {} from {}",
        delayed.lowest_rad,
        delayed.start_rad
    );
    // At most the first step of each chunk is late now.
    assert!(
        delayed.steps_late <= delayed.chunks_received,
        "{} late steps in {} chunks",
        delayed.steps_late,
        delayed.chunks_received
    );
}
