"""The distillation gap on closed-form Gaussian plans: an exact ODE jump and Euler's one step."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch
from torch import nn

from ctp.eval.distillation import free_states, plan_gaps
from helpers import tiny_models

C = 0.2
"""Every state coordinate of the data is N(0, C^2), independently."""


class GaussianDenoiser(nn.Module):
    """The exact denoiser of N(0, C^2) data: D(x, sigma) = C^2 / (C^2 + sigma^2) x."""

    def forward(self, x, sigma, cond=None):
        return C**2 / (C**2 + sigma[:, None, None] ** 2) * x


class ExactJump(nn.Module):
    """The exact probability-flow jump of N(0, C^2) data: G(x, t, s) = sqrt((C^2 + s^2) /
    (C^2 + t^2)) x, a student that has distilled the teacher's ODE perfectly."""

    def forward(self, x, t, s, cond=None):
        return torch.sqrt((C**2 + s**2) / (C**2 + t**2))[:, None, None] * x


@pytest.fixture
def gaussian_models():
    models = tiny_models()
    return dataclasses.replace(models, teacher=GaussianDenoiser(), student=ExactJump())


def test_free_states_leave_out_the_inpainted_ends():
    assert free_states(8, goal_inpainted=True) == slice(1, 7)
    assert free_states(8, goal_inpainted=False) == slice(1, 8)


def test_heun_sits_on_the_exact_jump_and_euler_one_step_misses_it_by_the_closed_form(
    gaussian_models,
):
    cfg = gaussian_models.config
    starts = np.array([[1.0, 1.0, 0.0, 0.0], [2.0, 1.0, 0.5, -0.5], [1.0, 2.0, 0.0, 0.1]])
    candidates, seed = 16, 3
    gaps = plan_gaps(
        gaussian_models,
        starts,
        [("ctm", 1), ("diffusion", 1), ("diffusion", 40)],
        reference=("ctm", 1),
        candidates=candidates,
        seed=seed,
    )
    assert gaps["ctm-1"] == {"gap": 0.0, "position_gap": 0.0}
    # Heun with 40 steps lands where the exact jump lands, up to its own error.
    assert gaps["diffusion-40"]["gap"] < 0.02 * C
    # Euler from T to 0 returns D(x_T, T) = C^2 / (C^2 + T^2) x_T; the ODE's end at sigma_min
    # is sqrt((C^2 + sigma_min^2) / (C^2 + T^2)) x_T: the gap is their difference times the
    # RMS of the free entries of the planners' noise x_T = T eps (eps from the per-row seeds).
    T, lo = cfg.edm.sigma_max, cfg.edm.sigma_min
    H, D = cfg.data.horizon, gaussian_models.obs_dim
    eps = torch.stack(
        [
            torch.randn((candidates, H, D), generator=torch.Generator().manual_seed(seed + i))
            for i in range(len(starts))
        ]
    )[:, :, free_states(H, cfg.data.goal_inpainting)]
    factor = math.sqrt((C**2 + lo**2) / (C**2 + T**2)) - C**2 / (C**2 + T**2)
    expected = factor * T * float(torch.sqrt((eps**2).mean()))
    assert gaps["diffusion-1"]["gap"] == pytest.approx(expected, rel=1e-3)
    assert gaps["diffusion-1"]["gap"] > 0.15
    assert gaps["diffusion-1"]["position_gap"] > 20 * gaps["diffusion-40"]["position_gap"]


def test_heun_closes_on_the_exact_jump_at_second_order(gaussian_models):
    starts = np.array([[1.0, 1.0, 0.0, 0.0], [2.0, 1.0, 0.5, -0.5]])
    gaps = plan_gaps(
        gaussian_models,
        starts,
        [("diffusion", 20), ("diffusion", 40)],
        reference=("ctm", 1),
        candidates=16,
    )
    ratio = gaps["diffusion-20"]["gap"] / gaps["diffusion-40"]["gap"]
    assert 3.5 < ratio < 5.5  # 2^2 = 4 for a second-order solver
