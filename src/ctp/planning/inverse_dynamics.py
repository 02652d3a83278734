"""Inverse dynamics a_k = h_varphi(s_k, s_{k+M}) (paper eq. for L(varphi))."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from ctp.nets.mlp import MLP


class InverseDynamics(nn.Module):
    """h(s_k, s_{k+M}) -> a_k on normalised states and actions in [-1, 1] (tanh output)."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: int = 512, layers: int = 3):
        super().__init__()
        self.mlp = MLP(2 * obs_dim, [hidden] * layers, act_dim)

    def forward(self, s: Tensor, s_next: Tensor) -> Tensor:
        """s, s_next (B, obs_dim) -> a (B, act_dim)."""
        return torch.tanh(self.mlp(torch.cat([s, s_next], dim=-1)))


def inverse_dynamics_loss(model: InverseDynamics, s: Tensor, s_next: Tensor, a: Tensor) -> Tensor:
    """||a_k - h(s_k, s_{k+M})||^2 per sample, (B,)."""
    return ((model(s, s_next) - a) ** 2).sum(-1)
