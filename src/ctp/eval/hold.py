"""Holding the goal: what the agent does once it is there.

D4RL's Maze2D score counts only the steps within 0.5 of the goal, so a planner that arrives
and then drifts off scores low though it succeeded. This module isolates that second half of
an episode: it puts the ball near the goal (a little off it, moving), steps T times with a
controller, and reports the share of steps that earn the reward. Two controllers answer two
questions:

- the inverse dynamics alone, with the goal at rest as its target, a_t = h(s_t, g): can the
  inverse dynamics hold the goal when told to?
- the planner: does it plan to stay? For each decision it also records how far the planned
  next state s_{k+M} is from the goal: of the critic's choice, on average over the N
  candidates, and of the nearest candidate (a choice the critic could have made).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from ctp.errors import CTPError

Act = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""(s (B, D), target (B, D)) raw states -> raw actions (B, A)."""


def hold_starts(
    goal: np.ndarray, count: int, seed: int = 0, offset: float = 0.3, speed: float = 0.5
) -> tuple[np.ndarray, np.ndarray]:
    """(qpos (count, 2), qvel (count, 2)): the goal + U(-offset, offset) per coordinate, and a
    velocity ~ N(0, speed^2) per coordinate, as a ball arriving at the goal might be."""
    if count < 1 or offset < 0 or speed < 0:
        raise CTPError(
            f"hold starts need count >= 1 and offset, speed >= 0, got {count}, {offset}, {speed}"
        )
    rng = np.random.default_rng(seed)
    qpos = np.asarray(goal, np.float64)[None] + rng.uniform(-offset, offset, size=(count, 2))
    return qpos, rng.normal(0.0, speed, size=(count, 2))


def hold(
    make_env: Callable[[], Any],
    qpos: np.ndarray,
    qvel: np.ndarray,
    goal_state: np.ndarray,
    *,
    steps: int,
    act: Act | None = None,
    planner: Any = None,
) -> dict[str, Any]:
    """Step one environment per start (qpos, qvel (S, 2)) for `steps` steps; return the share
    of steps with reward 1 (inside the goal disc), its mean and standard error over the starts.

    Exactly one controller: `act`, called as act(s, goal_state) with the goal state
    (obs_dim,) broadcast to the batch, or `planner` (a ctp Planner, or anything with its
    `plan(observations) -> PlanResult`), whose decisions also give the distances from the
    goal to s_{k+M} (chosen, candidate mean, nearest candidate), averaged over all decisions.
    make_env: () -> a Maze2D environment with `set_state(qpos, qvel)` (ctp.envs.maze2d).
    """
    if (act is None) == (planner is None):
        raise CTPError("hold needs exactly one controller: act or planner")
    if steps < 1:
        raise CTPError(f"steps must be at least 1, got {steps}")
    S = len(qpos)
    goal_state = np.asarray(goal_state, np.float64)
    envs = [make_env() for _ in range(S)]
    inside = np.zeros(S)
    chosen, mean, nearest = [], [], []
    try:
        s = np.stack([env.unwrapped.set_state(qpos[i], qvel[i]) for i, env in enumerate(envs)])
        for _ in range(steps):
            if act is not None:
                a = np.asarray(act(s, np.broadcast_to(goal_state, s.shape)))  # (S, A)
            else:
                result = planner.plan(s)
                a = result.actions  # (S, A)
                plans = result.plans  # (S, H, D), raw
                chosen.append(np.linalg.norm(plans[:, 1, :2] - goal_state[:2], axis=-1).mean())
                candidates = planner.models.normalizers.states.unnormalize(
                    result.candidates.float().cpu().numpy()
                )  # (S, N, H, D), raw
                d = np.linalg.norm(candidates[:, :, 1, :2] - goal_state[:2], axis=-1)  # (S, N)
                mean.append(d.mean())
                nearest.append(d.min(axis=1).mean())
            for i, env in enumerate(envs):
                s[i], reward, *_ = env.step(a[i])
                inside[i] += reward
    finally:
        for env in envs:
            env.close()
    share = inside / steps  # (S,)
    out = {
        "hold": float(share.mean()),
        "hold_se": float(share.std(ddof=1) / np.sqrt(S)) if S > 1 else 0.0,
        "hold_per_start": share.tolist(),
        "starts": S,
        "steps": steps,
    }
    if planner is not None:
        out |= {
            "chosen_next_distance": float(np.mean(chosen)),
            "candidate_next_distance": float(np.mean(mean)),
            "nearest_next_distance": float(np.mean(nearest)),
        }
    return out
