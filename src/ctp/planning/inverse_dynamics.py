"""Inverse dynamics a_k = h_varphi(s_k, s_{k+M}) (paper eq. for L(varphi))."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from ctp.errors import CTPError
from ctp.nets.mlp import MLP


class InverseDynamics(nn.Module):
    """h(s_k, s_{k+M}) -> a_k on normalised states and actions in [-1, 1] (tanh output).

    relative: the first `relative` state dimensions (a maze's x, y) enter as the displacement
    s_{k+M} - s_k only, and s_k's own are dropped, so the network cannot key on where in the
    maze it is (DV's `rebase_policy` for Maze2D and AntMaze; 0 feeds both states whole).
    target_dims: read only the first `target_dims` dimensions of s_{k+M} (Maze2D's 2: where
    the plan goes, not how fast it says the ball is moving there; 0 reads all of it).
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        hidden: int = 512,
        layers: int = 3,
        relative: int = 0,
        target_dims: int = 0,
    ):
        super().__init__()
        target = target_dims or obs_dim
        if not 0 <= relative <= target <= obs_dim:
            raise CTPError(
                "the inverse dynamics needs 0 <= relative <= target dims <= "
                f"{obs_dim} (the state's dimensions), got relative {relative}, "
                f"target dims {target_dims}"
            )
        self.relative, self.target_dims = relative, target
        self.mlp = MLP(obs_dim - relative + target, [hidden] * layers, act_dim)

    def inputs(self, s: Tensor, s_next: Tensor) -> Tensor:
        """s, s_next (B, obs_dim) -> the MLP's input (B, obs_dim - relative + target dims)."""
        r, target = self.relative, s_next[..., : self.target_dims]  # (B, target dims)
        if r == 0:
            return torch.cat([s, target], dim=-1)
        shift = target[..., :r] - s[..., :r]  # (B, r)
        return torch.cat([s[..., r:], shift, target[..., r:]], dim=-1)

    def forward(self, s: Tensor, s_next: Tensor) -> Tensor:
        """s, s_next (B, obs_dim) -> a (B, act_dim)."""
        return torch.tanh(self.mlp(self.inputs(s, s_next)))


def inverse_dynamics_loss(
    model: InverseDynamics,
    s: Tensor,
    s_next: Tensor,
    a: Tensor,
    noise: float = 0.0,
    generator: torch.Generator | None = None,
) -> Tensor:
    """||a_k - h(s_k, s_{k+M} + noise * eps)||^2 per sample, (B,); eps ~ N(0, I).

    noise > 0 trains h on targets a little off the data, as a planner's s_{k+M} is.
    """
    if noise > 0:
        eps = torch.randn(s_next.shape, generator=generator).to(s_next)  # CPU draw, as elsewhere
        s_next = s_next + noise * eps
    return ((model(s, s_next) - a) ** 2).sum(-1)
