from __future__ import annotations

import h5py
import numpy as np
import pytest

from ctp.data.d4rl import read_d4rl, split_points, write_d4rl_file, write_dataset
from ctp.data.episodes import Episode, OfflineDataset


def _flat(rng: np.random.Generator, N: int, obs_dim: int = 4, act_dim: int = 2) -> dict:
    return {
        "observations": rng.normal(size=(N, obs_dim)).astype(np.float32),
        "actions": rng.normal(size=(N, act_dim)).astype(np.float32),
        "rewards": rng.normal(size=N).astype(np.float32),
        "terminals": np.zeros(N, dtype=bool),
    }


def _lengths(dataset: OfflineDataset) -> list[int]:
    return [len(e) for e in dataset.episodes]


def _reference_split(terminals, timeouts, max_episode_steps):
    """Episode lengths by a plain loop: end after a terminal, a timeout or the limit-th step."""
    lengths, step = [], 0
    for i in range(len(terminals)):
        step += 1
        limit = timeouts[i] if timeouts is not None else step == max_episode_steps
        if terminals[i] or limit:
            lengths.append(step)
            step = 0
    if step:
        lengths.append(step)
    return lengths


def test_split_on_terminals_keeps_trailing_episode(tmp_path):
    rng = np.random.default_rng(0)
    arrays = _flat(rng, 10)
    arrays["terminals"][[2, 6]] = True
    arrays["rewards"] = arrays["rewards"].reshape(10, 1)  # (N, 1) is squeezed
    write_d4rl_file(tmp_path / "t.hdf5", arrays)
    dataset = read_d4rl(tmp_path / "t.hdf5")
    assert dataset.format == "d4rl" and dataset.env_id is None
    assert _lengths(dataset) == [3, 4, 3]
    assert dataset.episodes[0].terminals.tolist() == [False, False, True]
    assert not dataset.episodes[2].terminals[-1]  # the unfinished tail is kept
    np.testing.assert_array_equal(dataset.concatenated("observations"), arrays["observations"])
    np.testing.assert_array_equal(dataset.concatenated("rewards"), arrays["rewards"][:, 0])
    assert dataset.episodes[1].rewards.shape == (4,)


def test_split_on_timeouts_and_terminals(tmp_path):
    rng = np.random.default_rng(1)
    arrays = _flat(rng, 12)
    arrays["terminals"][4] = True
    arrays["timeouts"] = np.zeros(12, dtype=bool)
    arrays["timeouts"][[1, 8, 11]] = True
    write_d4rl_file(tmp_path / "t.hdf5", arrays)
    dataset = read_d4rl(tmp_path / "t.hdf5", max_episode_steps=3)  # ignored: timeouts exist
    assert _lengths(dataset) == [2, 3, 4, 3]
    assert dataset.episodes[2].timeouts.tolist() == [False, False, False, True]
    assert dataset.num_transitions == 12


def test_fallback_length_without_timeouts(tmp_path):
    rng = np.random.default_rng(2)
    arrays = _flat(rng, 17)
    arrays["terminals"][[3, 9]] = True
    write_d4rl_file(tmp_path / "t.hdf5", arrays)
    dataset = read_d4rl(tmp_path / "t.hdf5", max_episode_steps=3)
    expected = _reference_split(arrays["terminals"], None, 3)
    assert _lengths(dataset) == expected == [3, 1, 3, 3, 3, 3, 1]
    # Reconstructed time-limit ends are flagged, terminal ends are not.
    assert [bool(e.timeouts[-1]) for e in dataset.episodes] == [
        True, False, True, False, True, True, False
    ]  # fmt: skip
    assert not np.any(dataset.concatenated("timeouts") & dataset.concatenated("terminals"))
    # No limit: terminals alone split.
    assert _lengths(read_d4rl(tmp_path / "t.hdf5")) == [4, 6, 7]


@pytest.mark.parametrize("seed", range(5))
def test_split_points_matches_loop(seed):
    rng = np.random.default_rng(seed)
    N = 200
    terminals = rng.random(N) < 0.05
    for timeouts, limit in ((None, 7), (rng.random(N) < 0.05, None), (None, None)):
        _, ends = split_points(terminals, timeouts, limit)
        lengths = np.diff(np.concatenate([[0], ends])).tolist()
        assert lengths == _reference_split(terminals, timeouts, limit or N + 1)


