"""EDM teacher math: scalings, the Heun solver against the exact Gaussian flow, a trained denoiser."""

import math

import pytest
import torch

from ctp.conditioning import Condition
from ctp.diffusion.loss import EDMLoss
from ctp.diffusion.precond import EDMConfig, EDMPrecond, edm_scalings
from ctp.diffusion.sampler import heun_sample, heun_solve, karras_sigmas
from ctp.nets.transformer import PlanTransformer, TransformerConfig


def ideal_denoiser(sigma_d: float):
    """For x_0 ~ N(0, sigma_d^2 I): E[x_0 | x_t] = x_t sigma_d^2 / (sigma^2 + sigma_d^2)."""

    def D(x, sigma, cond=None):
        return x * (sigma_d**2 / (sigma**2 + sigma_d**2))[:, None, None]

    return D


def exact_flow(x_t, t, u, sigma_d):
    return x_t * math.sqrt((u**2 + sigma_d**2) / (t**2 + sigma_d**2))


def test_boundary_scalings_hold_exactly_at_epsilon():
    cfg = EDMConfig(scalings="boundary")
    c_skip, c_out, _, _ = edm_scalings(torch.tensor([cfg.sigma_min]), cfg)
    assert float(c_skip) == 1.0
    assert float(c_out) == 0.0


def test_edm_scalings_match_karras_table():
    cfg = EDMConfig(scalings="edm", sigma_data=0.5)
    sigma = torch.tensor([0.3, 2.0])
    c_skip, c_out, c_in, c_noise = edm_scalings(sigma, cfg)
    torch.testing.assert_close(c_skip, 0.25 / (sigma**2 + 0.25))
    torch.testing.assert_close(c_out, sigma * 0.5 / (sigma**2 + 0.25).sqrt())
    torch.testing.assert_close(c_in, 1 / (sigma**2 + 0.25).sqrt())
    torch.testing.assert_close(c_noise, sigma.log() / 4)


def test_karras_grid_endpoints_and_order():
    grid = karras_sigmas(18, 0.002, 80.0, 7.0)
    assert grid.shape == (18,)
    assert float(grid[0]) == pytest.approx(80.0)
    assert float(grid[-1]) == pytest.approx(0.002)
    assert bool((grid[1:] < grid[:-1]).all())


def _flow_error(n: int, sigma_d: float) -> float:
    torch.manual_seed(0)
    x_T = 80.0 * torch.randn(16, 5, 3, dtype=torch.float64)
    grid = karras_sigmas(n, 0.002, 80.0, dtype=torch.float64)
    x_0 = heun_solve(ideal_denoiser(sigma_d), x_T, grid)
    expected = exact_flow(x_T, 80.0, 0.002, sigma_d)
    return float(((x_0 - expected).abs() / expected.abs()).max())


@pytest.mark.parametrize("sigma_d", [0.5, 1.3])
def test_heun_matches_exact_gaussian_flow(sigma_d):
    assert _flow_error(400, sigma_d) < 1e-4


def test_heun_converges_at_second_order():
    ratio = _flow_error(80, 0.5) / _flow_error(160, 0.5)
    assert 3.5 < ratio < 4.5


def test_heun_per_sample_intervals_match_exact_flow():
    torch.manual_seed(1)
    sigma_d = 0.5
    grid = karras_sigmas(401, 0.002, 80.0, dtype=torch.float64)
    starts = torch.tensor([0, 60, 150, 250])
    path = grid[starts[:, None] + torch.arange(101)]  # (B, 101): a hundred Heun steps each
    x_t = torch.randn(4, 2, 2, dtype=torch.float64) * path[:, 0, None, None]
    x_u = heun_solve(ideal_denoiser(sigma_d), x_t, path)
    for b in range(4):
        t, u = float(path[b, 0]), float(path[b, -1])
        assert torch.allclose(x_u[b], exact_flow(x_t[b], t, u, sigma_d), rtol=1e-4)


def test_two_heun_steps_leave_half_the_noise_even_with_the_exact_denoiser():
    # With K = 2 the one Heun interval runs from 80 to 0.002: the trapezoid averages the slope
    # at 80 (about x / 80) with the one at 0.002 on the nearly clean Euler estimate (about 0),
    # so x_0 is about x_T / 2. One Euler step (K = 1) gives the posterior mean instead, and 20
    # steps the data's spread: the diffusion baseline's collapse at K = 2 is the solver's.
    sigma_d = 0.5
    x_T = 80.0 * torch.randn(4096, 1, 1, generator=torch.Generator().manual_seed(0))
    spread = {
        K: float(
            heun_sample(ideal_denoiser(sigma_d), x_T, K, sigma_min=0.002, sigma_max=80.0).std()
        )
        for K in (1, 2, 20)
    }
    assert spread[2] == pytest.approx(float(x_T.std()) / 2, rel=1e-3)
    assert spread[1] < 0.01
    assert spread[20] == pytest.approx(sigma_d, rel=0.1)


def test_heun_sample_costs_two_k_minus_one_evaluations():
    calls = []

    def D(x, sigma, cond=None):
        calls.append(1)
        return torch.zeros_like(x)

    heun_sample(D, torch.randn(2, 3, 1), 20, sigma_min=0.002, sigma_max=80.0)
    assert len(calls) == 39


def test_teacher_output_keeps_the_conditioning_state():
    cfg = EDMConfig()
    net = PlanTransformer(3, 6, TransformerConfig(d_model=16, heads=2, depth=1), s_embedding=False)
    with torch.no_grad():
        net.output.weight.normal_()
    teacher = EDMPrecond(net, cfg)
    first = torch.randn(4, 3)
    out = teacher(torch.randn(4, 6, 3) * 5, torch.full((4,), 5.0), Condition(first))
    assert torch.equal(out[:, 0], first)


def test_teacher_trained_on_gaussian_data_approaches_ideal_denoiser():
    torch.manual_seed(0)
    sigma_d, H, D = 0.5, 4, 2
    cfg = EDMConfig(sigma_data=sigma_d)
    net = PlanTransformer(D, H, TransformerConfig(d_model=32, heads=2, depth=1), s_embedding=False)
    teacher = EDMPrecond(net, cfg)
    opt = torch.optim.Adam(teacher.parameters(), lr=2e-3)
    loss_fn = EDMLoss()
    gen = torch.Generator().manual_seed(0)
    for _ in range(400):
        x0 = sigma_d * torch.randn(256, H, D, generator=gen)
        loss = loss_fn(teacher, x0, None, generator=gen).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    ideal = ideal_denoiser(sigma_d)
    errors, baseline = [], []
    with torch.no_grad():
        for sigma in (0.2, 0.5, 1.0, 3.0):
            x0 = sigma_d * torch.randn(2048, H, D, generator=gen)
            x = x0 + sigma * torch.randn(x0.shape, generator=gen)
            s = torch.full((2048,), sigma)
            target = ideal(x, s)
            errors.append(float(((teacher(x, s) - target) ** 2).mean()))
            baseline.append(float(((x - target) ** 2).mean()))
    # Learned denoiser is much closer to the ideal one than the identity is.
    for err, base in zip(errors, baseline, strict=True):
        assert err < 0.05 * base
