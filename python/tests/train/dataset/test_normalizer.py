import numpy as np
import torch

from cordvip.train.dataset.normalizer import LinearNormalizer, fit_limits


def test_limits_map_onto_minus_one_one_and_round_trip():
    rng = np.random.default_rng(0)
    clouds = rng.uniform([-1, 0, 2], [1, 3, 2.5], size=(5, 100, 3)).astype(np.float32)
    joints = rng.normal(size=(50, 22)).astype(np.float32)
    normalizer = LinearNormalizer({"hand_point_cloud": 3, "joint_state": 22})
    normalizer.fit({"hand_point_cloud": clouds, "joint_state": joints})
    for key, values in (("hand_point_cloud", clouds), ("joint_state", joints)):
        normalized = normalizer[key].normalize(torch.from_numpy(values))
        flat = normalized.reshape(-1, values.shape[-1])
        torch.testing.assert_close(flat.min(0).values, -torch.ones(values.shape[-1]))
        torch.testing.assert_close(flat.max(0).values, torch.ones(values.shape[-1]))
        back = normalizer[key].unnormalize(normalized)
        torch.testing.assert_close(back, torch.from_numpy(values), atol=1e-5, rtol=0)


def test_clouds_are_pooled_per_axis_over_points_and_frames():
    clouds = np.zeros((2, 4, 3), dtype=np.float32)
    clouds[0, 0] = [-2, 0, 0]
    clouds[1, 3] = [2, 1, 0.5]
    scale, offset, _, _ = fit_limits(clouds)
    np.testing.assert_allclose(scale, [0.5, 2.0, 4.0])
    np.testing.assert_allclose(offset, [0.0, -1.0, -1.0])


def test_near_constant_channel_is_centred_not_scaled():
    values = np.full((10, 2), 0.7, dtype=np.float32)
    values[:, 1] = np.linspace(0, 1, 10)
    values[3, 0] += 5e-5  # range below 1e-4
    scale, offset, _, _ = fit_limits(values)
    assert scale[0] == 1.0
    np.testing.assert_allclose(offset[0], -0.7, atol=1e-6)
    assert scale[1] == 2.0
