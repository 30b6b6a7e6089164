"""DP3's PointNetEncoderXYZ as the authors configure it (layernorm, final layernorm)."""

from __future__ import annotations

import torch
from torch import nn

POINT_MLP_WIDTHS = (64, 128, 256)


class PointNet(nn.Module):
    """(B, N, 3) points -> (B, out_dim) global feature.

    Per point: Linear 3->64->128->256, each followed by LayerNorm and ReLU; max over points;
    Linear 256->out_dim; LayerNorm(out_dim). Point order does not matter (max-pool), but the
    point count is fixed by the exported graph.
    """

    def __init__(self, out_dim: int) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        in_dim = 3
        for width in POINT_MLP_WIDTHS:
            layers += [nn.Linear(in_dim, width), nn.LayerNorm(width), nn.ReLU()]
            in_dim = width
        self.point_mlp = nn.Sequential(*layers)
        self.projection = nn.Linear(in_dim, out_dim)
        self.final_norm = nn.LayerNorm(out_dim)

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        per_point = self.point_mlp(points)
        pooled = per_point.max(dim=-2).values
        return self.final_norm(self.projection(pooled))
