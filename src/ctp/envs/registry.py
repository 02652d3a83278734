"""The task table: every D4RL task `ctp` knows, with its environment, scoring and planning settings.

Each domain module (`maze2d.py`, `locomotion.py`, ...) exports a tuple of `TaskInfo`; this module
merges them so that `get_task("maze2d-umaze-v1")` or a Minari id finds the right entry.

A task's `adapt_dataset` turns a dataset as read from disk into the task's D4RL layout (Minari
files of Maze2D, AntMaze and Kitchen store other observations); `minari_layout` and
`adapted_dataset` are the helpers those adapters share.
"""

from __future__ import annotations

import difflib
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Literal

from ctp.data.episodes import Episode, OfflineDataset
from ctp.errors import CTPError

Domain = Literal["maze2d", "locomotion", "kitchen", "antmaze", "adroit"]
ScoreMode = Literal["sum", "kitchen", "success"]


@dataclass(frozen=True)
class TaskInfo:
    """One D4RL task: how to build its environment, score it and plan in it.

    The planning fields (horizon, stride, depth, inference_steps) default to the CTP paper's
    appendix for the domain; `sources` says where each value comes from.
    """

    name: str  # D4RL dataset id, e.g. "maze2d-umaze-v1"
    domain: Domain
    obs_dim: int
    act_dim: int
    max_episode_steps: int
    ref_min_score: float  # D4RL REF_MIN_SCORE
    ref_max_score: float  # D4RL REF_MAX_SCORE
    make_env: Callable[..., object]  # () -> gymnasium.Env in the D4RL observation layout
    horizon: int  # H, states per plan
    stride: int  # M, environment steps between planned states
    depth: int  # Transformer depth
    inference_steps: int  # CTM jumps at inference (paper: 1 for Maze2D, 2 elsewhere)
    gamma: float = 0.99  # discount of the critic's Monte-Carlo return
    # Std of the Gaussian noise on the normalised s_{k+M} the inverse dynamics trains on (the
    # presets' `train.inverse_dynamics_noise`; 0 where not measured).
    inverse_dynamics_noise: float = 0.0
    # A fixed lambda_DSM for the `cpu` preset's student on this task instead of its adaptive
    # weight (None: adaptive), where one was measured to plan better at that budget.
    cpu_lambda_dsm: float | None = None
    # The `cpu` preset's teacher steps on this task instead of its 10 000 (None: 10 000), where
    # a longer teacher was measured to plan better.
    cpu_teacher_steps: int | None = None
    score_mode: ScoreMode = "sum"  # sum of rewards | kitchen subtasks clipped to 4 | success 0/1
    aliases: tuple[str, ...] = ()  # Minari ids and other names for the same task
    sources: dict[str, str] = field(default_factory=dict)  # field -> where its value comes from
    # Dataset as read from disk -> the task's D4RL layout: a no-op for files already in it, a
    # CTPError for layouts it cannot convert; None when every readable file is in D4RL layout.
    adapt_dataset: Callable[[OfflineDataset], OfflineDataset] | None = None

    def normalized_score(self, episode_return: float) -> float:
        """D4RL normalized score, 100 * (R - min) / (max - min)."""
        span = self.ref_max_score - self.ref_min_score
        return 100.0 * (episode_return - self.ref_min_score) / span


def _all_tasks() -> dict[str, TaskInfo]:
    from ctp.envs import maze2d

    modules = [maze2d]
    for name in ("locomotion", "kitchen", "antmaze", "adroit"):
        try:
            modules.append(__import__(f"ctp.envs.{name}", fromlist=["TASKS"]))
        except ModuleNotFoundError as err:
            if err.name != f"ctp.envs.{name}":
                raise
    table: dict[str, TaskInfo] = {}
    for module in modules:
        for task in module.TASKS:
            for key in (task.name, *task.aliases):
                table[key] = task
    return table


_TABLE: dict[str, TaskInfo] | None = None


def task_table() -> dict[str, TaskInfo]:
    """Every known task id and alias -> its TaskInfo."""
    global _TABLE
    if _TABLE is None:
        _TABLE = _all_tasks()
    return _TABLE


def get_task(env_id: str) -> TaskInfo:
    """The TaskInfo for a D4RL id or alias; a clear CTPError for an unknown id."""
    table = task_table()
    if env_id in table:
        return table[env_id]
    close = difflib.get_close_matches(env_id, list(table), n=3)
    hint = f" (did you mean {', '.join(close)}?)" if close else ""
    raise CTPError(f"unknown environment id {env_id!r}{hint}; `ctp envs` lists the known ids")


def make_env(env_id: str, **kwargs) -> object:
    """A gymnasium environment for `env_id`, with observations in the D4RL layout."""
    return get_task(env_id).make_env(**kwargs)


def normalized_score(env_id: str, episode_return: float) -> float:
    """D4RL normalized score of a return on `env_id`, times 100."""
    return get_task(env_id).normalized_score(episode_return)


def minari_layout(dataset: OfflineDataset) -> dict[str, int] | None:
    """{observation leaf key: width} of a Minari file read from a Dict observation, else None.

    The Minari reader records the leaves it concatenated into `observations` (in that order);
    a Box observation, a D4RL file or an already adapted dataset has none.
    """
    keys = dataset.metadata.get("observation_keys")
    dims = dataset.metadata.get("observation_key_dims")
    if dataset.format != "minari" or not keys or dims is None:
        return None
    return dict(zip(keys, dims, strict=True))


def dataset_source(dataset: OfflineDataset) -> str:
    """The path the dataset was read from, for error messages."""
    return str(dataset.metadata.get("source_path", "(in memory)"))


def adapted_dataset(dataset: OfflineDataset, episodes: list[Episode], how: str) -> OfflineDataset:
    """A copy of `dataset` holding the converted `episodes`, its metadata saying `how`.

    The Minari observation layout is dropped from the metadata, so adapting twice is a no-op.
    """
    metadata = {
        key: value
        for key, value in dataset.metadata.items()
        if key not in ("observation_keys", "observation_key_dims")
    }
    metadata["adapted"] = how
    return replace(dataset, episodes=episodes, metadata=metadata)
