"""The critic ensemble: K MLPs in one batched module, and the planner's pessimistic score."""

from __future__ import annotations

import dataclasses
import json

import pytest
import torch

from ctp.config import HeadsConfig, PlannerConfig
from ctp.errors import CTPError
from ctp.models import build_critic, load_run, read_run_config
from ctp.planning.critic import Critic, CriticEnsemble, critic_loss, selection_values
from ctp.planning.planner import Planner
from helpers import tiny_config


def _member(ensemble: CriticEnsemble, k: int, horizon: int = 5) -> Critic:
    """Member k of `ensemble` (built for plans of `horizon` states) as a plain `Critic` with
    the same weights."""
    layers = len(ensemble.weights) - 1
    flat, hidden = ensemble.weights[0].shape[1:]  # H * D, the first hidden width
    critic = Critic(obs_dim=flat // horizon, horizon=horizon, hidden=hidden, layers=layers)
    linears = [m for m in critic.mlp.net if isinstance(m, torch.nn.Linear)]
    with torch.no_grad():
        for linear, w, b in zip(linears, ensemble.weights, ensemble.biases, strict=True):
            linear.weight.copy_(w[k].T)  # (in, out) -> nn.Linear's (out, in)
            linear.bias.copy_(b[k, 0])
    return critic


def test_each_member_is_the_plain_critic_with_its_weights():
    torch.manual_seed(0)
    ensemble = CriticEnsemble(obs_dim=4, horizon=5, hidden=16, layers=2, members=3)
    plans = torch.randn(7, 5, 4)  # (B, H, D)
    values = ensemble(plans)
    assert values.shape == (3, 7)
    for k in range(3):
        assert torch.allclose(values[k], _member(ensemble, k)(plans), atol=1e-6)


def test_members_start_from_their_own_weights_within_the_linear_bound():
    torch.manual_seed(0)
    ensemble = CriticEnsemble(obs_dim=4, horizon=5, hidden=16, layers=1, members=4)
    first = ensemble.weights[0]  # (K, 20, 16)
    assert first.abs().max() <= 1 / 20**0.5
    assert not torch.allclose(first[0], first[1])
    plans = torch.randn(6, 5, 4)
    assert ensemble(plans).std(dim=0).min() > 0  # the members disagree before any training


def test_the_score_is_the_mean_less_beta_times_the_members_spread():
    torch.manual_seed(1)
    ensemble = CriticEnsemble(obs_dim=4, horizon=5, hidden=16, layers=2, members=5)
    plans = torch.randn(9, 5, 4)
    v = torch.stack([_member(ensemble, k)(plans) for k in range(5)])  # (K, B)
    mean, spread = v.mean(dim=0), ((v - v.mean(dim=0)) ** 2).sum(dim=0).div(4).sqrt()
    for beta in (0.0, 0.5, 2.0):
        expected = mean - beta * spread
        assert torch.allclose(selection_values(ensemble, plans, beta), expected, atol=1e-6)


def test_one_critic_scores_plans_by_its_value_whatever_beta():
    torch.manual_seed(2)
    critic = Critic(obs_dim=4, horizon=5, hidden=16, layers=2)
    plans = torch.randn(9, 5, 4)
    for beta in (0.0, 3.0):
        assert torch.equal(selection_values(critic, plans, beta), critic(plans))


def test_the_loss_is_the_members_losses_averaged():
    torch.manual_seed(3)
    ensemble = CriticEnsemble(obs_dim=4, horizon=5, hidden=16, layers=2, members=3)
    plans, returns = torch.randn(8, 5, 4), torch.rand(8) * 2 - 1
    for tau in (0.5, 0.9):
        each = [critic_loss(_member(ensemble, k), plans, returns, tau) for k in range(3)]
        expected = torch.stack(each).mean(dim=0)  # (B,)
        assert torch.allclose(critic_loss(ensemble, plans, returns, tau), expected, atol=1e-6)


def test_fitting_brings_every_member_to_the_returns():
    torch.manual_seed(4)
    ensemble = CriticEnsemble(obs_dim=2, horizon=3, hidden=32, layers=2, members=3)
    plans = torch.randn(16, 3, 2)
    returns = plans[:, -1, 0].tanh()  # a function of the plan each member can fit
    opt = torch.optim.Adam(ensemble.parameters(), lr=1e-2)
    for _ in range(400):
        opt.zero_grad()
        critic_loss(ensemble, plans, returns).mean().backward()
        opt.step()
    assert (ensemble(plans) - returns).abs().max() < 0.05


def test_the_config_builds_an_ensemble_and_refuses_bad_sizes():
    cfg = tiny_config(2)
    assert isinstance(build_critic(cfg, 4), Critic)
    cfg = dataclasses.replace(cfg, heads=dataclasses.replace(cfg.heads, critic_ensemble=3))
    critic = build_critic(cfg, 4)
    assert isinstance(critic, CriticEnsemble)
    assert critic(torch.zeros(2, cfg.data.horizon, 4)).shape == (3, 2)
    with pytest.raises(ValueError, match="critic_ensemble=0 must be at least 1"):
        HeadsConfig(critic_ensemble=0)
    with pytest.raises(ValueError, match="at least 2 members"):
        CriticEnsemble(4, 5, members=1)
    for beta in (-0.5, float("inf"), float("nan")):
        with pytest.raises(ValueError, match=r"critic_pessimism=.* must be finite and >= 0"):
            PlannerConfig(critic_pessimism=beta)


def test_a_run_config_with_a_bad_beta_is_a_one_line_error_naming_the_file(tmp_path):
    meta = {"config": json.loads(tiny_config(2).to_json()), "obs_dim": 4, "act_dim": 2}
    meta["config"]["planner"]["critic_pessimism"] = -1.0
    (tmp_path / "config.json").write_text(json.dumps(meta))
    with pytest.raises(CTPError, match=r"config\.json: critic_pessimism=-1.0 must be finite"):
        read_run_config(tmp_path)


@pytest.fixture(scope="module")
def ensemble_run(tmp_path_factory, umaze_dataset):
    """A tiny run with 3 critics and beta 1 in its planner config."""
    from ctp.training.train import train

    cfg = tiny_config(4)
    cfg = dataclasses.replace(
        cfg,
        heads=dataclasses.replace(cfg.heads, critic_ensemble=3),
        planner=dataclasses.replace(cfg.planner, critic_pessimism=1.0),
    )
    return train(cfg, umaze_dataset, tmp_path_factory.mktemp("ensemble") / "run", progress=False)


def test_a_trained_ensemble_loads_and_the_planner_picks_the_best_score(ensemble_run):
    models = load_run(ensemble_run)
    assert isinstance(models.critic, CriticEnsemble)
    s = torch.zeros(2, 4).numpy()
    for beta, expected in ((None, 1.0), (0.0, 0.0), (3.0, 3.0)):
        planner = Planner(models, candidates=6, pessimism=beta, device="cpu", seed=0)
        assert planner.pessimism == expected
        result = planner.plan(s)
        scores = selection_values(models.critic, result.candidates.reshape(12, -1, 4), expected)
        scores = scores.view(2, 6)
        assert torch.equal(result.best, scores.argmax(dim=1))
        assert torch.allclose(result.values, scores)
