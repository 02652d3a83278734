"""One entry point for every dataset on disk: detect the layout, read it, check the values."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np

from ctp.data.d4rl import open_hdf5, read_d4rl
from ctp.data.episodes import OfflineDataset
from ctp.data.minari import read_minari
from ctp.errors import CTPError


def detect_format(path: str | Path) -> str:
    """The layout of the dataset at `path`: "minari" or "d4rl".

    Minari: a directory, a file named `main_data.hdf5`, or an HDF5 file of `episode_<i>` groups
    with no flat `observations`. D4RL: any other HDF5 file (our own "ctp" files included).
    """
    path = Path(path)
    if not path.exists():
        raise CTPError(f"dataset {path} does not exist")
    if path.is_dir() or path.name == "main_data.hdf5":
        return "minari"
    with open_hdf5(path) as f:
        flat = isinstance(f.get("observations"), h5py.Dataset)
        grouped = isinstance(f.get("episode_0"), h5py.Group)
    return "minari" if grouped and not flat else "d4rl"


def load_dataset(
    path: str | Path,
    *,
    max_episode_steps: int | None = None,
    env_id: str | None = None,
    allow_nonfinite: bool = False,
) -> OfflineDataset:
    """Read a D4RL/ctp HDF5 file or a Minari dataset and check its values.

    Args:
        path: a flat HDF5 file, a Minari dataset directory or its `main_data.hdf5`.
        max_episode_steps: time limit for splitting D4RL files that have no `timeouts`. When None,
            the limit of the known task named by `env_id` or by the file is used; if there is no
            such task, there is no limit.
        env_id: the environment the data is for, when the caller knows it; it fills
            `dataset.env_id` if the file names none.
        allow_nonfinite: keep NaN/inf values instead of raising (for `ctp data info`).

    Raises:
        CTPError: one line naming `path`: missing, not HDF5, a missing required key, mismatched
            array lengths, NaN/inf values (key and count), or no transitions.
    """
    path = Path(path)
    if detect_format(path) == "minari":
        dataset = read_minari(path)
    else:
        if max_episode_steps is None:
            has_timeouts, file_env_id = _peek_d4rl(path)
            if not has_timeouts:
                max_episode_steps = _task_max_steps(env_id or file_env_id)
        dataset = read_d4rl(path, max_episode_steps=max_episode_steps)
    if dataset.env_id is None:
        dataset.env_id = env_id
    if not allow_nonfinite:
        bad = {key: n for key, n in nonfinite_counts(dataset).items() if n}
        if bad:
            listed = ", ".join(f"{key} ({n})" for key, n in bad.items())
            raise CTPError(f"dataset {path} has NaN or inf values in {listed}")
    return dataset


def nonfinite_counts(dataset: OfflineDataset) -> dict[str, int]:
    """Number of NaN/inf entries per float array (observations, actions, rewards, float extras)."""
    counts: dict[str, int] = {}
    for episode in dataset.episodes:
        arrays = {
            "observations": episode.observations,
            "actions": episode.actions,
            "rewards": episode.rewards,
            **episode.extras,
        }
        for key, array in arrays.items():
            if np.asarray(array).dtype.kind == "f":
                counts[key] = counts.get(key, 0) + int(np.count_nonzero(~np.isfinite(array)))
    return counts


def check_dims(
    dataset: OfflineDataset, env_id: str, *, obs_dim: int, act_dim: int | None = None
) -> None:
    """Raise a CTPError when the dataset's state (or action) width is not the environment's."""
    source = dataset.metadata.get("source_path", "(in memory)")
    for what, found, expected in (
        ("observation", dataset.obs_dim, obs_dim),
        ("action", dataset.act_dim, act_dim),
    ):
        if expected is not None and found != expected:
            raise CTPError(
                f"dataset {source} has {what} dimension {found} "
                f"but environment {env_id} expects {expected}"
            )


def _peek_d4rl(path: Path) -> tuple[bool, str | None]:
    """Whether a flat file has `timeouts`, and the env id it names (attribute or metadata)."""
    with open_hdf5(path) as f:
        has_timeouts = "timeouts" in f
        env_id = f.attrs.get("env_id")
        if env_id is None and isinstance(f.get("metadata/env_id"), h5py.Dataset):
            env_id = f["metadata/env_id"][()]
    return has_timeouts, env_id.decode() if isinstance(env_id, bytes) else env_id


def _task_max_steps(env_id: str | None) -> int | None:
    """`max_episode_steps` of the known task `env_id`, or None when unknown."""
    if env_id is None:
        return None
    from ctp.envs.registry import get_task

    try:
        return get_task(env_id).max_episode_steps
    except CTPError:
        return None
