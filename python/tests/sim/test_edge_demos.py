"""Expert demonstrations recorded through the real `cordvip edge` binary and the scripted
expert's gateway (`cordvip-sim make-bundle --record-via edge`), read back by the training
package.

Needs target/{release,debug}/cordvip whose `cordvip edge` has --record-successes-only; without
it the recording tests are skipped unless CORDVIP_REQUIRE_BINARY=1 makes that a failure.
"""

import subprocess
from pathlib import Path

import numpy as np
import pytest
import zarr

import cordvip.sim  # noqa: F401 - sets the OpenGL back end before mujoco loads
from cordvip.sim.demos import CloudSettings, DemoError
from cordvip.sim.edge_demos import record_dataset_via_edge
from cordvip.sim.expert import TOY_GRASP, ArmInverseKinematics, run_episode
from cordvip.sim.expert_gateway import start_expert_gateway
from cordvip.sim.server import start_server
from cordvip.train.config import JOINT_DIM
from cordvip.train.dataset.synthetic import ACTION_LOOKAHEAD_FRAMES
from cordvip.train.dataset.zarr_store import KNOWN_KEYS, read_dataset

SETTINGS = CloudSettings(hand_points=256, object_points=512)
TOY_POINTS = 512 - 200  # the moved object gets what the static bowl's 200 leave
SEEDS = [0, 1]
# The expert drives the cell through the agent's real-time loop, where a loaded machine can
# make late steps and a missed grasp; the recorder then skips that seed and takes the next,
# which is what it is for. One such miss is tolerated.
SKIPPED_AT_MOST = 1
# The agent ends an episode at the cell's first success, seen 10-12 frames before the in-process
# recorder ends it (the script's end plus its settling steps); an episode that runs to the
# expert's StopCommand has the frames before the session was accepted and the stop's own.
FEWER_FRAMES_AT_MOST = 20
MORE_FRAMES_AT_MOST = 5
# A debug build starting, three control steps and the verdict.
EDGE_RUN_TIMEOUT_S = 120


@pytest.fixture(scope="module")
def recorded(edge_binary_with, tmp_path_factory):
    """Two PickPlace demonstrations through the agent."""
    binary = edge_binary_with("--record-successes-only")
    out = tmp_path_factory.mktemp("edge-demos")
    summary = record_dataset_via_edge(
        out / "data.zarr", "pickplace", len(SEEDS), SEEDS[0], binary, out / "logs", SETTINGS
    )
    data = read_dataset(out / "data.zarr", sorted(KNOWN_KEYS - {"scene_point_cloud"}))
    return summary, data, out / "data.zarr"


def test_two_successful_demos_are_recorded_in_the_authors_layout(recorded):
    summary, data, path = recorded
    assert len(summary.seeds) == len(SEEDS)
    assert len(summary.skipped_seeds) <= SKIPPED_AT_MOST
    tried = len(summary.seeds) + len(summary.skipped_seeds)
    assert sorted(summary.seeds + summary.skipped_seeds) == list(range(SEEDS[0], SEEDS[0] + tried))
    assert summary.recorded_via == "edge"
    assert summary.object_points == {"toy": TOY_POINTS, "bowl": 200}
    assert data.n_episodes == len(SEEDS)
    assert summary.episode_steps == np.diff(np.concatenate([[0], data.episode_ends])).tolist()
    assert data.hand_sampling_mode == "fps"
    frames = data.n_frames
    expected = {
        "hand_point_cloud": (frames, 256, 3),
        "object_point_cloud": (frames, 512, 3),
        "contact_map": (frames, 512),
        "joint_state": (frames, JOINT_DIM),
        "joint_action": (frames, JOINT_DIM),
        "object_pose": (frames, 7),
    }
    assert {key: data.arrays[key].shape for key in expected} == expected
    for key, values in data.arrays.items():
        assert np.all(np.isfinite(values)), key
    contact = data.arrays["contact_map"]
    assert contact.min() >= 0.0
    assert contact.max() <= 1.0
    # The hand touches the toy (the first 312 object points) while it carries it.
    assert contact[:, :TOY_POINTS].max() > 0.5
    attributes = zarr.open_group(store=str(path), mode="r").attrs["cordvip_sim_demos"]
    assert attributes["seeds"] == summary.seeds


