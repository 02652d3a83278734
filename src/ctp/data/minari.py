"""Minari datasets read with h5py and json alone (no `minari` import).

On disk a Minari dataset is `<name>/data/main_data.hdf5` plus `metadata.json` beside it. The HDF5
file holds one group per episode, `episode_<i>`, each with `observations` (T+1 rows: the final
observation is included), `actions (T, act_dim)`, `rewards (T,)`, `terminations (T,)`,
`truncations (T,)` and `infos/<key>` (T+1 rows). Dict observations are groups of datasets.

Mapping to an `Episode` of T steps:
* observations: the first T rows. The final observation s_T is dropped (kept nowhere), so every
  per-step array has T rows like the D4RL layout.
* Box observations are used as they are. A Dict with exactly the keys {observation,
  achieved_goal, desired_goal}, each a plain array (PointMaze, AntMaze), uses `observation` as
  the state and keeps `achieved_goal` and `desired_goal` as extras of those names. Any other Dict
  layout (e.g. FrankaKitchen's nested goals) is flattened by concatenating every leaf array in
  sorted key-path order (paths compared component by component); the order is recorded in
  `metadata["observation_keys"]` and the widths in `metadata["observation_key_dims"]`.
* terminations -> terminals, truncations -> timeouts.
* infos/<key> with T+1 rows -> extras "infos/<key>" with the first T rows (the info that came with
  s_k); infos with T rows are kept whole; other infos are left out.
* metadata.json -> metadata (dataset_id, ref_min_score, ref_max_score, ...); env id = dataset_id.
"""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
from h5py import h5d, h5o, h5s

from ctp.data.d4rl import check_lengths, open_hdf5
from ctp.data.episodes import Episode, OfflineDataset
from ctp.errors import CTPError

_GOAL_KEYS = ("observation", "achieved_goal", "desired_goal")
_STEP_KEYS = ("actions", "rewards", "terminations", "truncations")


def find_minari_file(path: str | Path) -> Path:
    """The `main_data.hdf5` of a Minari dataset given its directory, its `data/` or the file."""
    path = Path(path)
    if not path.exists():
        raise CTPError(f"dataset {path} does not exist")
    if path.is_file():
        return path
    for candidate in (path / "data" / "main_data.hdf5", path / "main_data.hdf5"):
        if candidate.is_file():
            return candidate
    raise CTPError(f"dataset {path} is a directory without data/main_data.hdf5 (not Minari)")


def read_minari(path: str | Path) -> OfflineDataset:
    """Read a Minari HDF5 dataset (see the module docstring for the mapping) into episodes.

    Args:
        path: the dataset directory (holding `data/main_data.hdf5`), its `data/` folder, or the
            `main_data.hdf5` file. `metadata.json` is looked for next to the HDF5 file, then one
            folder up; without it the metadata is empty and the env id None.

    Raises:
        CTPError: missing or non-HDF5 file, an episode lacking a required key, arrays of
            mismatched lengths, a non-HDF5 Minari data format, or no transitions at all.
    """
    data_file = find_minari_file(path)
    metadata = _read_metadata_json(data_file)
    if metadata.get("data_format", "hdf5") != "hdf5":
        raise CTPError(
            f"dataset {data_file} uses Minari data format {metadata['data_format']!r}; "
            "only 'hdf5' can be read"
        )

    with open_hdf5(data_file) as f:
        groups = _read_episode_arrays(f)
    episodes: list[Episode] = []
    layout: list[tuple[str, int]] | None = None
    for name in sorted(groups, key=_episode_index):
        episode, episode_layout = _read_episode(groups[name], f"{data_file} {name}")
        if layout is not None and episode_layout != layout:
            raise CTPError(
                f"dataset {data_file} {name} has observation layout {episode_layout}, "
                f"earlier episodes have {layout}"
            )
        layout = episode_layout
        if len(episode) > 0:
            episodes.append(episode)
    if not episodes:
        raise CTPError(f"dataset {data_file} is empty (0 transitions)")

    if layout:
        metadata["observation_keys"] = [key for key, _ in layout]
        metadata["observation_key_dims"] = [dim for _, dim in layout]
    metadata["source_path"] = str(data_file)
    return OfflineDataset(
        episodes=episodes, format="minari", env_id=metadata.get("dataset_id"), metadata=metadata
    )


def _read_metadata_json(data_file: Path) -> dict:
    for candidate in (
        data_file.parent / "metadata.json",
        data_file.parent.parent / "metadata.json",
    ):
        if candidate.is_file():
            try:
                return dict(json.loads(candidate.read_text()))
            except (TypeError, ValueError):
                raise CTPError(f"dataset metadata {candidate} is not a valid JSON object") from None
    return {}


def _episode_index(name: str) -> int | None:
    prefix, _, number = name.partition("_")
    return int(number) if prefix == "episode" and number.isdigit() else None


