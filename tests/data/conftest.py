"""Writers of small Minari-layout datasets for the reader tests."""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping
from pathlib import Path

import h5py
import numpy as np
import pytest


def _write_tree(group: h5py.Group, name: str, value: np.ndarray | Mapping) -> None:
    if isinstance(value, Mapping):
        sub = group.create_group(name)
        for key, item in value.items():
            _write_tree(sub, key, item)
    else:
        group.create_dataset(name, data=value)


def write_minari(
    root: Path,
    episodes: list[dict],
    metadata: dict | None = None,
    *,
    names: list[str] | None = None,
) -> Path:
    """Write `root/data/main_data.hdf5` (one group per episode) and `root/data/metadata.json`."""
    data = root / "data"
    data.mkdir(parents=True)
    with h5py.File(data / "main_data.hdf5", "w") as f:
        for i, episode in enumerate(episodes):
            group = f.create_group(names[i] if names else f"episode_{i}")
            for key, value in episode.items():
                _write_tree(group, key, value)
    (data / "metadata.json").write_text(json.dumps(metadata or {}))
    return root


def box_episode(rng: np.random.Generator, T: int, obs_dim: int = 3, act_dim: int = 2) -> dict:
    """A Minari episode with Box observations: observations has T+1 rows."""
    terminations = np.zeros(T, dtype=bool)
    truncations = np.zeros(T, dtype=bool)
    truncations[-1] = True
    return {
        "observations": rng.normal(size=(T + 1, obs_dim)),
        "actions": rng.normal(size=(T, act_dim)).astype(np.float32),
        "rewards": rng.normal(size=T),
        "terminations": terminations,
        "truncations": truncations,
        "infos": {"success": rng.random(T + 1) < 0.5},
    }


@pytest.fixture
def minari_writer() -> Callable[..., Path]:
    return write_minari


@pytest.fixture
def make_box_episode() -> Callable[..., dict]:
    return box_episode
