"""Closed-loop evaluation of a planner: episodes in lock-step batches, scored as D4RL scores them.

Episodes run `num_envs` at a time. Episode i is always reset with seed `seed + i`, and the
planner is reseeded with `seed + b` at the start of the batch whose first episode is b. A
planner whose `plan` takes `seeds` (ctp's Planner) also gets, at step t, the seed
`noise_seed(seed, i, t)` for episode i's row, so each episode's candidate noise is a function of
its own index and step only: per-episode results are the same whatever `num_envs` is, and
whichever subset of episodes (`episode_ids`) a process runs. Shards evaluated in several
processes are put back together in episode order with `merge_runs`.

Every environment step costs one `planner.plan` call for all still-running environments of the
batch. An episode ends on termination or truncation, or after the task's `max_episode_steps`.
Its score is task_score(R) for the summed reward R: Maze2D is scored as in D4RL and Diffuser,
by the raw sum of sparse rewards over the full episode (the episode does not stop at the goal).
"""

from __future__ import annotations

import dataclasses
import inspect
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from tqdm import tqdm

from ctp.envs.registry import TaskInfo, get_task
from ctp.errors import CTPError
from ctp.eval.metrics import KITCHEN_SUBTASKS, task_score

SNAPSHOTS = 4  # decisions per recorded episode whose candidate plans are kept
_SEED_MODULUS = 2**63


def noise_seed(seed: int, episode: int, t: int) -> int:
    """The planner's noise seed for step t of episode `episode`: (seed * 1_000_003 + episode) *
    10_007 + t modulo 2**63, distinct for every (episode, t) with t < 10_007."""
    return ((seed * 1_000_003 + episode) * 10_007 + t) % _SEED_MODULUS


@dataclass
class PlanSnapshot:
    """One recorded decision: step t, raw candidates (N, H, D), chosen plan (H, D), values (N,)."""

    step: int
    candidates: np.ndarray
    chosen: np.ndarray
    values: np.ndarray
    best: int


@dataclass
class Recording:
    """One executed episode: observations (T + 1, D), actions (T, A), rewards (T,), snapshots."""

    episode: int
    env_id: str
    sampler: str
    steps: int
    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    snapshots: list[PlanSnapshot]
    episode_return: float
    normalized_score: float


@dataclass
class EvalRun:
    """Per-episode results of `evaluate`, in the order of `episodes` (the episode indices).

    returns: summed rewards R; scores: task_score(R); normalized_scores: D4RL scores of those;
    successes: goal reached (info["success"] ever true) or, for kitchen, all four subtasks;
    first_rewards: the 1-based step of the episode's first positive reward (None if none);
    final_states: the observation (D,) at the episode's end (None where a part saved by an
    earlier version did not keep it); has_success: whether the environment gives a success
    signal at all; latencies: seconds of every planner call; batch_sizes: environments planned
    for in each of those calls.
    """

    env_id: str
    score_mode: str
    num_envs: int
    seed: int
    goal_inpainting: bool
    episodes: list[int] = field(default_factory=list)
    returns: list[float] = field(default_factory=list)
    scores: list[float] = field(default_factory=list)
    normalized_scores: list[float] = field(default_factory=list)
    successes: list[bool] = field(default_factory=list)
    first_rewards: list[int | None] = field(default_factory=list)
    final_states: list[list[float] | None] = field(default_factory=list)
    has_success: bool = False
    lengths: list[int] = field(default_factory=list)
    latencies: list[float] = field(default_factory=list)
    batch_sizes: list[int] = field(default_factory=list)
    recordings: list[Recording] = field(default_factory=list)
    wall_seconds: float = 0.0


class _Pool(Protocol):
    """E environments stepped together; rows past the batch's episodes are ignored."""

    size: int
    action_low: np.ndarray
    action_high: np.ndarray

    def reset(self, seeds: list[int]) -> np.ndarray: ...

    def step(
        self, actions: np.ndarray, active: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]: ...

    def goals(self) -> np.ndarray: ...

    def close(self) -> None: ...