def _read_episode_arrays(f: h5py.File) -> dict[str, dict[str, np.ndarray]]:
    """{"episode_<i>": {key path inside the episode: array}} for every dataset in the file.

    One traversal through h5py's low-level API: building high-level h5py objects costs more
    than reading a small dataset, and a Minari file holds thousands of them.
    """
    groups: dict[str, dict[str, np.ndarray]] = {}

    def visit(name: bytes, info: h5o.ObjInfo) -> None:
        path = name.decode()
        episode, _, key = path.partition("/")
        if info.type == h5o.TYPE_DATASET and key and _episode_index(episode) is not None:
            groups.setdefault(episode, {})[key] = _read_array(f, path)

    h5o.visit(f.id, visit, info=True)
    return groups


def _read_array(f: h5py.File, path: str) -> np.ndarray:
    dataset = h5d.open(f.id, path.encode())
    if dataset.dtype.kind not in "biuf":
        return f[path][()]  # strings and other types: let h5py convert them
    array = np.empty(dataset.shape, dtype=dataset.dtype)
    if array.size:
        dataset.read(h5s.ALL, h5s.ALL, array)
    return array


def _read_episode(
    arrays: dict[str, np.ndarray], where: str
) -> tuple[Episode, list[tuple[str, int]]]:
    """One episode's arrays -> (Episode, [(observation leaf key, width)]; [] for Box)."""
    if any(key.startswith("actions/") for key in arrays):
        raise CTPError(f"dataset {where} has Dict actions, which are not supported")
    for key in ("observations", *_STEP_KEYS):
        if key not in arrays and not any(k.startswith(f"{key}/") for k in arrays):
            raise CTPError(f"dataset {where} is missing required key {key!r}")
    check_lengths(where, {key: _rows(arrays[key]) for key in _STEP_KEYS})
    T = _rows(arrays["actions"])

    observations, layout, extras = _read_observations(_subtree(arrays, "observations"), where, T)
    for key, leaf in _subtree(arrays, "infos"):
        if key and _rows(leaf) in (T, T + 1) and leaf.dtype.kind in "biuf":
            extras[f"infos/{key}"] = leaf[:T]

    episode = Episode(
        observations=observations,
        actions=_flat_rows(arrays["actions"], T).astype(np.float32, copy=False),
        rewards=arrays["rewards"].reshape(T).astype(np.float32, copy=False),
        terminals=arrays["terminations"].reshape(T).astype(bool),
        timeouts=arrays["truncations"].reshape(T).astype(bool),
        extras=extras,
    )
    return episode, layout


def _read_observations(
    leaves: list[tuple[str, np.ndarray]], where: str, T: int
) -> tuple[np.ndarray, list[tuple[str, int]], dict[str, np.ndarray]]:
    """(T, obs_dim) float32 states, the [(leaf key, width)] concatenated into them, goal extras.

    `leaves` is [("", array)] for a Box observation, else the sorted (key path, array) leaves.
    """
    for key, leaf in leaves:
        if _rows(leaf) != T + 1:
            name = "/".join(filter(None, ("observations", key)))
            raise CTPError(
                f"dataset {where} has arrays of mismatched lengths: {name} {_rows(leaf)} "
                f"(expected actions {T} + 1 for the final observation)"
            )

    extras: dict[str, np.ndarray] = {}
    by_key = dict(leaves)
    if sorted(by_key) == sorted(_GOAL_KEYS):
        # Goal-conditioned Dict: the state is `observation`, the goals ride along as extras.
        extras = {key: by_key[key][:T] for key in ("achieved_goal", "desired_goal")}
        leaves = [("observation", by_key["observation"])]
    parts = [_flat_rows(leaf[:T], T).astype(np.float32, copy=False) for _, leaf in leaves]
    layout = [(key, part.shape[1]) for (key, _), part in zip(leaves, parts, strict=True) if key]
    return np.concatenate(parts, axis=1), layout, extras  # (T, obs_dim)


def _subtree(arrays: dict[str, np.ndarray], prefix: str) -> list[tuple[str, np.ndarray]]:
    """[("", array)] if `prefix` is itself an array, else its leaves sorted by path components."""
    if prefix in arrays:
        return [("", arrays[prefix])]
    leaves = [
        (key.removeprefix(f"{prefix}/"), value)
        for key, value in arrays.items()
        if key.startswith(f"{prefix}/")
    ]
    return sorted(leaves, key=lambda item: item[0].split("/"))


def _rows(array: np.ndarray) -> int:
    return int(np.shape(array)[0]) if np.ndim(array) else 0


def _flat_rows(array: np.ndarray, T: int) -> np.ndarray:
    """(T, ...) -> (T, width), also for T = 0 where reshape(T, -1) cannot infer the width."""
    return array.reshape(T, int(np.prod(array.shape[1:], dtype=np.int64)))
