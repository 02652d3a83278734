from __future__ import annotations

import numpy as np
import pytest

from ctp.data.minari import read_minari
from ctp.errors import CTPError

METADATA = {
    "dataset_id": "D4RL/pointmaze/umaze-v2",
    "ref_min_score": 23.85,
    "ref_max_score": 161.86,
    "total_episodes": 3,
    "data_format": "hdf5",
}


def test_box_observations(tmp_path, minari_writer, make_box_episode):
    rng = np.random.default_rng(0)
    episodes = [make_box_episode(rng, T) for T in (5, 3, 7)]
    episodes[1]["truncations"][-1] = False
    episodes[1]["terminations"][-1] = True
    # Numeric order: episode_10 comes after episode_2 (string order would put it first).
    root = minari_writer(
        tmp_path / "umaze-v2", episodes, METADATA, names=["episode_2", "episode_10", "episode_3"]
    )
    dataset = read_minari(root)
    assert dataset.format == "minari"
    assert dataset.env_id == "D4RL/pointmaze/umaze-v2"
    assert dataset.metadata["ref_min_score"] == 23.85
    assert dataset.metadata["ref_max_score"] == 161.86
    assert [len(e) for e in dataset.episodes] == [5, 7, 3]
    assert "observation_keys" not in dataset.metadata
    for episode, source in zip(
        dataset.episodes, [episodes[0], episodes[2], episodes[1]], strict=True
    ):
        np.testing.assert_allclose(episode.observations, source["observations"][:-1], rtol=1e-6)
        assert episode.observations.dtype == np.float32
        np.testing.assert_array_equal(episode.actions, source["actions"])
        np.testing.assert_allclose(episode.rewards, source["rewards"], rtol=1e-6)
        np.testing.assert_array_equal(episode.terminals, source["terminations"])
        np.testing.assert_array_equal(episode.timeouts, source["truncations"])
        np.testing.assert_array_equal(
            episode.extras["infos/success"], source["infos"]["success"][:-1]
        )
    assert dataset.episodes[2].terminals[-1] and not dataset.episodes[2].timeouts[-1]


def test_zero_step_episodes_are_skipped(tmp_path, minari_writer, make_box_episode):
    rng = np.random.default_rng(5)
    empty = make_box_episode(rng, 1)
    empty.update(
        observations=empty["observations"][:1],
        actions=np.zeros((0, 2), dtype=np.float32),
        rewards=np.zeros(0),
        terminations=np.zeros(0, dtype=bool),
        truncations=np.zeros(0, dtype=bool),
        infos={"success": np.zeros(1, dtype=bool)},
    )
    dataset = read_minari(minari_writer(tmp_path / "ds", [make_box_episode(rng, 3), empty]))
    assert [len(e) for e in dataset.episodes] == [3]


def test_accepts_data_folder_and_file(tmp_path, minari_writer, make_box_episode):
    rng = np.random.default_rng(1)
    root = minari_writer(tmp_path / "ds", [make_box_episode(rng, 4)], METADATA)
    for path in (root, root / "data", root / "data" / "main_data.hdf5"):
        dataset = read_minari(path)
        assert dataset.num_transitions == 4
        assert dataset.env_id == METADATA["dataset_id"]


def test_goal_dict_observations(tmp_path, minari_writer):
    rng = np.random.default_rng(2)
    T = 6
    episode = {
        "observations": {
            "observation": rng.normal(size=(T + 1, 4)),
            "achieved_goal": rng.normal(size=(T + 1, 2)),
            "desired_goal": rng.normal(size=(T + 1, 2)),
        },
        "actions": rng.normal(size=(T, 2)).astype(np.float32),
        "rewards": rng.normal(size=T),
        "terminations": np.zeros(T, dtype=bool),
        "truncations": np.eye(T, dtype=bool)[-1],
        "infos": {"goal": rng.normal(size=(T + 1, 2)), "qpos": rng.normal(size=(T + 1, 2))},
    }
    dataset = read_minari(minari_writer(tmp_path / "ds", [episode], METADATA))
    (ep,) = dataset.episodes
    assert dataset.obs_dim == 4
    np.testing.assert_allclose(
        ep.observations, episode["observations"]["observation"][:T], rtol=1e-6
    )
    for key in ("achieved_goal", "desired_goal"):
        np.testing.assert_array_equal(ep.extras[key], episode["observations"][key][:T])
    np.testing.assert_array_equal(ep.extras["infos/goal"], episode["infos"]["goal"][:T])
    assert sorted(ep.extras) == ["achieved_goal", "desired_goal", "infos/goal", "infos/qpos"]
    assert dataset.metadata["observation_keys"] == ["observation"]
    assert dataset.metadata["observation_key_dims"] == [4]


