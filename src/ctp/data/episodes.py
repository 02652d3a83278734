"""The in-memory offline dataset: a list of episodes with per-step arrays.

Every reader (D4RL flat HDF5, Minari directories, the project's own files) returns an
`OfflineDataset`; every consumer (windows, `ctp data info`, the writer) takes one.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ctp.errors import CTPError


@dataclass
class Episode:
    """One episode of T transitions.

    observations: (T, obs_dim) float32, the state s_k before action a_k.
    actions:      (T, act_dim) float32.
    rewards:      (T,) float32, r_k received after a_k.
    terminals:    (T,) bool, true where the episode ended in a terminal state.
    timeouts:     (T,) bool, true where the episode was cut by a time limit.
    extras:       per-step arrays with T rows (e.g. "infos/goal": (T, 2)).
    """

    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    terminals: np.ndarray
    timeouts: np.ndarray
    extras: dict[str, np.ndarray] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.observations)


@dataclass
class OfflineDataset:
    """Episodes plus where they came from.

    format:   "d4rl", "minari" or "ctp" (our own D4RL-layout files).
    env_id:   the environment the data belongs to, when the file says so (else None).
    metadata: free-form facts from the file (reference scores, generator settings, ...).
    """

    episodes: list[Episode]
    format: str
    env_id: str | None = None
    metadata: dict = field(default_factory=dict)

    @property
    def obs_dim(self) -> int:
        return int(self.episodes[0].observations.shape[1])

    @property
    def act_dim(self) -> int:
        return int(self.episodes[0].actions.shape[1])

    @property
    def num_transitions(self) -> int:
        return sum(len(e) for e in self.episodes)

    def concatenated(self, key: str) -> np.ndarray:
        """One array of `key` ("observations", "actions", ... or an extras key) over episodes."""
        if key in ("observations", "actions", "rewards", "terminals", "timeouts"):
            return np.concatenate([getattr(e, key) for e in self.episodes], axis=0)
        return np.concatenate([e.extras[key] for e in self.episodes], axis=0)


def join_timeout_episodes(dataset: OfflineDataset) -> OfflineDataset:
    """Join every episode that ended by a timeout (not a terminal) with the one after it.

    D4RL's Maze2D data is one continuous trajectory whose `timeouts` only mark target changes
    (the agent is never reset), so windows and returns may run across them. Terminal episodes
    stay separate. The joined episodes keep their per-step arrays, with the inner timeouts cleared.
    """
    groups: list[list[Episode]] = [[]]
    for episode in dataset.episodes:
        groups[-1].append(episode)
        ended_by_timeout = bool(episode.timeouts[-1]) and not bool(episode.terminals[-1])
        if not ended_by_timeout:
            groups.append([])
    joined = []
    for group in (g for g in groups if g):
        timeouts = np.concatenate([e.timeouts for e in group])
        timeouts[:-1] = False
        extras = {k: np.concatenate([e.extras[k] for e in group]) for k in group[0].extras}
        joined.append(
            Episode(
                observations=np.concatenate([e.observations for e in group]),
                actions=np.concatenate([e.actions for e in group]),
                rewards=np.concatenate([e.rewards for e in group]),
                terminals=np.concatenate([e.terminals for e in group]),
                timeouts=timeouts,
                extras=extras,
            )
        )
    return OfflineDataset(joined, dataset.format, dataset.env_id, dict(dataset.metadata))


def goal_arrival_paths(dataset: OfflineDataset, max_length: int = 800) -> OfflineDataset:
    """Cut every episode into paths that end where the agent arrives at the goal.

    DiffusionVeteran's Maze2D data (cleandiffuser `D4RLMaze2DSeqDataset`): a path is a run of
    steps with reward 0 together with the first rewarded step after it, the arrival; the other
    rewarded steps of the visit and the steps after the episode's last arrival are dropped, and a
    path keeps only its last `max_length` steps. Windows clip at a path's last row, so every
    window that runs past an arrival stays at the goal, and with rewards r - 1 and gamma 1 the
    return is R_k = -(steps from k to the arrival). Each path ends with `terminals` set.

    Raises:
        CTPError: when no step has reward 1, since then no path would remain.
    """
    if max_length < 2:
        raise CTPError(f"max_length of a goal-arrival path must be >= 2, got {max_length}")
    paths = []
    for episode in dataset.episodes:
        hit = episode.rewards >= 1.0  # (T,)
        after_hit = np.concatenate([[False], hit[:-1]])  # (T,) the step before was rewarded
        arrivals = np.flatnonzero(hit & ~after_hit)  # first rewarded step of each visit
        leaves = np.flatnonzero(~hit & after_hit)  # first unrewarded step after each visit
        for end in arrivals.tolist():
            previous = np.searchsorted(leaves, end) - 1  # the last visit's leave before `end`
            start = int(leaves[previous]) if previous >= 0 else 0
            start = max(start, end - max_length + 1)
            if end == start:
                continue  # a visit at the episode's first step: no path leads to it
            rows = slice(start, end + 1)
            terminals = np.zeros(end + 1 - start, dtype=bool)
            terminals[-1] = True
            paths.append(
                Episode(
                    observations=episode.observations[rows],
                    actions=episode.actions[rows],
                    rewards=episode.rewards[rows],
                    terminals=terminals,
                    timeouts=np.zeros_like(terminals),
                    extras={k: v[rows] for k, v in episode.extras.items()},
                )
            )
    if not paths:
        raise CTPError(
            f"no step of the {dataset.env_id or 'given'} dataset has reward 1, so it has no "
            "goal-arrival paths; train with data.paths='episodes'"
        )
    return OfflineDataset(paths, dataset.format, dataset.env_id, dict(dataset.metadata))
