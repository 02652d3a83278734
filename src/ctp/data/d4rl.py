"""D4RL flat HDF5 files: the writer (atomic) lives here; the reader follows below it.

The layout is one long array per key (`observations (N, obs_dim)`, `actions`, `rewards`,
`terminals`, optional `timeouts`, `infos/*`, `metadata/*`) with no per-episode groups; episodes
are recovered from the terminal and time-limit flags.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Mapping
from pathlib import Path

import h5py
import numpy as np

from ctp.data.episodes import Episode, OfflineDataset
from ctp.errors import CTPError


def write_d4rl_file(
    path: str | Path,
    arrays: Mapping[str, np.ndarray],
    attrs: Mapping[str, str | int | float] | None = None,
) -> None:
    """Write flat arrays in the D4RL layout, atomically.

    Keys with "/" (e.g. "infos/goal", "metadata/env_id") become nested groups, as in D4RL's files.
    The file is written next to `path` under a temporary name and renamed into place only when
    complete, so an interrupted write never leaves a half-written file under `path`.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        with h5py.File(tmp, "w") as f:
            for key, value in arrays.items():
                value = np.asarray(value)
                if value.dtype.kind in "US":
                    f.create_dataset(key, data=value.astype(h5py.string_dtype()))
                elif value.ndim == 0:
                    f.create_dataset(key, data=value)
                else:
                    f.create_dataset(key, data=value, compression="gzip", compression_opts=1)
            for key, value in (attrs or {}).items():
                f.attrs[key] = value
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


_REQUIRED = ("observations", "actions", "rewards", "terminals")


def open_hdf5(path: str | Path) -> h5py.File:
    """Open `path` read-only; a one-line CTPError if it is missing or not an HDF5 file."""
    path = Path(path)
    if not path.exists():
        raise CTPError(f"dataset {path} does not exist")
    if not path.is_file():
        raise CTPError(f"dataset {path} is not a file")
    try:
        return h5py.File(path, "r")
    except OSError:
        raise CTPError(f"dataset {path} is not an HDF5 file") from None


def check_lengths(where: str, lengths: Mapping[str, int]) -> None:
    """Raise a CTPError naming the arrays and their row counts when the counts differ."""
    if len(set(lengths.values())) > 1:
        listed = ", ".join(f"{key} {n}" for key, n in lengths.items())
        raise CTPError(f"dataset {where} has arrays of mismatched lengths: {listed}")


def to_python(value: object) -> object:
    """An HDF5 value (scalar, array, bytes) as plain JSON-able Python: str, number, list."""
    array = np.asarray(value)
    if array.dtype.kind in "OS":
        decode = np.vectorize(lambda v: v.decode() if isinstance(v, bytes) else v, otypes=[object])
        return decode(array).tolist()
    return array.tolist()


def split_points(
    terminals: np.ndarray, timeouts: np.ndarray | None, max_episode_steps: int | None
) -> tuple[np.ndarray, np.ndarray]:
    """Episode boundaries of flat arrays, drawn as D4RL's `sequence_dataset` draws them.

    An episode ends after step i when terminals[i] or timeouts[i]. Without `timeouts`, step i is
    also a time-limit end when it is the `max_episode_steps`-th step of its episode;
    `max_episode_steps=None` means no limit, so only terminals split. (D4RL's own loop restarts its
    step counter at 1 instead of 0 after an end, so its later episodes come out one step short of
    the limit; here every episode gets the full `max_episode_steps`.)

    Args:
        terminals: (N,) bool.
        timeouts: (N,) bool, or None when the file has none.
        max_episode_steps: the time limit, used only when `timeouts` is None.

    Returns:
        timeouts: (N,) bool, the given ones or the reconstructed time-limit ends.
        ends: (E,) int64, one past the last row of each episode. The last entry is always N, so a
            trailing unfinished episode is kept.
    """
    N = len(terminals)
    if timeouts is None:
        timeouts = np.zeros(N, dtype=bool)
        if max_episode_steps is not None:
            # Step index within the episode = rows since the last terminal, modulo the limit.
            after_terminal = np.flatnonzero(terminals[:-1]) + 1
            segment_start = np.zeros(N, dtype=np.int64)
            segment_start[after_terminal] = after_terminal
            segment_start = np.maximum.accumulate(segment_start)
            step = np.arange(N) - segment_start
            timeouts = ((step + 1) % max_episode_steps == 0) & ~terminals
    ends = np.flatnonzero(terminals | timeouts) + 1
    if len(ends) == 0 or ends[-1] != N:
        ends = np.append(ends, N)
    return timeouts, ends.astype(np.int64)