class _ListPool:
    """A plain list of environments, stepped one by one in this process (only the active ones)."""

    def __init__(self, task: TaskInfo, size: int):
        self.envs = [task.make_env() for _ in range(size)]
        self.size = size
        space = self.envs[0].action_space
        self.action_low, self.action_high = space.low, space.high
        self._obs: np.ndarray | None = None

    def reset(self, seeds: list[int]) -> np.ndarray:
        """Reset envs[:len(seeds)] with those seeds; observations (E, D), later rows zero."""
        first = [np.asarray(self.envs[k].reset(seed=s)[0]) for k, s in enumerate(seeds)]
        obs = np.zeros((self.size, first[0].shape[0]))  # (E, D)
        obs[: len(first)] = first
        self._obs = obs
        return obs.copy()

    def step(self, actions: np.ndarray, active: np.ndarray):
        """Step the active rows; (obs (E, D), reward, terminated, truncated, success, reported)."""
        assert self._obs is not None, "reset before step"
        E = self.size
        rewards, terminated, truncated = np.zeros(E), np.zeros(E, bool), np.zeros(E, bool)
        success, reported = np.zeros(E, bool), np.zeros(E, bool)
        for k in np.flatnonzero(active):
            obs, r, term, trunc, info = self.envs[k].step(actions[k])
            self._obs[k] = obs
            rewards[k], terminated[k], truncated[k] = r, term, trunc
            if "success" in info:
                reported[k], success[k] = True, bool(info["success"])
        return self._obs.copy(), rewards, terminated, truncated, success, reported

    def goals(self) -> np.ndarray:
        """(E, 2) goal positions of the environments (Maze2D's `goal`)."""
        return np.stack([np.asarray(env.unwrapped.goal, dtype=np.float64) for env in self.envs])

    def close(self) -> None:
        for env in self.envs:
            env.close()


class _VectorPool:
    """gymnasium's AsyncVectorEnv (one process per environment) without autoreset.

    Every row steps every time (inactive rows with zero actions, their results ignored).
    """

    def __init__(self, task: TaskInfo, size: int):
        from gymnasium.vector import AsyncVectorEnv, AutoresetMode

        self.env = AsyncVectorEnv([task.make_env] * size, autoreset_mode=AutoresetMode.DISABLED)
        self.size = size
        space = self.env.single_action_space
        self.action_low, self.action_high = space.low, space.high

    def reset(self, seeds: list[int]) -> np.ndarray:
        padded: list[int | None] = [*seeds, *([None] * (self.size - len(seeds)))]
        obs, _ = self.env.reset(seed=padded)
        return np.asarray(obs, dtype=np.float64)  # (E, D)

    def step(self, actions: np.ndarray, active: np.ndarray):
        actions = np.where(active[:, None], actions, 0.0).astype(self.action_low.dtype)
        obs, rewards, terminated, truncated, info = self.env.step(actions)
        E = self.size
        success, reported = np.zeros(E, bool), np.zeros(E, bool)
        if "success" in info:
            reported = np.asarray(info.get("_success", np.ones(E, bool)), dtype=bool)
            success = np.asarray(info["success"], dtype=bool) & reported
        return (
            np.asarray(obs, dtype=np.float64),
            np.asarray(rewards, dtype=np.float64),
            np.asarray(terminated, dtype=bool),
            np.asarray(truncated, dtype=bool),
            success,
            reported,
        )

    def goals(self) -> np.ndarray:
        return np.stack([np.asarray(g, dtype=np.float64) for g in self.env.get_attr("goal")])

    def close(self) -> None:
        self.env.close()


_Finished = tuple[float, bool, int, int | None, list[float]]  # R, success, length, hit, final


