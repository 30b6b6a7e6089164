import json

import onnx
import pytest

from cordvip.train.config import JOINT_NAMES
from cordvip.train.export import BundleError, declared_io, export_bundle, load_policy, verify_bundle
from cordvip.train.workspace import Workspace

# Top-level and nested keys of docs/model-bundle.md, schema version 2.
MANIFEST_KEYS = {
    "schema_version", "model_id", "method", "preset", "created_by", "observation", "action",
    "condition_dim", "film_condition_dim", "normalizer", "scheduler", "graphs",
}  # fmt: skip
OBSERVATION_KEYS = {
    "n_obs_steps", "joint_names", "hand_points", "object_points", "scene_points",
    "hand_sampling_mode", "frame_inputs", "frame_feature_dim", "window_inputs",
}  # fmt: skip
SCHEDULER = {
    "kind": "ddim", "num_train_timesteps": 100, "beta_schedule": "squaredcos_cap_v2",
    "beta_start": 0.0001, "beta_end": 0.02, "clip_sample": True, "clip_sample_range": 1.0,
    "set_alpha_to_one": True, "steps_offset": 0, "prediction_type": "sample",
    "num_inference_steps": 10, "eta": 0.0, "ddim_direction": "predicted_epsilon",
}  # fmt: skip


@pytest.fixture(scope="module")
def cordvip_bundle(policy_run, tmp_path_factory):
    out = tmp_path_factory.mktemp("bundle")
    report = export_bundle(policy_run.out_dir / "checkpoint.pt", out)
    return out, report


def test_graphs_reproduce_torch(cordvip_bundle):
    _, report = cordvip_bundle
    assert set(report) == {
        "frame_encoder.frame_features",
        "window_fusion.condition",
        "window_fusion.contact",
        "condition_film.film_condition",
        "denoiser.prediction",
    }
    assert max(report.values()) <= 1e-5


def test_manifest_follows_the_contract(cordvip_bundle):
    out, _ = cordvip_bundle
    manifest = json.loads((out / "manifest.json").read_text())
    assert set(manifest) == MANIFEST_KEYS
    assert manifest["schema_version"] == 2
    assert manifest["method"] == "cordvip"
    assert manifest["model_id"].startswith("cordvip-custom-")
    observation = manifest["observation"]
    assert set(observation) == OBSERVATION_KEYS
    assert observation["joint_names"] == list(JOINT_NAMES)
    assert observation["hand_points"] == observation["object_points"] == 128
    assert observation["scene_points"] == 0
    assert observation["hand_sampling_mode"] == "fps"
    assert observation["frame_inputs"] == [
        {"name": "hand_points", "source": "hand_point_cloud", "shape": [128, 3]},
        {"name": "object_points", "source": "object_point_cloud", "shape": [128, 3]},
    ]
    assert observation["frame_feature_dim"] == 128
    assert manifest["action"] == {"horizon": 12, "action_dim": 22, "n_action_steps": 8,
                                  "execute_from": 3}  # fmt: skip
    assert manifest["condition_dim"] == 4 * (128 + 128)
    assert manifest["scheduler"] == SCHEDULER
    assert set(manifest["normalizer"]) == {
        "hand_point_cloud", "object_point_cloud", "joint_state", "joint_action",
    }  # fmt: skip
    for key, width in (("hand_point_cloud", 3), ("joint_action", 22)):
        assert len(manifest["normalizer"][key]["scale"]) == width
        assert len(manifest["normalizer"][key]["offset"]) == width
    graphs = manifest["graphs"]
    assert graphs["window_fusion"]["outputs"][1] == {
        "name": "contact", "shape": ["batch", 4, 128], "dtype": "float32",
    }  # fmt: skip
    assert graphs["denoiser"]["inputs"][1] == {"name": "timestep", "shape": ["batch"],
                                               "dtype": "int64"}  # fmt: skip
    film = {"name": "film_condition", "shape": ["batch", manifest["film_condition_dim"]],
            "dtype": "float32"}  # fmt: skip
    assert graphs["condition_film"]["outputs"] == [film]
    assert graphs["denoiser"]["inputs"][2] == film
    for spec in graphs.values():
        graph_io = declared_io(onnx.load(str(out / spec["file"])))
        assert graph_io == {"inputs": spec["inputs"], "outputs": spec["outputs"]}


def test_state_baseline_has_no_frame_encoder(dataset_path, tmp_path, tiny_config):
    workspace = Workspace(tiny_config("train", "state_dp", steps=2), dataset_path, tmp_path / "run")
    workspace.run(progress=False)
    export_bundle(tmp_path / "run" / "checkpoint.pt", tmp_path / "bundle")
    manifest = json.loads((tmp_path / "bundle" / "manifest.json").read_text())
    assert set(manifest["graphs"]) == {"window_fusion", "condition_film", "denoiser"}
    assert not (tmp_path / "bundle" / "frame_encoder.onnx").exists()
    observation = manifest["observation"]
    assert (observation["hand_points"], observation["object_points"]) == (0, 0)
    assert observation["frame_feature_dim"] == 7
    assert observation["frame_inputs"] == [
        {"name": "object_pose", "source": "object_pose", "shape": [7]}
    ]
    assert set(manifest["normalizer"]) == {"object_pose", "joint_state", "joint_action"}
    assert [o["name"] for o in manifest["graphs"]["window_fusion"]["outputs"]] == ["condition"]


def test_verification_catches_a_manifest_that_lies(cordvip_bundle, policy_run, tmp_path):
    out, _ = cordvip_bundle
    for path in out.iterdir():
        (tmp_path / path.name).write_bytes(path.read_bytes())
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    manifest["graphs"]["denoiser"]["inputs"][0]["shape"] = ["batch", 16, 22]
    (tmp_path / "manifest.json").write_text(json.dumps(manifest))
    policy, _ = load_policy(policy_run.out_dir / "checkpoint.pt")
    with pytest.raises(BundleError, match="differ from the manifest"):
        verify_bundle(tmp_path, policy)


def test_pretraining_checkpoints_do_not_export(pretrain_run, tmp_path):
    with pytest.raises(ValueError, match="pretraining checkpoint"):
        export_bundle(pretrain_run.out_dir / "checkpoint.pt", tmp_path)
