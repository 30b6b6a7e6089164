//! Recording: episodes committed to the authors' zarr layout, with clouds
//! and contact maps from a real point-cloud service, read back by the
//! training package's own reader (`cordvip.train.dataset.zarr_store`); an
//! episode that never committed (the recorder dropped mid-episode, as in a
//! crash) leaves the earlier ones intact.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use cordvip_e2e::PointCloudServer;
use cordvip_e2e::scripted_gateway::{
    Reply, RunningAgent, ScriptedGateway, chunk_for, test_agent_flags,
};
use cordvip_edge::recording::{
    ACTION_LOOKAHEAD_FRAMES, ActionSource, Dataset, EpisodeBuffer, RecordedFrame,
};
use cordvip_proto::JOINT_COUNT;
use cordvip_proto::v1::point_cloud_service_client::PointCloudServiceClient;
use nalgebra::Isometry3;
use serde_json::Value;

const WAIT: Duration = Duration::from_secs(15);

fn cup_flag() -> String {
    format!(
        "cup={}/../assets/objects/cup.obj",
        env!("CARGO_MANIFEST_DIR")
    )
}

/// The project's Python, or `None` (with a message) when there is no
/// `.venv`; CORDVIP_REQUIRE_PEERS=1 makes its absence a failure.
fn python() -> Option<PathBuf> {
    let python = Path::new(env!("CARGO_MANIFEST_DIR")).join("../.venv/bin/python");
    if python.exists() {
        return Some(python);
    }
    assert!(
        std::env::var_os("CORDVIP_REQUIRE_PEERS").is_none_or(|v| v != "1"),
        "CORDVIP_REQUIRE_PEERS=1 but {} is missing",
        python.display()
    );
    eprintln!("SKIPPED the Python read-back: no .venv (cargo xtask test makes one)");
    None
}

