"""Goal inpainting (a known last state at H - 1): kept exactly by every denoiser and sampler,
never trained on, and taken from each training window's last state when the switch is on."""

import dataclasses
import json

import numpy as np
import pytest
import torch

from ctp.conditioning import Condition, free_mask
from ctp.config import check_maze2d_switches, preset, with_paths
from ctp.consistency.precond import CTMPrecond
from ctp.consistency.sampler import ctm_sample, ctm_times
from ctp.diffusion.loss import EDMLoss
from ctp.diffusion.precond import EDMConfig, EDMPrecond
from ctp.diffusion.sampler import heun_sample
from ctp.envs.maze2d import goal_state
from ctp.errors import CTPError
from ctp.nets.transformer import PlanTransformer, TransformerConfig
from ctp.planning.planner import Planner
from ctp.training.batches import Batch
from ctp.training.stages import _condition
from helpers import tiny_config, tiny_models

H, D = 6, 3
SMALL = TransformerConfig(d_model=16, heads=2, depth=1)


def make_models():
    torch.manual_seed(0)
    teacher = EDMPrecond(PlanTransformer(D, H, SMALL, s_embedding=False), EDMConfig())
    with torch.no_grad():
        teacher.net.output.weight.normal_()
    student = CTMPrecond.from_teacher(teacher, PlanTransformer(D, H, SMALL, s_embedding=True))
    with torch.no_grad():
        student.net.s_embed.mlp[2].weight.normal_(0, 0.1)
    return teacher, student


def goal_condition(B=4):
    return Condition(torch.randn(B, D), torch.randn(B, D))


def test_free_mask_zeroes_both_known_states():
    cond = goal_condition()
    assert free_mask(H, cond)[0, :, 0].tolist() == [0, 1, 1, 1, 1, 0]
    assert free_mask(H, Condition(cond.first))[0, :, 0].tolist() == [0, 1, 1, 1, 1, 1]


def test_denoisers_and_samplers_keep_the_goal_state():
    teacher, student = make_models()
    cond = goal_condition()
    x = torch.randn(4, H, D) * 5
    sigma = torch.full((4,), 5.0)
    out = teacher(x, sigma, cond)
    assert torch.equal(out[:, 0], cond.first) and torch.equal(out[:, -1], cond.last)
    out = student(x, sigma, torch.full((4,), 0.002), cond)
    assert torch.equal(out[:, 0], cond.first) and torch.equal(out[:, -1], cond.last)
    plans = heun_sample(
        teacher, torch.randn(4, H, D) * 80, 3, sigma_min=0.002, sigma_max=80.0, cond=cond
    )
    assert torch.equal(plans[:, -1], cond.last)
    times = ctm_times(2, "karras", sigma_min=0.002, sigma_max=80.0, rho=7.0)
    plans = ctm_sample(student, torch.randn(4, H, D) * 80, times, cond)
    assert torch.equal(plans[:, -1], cond.last)


def test_the_goal_changes_the_plan_in_between():
    """The known last state is an input of the network, not only pasted on its output."""
    teacher, _ = make_models()
    with torch.no_grad():  # the zero-initialised blocks too, so that the tokens interact
        for p in teacher.parameters():
            p.copy_(0.2 * torch.randn_like(p))
    cond = goal_condition()
    x = torch.randn(4, H, D) * 5
    sigma = torch.full((4,), 5.0)
    other = Condition(cond.first, cond.last + 1.0)
    a, b = teacher(x, sigma, cond), teacher(x, sigma, other)
    assert not torch.allclose(a[:, 1:-1], b[:, 1:-1])


def test_edm_loss_has_no_term_on_the_goal_state():
    teacher, _ = make_models()
    x0 = torch.randn(4, H, D) * 0.5
    cond = Condition(x0[:, 0], x0[:, -1])
    loss = EDMLoss()(teacher, x0, cond, generator=torch.Generator().manual_seed(0))
    assert torch.all(loss[:, -1] == 0) and torch.all(loss[:, 0] == 0)
    assert torch.all(loss[:, 1:-1] > 0)


@pytest.mark.parametrize("goal_inpainting", [False, True])
def test_training_condition_follows_the_switch(goal_inpainting):
    cfg = tiny_config(1)
    cfg = dataclasses.replace(
        cfg, data=dataclasses.replace(cfg.data, goal_inpainting=goal_inpainting)
    )
    states = torch.randn(5, 8, 4)  # (B, H, D)
    batch = Batch(
        states=states, actions=torch.zeros(5, 2), next_states=states[:, 1], returns=torch.zeros(5)
    )
    cond = _condition(batch, cfg)
    assert torch.equal(cond.first, states[:, 0])
    if goal_inpainting:
        assert torch.equal(cond.last, states[:, -1])
    else:
        assert cond.last is None


