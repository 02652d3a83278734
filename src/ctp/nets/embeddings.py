"""Noise-level embeddings: a scalar per sample -> a feature vector."""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn


class FourierEmbedding(nn.Module):
    """Sinusoidal features of a scalar c_noise, followed by a two-layer MLP.

    Input (B,) -> output (B, dim).
    """

    def __init__(self, dim: int, *, num_freqs: int = 64, max_period: float = 10_000.0):
        super().__init__()
        half = num_freqs // 2
        freqs = torch.exp(-math.log(max_period) * torch.arange(half) / half)
        self.register_buffer("freqs", freqs, persistent=False)
        self.mlp = nn.Sequential(nn.Linear(2 * half, dim), nn.SiLU(), nn.Linear(dim, dim))

    def forward(self, c_noise: Tensor) -> Tensor:
        # Scale so that c_noise = ln(sigma) / 4 in [-1.6, 1.1] spans many periods.
        args = 1000.0 * c_noise[:, None].float() * self.freqs[None]  # (B, num_freqs / 2)
        return self.mlp(torch.cat([args.cos(), args.sin()], dim=-1))  # (B, dim)
