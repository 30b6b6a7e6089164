"""Scripted experts: IK, a few seeded episodes per task, and the recorded demonstration."""

from pathlib import Path

import numpy as np
import pytest

import cordvip.sim  # noqa: F401 - sets the OpenGL back end before mujoco loads
from cordvip.sim.cell import ROBOT_URDF, read_joint_limits
from cordvip.sim.expert import (
    APPROACH_SPEED_M_PER_S,
    HELD_RISE_M,
    TOY_GRASP,
    ArmInverseKinematics,
    ArmPush,
    Waypoint,
    palm_down,
    replay_targets,
    run_episode,
)
from cordvip.sim.tasks import CONTROL_PERIOD_S, HOME_JOINTS, TASKS
from cordvip.train.dataset.synthetic import ACTION_LOOKAHEAD_FRAMES
from cordvip.train.dataset.zarr_store import read_dataset, write_dataset


@pytest.fixture(scope="module")
def ik():
    return ArmInverseKinematics()


def test_ik_reaches_a_pose_it_was_asked_for(ik):
    rotation = palm_down(np.array([np.cos(0.3), np.sin(0.3), 0.0]))
    target = Waypoint(np.array([0.02, -0.6, 0.12]), rotation, np.zeros(16))
    solution = ik.solve(HOME_JOINTS, target, TOY_GRASP.point_in_palm_m)
    point, reached = ik.palm_point(solution, TOY_GRASP.point_in_palm_m)
    np.testing.assert_allclose(point, target.grasp_point_m, atol=1e-4)
    np.testing.assert_allclose(reached, rotation, atol=1e-3)
    np.testing.assert_array_equal(solution[:16], 0.0)


# Two seeds per task keep this cheap; `cordvip-sim expert --seeds 40` measures the rate.
@pytest.mark.parametrize(
    ("task", "seed"), [("pickplace", 0), ("pickplace", 7), ("flipcup", 0), ("flipcup", 7)]
)
def test_expert_succeeds(task, seed, ik):
    episode = run_episode(task, seed, ik)
    assert episode.success, episode.measures
    assert episode.steps < TASKS[task].max_steps


def test_commanded_targets_replayed_flip_the_cup_where_the_measured_labels_drop_it(ik):
    # A closed hand measures where the cup stops its fingers: those joints, sent back as
    # targets, do not squeeze it, and it slips out. The commanded targets replay the expert.
    episode = run_episode("flipcup", 0, ik)
    assert episode.success, episode.measures
    assert replay_targets("flipcup", 0, episode.action_labels("commanded")).success
    dropped = replay_targets("flipcup", 0, episode.action_labels("measured"))
    assert not dropped.success
    assert dropped.measures["cup_tilt_deg"] > 45.0
    with pytest.raises(ValueError, match="'planned' is not one of measured, commanded"):
        episode.action_labels("planned")


@pytest.fixture(scope="module")
def demo(ik):
    return run_episode("pickplace", 1, ik)


def test_demo_arrays_follow_the_contract(demo):
    limits = read_joint_limits(ROBOT_URDF.read_text())
    steps = demo.steps
    assert demo.joint_state.shape == demo.commanded.shape == (steps, 22)
    assert np.all(demo.commanded >= limits.lower_rad)
    assert np.all(demo.commanded <= limits.upper_rad)
    np.testing.assert_allclose(demo.joint_state[0], HOME_JOINTS, atol=2e-3)
    assert set(demo.object_poses) == {"toy", "bowl"}
    assert demo.object_poses["toy"].shape == (steps, 7)
    np.testing.assert_allclose(np.linalg.norm(demo.object_poses["toy"][:, 3:], axis=1), 1.0)
    # The authors' action: the state ACTION_LOOKAHEAD_FRAMES steps ahead, the last frames
    # repeating the final state.
    action = demo.actions_ahead()
    np.testing.assert_array_equal(
        action[:-ACTION_LOOKAHEAD_FRAMES], demo.joint_state[ACTION_LOOKAHEAD_FRAMES:]
    )
    np.testing.assert_array_equal(action[-1], demo.joint_state[-1])
    np.testing.assert_array_equal(demo.actions_ahead(1)[:-1], demo.joint_state[1:])
    # The hand closes on the toy: the index MCP moves from open toward the grasp.
    assert demo.joint_state[:, 1].max() > 1.0


def test_demo_goes_through_the_training_layout(demo, tmp_path: Path):
    path = tmp_path / "demo.zarr"
    data = {
        "joint_state": demo.joint_state,
        "joint_action": demo.actions_ahead(),
        "object_pose": demo.object_poses["toy"],
    }
    write_dataset(path, data, [demo.steps])
    read = read_dataset(path, data.keys())
    assert read.n_episodes == 1
    for key, values in data.items():
        np.testing.assert_allclose(read.arrays[key], values, rtol=1e-6, atol=1e-6)


