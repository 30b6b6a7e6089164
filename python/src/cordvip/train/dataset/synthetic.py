"""A small synthetic dataset in the authors' layout, for tests and pipeline smoke runs.

The motion is smooth and learnable (sinusoidal joint trajectories; clouds that move with the
joints), which is all a falling-loss check needs; it is not a physical simulation.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cordvip.train.config import ARM_JOINTS, HAND_JOINTS, JOINT_DIM
from cordvip.train.dataset.zarr_store import write_dataset

# The authors' action rule: the action at frame t is the measured state at frame t + 2.
ACTION_LOOKAHEAD_FRAMES = 2
# Contact map sharpness (the authors' call sites use theta = 10 per metre).
CONTACT_THETA_PER_M = 10.0


def make_synthetic_arrays(
    n_episodes: int = 3, frames_per_episode: int = 30, points: int = 256, seed: int = 0
) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Every key any method reads, plus the cumulative episode ends."""
    rng = np.random.default_rng(seed)
    hand_model_m = rng.uniform(-0.05, 0.05, size=(points, 3))
    object_model_m = rng.uniform(-0.03, 0.03, size=(points, 3))
    keys = (
        "hand_point_cloud",
        "object_point_cloud",
        "scene_point_cloud",
        "joint_state",
        "joint_action",
        "contact_map",
        "object_pose",
    )
    episodes: dict[str, list[np.ndarray]] = {k: [] for k in keys}
    for _ in range(n_episodes):
        time_s = np.linspace(0.0, 1.0, frames_per_episode)[:, None]
        frequency = rng.uniform(0.5, 1.5, size=(1, JOINT_DIM))
        phase = rng.uniform(0, 2 * np.pi, size=(1, JOINT_DIM))
        centre = rng.uniform(-0.5, 0.5, size=(1, JOINT_DIM))
        joint_state = centre + 0.4 * np.sin(2 * np.pi * frequency * time_s + phase)
        ahead = np.minimum(
            np.arange(frames_per_episode) + ACTION_LOOKAHEAD_FRAMES, frames_per_episode - 1
        )
        joint_action = joint_state[ahead]

        arm = joint_state[:, HAND_JOINTS : HAND_JOINTS + ARM_JOINTS]
        hand_position_m = np.stack(
            [0.4 * np.cos(arm[:, 0]), 0.4 * np.sin(arm[:, 0]), 0.3 + 0.1 * arm[:, 1]], axis=-1
        )
        grip = 1.0 - 0.3 * np.tanh(joint_state[:, :HAND_JOINTS].mean(axis=1))
        hand_cloud = hand_position_m[:, None, :] + grip[:, None, None] * hand_model_m[None]

        object_position_m = hand_position_m + np.array([0.05, 0.0, -0.05])
        yaw = arm[:, 5]
        cos_yaw, sin_yaw = np.cos(yaw), np.sin(yaw)
        zeros, ones = np.zeros_like(yaw), np.ones_like(yaw)
        rotation = np.stack(
            [
                np.stack([cos_yaw, -sin_yaw, zeros], -1),
                np.stack([sin_yaw, cos_yaw, zeros], -1),
                np.stack([zeros, zeros, ones], -1),
            ],
            axis=-2,
        )
        object_cloud = object_position_m[:, None, :] + np.einsum(
            "tij,nj->tni", rotation, object_model_m
        )
        object_pose = np.concatenate(
            [object_position_m, np.stack([np.cos(yaw / 2), zeros, zeros, np.sin(yaw / 2)], -1)],
            axis=-1,
        )
        distance_m = np.linalg.norm(
            object_cloud[:, :, None, :] - hand_cloud[:, None, :, :], axis=-1
        ).min(axis=2)
        contact_map = 2.0 - 2.0 / (1.0 + np.exp(-CONTACT_THETA_PER_M * distance_m))
        half = points // 2
        scene_cloud = np.concatenate(
            [hand_cloud[:, : points - half], object_cloud[:, :half]], axis=1
        )
        values = (
            hand_cloud,
            object_cloud,
            scene_cloud,
            joint_state,
            joint_action,
            contact_map,
            object_pose,
        )
        for key, value in zip(keys, values, strict=True):
            episodes[key].append(value.astype(np.float32))
    arrays = {k: np.concatenate(v, axis=0) for k, v in episodes.items()}
    episode_ends = np.arange(1, n_episodes + 1, dtype=np.int64) * frames_per_episode
    return arrays, episode_ends


def write_synthetic_dataset(
    path: str | Path,
    n_episodes: int = 3,
    frames_per_episode: int = 30,
    points: int = 256,
    seed: int = 0,
) -> Path:
    arrays, episode_ends = make_synthetic_arrays(n_episodes, frames_per_episode, points, seed)
    write_dataset(path, arrays, episode_ends, hand_sampling_mode="fps")
    return Path(path)
