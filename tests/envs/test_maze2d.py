"""Maze2DEnv: D4RL's frame on gymnasium-robotics' PointMaze, rewards, episodes, resets, tasks."""

from __future__ import annotations

from pathlib import Path

import gymnasium
import gymnasium_robotics
import numpy as np
import pytest
from gymnasium_robotics.envs.maze import maps

from ctp.envs.maze2d import MAZES, TASKS, Maze2DEnv, d4rl_from_gym, gym_from_d4rl
from ctp.envs.registry import get_task, make_env
from ctp.errors import CTPError

gymnasium.register_envs(gymnasium_robotics)

GYM_MAPS = {"umaze": maps.U_MAZE, "medium": maps.MEDIUM_MAZE, "large": maps.LARGE_MAZE}
GYM_IDS = {
    "umaze": "PointMaze_UMaze-v3",
    "medium": "PointMaze_Medium-v3",
    "large": "PointMaze_Large-v3",
}


@pytest.mark.parametrize("maze", ["umaze", "medium", "large"])
def test_layouts_match_gymnasium_robotics_and_d4rl_goals(maze):
    layout = MAZES[maze]
    assert np.array_equal(layout.walls, np.array(GYM_MAPS[maze]) == 1)
    assert layout.goal_cell == {"umaze": (1, 1), "medium": (6, 6), "large": (7, 9)}[maze]
    assert not layout.walls[layout.goal_cell]


def _to_d4rl(o: np.ndarray, height: int, width: int) -> np.ndarray:
    """The verified transform, written out independently of the module."""
    x, y, vx, vy = o
    return np.array([height / 2 - 0.7 - y, x + width / 2 - 0.7, -vy, vx])


@pytest.mark.parametrize("maze", ["umaze", "medium", "large"])
def test_same_actions_give_same_positions_as_gymnasium_robotics(maze):
    env = Maze2DEnv(maze)
    layout = env.layout
    H, W = layout.height, layout.width
    ref = gymnasium.make(GYM_IDS[maze], continuing_task=True, reset_target=False)
    Path(ref.unwrapped.tmp_xml_file_path).unlink(missing_ok=True)  # PointMaze leaves it behind
    ref.reset(seed=0)
    obs, _ = env.reset(seed=1)
    q0, q1, v0, v1 = obs
    ref.unwrapped.point_env.set_state(
        np.array([q1 - W / 2 + 0.7, H / 2 - 0.7 - q0]), np.array([v1, -v0])
    )

    rng = np.random.default_rng(0)
    wall_contacts = 0
    for _ in range(250):
        a = rng.uniform(-1.0, 1.0, size=2)
        obs, *_ = env.step(a)
        ref_obs, *_ = ref.step(np.array([a[1], -a[0]]))
        np.testing.assert_allclose(obs, _to_d4rl(ref_obs["observation"], H, W), atol=1e-9)
        contacts = env.data.contact[: env.data.ncon]
        names = [env.model.geom(int(g)).name for c in contacts for g in (c.geom1, c.geom2)]
        wall_contacts += any(name.startswith("block") for name in names)
    assert wall_contacts > 0, "the rollout must test wall contacts too"
    ref.close()


def test_cell_distances_count_moves_along_the_u():
    # U-Maze's free cells, row-major: (1,1) G (1,2) (1,3) / (2,3) / (3,1) (3,2) (3,3): a path of 7
    layout = MAZES["umaze"]
    goal = layout.cell_index(layout.goal_cell)
    assert [tuple(c) for c in layout.free_cells] == [
        (1, 1),
        (1, 2),
        (1, 3),
        (2, 3),
        (3, 1),
        (3, 2),
        (3, 3),
    ]
    assert layout.cell_distances[goal].tolist() == [0, 1, 2, 3, 6, 5, 4]
    assert not layout.cell_distances.flags.writeable


@pytest.mark.parametrize("maze", ["medium", "large"])
def test_cell_distances_are_symmetric_and_obey_the_triangle_inequality(maze):
    dist = MAZES[maze].cell_distances
    cells = MAZES[maze].free_cells
    assert (dist == dist.T).all() and (np.diag(dist) == 0).all() and (dist > 0).sum() > 0
    neighbours = np.abs(cells[:, None, :] - cells[None, :, :]).sum(-1) == 1  # (K, K)
    assert (dist[neighbours] == 1).all()
    # d(a, c) <= d(a, b) + d(b, c) for every b, and equality for some neighbour b of c != a
    assert (dist[:, None, :] <= dist[:, :, None] + dist[None, :, :]).all()
    for a in range(len(cells)):
        for c in range(len(cells)):
            if a != c:
                assert (dist[a, neighbours[c]] == dist[a, c] - 1).any()


