"""The student's losses: CTM (soft consistency), DSM and GAN (paper eqs. for L_CTM, L_DSM, L_GAN).

Symbols: t > u >= s on the discrete Karras grid (the paper writes w for s), x_t = x_0 + t eps,
G_theta the online student, G_sg the stop-gradient EMA target, D_phi the teacher.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import torch
from torch import Tensor
from torch.nn import functional as F

from ctp.conditioning import Condition, free_mask, inpaint
from ctp.consistency.precond import CTMPrecond
from ctp.diffusion.loss import sample_sigma
from ctp.diffusion.precond import EDMConfig, EDMPrecond, edm_loss_weight
from ctp.diffusion.sampler import heun_solve, karras_sigmas


@dataclass(frozen=True)
class CTMConfig:
    """Distillation settings for the CTM student."""

    num_bins: int = 40
    """N, points of the discrete Karras training grid (CTM reference: 18 CIFAR, 40 ImageNet)."""
    max_heun_steps: int = 39
    """K, the most teacher Heun steps between t and u (CTM reference: N - 1)."""
    heun_step_power: float = 1.0
    """p(k) proportional to k^power over k in 1..K (CTM reference 'weighted': 1.0)."""
    target_ema: float = 0.999
    """mu in sg(theta) <- mu sg(theta) + (1 - mu) theta (CTM reference fallback 0.999)."""
    target_inner: Literal["online", "ema"] = "online"
    """Weights for the target's inner jump G(x_u, u, s): online under no_grad (CTM reference) or EMA."""
    lambda_dsm: float = 1.0
    """lambda_DSM, the weight of the DSM loss (a fixed weight unless adaptive_dsm)."""
    adaptive_dsm: bool = False
    """Scale lambda_DSM by the gradient-norm ratio at the last layer (CTM reference default)."""
    lambda_gan: float = 1.0
    """lambda_GAN, the weight of the generator's GAN loss."""
    adaptive_gan: bool = True
    """Scale lambda_GAN by the gradient-norm ratio, clipped to [0.01, 10] (CTM reference)."""
    gan_start_step: int = 0
    """Student step at which the GAN phase begins (after a CTM + DSM warm phase); <0 disables."""
    disc_lr: float = 2e-3
    """Discriminator learning rate (CTM reference: RAdam 2e-3, betas (0.5, 0.9))."""
    dsm_high_noise_fraction: float = 0.5
    """Fraction of the DSM batch with sigma from the Karras map of U[0, 0.7] (rest log-normal)."""

    def __post_init__(self) -> None:
        if self.num_bins < 2:
            raise ValueError(f"num_bins={self.num_bins} must be at least 2")
        if not 1 <= self.max_heun_steps <= self.num_bins - 1:
            raise ValueError(f"max_heun_steps={self.max_heun_steps} must be in 1..num_bins-1")
        if not 0.0 <= self.target_ema < 1.0:
            raise ValueError(f"target_ema={self.target_ema} must be in [0, 1)")


@dataclass(frozen=True)
class CTMTimes:
    """Grid indices of one CTM draw: t, u = t + k, s in [u, N - 1], all (B,) long."""

    t: Tensor
    u: Tensor
    s: Tensor
    k: int


def sample_ctm_times(B: int, cfg: CTMConfig, generator: torch.Generator | None, device) -> CTMTimes:
    """Draw k once per iteration (p(k) ~ k^power), then t ~ U{0..N-1-k}, u = t + k, s ~ U{u..N-1}."""
    N, K = cfg.num_bins, cfg.max_heun_steps
    ks = torch.arange(1, K + 1, dtype=torch.float64)
    k = int(torch.multinomial(ks**cfg.heun_step_power, 1, generator=generator)) + 1
    t = torch.randint(0, N - k, (B,), generator=generator)
    u = t + k
    s = u + (torch.rand(B, generator=generator) * (N - u)).long().clamp(max=N - 1 - u)
    return CTMTimes(t.to(device), u.to(device), s.to(device), k)


