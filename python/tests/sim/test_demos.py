"""Demonstrations -> training set through the real point-cloud service binary, make-bundle end
to end, and the bundle shipped under assets/bundles/.

The service tests need `target/{release,debug}/cordvip` (`cargo build --release -p cordvip`);
without it they are skipped, unless CORDVIP_REQUIRE_BINARY=1 makes that a failure.
"""

import dataclasses
import json

import numpy as np
import onnxruntime as ort
import pytest
import torch
import zarr

import cordvip.sim  # noqa: F401 - sets the OpenGL back end before mujoco loads
from cordvip.sim.cell import quat_to_rotation
from cordvip.sim.cli import EXIT_USAGE, main
from cordvip.sim.demos import (
    BUILD_COMMAND,
    CARRY_PUSH_OFFSET_M,
    CARRY_PUSH_START_STEPS,
    CARRY_PUSHED_SEED_OFFSET,
    EXTRA_DEMO_SEED_OFFSETS,
    OFFSET_HOLD_AIM_ERROR_M,
    OFFSET_HOLD_SEED_OFFSET,
    PUSH_OFFSET_M,
    PUSH_START_STEPS,
    PUSHED_SEED_OFFSET,
    RECOVERY_AIM_ERROR_M,
    RECOVERY_SEED_OFFSET,
    SIM_SCENE_CROP,
    CloudSettings,
    DemoError,
    PointCloudService,
    arm_push,
    build_dataset,
    find_cordvip_binary,
    first_aim_error,
    interaction_clouds,
    record_demos,
    register_objects,
)
from cordvip.sim.expert import TOY_GRASP, ArmInverseKinematics, run_episode
from cordvip.sim.objects import ASSETS_DIR
from cordvip.sim.tasks import TASKS
from cordvip.train.dataset.zarr_store import KNOWN_KEYS, read_dataset, read_scene_crop
from cordvip.train.export import read_manifest

SETTINGS = CloudSettings(hand_points=256, object_points=512, scene_points=256)
TOY_POINTS = 512 - 200  # the moved object gets what the static bowl's 200 leave
SHIPPED_BUNDLE = ASSETS_DIR / "bundles" / "pickplace-small"
# The LEAP hand's farthest surface point from the palm frame's origin is ~0.17 m (finger tips
# stretched); a cloud made for other joints than the recorded ones would be far off.
HAND_REACH_FROM_PALM_M = 0.2


@pytest.fixture(scope="module")
def demos():
    return record_demos("pickplace", 2, first_seed=0)


@pytest.fixture(scope="module")
def dataset(demos, cordvip_binary, tmp_path_factory):
    path = tmp_path_factory.mktemp("demos") / "data.zarr"
    summary = build_dataset(path, demos, cordvip_binary, SETTINGS)
    return summary, read_dataset(path, sorted(KNOWN_KEYS))


def test_the_dataset_has_the_authors_layout(demos, dataset):
    summary, data = dataset
    steps = [episode.steps for episode in demos.episodes]
    frames = sum(steps)
    np.testing.assert_array_equal(data.episode_ends, np.cumsum(steps))
    assert data.hand_sampling_mode == "fps"
    assert summary.object_points == {"toy": TOY_POINTS, "bowl": 200}
    expected = {
        "hand_point_cloud": (frames, 256, 3),
        "object_point_cloud": (frames, 512, 3),
        "contact_map": (frames, 512),
        "scene_point_cloud": (frames, 256, 3),
        "joint_state": (frames, 22),
        "joint_action": (frames, 22),
        "object_pose": (frames, 7),
    }
    assert {k: v.shape for k, v in data.arrays.items()} == expected
    for key, values in (
        ("joint_state", [e.joint_state for e in demos.episodes]),
        ("joint_action", [e.actions_ahead() for e in demos.episodes]),
        ("object_pose", [e.object_poses["toy"] for e in demos.episodes]),
    ):
        np.testing.assert_allclose(data.arrays[key], np.concatenate(values), atol=1e-6)
    provenance = zarr.open_group(store=str(data.path), mode="r").attrs["cordvip_sim_demos"]
    assert provenance["seeds"] == [0, 1]
    assert provenance["pointcloud_service"]["samples_per_link"] > 0