@pytest.mark.parametrize("sampler", ["ctm", "diffusion"])
def test_planner_plans_end_at_the_given_goal(sampler):
    models = tiny_models(random_weights=True)
    torch.set_num_threads(1)
    planner = Planner(models, sampler=sampler, steps=2, candidates=3)
    obs = np.array([[1.0, 1.0, 0.0, 0.0], [2.0, 3.0, 0.5, -0.5]], np.float32)
    goals = np.array([[3.0, 1.0, 0.0, 0.0], [1.0, 2.0, 0.0, 0.0]], np.float32)
    result = planner.plan(obs, goals)
    np.testing.assert_allclose(result.plans[:, -1], goals, atol=1e-5)
    np.testing.assert_allclose(result.plans[:, 0], obs, atol=1e-5)
    assert models.config.data.goal_inpainting  # Maze2D's default: without goals, the maze's own
    default = planner.plan(obs)
    np.testing.assert_allclose(default.plans[:, -1], [goal_state("maze2d-umaze-v1")] * 2, atol=1e-5)
    assert not np.allclose(default.plans[:, -1], goals, atol=1e-2)
    first_only = dataclasses.replace(
        models,
        config=dataclasses.replace(
            models.config, data=dataclasses.replace(models.config.data, goal_inpainting=False)
        ),
    )
    free = Planner(first_only, sampler=sampler, steps=2, candidates=3).plan(obs)
    assert not np.allclose(free.plans[:, -1], default.plans[:, -1], atol=1e-2)


def test_goal_state_is_the_maze_goal_at_rest():
    np.testing.assert_array_equal(goal_state("maze2d-umaze-v1"), [1.0, 1.0, 0.0, 0.0])
    np.testing.assert_array_equal(goal_state("maze2d-large-v1")[2:], [0.0, 0.0])
    with pytest.raises(CTPError, match="not a Maze2D task"):
        goal_state("hopper-medium-v2")


def test_cli_train_takes_the_goal_switches(capsys):
    from ctp.cli import main

    base = ["train", "maze2d-medium-v1", "--dataset", "x.hdf5", "--out", "run", "--preset", "cpu"]
    main([*base, "--dry-run"])
    data = json.loads(capsys.readouterr().out)["data"]
    assert (data["goal_inpainting"], data["join_timeouts"]) == (True, False)  # Maze2D's default
    main([*base, "--goal-inpainting", "False", "--join-timeouts", "True", "--dry-run"])
    data = json.loads(capsys.readouterr().out)["data"]
    assert (data["goal_inpainting"], data["join_timeouts"]) == (False, True)
    main([*base, "--paths", "goal_arrivals", "--dry-run"])  # DV's recipe: joined, no goal input
    data = json.loads(capsys.readouterr().out)["data"]
    assert (data["goal_inpainting"], data["join_timeouts"]) == (False, True)
    demo = preset("demo", "maze2d-umaze-v1")  # at the demo's budget the first state only
    assert (demo.data.goal_inpainting, demo.data.join_timeouts) == (False, True)
    assert with_paths(with_paths(demo, "goal_arrivals"), "episodes").data == demo.data
    hopper = json.loads(preset("cpu", "hopper-medium-v2").to_json())["data"]
    assert (hopper["goal_inpainting"], hopper["join_timeouts"]) == (False, False)


def test_goal_inpainting_is_refused_outside_maze2d(capsys):
    from ctp.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["train", "hopper-medium-v2", "--dataset", "x.hdf5", "--out", "run",
              "--goal-inpainting", "True", "--dry-run"])  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert exc.value.code == 2 and len(err) == 1
    assert "goal_inpainting is for Maze2D only, not hopper-medium-v2" in err[0]
    with pytest.raises(CTPError, match="Maze2D only"):
        check_maze2d_switches(with_goal(preset("tiny", "hopper-medium-v2")))
    check_maze2d_switches(with_goal(preset("tiny", "maze2d-umaze-v1")))


def with_goal(cfg):
    return dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, goal_inpainting=True))


def test_absorbing_end_is_refused_outside_maze2d_and_with_gamma_one(capsys):
    from ctp.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["train", "hopper-medium-v2", "--dataset", "x.hdf5", "--out", "run",
              "--absorbing-end", "True", "--dry-run"])  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert exc.value.code == 2 and len(err) == 1
    assert "absorbing_end is for Maze2D's per-target episodes only, not hopper" in err[0]
    maze = preset("tiny", "maze2d-umaze-v1")
    absorbing = dataclasses.replace(maze, data=dataclasses.replace(maze.data, absorbing_end=True))
    check_maze2d_switches(absorbing)
    assert preset("cpu", "maze2d-umaze-v1").data.absorbing_end  # the Maze2D default
    dv = with_paths(absorbing, "goal_arrivals")  # DV's paths: gamma 1, no absorbing end
    assert dv.data.gamma == 1.0 and not dv.data.absorbing_end
    check_maze2d_switches(dv)
    dv_absorbing = dataclasses.replace(dv, data=dataclasses.replace(dv.data, absorbing_end=True))
    with pytest.raises(CTPError, match=r"needs data\.gamma < 1"):
        check_maze2d_switches(dv_absorbing)
    with pytest.raises(SystemExit) as exc:
        main(["train", "maze2d-umaze-v1", "--dataset", "x.hdf5", "--out", "run", "--paths",
              "goal_arrivals", "--absorbing-end", "True", "--dry-run"])  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert exc.value.code == 2 and len(err) == 1 and "needs data.gamma < 1" in err[0]
