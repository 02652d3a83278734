"""Small datasets from random-action rollouts, written in the real D4RL or Minari file layout.

These files exist to check the data pipeline end to end (readers, windows, training loops) on a
machine without the real datasets. They are *not* D4RL data: the policy is uniform random
actions, so returns are near each task's reference minimum. Every file says so: the HDF5 root
attribute `note` (and Minari's `metadata.json` "note") is `PIPELINE_NOTE`.

* layout="d4rl": one flat HDF5 file, D4RL's keys `observations (N, obs_dim) float32`,
  `actions (N, act_dim) float32`, `rewards (N,) float32`, `terminals (N,) bool`,
  `timeouts (N,) bool`; for antmaze also `infos/goal (N, 2)`, `infos/qpos (N, 15)` and
  `infos/qvel (N, 14)` as in D4RL's antmaze files. Observations are the task env's D4RL layout.
* layout="minari": a dataset directory `out/` with `data/main_data.hdf5` (groups `episode_<i>`
  holding `observations` with T+1 rows, a group of datasets for dict observations, `actions`,
  `rewards`, `terminations`, `truncations`, `infos/<key>` with T+1 rows) and `metadata.json`.
  Observations are what Minari records: the gymnasium env's own observation (PointMaze's and
  AntMaze's {observation, achieved_goal, desired_goal} in gymnasium's frame, FrankaKitchen's
  nested goal dicts, flat Boxes elsewhere), and PointMaze actions in gymnasium's frame. A D4RL
  antmaze id is recorded under its Minari counterpart.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

import h5py
import numpy as np

from ctp.data.d4rl import write_d4rl_file
from ctp.envs.registry import TaskInfo, get_task
from ctp.errors import CTPError

PIPELINE_NOTE = "pipeline check data: not a D4RL dataset"
POLICY = "uniform random actions"

Layout = Literal["d4rl", "minari"]


def rollout_dataset(
    env_id: str,
    *,
    episodes: int,
    max_steps: int,
    seed: int,
    layout: Layout,
    out: Path,
) -> Path:
    """Roll out uniform random actions in `env_id`'s env and write the transitions.

    Args:
        env_id: a task id or alias known to `ctp.envs.registry`.
        episodes: number of episodes, each ending at termination, the env's time limit or
            `max_steps` steps (a timeout), whichever comes first.
        max_steps: step cap per episode.
        seed: seeds the env resets (seed + episode index) and the action sampler.
        layout: "d4rl" (flat HDF5 file at `out`) or "minari" (dataset directory `out`).
        out: the file (d4rl) or directory (minari) to write.

    Returns:
        The written path: the HDF5 file for "d4rl", the dataset directory for "minari".

    Raises:
        CTPError: episodes or max_steps below 1, an unknown layout, or (minari) a task without a
            Minari dataset id.
    """
    if episodes < 1 or max_steps < 1:
        raise CTPError(f"episodes ({episodes}) and max_steps ({max_steps}) must be at least 1")
    task = get_task(env_id)
    out = Path(out)
    if layout == "d4rl":
        return _write_d4rl(task, episodes, max_steps, seed, out)
    if layout == "minari":
        return _write_minari(task, episodes, max_steps, seed, out)
    raise CTPError(f"unknown dataset layout {layout!r}; expected 'd4rl' or 'minari'")


def minari_dataset_id(task: TaskInfo) -> str:
    """The Minari dataset id recorded for `task` (its name, a Minari alias, or antmaze's pair)."""
    from ctp.envs import antmaze

    if "/" in task.name:
        return task.name
    for alias in task.aliases:
        if "/" in alias:
            return alias
    if task.name in antmaze.MINARI_IDS:
        return antmaze.MINARI_IDS[task.name]
    raise CTPError(f"task {task.name} has no Minari dataset (e.g. Minari has no medium-expert)")


def _rollouts(
    env: Any, episodes: int, max_steps: int, seed: int, extra: Any = None
) -> list[dict[str, Any]]:
    """Random-action episodes: per episode the T+1 observations, T actions/rewards/flags, and
    the T+1 info dicts (the reset's first), each info extended by `extra(env)` when given."""
    env.action_space.seed(seed)
    runs = []
    for index in range(episodes):
        obs, info = env.reset(seed=seed + index)
        run: dict[str, Any] = {"seed": seed + index, "observations": [obs], "infos": [info]}
        for key in ("actions", "rewards", "terminations", "truncations"):
            run[key] = []
        if extra is not None:
            info.update(extra(env))
        for step in range(max_steps):
            action = env.action_space.sample()
            obs, reward, terminated, truncated, info = env.step(action)
            truncated = bool(truncated or (step == max_steps - 1 and not terminated))
            if extra is not None:
                info = {**info, **extra(env)}
            run["observations"].append(obs)
            run["infos"].append(info)
            run["actions"].append(np.asarray(action, dtype=np.float32))
            run["rewards"].append(float(reward))
            run["terminations"].append(bool(terminated))
            run["truncations"].append(truncated)
            if terminated or truncated:
                break
        runs.append(run)
    env.close()
    return runs


def _antmaze_state(env: Any) -> dict[str, np.ndarray]:
    """qpos (15,), qvel (14,) of the ant and the goal (2,) in the env's frame, as D4RL's and
    Minari's antmaze infos hold them."""
    from ctp.envs.antmaze import D4RLAntMaze

    if isinstance(env, D4RLAntMaze):
        qpos, qvel = env.state()
        return {"qpos": qpos, "qvel": qvel, "goal": env.goal}
    inner = env.unwrapped
    data = inner.ant_env.data
    goal = np.asarray(inner.goal, dtype=np.float64).copy()
    return {"qpos": data.qpos[:15].copy(), "qvel": data.qvel[:14].copy(), "goal": goal}


def _write_d4rl(task: TaskInfo, episodes: int, max_steps: int, seed: int, out: Path) -> Path:
    env = task.make_env()
    extra = _antmaze_state if task.domain == "antmaze" else None
    runs = _rollouts(env, episodes, max_steps, seed, extra)
    arrays: dict[str, np.ndarray] = {
        # Row k holds s_k and the transition from it; the final observation s_T is not stored.
        "observations": np.concatenate([np.stack(r["observations"][:-1]) for r in runs]),
        "actions": np.concatenate([np.stack(r["actions"]) for r in runs]),
        "rewards": np.concatenate([np.asarray(r["rewards"]) for r in runs]),
        "terminals": np.concatenate([np.asarray(r["terminations"]) for r in runs]),
        "timeouts": np.concatenate([np.asarray(r["truncations"]) for r in runs]),
    }
    arrays["observations"] = arrays["observations"].astype(np.float32)  # (N, obs_dim)
    arrays["rewards"] = arrays["rewards"].astype(np.float32)
    if task.domain == "antmaze":
        for key in ("goal", "qpos", "qvel"):
            rows = [np.stack([info[key] for info in r["infos"][:-1]]) for r in runs]
            arrays[f"infos/{key}"] = np.concatenate(rows).astype(np.float32)
    attrs = {"note": PIPELINE_NOTE, "env_id": task.name, "policy": POLICY, "seed": seed}
    write_d4rl_file(out, arrays, attrs)
    return out


def _write_minari(task: TaskInfo, episodes: int, max_steps: int, seed: int, out: Path) -> Path:
    dataset_id = minari_dataset_id(task)
    minari_task = get_task(dataset_id)
    native = {"native": True} if minari_task.domain in ("maze2d", "antmaze", "kitchen") else {}
    env = minari_task.make_env(**native)
    spec = env.spec.to_json() if env.spec is not None else None
    extra = _antmaze_state if minari_task.domain == "antmaze" else None
    runs = _rollouts(env, episodes, max_steps, seed, extra)

    data_dir = out / "data"
    data_dir.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".main_data.", suffix=".tmp", dir=data_dir)
    os.close(fd)
    try:
        with h5py.File(tmp, "w") as f:
            f.attrs["note"] = PIPELINE_NOTE
            for index, run in enumerate(runs):
                _write_episode(f.create_group(f"episode_{index}"), index, run)
        os.replace(tmp, data_dir / "main_data.hdf5")
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise

    total_steps = sum(len(run["actions"]) for run in runs)
    metadata = {
        "dataset_id": dataset_id,
        "total_episodes": len(runs),
        "total_steps": total_steps,
        "ref_min_score": minari_task.ref_min_score,
        "ref_max_score": minari_task.ref_max_score,
        "data_format": "hdf5",
        "env_spec": spec,
        "algorithm_name": POLICY,
        "author": "ctp.envs.synthetic",
        "note": PIPELINE_NOTE,
    }
    (out / "metadata.json").write_text(json.dumps(metadata, indent=2))
    return out


