"""Batches of normalised training windows, sampled on the training device."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from ctp.data.windows import JumpWindows


@dataclass(frozen=True)
class Batch:
    """states (B, H, D) = x_0; actions (B, A) = a_k; next_states (B, D) = s_{k+M}; returns (B,)."""

    states: Tensor
    actions: Tensor
    next_states: Tensor
    returns: Tensor


class WindowSampler:
    """Uniform draws over every window start, from arrays normalised once and kept on `device`."""

    def __init__(self, windows: JumpWindows, normalizers, device: torch.device, seed: int):
        self.windows, self.device = windows, device
        self.obs = torch.from_numpy(
            np.asarray(normalizers.states.normalize(windows.observations), np.float32)
        ).to(device)  # (N, D)
        self.act = torch.from_numpy(
            np.asarray(normalizers.actions.normalize(windows.actions), np.float32)
        ).to(device)  # (N, A)
        self.ret = torch.from_numpy(
            np.asarray(normalizers.normalize_returns(windows.returns), np.float32)
        ).to(device)  # (N,)
        self.last = torch.from_numpy(windows.episode_last).to(device)  # (N,)
        self.offsets = torch.arange(windows.horizon, device=device) * windows.stride  # (H,)
        self.rng = np.random.default_rng(seed)

    def sample(self, batch_size: int) -> Batch:
        """Windows at uniformly drawn starts; rows k + j M clipped to the episode's last row."""
        starts = torch.from_numpy(self.rng.integers(0, self.windows.num_windows, batch_size))
        starts = starts.to(self.device)  # (B,)
        rows = torch.minimum(starts[:, None] + self.offsets, self.last[starts][:, None])  # (B, H)
        B, H = rows.shape
        states = self.obs.index_select(0, rows.reshape(-1)).view(B, H, -1)  # (B, H, D)
        return Batch(states, self.act[starts], states[:, 1], self.ret[starts])
