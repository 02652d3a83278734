"""Episode scores and their summaries: mean ± standard error, median, p90, and the results record.

Symbols: R the summed reward of an episode, n the number of episodes,
s.e. = std(x, ddof=1) / sqrt(n) (0 when n = 1).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from ctp.envs.registry import ScoreMode, get_task
from ctp.provenance import provenance

if TYPE_CHECKING:
    from ctp.eval.rollout import EvalRun

KITCHEN_SUBTASKS = 4  # D4RL kitchen: four subtasks per episode, one reward each


def task_score(episode_return: float, mode: ScoreMode) -> float:
    """The score D4RL normalises: "sum" R, "kitchen" min(R, 4), "success" min(R, 1)."""
    if mode == "sum":
        return float(episode_return)
    if mode == "kitchen":
        return min(float(episode_return), float(KITCHEN_SUBTASKS))
    if mode == "success":
        return min(float(episode_return), 1.0)
    raise ValueError(f"unknown score mode {mode!r}; expected sum, kitchen or success")


def _values(x: Sequence[float]) -> np.ndarray:
    values = np.asarray(x, dtype=np.float64).reshape(-1)  # (n,)
    if values.size == 0:
        raise ValueError("cannot summarise an empty list of values")
    return values


def mean(x: Sequence[float]) -> float:
    return float(_values(x).mean())


def stderr(x: Sequence[float]) -> float:
    """Standard error of the mean: sample std (ddof 1) / sqrt(n); 0 for a single value."""
    values = _values(x)
    if values.size == 1:
        return 0.0
    return float(values.std(ddof=1) / math.sqrt(values.size))


def median(x: Sequence[float]) -> float:
    return float(np.median(_values(x)))


def p90(x: Sequence[float]) -> float:
    """The 90th percentile, linearly interpolated between order statistics (numpy's default)."""
    return float(np.percentile(_values(x), 90))


def mean_stderr(x: Sequence[float]) -> dict[str, float]:
    return {"mean": mean(x), "stderr": stderr(x)}


def latency_summary_ms(seconds: Sequence[float]) -> dict[str, float]:
    """{median, p90, mean} of durations given in seconds, in milliseconds."""
    ms = 1000.0 * _values(seconds)
    return {"median": median(ms), "p90": p90(ms), "mean": mean(ms)}


def latched_return(length: int, first_reward: int | None) -> float:
    """DV's Maze2D accounting: 1 for the step of the first reward and for every later step.

    An episode of `length` steps whose first reward came at 1-based step t scores length - t + 1
    (0 without a reward), whether or not the agent stays at the goal; D4RL's sum counts only the
    steps spent within the goal radius. Reported beside the sum, never in its place.
    """
    return 0.0 if first_reward is None else float(length - first_reward + 1)


def results_dict(
    run: EvalRun,
    planner: Any,
    env_id: str,
    episodes: int,
    seed: int,
    extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The JSON record of one evaluation: settings, summaries, per-episode lists and provenance.

    `episode_returns` are the raw summed rewards R; `episode_scores` the D4RL normalised scores
    of task_score(R), whose mean ± s.e. is `normalized_score`. Maze2D results also carry
    `normalized_score_latched`, the same episodes under DV's accounting (`latched_return`).
    `episode_final_states` are the observations at each episode's end (None for episodes
    resumed from a part that did not keep them). `success_rate` is None when the environment
    reports no success signal (locomotion).
    `decisions` counts planner calls (one call plans for every active environment at once);
    `latency_ms` summarises those calls.
    Keys of `extra` are added last and win over the computed ones.
    """
    results: dict[str, Any] = {
        "env": env_id,
        "sampler": planner.sampler,
        "steps": int(planner.steps),
        "candidates": int(planner.candidates),
        "critic_pessimism": float(getattr(planner, "pessimism", 0.0)),
        "nfe_per_decision": int(planner.nfe_per_decision),
        "precision": "bf16" if getattr(planner, "amp", False) else "fp32",
        "compiled": bool(getattr(planner, "compiled", False)),
        "workers": int(getattr(planner, "workers", 1)),
        "episodes": int(episodes),
        "num_envs": int(run.num_envs),
        "seed": int(seed),
        "score_mode": run.score_mode,
        "goal_inpainting": run.goal_inpainting,
        "normalized_score": mean_stderr(run.normalized_scores),
        "return": mean_stderr(run.returns),
        "success_rate": mean([float(s) for s in run.successes]) if run.has_success else None,
        "latency_ms": latency_summary_ms(run.latencies),
        "decisions": len(run.latencies),
        "env_steps": int(sum(run.lengths)),
        "wall_seconds": float(run.wall_seconds),
        "episode_returns": [float(r) for r in run.returns],
        "episode_scores": [float(s) for s in run.normalized_scores],
        "episode_lengths": [int(t) for t in run.lengths],
        "episode_successes": [bool(s) for s in run.successes],
        "episode_first_reward_steps": list(run.first_rewards),
        "episode_final_states": list(run.final_states),
    }
    if run.score_mode == "sum" and env_id.startswith("maze2d"):
        latched = [
            latched_return(length, hit)
            for length, hit in zip(run.lengths, run.first_rewards, strict=True)
        ]
        results["normalized_score_latched"] = mean_stderr(
            [get_task(env_id).normalized_score(r) for r in latched]
        )
    results.update(provenance(planner.device))
    results.update(extra or {})
    return results