def _write_episode(group: h5py.Group, index: int, run: dict[str, Any]) -> None:
    rewards = np.asarray(run["rewards"], dtype=np.float64)
    group.attrs["id"] = index
    group.attrs["seed"] = run["seed"]
    group.attrs["total_steps"] = len(rewards)
    for stat in ("sum", "mean", "std", "min", "max"):
        group.attrs[f"rewards_{stat}"] = float(getattr(np, stat)(rewards))
    _write_tree(group, "observations", _stack(run["observations"]))  # T+1 rows
    group.create_dataset("actions", data=np.stack(run["actions"]))  # (T, act_dim) float32
    group.create_dataset("rewards", data=rewards)
    group.create_dataset("terminations", data=np.asarray(run["terminations"], dtype=bool))
    group.create_dataset("truncations", data=np.asarray(run["truncations"], dtype=bool))
    infos = _numeric_infos(run["infos"])
    info_group = group.create_group("infos")
    for key, value in infos.items():
        info_group.create_dataset(key, data=value)  # (T+1, ...)


def _stack(items: list[Any]) -> Any:
    """A list of equal-structure observations (arrays or nested dicts) -> stacked arrays."""
    if isinstance(items[0], Mapping):
        return {key: _stack([item[key] for item in items]) for key in items[0]}
    return np.stack([np.asarray(item) for item in items])


def _write_tree(group: h5py.Group, name: str, value: Any) -> None:
    if isinstance(value, Mapping):
        sub = group.create_group(name)
        for key, child in value.items():
            _write_tree(sub, key, child)
    else:
        group.create_dataset(name, data=value)


def _numeric_infos(infos: list[dict[str, Any]]) -> dict[str, np.ndarray]:
    """Info keys present at every step with numeric values of one shape, stacked (T+1, ...)."""
    stacked: dict[str, np.ndarray] = {}
    for key in infos[0]:
        values = [info.get(key) for info in infos]
        if any(v is None or isinstance(v, list | tuple | str) for v in values):
            continue
        arrays = [np.asarray(v) for v in values]
        if any(a.dtype.kind not in "biuf" for a in arrays):
            continue
        if len({a.shape for a in arrays}) == 1:
            stacked[key] = np.stack(arrays)
    return stacked
