"""EDM preconditioning (Karras et al. 2022, Table 1) around a plan backbone.

Symbols: sigma (noise level, = t), sigma_data, sigma_min (= epsilon), c_skip, c_out, c_in,
c_noise, F_x (raw network output), D_x (denoised plan).

Two scalings are offered. "edm" is EDM's c_skip = sigma_data^2 / (sigma^2 + sigma_data^2). The
paper asks for c_skip(eps) = 1 and c_out(eps) = 0 exactly, which holds for the consistency-model
"boundary" scalings (c_skip with sigma - sigma_min, c_out with the factor sigma - sigma_min); this
is the default (docs/choices.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from torch import Tensor, nn

from ctp.conditioning import Condition, inpaint, network_input

Scalings = Literal["boundary", "edm"]


@dataclass(frozen=True)
class EDMConfig:
    """Noise levels and scalings shared by the teacher, the student and every sampler."""

    sigma_min: float = 0.002
    """epsilon, the smallest noise level (paper: 0.002)."""
    sigma_max: float = 80.0
    """t_N, the largest noise level (paper: 80)."""
    sigma_data: float = 0.5
    """Standard deviation of the normalised data (0.5 for min-max data in [-1, 1], as in CP)."""
    rho: float = 7.0
    """Karras grid curvature (paper: 7)."""
    P_mean: float = -1.2
    """Mean of log(sigma) in the teacher's log-normal training distribution."""
    P_std: float = 1.2
    """Standard deviation of log(sigma) in the teacher's training distribution."""
    high_noise_fraction: float = 0.0
    """Share of teacher sigmas drawn from the Karras map of U[0, 0.7] instead (0: EDM, the paper)."""
    scalings: Scalings = "boundary"
    """c_skip/c_out: "boundary" (exact c_skip(eps)=1, c_out(eps)=0, the paper's text) or "edm"."""
    clip_denoised: bool = True
    """Samplers clamp denoised plans to [-1, 1] (right for min-max normalised data)."""


def edm_scalings(sigma: Tensor, cfg: EDMConfig) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """c_skip, c_out, c_in, c_noise for noise levels sigma (any shape)."""
    sd = cfg.sigma_data
    if cfg.scalings == "boundary":
        c_skip = sd**2 / ((sigma - cfg.sigma_min) ** 2 + sd**2)
        c_out = (sigma - cfg.sigma_min) * sd / (sigma**2 + sd**2).sqrt()
    else:
        c_skip = sd**2 / (sigma**2 + sd**2)
        c_out = sigma * sd / (sigma**2 + sd**2).sqrt()
    c_in = 1 / (sigma**2 + sd**2).sqrt()
    return c_skip, c_out, c_in, edm_c_noise(sigma)


def edm_c_noise(sigma: Tensor) -> Tensor:
    """EDM's noise conditioning c_noise(sigma) = ln(sigma) / 4, the backbone's time input."""
    return sigma.log() / 4


def edm_loss_weight(sigma: Tensor, cfg: EDMConfig) -> Tensor:
    """EDM's lambda(sigma) = (sigma^2 + sigma_data^2) / (sigma * sigma_data)^2."""
    sd = cfg.sigma_data
    return (sigma**2 + sd**2) / (sigma * sd) ** 2


class EDMPrecond(nn.Module):
    """D_phi(x_t, t) = c_skip(t) x_t + c_out(t) F_phi(c_in(t) x_t, c_noise(t)), first state inpainted."""

    def __init__(self, net: nn.Module, cfg: EDMConfig):
        super().__init__()
        self.net, self.cfg = net, cfg

    def forward(self, x: Tensor, sigma: Tensor, cond: Condition | None = None) -> Tensor:
        """x (B, H, obs_dim), sigma (B,) -> D_x (B, H, obs_dim)."""
        x = inpaint(x, cond)
        c_skip, c_out, c_in, c_noise = (c[:, None, None] for c in edm_scalings(sigma, self.cfg))
        first = None if cond is None else cond.first
        F_x = self.net(network_input(x, c_in, cond), c_noise[:, 0, 0], None, first)
        D_x = c_skip * x + c_out * F_x
        return inpaint(D_x, cond)
