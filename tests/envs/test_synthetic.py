"""Synthetic rollout datasets: real D4RL / Minari file layouts, read back by ctp's loader."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest

from ctp.data.loading import load_dataset
from ctp.envs import antmaze, kitchen
from ctp.envs.registry import get_task
from ctp.envs.synthetic import PIPELINE_NOTE, minari_dataset_id, rollout_dataset
from ctp.errors import CTPError


def test_d4rl_locomotion_file_layout_and_round_trip(tmp_path: Path) -> None:
    path = rollout_dataset(
        "hopper-medium-v2", episodes=3, max_steps=8, seed=0, layout="d4rl", out=tmp_path / "h.hdf5"
    )
    with h5py.File(path, "r") as f:
        assert f.attrs["note"] == PIPELINE_NOTE and f.attrs["env_id"] == "hopper-medium-v2"
        assert set(f) == {"observations", "actions", "rewards", "terminals", "timeouts"}
        n = len(f["observations"])
        assert f["observations"].shape == (n, 11) and f["observations"].dtype == np.float32
        assert f["actions"].shape == (n, 3) and f["rewards"].shape == (n,)
        assert f["terminals"].dtype == bool and f["timeouts"].dtype == bool
        ends = f["terminals"][()] | f["timeouts"][()]
        assert ends.sum() == 3 and ends[-1]  # every episode ends with one flag
        assert np.abs(f["actions"][()]).max() <= 1.0
    dataset = load_dataset(path)
    assert len(dataset.episodes) == 3 and dataset.obs_dim == 11
    assert sum(len(e) for e in dataset.episodes) == n
    assert all(len(e) <= 8 for e in dataset.episodes)


def test_d4rl_antmaze_file_has_d4rl_frame_infos(tmp_path: Path) -> None:
    path = rollout_dataset(
        "antmaze-umaze-v2", episodes=2, max_steps=6, seed=1, layout="d4rl", out=tmp_path / "a.h5"
    )
    with h5py.File(path, "r") as f:
        obs = f["observations"][()]
        qpos, qvel, goal = (f[f"infos/{key}"][()] for key in ("qpos", "qvel", "goal"))
    assert obs.shape == (12, 29) and qpos.shape == (12, 15) and qvel.shape == (12, 14)
    np.testing.assert_allclose(obs[:, :15], qpos, atol=1e-6)  # D4RL: obs = [qpos, qvel]
    np.testing.assert_allclose(obs[:, 15:], qvel, atol=1e-6)
    assert np.abs(obs[[0, 6], :2]).max() <= 0.1  # each episode starts at D4RL's origin
    assert ((goal >= [0.0, 8.0]) & (goal <= [1.5, 9.5])).all()  # umaze goal cell (3, 1)
    dataset = load_dataset(path)
    assert dataset.obs_dim == 29 and len(dataset.episodes) == 2


def test_minari_antmaze_layout_and_round_trip(tmp_path: Path) -> None:
    out = rollout_dataset(
        "antmaze-medium-play-v2",
        episodes=2,
        max_steps=5,
        seed=0,
        layout="minari",
        out=tmp_path / "m",
    )
    metadata = json.loads((out / "metadata.json").read_text())
    assert metadata["dataset_id"] == "D4RL/antmaze/medium-play-v1"
    assert (metadata["total_episodes"], metadata["total_steps"]) == (2, 10)
    assert (metadata["ref_min_score"], metadata["ref_max_score"]) == (0.0, 1.0)
    assert metadata["note"] == PIPELINE_NOTE
    with h5py.File(out / "data" / "main_data.hdf5", "r") as f:
        assert f.attrs["note"] == PIPELINE_NOTE
        episode = f["episode_0"]
        assert set(episode["observations"]) == {"observation", "achieved_goal", "desired_goal"}
        assert episode["observations/observation"].shape == (6, 27)  # T + 1 rows
        assert episode["observations/achieved_goal"].shape == (6, 2)
        assert episode["actions"].shape == (5, 8) and episode["rewards"].dtype == np.float64
        assert set(episode["infos"]) >= {"success", "qpos", "qvel", "goal"}
        assert episode["infos/qpos"].shape == (6, 15)
        np.testing.assert_allclose(
            episode["infos/qpos"][:, :2], episode["observations/achieved_goal"][()]
        )

    dataset = load_dataset(out)
    assert dataset.env_id == "D4RL/antmaze/medium-play-v1"
    first = dataset.episodes[0]
    flat = antmaze.flatten_minari_observation(first.extras["achieved_goal"], first.observations)
    assert flat.shape == (5, get_task(dataset.env_id).obs_dim)


def test_minari_kitchen_nested_dicts_and_d4rl_rebuild(tmp_path: Path) -> None:
    out = rollout_dataset(
        "kitchen-partial-v0", episodes=1, max_steps=4, seed=0, layout="minari", out=tmp_path / "k"
    )
    with h5py.File(out / "data" / "main_data.hdf5", "r") as f:
        observations = f["episode_0/observations"]
        assert observations["observation"].shape == (5, 59)
        assert set(observations["achieved_goal"]) == set(kitchen.PARTIAL_TASKS)
        assert observations["desired_goal/kettle"].shape == (5, 7)
        raw = observations["observation"][()]
    dataset = load_dataset(out)
    keys = dataset.metadata["observation_keys"]
    widths = dataset.metadata["observation_key_dims"]
    start = sum(widths[: keys.index("observation")])
    gym_obs = dataset.episodes[0].observations[:, start : start + 59]
    np.testing.assert_allclose(gym_obs, raw[:4], atol=1e-6)
    d4rl = kitchen.d4rl_kitchen_observation(gym_obs, kitchen.PARTIAL_TASKS)
    assert d4rl.shape == (4, get_task("D4RL/kitchen/partial-v2").obs_dim)


def test_minari_box_observations_and_missing_ids(tmp_path: Path) -> None:
    out = rollout_dataset(
        "pen-expert-v1", episodes=1, max_steps=3, seed=0, layout="minari", out=tmp_path / "p"
    )
    with h5py.File(out / "data" / "main_data.hdf5", "r") as f:
        assert f["episode_0/observations"].shape == (4, 45)
    assert json.loads((out / "metadata.json").read_text())["dataset_id"] == "D4RL/pen/expert-v2"
    assert minari_dataset_id(get_task("walker2d-medium-v2")) == "mujoco/walker2d/medium-v0"
    with pytest.raises(CTPError, match="no Minari dataset"):
        rollout_dataset(
            "hopper-medium-expert-v2",
            episodes=1,
            max_steps=2,
            seed=0,
            layout="minari",
            out=tmp_path,
        )
    with pytest.raises(CTPError, match="at least 1"):
        rollout_dataset(
            "hopper-medium-v2", episodes=0, max_steps=2, seed=0, layout="d4rl", out=tmp_path
        )
