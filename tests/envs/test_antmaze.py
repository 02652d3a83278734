"""AntMaze tasks: D4RL's frame transform, dynamics, goal sampling, success and the Minari frame."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from gymnasium_robotics.envs.maze import maps

from ctp.envs import antmaze
from ctp.envs.registry import get_task


def test_layouts_have_gymnasium_robotics_walls_and_d4rl_cells() -> None:
    gym_maps = {"umaze": maps.U_MAZE, "medium": maps.MEDIUM_MAZE, "large": maps.LARGE_MAZE}
    for name, layout in antmaze.LAYOUTS.items():
        np.testing.assert_array_equal(layout.walls, np.array(gym_maps[name]) == 1)
        assert layout.reset_cell == (1, 1)
    goals = {name: layout.goal_cell for name, layout in antmaze.LAYOUTS.items()}
    assert goals == {"umaze": (3, 1), "medium": (6, 6), "large": (7, 9)}


def test_cell_centres_and_offsets_in_d4rl_frame() -> None:
    # D4RL maze_env.py: cell (i, j) at (4j - 4, 4i - 4); the reset cell (1, 1) is the origin.
    large = antmaze.LAYOUTS["large"]
    np.testing.assert_array_equal(large.cell_xy(large.reset_cell), [0.0, 0.0])
    np.testing.assert_array_equal(large.cell_xy(large.goal_cell), [32.0, 24.0])
    medium = antmaze.LAYOUTS["medium"]
    np.testing.assert_array_equal(medium.cell_xy(medium.goal_cell), [20.0, 20.0])
    umaze = antmaze.LAYOUTS["umaze"]
    np.testing.assert_array_equal(umaze.cell_xy(umaze.goal_cell), [0.0, 8.0])
    offsets = {name: layout.d4rl_offset().tolist() for name, layout in antmaze.LAYOUTS.items()}
    assert offsets == {"umaze": [4.0, 4.0], "medium": [10.0, 10.0], "large": [18.0, 12.0]}
    xy = np.array([[1.5, -2.0], [30.0, 7.0]])
    np.testing.assert_allclose(
        antmaze.gym_xy_from_d4rl(antmaze.d4rl_xy_from_gym(xy, large), large), xy
    )


@pytest.mark.parametrize("maze", list(antmaze.MAZES))
def test_built_maze_walls_sit_on_d4rl_wall_cells(maze: str) -> None:
    env = antmaze.make_antmaze_env(maze)
    model = env.unwrapped.ant_env.model
    blocks = [
        g
        for g in range(model.ngeom)
        if (mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or "").startswith("block_")
    ]
    layout = antmaze.LAYOUTS[maze]
    built = antmaze.d4rl_xy_from_gym(model.geom_pos[blocks, :2], layout)
    expected = [layout.cell_xy(cell) for cell in zip(*np.nonzero(layout.walls), strict=True)]
    assert sorted(map(tuple, built.round(9))) == sorted(map(tuple, np.round(expected, 9)))
    env.close()


def test_d4rl_goal_sampler_range() -> None:
    layout = antmaze.LAYOUTS["large"]
    rng = np.random.default_rng(0)
    goals = np.stack([antmaze.sample_d4rl_goal(layout, rng) for _ in range(2000)])
    # centre + U(0, 1) + U(0, 0.5) per coordinate: within [c, c + 1.5], mean c + 0.75
    assert (goals >= [32.0, 24.0]).all() and (goals <= [33.5, 25.5]).all()
    np.testing.assert_allclose(goals.mean(axis=0), [32.75, 24.75], atol=0.03)


def test_d4rl_env_dynamics_reset_and_observation() -> None:
    env = get_task("antmaze-medium-play-v2").make_env()
    ant = env.unwrapped.ant_env
    assert ant.model.opt.timestep == antmaze.D4RL_TIMESTEP and ant.dt == pytest.approx(0.1)
    np.testing.assert_array_equal(ant.model.actuator_gear[:, 0], 30.0)
    np.testing.assert_array_equal(
        ant.model.geom_solimp[:, :3], np.tile([0.8, 0.8, 0.01], (ant.model.ngeom, 1))
    )

    obs, info = env.reset(seed=3)
    assert env.observation_space.shape == (29,) and obs.shape == (29,)
    assert np.abs(obs[:2]).max() <= antmaze.RESET_QPOS_NOISE  # D4RL starts at the origin
    assert abs(obs[2] - 0.75) <= antmaze.RESET_QPOS_NOISE
    offset = antmaze.LAYOUTS["medium"].d4rl_offset()
    np.testing.assert_allclose(obs[:2], ant.data.qpos[:2] + offset)
    np.testing.assert_array_equal(obs[2:], np.concatenate([ant.data.qpos[2:], ant.data.qvel]))
    goal = info["goal"]
    assert (goal >= 20.0).all() and (goal <= 21.5).all()
    np.testing.assert_allclose(env.unwrapped.goal + offset, goal)  # gymnasium's target agrees

    env.action_space.seed(0)
    for _ in range(5):
        obs, reward, terminated, _, _ = env.step(env.action_space.sample())
    assert reward == 0.0 and not terminated and np.isfinite(obs).all()


def test_success_pays_one_and_terminates() -> None:
    env = antmaze.make_antmaze_env("umaze")
    _, info = env.reset(seed=0)
    ant = env.unwrapped.ant_env
    layout = antmaze.LAYOUTS["umaze"]
    zero = np.zeros(8)

    qpos, qvel = ant.data.qpos.copy(), np.zeros(14)
    qpos[:2] = antmaze.gym_xy_from_d4rl(info["goal"] + [0.3, 0.0], layout)  # 0.3 from the goal
    ant.set_state(qpos, qvel)
    obs, reward, terminated, truncated, step_info = env.step(zero)
    assert np.hypot(*(obs[:2] - info["goal"])) <= antmaze.GOAL_RADIUS
    assert (reward, terminated, truncated, step_info["success"]) == (1.0, True, False, True)

    env.reset(seed=0)
    qpos[:2] = antmaze.gym_xy_from_d4rl(info["goal"] + [0.0, -1.0], layout)  # 1.0 away
    ant.set_state(qpos, qvel)
    _, reward, terminated, _, step_info = env.step(zero)
    assert (reward, terminated, step_info["success"]) == (0.0, False, False)


def test_minari_tasks_use_gymnasium_frame_and_dynamics() -> None:
    task = get_task("D4RL/antmaze/large-diverse-v1")
    assert task is not get_task("antmaze-large-diverse-v2")
    assert antmaze.MINARI_IDS["antmaze-large-diverse-v2"] == task.name
    env = task.make_env()
    ant = env.unwrapped.ant_env
    assert ant.model.opt.timestep == 0.01 and ant.model.actuator_gear[0, 0] == 150.0
    obs, info = env.reset(seed=0)
    layout = antmaze.LAYOUTS["large"]
    native = antmaze.make_antmaze_env("large", frame="minari", native=True)
    cells = {
        "goal_cell": layout.gym_cell(layout.goal_cell, "minari"),
        "reset_cell": layout.gym_cell(layout.reset_cell, "minari"),
    }
    native_obs, _ = native.reset(seed=0, options=cells)  # what Minari records
    flat = antmaze.flatten_minari_observation(
        native_obs["achieved_goal"], native_obs["observation"]
    )
    np.testing.assert_array_equal(obs, flat)
    start = env.unwrapped.maze.cell_rowcol_to_xy(np.array([1, 1]))  # Minari's "r" cell
    assert np.abs(obs[:2] - start).max() <= 1.0  # gymnasium's reset noise U(-1, 1)
    np.testing.assert_array_equal(info["goal"], env.unwrapped.goal)


def test_task_entries() -> None:
    names = [
        "antmaze-umaze-v2",
        "antmaze-umaze-diverse-v2",
        "antmaze-medium-play-v2",
        "antmaze-medium-diverse-v2",
        "antmaze-large-play-v2",
        "antmaze-large-diverse-v2",
    ]
    for name in names:
        task = get_task(name)
        assert (task.obs_dim, task.act_dim, task.score_mode) == (29, 8, "success")
        assert (task.horizon, task.stride, task.inference_steps) == (40, 25, 2)
        assert (task.ref_min_score, task.ref_max_score) == (0.0, 1.0)
        assert task.normalized_score(1.0) == pytest.approx(100.0)
        assert get_task(antmaze.MINARI_IDS[name]).max_episode_steps == task.max_episode_steps
    assert get_task("antmaze-medium-play-v2").depth == 8
    assert get_task("antmaze-large-play-v2").depth == 12
    assert get_task("antmaze-umaze-v2").max_episode_steps == 700
    assert get_task("antmaze-large-play-v2").max_episode_steps == 1000
