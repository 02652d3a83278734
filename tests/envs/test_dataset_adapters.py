"""TaskInfo.adapt_dataset: Minari files of Maze2D, AntMaze and Kitchen -> the tasks' D4RL layout."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest

from ctp.config import preset
from ctp.data.loading import load_dataset
from ctp.envs import kitchen
from ctp.envs.maze2d import MAZES, Maze2DEnv, d4rl_action_from_gym
from ctp.envs.registry import get_task
from ctp.envs.synthetic import rollout_dataset
from ctp.errors import CTPError
from ctp.training.train import train


def _write(env_id: str, layout: str, out: Path, steps: int = 12) -> Path:
    return rollout_dataset(env_id, episodes=2, max_steps=steps, seed=3, layout=layout, out=out)


def _one_line_error(err: pytest.ExceptionInfo, *needles: str) -> None:
    message = str(err.value)
    assert "\n" not in message
    for needle in needles:
        assert needle in message, (needle, message)


def test_d4rl_layout_files_are_returned_unchanged(tmp_path: Path) -> None:
    for env_id in ("maze2d-umaze-v1", "antmaze-umaze-v2", "kitchen-mixed-v0"):
        dataset = load_dataset(_write(env_id, "d4rl", tmp_path / f"{env_id}.hdf5", steps=4))
        assert get_task(env_id).adapt_dataset(dataset) is dataset


def test_gym_action_inverse() -> None:
    a = np.array([[0.3, -0.7], [1.0, 0.25]])
    gym = np.stack([a[:, 1], -a[:, 0]], axis=-1)  # gymnasium action = (a1, -a0)
    np.testing.assert_array_equal(d4rl_action_from_gym(gym), a)


def test_minari_pointmaze_replays_in_the_d4rl_env(tmp_path: Path) -> None:
    path = _write("D4RL/pointmaze/umaze-v2", "minari", tmp_path / "pm", steps=40)
    raw = load_dataset(path)
    assert raw.obs_dim == 4 and raw.metadata["observation_keys"] == ["observation"]
    task = get_task("D4RL/pointmaze/umaze-v2")
    dataset = task.adapt_dataset(raw)
    assert dataset.metadata["adapted"].startswith("Minari pointmaze")
    assert task.adapt_dataset(dataset) is dataset  # adapting twice changes nothing
    env = Maze2DEnv("umaze")
    env.reset(seed=0)
    for episode in dataset.episodes:
        obs, actions = episode.observations, episode.actions
        np.testing.assert_allclose(episode.extras["achieved_goal"], obs[:, :2], atol=1e-5)
        env.set_state(obs[0, :2].astype(np.float64), obs[0, 2:].astype(np.float64))
        # Minari's float32 actions, replayed in D4RL's frame, give the recorded next states.
        for k in range(len(obs) - 1):
            stepped, *_ = env.step(actions[k])
            np.testing.assert_allclose(stepped, obs[k + 1], atol=1e-4)
    # gymnasium-robotics puts the goal within 0.25 of the goal cell's centre, (1, 1) - 0.2 here.
    goal = dataset.episodes[0].extras["desired_goal"]
    centre = MAZES["umaze"].cell_centers()[MAZES["umaze"].goal_cell]
    assert np.abs(goal - centre).max() <= 0.25 and np.ptp(goal, axis=0).max() == 0.0


def test_minari_pointmaze_of_another_maze_is_refused(tmp_path: Path) -> None:
    raw = load_dataset(_write("D4RL/pointmaze/medium-v2", "minari", tmp_path / "pm", steps=3))
    with pytest.raises(CTPError) as err:
        get_task("maze2d-umaze-v1").adapt_dataset(raw)
    _one_line_error(err, str(tmp_path / "pm"), "8x8", "umaze")


def test_minari_antmaze_is_flattened_for_the_minari_task(tmp_path: Path) -> None:
    path = _write("D4RL/antmaze/medium-play-v1", "minari", tmp_path / "am", steps=6)
    raw = load_dataset(path)
    assert raw.obs_dim == 27
    dataset = get_task("D4RL/antmaze/medium-play-v1").adapt_dataset(raw)
    with h5py.File(path / "data" / "main_data.hdf5", "r") as f:
        qpos = f["episode_0/infos/qpos"][:-1]  # (T, 15), gymnasium frame
        qvel = f["episode_0/infos/qvel"][:-1]  # (T, 14)
    obs = dataset.episodes[0].observations
    assert obs.shape == (6, 29) and obs.dtype == np.float32
    np.testing.assert_allclose(obs, np.concatenate([qpos, qvel], axis=1), atol=1e-5)


def test_minari_antmaze_for_a_d4rl_task_names_the_minari_task(tmp_path: Path) -> None:
    raw = load_dataset(_write("antmaze-medium-diverse-v2", "minari", tmp_path / "am", steps=3))
    with pytest.raises(CTPError) as err:
        get_task("antmaze-medium-play-v2").adapt_dataset(raw)
    _one_line_error(err, str(tmp_path / "am"), "D4RL/antmaze/medium-diverse-v1", "frame")
    with pytest.raises(CTPError) as err:
        get_task("D4RL/antmaze/large-play-v1").adapt_dataset(raw)
    _one_line_error(err, "medium maze", "not large")


def test_minari_kitchen_is_sliced_to_d4rl_layout(tmp_path: Path) -> None:
    path = _write("D4RL/kitchen/mixed-v2", "minari", tmp_path / "k", steps=5)
    raw = load_dataset(path)
    assert raw.obs_dim == 83
    dataset = get_task("kitchen-mixed-v0").adapt_dataset(raw)
    with h5py.File(path / "data" / "main_data.hdf5", "r") as f:
        gym_obs = f["episode_1/observations/observation"][:-1]  # (T, 59)
    obs = dataset.episodes[1].observations
    assert obs.shape == (len(gym_obs), 60)
    np.testing.assert_allclose(obs[:, :9], gym_obs[:, :9], atol=1e-6)  # robot qpos
    np.testing.assert_allclose(obs[:, 9:30], gym_obs[:, 18:39], atol=1e-6)  # object qpos
    goal = kitchen.kitchen_goal(kitchen.MIXED_TASKS)
    np.testing.assert_allclose(obs[:, 30:], np.broadcast_to(goal, (len(obs), 30)), atol=1e-6)
    assert goal[22] == -0.75 and goal[11] == -0.88  # microwave, bottom burner targets
    with pytest.raises(CTPError) as err:
        get_task("kitchen-partial-v0").adapt_dataset(raw)
    _one_line_error(err, "bottom burner", "slide cabinet")


def test_unconvertible_minari_layout_is_one_line(tmp_path: Path) -> None:
    raw = load_dataset(_write("D4RL/kitchen/mixed-v2", "minari", tmp_path / "k", steps=2))
    for env_id in ("D4RL/antmaze/umaze-v1", "maze2d-large-v1"):
        with pytest.raises(CTPError) as err:
            get_task(env_id).adapt_dataset(raw)
        _one_line_error(err, str(tmp_path / "k"), "observation keys")
    raw = load_dataset(_write("D4RL/antmaze/umaze-v1", "minari", tmp_path / "a", steps=2))
    with pytest.raises(CTPError) as err:
        get_task("kitchen-mixed-v0").adapt_dataset(raw)
    _one_line_error(err, str(tmp_path / "a"), "observation keys")


def test_dimension_mismatch_between_file_and_env_is_one_line(tmp_path: Path) -> None:
    hopper = _write("hopper-medium-v2", "d4rl", tmp_path / "h.hdf5", steps=4)
    with pytest.raises(CTPError) as err:
        train(preset("tiny", "walker2d-medium-v2"), hopper, tmp_path / "r1", progress=False)
    _one_line_error(err, str(hopper), "dimension 11", "walker2d-medium-v2 expects 17")
    door = _write("door-expert-v1", "minari", tmp_path / "door", steps=4)
    with pytest.raises(CTPError) as err:
        train(preset("tiny", "kitchen-mixed-v0"), door, tmp_path / "r2", progress=False)
    _one_line_error(err, "main_data.hdf5", "dimension 39", "kitchen-mixed-v0 expects 60")
    assert not (tmp_path / "r1").exists() and not (tmp_path / "r2").exists()


def test_synthetic_minari_pointmaze_records_the_native_env(tmp_path: Path) -> None:
    path = _write("maze2d-medium-v1", "minari", tmp_path / "m", steps=2)
    spec = json.loads(json.loads((path / "metadata.json").read_text())["env_spec"])
    assert spec["id"] == "PointMaze_Medium-v3"
    walls = np.array([[cell == 1 for cell in row] for row in spec["kwargs"]["maze_map"]])
    np.testing.assert_array_equal(walls, MAZES["medium"].walls)
    with h5py.File(path / "data" / "main_data.hdf5", "r") as f:
        assert set(f["episode_0/observations"]) == {"observation", "achieved_goal", "desired_goal"}
