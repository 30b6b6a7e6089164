"""Read and write datasets in the authors' zarr layout.

Layout (as written by the authors' ``pkl2zarr_cordvip.py``)::

    data/hand_point_cloud    (T, N, 3) float32, metres, UR5 base frame
    data/object_point_cloud  (T, M, 3) float32
    data/joint_state         (T, 22)   float32, [16 LEAP, 6 UR5], radians
    data/joint_action        (T, 22)   float32, absolute joint targets
    data/contact_map         (T, M)    float32, in [0, 1], object point order
    data/scene_point_cloud   (T, S, 3) float32  (DP3 baseline only)
    data/object_pose         (T, 7)    float32, x y z qw qx qy qz  (state baseline only)
    meta/episode_ends        (E,)      int64, cumulative exclusive end indices

Arrays are chunked 100 frames along T and Blosc-zstd(3)+shuffle compressed like the authors'.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import zarr
from zarr.codecs import BloscCodec, BloscShuffle

from cordvip.train.config import JOINT_DIM, OBJECT_POSE_DIM

CHUNK_FRAMES = 100
CLOUD_KEYS = frozenset({"hand_point_cloud", "object_point_cloud", "scene_point_cloud"})
VECTOR_DIMS = {"joint_state": JOINT_DIM, "joint_action": JOINT_DIM, "object_pose": OBJECT_POSE_DIM}
KNOWN_KEYS = CLOUD_KEYS | set(VECTOR_DIMS) | {"contact_map"}
# Root attribute recording how hand clouds were made ("fps" | "fixed"); the manifest repeats it
# because a policy must be served with clouds made the same way.
HAND_SAMPLING_ATTR = "hand_sampling_mode"
# Root attribute recording the base-frame box scene clouds were cropped to, {"min_m": [x, y, z],
# "max_m": [x, y, z]}; the manifest repeats it, since a policy must be served clouds of the same
# box. Absent: the paper's box, which the point-cloud service crops to by default.
SCENE_CROP_ATTR = "scene_crop"


class DatasetError(ValueError):
    """A dataset that does not have the layout, key or shape a run needs."""


@dataclass(frozen=True)
class ZarrDataset:
    """Arrays of one dataset, loaded into memory, plus its episode boundaries."""

    path: Path
    arrays: dict[str, np.ndarray]
    episode_ends: np.ndarray
    hand_sampling_mode: str | None

    @property
    def n_frames(self) -> int:
        return int(self.episode_ends[-1])

    @property
    def n_episodes(self) -> int:
        return len(self.episode_ends)

    def episode_bounds(self) -> list[tuple[int, int]]:
        """(start, end) frame indices of each episode, end exclusive."""
        starts = np.concatenate([[0], self.episode_ends[:-1]])
        return [(int(s), int(e)) for s, e in zip(starts, self.episode_ends, strict=True)]


def read_dataset(
    path: str | Path, keys: Iterable[str], points: Mapping[str, int] | None = None
) -> ZarrDataset:
    """Load `keys` from `data/` and `meta/episode_ends`, checking every shape.

    `points` optionally keeps only the first K points of a cloud key (and, for the object
    cloud, of `contact_map`). Keeping a prefix is the right reduction for both kinds of cloud
    the authors make: a prefix of a greedy farthest-point ordering is itself the greedy FPS
    result with fewer points, and an object cloud's points keep their identity across frames.
    """
    path = Path(path)
    try:
        root = zarr.open_group(store=str(path), mode="r")
    except (FileNotFoundError, zarr.errors.GroupNotFoundError) as err:
        raise DatasetError(f"{path}: not a zarr dataset ({err})") from err

    episode_ends = np.asarray(_read_array(root, path, "meta/episode_ends"), dtype=np.int64)
    if episode_ends.ndim != 1 or len(episode_ends) == 0:
        raise DatasetError(f"{path}: meta/episode_ends must be a non-empty 1-D array")
    if np.any(np.diff(np.concatenate([[0], episode_ends])) <= 0):
        raise DatasetError(f"{path}: meta/episode_ends must be strictly increasing and positive")
    n_frames = int(episode_ends[-1])

    points = dict(points or {})
    arrays: dict[str, np.ndarray] = {}
    for key in keys:
        values = np.asarray(_read_array(root, path, f"data/{key}"), dtype=np.float32)
        _check_shape(path, key, values, n_frames)
        arrays[key] = values
    for key, count in points.items():
        if key not in arrays:
            continue
        available = arrays[key].shape[1]
        if count > available:
            raise DatasetError(f"{path}: data/{key} has {available} points, {count} were asked for")
        arrays[key] = np.ascontiguousarray(arrays[key][:, :count])
    if "contact_map" in arrays and "object_point_cloud" in arrays:
        object_points = arrays["object_point_cloud"].shape[1]
        if arrays["contact_map"].shape[1] < object_points:
            raise DatasetError(
                f"{path}: data/contact_map has {arrays['contact_map'].shape[1]} values per frame,"
                f" fewer than the {object_points} object points"
            )
        arrays["contact_map"] = np.ascontiguousarray(arrays["contact_map"][:, :object_points])
    mode = root.attrs.get(HAND_SAMPLING_ATTR)
    return ZarrDataset(path, arrays, episode_ends, None if mode is None else str(mode))


def _root_attribute(path: str | Path, name: str) -> Any:
    try:
        root = zarr.open_group(store=str(path), mode="r")
    except (FileNotFoundError, zarr.errors.GroupNotFoundError) as err:
        raise DatasetError(f"{path}: not a zarr dataset ({err})") from err
    return root.attrs.get(name)


def read_hand_sampling_mode(path: str | Path) -> str | None:
    """How the dataset's hand clouds were made, if its writer recorded it."""
    mode = _root_attribute(path, HAND_SAMPLING_ATTR)
    return None if mode is None else str(mode)


