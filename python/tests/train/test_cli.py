import json

import numpy as np

from cordvip.train.cli import EXIT_USAGE, main
from cordvip.train.dataset.synthetic import make_synthetic_arrays
from cordvip.train.dataset.zarr_store import write_dataset

TINY = [
    "--points", "64", "--pointnet-dim", "32", "--down-dims", "16,32,64",
    "--steps", "3", "--batch-size", "8", "--warmup-steps", "1", "--no-progress",
]  # fmt: skip


def test_train_export_reference_from_the_command_line(tmp_path, capsys):
    data = tmp_path / "d.zarr"
    assert main(["synthetic-data", "--out", str(data), "--episodes", "2", "--frames", "20",
                 "--points", "64"]) == 0  # fmt: skip
    run = tmp_path / "run"
    args = ["train", "--data", str(data), "--out", str(run), "--method", "dp3", *TINY]
    assert main(args) == 0
    assert main(["train", "--data", str(data), "--out", str(run), "--resume", "--no-progress"]) == 0
    bundle = tmp_path / "bundle"
    assert main(["export", "--checkpoint", str(run / "checkpoint.pt"), "--out", str(bundle)]) == 0
    manifest = json.loads((bundle / "manifest.json").read_text())
    assert manifest["preset"] == "custom"
    assert manifest["observation"]["scene_points"] == 64
    ref = tmp_path / "ref.json"
    assert main(["reference", "--checkpoint", str(run / "checkpoint.pt"), "--bundle",
                 str(bundle), "--out", str(ref)]) == 0  # fmt: skip
    assert "executed_actions" in json.loads(ref.read_text())
    assert "onnxruntime vs torch" in capsys.readouterr().out


def test_missing_key_exits_with_usage_error_naming_it(tmp_path, capsys):
    arrays, ends = make_synthetic_arrays(n_episodes=2, frames_per_episode=20, points=16)
    del arrays["object_point_cloud"]
    write_dataset(tmp_path / "d.zarr", arrays, ends)
    code = main(["train", "--data", str(tmp_path / "d.zarr"), "--out", str(tmp_path / "r"),
                 "--method", "cordvip_no_pretrain", *TINY])  # fmt: skip
    assert code == EXIT_USAGE
    assert "missing key data/object_point_cloud" in capsys.readouterr().err


def test_conflicting_hand_sampling_mode_is_refused(tmp_path, capsys):
    arrays, ends = make_synthetic_arrays(n_episodes=2, frames_per_episode=20, points=16)
    write_dataset(tmp_path / "d.zarr", arrays, ends, hand_sampling_mode="fixed")
    code = main(["train", "--data", str(tmp_path / "d.zarr"), "--out", str(tmp_path / "r"),
                 "--hand-sampling-mode", "fps", *TINY])  # fmt: skip
    assert code == EXIT_USAGE
    assert "records hand clouds made by fixed" in capsys.readouterr().err
    assert np.isfinite(arrays["joint_state"]).all()
