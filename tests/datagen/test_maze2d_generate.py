"""The Maze2D generator: D4RL layout, relabelled rewards, one continuous path, atomic files."""

from __future__ import annotations

import h5py
import mujoco
import numpy as np
import pytest

from ctp.datagen.maze2d import DEFAULT_STEPS, generate_maze2d, next_cell_table
from ctp.envs.maze2d import MAZES, Maze2DEnv
from ctp.errors import CTPError

STEPS = 5000


def _read(path) -> tuple[dict[str, np.ndarray], dict]:
    with h5py.File(path, "r") as f:
        names: list[str] = []
        f.visititems(lambda k, v: names.append(k) if isinstance(v, h5py.Dataset) else None)
        return {k: f[k][()] for k in names}, dict(f.attrs)


@pytest.fixture(scope="module")
def umaze_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("gen") / "umaze.hdf5"
    summary = generate_maze2d("maze2d-umaze-v1", path, steps=STEPS, seed=3, progress=False)
    arrays, attrs = _read(path)
    return summary, arrays, attrs


def test_file_layout_and_summary(umaze_file):
    summary, arrays, attrs = umaze_file
    shapes = {"observations": 4, "actions": 2, "infos/goal": 2, "infos/qpos": 2, "infos/qvel": 2}
    for key, dim in shapes.items():
        assert arrays[key].shape == (STEPS, dim) and arrays[key].dtype == np.float32, key
    for key, dtype in [("rewards", np.float32), ("terminals", bool), ("timeouts", bool)]:
        assert arrays[key].shape == (STEPS,) and arrays[key].dtype == dtype, key
    np.testing.assert_array_equal(arrays["infos/qpos"], arrays["observations"][:, :2])
    np.testing.assert_array_equal(arrays["infos/qvel"], arrays["observations"][:, 2:])
    assert np.abs(arrays["actions"]).max() <= 1.0
    assert attrs["env_id"] == "maze2d-umaze-v1" and attrs["ctp_format"] == "ctp"
    assert attrs["seed"] == 3 and attrs["noisy"] == 0 and attrs["p_gain"] == 10.0
    assert summary["steps"] == STEPS and summary["episodes"] == int(arrays["timeouts"].sum())
    assert summary["steps_per_s"] > 0 and summary["seconds"] >= summary["loop_seconds"]


def test_rewards_are_one_exactly_within_half_of_the_fixed_goal(umaze_file):
    _, arrays, _ = umaze_file
    q = arrays["observations"][:, :2].astype(np.float64)
    within = np.linalg.norm(q - MAZES["umaze"].goal, axis=1) <= 0.5
    np.testing.assert_array_equal(arrays["rewards"], within.astype(np.float32))
    assert 0 < within.sum() < STEPS
    assert not arrays["terminals"].any()


def test_trajectory_is_continuous_across_target_changes(umaze_file):
    _, arrays, _ = umaze_file
    model = Maze2DEnv("umaze").model
    dt = model.opt.timestep
    mass = model.body_mass[1]
    max_force = model.actuator_gear[:, 0].max() * model.actuator_ctrlrange[:, 1].max()
    # qvel is clipped to 5 before each step, then one Euler step adds at most dt * F / m
    bound = dt * (5.0 + dt * max_force / mass)
    obs = arrays["observations"].astype(np.float64)
    step = np.diff(obs[:, :2], axis=0)  # (N-1, 2)
    assert np.abs(step).max() <= bound * 1.001
    # semi-implicit Euler: q_{k+1} - q_k = dt * v_{k+1} on every step, target change or not
    np.testing.assert_allclose(step, dt * obs[1:, 2:], atol=2e-6)
    changes = np.flatnonzero(arrays["timeouts"][:-1])
    assert len(changes) > 5
    assert np.abs(step[changes]).max() <= bound * 1.001
    np.testing.assert_allclose(step[changes], dt * obs[changes + 1, 2:], atol=2e-6)