def test_hand_clouds_follow_the_recorded_joints(dataset):
    _, data = dataset
    ik = ArmInverseKinematics()  # MuJoCo's FK of the same URDF, independent of the service
    hand = data.arrays["hand_point_cloud"]
    for t, joints in enumerate(data.arrays["joint_state"]):
        palm, _ = ik.palm_point(joints.astype(float), np.zeros(3))
        reach = np.linalg.norm(hand[t] - palm, axis=1)
        assert reach.max() < HAND_REACH_FROM_PALM_M, f"frame {t}: a point {reach.max():.3f} m off"
    # The arm moves the hand ~0.3 m during an episode: clouds of other frames would fail above.
    travel = np.linalg.norm(hand.mean(axis=1) - hand[0].mean(axis=0), axis=1)
    assert travel.max() > 0.2


def test_object_clouds_sit_rigidly_at_the_recorded_poses(dataset):
    _, data = dataset
    toy = data.arrays["object_point_cloud"][:, :TOY_POINTS]
    poses = data.arrays["object_pose"]
    in_model = np.stack(
        [
            (toy[t] - poses[t, :3]) @ quat_to_rotation(poses[t, 3:].astype(float))
            for t in range(len(poses))
        ]
    )
    # The same model points in every frame, and centred on the model frame (the surface
    # centroid) up to the sampling.
    np.testing.assert_allclose(in_model, np.broadcast_to(in_model[0], in_model.shape), atol=1e-5)
    assert np.linalg.norm(in_model[0].mean(axis=0)) < 0.005


def test_contact_maps_are_in_range_and_light_up_at_the_grasp(dataset):
    _, data = dataset
    contact = data.arrays["contact_map"]
    assert contact.min() >= 0.0
    assert contact.max() <= 1.0
    starts = np.concatenate([[0], data.episode_ends[:-1]])
    # At home the hand is far above both objects; every episode grasps the toy.
    assert contact[starts].max() < 0.2
    for start, end in zip(starts, data.episode_ends, strict=True):
        assert contact[start:end, :TOY_POINTS].max() > 0.9


def test_scene_clouds_lie_in_the_crop_and_see_the_toy(dataset):
    _, data = dataset
    # The dataset records its box, for the manifest to tell the serving stack.
    assert read_scene_crop(data.path) == {k: list(v) for k, v in SIM_SCENE_CROP.items()}
    scene = data.arrays["scene_point_cloud"]
    assert np.all(scene >= np.array(SIM_SCENE_CROP["min_m"]) - 1e-6)
    assert np.all(scene <= np.array(SIM_SCENE_CROP["max_m"]) + 1e-6)
    toy = data.arrays["object_point_cloud"][0, :TOY_POINTS]
    nearest = np.linalg.norm(scene[0][:, None] - toy[None], axis=2).min(axis=1)
    assert (nearest < 0.01).sum() >= 10


def test_a_long_episode_is_sent_in_chunks_that_give_the_same_clouds(demos, dataset, cordvip_binary):
    _, data = dataset
    episode = demos.episodes[0]
    # Three copies back to back: more frames than one call may carry.
    repeats = 3
    assert repeats * episode.steps > SETTINGS.frames_per_call()
    long = dataclasses.replace(
        episode,
        steps=repeats * episode.steps,
        joint_state=np.tile(episode.joint_state, (repeats, 1)),
        object_poses={k: np.tile(v, (repeats, 1)) for k, v in episode.object_poses.items()},
    )
    with PointCloudService(cordvip_binary) as service:
        register_objects(service.stub, TASKS["pickplace"]())
        hand, objects, contact = interaction_clouds(
            service.stub, long, {"toy": TOY_POINTS, "bowl": 200}, SETTINGS
        )
    first = slice(0, episode.steps)
    for got, key in ((hand, "hand_point_cloud"), (objects, "object_point_cloud"),
                     (contact, "contact_map")):  # fmt: skip
        np.testing.assert_array_equal(
            got, np.concatenate([data.arrays[key][first]] * repeats), err_msg=key
        )


def test_a_refused_request_names_the_problem_and_the_service_stops(demos, cordvip_binary):
    episode = demos.episodes[0]
    joint_state = episode.joint_state.copy()
    joint_state[3, 17] = np.nan
    broken = dataclasses.replace(episode, joint_state=joint_state)
    service = PointCloudService(cordvip_binary)
    with pytest.raises(DemoError, match=r"InteractionCloud.*INVALID_ARGUMENT"), service:
        interaction_clouds(service.stub, broken, {"toy": TOY_POINTS, "bowl": 200}, SETTINGS)
    # SIGTERM on the way out: the service drained and exited cleanly.
    assert service.returncode == 0