def read_scene_crop(path: str | Path) -> dict[str, list[float]] | None:
    """The box the dataset's scene clouds were cropped to, if its writer recorded it."""
    crop = _root_attribute(path, SCENE_CROP_ATTR)
    if crop is None:
        return None
    return {bound: [float(v) for v in crop[bound]] for bound in ("min_m", "max_m")}


def write_dataset(
    path: str | Path,
    data: Mapping[str, np.ndarray],
    episode_ends: Iterable[int],
    hand_sampling_mode: str | None = None,
    scene_crop: Mapping[str, Sequence[float]] | None = None,
) -> None:
    """Create (or overwrite) a dataset at `path` in the authors' layout."""
    path = Path(path)
    episode_ends = np.asarray(list(episode_ends), dtype=np.int64)
    if len(episode_ends) == 0 or np.any(np.diff(np.concatenate([[0], episode_ends])) <= 0):
        raise DatasetError("episode_ends must be non-empty, strictly increasing and positive")
    n_frames = int(episode_ends[-1])
    root = zarr.open_group(store=str(path), mode="w")
    if hand_sampling_mode is not None:
        root.attrs[HAND_SAMPLING_ATTR] = hand_sampling_mode
    if scene_crop is not None:
        root.attrs[SCENE_CROP_ATTR] = {k: [float(v) for v in scene_crop[k]] for k in scene_crop}
    compressor = BloscCodec(cname="zstd", clevel=3, shuffle=BloscShuffle.shuffle)
    data_group = root.create_group("data")
    for key, values in data.items():
        if key not in KNOWN_KEYS:
            raise DatasetError(f"unknown dataset key data/{key}")
        values = np.asarray(values, dtype=np.float32)
        _check_shape(path, key, values, n_frames)
        chunks = (min(CHUNK_FRAMES, n_frames), *values.shape[1:])
        data_group.create_array(key, data=values, chunks=chunks, compressors=compressor)
    meta_group = root.create_group("meta")
    meta_group.create_array("episode_ends", data=episode_ends, chunks=episode_ends.shape)


def _read_array(root: zarr.Group, path: Path, key: str) -> np.ndarray:
    try:
        node = root[key]
    except KeyError as err:
        raise DatasetError(f"{path}: missing key {key}") from err
    if not isinstance(node, zarr.Array):
        raise DatasetError(f"{path}: {key} is a group, expected an array")
    return node[...]


def _check_shape(path: Path, key: str, values: np.ndarray, n_frames: int) -> None:
    if values.shape[:1] != (n_frames,):
        raise DatasetError(
            f"{path}: data/{key} has {values.shape[0] if values.ndim else 0} frames,"
            f" meta/episode_ends says {n_frames}"
        )
    if key in CLOUD_KEYS:
        expected = "(T, N, 3)"
        ok = values.ndim == 3 and values.shape[2] == 3 and values.shape[1] > 0
    elif key in VECTOR_DIMS:
        expected = f"(T, {VECTOR_DIMS[key]})"
        ok = values.ndim == 2 and values.shape[1] == VECTOR_DIMS[key]
    elif key == "contact_map":
        expected = "(T, M)"
        ok = values.ndim == 2
    else:
        raise DatasetError(f"{path}: unknown dataset key data/{key}")
    if not ok:
        raise DatasetError(f"{path}: data/{key} has shape {values.shape}, expected {expected}")
    if not np.all(np.isfinite(values)):
        raise DatasetError(f"{path}: data/{key} contains NaN or infinite values")