def test_nested_dict_observations(tmp_path, minari_writer):
    rng = np.random.default_rng(3)
    T = 5
    obs = {
        "observation": rng.normal(size=(T + 1, 3)),
        "desired_goal": {
            "microwave": rng.normal(size=(T + 1, 1)),
            "kettle": rng.normal(size=(T + 1, 2)),
        },
        "achieved_goal": {
            "microwave": rng.normal(size=(T + 1,)),
            "kettle": rng.normal(size=(T + 1, 2)),
        },
    }
    episode = {
        "observations": obs,
        "actions": rng.normal(size=(T, 9)).astype(np.float32),
        "rewards": rng.normal(size=T),
        "terminations": np.zeros(T, dtype=bool),
        "truncations": np.zeros(T, dtype=bool),
    }
    dataset = read_minari(minari_writer(tmp_path / "kitchen", [episode, episode], METADATA))
    order = [
        "achieved_goal/kettle",
        "achieved_goal/microwave",
        "desired_goal/kettle",
        "desired_goal/microwave",
        "observation",
    ]
    assert dataset.metadata["observation_keys"] == order
    assert dataset.metadata["observation_key_dims"] == [2, 1, 2, 1, 3]
    expected = np.concatenate(
        [
            obs["achieved_goal"]["kettle"][:T],
            obs["achieved_goal"]["microwave"][:T, None],
            obs["desired_goal"]["kettle"][:T],
            obs["desired_goal"]["microwave"][:T],
            obs["observation"][:T],
        ],
        axis=1,
    )
    assert dataset.obs_dim == 9
    np.testing.assert_allclose(dataset.episodes[1].observations, expected, rtol=1e-6)
    assert dataset.episodes[0].extras == {}


def test_bad_minari_inputs_name_the_file(tmp_path, minari_writer, make_box_episode):
    rng = np.random.default_rng(4)
    short = make_box_episode(rng, 4)
    short["observations"] = short["observations"][:4]  # T rows instead of T+1
    root = minari_writer(tmp_path / "short", [short], METADATA)
    with pytest.raises(CTPError, match=r"short.*mismatched lengths: observations 4"):
        read_minari(root)

    missing = make_box_episode(rng, 4)
    del missing["rewards"]
    root = minari_writer(tmp_path / "missing", [missing], METADATA)
    with pytest.raises(CTPError, match=r"missing.*episode_0.*'rewards'"):
        read_minari(root)

    ragged = make_box_episode(rng, 4)
    ragged["terminations"] = ragged["terminations"][:3]
    root = minari_writer(tmp_path / "ragged", [ragged], METADATA)
    with pytest.raises(CTPError, match=r"ragged.*actions 4, rewards 4, terminations 3"):
        read_minari(root)

    root = minari_writer(tmp_path / "none", [], METADATA)
    with pytest.raises(CTPError, match=r"none.*empty"):
        read_minari(root)

    (tmp_path / "plain").mkdir()
    with pytest.raises(CTPError, match=r"plain.*main_data.hdf5"):
        read_minari(tmp_path / "plain")

    root = minari_writer(tmp_path / "arrow", [make_box_episode(rng, 2)], {"data_format": "arrow"})
    with pytest.raises(CTPError, match=r"arrow.*'arrow'"):
        read_minari(root)