def test_a_recovery_demo_starts_at_the_missed_grasp():
    recovery = record_demos("pickplace", 1, first_seed=RECOVERY_SEED_OFFSET, kind="recovery")
    [episode] = recovery.episodes
    aim_error_m = first_aim_error(episode.seed)
    assert aim_error_m[2] == 0.0
    assert RECOVERY_AIM_ERROR_M[0] <= np.linalg.norm(aim_error_m) <= RECOVERY_AIM_ERROR_M[1]
    assert episode.success, episode.measures
    assert episode.missed_grasps_at == [0]
    # Its first frame: the hand closed and lifted above the toy, which still lies on the
    # table; the aimed-off approach before it is not in the demonstration.
    assert episode.joint_state[0][1] > 1.0
    toy_height_m = episode.object_poses["toy"][:, 2]
    assert toy_height_m.max() > toy_height_m[0] + 0.1
    # Seeds whose first grasp held anyway (or that failed) are skipped, not kept.
    assert recovery.seeds == [RECOVERY_SEED_OFFSET + len(recovery.skipped_seeds)]


def test_a_pushed_demo_starts_with_the_arm_pushed_off_the_path():
    pushed = record_demos("pickplace", 1, first_seed=PUSHED_SEED_OFFSET, kind="pushed")
    [episode] = pushed.episodes
    push = arm_push(episode.seed)
    assert push.offset_m[2] == 0.0
    assert PUSH_OFFSET_M[0] <= np.linalg.norm(push.offset_m) <= PUSH_OFFSET_M[1]
    assert PUSH_START_STEPS[0] <= push.start_step <= PUSH_START_STEPS[1]
    assert episode.success, episode.measures
    # Kept from the push's peak on: the expert's own episode of that seed, less its first
    # frames, and with the arm elsewhere at the start.
    nominal = record_demos("pickplace", 1, first_seed=episode.seed).episodes[0]
    assert episode.steps == nominal.steps - push.recovering_from
    start_off_rad = episode.joint_state[0] - nominal.joint_state[push.recovering_from]
    assert np.abs(start_off_rad[16:]).max() > 0.01
    arm_end_rad = episode.joint_state[-1, 16:]
    np.testing.assert_allclose(arm_end_rad, nominal.joint_state[-1, 16:], atol=0.01)
    assert pushed.seeds == [PUSHED_SEED_OFFSET + len(pushed.skipped_seeds)]
    with pytest.raises(DemoError, match="kind 'shoved' is not one of nominal, recovery, pushed"):
        record_demos("pickplace", 1, kind="shoved")


def test_a_carry_pushed_demo_starts_with_the_toy_in_the_hand_pushed_off_the_way():
    pushed = record_demos("pickplace", 1, first_seed=CARRY_PUSHED_SEED_OFFSET, kind="carry-pushed")
    [episode] = pushed.episodes
    push = arm_push(episode.seed, "carry")
    assert push.phase == "carry"
    assert push.offset_m[2] == 0.0
    assert CARRY_PUSH_OFFSET_M[0] <= np.linalg.norm(push.offset_m) <= CARRY_PUSH_OFFSET_M[1]
    assert CARRY_PUSH_START_STEPS[0] <= push.start_step <= CARRY_PUSH_START_STEPS[1]
    assert episode.success, episode.measures
    assert episode.push_recovering_from == 0
    # Kept from the push's peak on: the toy is already lifted, and the hand holds it.
    toy_height_m = episode.object_poses["toy"][:, 2]
    assert toy_height_m[0] > toy_height_m[-1] + 0.05
    assert episode.joint_state[0][1] > 1.0
    # Drawn from a stream of its own: not the pushed demonstration's push of that seed.
    assert not np.allclose(push.offset_m, arm_push(episode.seed).offset_m)
    assert pushed.seeds == [CARRY_PUSHED_SEED_OFFSET + len(pushed.skipped_seeds)]