# 4 cm along the finger row is more than the grasp can take: the hand closes beside the toy.
AIM_ERROR_M = np.array([0.04, 0.0, 0.0])


def test_an_aim_error_is_shown_to_the_expert_and_not_recorded(demo, ik):
    # With one attempt allowed, the expert gives up after the miss.
    missed = run_episode("pickplace", 1, ik, aim_error_m=AIM_ERROR_M, grasp_attempts=1)
    assert not missed.success, missed.measures
    assert len(missed.missed_grasps_at) == 1
    np.testing.assert_allclose(
        missed.object_poses["toy"][0], demo.object_poses["toy"][0], rtol=0, atol=1e-9
    )
    # The hand went where it was shown the toy, not where the toy is.
    assert not np.allclose(missed.commanded[20], demo.commanded[20], atol=1e-3)


@pytest.fixture(scope="module")
def recovered(ik):
    return run_episode("pickplace", 1, ik, aim_error_m=AIM_ERROR_M)


def test_after_a_missed_grasp_the_expert_grasps_again_at_the_true_pose(demo, recovered):
    assert demo.missed_grasps_at == []
    assert recovered.success, recovered.measures
    [missed_at] = recovered.missed_grasps_at
    # Found at the top of the lift: the hand closed and raised, the toy still where it lay.
    state = recovered.joint_state[missed_at]
    assert state[1] > 1.0
    toy_height_m = recovered.object_poses["toy"][:, 2]
    assert abs(toy_height_m[missed_at] - toy_height_m[0]) < 0.01
    # The second grasp lifts it; the retry made the episode longer than the clean one.
    assert toy_height_m[missed_at:].max() > toy_height_m[0] + 0.1
    assert recovered.steps > demo.steps + 20


def test_an_episode_cut_at_the_miss_starts_there(recovered):
    [missed_at] = recovered.missed_grasps_at
    cut = recovered.since(missed_at)
    assert cut.steps == recovered.steps - missed_at
    np.testing.assert_array_equal(cut.joint_state, recovered.joint_state[missed_at:])
    np.testing.assert_array_equal(cut.commanded, recovered.commanded[missed_at:])
    toy_poses = recovered.object_poses["toy"]
    np.testing.assert_array_equal(cut.object_poses["toy"], toy_poses[missed_at:])
    # The authors' action is taken within the cut episode, as if it had been recorded alone.
    np.testing.assert_array_equal(cut.actions_ahead(), recovered.actions_ahead()[missed_at:])
    assert cut.missed_grasps_at == [0]
    with pytest.raises(ValueError, match="outside the episode"):
        recovered.since(recovered.steps)


def test_a_push_ramps_up_then_goes_back_at_the_approach_speed():
    push = ArmPush(start_step=2, offset_m=np.array([0.0, 0.04, 0.0]), ramp_steps=2)
    assert push.recovering_from == 4
    offsets_m = np.array([push.offset_at(step)[1] for step in range(10)])
    back_m_per_step = APPROACH_SPEED_M_PER_S * CONTROL_PERIOD_S
    np.testing.assert_allclose(
        offsets_m,
        [0.0, 0.0, 0.02, 0.04, 0.04 - back_m_per_step, 0.04 - 2 * back_m_per_step, 0, 0, 0, 0],
        atol=1e-12,
    )
    np.testing.assert_array_equal(ArmPush(0, np.zeros(3)).offset_at(5), 0.0)


def test_a_push_is_undone_at_its_first_step_back_on_the_path():
    push = ArmPush(start_step=2, offset_m=np.array([0.0, 0.04, 0.0]), ramp_steps=2)
    # 4 cm back at 1.6 cm a step: two steps still off, the third on the path.
    assert push.undone_at == push.recovering_from + 2
    assert push.offset_at(push.undone_at - 1)[1] > 0.0
    np.testing.assert_array_equal(push.offset_at(push.undone_at), 0.0)
    assert ArmPush(0, np.zeros(3)).undone_at == ArmPush(0, np.zeros(3)).recovering_from
    with pytest.raises(ValueError, match="push phase 'lift' is not one of approach, carry"):
        ArmPush(0, np.zeros(3), phase="lift")


# Toward the robot: away from the toy's side, so the pushed hand does not sweep it.
PUSH = ArmPush(start_step=3, offset_m=np.array([0.0, 0.04, 0.0]))
PUSH_COMPARED_FRAMES = 12


