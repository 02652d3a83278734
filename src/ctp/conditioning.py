"""Inpainting of known states into a plan: the one conditioning rule every model and sampler uses.

A plan x has shape (B, H, obs_dim). The current state s_k is written into index 0 of every noisy
input, every model output and every sampler step (the convention of Diffuser, Decision Diffuser,
CP and DV). With the optional goal switch, a goal state is written into index H - 1 as well.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor


@dataclass(frozen=True)
class Condition:
    """Known states of a plan: first (B, obs_dim) at index 0, optional last (B, obs_dim) at H - 1."""

    first: Tensor
    last: Tensor | None = None

    def repeat(self, n: int) -> Condition:
        """Each row repeated n times in a row: (B, D) -> (B * n, D), matching candidate batches."""
        last = None if self.last is None else self.last.repeat_interleave(n, dim=0)
        return Condition(self.first.repeat_interleave(n, dim=0), last)

    def rows(self, r: slice) -> Condition:
        """The rows r of a batch's condition, as x[r] takes them of the plans."""
        return Condition(self.first[r], None if self.last is None else self.last[r])


def inpaint(x: Tensor, cond: Condition | None) -> Tensor:
    """x with the known states written in (out of place), shape (B, H, obs_dim)."""
    if cond is None:
        return x
    x = x.clone()
    x[:, 0] = cond.first
    if cond.last is not None:
        x[:, -1] = cond.last
    return x


def network_input(x: Tensor, c_in: Tensor, cond: Condition | None) -> Tensor:
    """c_in * x for the backbone, with the known states at data scale.

    With noise levels up to sigma_max = 80, c_in = 1 / sqrt(sigma^2 + sigma_data^2) would shrink
    an inpainted state by up to 160x, so the network could hardly read the condition at high
    noise. Known states therefore enter unscaled (docs/choices.md).
    c_in: (B, 1, 1). Returns (B, H, D).
    """
    scaled = c_in * x
    if cond is None:
        return scaled
    return inpaint(scaled, cond)


def free_mask(horizon: int, cond: Condition | None, *, device=None) -> Tensor:
    """(1, H, 1) weights: 0 on the indices `cond` inpaints (no loss there), 1 elsewhere."""
    mask = torch.ones(1, horizon, 1, device=device)
    if cond is not None:
        mask[:, 0] = 0.0
        if cond.last is not None:
            mask[:, -1] = 0.0
    return mask