def test_an_offset_hold_demo_is_the_carry_of_a_toy_a_grasp_aimed_off_holds():
    held = record_demos("pickplace", 1, first_seed=OFFSET_HOLD_SEED_OFFSET, kind="offset-hold")
    [episode] = held.episodes
    aim_error_m = first_aim_error(episode.seed, "offset-hold")
    assert aim_error_m[2] == 0.0
    assert OFFSET_HOLD_AIM_ERROR_M[0] <= np.linalg.norm(aim_error_m) <= OFFSET_HOLD_AIM_ERROR_M[1]
    # The whole episode of that seed with that aim: its first grasp held, and what is kept is
    # the part from the carry on.
    whole = run_episode("pickplace", episode.seed, aim_error_m=aim_error_m)
    assert whole.success
    assert not whole.missed_grasps_at
    assert episode.carry_from == 0
    assert episode.steps == whole.steps - whole.carry_from
    np.testing.assert_array_equal(episode.joint_state, whole.joint_state[whole.carry_from :])
    # It starts with the toy lifted in the closed hand, held otherwise than the expert's own
    # grasp holds it on that seed.
    toy_height_m = episode.object_poses["toy"][:, 2]
    assert toy_height_m[0] > toy_height_m[-1] + 0.05
    assert episode.joint_state[0][1] > 1.0
    nominal = run_episode("pickplace", episode.seed)
    arm_off_rad = episode.joint_state[0, 16:] - nominal.joint_state[nominal.carry_from, 16:]
    assert np.abs(arm_off_rad).max() > 1e-3
    assert held.seeds == [OFFSET_HOLD_SEED_OFFSET + len(held.skipped_seeds)]


def test_demo_kinds_are_refused_where_they_cannot_be_recorded(tmp_path, capsys):
    with pytest.raises(DemoError, match="grasps again after a miss"):
        record_demos("flipcup", 1, kind="recovery")
    with pytest.raises(DemoError, match="flipcup: carry-pushed demonstrations need an expert"):
        record_demos("flipcup", 1, kind="carry-pushed")
    with pytest.raises(DemoError, match="flipcup: offset-hold demonstrations need an expert"):
        record_demos("flipcup", 1, kind="offset-hold")
    run = ["make-bundle", "--demos", "1", "--out", str(tmp_path / "run")]
    for kind in EXTRA_DEMO_SEED_OFFSETS:  # every kind make-bundle records besides the nominal
        flag = f"--{kind}-demos"
        assert main([*run, flag, "1", "--record-via", "edge"]) == EXIT_USAGE
        assert f"{flag} needs --record-via in-process" in capsys.readouterr().err
        assert main([*run, flag, "-2"]) == EXIT_USAGE
        assert f"{flag} must not be negative, got -2" in capsys.readouterr().err
    assert (
        main([*run, "--grasp", str(toy_grasp_file(tmp_path)), "--record-via", "edge"]) == EXIT_USAGE
    )
    assert "--grasp needs --record-via in-process" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def toy_grasp_file(folder):
    """TOY_GRASP written as `--grasp` reads it."""
    path = folder / "toy-grasp.json"
    path.write_text(json.dumps(TOY_GRASP.as_json()))
    return path


def test_another_action_lookahead_is_refused_where_the_agent_records(tmp_path, capsys):
    run = ["make-bundle", "--demos", "1", "--out", str(tmp_path / "run")]
    assert main([*run, "--action-lookahead-frames", "1", "--record-via", "edge"]) == EXIT_USAGE
    assert "--action-lookahead-frames needs --record-via in-process" in capsys.readouterr().err
    assert main([*run, "--action-lookahead-frames", "0"]) == EXIT_USAGE
    assert "--action-lookahead-frames must be at least 1, got 0" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_a_lookahead_or_an_unknown_action_source_is_refused(tmp_path, capsys):
    run = ["make-bundle", "--demos", "1", "--out", str(tmp_path / "run")]
    commanded = ["--action-source", "commanded"]
    assert main([*run, *commanded, "--action-lookahead-frames", "1"]) == EXIT_USAGE
    assert "--action-lookahead-frames needs --action-source measured" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([*run, "--action-source", "planned"])
    assert "--action-source: invalid choice: 'planned'" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_commanded_action_labels_are_the_targets_the_expert_sent(demos, cordvip_binary, tmp_path):
    path = tmp_path / "data.zarr"
    settings = dataclasses.replace(SETTINGS, scene_points=0)
    summary = build_dataset(path, demos, cordvip_binary, settings, action_source="commanded")
    assert summary.to_dict()["action_source"] == "commanded"
    data = read_dataset(path, ["joint_state", "joint_action"])
    np.testing.assert_allclose(
        data.arrays["joint_action"], np.concatenate([e.commanded for e in demos.episodes])
    )
    with pytest.raises(DemoError, match="action source 'planned' is not one of"):
        build_dataset(
            tmp_path / "other.zarr", demos, cordvip_binary, settings, action_source="planned"
        )