def test_frame_conversions_are_inverse_and_match_cell_centres():
    layout = MAZES["medium"]
    state = np.random.default_rng(0).normal(size=(7, 4))
    np.testing.assert_allclose(d4rl_from_gym(gym_from_d4rl(state, layout), layout), state)
    env = Maze2DEnv("medium")
    gym_goal_centre = env.gym_env.maze.cell_rowcol_to_xy(np.array(layout.goal_cell))
    centre = d4rl_from_gym(gym_goal_centre, layout)
    np.testing.assert_allclose(centre, layout.cell_centers()[layout.goal_cell])
    np.testing.assert_allclose(centre, env.goal - 0.2)
    assert tuple(layout.cell_of(env.goal)) == layout.goal_cell
    assert tuple(layout.cell_of(centre + np.array([0.49, -0.49]))) == layout.goal_cell
    assert tuple(layout.cell_of(centre + np.array([0.51, 0.0]))) == (layout.goal_cell[0] + 1, 6)


def test_reward_is_one_exactly_within_half_of_the_goal():
    env = Maze2DEnv("umaze")
    env.reset(seed=0)
    goal = env.goal
    for dist, expected in [(0.499, 1.0), (0.501, 0.0)]:
        env.set_state(goal + dist * np.array([0.6, 0.8]), np.zeros(2))
        obs, reward, terminated, _, info = env.step(np.zeros(2))
        assert reward == expected and info["success"] == (expected == 1.0) and not terminated

    rng = np.random.default_rng(1)
    env.set_state(goal + np.array([0.6, 0.6]), np.zeros(2))
    rewards = []
    for _ in range(300):
        obs, reward, *_ = env.step(rng.uniform(-0.3, 0.3, size=2) + 0.1 * (goal - obs[:2]))
        assert reward == float(np.linalg.norm(obs[:2] - goal) <= 0.5)
        rewards.append(reward)
    assert 0 < sum(rewards) < len(rewards)


@pytest.mark.parametrize(("maze", "limit"), [("umaze", 300), ("medium", 600), ("large", 800)])
def test_episode_is_truncated_at_the_limit_and_never_terminates(maze, limit):
    env = Maze2DEnv(maze)
    assert env.max_episode_steps == limit
    env.reset(seed=0)
    flags = [env.step(env.action_space.sample())[2:4] for _ in range(limit)]
    assert not any(term for term, _ in flags)
    assert [trunc for _, trunc in flags] == [False] * (limit - 1) + [True]
    env.reset(seed=1)
    assert not env.step(np.zeros(2))[3]


def test_reset_is_d4rl_distributed_and_seeded():
    env = Maze2DEnv("umaze")
    layout = env.layout
    obs = np.array([env.reset(seed=s)[0] for s in range(600)])  # (600, 4)
    cells = np.rint(obs[:, :2]).astype(int)
    assert np.abs(obs[:, :2] - cells).max() <= 0.1
    assert not layout.walls[cells[:, 0], cells[:, 1]].any()
    seen = {tuple(c) for c in cells}
    assert seen == {tuple(c) for c in layout.free_cells}  # every empty-or-goal cell, goal included
    assert 0.085 < obs[:, 2:].std() < 0.115 and abs(obs[:, 2:].mean()) < 0.02
    np.testing.assert_array_equal(env.reset(seed=7)[0], env.reset(seed=7)[0])
    assert not np.array_equal(env.reset(seed=7)[0], env.reset(seed=8)[0])


def test_env_passes_gymnasium_checker():
    from gymnasium.utils.env_checker import check_env

    env = Maze2DEnv("large")
    with pytest.warns(UserWarning, match="infinity"):
        check_env(env, skip_render_check=True)


def test_task_table_entries():
    umaze = get_task("maze2d-umaze-v1")
    assert get_task("D4RL/pointmaze/umaze-v2") is umaze
    expected = {
        "maze2d-umaze-v1": (300, 23.85, 161.86),
        "maze2d-medium-v1": (600, 13.13, 277.39),
        "maze2d-large-v1": (800, 6.7, 273.99),
    }
    for task in TASKS:
        assert (task.max_episode_steps, task.ref_min_score, task.ref_max_score) == expected[
            task.name
        ]
        assert (task.obs_dim, task.act_dim, task.horizon, task.stride) == (4, 2, 32, 15)
        assert (task.depth, task.inference_steps, task.gamma) == (2, 1, 0.99)
        assert task.score_mode == "sum" and task.domain == "maze2d"
        assert {"horizon", "stride", "ref_min_score", "inference_steps"} <= set(task.sources)
    env = make_env("maze2d-large-v1")
    assert isinstance(env, Maze2DEnv) and env.max_episode_steps == 800
    assert env.observation_space.shape == (4,) and env.action_space.shape == (2,)
    np.testing.assert_array_equal(env.goal, [7.0, 9.0])
    assert umaze.normalized_score(161.86) == pytest.approx(100.0)
    with pytest.raises(CTPError, match="unknown maze"):
        Maze2DEnv("tiny")