@dataclass
class _Trace:
    """The executed trajectory of one recorded episode, grown step by step."""

    episode: int
    observations: list[np.ndarray]
    actions: list[np.ndarray] = field(default_factory=list)
    rewards: list[float] = field(default_factory=list)
    snapshots: list[PlanSnapshot] = field(default_factory=list)


def _snapshot_steps(max_steps: int) -> set[int]:
    """SNAPSHOTS evenly spaced decision indices in [0, max_steps), starting at 0."""
    return {int(t) for t in np.linspace(0, max_steps, SNAPSHOTS + 1)[:-1].round()}


def evaluate(
    planner: Any,
    env_id: str,
    *,
    episodes: int,
    num_envs: int,
    seed: int = 0,
    progress: bool = True,
    record: int = 1,
    goal_inpainting: bool = False,
    parallel: bool | None = None,
    episode_ids: Sequence[int] | None = None,
    on_batch: Callable[[EvalRun], None] | None = None,
) -> EvalRun:
    """Run `episodes` episodes of `env_id` with `planner`, `num_envs` in lock-step at a time.

    planner: a `ctp.planning.Planner` (or any object with its `plan`, `reseed`, `models`,
    `sampler`, `steps` attributes). record: keep the trajectory and SNAPSHOTS decisions of the
    first `record` episodes. goal_inpainting: pass goals (E, 4) = (goal_row, goal_col, 0, 0)
    to the planner (Maze2D only). parallel: one process per environment (gymnasium
    AsyncVectorEnv); None uses it for kitchen only. episode_ids: run only these episodes of
    range(episodes), in this order (episode i is still reset with seed + i); None runs them all.
    on_batch: called after every batch with the episodes finished so far (an EvalRun whose
    wall_seconds is the time spent so far), e.g. to save progress (ctp.eval.resume).
    """
    task = get_task(env_id)
    if episodes < 1:
        raise CTPError(f"episodes must be at least 1, got {episodes}")
    if num_envs < 1:
        raise CTPError(f"num_envs must be at least 1, got {num_envs}")
    if record < 0:
        raise CTPError(f"record must be 0 or more, got {record}")
    if goal_inpainting and task.domain != "maze2d":
        raise CTPError(f"goal inpainting is defined for maze2d tasks only, not {env_id!r}")
    ids = list(range(episodes)) if episode_ids is None else [int(i) for i in episode_ids]
    if not ids:
        raise CTPError("episode_ids is empty: give at least one episode to run")
    bad = [i for i in ids if not 0 <= i < episodes]
    if bad:
        raise CTPError(f"episode id {bad[0]} is outside range(episodes={episodes})")
    if len(set(ids)) != len(ids):
        raise CTPError("episode_ids holds an episode more than once")
    E = min(num_envs, len(ids))
    use_vector = task.domain == "kitchen" if parallel is None else parallel
    pool: _Pool = _VectorPool(task, E) if use_vector else _ListPool(task, E)
    run = EvalRun(task.name, task.score_mode, E, seed, goal_inpainting, episodes=ids)
    seeded = _takes_seeds(planner)
    finished: dict[int, _Finished] = {}
    start_time = time.perf_counter()
    bar = tqdm(
        total=len(ids), desc=task.name, unit="episode", file=sys.stderr, disable=not progress
    )
    try:
        for first in range(0, len(ids), E):
            batch = ids[first : first + E]
            planner.reseed(seed + batch[0])
            traces = _run_batch(
                planner,
                pool,
                task,
                batch,
                seed,
                record,
                goal_inpainting,
                run,
                finished,
                bar,
                seeded,
            )
            run.recordings.extend(_recording(tr, task, planner, finished) for tr in traces)
            if on_batch is not None:
                on_batch(_finished_run(run, task, ids[: first + len(batch)], finished, start_time))
    finally:
        bar.close()
        pool.close()
    return _finished_run(run, task, ids, finished, start_time)