def test_episodes_match_the_in_process_expert_on_the_same_seeds(recorded):
    summary, data, _ = recorded
    ik = ArmInverseKinematics()
    for seed, (start, end) in zip(summary.seeds, data.episode_bounds(), strict=True):
        reference = run_episode("pickplace", seed, ik)
        assert reference.success
        frames = end - start
        assert (
            reference.steps - FEWER_FRAMES_AT_MOST
            <= frames
            <= reference.steps + MORE_FRAMES_AT_MOST
        )
        # Same seed, same placement: the toy lies where the in-process episode had it.
        toy_m = data.arrays["object_pose"][start, :3]
        np.testing.assert_allclose(toy_m, reference.object_poses["toy"][0, :3], atol=5e-3)


def test_actions_are_the_state_two_frames_on_as_the_in_process_recorder_writes_them(recorded):
    _, data, _ = recorded
    state, action = data.arrays["joint_state"], data.arrays["joint_action"]
    for start, end in data.episode_bounds():
        frames = end - start
        # The authors' rule, which `Episode.actions_ahead` applies by default, within the
        # episode: the last frames, with none ACTION_LOOKAHEAD_FRAMES on, take its final state.
        ahead = np.minimum(np.arange(frames) + ACTION_LOOKAHEAD_FRAMES, frames - 1)
        np.testing.assert_array_equal(action[start:end], state[start:end][ahead])
        # The robot moves, so the look-ahead is not the state it was recorded with.
        assert not np.array_equal(action[start:end], state[start:end])


def test_commanded_actions_are_the_targets_the_agent_sent(edge_binary_with, tmp_path):
    binary = edge_binary_with("--record-actions")
    summary = record_dataset_via_edge(
        tmp_path / "data.zarr", "pickplace", 1, 0, binary, tmp_path / "logs", SETTINGS,
        action_source="commanded",
    )  # fmt: skip
    assert summary.to_dict()["action_source"] == "commanded"
    data = read_dataset(tmp_path / "data.zarr", ["joint_state", "joint_action"])
    state, action = data.arrays["joint_state"], data.arrays["joint_action"]
    hand = slice(0, JOINT_DIM - 6)
    # While the hand holds the toy the expert asks its fingers for the grasp's closed shape,
    # past where the toy stops them, which no measured state reaches.
    closed = np.all(np.abs(action[:, hand] - TOY_GRASP.closed_hand_rad) < 1e-5, axis=1)
    assert closed.any()
    assert not np.any(np.all(np.abs(state[:, hand] - TOY_GRASP.closed_hand_rad) < 1e-5, axis=1))
    assert np.max(action[:, hand] - state[:, hand]) > 0.5


def test_scene_clouds_and_an_existing_dataset_are_refused_before_anything_starts(tmp_path):
    absent = tmp_path / "no-cordvip"
    with pytest.raises(DemoError, match="--record-via in-process"):
        record_dataset_via_edge(
            tmp_path / "a.zarr",
            "pickplace",
            1,
            0,
            absent,
            tmp_path,
            CloudSettings(scene_points=256),
        )
    (tmp_path / "b.zarr").mkdir()
    with pytest.raises(DemoError, match="append"):
        record_dataset_via_edge(tmp_path / "b.zarr", "pickplace", 1, 0, absent, tmp_path, SETTINGS)


def committed_episode_ids(path: Path) -> list[str]:
    """The episodes the agent committed; its first commit creates the group."""
    try:
        root = zarr.open_group(store=str(path), mode="r")
    except (FileNotFoundError, zarr.errors.GroupNotFoundError):
        return []
    return root.attrs["cordvip_recording"]["episode_ids"]


def test_the_agent_commits_failed_episodes_only_without_record_successes_only(
    edge_binary_with, tmp_path
):
    binary = edge_binary_with("--record-successes-only")
    data = tmp_path / "data.zarr"
    cell = start_server("127.0.0.1:0")
    expert = start_expert_gateway(cell.loop, "127.0.0.1:0")
    try:
        for successes_only, committed in ((True, 0), (False, 1)):
            # Three control steps are far too few to put the toy in the bowl.
            command = [binary, "edge", "--drivers", "sim", "--sim", f"http://127.0.0.1:{cell.port}",
                       "--sim-task", "pickplace", "--episodes", "1", "--max-steps", "3",
                       "--gateway", f"http://127.0.0.1:{expert.port}", "--record", data,
                       *(["--record-successes-only"] if successes_only else [])]  # fmt: skip
            run = subprocess.run(
                command, capture_output=True, text=True, timeout=EDGE_RUN_TIMEOUT_S, check=False
            )
            assert run.returncode == 0, run.stderr
            assert "0 of 1 episodes succeeded" in run.stdout
            assert len(committed_episode_ids(data)) == committed, run.stderr
    finally:
        expert.stop()
        cell.stop()
