"""DP's EMA of the weights: decay 1 - (1 + step / inv_gamma) ** -power, capped at max_decay.

The averaged copy is what evaluation and export use. Parameters that do not train (a frozen
encoder, the contact head) and buffers (the normalizer) are copied, not averaged.
"""

from __future__ import annotations

import copy

import torch
from torch import nn


class ExponentialMovingAverage:
    def __init__(self, model: nn.Module, power: float, inv_gamma: float, max_decay: float) -> None:
        self.averaged = copy.deepcopy(model).eval().requires_grad_(False)
        self.power = power
        self.inv_gamma = inv_gamma
        self.max_decay = max_decay
        self.optimization_step = 0

    def decay(self, optimization_step: int) -> float:
        # DP starts averaging one step late: the first two updates copy the weights.
        step = max(0, optimization_step - 1)
        if step == 0:
            return 0.0
        value = 1 - (1 + step / self.inv_gamma) ** -self.power
        return max(0.0, min(value, self.max_decay))

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        decay = self.decay(self.optimization_step)
        for averaged, current in zip(self.averaged.parameters(), model.parameters(), strict=True):
            if current.requires_grad:
                averaged.lerp_(current, 1.0 - decay)
            else:
                averaged.copy_(current)
        for averaged, current in zip(self.averaged.buffers(), model.buffers(), strict=True):
            averaged.copy_(current)
        self.optimization_step += 1

    def state_dict(self) -> dict:
        return {"model": self.averaged.state_dict(), "optimization_step": self.optimization_step}

    def load_state_dict(self, state: dict) -> None:
        self.averaged.load_state_dict(state["model"])
        self.optimization_step = int(state["optimization_step"])
