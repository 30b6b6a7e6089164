import numpy as np
import pytest

from cordvip.train.dataset.sequence_sampler import SequenceSampler, episode_split

HORIZON, N_OBS, N_ACTION = 12, 4, 8


def sampler(bounds, mask=None):
    return SequenceSampler(bounds, HORIZON, N_OBS - 1, N_ACTION - 1, mask)


def test_padding_repeats_the_first_and_last_frames():
    s = sampler([(0, 20)])
    frames = s.frame_indices(np.arange(len(s)))
    # Window starts run from -3 to 20 - 12 + 7 = 15.
    assert len(s) == 15 + 3 + 1
    np.testing.assert_array_equal(frames[0], [0, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8])
    np.testing.assert_array_equal(frames[-1], [15, 16, 17, 18, 19] + [19] * 7)
    # Every frame is the last observation of some window.
    np.testing.assert_array_equal(np.sort(frames[:, N_OBS - 1]), np.arange(19))


def test_windows_never_cross_episodes():
    s = sampler([(0, 15), (15, 40)])
    frames = s.frame_indices(np.arange(len(s)))
    first_episode = frames[:, 0] < 15
    assert np.all(frames[first_episode] < 15)
    assert np.all(frames[~first_episode] >= 15)
    np.testing.assert_array_equal(frames[~first_episode][0, :4], [15, 15, 15, 15])


def test_episode_mask_and_first_k():
    s = sampler([(0, 15), (15, 30)], mask=np.array([False, True]))
    arrays = {"x": np.arange(30, dtype=np.float32)[:, None]}
    batch = s.sample(arrays, np.array([0, 1]), {"x": N_OBS})
    assert batch["x"].shape == (2, N_OBS, 1)
    assert batch["x"].min() >= 15


def test_split_rule():
    assert episode_split(3, 0.02, 0).sum() == 1  # at least one validation episode
    assert episode_split(1, 0.02, 0).sum() == 0  # but never the only training episode
    assert episode_split(100, 0.02, 0).sum() == 2
    assert episode_split(10, 0.0, 0).sum() == 0
    np.testing.assert_array_equal(episode_split(50, 0.1, 0), episode_split(50, 0.1, 0))


def test_padding_longer_than_horizon_is_refused():
    with pytest.raises(ValueError, match="padding"):
        SequenceSampler([(0, 20)], 4, 4, 0)
