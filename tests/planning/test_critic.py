"""The critic's loss: the paper's MSE at tau = 0.5, an expectile of the returns otherwise."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch
from torch import nn

from ctp.config import TrainConfig
from ctp.errors import CTPError
from ctp.models import read_run_config
from ctp.planning.critic import Critic, critic_loss
from ctp.training.batches import Batch
from ctp.training.stages import CriticStage
from helpers import tiny_config


class _Constant(nn.Module):
    """V(x) = c for every plan: fitting it finds the loss's statistic of the returns."""

    def __init__(self):
        super().__init__()
        self.c = nn.Parameter(torch.zeros(()))

    def forward(self, plan: torch.Tensor) -> torch.Tensor:
        return self.c.expand(plan.shape[0])


def _sample_expectile(x: np.ndarray, tau: float) -> float:
    """The m with tau sum_{x > m} (x - m) = (1 - tau) sum_{x < m} (m - x), by bisection."""
    lo, hi = float(x.min()), float(x.max())
    for _ in range(200):
        m = 0.5 * (lo + hi)
        above = tau * np.clip(x - m, 0, None).sum()
        below = (1 - tau) * np.clip(m - x, 0, None).sum()
        lo, hi = (m, hi) if above > below else (lo, m)
    return 0.5 * (lo + hi)


def _fit_constant(returns: torch.Tensor, tau: float) -> float:
    model = _Constant().double()
    plans = torch.zeros(len(returns), 2, 3, dtype=torch.float64)  # (B, H, D): not read
    opt = torch.optim.LBFGS(
        model.parameters(),
        max_iter=500,
        tolerance_grad=1e-14,
        tolerance_change=1e-16,
        line_search_fn="strong_wolfe",
    )

    def closure():
        opt.zero_grad()
        loss = critic_loss(model, plans, returns, tau).mean()
        loss.backward()
        return loss

    opt.step(closure)
    return model.c.item()


def test_tau_one_half_is_the_papers_squared_error():
    torch.manual_seed(0)
    critic = Critic(obs_dim=4, horizon=5, hidden=16, layers=2)
    plans, returns = torch.randn(32, 5, 4), torch.rand(32) * 2 - 1
    expected = (critic(plans) - returns) ** 2
    assert torch.allclose(critic_loss(critic, plans, returns), expected)
    assert torch.allclose(critic_loss(critic, plans, returns, 0.5), expected)


def test_the_asymmetry_weighs_returns_above_the_value_by_tau():
    model = _Constant()  # V = 0
    plans = torch.zeros(2, 2, 3)
    loss = critic_loss(model, plans, torch.tensor([1.0, -1.0]), 0.9)
    assert torch.allclose(loss, torch.tensor([1.8, 0.2]))  # 2 tau u^2 above, 2 (1 - tau) u^2 below


@pytest.mark.parametrize("tau", [0.1, 0.5, 0.7, 0.9])
def test_a_fitted_constant_is_the_returns_expectile(tau):
    g = torch.Generator().manual_seed(1)
    returns = torch.cat([torch.randn(300, generator=g), 3 + torch.rand(100, generator=g)]).double()
    fitted = _fit_constant(returns, tau)
    assert fitted == pytest.approx(_sample_expectile(returns.numpy(), tau), abs=1e-6)
    if tau == 0.5:
        assert fitted == pytest.approx(returns.mean().item(), abs=1e-6)


def test_the_expectile_grows_with_tau():
    g = torch.Generator().manual_seed(2)
    returns = torch.randn(500, generator=g).double()
    fits = [_fit_constant(returns, tau) for tau in (0.1, 0.5, 0.9)]
    assert fits[0] < fits[1] < fits[2]


class _FixedSampler:
    def __init__(self, batch: Batch):
        self.batch = batch

    def sample(self, n: int) -> Batch:
        return self.batch


@pytest.mark.parametrize("tau", [0.5, 0.9])
def test_the_critic_stage_trains_with_the_configured_tau(tau):
    cfg = tiny_config(8)
    cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, critic_expectile=tau))
    g = torch.Generator().manual_seed(3)
    states = torch.rand(8, cfg.data.horizon, 4, generator=g) * 2 - 1  # (B, H, D)
    returns = torch.rand(8, generator=g) * 2 - 1
    batch = Batch(states, torch.zeros(8, 2), states[:, 1], returns)
    torch.manual_seed(0)
    stage = CriticStage(cfg, _FixedSampler(batch), torch.device("cpu"), 4)
    expected = critic_loss(stage.model, states, returns, tau).mean().item()
    assert stage.step(0)["loss"] == pytest.approx(expected, rel=1e-6)


@pytest.mark.parametrize("tau", [0.0, 1.0, -0.2, 1.5])
def test_tau_outside_the_open_unit_interval_is_refused(tau):
    with pytest.raises(ValueError, match=f"critic_expectile={tau} must be in"):
        TrainConfig(critic_expectile=tau)


def test_a_run_config_with_a_bad_tau_is_a_one_line_error_naming_the_file(tmp_path):
    meta = {"config": json.loads(tiny_config(8).to_json()), "obs_dim": 4, "act_dim": 2}
    meta["config"]["train"]["critic_expectile"] = 2.0
    (tmp_path / "config.json").write_text(json.dumps(meta))
    with pytest.raises(CTPError, match=r"config\.json: critic_expectile=2.0 must be in \(0, 1\)"):
        read_run_config(tmp_path)
