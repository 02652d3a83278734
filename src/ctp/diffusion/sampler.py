"""Noise grids and the second-order Heun probability-flow solver over any denoiser.

The probability-flow ODE is dx/dt = (x - D(x, t)) / t (paper eq. for the Solver). A denoiser is any
callable D(x (B, H, D), sigma (B,), cond) -> (B, H, D).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor

from ctp.conditioning import Condition, inpaint

Denoiser = Callable[[Tensor, Tensor, Condition | None], Tensor]


def karras_sigmas(
    n: int,
    sigma_min: float,
    sigma_max: float,
    rho: float = 7.0,
    *,
    device=None,
    dtype: torch.dtype = torch.float32,
) -> Tensor:
    """The Karras grid of n points from sigma_max down to sigma_min (paper eq. for t_i), (n,)."""
    if n == 1:
        return torch.tensor([sigma_max], device=device, dtype=dtype)
    i = torch.arange(n, device=device, dtype=torch.float64)
    lo, hi = sigma_min ** (1 / rho), sigma_max ** (1 / rho)
    return ((hi + i / (n - 1) * (lo - hi)) ** rho).to(dtype)


def uniform_sigmas(n: int, sigma_min: float, sigma_max: float, *, device=None) -> Tensor:
    """The paper's inference schedule t_n = (n / N) t_N with t_0 = epsilon, descending, (n,)."""
    steps = n - 1
    t = torch.tensor(
        [sigma_max * k / steps for k in range(steps, 0, -1)] + [sigma_min], dtype=torch.float64
    )
    return t.float().to(device)


def heun_solve(
    denoiser: Denoiser,
    x: Tensor,
    sigmas: Tensor,
    cond: Condition | None = None,
) -> Tensor:
    """Integrate the PF-ODE along sigmas with Heun's method.

    x: (B, H, D) at sigmas[..., 0]. sigmas: (K + 1,) shared, or (B, K + 1) per sample, descending.
    Every interval takes a Heun step (2 evaluations) except one that ends at sigma = 0, which takes
    an Euler step (EDM's rule), so a grid of K points plus a final 0 costs 2K - 1 evaluations.
    """
    B = x.shape[0]
    # Which intervals take a Heun step is read once from a CPU copy, so that sampling from a CPU
    # grid never waits on the device (and can be captured in a CUDA graph).
    grid = sigmas if sigmas.device.type == "cpu" else sigmas.detach().cpu()
    heun = (grid.reshape(-1, grid.shape[-1])[:, 1:] > 0).all(dim=0).tolist()
    sigmas = sigmas.to(x.device)
    if sigmas.ndim == 1:
        sigmas = sigmas[None].expand(B, -1)  # (B, K + 1)
    x = inpaint(x, cond)
    for i in range(sigmas.shape[1] - 1):
        t, u = sigmas[:, i], sigmas[:, i + 1]  # (B,)
        t_, u_ = t[:, None, None], u[:, None, None]
        d = (x - denoiser(x, t, cond)) / t_
        x_next = x + (u_ - t_) * d
        if heun[i]:
            d_next = (x_next - denoiser(x_next, u, cond)) / u_
            x_next = x + (u_ - t_) * (d + d_next) / 2
        x = inpaint(x_next, cond)
    return x


def heun_sample(
    denoiser: Denoiser,
    x_T: Tensor,
    steps: int,
    *,
    sigma_min: float,
    sigma_max: float,
    rho: float = 7.0,
    cond: Condition | None = None,
    clip: bool = False,
) -> Tensor:
    """EDM's deterministic sampler: `steps` Karras points from sigma_max to sigma_min, then 0.

    x_T: (B, H, D) drawn from N(0, sigma_max^2 I). Costs 2 * steps - 1 denoiser evaluations.
    With `clip`, every denoised estimate is clamped to [-1, 1].
    """
    grid = karras_sigmas(steps, sigma_min, sigma_max, rho)  # on the CPU: see heun_solve
    grid = torch.cat([grid, grid.new_zeros(1)])
    if clip:
        return heun_solve(lambda x, s, c: denoiser(x, s, c).clamp(-1, 1), x_T, grid, cond)
    return heun_solve(denoiser, x_T, grid, cond)
