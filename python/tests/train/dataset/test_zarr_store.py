import numpy as np
import pytest

from cordvip.train.dataset.synthetic import make_synthetic_arrays
from cordvip.train.dataset.zarr_store import DatasetError, read_dataset, write_dataset


def test_round_trip_keeps_layout_values_and_sampling_mode(tmp_path):
    arrays, ends = make_synthetic_arrays(n_episodes=2, frames_per_episode=10, points=16)
    write_dataset(tmp_path / "d.zarr", arrays, ends, hand_sampling_mode="fixed")
    for key in ("data/hand_point_cloud", "data/contact_map", "meta/episode_ends"):
        assert (tmp_path / "d.zarr" / key).is_dir()
    loaded = read_dataset(tmp_path / "d.zarr", arrays.keys())
    assert loaded.hand_sampling_mode == "fixed"
    np.testing.assert_array_equal(loaded.episode_ends, [10, 20])
    assert loaded.episode_bounds() == [(0, 10), (10, 20)]
    for key, values in arrays.items():
        np.testing.assert_array_equal(loaded.arrays[key], values)


def test_points_keep_a_prefix_and_trim_the_contact_map(tmp_path):
    arrays, ends = make_synthetic_arrays(n_episodes=1, frames_per_episode=5, points=16)
    write_dataset(tmp_path / "d.zarr", arrays, ends)
    keys = ["object_point_cloud", "contact_map"]
    loaded = read_dataset(tmp_path / "d.zarr", keys, {"object_point_cloud": 8})
    np.testing.assert_array_equal(loaded.arrays["object_point_cloud"], arrays[keys[0]][:, :8])
    np.testing.assert_array_equal(loaded.arrays["contact_map"], arrays["contact_map"][:, :8])
    with pytest.raises(DatasetError, match=r"data/object_point_cloud has 16 points, 32"):
        read_dataset(tmp_path / "d.zarr", keys, {"object_point_cloud": 32})


def test_missing_key_is_named(tmp_path):
    arrays, ends = make_synthetic_arrays(n_episodes=1, frames_per_episode=5, points=8)
    del arrays["contact_map"]
    write_dataset(tmp_path / "d.zarr", arrays, ends)
    with pytest.raises(DatasetError, match="missing key data/contact_map"):
        read_dataset(tmp_path / "d.zarr", ["joint_state", "contact_map"])


def test_wrong_shapes_are_named(tmp_path):
    arrays, ends = make_synthetic_arrays(n_episodes=1, frames_per_episode=5, points=8)
    with pytest.raises(DatasetError, match=r"data/joint_state has shape \(5, 21\)"):
        write_dataset(tmp_path / "a.zarr", {"joint_state": arrays["joint_state"][:, :21]}, ends)
    with pytest.raises(DatasetError, match="data/hand_point_cloud has 4 frames"):
        write_dataset(
            tmp_path / "b.zarr", {"hand_point_cloud": arrays["hand_point_cloud"][:4]}, ends
        )
    with pytest.raises(DatasetError, match="strictly increasing"):
        write_dataset(tmp_path / "c.zarr", {}, [5, 5])


def test_not_a_dataset(tmp_path):
    with pytest.raises(DatasetError, match="not a zarr dataset"):
        read_dataset(tmp_path / "nothing.zarr", ["joint_state"])