def test_timeouts_split_targets(umaze_file):
    summary, arrays, _ = umaze_file
    timeouts, goals = arrays["timeouts"], arrays["infos/goal"]
    q = arrays["observations"][:, :2]
    assert timeouts[-1]
    ends = np.flatnonzero(timeouts)
    starts = np.concatenate([[0], ends[:-1] + 1])
    solved = 0
    for first, last in zip(starts, ends, strict=True):
        assert (goals[first : last + 1] == goals[first]).all()
        assert last - first + 1 <= 300
        if last < len(q) - 1:
            at_target = np.linalg.norm(q[last] - goals[last]) < 0.1
            assert at_target or last - first + 1 == 300
            solved += bool(at_target)
    assert solved == summary["goals_reached"]
    assert (np.any(goals[starts[1:]] != goals[ends[:-1]], axis=1)).all()
    cells = np.rint(goals).astype(int)
    assert np.abs(goals - cells).max() <= 0.1
    assert not MAZES["umaze"].walls[cells[:, 0], cells[:, 1]].any()


def test_same_seed_same_data_and_noise_changes_actions(tmp_path, umaze_file):
    _, arrays, _ = umaze_file
    again = tmp_path / "again.hdf5"
    generate_maze2d("maze2d-umaze-v1", again, steps=STEPS, seed=3, progress=False)
    np.testing.assert_array_equal(_read(again)[0]["observations"], arrays["observations"])
    noisy = tmp_path / "noisy.hdf5"
    generate_maze2d("maze2d-umaze-v1", noisy, steps=STEPS, seed=3, noisy=True, progress=False)
    noisy_arrays, attrs = _read(noisy)
    assert attrs["noisy"] == 1 and attrs["action_noise_std"] == 0.5
    assert np.abs(noisy_arrays["actions"]).max() <= 1.0
    assert not np.allclose(noisy_arrays["actions"], arrays["actions"])


def test_interrupted_generation_leaves_no_file(tmp_path, monkeypatch):
    real_step = mujoco.mj_step
    calls = {"n": 0}

    def interrupting_step(model, data):
        calls["n"] += 1
        if calls["n"] > 1500:
            raise KeyboardInterrupt
        real_step(model, data)

    monkeypatch.setattr(mujoco, "mj_step", interrupting_step)
    out = tmp_path / "sub" / "maze.hdf5"
    with pytest.raises(KeyboardInterrupt):
        generate_maze2d("maze2d-medium-v1", out, steps=STEPS, progress=True)
    assert not out.exists()
    assert not (tmp_path / "sub").exists() or not any((tmp_path / "sub").iterdir())


@pytest.mark.parametrize("maze", ["umaze", "medium", "large"])
def test_next_cell_table_follows_shortest_paths(maze):
    layout = MAZES[maze]
    cells = layout.free_cells
    table = next_cell_table(layout)
    # all-pairs shortest paths on the 4-connected free cells, independently (Floyd-Warshall)
    adjacent = np.abs(cells[:, None, :] - cells[None, :, :]).sum(-1) == 1  # (K, K)
    dist = np.where(adjacent, 1.0, np.inf)
    np.fill_diagonal(dist, 0.0)
    for k in range(len(cells)):
        dist = np.minimum(dist, dist[:, k : k + 1] + dist[k : k + 1, :])
    targets, sources = np.meshgrid(np.arange(len(cells)), np.arange(len(cells)), indexing="ij")
    nxt = table[targets, sources]
    off = targets != sources
    assert adjacent[sources[off], nxt[off]].all()
    remaining = dist[sources[off], targets[off]] - 1
    np.testing.assert_array_equal(dist[nxt[off], targets[off]], remaining)
    assert (nxt[~off] == targets[~off]).all()


def test_bad_inputs_raise_ctp_error(tmp_path):
    with pytest.raises(CTPError, match=r"not a Maze2D task|unknown environment id"):
        generate_maze2d("hopper-medium-v2", tmp_path / "x.hdf5", steps=10, progress=False)
    with pytest.raises(CTPError, match="unknown environment id"):
        generate_maze2d("maze2d-tiny-v1", tmp_path / "x.hdf5", steps=10, progress=False)
    with pytest.raises(CTPError, match="at least 1"):
        generate_maze2d("maze2d-umaze-v1", tmp_path / "x.hdf5", steps=0, progress=False)
    assert DEFAULT_STEPS == {
        "maze2d-umaze-v1": 1_000_000,
        "maze2d-medium-v1": 2_000_000,
        "maze2d-large-v1": 4_000_000,
    }
