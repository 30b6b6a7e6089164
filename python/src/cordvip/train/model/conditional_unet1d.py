"""DP/DP3's ConditionalUnet1D: a 1-D U-Net over the action horizon with FiLM conditioning.

The global condition (diffusion-step embedding ++ observation condition) modulates every
residual block through a per-channel scale and bias.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

import torch
from torch import nn


class SinusoidalStepEmbedding(nn.Module):
    def __init__(self, dim: int) -> None:
        super().__init__()
        self.dim = dim

    def forward(self, timesteps: torch.Tensor) -> torch.Tensor:
        half = self.dim // 2
        frequency_step = math.log(10000) / (half - 1)
        frequencies = torch.exp(
            torch.arange(half, device=timesteps.device, dtype=torch.float32) * -frequency_step
        )
        angles = timesteps.float()[:, None] * frequencies[None, :]
        return torch.cat([angles.sin(), angles.cos()], dim=-1)


class Conv1dBlock(nn.Module):
    """Conv1d -> GroupNorm -> Mish, length preserving."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int, groups: int) -> None:
        super().__init__()
        self.block = nn.Sequential(
            nn.Conv1d(in_channels, out_channels, kernel_size, padding=kernel_size // 2),
            nn.GroupNorm(groups, out_channels),
            nn.Mish(),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.block(x)


class ConditionalResidualBlock(nn.Module):
    """Two Conv1dBlocks; FiLM (scale, bias from the condition) after the first."""

    def __init__(
        self, in_channels: int, out_channels: int, cond_dim: int, kernel_size: int, groups: int
    ) -> None:
        super().__init__()
        self.first = Conv1dBlock(in_channels, out_channels, kernel_size, groups)
        self.second = Conv1dBlock(out_channels, out_channels, kernel_size, groups)
        self.out_channels = out_channels
        self.film = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * out_channels))
        self.residual = (
            nn.Conv1d(in_channels, out_channels, 1)
            if in_channels != out_channels
            else nn.Identity()
        )

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        h = self.first(x)
        scale, bias = self.film(cond).unsqueeze(-1).split(self.out_channels, dim=1)
        h = self.second(scale * h + bias)
        return h + self.residual(x)


class ConditionalUnet1D(nn.Module):
    """(B, horizon, action_dim) sample, (B,) timesteps, (B, cond) -> (B, horizon, action_dim)."""

    def __init__(
        self,
        action_dim: int,
        global_cond_dim: int,
        down_dims: Sequence[int],
        kernel_size: int,
        groups: int,
        step_embed_dim: int,
    ) -> None:
        super().__init__()
        self.step_encoder = nn.Sequential(
            SinusoidalStepEmbedding(step_embed_dim),
            nn.Linear(step_embed_dim, 4 * step_embed_dim),
            nn.Mish(),
            nn.Linear(4 * step_embed_dim, step_embed_dim),
        )
        cond_dim = step_embed_dim + global_cond_dim

        def block(c_in: int, c_out: int) -> ConditionalResidualBlock:
            return ConditionalResidualBlock(c_in, c_out, cond_dim, kernel_size, groups)

        channels = [action_dim, *down_dims]
        levels = list(itertools.pairwise(channels))
        self.down_levels = nn.ModuleList()
        for index, (c_in, c_out) in enumerate(levels):
            is_last = index == len(levels) - 1
            self.down_levels.append(
                nn.ModuleList(
                    [
                        block(c_in, c_out),
                        block(c_out, c_out),
                        nn.Identity()
                        if is_last
                        else nn.Conv1d(c_out, c_out, 3, stride=2, padding=1),
                    ]
                )
            )
        mid = down_dims[-1]
        self.mid_blocks = nn.ModuleList([block(mid, mid), block(mid, mid)])
        # Up levels mirror the down levels except the first; each takes the skip of the same
        # resolution concatenated on channels and always upsamples (3 -> 6 -> 12 for 3 levels).
        self.up_levels = nn.ModuleList()
        for c_in, c_out in reversed(levels[1:]):
            self.up_levels.append(
                nn.ModuleList(
                    [
                        block(2 * c_out, c_in),
                        block(c_in, c_in),
                        nn.ConvTranspose1d(c_in, c_in, 4, stride=2, padding=1),
                    ]
                )
            )
        start = down_dims[0]
        self.final = nn.Sequential(
            Conv1dBlock(start, start, kernel_size, groups), nn.Conv1d(start, action_dim, 1)
        )

    def forward(
        self, sample: torch.Tensor, timesteps: torch.Tensor, global_cond: torch.Tensor
    ) -> torch.Tensor:
        x = sample.transpose(1, 2)  # (B, channels, horizon)
        timesteps = timesteps.expand(sample.shape[0])
        cond = torch.cat([self.step_encoder(timesteps), global_cond], dim=-1)
        skips = []
        for first, second, downsample in self.down_levels:
            x = second(first(x, cond), cond)
            skips.append(x)
            x = downsample(x)
        for mid_block in self.mid_blocks:
            x = mid_block(x, cond)
        for first, second, upsample in self.up_levels:
            x = torch.cat([x, skips.pop()], dim=1)
            x = upsample(second(first(x, cond), cond))
        return self.final(x).transpose(1, 2)
