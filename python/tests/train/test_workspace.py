import json

import numpy as np
import pytest
import torch

from cordvip.train.config import RunConfig
from cordvip.train.dataset.zarr_store import DatasetError
from cordvip.train.workspace import Workspace


def assert_falling(losses, k=4):
    first, last = np.mean(losses[:k]), np.mean(losses[-k:])
    assert last < 0.7 * first, f"loss did not fall: first {first:.4f}, last {last:.4f}"


def test_pretraining_loss_falls_and_writes_the_encoder(pretrain_run):
    assert_falling(pretrain_run.history.train)
    out = pretrain_run.out_dir
    for name in ("checkpoint.pt", "encoder.pt", "loss_curve.png", "losses.json"):
        assert (out / name).is_file()
    encoder = torch.load(out / "encoder.pt", weights_only=True)
    assert set(encoder) == {"format", "config", "obs_encoder_state_dict", "contact_head_state_dict"}
    assert json.loads((out / "losses.json").read_text())["val"]


def test_policy_loss_falls_from_the_pretrained_encoder(policy_run):
    assert_falling(policy_run.history.train)
    assert (policy_run.out_dir / "loss_curve.png").is_file()


@pytest.mark.parametrize("method", ["cordvip_no_contact", "cordvip_no_coordination"])
def test_ablation_pretraining_losses_fall(dataset_path, tmp_path, method, tiny_config):
    workspace = Workspace(tiny_config("pretrain", method, steps=16), dataset_path, tmp_path)
    assert_falling(workspace.run(progress=False).train)


@pytest.mark.parametrize("method", ["dp3", "state_dp", "cordvip_no_pretrain"])
def test_baseline_losses_fall(dataset_path, tmp_path, method, tiny_config):
    workspace = Workspace(tiny_config("train", method), dataset_path, tmp_path)
    assert_falling(workspace.run(progress=False).train)


def test_frozen_encoder_does_not_move(dataset_path, pretrain_run, tmp_path, tiny_config):
    config = tiny_config("train", steps=3, freeze_encoder=True)
    workspace = Workspace(config, dataset_path, tmp_path, pretrain_run.out_dir / "encoder.pt")
    before = {k: v.clone() for k, v in workspace.model.obs_encoder.state_dict().items()}
    workspace.run(progress=False)
    for key, value in workspace.model.obs_encoder.state_dict().items():
        torch.testing.assert_close(value, before[key], rtol=0, atol=0)


def test_frozen_frame_encoder_trains_fusion_on_cached_features(
    dataset_path, pretrain_run, tmp_path, tiny_config
):
    config = tiny_config("train", steps=6, freeze_frame_encoder=True)
    workspace = Workspace(config, dataset_path, tmp_path, pretrain_run.out_dir / "encoder.pt")
    encoder = workspace.model.obs_encoder
    assert "hand_point_cloud" not in workspace.arrays
    # A batch of cached features conditions the U-Net exactly as the clouds themselves would.
    ids = workspace.window_ids(0)
    cached = workspace.batch(workspace.train_sampler, ids)
    direct = {
        k: torch.from_numpy(v)
        for k, v in workspace.train_sampler.sample(
            workspace.dataset.arrays, ids, dict.fromkeys(workspace.dataset.arrays, 4)
        ).items()
        if k != "joint_action"
    }
    with torch.no_grad():
        torch.testing.assert_close(
            workspace.model.condition(cached), workspace.model.condition(direct)
        )
    frame_before = [p.clone() for p in encoder.frame_encoder_parameters()]
    fusion_before = [p.clone() for p in encoder.attention_robot.parameters()]
    workspace.run(progress=False)
    for before, after in zip(frame_before, encoder.frame_encoder_parameters(), strict=True):
        torch.testing.assert_close(after, before, rtol=0, atol=0)
    fusion_after = encoder.attention_robot.parameters()
    moved = [not torch.equal(a, b) for a, b in zip(fusion_before, fusion_after, strict=True)]
    assert any(moved), "window fusion did not train"


def test_a_frozen_frame_encoder_must_be_trained_first(dataset_path, tmp_path, tiny_config):
    config = tiny_config("train", "dp3", freeze_frame_encoder=True)
    with pytest.raises(ValueError, match=r"method dp3 has no pretraining: pass --pretrained"):
        Workspace(config, dataset_path, tmp_path)