def _finished_run(
    run: EvalRun,
    task: TaskInfo,
    ids: list[int],
    finished: dict[int, _Finished],
    start_time: float,
) -> EvalRun:
    """`run` (its latencies, batch sizes and recordings) with the per-episode lists of `ids`."""
    done = dataclasses.replace(run, episodes=list(ids), recordings=list(run.recordings))
    for name in ("returns", "scores", "normalized_scores", "successes", "lengths"):
        setattr(done, name, [])
    done.first_rewards, done.final_states = [], []
    done.latencies, done.batch_sizes = list(run.latencies), list(run.batch_sizes)
    for i in ids:
        R, success, length, first_reward, final_state = finished[i]
        score = task_score(R, task.score_mode)
        done.returns.append(R)
        done.scores.append(score)
        done.normalized_scores.append(task.normalized_score(score))
        done.successes.append(success)
        done.lengths.append(length)
        done.first_rewards.append(first_reward)
        done.final_states.append(final_state)
    done.has_success = run.has_success or task.score_mode == "kitchen"
    done.wall_seconds = time.perf_counter() - start_time
    return done


def _takes_seeds(planner: Any) -> bool:
    """Whether `planner.plan` accepts the keyword `seeds` (ctp's Planner; stand-ins may not)."""
    try:
        return "seeds" in inspect.signature(planner.plan).parameters
    except (TypeError, ValueError):
        return False


def merge_runs(parts: Sequence[EvalRun]) -> EvalRun:
    """Shards of one evaluation (disjoint `episodes`, same task and seed) -> one EvalRun.

    Per-episode lists and recordings are put in episode order; latencies and batch sizes are
    concatenated shard by shard; wall_seconds is the slowest shard's; num_envs is the first's.
    """
    if not parts:
        raise CTPError("merge_runs needs at least one shard")
    first = parts[0]
    for part in parts[1:]:
        if (part.env_id, part.seed, part.goal_inpainting) != (
            first.env_id,
            first.seed,
            first.goal_inpainting,
        ):
            raise CTPError("merge_runs got shards of different evaluations (task, seed or goals)")
    rows = sorted(
        ((i, part, k) for part in parts for k, i in enumerate(part.episodes)), key=lambda r: r[0]
    )
    order = [i for i, _, _ in rows]
    if len(set(order)) != len(order):
        raise CTPError("merge_runs got an episode in more than one shard")
    merged = EvalRun(
        first.env_id,
        first.score_mode,
        first.num_envs,
        first.seed,
        first.goal_inpainting,
        episodes=order,
        has_success=any(part.has_success for part in parts),
        wall_seconds=max(part.wall_seconds for part in parts),
    )
    names = ("returns", "scores", "normalized_scores", "successes", "lengths", "first_rewards")
    for name in (*names, "final_states"):
        setattr(merged, name, [getattr(part, name)[k] for _, part, k in rows])
    for part in parts:
        merged.latencies.extend(part.latencies)
        merged.batch_sizes.extend(part.batch_sizes)
    recordings = [rec for part in parts for rec in part.recordings]
    merged.recordings = sorted(recordings, key=lambda rec: rec.episode)
    return merged


def goal_states(goal_xy: np.ndarray, observations: np.ndarray) -> np.ndarray:
    """Maze2D goal states to inpaint at H - 1: (E, 2) goal positions -> (E, obs_dim) states
    (goal_row, goal_col, 0, 0), at rest, shaped like the observations (E, obs_dim)."""
    goals = np.zeros_like(observations)
    goals[:, :2] = goal_xy
    return goals


