"""The DCP / TAX-Pose Transformer the authors use to let two token streams attend.

Tokens here are the T observation frames of one stream (one global vector per frame), not
points. One encoder block and one decoder block, pre-norm residual sublayers, a final norm after
each stack, no positional encoding, dropout off (the authors' effective setting).
"""

from __future__ import annotations

import math

import torch
from torch import nn

LAYER_NORM_EPS = 1e-6


class StdLayerNorm(nn.Module):
    """DCP's LayerNorm: gamma * (x - mean) / (std + eps) + beta with the *unbiased* std.

    It differs from nn.LayerNorm (biased variance, eps inside the square root); kept because the
    authors' pretrained weights were trained with it.
    """

    def __init__(self, features: int) -> None:
        super().__init__()
        self.gain = nn.Parameter(torch.ones(features))
        self.bias = nn.Parameter(torch.zeros(features))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        mean = x.mean(dim=-1, keepdim=True)
        centred = x - mean
        # Written out (rather than torch.std) so the exported graph is plain arithmetic.
        unbiased_var = (centred * centred).sum(dim=-1, keepdim=True) / (x.shape[-1] - 1)
        return self.gain * centred / (torch.sqrt(unbiased_var) + LAYER_NORM_EPS) + self.bias


class MultiHeadAttention(nn.Module):
    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        self.heads = heads
        self.head_dim = dim // heads
        self.query = nn.Linear(dim, dim)
        self.key = nn.Linear(dim, dim)
        self.value = nn.Linear(dim, dim)
        self.out = nn.Linear(dim, dim)

    def forward(self, query: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        B, Tq, D = query.shape
        Tk = context.shape[1]
        q = self.query(query).view(B, Tq, self.heads, self.head_dim).transpose(1, 2)
        k = self.key(context).view(B, Tk, self.heads, self.head_dim).transpose(1, 2)
        v = self.value(context).view(B, Tk, self.heads, self.head_dim).transpose(1, 2)
        weights = torch.softmax(q @ k.transpose(-2, -1) / math.sqrt(self.head_dim), dim=-1)
        mixed = (weights @ v).transpose(1, 2).reshape(B, Tq, D)
        return self.out(mixed)


class FeedForward(nn.Module):
    def __init__(self, dim: int, hidden: int) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(dim, hidden), nn.ReLU(), nn.Linear(hidden, dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class EncoderBlock(nn.Module):
    def __init__(self, dim: int, heads: int, ff_dim: int) -> None:
        super().__init__()
        self.self_attention_norm = StdLayerNorm(dim)
        self.self_attention = MultiHeadAttention(dim, heads)
        self.feed_forward_norm = StdLayerNorm(dim)
        self.feed_forward = FeedForward(dim, ff_dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        normed = self.self_attention_norm(x)
        x = x + self.self_attention(normed, normed)
        return x + self.feed_forward(self.feed_forward_norm(x))


class DecoderBlock(nn.Module):
    def __init__(self, dim: int, heads: int, ff_dim: int) -> None:
        super().__init__()
        self.self_attention_norm = StdLayerNorm(dim)
        self.self_attention = MultiHeadAttention(dim, heads)
        self.cross_attention_norm = StdLayerNorm(dim)
        self.cross_attention = MultiHeadAttention(dim, heads)
        self.feed_forward_norm = StdLayerNorm(dim)
        self.feed_forward = FeedForward(dim, ff_dim)

    def forward(self, x: torch.Tensor, memory: torch.Tensor) -> torch.Tensor:
        normed = self.self_attention_norm(x)
        x = x + self.self_attention(normed, normed)
        x = x + self.cross_attention(self.cross_attention_norm(x), memory)
        return x + self.feed_forward(self.feed_forward_norm(x))


class CrossTransformer(nn.Module):
    """T(query, context): encode `context`, decode `query` against it; returns query-shaped.

    The authors use it as a residual: robot_tf = robot + T(robot, object).
    """

    def __init__(self, dim: int, heads: int, ff_dim: int) -> None:
        super().__init__()
        self.encoder_block = EncoderBlock(dim, heads, ff_dim)
        self.encoder_norm = StdLayerNorm(dim)
        self.decoder_block = DecoderBlock(dim, heads, ff_dim)
        self.decoder_norm = StdLayerNorm(dim)

    def forward(self, query: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        memory = self.encoder_norm(self.encoder_block(context))
        return self.decoder_norm(self.decoder_block(query, memory))
