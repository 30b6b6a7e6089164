"""Fixed-length windows over episodes with the authors' edge padding.

A window of `horizon` frames may start up to `pad_before` frames before an episode's first
frame and end up to `pad_after` frames after its last; the frames outside the episode repeat
the episode's first or last frame. Windows never cross episodes. With pad_before = n_obs - 1
every frame is the last observation of some window; with pad_after = n_action - 1 every frame
is the first executed action of some window.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np


def episode_split(n_episodes: int, val_ratio: float, seed: int) -> np.ndarray:
    """Boolean mask over episodes, True for validation (the authors' rule).

    round(n * val_ratio) episodes, at least one when val_ratio > 0, but never all: at least one
    episode always trains.
    """
    val_mask = np.zeros(n_episodes, dtype=bool)
    if val_ratio <= 0:
        return val_mask
    n_val = min(max(1, round(n_episodes * val_ratio)), n_episodes - 1)
    rng = np.random.default_rng(seed)
    val_mask[rng.choice(n_episodes, size=n_val, replace=False)] = True
    return val_mask


class SequenceSampler:
    """Windows of the selected episodes; `frame_indices` maps a window to dataset frames."""

    def __init__(
        self,
        episode_bounds: Sequence[tuple[int, int]],
        horizon: int,
        pad_before: int,
        pad_after: int,
        episode_mask: np.ndarray | None = None,
    ) -> None:
        if pad_before >= horizon or pad_after >= horizon:
            raise ValueError("padding must be shorter than the horizon")
        self.horizon = horizon
        rows = []
        for episode, (start, end) in enumerate(episode_bounds):
            if episode_mask is not None and not episode_mask[episode]:
                continue
            length = end - start
            # Offsets of the window start relative to the episode start.
            first = -pad_before
            last = length - horizon + pad_after
            for window_offset in range(first, last + 1):
                rows.append((start + window_offset, start, end))
        # Columns: window start (may lie outside the episode), episode start, episode end.
        self._windows = np.asarray(rows, dtype=np.int64).reshape(-1, 3)

    def __len__(self) -> int:
        return len(self._windows)

    def frame_indices(self, window_ids: np.ndarray) -> np.ndarray:
        """(B, horizon) dataset frame of each window position, edges repeated."""
        window_start, episode_start, episode_end = self._windows[window_ids].T
        positions = window_start[:, None] + np.arange(self.horizon)[None, :]
        return np.clip(positions, episode_start[:, None], episode_end[:, None] - 1)

    def sample(
        self,
        arrays: Mapping[str, np.ndarray],
        window_ids: np.ndarray,
        first_k: Mapping[str, int] | None = None,
    ) -> dict[str, np.ndarray]:
        """Gather a batch: each key gets (B, horizon, ...) or (B, first_k[key], ...)."""
        frames = self.frame_indices(np.asarray(window_ids))
        first_k = first_k or {}
        return {
            key: values[frames[:, : first_k.get(key, self.horizon)]]
            for key, values in arrays.items()
        }
