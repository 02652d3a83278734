"""The critic V_alpha(plan) -> normalised discounted return from k (paper eq. for L_critic).

It reads the whole normalised state window. An MLP over the flattened plan keeps selection cheap:
one critic evaluation costs a small fraction of one denoiser evaluation, so it barely dents the
CTP-versus-diffusion latency ratio.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from ctp.nets.mlp import MLP


class Critic(nn.Module):
    """V(x): plans (B, H, obs_dim) -> values (B,)."""

    def __init__(self, obs_dim: int, horizon: int, hidden: int = 256, layers: int = 2):
        super().__init__()
        self.mlp = MLP(horizon * obs_dim, [hidden] * layers, 1)

    def forward(self, plan: Tensor) -> Tensor:
        B = plan.shape[0]
        return self.mlp(plan.reshape(B, -1))[:, 0]  # (B, H * D) -> (B,)


def critic_loss(model: Critic, plan: Tensor, returns: Tensor, expectile: float = 0.5) -> Tensor:
    """2 |tau - 1(R_k < V)| (V(x_0) - R_k)^2 per sample, (B,), with R_k normalised and tau =
    `expectile`. tau = 0.5 is the paper's (V - R_k)^2; tau > 0.5 weighs returns above V more, so
    V fits an upper expectile of the returns of similar plans (the paper's outlook, IQL's loss)."""
    u = returns - model(plan)  # (B,)
    weight = torch.where(u < 0, 1.0 - expectile, expectile)
    return 2.0 * weight * u**2
