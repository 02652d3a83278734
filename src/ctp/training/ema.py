"""Exponential moving averages of weights."""

from __future__ import annotations

import torch
from torch import nn


@torch.no_grad()
def ema_update(target: nn.Module, online: nn.Module, mu: float) -> None:
    """target <- mu * target + (1 - mu) * online, parameter by parameter (buffers copied)."""
    for p_t, p_o in zip(target.parameters(), online.parameters(), strict=True):
        p_t.lerp_(p_o, 1.0 - mu)
    for b_t, b_o in zip(target.buffers(), online.buffers(), strict=True):
        b_t.copy_(b_o)


def frozen_copy(module: nn.Module) -> nn.Module:
    """A deep copy with requires_grad False everywhere: a stop-gradient target."""
    import copy

    clone = copy.deepcopy(module)
    clone.requires_grad_(False)
    return clone
