"""The critic V_alpha(plan) -> normalised discounted return from k (paper eq. for L_critic).

It reads the whole normalised state window. An MLP over the flattened plan keeps selection cheap:
one critic evaluation costs a small fraction of one denoiser evaluation, so it barely dents the
CTP-versus-diffusion latency ratio.
"""

from __future__ import annotations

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


def critic_loss(model: Critic, plan: Tensor, returns: Tensor) -> Tensor:
    """(V(x_0) - R_k)^2 per sample, (B,), with R_k normalised."""
    return (model(plan) - returns) ** 2