def test_a_policy_run_warms_up_the_frame_encoder_another_keeps(dataset_path, tmp_path, tiny_config):
    warmup = Workspace(tiny_config("train", "dp3", steps=4), dataset_path, tmp_path / "warmup")
    warmup.run(progress=False)
    encoder_file = tmp_path / "warmup" / "encoder.pt"
    payload = torch.load(encoder_file, weights_only=True)
    assert set(payload) == {"format", "config", "obs_encoder_state_dict"}
    warmed = warmup.ema.averaged.obs_encoder.frame_encoder_parameters()
    initial = Workspace(tiny_config("train", "dp3"), dataset_path, tmp_path / "fresh")
    fresh = initial.model.obs_encoder.frame_encoder_parameters()
    assert not all(torch.equal(a, b) for a, b in zip(warmed, fresh, strict=True))

    config = tiny_config("train", "dp3", steps=4, freeze_frame_encoder=True)
    kept = Workspace(config, dataset_path, tmp_path / "kept", encoder_file)
    assert "scene_point_cloud" not in kept.arrays
    kept.run(progress=False)
    after = kept.model.obs_encoder.frame_encoder_parameters()
    for before, now in zip(warmed, after, strict=True):
        torch.testing.assert_close(now, before, rtol=0, atol=0)

    # Another method's encoder is refused, as a pretrained one of other sizes is.
    with pytest.raises(ValueError, match="trained with method dp3, this run is state_dp"):
        Workspace(tiny_config("train", "state_dp"), dataset_path, tmp_path / "s", encoder_file)


def test_resume_continues_exactly(dataset_path, tmp_path, tiny_config):
    config = tiny_config("train", "state_dp", steps=8, checkpoint_every=4)
    straight = Workspace(config, dataset_path, tmp_path / "straight")
    straight.run(progress=False)

    interrupted = Workspace(config, dataset_path, tmp_path / "resumed")
    interrupted.run(until_step=4, progress=False)
    resumed = Workspace(config, dataset_path, tmp_path / "resumed", resume=True)
    assert resumed.step == 4
    resumed.run(progress=False)

    assert resumed.history.train == straight.history.train
    for key, value in straight.model.state_dict().items():
        torch.testing.assert_close(resumed.model.state_dict()[key], value, rtol=0, atol=0)
    for key, value in straight.ema.averaged.state_dict().items():
        torch.testing.assert_close(resumed.ema.averaged.state_dict()[key], value, rtol=0, atol=0)


def test_a_checkpoint_from_before_the_scene_crop_was_recorded_resumes(
    dataset_path, tmp_path, tiny_config
):
    config = tiny_config("train", "state_dp", steps=4, checkpoint_every=2)
    Workspace(config, dataset_path, tmp_path).run(until_step=2, progress=False)
    checkpoint = tmp_path / "checkpoint.pt"
    payload = torch.load(checkpoint, weights_only=True)
    del payload["config"]["scene_crop"]
    torch.save(payload, checkpoint)
    resumed = Workspace(RunConfig.from_dict(payload["config"]), dataset_path, tmp_path, resume=True)
    assert resumed.step == 2
    resumed.run(progress=False)
    assert resumed.step == 4


def test_pretrained_methods_need_an_encoder(dataset_path, tmp_path, tiny_config):
    with pytest.raises(ValueError, match="--pretrained"):
        Workspace(tiny_config("train", "cordvip"), dataset_path, tmp_path)


def test_encoder_sizes_must_match(dataset_path, pretrain_run, tmp_path, tiny_config):
    config = tiny_config("train")
    config.model.pointnet_dim = 32
    with pytest.raises(ValueError, match="pointnet_dim: 64 vs 32"):
        Workspace(config, dataset_path, tmp_path, pretrain_run.out_dir / "encoder.pt")


def test_baselines_have_no_pretraining(dataset_path, tmp_path, tiny_config):
    with pytest.raises(ValueError, match="no pretraining stage"):
        Workspace(tiny_config("pretrain", "dp3"), dataset_path, tmp_path)


def test_too_few_points_is_named(dataset_path, tmp_path, tiny_config):
    config = tiny_config("train", "dp3")
    config.model.scene_points = 4096
    with pytest.raises(DatasetError, match="data/scene_point_cloud has 128 points"):
        Workspace(config, dataset_path, tmp_path)