class CTMLoss:
    """d(x_target, x_est) with x_est = G_sg(G_theta(x_t, t, s), s, sigma_min) and
    x_target = G_sg(G_sg'(Solver(x_t, t, u; phi), u, s), s, sigma_min), squared L2.

    Returns (loss (B, H, D) unreduced, x_est (B, H, D) with its graph for the GAN loss).
    The gradient reaches the student only through G_theta(x_t, t, s); the teacher and the target
    never get one (target parameters must have requires_grad False).
    """

    def __init__(self, cfg: CTMConfig, edm: EDMConfig):
        self.cfg, self.edm = cfg, edm
        self.grid = karras_sigmas(cfg.num_bins, edm.sigma_min, edm.sigma_max, edm.rho)

    def _draw(self, x0: Tensor, cond: Condition, generator: torch.Generator | None):
        """Times on the grid and the noisy plan x_t = x_0 + t eps (first state inpainted)."""
        grid = self.grid.to(x0.device)
        times = sample_ctm_times(x0.shape[0], self.cfg, generator, x0.device)
        noise = torch.randn(x0.shape, generator=generator).to(x0.device)
        x_t = inpaint(x0 + grid[times.t][:, None, None] * noise, cond)
        return grid, times, x_t

    def estimate(
        self,
        student: CTMPrecond,
        target: CTMPrecond,
        x0: Tensor,
        cond: Condition | None,
        *,
        generator: torch.Generator | None = None,
    ) -> Tensor:
        """x_est alone (for the discriminator's step), (B, H, D)."""
        grid, times, x_t = self._draw(x0, cond, generator)
        t, s = grid[times.t], grid[times.s]
        sigma_min = torch.full_like(t, self.edm.sigma_min)
        return target(student(x_t, t, s, cond), s, sigma_min, cond)

    def __call__(
        self,
        student: CTMPrecond,
        target: CTMPrecond,
        teacher: EDMPrecond,
        x0: Tensor,
        cond: Condition | None,
        *,
        generator: torch.Generator | None = None,
    ) -> tuple[Tensor, Tensor]:
        H = x0.shape[1]
        grid, times, x_t = self._draw(x0, cond, generator)
        t, u, s = grid[times.t], grid[times.u], grid[times.s]  # (B,)
        sigma_min = torch.full_like(t, self.edm.sigma_min)

        # Estimate: the student's jump t -> s, carried to sigma_min by the frozen target.
        x_est = target(student(x_t, t, s, cond), s, sigma_min, cond)

        # Target: the teacher's Heun solve t -> u, then jumps u -> s -> sigma_min, no gradient.
        with torch.no_grad():
            path = grid[times.t[:, None] + torch.arange(times.k + 1, device=x0.device)]  # (B, k+1)
            x_u = heun_solve(teacher, x_t, path, cond)
            inner = student if self.cfg.target_inner == "online" else target
            x_target = target(inner(x_u, u, s, cond), s, sigma_min, cond)

        mask = free_mask(H, cond, device=x0.device)
        return mask * (x_est - x_target) ** 2, x_est


class DSMLoss:
    """lambda(sigma) ||x_0 - g_theta(x_t, t, t)||^2 with sigma half log-normal, half high-noise.

    Returns the unreduced loss (B, H, D).
    """

    def __init__(self, cfg: CTMConfig, edm: EDMConfig):
        self.cfg, self.edm = cfg, edm

    def __call__(
        self,
        student: CTMPrecond,
        x0: Tensor,
        cond: Condition | None,
        *,
        generator: torch.Generator | None = None,
    ) -> Tensor:
        B, H, _ = x0.shape
        sigma = sample_sigma(B, self.edm, self.cfg.dsm_high_noise_fraction, generator).to(x0.device)
        noise = torch.randn(x0.shape, generator=generator).to(x0.device)
        x_t = inpaint(x0 + sigma[:, None, None] * noise, cond)
        g_x = student.g(x_t, sigma, sigma, cond)
        mask = free_mask(H, cond, device=x0.device)
        return edm_loss_weight(sigma, self.edm)[:, None, None] * mask * (g_x - x0) ** 2


def generator_gan_loss(d_fake: Tensor) -> Tensor:
    """The generator's hinge-GAN term, -d(x_est), per sample (B,)."""
    return -d_fake


def discriminator_hinge_loss(d_real: Tensor, d_fake: Tensor) -> Tensor:
    """The discriminator's hinge loss relu(1 - d(x_0)) + relu(1 + d(x_est)), per sample (B,)."""
    return F.relu(1 - d_real) + F.relu(1 + d_fake)


def adaptive_weight(
    main: Tensor,
    other: Tensor,
    last_layer: Tensor,
    *,
    lo: float,
    hi: float,
    reduce: Callable[[Tensor], Tensor] | None = None,
) -> Tensor:
    """||grad_last main|| / (||grad_last other|| + 1e-4), clamped to [lo, hi] and detached.

    `reduce` is applied to each last-layer gradient first (e.g. a mean over processes).
    """
    g_main = torch.autograd.grad(main, last_layer, retain_graph=True)[0]
    g_other = torch.autograd.grad(other, last_layer, retain_graph=True)[0]
    if reduce is not None:
        g_main, g_other = reduce(g_main), reduce(g_other)
    return (g_main.norm() / (g_other.norm() + 1e-4)).clamp(lo, hi).detach()
