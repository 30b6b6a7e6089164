"""The authors' LinearNormalizer in `limits` mode: min..max of each channel onto [-1, 1].

y = x * scale + offset. Point clouds get one (scale, offset) per axis, pooled over all points
and frames; vectors (joint_state, joint_action, object_pose) get one per dimension. A channel
whose range is below 1e-4 is not scaled and maps to the centre of the output range
(scale 1, offset -min), so a constant joint becomes 0 instead of exploding.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch
from torch import nn

OUTPUT_MIN = -1.0
OUTPUT_MAX = 1.0
RANGE_EPS = 1e-4


def fit_limits(values: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(scale, offset, min, max) per last-axis channel of `values`, pooled over the rest."""
    flat = np.asarray(values, dtype=np.float64).reshape(-1, values.shape[-1])
    input_min = flat.min(axis=0)
    input_max = flat.max(axis=0)
    input_range = input_max - input_min
    constant = input_range < RANGE_EPS
    # A constant channel keeps its spread (scale 1) and is centred on the output range.
    input_range[constant] = OUTPUT_MAX - OUTPUT_MIN
    scale = (OUTPUT_MAX - OUTPUT_MIN) / input_range
    offset = OUTPUT_MIN - scale * input_min
    offset[constant] = (OUTPUT_MAX + OUTPUT_MIN) / 2 - input_min[constant]
    return (
        scale.astype(np.float32),
        offset.astype(np.float32),
        input_min.astype(np.float32),
        input_max.astype(np.float32),
    )


class FieldNormalizer(nn.Module):
    """Scale and offset of one dataset key, kept as buffers so checkpoints and EMA carry them."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.register_buffer("scale", torch.ones(channels))
        self.register_buffer("offset", torch.zeros(channels))
        self.register_buffer("input_min", torch.zeros(channels))
        self.register_buffer("input_max", torch.zeros(channels))

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.scale + self.offset

    def unnormalize(self, y: torch.Tensor) -> torch.Tensor:
        return (y - self.offset) / self.scale


class LinearNormalizer(nn.Module):
    """One FieldNormalizer per key; keys and channel counts are fixed at construction."""

    def __init__(self, channels_by_key: Mapping[str, int]) -> None:
        super().__init__()
        self.fields = nn.ModuleDict({k: FieldNormalizer(c) for k, c in channels_by_key.items()})

    def fit(self, arrays: Mapping[str, np.ndarray]) -> None:
        """Set every key's parameters from the data (the authors fit on the whole dataset)."""
        for key, field in self.fields.items():
            if key not in arrays:
                raise KeyError(f"normalizer key {key} is missing from the data")
            values = arrays[key]
            if values.shape[-1] != field.scale.numel():
                raise ValueError(
                    f"normalizer key {key} expects {field.scale.numel()} channels,"
                    f" the data has {values.shape[-1]}"
                )
            for name, stat in zip(
                ("scale", "offset", "input_min", "input_max"), fit_limits(values), strict=True
            ):
                getattr(field, name).copy_(torch.from_numpy(stat))

    def __getitem__(self, key: str) -> FieldNormalizer:
        return self.fields[key]

    def keys(self) -> list[str]:
        return list(self.fields.keys())

    def normalize(self, values: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Normalize the keys this normalizer knows; others (contact_map) pass through."""
        return {
            k: self.fields[k].normalize(v) if k in self.fields else v for k, v in values.items()
        }