def test_a_missing_binary_says_how_to_build_it(tmp_path, monkeypatch):
    with pytest.raises(DemoError, match=BUILD_COMMAND):
        find_cordvip_binary(tmp_path / "cordvip")
    monkeypatch.setenv("CARGO_TARGET_DIR", str(tmp_path))
    with pytest.raises(DemoError, match=BUILD_COMMAND):
        find_cordvip_binary()


def test_make_bundle_goes_from_nothing_to_a_bundle(cordvip_binary, tmp_path, capsys):
    out = tmp_path / "run"
    tiny = ["--points", "256", "--pointnet-dim", "32", "--state-embed-dim", "16",
            "--attention-ff-dim", "64", "--contact-head-hidden", "64",
            "--coordination-head-hidden", "32", "--down-dims", "16,32"]  # fmt: skip
    argv = ["make-bundle", "--task", "pickplace", "--demos", "1", "--recovery-demos", "1",
            "--pushed-demos", "1", "--carry-pushed-demos", "1", "--offset-hold-demos", "1",
            "--action-lookahead-frames", "1",
            "--grasp", str(toy_grasp_file(tmp_path)),
            "--out", str(out), "--steps", "2", "--batch-size", "8", "--train-batch-size", "4",
            "--freeze-frame-encoder", "--cordvip", str(cordvip_binary), "--no-progress",
            *tiny]  # fmt: skip
    assert main(argv) == 0
    assert "== export" in capsys.readouterr().out
    record = json.loads((out / "make-bundle.json").read_text())
    assert record["status"] == "done"
    assert record["command"].startswith("cordvip-sim make-bundle --task pickplace")
    # The grasp the demonstrations were recorded with, by value: the file may not outlive it.
    grasp = record["parameters"]["grasp"]
    assert grasp["point_in_palm_m"] == TOY_GRASP.point_in_palm_m.tolist()
    assert grasp["closed_hand_rad"] == TOY_GRASP.closed_hand_rad.tolist()
    recorded = record["stages"]["record"]
    assert recorded["seeds"] == [0]
    [recovery_seed] = recorded["recovery_seeds"]
    assert recovery_seed >= RECOVERY_SEED_OFFSET
    [pushed_seed] = recorded["pushed_seeds"]
    assert pushed_seed >= PUSHED_SEED_OFFSET
    [carry_pushed_seed] = recorded["carry_pushed_seeds"]
    assert carry_pushed_seed >= CARRY_PUSHED_SEED_OFFSET
    [offset_hold_seed] = recorded["offset_hold_seeds"]
    assert offset_hold_seed >= OFFSET_HOLD_SEED_OFFSET
    assert record["stages"]["dataset"]["seeds"] == [
        0,
        recovery_seed,
        pushed_seed,
        carry_pushed_seed,
        offset_hold_seed,
    ]
    assert record["stages"]["dataset"]["action_lookahead_frames"] == 1
    # Each action is the state one frame on, within each episode (its last frame: its own).
    data = read_dataset(out / "data.zarr", ["joint_state", "joint_action"])
    state, action = data.arrays["joint_state"], data.arrays["joint_action"]
    for start, end in zip([0, *data.episode_ends[:-1]], data.episode_ends, strict=True):
        np.testing.assert_array_equal(action[start : end - 1], state[start + 1 : end])
        np.testing.assert_array_equal(action[end - 1], state[end - 1])
    assert record["stages"]["pretrain"]["steps"] == record["stages"]["train"]["steps"] == 2
    pretrain, train = (record["stages"][s]["config"]["train"] for s in ("pretrain", "train"))
    assert (pretrain["batch_size"], train["batch_size"]) == (8, 4)
    assert train["freeze_frame_encoder"]
    assert not pretrain["freeze_frame_encoder"]
    assert record["serving"]["gateway_flags"] == "--object-points bowl=200"
    manifest = read_manifest(out / "bundle")
    assert manifest["model_id"] == record["stages"]["export"]["model_id"]
    assert manifest["observation"]["hand_points"] == 256
    assert manifest["observation"]["object_points"] == 256
    # The dataset was made at the model's point counts: nothing to cut.
    data = read_dataset(out / "data.zarr", ["hand_point_cloud", "object_point_cloud"])
    assert data.arrays["object_point_cloud"].shape[1:] == (256, 3)

    # A second run into the same folder is refused before any work.
    assert main(argv) == EXIT_USAGE
    assert "not empty" in capsys.readouterr().err


