"""The teacher's denoising loss (paper eq. for L(phi)), with EDM's log-normal sigma and weighting."""

from __future__ import annotations

import torch
from torch import Tensor

from ctp.conditioning import Condition, free_mask, inpaint
from ctp.diffusion.precond import EDMConfig, EDMPrecond, edm_loss_weight


def sample_sigma(
    B: int, cfg: EDMConfig, high_fraction: float, generator: torch.Generator | None
) -> Tensor:
    """Training noise levels (B,): log-normal(P_mean, P_std^2), and with probability
    `high_fraction` instead the Karras map of xi ~ U[0, 0.7], i.e. the high-noise part of the grid
    (the CTM reference's half-log-normal, half-uniform sampler). Drawn on the CPU generator."""
    lognormal = (torch.randn(B, generator=generator) * cfg.P_std + cfg.P_mean).exp()
    if high_fraction <= 0:
        return lognormal
    xi = torch.rand(B, generator=generator) * 0.7
    lo, hi = cfg.sigma_min ** (1 / cfg.rho), cfg.sigma_max ** (1 / cfg.rho)
    high = (hi + xi * (lo - hi)) ** cfg.rho
    return torch.where(torch.rand(B, generator=generator) < high_fraction, high, lognormal)


class EDMLoss:
    """lambda(sigma) * ||D_phi(x_0 + sigma n, sigma) - x_0||^2, sigma from `sample_sigma`.

    Returns the unreduced loss (B, H, obs_dim), zero on inpainted indices; the trainer reduces it.
    """

    def __call__(
        self,
        model: EDMPrecond,
        x0: Tensor,
        cond: Condition | None,
        *,
        generator: torch.Generator | None = None,
    ) -> Tensor:
        cfg = model.cfg
        B, H, _ = x0.shape
        # Draw on the CPU generator so runs are reproducible on every device.
        sigma = sample_sigma(B, cfg, cfg.high_noise_fraction, generator).to(x0.device)
        noise = torch.randn(x0.shape, generator=generator).to(x0.device)
        x_t = inpaint(x0 + sigma[:, None, None] * noise, cond)
        D_x = model(x_t, sigma, cond)
        weight = edm_loss_weight(sigma, cfg)[:, None, None]  # (B, 1, 1)
        mask = free_mask(H, cond, device=x0.device)  # (1, H, 1)
        return weight * mask * (D_x - x0) ** 2
