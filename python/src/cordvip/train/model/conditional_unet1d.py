"""DP/DP3's ConditionalUnet1D: a 1-D U-Net over the action horizon with FiLM conditioning.

The global condition (diffusion-step embedding ++ observation condition) modulates every
residual block through a per-channel scale and bias.

Each block's FiLM is `Linear(Mish(step ++ condition))`. Mish acts per element and Linear
splits by input columns, so that equals `W_step Mish(step) + (W_cond Mish(condition) + b)`.
The second term does not depend on the diffusion step: `film_condition` computes it for
every block once per observation window, and `denoise` takes it for each of the DDIM
steps. The FiLM weights of the observation condition are half of the U-Net's bytes (18.4
of 34.1 M parameters in the `small` preset, 250 of 495 M in `paper`), and at batch 1 a
denoiser call is bound by reading its weights, so the serving side (the exported graphs)
reads them once per inference instead of once per step. Training and the PyTorch peer
run `forward`, the authors' form; a test holds the two forms equal.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F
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

    @property
    def film_dim(self) -> int:
        return 2 * self.out_channels

    def film_condition(self, condition: torch.Tensor, step_embed_dim: int) -> torch.Tensor:
        """(B, global_cond) -> (B, 2 * out_channels): the step-independent part of the FiLM."""
        linear = self.film[1]
        return F.linear(F.mish(condition), linear.weight[:, step_embed_dim:], linear.bias)

    def film_step(self, step_feature: torch.Tensor, step_embed_dim: int) -> torch.Tensor:
        """(B, step_embed) -> (B, 2 * out_channels): the FiLM's diffusion-step part."""
        # A constant slice (not one of step_feature's traced shape), so that the exporter
        # folds it and the denoiser graph holds only these columns of the weight.
        step_weight = self.film[1].weight[:, :step_embed_dim]
        return F.linear(F.mish(step_feature), step_weight)

    def forward(self, x: torch.Tensor, film: torch.Tensor) -> torch.Tensor:
        """`film` is this block's (B, 2 * out_channels) scale ++ bias."""
        scale, bias = film.unsqueeze(-1).split(self.out_channels, dim=1)
        h = self.second(scale * self.first(x) + bias)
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
        self.step_embed_dim = step_embed_dim
        self.film_condition_dim = sum(b.film_dim for b in self.residual_blocks())

    def residual_blocks(self) -> list[ConditionalResidualBlock]:
        """Every FiLM block in the order `denoise` visits them (and `film_condition` packs)."""
        down = [b for first, second, _ in self.down_levels for b in (first, second)]
        up = [b for first, second, _ in self.up_levels for b in (first, second)]
        return [*down, *self.mid_blocks, *up]

    def film_condition(self, global_cond: torch.Tensor) -> torch.Tensor:
        """(B, global_cond) -> (B, film_condition_dim): every block's step-independent FiLM."""
        return torch.cat(
            [b.film_condition(global_cond, self.step_embed_dim) for b in self.residual_blocks()],
            dim=-1,
        )

    def forward(
        self, sample: torch.Tensor, timesteps: torch.Tensor, global_cond: torch.Tensor
    ) -> torch.Tensor:
        """The authors' form: each block's FiLM from the concatenated condition, every call."""
        step_feature = self.step_encoder(timesteps.expand(sample.shape[0]))
        cond = torch.cat([step_feature, global_cond], dim=-1)
        return self._unet(sample, [b.film(cond) for b in self.residual_blocks()])

    def denoise(
        self, sample: torch.Tensor, timesteps: torch.Tensor, film_condition: torch.Tensor
    ) -> torch.Tensor:
        """`forward` on `film_condition(global_cond)`, computed once per window."""
        step_feature = self.step_encoder(timesteps.expand(sample.shape[0]))
        blocks = self.residual_blocks()
        parts = film_condition.split([b.film_dim for b in blocks], dim=-1)
        films = [
            b.film_step(step_feature, self.step_embed_dim) + part
            for b, part in zip(blocks, parts, strict=True)
        ]
        return self._unet(sample, films)

    def _unet(self, sample: torch.Tensor, films: list[torch.Tensor]) -> torch.Tensor:
        """The U-Net proper, with one FiLM per residual block in `residual_blocks` order."""
        x = sample.transpose(1, 2)  # (B, channels, horizon)
        block_films = iter(films)

        def run(block: ConditionalResidualBlock, x: torch.Tensor) -> torch.Tensor:
            return block(x, next(block_films))

        skips = []
        for first, second, downsample in self.down_levels:
            x = run(second, run(first, x))
            skips.append(x)
            x = downsample(x)
        for mid_block in self.mid_blocks:
            x = run(mid_block, x)
        for first, second, upsample in self.up_levels:
            x = torch.cat([x, skips.pop()], dim=1)
            x = upsample(run(second, run(first, x)))
        return self.final(x).transpose(1, 2)
