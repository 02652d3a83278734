"""The inverse dynamics' input switches: positions relative to s_k, noise on s_{k+M} in training."""

import dataclasses
import json

import pytest
import torch

from ctp.config import RunConfig
from ctp.errors import CTPError
from ctp.planning.inverse_dynamics import InverseDynamics, inverse_dynamics_loss
from ctp.training.train import train
from helpers import tiny_config


def _states(B: int = 16, D: int = 4) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    return torch.randn(B, D, generator=g), torch.randn(B, D, generator=g)


def test_relative_positions_ignore_where_the_pair_is():
    torch.manual_seed(0)
    model = InverseDynamics(4, 2, hidden=32, layers=2, relative=2)
    s, s_next = _states()
    shift = torch.tensor([0.7, -1.3, 0.0, 0.0])  # moves both states' x, y, not the velocities
    assert torch.allclose(model(s, s_next), model(s + shift, s_next + shift), atol=1e-6)
    moved = s_next + torch.tensor([0.5, 0.0, 0.0, 0.0])  # another displacement is another input
    assert not torch.allclose(model(s, s_next), model(s, moved))


def test_relative_inputs_are_displacement_velocities_and_planned_velocities():
    model = InverseDynamics(4, 2, hidden=8, layers=1, relative=2)
    s = torch.tensor([[1.0, 2.0, 3.0, 4.0]])
    s_next = torch.tensor([[1.5, 1.0, 5.0, 6.0]])
    # (B, 2 D - r): s_k without x, y; then x, y displacement; then s_{k+M}'s velocities.
    assert model.inputs(s, s_next).tolist() == [[3.0, 4.0, 0.5, -1.0, 5.0, 6.0]]
    assert model.mlp.net[0].in_features == 6


def test_absolute_inputs_depend_on_position():
    torch.manual_seed(0)
    model = InverseDynamics(4, 2, hidden=32, layers=2)
    s, s_next = _states()
    assert model.inputs(s, s_next).shape == (16, 8)
    shift = torch.tensor([0.7, -1.3, 0.0, 0.0])
    assert not torch.allclose(model(s, s_next), model(s + shift, s_next + shift))


@pytest.mark.parametrize(("relative", "target_dims"), [(-1, 0), (5, 0), (3, 2), (0, 5)])
def test_switches_outside_the_state_are_refused(relative, target_dims):
    with pytest.raises(CTPError, match="0 <= relative <= target dims <= 4"):
        InverseDynamics(4, 2, relative=relative, target_dims=target_dims)


def test_position_targets_ignore_the_planned_velocity():
    torch.manual_seed(0)
    model = InverseDynamics(4, 2, hidden=32, layers=2, relative=2, target_dims=2)
    s = torch.tensor([[1.0, 2.0, 3.0, 4.0]])
    s_next = torch.tensor([[1.5, 1.0, 5.0, 6.0]])
    # (B, D - r + target dims): s_k's velocities, then the x, y displacement only.
    assert model.inputs(s, s_next).tolist() == [[3.0, 4.0, 0.5, -1.0]]
    faster = s_next + torch.tensor([0.0, 0.0, 2.0, -3.0])
    assert torch.equal(model(s, s_next), model(s, faster))
    absolute = InverseDynamics(4, 2, hidden=8, layers=1, target_dims=2)
    assert absolute.inputs(s, s_next).tolist() == [[1.0, 2.0, 3.0, 4.0, 1.5, 1.0]]


def test_noise_perturbs_only_the_planned_state():
    torch.manual_seed(0)
    model = InverseDynamics(4, 2, hidden=32, layers=2)
    s, s_next = _states()
    a = torch.zeros(16, 2)
    clean = inverse_dynamics_loss(model, s, s_next, a)
    assert torch.equal(clean, ((model(s, s_next) - a) ** 2).sum(-1))
    noisy = inverse_dynamics_loss(model, s, s_next, a, 0.1, torch.Generator().manual_seed(3))
    eps = torch.randn(s_next.shape, generator=torch.Generator().manual_seed(3))
    assert torch.allclose(noisy, ((model(s, s_next + 0.1 * eps) - a) ** 2).sum(-1))
    assert not torch.allclose(noisy, clean)


def test_old_run_configs_load_with_the_absolute_noiseless_default():
    cfg = tiny_config(2)
    data = json.loads(cfg.to_json())
    del data["heads"]["inverse_dynamics_relative"], data["heads"]["inverse_dynamics_target_dims"]
    del data["train"]["inverse_dynamics_noise"]
    old = RunConfig.from_json(json.dumps(data))
    assert old.heads.inverse_dynamics_relative == old.heads.inverse_dynamics_target_dims == 0
    assert old.train.inverse_dynamics_noise == 0.0  # a run from before the switch had none
    assert cfg.train.inverse_dynamics_noise == 0.02  # the tiny U-Maze preset's default now
    assert old == dataclasses.replace(
        cfg, train=dataclasses.replace(cfg.train, inverse_dynamics_noise=0.0)
    )


def test_a_run_trains_and_reloads_both_switches(tmp_path, umaze_dataset):
    from ctp.models import load_run

    cfg = tiny_config(4)
    cfg = dataclasses.replace(
        cfg,
        heads=dataclasses.replace(
            cfg.heads, inverse_dynamics_relative=2, inverse_dynamics_target_dims=2
        ),
        train=dataclasses.replace(cfg.train, inverse_dynamics_noise=0.05),
    )
    train(cfg, umaze_dataset, tmp_path / "run", stages=["inverse_dynamics"], progress=False)
    models = load_run(tmp_path / "run", device=torch.device("cpu"))
    assert models.inverse_dynamics.relative == 2
    assert models.inverse_dynamics.mlp.net[0].in_features == 4


@pytest.mark.parametrize(
    ("name", "env_id", "noise"),
    [
        ("paper", "maze2d-large-v1", 0.05),
        ("cpu", "maze2d-umaze-v1", 0.02),  # per maze, the best amount measured on it
        ("cpu", "maze2d-medium-v1", 0.02),
        ("cpu", "maze2d-large-v1", 0.05),
        ("tiny", "maze2d-umaze-v1", 0.02),
        ("demo", "maze2d-umaze-v1", 0.0),  # as when the demo's score was measured
        ("paper", "hopper-medium-v2", 0.0),  # measured on Maze2D only
        ("cpu", "antmaze-large-play-v2", 0.0),
    ],
)
def test_presets_train_maze2ds_inverse_dynamics_with_target_noise(name, env_id, noise):
    from ctp.config import preset

    assert preset(name, env_id).train.inverse_dynamics_noise == noise