/// The dataset as `cordvip.train.dataset.zarr_store.read_dataset` sees it.
fn read_with_python(python: &Path, dataset: &Path, keys: &[&str]) -> Value {
    const SCRIPT: &str = r#"
import json, sys
import numpy as np
from cordvip.train.dataset.zarr_store import read_dataset
d = read_dataset(sys.argv[1], sys.argv[2].split(","))
print(json.dumps({
    "episode_ends": d.episode_ends.tolist(),
    "hand_sampling_mode": d.hand_sampling_mode,
    "shapes": {k: list(v.shape) for k, v in d.arrays.items()},
    "first_column": {k: v.reshape(v.shape[0], -1)[:, 0].tolist() for k, v in d.arrays.items()},
    "min": {k: float(np.min(v)) for k, v in d.arrays.items()},
    "max": {k: float(np.max(v)) for k, v in d.arrays.items()},
}))
"#;
    let output = std::process::Command::new(python)
        .args(["-c", SCRIPT])
        .arg(dataset)
        .arg(keys.join(","))
        .output()
        .expect("run python");
    assert!(
        output.status.success(),
        "the Python reader failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    serde_json::from_slice(&output.stdout).expect("python prints JSON")
}

fn frame(episode: usize, k: usize) -> RecordedFrame {
    let q = 0.1 + 0.01 * episode as f64 + 0.001 * k as f64;
    RecordedFrame {
        joint_state_rad: [q; JOINT_COUNT],
        commanded_rad: [q; JOINT_COUNT],
        object_poses: vec![(
            "cup".to_owned(),
            Isometry3::translation(-0.1 + 0.002 * k as f64, -0.55, 0.05),
        )],
    }
}

fn floats(value: &Value) -> Vec<f64> {
    value
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn committed_episodes_survive_a_crash_mid_episode_and_read_in_python() {
    let server = PointCloudServer::start(&["--mode", "fixed", "--object", &cup_flag()]).await;
    let mut client = PointCloudServiceClient::new(server.channel().await);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("demos.zarr");

    let mut dataset = Dataset::open(&path).unwrap();
    for (e, frames) in [(0usize, 12usize), (1, 7)] {
        let mut buffer = EpisodeBuffer::new(format!("demo-{e}"), ActionSource::Measured);
        for k in 0..frames {
            buffer.push(frame(e, k));
        }
        let mut episode = buffer.into_episode().unwrap();
        episode.fill_clouds(&mut client, &[]).await.unwrap();
        dataset.commit(&episode).unwrap();
    }
    // The third episode is recorded but the recorder dies before its
    // commit.
    let mut third = EpisodeBuffer::new("demo-2", ActionSource::Measured);
    for k in 0..5 {
        third.push(frame(2, k));
    }
    drop(third);
    drop(dataset);

    let reopened = Dataset::open(&path).unwrap();
    assert_eq!(reopened.episode_ends(), [12, 19]);
    assert_eq!(reopened.episode_ids(), ["demo-0", "demo-1"]);
    let (shape, contact) = reopened.read_f32("contact_map").unwrap();
    assert_eq!(shape, [19, 1024]);
    assert!(contact.iter().all(|c| (0.0..=1.0).contains(c)));
    drop(reopened);

    let Some(python) = python() else { return };
    let keys = [
        "joint_state",
        "joint_action",
        "object_pose",
        "hand_point_cloud",
        "object_point_cloud",
        "contact_map",
    ];
    let read = read_with_python(&python, &path, &keys);
    assert_eq!(floats(&read["episode_ends"]), [12.0, 19.0]);
    assert_eq!(read["hand_sampling_mode"], "fixed");
    assert_eq!(read["shapes"]["joint_state"], serde_json::json!([19, 22]));
    assert_eq!(read["shapes"]["object_pose"], serde_json::json!([19, 7]));
    assert_eq!(
        read["shapes"]["hand_point_cloud"],
        serde_json::json!([19, 1024, 3])
    );
    assert_eq!(
        read["shapes"]["object_point_cloud"],
        serde_json::json!([19, 1024, 3])
    );
    assert_eq!(read["shapes"]["contact_map"], serde_json::json!([19, 1024]));
    let state = floats(&read["first_column"]["joint_state"]);
    let expected: Vec<f64> = [(0usize, 12usize), (1, 7)]
        .iter()
        .flat_map(|&(e, n)| (0..n).map(move |k| frame(e, k).joint_state_rad[0]))
        .collect();
    assert_eq!(state.len(), expected.len());
    for (got, want) in state.iter().zip(&expected) {
        assert!((got - want).abs() < 1e-6, "joint_state {got} != {want}");
    }
    // The authors' actions: the state two frames on within each episode,
    // never reaching into the next one.
    let action = floats(&read["first_column"]["joint_action"]);
    let expected: Vec<f64> = [(0usize, 12usize), (1, 7)]
        .iter()
        .flat_map(|&(e, n)| (0..n).map(move |k| (e, (k + ACTION_LOOKAHEAD_FRAMES).min(n - 1))))
        .map(|(e, ahead)| frame(e, ahead).joint_state_rad[0])
        .collect();
    assert_eq!(action.len(), expected.len());
    for (k, (got, want)) in action.iter().zip(&expected).enumerate() {
        assert!(
            (got - want).abs() < 1e-6,
            "joint_action[{k}] {got} != {want}"
        );
    }
    let pose_x = floats(&read["first_column"]["object_pose"]);
    assert!((pose_x[3] - (-0.1 + 0.006)).abs() < 1e-6);
    assert!(read["min"]["contact_map"].as_f64().unwrap() >= 0.0);
    assert!(read["max"]["contact_map"].as_f64().unwrap() <= 1.0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_agent_records_its_run_as_one_episode() {
    let server = PointCloudServer::start(&["--mode", "fixed", "--object", &cup_flag()]).await;
    let gateway = ScriptedGateway::start(Arc::new(|observation| {
        let q = &observation.joint_state.as_ref().unwrap().position_rad;
        let mut step: [f32; JOINT_COUNT] = std::array::from_fn(|j| q[j] as f32);
        step[16] += 0.05;
        Reply::Chunk(chunk_for(observation, &[step; 4], 0.05, 0.05))
    }))
    .await;
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.zarr");
    let cup_in_base = Isometry3::translation(-0.15, -0.55, 0.05);
    let agent = RunningAgent::start(
        &test_agent_flags(
            &gateway.url(),
            &[
                "--record",
                path.to_str().unwrap(),
                "--pointcloud",
                &server.endpoint(),
                "--episode-id",
                "run-1",
            ],
        ),
        |cell| cell.with_object("cup", cup_in_base),
    );
    let log = gateway
        .wait_for("8 observations", WAIT, |log| log.observations.len() >= 8)
        .await;
    let report = agent.stop().await;

    let recorded = report.recorded.clone().expect("an episode was recorded");
    assert_eq!(recorded.episodes, 1);
    assert!(recorded.frames >= log.observations.len(), "{recorded:?}");
    assert!(
        log.observations
            .iter()
            .all(|r| r.observation.episode_id == "run-1")
    );
    assert!(
        log.observations
            .iter()
            .all(|r| r.observation.object_poses.len() == 1
                && r.observation.object_poses[0].object_id == "cup"),
        "observations carry the cell's ground-truth pose"
    );

    let dataset = Dataset::open(&path).unwrap();
    assert_eq!(dataset.episode_ids(), ["run-1"]);
    let (shape, state) = dataset.read_f32("joint_state").unwrap();
    assert_eq!(shape, [recorded.frames as u64, 22]);
    // Every observation the gateway saw is a recorded frame, in order.
    let rows: Vec<&[f32]> = state.chunks_exact(JOINT_COUNT).collect();
    let mut next = 0;
    for received in &log.observations {
        let sent: Vec<f32> = received
            .observation
            .joint_state
            .as_ref()
            .unwrap()
            .position_rad
            .iter()
            .map(|&q| q as f32)
            .collect();
        let found = rows[next..].iter().position(|row| *row == sent.as_slice());
        next += found.expect("an observation missing from the recording") + 1;
    }
    // Each action is the measured state two frames on (the last two frames
    // the final state), not what the agent commanded.
    let (action_shape, action) = dataset.read_f32("joint_action").unwrap();
    assert_eq!(action_shape, shape);
    for (k, action_row) in action.chunks_exact(JOINT_COUNT).enumerate() {
        let ahead = (k + ACTION_LOOKAHEAD_FRAMES).min(rows.len() - 1);
        assert_eq!(
            action_row, rows[ahead],
            "joint_action[{k}] != joint_state[{ahead}]"
        );
    }
    let (_, poses) = dataset.read_f32("object_pose").unwrap();
    assert!(
        poses
            .chunks_exact(7)
            .all(|p| (p[0] + 0.15).abs() < 1e-6 && p[3] == 1.0)
    );
    let (cloud_shape, _) = dataset.read_f32("hand_point_cloud").unwrap();
    assert_eq!(cloud_shape, [recorded.frames as u64, 1024, 3]);
    assert_eq!(dataset.hand_sampling_mode(), Some("fixed"));
    drop(dataset);

    if let Some(python) = python() {
        let read = read_with_python(
            &python,
            &path,
            &["joint_state", "joint_action", "contact_map"],
        );
        assert_eq!(floats(&read["episode_ends"]), [recorded.frames as f64]);
    }
}