def test_a_pushed_arm_is_brought_back_to_the_path_and_grasps(demo, ik):
    pushed = run_episode("pickplace", 1, ik, push=PUSH)
    assert pushed.success, pushed.measures

    def grasp_points_m(joints: np.ndarray) -> np.ndarray:
        return np.array([ik.palm_point(q, TOY_GRASP.point_in_palm_m)[0] for q in joints])

    # The script's waypoints do not depend on the arm: step by step the two episodes aim alike
    # until the hand reaches the toy.
    frames = PUSH_COMPARED_FRAMES
    commanded_off_m = grasp_points_m(pushed.commanded[:frames]) - grasp_points_m(
        demo.commanded[:frames]
    )
    # Until the push the targets are the expert's own; at its peak they are the whole push off.
    np.testing.assert_allclose(commanded_off_m[: PUSH.start_step], 0.0, atol=1e-4)
    np.testing.assert_allclose(commanded_off_m[PUSH.recovering_from - 1], PUSH.offset_m, atol=1e-3)
    # The arm followed: the first frame of the way back observes the hand pushed off.
    measured_off_m = grasp_points_m(pushed.joint_state[:frames]) - grasp_points_m(
        demo.joint_state[:frames]
    )
    assert measured_off_m[PUSH.recovering_from, 1] > 0.75 * PUSH.offset_m[1]
    # Three steps at the approach speed take 4 cm back: the path is the expert's again.
    back = PUSH.recovering_from + 3
    np.testing.assert_allclose(commanded_off_m[back:], 0.0, atol=1e-3)


# Toward the robot, off the straight line from the toy to the bowl (base -x), and late enough
# in seed 1's carry of 9 steps that the hand reaches the bowl before the push is undone.
CARRY_PUSH = ArmPush(start_step=5, offset_m=np.array([0.0, 0.06, 0.0]), phase="carry")


def test_a_hand_pushed_while_carrying_is_back_over_the_bowl_before_it_lets_go(demo, ik):
    pushed = run_episode("pickplace", 1, ik, push=CARRY_PUSH)
    assert pushed.success, pushed.measures
    assert demo.push_recovering_from is None
    carry_from = pushed.push_recovering_from - CARRY_PUSH.recovering_from
    # The push's phase began where the hand set off for the bowl, as it does unpushed.
    assert pushed.carry_from == demo.carry_from == carry_from
    # Until the carry the episode is the expert's own: the grasp, the lift.
    np.testing.assert_allclose(pushed.commanded[:carry_from], demo.commanded[:carry_from])
    assert pushed.object_poses["toy"][carry_from, 2] > demo.object_poses["toy"][0, 2] + HELD_RISE_M

    def grasp_points_m(joints: np.ndarray) -> np.ndarray:
        return np.array([ik.palm_point(q, TOY_GRASP.point_in_palm_m)[0] for q in joints])

    peak = carry_from + CARRY_PUSH.recovering_from - 1
    commanded_off_m = (
        grasp_points_m(pushed.commanded[peak : peak + 1])[0]
        - grasp_points_m(demo.commanded[peak : peak + 1])[0]
    )
    np.testing.assert_allclose(commanded_off_m, CARRY_PUSH.offset_m, atol=1e-3)

    def opens_at(episode) -> int:
        # The first finger's MCP target falls from the closed grasp as the hand lets go.
        closed = TOY_GRASP.closed_hand_rad[1]
        closed_from = int(np.argmax(np.isclose(episode.commanded[:, 1], closed)))
        return closed_from + int(np.argmax(episode.commanded[closed_from:, 1] < closed - 1e-6))

    # The expert waits over the bowl until the push is undone, two steps on the path, then
    # opens the hand.
    assert opens_at(pushed) >= carry_from + CARRY_PUSH.undone_at + 2
    assert opens_at(pushed) > opens_at(demo)
    over_bowl_m = grasp_points_m(demo.commanded[opens_at(demo) - 1 : opens_at(demo)])
    np.testing.assert_allclose(
        grasp_points_m(pushed.commanded[opens_at(pushed) - 2 : opens_at(pushed)]),
        over_bowl_m.repeat(2, axis=0),
        atol=1e-3,
    )
    # Cut at the way back, the episode says where it starts.
    assert pushed.since(carry_from).push_recovering_from == CARRY_PUSH.recovering_from
    assert pushed.since(carry_from).carry_from == 0
    cut = pushed.since(pushed.steps - 1)
    assert cut.push_recovering_from is None
    assert cut.carry_from is None


def test_only_pickplace_pushes_the_hand_while_carrying(ik):
    with pytest.raises(ValueError, match="flipcup: a push during the carry needs PickPlace"):
        run_episode("flipcup", 0, ik, push=CARRY_PUSH)