def read_d4rl(path: str | Path, *, max_episode_steps: int | None = None) -> OfflineDataset:
    """Read a flat D4RL HDF5 file (or one written by `write_dataset`) into episodes.

    Required datasets: `observations (N, obs_dim)`, `actions (N, act_dim)`, `rewards (N,)|(N, 1)`
    and `terminals (N,)|(N, 1)`; `timeouts (N,)` is optional. Every other dataset with N rows
    outside `metadata/` (`infos/goal`, `next_observations`, ...) becomes a per-step extra under its
    full key. `metadata/<key>` datasets and the file attributes go into `metadata` under `<key>`,
    and `metadata["source_path"]` records `path`.

    Episodes are split as in `split_points`. `max_episode_steps` matters only for a file without
    `timeouts`; its default None means no length limit, so such a file splits on terminals alone.
    The format is "ctp" when the file attribute `ctp_format` is "ctp", else "d4rl". The env id
    comes from the `env_id` attribute or `metadata/env_id`, else None.

    Raises:
        CTPError: the file is missing or not HDF5, lacks a required key, has arrays of mismatched
            lengths, or holds no transitions.
    """
    path = Path(path)
    with open_hdf5(path) as f:
        for key in _REQUIRED:
            if not isinstance(f.get(key), h5py.Dataset) or f[key].ndim == 0:
                raise CTPError(f"dataset {path} is missing required key {key!r}")
        datasets: dict[str, h5py.Dataset] = {}
        f.visititems(lambda name, obj: _collect(datasets, name, obj))
        core = [*_REQUIRED, *(["timeouts"] if "timeouts" in datasets else [])]
        check_lengths(str(path), {key: _rows(datasets[key]) for key in core})
        N = _rows(datasets["observations"])
        if N == 0:
            raise CTPError(f"dataset {path} is empty (0 transitions)")

        observations = _rows_2d(datasets["observations"][()]).astype(np.float32, copy=False)
        actions = _rows_2d(datasets["actions"][()]).astype(np.float32, copy=False)
        rewards = datasets["rewards"][()].reshape(N).astype(np.float32, copy=False)
        terminals = datasets["terminals"][()].reshape(N).astype(bool)
        file_timeouts = (
            datasets["timeouts"][()].reshape(N).astype(bool) if "timeouts" in datasets else None
        )
        extras = {
            key: ds[()]
            for key, ds in datasets.items()
            if key not in core and not key.startswith("metadata/") and _rows(ds) == N
        }
        metadata = {
            key.removeprefix("metadata/"): to_python(ds[()])
            for key, ds in datasets.items()
            if key.startswith("metadata/")
        }
        attrs = {key: to_python(value) for key, value in f.attrs.items()}

    for key in json.loads(attrs.pop("metadata_json_keys", "[]")):
        if key in metadata:
            metadata[key] = json.loads(metadata[key])
    fmt = "ctp" if attrs.pop("ctp_format", None) == "ctp" else "d4rl"
    env_id = attrs.pop("env_id", None) or metadata.get("env_id")
    metadata = {**attrs, **metadata, "source_path": str(path)}

    timeouts, ends = split_points(terminals, file_timeouts, max_episode_steps)
    starts = np.concatenate([[0], ends[:-1]])
    episodes = [
        Episode(
            observations=observations[a:b],
            actions=actions[a:b],
            rewards=rewards[a:b],
            terminals=terminals[a:b],
            timeouts=timeouts[a:b],
            extras={key: value[a:b] for key, value in extras.items()},
        )
        for a, b in zip(starts.tolist(), ends.tolist(), strict=True)
    ]
    return OfflineDataset(episodes=episodes, format=fmt, env_id=env_id, metadata=metadata)


def write_dataset(path: str | Path, dataset: OfflineDataset) -> None:
    """Write `dataset` as a D4RL-layout file that `read_d4rl` splits back into the same episodes.

    Episodes are concatenated row-wise; extras are written under their keys (every episode must
    have the same extras). The last step of every episode but the final one is marked in
    `timeouts` when it is neither terminal nor a timeout already, so the split round-trips.
    Metadata entries become `metadata/<key>` datasets: strings, numbers and rectangular lists of
    them as they are, anything else (dicts, None, ragged lists) as JSON text, listed in the file
    attribute `metadata_json_keys`. File attributes: `ctp_format="ctp"` and `env_id` when known.
    """
    if not dataset.episodes:
        raise ValueError("cannot write a dataset with no episodes")
    extra_keys = sorted(dataset.episodes[0].extras)
    for index, episode in enumerate(dataset.episodes):
        if sorted(episode.extras) != extra_keys:
            raise ValueError(
                f"episode {index} has extras {sorted(episode.extras)}, episode 0 has {extra_keys}"
            )

    timeouts = dataset.concatenated("timeouts").astype(bool)
    terminals = dataset.concatenated("terminals").astype(bool)
    last_rows = np.cumsum([len(e) for e in dataset.episodes])[:-1] - 1
    timeouts[last_rows] |= ~terminals[last_rows]
    arrays: dict[str, np.ndarray] = {
        "observations": dataset.concatenated("observations"),
        "actions": dataset.concatenated("actions"),
        "rewards": dataset.concatenated("rewards"),
        "terminals": terminals,
        "timeouts": timeouts,
    }
    arrays.update({key: dataset.concatenated(key) for key in extra_keys})

    json_keys = []
    for key, value in dataset.metadata.items():
        if key == "source_path":
            continue
        if _is_plain(value):
            arrays[f"metadata/{key}"] = np.asarray(value)
        else:
            json_keys.append(key)
            arrays[f"metadata/{key}"] = np.asarray(json.dumps(value))
    attrs: dict[str, str | int | float] = {
        "ctp_format": "ctp",
        "metadata_json_keys": json.dumps(json_keys),
    }
    if dataset.env_id is not None:
        attrs["env_id"] = dataset.env_id
    write_d4rl_file(path, arrays, attrs)


def _collect(datasets: dict[str, h5py.Dataset], name: str, obj: object) -> None:
    if isinstance(obj, h5py.Dataset):
        datasets[name] = obj


def _rows(ds: h5py.Dataset) -> int:
    """Leading length; -1 for a scalar dataset, so it never matches N."""
    return int(ds.shape[0]) if ds.ndim >= 1 else -1


def _rows_2d(array: np.ndarray) -> np.ndarray:
    """(N,) -> (N, 1); (N, d) unchanged."""
    return array.reshape(len(array), -1)


def _is_plain(value: object) -> bool:
    """A string, a number, or a rectangular list of one kind of them that numpy keeps exactly."""
    if isinstance(value, str | bool | int | float):
        return value == value  # NaN goes through JSON
    if isinstance(value, list) and value:
        try:
            array = np.asarray(value)
        except ValueError:
            return False
        return array.dtype.kind in "biufU" and array.tolist() == value
    return False
