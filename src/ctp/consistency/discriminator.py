"""A discriminator d_eta over normalised state plans for the CTM GAN loss.

The paper's image discriminator (frozen ImageNet features) does not transfer to trajectories.
This one sees the plan's states and their first differences (the motion between planned states),
flattened, through an MLP: a plan that moves in ways the data never does is easy to flag.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from ctp.nets.mlp import MLP


class PlanDiscriminator(nn.Module):
    """d_eta(x): plans (B, H, obs_dim) -> logits (B,)."""

    def __init__(self, obs_dim: int, horizon: int, hidden: int = 256):
        super().__init__()
        self.mlp = MLP((2 * horizon - 1) * obs_dim, [hidden, hidden], 1)

    def forward(self, x: Tensor) -> Tensor:
        B = x.shape[0]
        motion = x[:, 1:] - x[:, :-1]  # (B, H - 1, obs_dim)
        features = torch.cat([x.reshape(B, -1), motion.reshape(B, -1)], dim=-1)  # (B, (2H-1) D)
        return self.mlp(features)[:, 0]
