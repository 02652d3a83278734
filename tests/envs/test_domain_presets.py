"""`ctp.config.preset` takes each domain's H, M, depth and inference steps N from the task table.

The expected values are the CTP paper's appendix ("Transformer depth of 2 in all the MuJoCo,
Kitchen, Maze2D and Adroit tasks, 8 in AntMaze-Medium, 12 in AntMaze-Large"; H 4/32/32/40/32
and M 1/4/15/25/2 for MuJoCo/Kitchen/Maze2D/AntMaze/Adroit; N = 2, and N = 1 for Maze2D),
written out here independently of the domain modules.
"""

from __future__ import annotations

import pytest

from ctp.config import preset
from ctp.envs.registry import get_task, task_table

# env id -> (H, M, depth, N)
PAPER = {
    "hopper-medium-v2": (4, 1, 2, 2),
    "halfcheetah-medium-replay-v2": (4, 1, 2, 2),
    "walker2d-medium-expert-v2": (4, 1, 2, 2),
    "mujoco/walker2d/medium-v0": (4, 1, 2, 2),
    "maze2d-umaze-v1": (32, 15, 2, 1),
    "D4RL/pointmaze/large-v2": (32, 15, 2, 1),
    "antmaze-medium-play-v2": (40, 25, 8, 2),
    "antmaze-medium-diverse-v2": (40, 25, 8, 2),
    "antmaze-large-play-v2": (40, 25, 12, 2),
    "antmaze-large-diverse-v2": (40, 25, 12, 2),
    "D4RL/antmaze/large-diverse-v1": (40, 25, 12, 2),
    "kitchen-mixed-v0": (32, 4, 2, 2),
    "kitchen-partial-v0": (32, 4, 2, 2),
    "D4RL/kitchen/complete-v2": (32, 4, 2, 2),
    "door-expert-v1": (32, 2, 2, 2),
    "pen-human-v1": (32, 2, 2, 2),
    "D4RL/relocate/cloned-v2": (32, 2, 2, 2),
}


def _settings(env_id: str, name: str = "paper") -> tuple[int, int, int, int]:
    cfg = preset(name, env_id)
    return cfg.data.horizon, cfg.data.stride, cfg.model.depth, cfg.planner.steps


@pytest.mark.parametrize("env_id", sorted(PAPER))
def test_paper_preset_uses_the_paper_settings(env_id: str) -> None:
    assert _settings(env_id) == PAPER[env_id]
    assert preset("paper", env_id).env_id == get_task(env_id).name


def test_every_task_preset_follows_its_task_info() -> None:
    for env_id, task in task_table().items():
        assert _settings(env_id) == (task.horizon, task.stride, task.depth, task.inference_steps)
        assert preset("paper", env_id).data.gamma == task.gamma


@pytest.mark.parametrize("name", ["cpu", "demo", "tiny"])
def test_scaled_presets_keep_horizon_stride_and_steps(name: str) -> None:
    for env_id, (H, M, depth, N) in PAPER.items():
        h, m, d, n = _settings(env_id, name)
        assert (h, m, n) == (H, M, N), (name, env_id)
        assert d == (1 if name == "tiny" else depth), (name, env_id)


@pytest.mark.parametrize(
    ("name", "env_id", "weight"),
    [
        ("cpu", "maze2d-umaze-v1", 0.01),  # the task's fixed weight, measured at that budget
        ("cpu", "maze2d-medium-v1", "adaptive"),
        ("cpu", "maze2d-large-v1", "adaptive"),
        ("cpu", "hopper-medium-v2", "adaptive"),
        ("paper", "maze2d-umaze-v1", 1.0),  # not measured at the paper's budget
        ("demo", "maze2d-umaze-v1", 1.0),
    ],
)
def test_the_students_dsm_weight_is_the_presets_or_the_tasks(name, env_id, weight) -> None:
    ctm = preset(name, env_id).ctm
    assert ("adaptive" if ctm.adaptive_dsm else ctm.lambda_dsm) == weight


@pytest.mark.parametrize(
    ("name", "env_id", "steps"),
    [
        ("cpu", "maze2d-umaze-v1", 10_000),
        ("cpu", "maze2d-medium-v1", 10_000),
        ("cpu", "maze2d-large-v1", 30_000),  # the task's own, measured at that budget
        ("cpu", "hopper-medium-v2", 10_000),
        ("paper", "maze2d-large-v1", 1_000_000),
    ],
)
def test_the_teachers_steps_are_the_presets_or_the_tasks(name, env_id, steps) -> None:
    assert preset(name, env_id).train.teacher.steps == steps