def test_make_bundle_warms_up_a_baseline_encoder_before_freezing_it(cordvip_binary, tmp_path):
    out = tmp_path / "run"
    argv = ["make-bundle", "--task", "pickplace", "--demos", "2", "--method", "dp3",
            "--out", str(out), "--points", "256", "--pointnet-dim", "32", "--down-dims", "16,32",
            "--pretrain-steps", "3", "--train-steps", "2", "--pretrain-batch-size", "8",
            "--train-batch-size", "4", "--freeze-frame-encoder", "--cordvip", str(cordvip_binary),
            "--no-progress"]  # fmt: skip
    assert main(argv) == 0
    record = json.loads((out / "make-bundle.json").read_text())
    assert record["status"] == "done"
    assert "pretrain" not in record["stages"]
    warmup, train = (record["stages"][s] for s in ("warmup", "train"))
    assert (warmup["steps"], train["steps"]) == (3, 2)
    assert (warmup["config"]["train"]["batch_size"], train["config"]["train"]["batch_size"]) == (
        8,
        4,
    )
    assert not warmup["config"]["train"]["freeze_frame_encoder"]
    assert train["config"]["train"]["freeze_frame_encoder"]
    # The policy kept the warm-up's PointNet: the exported weights are the warm-up's.
    warmed = torch.load(out / "warmup" / "encoder.pt", weights_only=True)
    trained = torch.load(out / "train" / "checkpoint.pt", weights_only=True)["ema"]["model"]
    scene = {k: v for k, v in warmed["obs_encoder_state_dict"].items() if "scene_encoder" in k}
    assert scene
    for key, value in scene.items():
        torch.testing.assert_close(trained[f"obs_encoder.{key}"], value, rtol=0, atol=0)
    manifest = read_manifest(out / "bundle")
    assert manifest["model_id"].startswith("dp3-")
    # Served clouds must come from the box the training clouds were cropped to.
    assert manifest["observation"]["scene_crop"] == {k: list(v) for k, v in SIM_SCENE_CROP.items()}


def test_make_bundle_refuses_a_point_split_that_leaves_nothing(tmp_path, capsys):
    argv = ["make-bundle", "--demos", "1", "--out", str(tmp_path / "run"), "--points", "128"]
    assert main(argv) == EXIT_USAGE
    assert "cannot give the static bowl 200" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_the_shipped_bundle_loads_and_runs():
    manifest = read_manifest(SHIPPED_BUNDLE)
    record = json.loads((SHIPPED_BUNDLE / "make-bundle.json").read_text())
    assert record["status"] == "done"
    assert record["stages"]["export"]["model_id"] == manifest["model_id"]
    assert manifest["observation"]["hand_sampling_mode"] == "fps"
    total_bytes = sum(path.stat().st_size for path in SHIPPED_BUNDLE.iterdir())
    assert total_bytes < 10_000_000
    for name, graph in manifest["graphs"].items():
        session = ort.InferenceSession(
            str(SHIPPED_BUNDLE / graph["file"]), providers=["CPUExecutionProvider"]
        )
        declared = [(i.name, i.shape) for i in session.get_inputs()]
        assert declared == [(t["name"], t["shape"]) for t in graph["inputs"]], name
        batch = 2
        inputs = {
            t["name"]: np.zeros([batch, *t["shape"][1:]], dtype=t["dtype"]) for t in graph["inputs"]
        }
        outputs = session.run(None, inputs)
        for spec, value in zip(graph["outputs"], outputs, strict=True):
            assert list(value.shape) == [batch, *spec["shape"][1:]], (name, spec["name"])
            assert np.all(np.isfinite(value)), (name, spec["name"])
