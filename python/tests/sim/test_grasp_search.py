"""The grasp search: trials, candidates within the hand's limits, a tiny search run, and the
grasp file it hands to the expert and the demonstrations."""

import json

import numpy as np
import pytest

import cordvip.sim  # noqa: F401 - sets the OpenGL back end before mujoco loads
from cordvip.sim.cell import ROBOT_URDF, read_joint_limits
from cordvip.sim.cli import main
from cordvip.sim.demos import DemoError, record_demos
from cordvip.sim.expert import OPEN_HAND, TOY_GRASP, Grasp, run_episode
from cordvip.sim.grasp_search import (
    AIM_ERRORS_M,
    FINGER_JOINTS,
    SearchOptions,
    perturb,
    read_grasp,
    search,
    trial_plan,
)


def test_trials_pair_consecutive_seeds_with_every_aim_error_in_turn():
    plan = trial_plan(300, len(AIM_ERRORS_M) + 2)
    assert [seed for seed, _ in plan] == list(range(300, 300 + len(AIM_ERRORS_M) + 2))
    assert [aim for _, aim in plan[: len(AIM_ERRORS_M)]] == list(AIM_ERRORS_M)
    assert plan[len(AIM_ERRORS_M)][1] == AIM_ERRORS_M[0]


def test_a_candidate_stays_near_its_grasp_within_the_hand_limits():
    limits = read_joint_limits(ROBOT_URDF.read_text())
    rng = np.random.default_rng(3)
    for _ in range(20):
        candidate = perturb(TOY_GRASP, rng, limits)
        hand = candidate.closed_hand_rad
        assert np.all(hand >= limits.lower_rad[:16])
        assert np.all(hand <= limits.upper_rad[:16])
        assert np.abs(candidate.point_in_palm_m - TOY_GRASP.point_in_palm_m).max() <= 0.01
        # The three fingers keep one curl: the synergy is what the search moves.
        for joints in FINGER_JOINTS:
            assert np.ptp(hand[list(joints)]) == 0
    assert not np.allclose(
        perturb(TOY_GRASP, rng, limits).point_in_palm_m, TOY_GRASP.point_in_palm_m
    )


def test_the_expert_closes_the_hand_it_is_given():
    # A "grasp" that leaves the hand open cannot lift the toy, where the expert's own does.
    open_grasp = Grasp(TOY_GRASP.point_in_palm_m, OPEN_HAND)
    assert run_episode("pickplace", 1, grasp_attempts=1).success
    assert not run_episode("pickplace", 1, grasp_attempts=1, grasp=open_grasp).success


def test_a_tiny_search_scores_the_start_and_its_candidates_on_the_same_trials():
    options = SearchOptions(
        rounds=1, candidates_per_round=1, trials=2, finalists=1, final_trials=1, workers=2
    )
    lines: list[str] = []
    ranked, finalists = search(options, report=lines.append)
    assert [s.round for s in sorted(ranked, key=lambda s: s.round)] == [0, 1]
    assert all(s.trials == 2 and 0 <= s.successes <= 2 for s in ranked)
    assert ranked[0].successes == max(s.successes for s in ranked)
    # The starting grasp is always among the finalists, to compare against on new seeds.
    assert any(s.round == 0 for s in finalists)
    assert all(s.trials == 1 for s in finalists)
    assert lines[0].startswith("round 0: the starting grasp holds")


def test_the_command_writes_every_score(tmp_path, capsys):
    out = tmp_path / "search.json"
    flags = ["--rounds", "1", "--candidates-per-round", "1", "--trials", "1"]
    flags += ["--finalists", "1", "--final-trials", "1", "--workers", "1", "--out", str(out)]
    assert main(["grasp-search", *flags]) == 0
    document = json.loads(out.read_text())
    assert len(document["candidates"]) == 2
    assert document["options"]["trials"] == 1
    assert {"point_in_palm_m", "closed_hand_rad", "successes"} <= set(document["finalists"][0])
    assert "best: point_in_palm_m=" in capsys.readouterr().out
    # The file hands its best grasp on, as written (rounded).
    best = read_grasp(out)
    assert np.allclose(best.point_in_palm_m, document["finalists"][0]["point_in_palm_m"])
    assert np.allclose(best.closed_hand_rad, document["finalists"][0]["closed_hand_rad"])


def write_grasp(path, grasp: Grasp):
    path.write_text(json.dumps(grasp.as_json()))
    return path


def test_the_expert_and_the_demonstrations_grasp_with_the_grasp_file(tmp_path, capsys):
    open_grasp = write_grasp(tmp_path / "open.json", Grasp(TOY_GRASP.point_in_palm_m, OPEN_HAND))
    toy_grasp = write_grasp(tmp_path / "toy.json", TOY_GRASP)
    flags = ["expert", "--task", "pickplace", "--seeds", "1", "--first-seed", "1"]
    flags += ["--grasp-attempts", "1", "--grasp"]
    assert main([*flags, str(toy_grasp)]) == 0
    assert "pickplace: 1/1" in capsys.readouterr().out
    assert main([*flags, str(open_grasp)]) == 0
    assert "pickplace: 0/1" in capsys.readouterr().out
    with pytest.raises(DemoError, match="only 0 of 1 demos succeeded"):
        record_demos("pickplace", 1, 1, max_seeds=1, grasp=read_grasp(open_grasp))


@pytest.mark.parametrize(
    ("document", "message"),
    [
        ({"closed_hand_rad": [0.0] * 16}, "`point_in_palm_m` is missing"),
        ({"point_in_palm_m": [0.0] * 3, "closed_hand_rad": [0.0] * 15}, "must be 16 finite"),
        ({"point_in_palm_m": [0.0, 0.0, "x"], "closed_hand_rad": [0.0] * 16}, "not a list of"),
        ({"point_in_palm_m": [0.5, 0.0, 0.0], "closed_hand_rad": [0.0] * 16}, "from the palm"),
        ({"point_in_palm_m": [0.0] * 3, "closed_hand_rad": [9.0] * 16}, r"`closed_hand_rad\[0\]`"),
        ({"finalists": []}, "`finalists` is empty"),
        ([1, 2], "expected an object"),
    ],
)
def test_a_bad_grasp_file_is_refused_naming_the_field(tmp_path, capsys, document, message):
    path = tmp_path / "grasp.json"
    path.write_text(json.dumps(document))
    with pytest.raises(ValueError, match=message):
        read_grasp(path)
    with pytest.raises(SystemExit) as exit_info:
        main(["expert", "--grasp", str(path)])
    assert exit_info.value.code == 2
    assert "argument --grasp" in capsys.readouterr().err


def test_a_grasp_file_that_is_not_json_is_refused(tmp_path):
    path = tmp_path / "grasp.json"
    path.write_text("{")
    with pytest.raises(ValueError, match="not a readable JSON file"):
        read_grasp(path)
