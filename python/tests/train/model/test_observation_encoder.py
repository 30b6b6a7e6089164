import dataclasses

import pytest
import torch

from cordvip.train.config import preset_configs
from cordvip.train.model.cross_attention import StdLayerNorm
from cordvip.train.model.observation_encoder import (
    ContactHead,
    CoordinationHeads,
    CordvipEncoder,
    build_encoder,
)
from cordvip.train.model.pointnet import PointNet


def small_config(method="cordvip", points=32):
    model, _ = preset_configs("small", "train")
    return dataclasses.replace(
        model, method=method, hand_points=points, object_points=points, scene_points=points
    )


def window(config, batch=2):
    T, N = config.n_obs_steps, config.hand_points
    return {
        "hand_point_cloud": torch.randn(batch, T, N, 3),
        "object_point_cloud": torch.randn(batch, T, N, 3),
        "scene_point_cloud": torch.randn(batch, T, N, 3),
        "object_pose": torch.randn(batch, T, 7),
        "joint_state": torch.randn(batch, T, 22),
    }


@pytest.mark.parametrize(
    ("method", "condition_dim"),
    [("cordvip", 4 * (2 * 256 + 2 * 64)), ("dp3", 4 * (256 + 64)), ("state_dp", 4 * (7 + 22))],
)
def test_condition_width(method, condition_dim):
    config = small_config(method)
    encoder = build_encoder(config)
    assert encoder.condition_dim == condition_dim
    assert encoder(window(config)).shape == (2, condition_dim)


def test_paper_condition_is_8704_wide():
    model, _ = preset_configs("paper", "train")
    with torch.device("meta"):
        encoder = CordvipEncoder(model)
    assert encoder.condition_dim == 8704
    assert encoder.frame_feature_dim == 2048
    millions = sum(p.numel() for p in encoder.parameters()) / 1e6
    assert millions == pytest.approx(34.9, rel=0.01)


def test_frames_are_encoded_independently():
    """What lets the service cache a frame's features across windows."""
    torch.manual_seed(0)
    config = small_config()
    encoder = build_encoder(config).eval()
    obs = window(config)
    features = encoder.window_features(obs)
    shifted = {k: v.clone() for k, v in obs.items()}
    shifted["hand_point_cloud"][:, 0] += 1.0
    features_shifted = encoder.window_features(shifted)
    torch.testing.assert_close(features[:, 1:], features_shifted[:, 1:])
    assert not torch.allclose(features[:, 0], features_shifted[:, 0])


def test_pointnet_ignores_point_order():
    torch.manual_seed(0)
    net = PointNet(16)
    points = torch.randn(2, 50, 3)
    torch.testing.assert_close(net(points), net(points[:, torch.randperm(50)]))


def test_std_layer_norm_uses_the_unbiased_std():
    x = torch.tensor([[1.0, 2.0, 3.0, 6.0]])
    expected = (x - x.mean()) / (x.std(unbiased=True) + 1e-6)
    torch.testing.assert_close(StdLayerNorm(4)(x), expected)


def test_pretraining_heads():
    config = small_config()
    encoder = CordvipEncoder(config)
    obs = window(config)
    streams = encoder.streams(encoder.window_features(obs), obs["joint_state"])
    assert ContactHead(config)(streams).shape == (2, 4, config.object_points)
    arm, hand = CoordinationHeads(config)(streams)
    assert arm.shape == (2, 6)
    assert hand.shape == (2, 16)
