"""DV's Maze2D goal-arrival paths: where they start and end, and the critic return they give."""

import json

import numpy as np
import pytest

from ctp.config import preset, with_paths
from ctp.data.episodes import Episode, OfflineDataset, goal_arrival_paths
from ctp.data.windows import JumpWindows
from ctp.errors import CTPError


def _episode(rewards: list[float]) -> Episode:
    T = len(rewards)
    rows = np.arange(T, dtype=np.float32)
    return Episode(
        observations=np.stack([rows, -rows], axis=1),  # (T, 2): row index, so slices are visible
        actions=rows[:, None].copy(),
        rewards=np.array(rewards, dtype=np.float32),
        terminals=np.zeros(T, dtype=bool),
        timeouts=np.zeros(T, dtype=bool),
        extras={"infos/goal": np.ones((T, 2), np.float32) * rows[:, None]},
    )


def _rows(dataset: OfflineDataset) -> list[list[int]]:
    return [e.observations[:, 0].astype(int).tolist() for e in dataset.episodes]


def test_paths_run_from_leaving_one_visit_to_arriving_at_the_next():
    # Visits at rows 3-4 and 7; rows 8-9 never reach the goal again.
    data = OfflineDataset([_episode([0, 0, 0, 1, 1, 0, 0, 1, 0, 0])], format="ctp")
    paths = goal_arrival_paths(data)
    assert _rows(paths) == [[0, 1, 2, 3], [5, 6, 7]]
    for path in paths.episodes:
        assert path.rewards[-1] == 1 and not path.rewards[:-1].any()
        assert path.terminals.tolist() == [False] * (len(path) - 1) + [True]
        assert not path.timeouts.any()
        np.testing.assert_array_equal(path.extras["infos/goal"][:, 0], path.observations[:, 0])
        np.testing.assert_array_equal(path.actions[:, 0], path.observations[:, 0])


def test_long_paths_keep_their_last_steps_and_a_visit_at_the_start_is_skipped():
    data = OfflineDataset(
        [_episode([1, 1, 0, 0, 0, 0, 1]), _episode([0, 0, 0, 0, 0, 1, 0, 1])], format="ctp"
    )
    assert _rows(goal_arrival_paths(data, max_length=3)) == [[4, 5, 6], [3, 4, 5], [6, 7]]
    assert _rows(goal_arrival_paths(data)) == [[2, 3, 4, 5, 6], [0, 1, 2, 3, 4, 5], [6, 7]]


def test_returns_count_the_steps_to_the_arrival_and_windows_stay_at_the_goal():
    data = goal_arrival_paths(OfflineDataset([_episode([0] * 9 + [1, 1, 0, 0, 1])], format="ctp"))
    windows = JumpWindows(data, horizon=4, stride=3, gamma=1.0, reward_offset=-1.0)
    # Paths: rows 0..9 (arrival at 9) and rows 11..13 (arrival at 13).
    expected = [-(9 - k) for k in range(10)] + [-(13 - k) for k in (11, 12, 13)]
    np.testing.assert_array_equal(windows.returns, np.array(expected, np.float32))
    batch = windows.batch(np.array([7, 9, 10]))  # flat row 10 is row 11, the second path's start
    # (3, H = 4) row indices: clipped at each path's arrival, so a plan past it stays there.
    assert batch.states[:, :, 0].astype(int).tolist() == [
        [7, 9, 9, 9],
        [9, 9, 9, 9],
        [11, 13, 13, 13],
    ]


def test_data_without_a_goal_step_is_refused():
    with pytest.raises(CTPError, match="no step of the maze2d-umaze-v1 dataset has reward 1"):
        goal_arrival_paths(OfflineDataset([_episode([0, 0, 0])], "ctp", "maze2d-umaze-v1"))
    with pytest.raises(CTPError, match="max_length"):
        goal_arrival_paths(OfflineDataset([_episode([0, 1])], "ctp"), max_length=1)


def test_with_paths_sets_the_critic_targets_with_the_paths():
    cpu = preset("cpu", "maze2d-medium-v1")
    dv = with_paths(cpu, "goal_arrivals")
    assert (dv.data.paths, dv.data.reward_offset, dv.data.gamma) == ("goal_arrivals", -1.0, 1.0)
    back = with_paths(dv, "episodes")
    assert back.data == cpu.data
    assert type(dv).from_json(dv.to_json()) == dv
    with pytest.raises(CTPError, match="unknown paths"):
        with_paths(cpu, "segments")
    with pytest.raises(CTPError, match="hopper-medium-v2 is a locomotion task"):
        with_paths(preset("cpu", "hopper-medium-v2"), "goal_arrivals")


def test_cli_train_dry_run_takes_the_paths(capsys):
    from ctp.cli import main

    main(["train", "maze2d-large-v1", "--dataset", "x.hdf5", "--out", "run", "--preset", "cpu",
          "--paths", "goal_arrivals", "--dry-run"])  # fmt: skip
    data = json.loads(capsys.readouterr().out)["data"]
    assert (data["paths"], data["reward_offset"], data["gamma"]) == ("goal_arrivals", -1.0, 1.0)