def test_infos_and_metadata(tmp_path):
    rng = np.random.default_rng(3)
    arrays = _flat(rng, 6)
    arrays["timeouts"] = np.array([0, 0, 1, 0, 0, 1], dtype=bool)
    arrays["infos/goal"] = rng.normal(size=(6, 2))
    arrays["infos/qpos"] = rng.normal(size=(6, 2))
    arrays["infos/short"] = np.zeros(3)  # not N rows: left out
    arrays["metadata/algorithm"] = np.asarray("SAC")
    arrays["metadata/iteration"] = np.asarray(7)
    arrays["metadata/env_id"] = np.asarray("maze2d-umaze-v1")
    write_d4rl_file(tmp_path / "t.hdf5", arrays)
    dataset = read_d4rl(tmp_path / "t.hdf5")
    assert dataset.env_id == "maze2d-umaze-v1"
    assert sorted(dataset.episodes[0].extras) == ["infos/goal", "infos/qpos"]
    np.testing.assert_array_equal(
        dataset.episodes[1].extras["infos/goal"], arrays["infos/goal"][3:]
    )
    assert dataset.metadata["algorithm"] == "SAC"
    assert dataset.metadata["iteration"] == 7
    assert dataset.metadata["source_path"] == str(tmp_path / "t.hdf5")


def test_env_id_attribute_and_ctp_format(tmp_path):
    arrays = _flat(np.random.default_rng(4), 5)
    write_d4rl_file(
        tmp_path / "t.hdf5", arrays, {"ctp_format": "ctp", "env_id": "hopper-medium-v2"}
    )
    dataset = read_d4rl(tmp_path / "t.hdf5")
    assert dataset.format == "ctp"
    assert dataset.env_id == "hopper-medium-v2"


def _episode(rng, T, *, terminal=False, timeout=False, extras=True) -> Episode:
    terminals = np.zeros(T, dtype=bool)
    timeouts = np.zeros(T, dtype=bool)
    terminals[-1], timeouts[-1] = terminal, timeout
    return Episode(
        observations=rng.normal(size=(T, 3)).astype(np.float32),
        actions=rng.normal(size=(T, 2)).astype(np.float32),
        rewards=rng.normal(size=T).astype(np.float32),
        terminals=terminals,
        timeouts=timeouts,
        extras={"infos/goal": rng.normal(size=(T, 2)), "achieved_goal": rng.normal(size=(T, 2))}
        if extras
        else {},
    )


def test_write_dataset_round_trip(tmp_path):
    rng = np.random.default_rng(5)
    # The second episode ends with neither flag: the writer marks it as a timeout.
    episodes = [
        _episode(rng, 4, terminal=True),
        _episode(rng, 1),
        _episode(rng, 6, timeout=True),
        _episode(rng, 3),
    ]
    metadata = {
        "ref_min_score": -20.5,
        "ref_max_score": 3234.3,
        "dataset_id": "D4RL/pointmaze/umaze-v2",
        "observation_keys": ["a/x", "b"],
        "observation_key_dims": [2, 1],
        "total_steps": 14,
        "continuing": True,
        "env_spec": {"id": "PointMaze_UMaze-v3", "kwargs": {"maze_map": [[1, 1], [1, 0]]}},
        "author": None,
        "empty": [],
        "mixed": ["a", 1],
        "ragged": [[1, 2], [3]],
        "source_path": "ignored",
    }
    original = OfflineDataset(
        episodes, format="minari", env_id="D4RL/pointmaze/umaze-v2", metadata=metadata
    )
    write_dataset(tmp_path / "out" / "c.hdf5", original)
    with h5py.File(tmp_path / "out" / "c.hdf5") as f:
        assert f.attrs["ctp_format"] == "ctp"
        assert set(f) >= {"observations", "actions", "rewards", "terminals", "timeouts", "infos"}
    back = read_d4rl(tmp_path / "out" / "c.hdf5")
    assert back.format == "ctp"
    assert back.env_id == original.env_id
    assert _lengths(back) == [4, 1, 6, 3]
    for a, b in zip(original.episodes, back.episodes, strict=True):
        for key in ("observations", "actions", "rewards", "terminals"):
            np.testing.assert_array_equal(getattr(a, key), getattr(b, key))
        assert set(a.extras) == set(b.extras)
        for key in a.extras:
            np.testing.assert_array_equal(a.extras[key], b.extras[key])
    assert back.episodes[1].timeouts.tolist() == [True]
    assert not back.episodes[3].timeouts[-1]
    expected = {k: v for k, v in metadata.items() if k != "source_path"}
    assert {k: v for k, v in back.metadata.items() if k != "source_path"} == expected


def test_write_dataset_rejects_inconsistent_extras(tmp_path):
    rng = np.random.default_rng(6)
    dataset = OfflineDataset([_episode(rng, 3), _episode(rng, 3, extras=False)], format="ctp")
    with pytest.raises(ValueError, match="extras"):
        write_dataset(tmp_path / "c.hdf5", dataset)
    assert not (tmp_path / "c.hdf5").exists()
