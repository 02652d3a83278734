"""Exponential moving averages of weights."""

from __future__ import annotations

import math

import torch
from torch import nn


@torch.no_grad()
def ema_update(target: nn.Module, online: nn.Module, mu: float) -> None:
    """target <- mu * target + (1 - mu) * online, parameter by parameter (buffers copied)."""
    for p_t, p_o in zip(target.parameters(), online.parameters(), strict=True):
        p_t.lerp_(p_o, 1.0 - mu)
    for b_t, b_o in zip(target.buffers(), online.buffers(), strict=True):
        b_t.copy_(b_o)


def ema_decay(step: int, mu: float, rampup: float) -> float:
    """The decay to use after `step` updates: mu, with EDM's ramp-up for young averages.

    EDM (training_loop.py) lets the EMA half-life grow as `rampup` times the steps taken so far
    until it reaches the half-life of mu; without it an average over a short run is dominated by
    its initial weights. rampup = 0 returns mu.
    """
    if rampup <= 0 or mu <= 0:
        return mu
    halflife = math.log(0.5) / math.log(mu)  # steps for mu^n = 1/2
    halflife = min(halflife, rampup * (step + 1))
    return 0.5 ** (1.0 / max(halflife, 1e-8))


def frozen_copy(module: nn.Module) -> nn.Module:
    """A deep copy with requires_grad False everywhere: a stop-gradient target."""
    import copy

    clone = copy.deepcopy(module)
    clone.requires_grad_(False)
    return clone
