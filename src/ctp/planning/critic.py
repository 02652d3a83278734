"""The critic V_alpha(plan) -> normalised discounted return from k (paper eq. for L_critic).

It reads the whole normalised state window. An MLP over the flattened plan keeps selection cheap:
one critic evaluation costs a small fraction of one denoiser evaluation, so it barely dents the
CTP-versus-diffusion latency ratio.

`CriticEnsemble` is K such MLPs from K initialisations, fitted on the same batches and evaluated
as one batched matmul per layer. The planner can rank plans by a pessimistic score
mean_k V_k - beta * std_k V_k (`selection_values`), the members' spread standing for how far a
plan is from those the critics were fitted on; what it changed on Maze2D Large is measured in
docs/choices.md ("The Large critic's choice, measured").
"""

from __future__ import annotations

import math
from itertools import pairwise

import torch
import torch.nn.functional as F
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


class CriticEnsemble(nn.Module):
    """K critics V_1..V_K: plans (B, H, obs_dim) -> every member's value (K, B).

    Each layer holds all K members' weights, (K, in, out), initialised per member as
    nn.Linear initialises (uniform in +-1/sqrt(in)), with the same Mish between layers as `Critic`.
    """

    def __init__(
        self, obs_dim: int, horizon: int, hidden: int = 256, layers: int = 2, members: int = 5
    ):
        super().__init__()
        if members < 2:
            raise ValueError(f"a critic ensemble needs at least 2 members, got {members}")
        widths = [horizon * obs_dim] + [hidden] * layers + [1]
        bound = [1.0 / math.sqrt(w) for w in widths[:-1]]
        self.weights = nn.ParameterList(
            nn.Parameter(torch.empty(members, i, o).uniform_(-b, b))
            for (i, o), b in zip(pairwise(widths), bound, strict=True)
        )
        self.biases = nn.ParameterList(
            nn.Parameter(torch.empty(members, 1, o).uniform_(-b, b))
            for (_, o), b in zip(pairwise(widths), bound, strict=True)
        )

    def forward(self, plan: Tensor) -> Tensor:
        K, B = self.weights[0].shape[0], plan.shape[0]
        h = plan.reshape(1, B, -1).expand(K, B, -1)  # (K, B, H * D)
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            h = torch.baddbmm(b, h, w)  # (K, B, in) @ (K, in, out) + (K, 1, out)
            if i < last:
                h = F.mish(h)
        return h[..., 0]  # (K, B, 1) -> (K, B)


def member_values(critic: nn.Module, plan: Tensor) -> Tensor:
    """(B, H, D) -> (K, B): a `Critic`'s values as one member (K = 1), or an ensemble's."""
    v = critic(plan)
    return v[None] if v.dim() == 1 else v


def selection_values(critic: nn.Module, plan: Tensor, pessimism: float) -> Tensor:
    """The planner's score of each plan, (B, H, D) -> (B,): V(x) for one critic; for an
    ensemble, mean_k V_k(x) - pessimism * std_k V_k(x) (std over the K members, unbiased)."""
    v = critic(plan)  # (B,) for one critic, (K, B) for an ensemble
    if v.dim() == 1:
        return v
    if pessimism == 0.0:
        return v.mean(dim=0)
    return v.mean(dim=0) - pessimism * v.std(dim=0)


def critic_loss(model: nn.Module, plan: Tensor, returns: Tensor, expectile: float = 0.5) -> Tensor:
    """2 |tau - 1(R_k < V)| (V(x_0) - R_k)^2 per sample, (B,), with R_k normalised and tau =
    `expectile`, averaged over an ensemble's members (each fits R_k on its own). tau = 0.5 is
    the paper's (V - R_k)^2; tau > 0.5 weighs returns above V more, so V fits an upper
    expectile of the returns of similar plans (the paper's outlook, IQL's loss)."""
    u = returns[None] - member_values(model, plan)  # (K, B)
    weight = torch.where(u < 0, 1.0 - expectile, expectile)
    return (2.0 * weight * u**2).mean(dim=0)