def _run_batch(
    planner: Any,
    pool: _Pool,
    task: TaskInfo,
    ids: list[int],
    seed: int,
    record: int,
    goal_inpainting: bool,
    run: EvalRun,
    finished: dict[int, _Finished],
    bar: tqdm,
    seeded: bool,
) -> list[_Trace]:
    """Run the episodes `ids` (one per pool row) to their ends; fill `finished[i]`.

    seeded: pass the planner one noise seed per row, noise_seed(seed, episode, t).
    """
    E, k = pool.size, len(ids)
    obs = pool.reset([seed + i for i in ids])  # (E, D)
    active = np.arange(E) < k
    returns, succeeded = np.zeros(E), np.zeros(E, bool)
    first_reward = np.zeros(E, dtype=np.int64)  # (E,) 1-based step of the first reward > 0, 0: none
    goals = goal_states(pool.goals(), obs) if goal_inpainting else None
    traces = {row: _Trace(i, [obs[row].copy()]) for row, i in enumerate(ids) if i < record}
    snapshot_steps = _snapshot_steps(task.max_episode_steps)
    unnormalize = planner.models.normalizers.states.unnormalize
    t = 0
    while active.any():
        rows = np.flatnonzero(active)  # (E_active,)
        row_goals = None if goals is None else goals[rows]
        if seeded:
            noise = [noise_seed(seed, ids[row], t) for row in rows]
            result = planner.plan(obs[rows], row_goals, seeds=noise)
        else:
            result = planner.plan(obs[rows], row_goals)
        run.latencies.append(float(result.seconds))
        run.batch_sizes.append(len(rows))
        actions = np.zeros((E, np.shape(result.actions)[1]))  # (E, A)
        actions[rows] = np.clip(result.actions, pool.action_low, pool.action_high)
        if t in snapshot_steps:
            for j, row in enumerate(rows):
                if row in traces:
                    traces[row].snapshots.append(_snapshot(t, result, j, unnormalize))
        obs, rewards, terminated, truncated, success, reported = pool.step(actions, active)
        t += 1
        returns[rows] += rewards[rows]
        first_reward[rows] = np.where(
            (first_reward[rows] == 0) & (rewards[rows] > 0), t, first_reward[rows]
        )
        succeeded[rows] |= success[rows]
        run.has_success |= bool(reported[rows].any())
        for row in rows:
            if row in traces:
                traces[row].observations.append(obs[row].copy())
                traces[row].actions.append(actions[row].copy())
                traces[row].rewards.append(float(rewards[row]))
        done = terminated | truncated | (t >= task.max_episode_steps)
        for row in rows[done[rows]]:
            active[row] = False
            R = float(returns[row])
            if task.score_mode == "kitchen":
                succeeded[row] = R >= KITCHEN_SUBTASKS
            hit = int(first_reward[row]) or None
            final = [float(v) for v in obs[row]]
            finished[ids[row]] = (R, bool(succeeded[row]), t, hit, final)
            bar.update(1)
    return list(traces.values())


def _snapshot(t: int, result: Any, j: int, unnormalize: Any) -> PlanSnapshot:
    """Decision t of row j of a PlanResult, candidates unnormalised to raw states."""
    candidates = result.candidates[j].detach().float().cpu().numpy()  # (N, H, D)
    values = result.values[j].detach().float().cpu().numpy()  # (N,)
    return PlanSnapshot(
        step=t,
        candidates=np.asarray(unnormalize(candidates)),
        chosen=np.asarray(result.plans[j]).copy(),
        values=values,
        best=int(result.best[j]),
    )


def _recording(
    trace: _Trace,
    task: TaskInfo,
    planner: Any,
    finished: dict[int, _Finished],
) -> Recording:
    R = finished[trace.episode][0]
    return Recording(
        episode=trace.episode,
        env_id=task.name,
        sampler=str(planner.sampler),
        steps=int(planner.steps),
        observations=np.stack(trace.observations),  # (T + 1, D)
        actions=np.stack(trace.actions),  # (T, A)
        rewards=np.asarray(trace.rewards),  # (T,)
        snapshots=trace.snapshots,
        episode_return=R,
        normalized_score=task.normalized_score(task_score(R, task.score_mode)),
    )
