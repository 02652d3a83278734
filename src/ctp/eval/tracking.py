"""The inverse dynamics on its own: can it follow a path that was really driven?

In a rollout the inverse dynamics acts on the planner's (s_k, s_{k+M}), so a low score mixes
two failures: plans that cannot be driven, and an inverse dynamics that cannot drive a plan
that can. This module takes the planner out. From a dataset state s_k it steps a Maze2D
environment for T steps with a_j = h(s_now, s_{k+j+M}): at every step the target is the
state the dataset reached M steps later, as if a perfect planner had planned the dataset's
own path, replanned each step as the planner does. It measures how far the ball ends from the
path it was told to follow (||q_now - q_{k+j+1}|| after step j).

Replaying the dataset's own actions from the same states must give zero error on data made by
`ctp data generate` (the same simulator): `track(..., act=None)` is that check.

`follow_plans` asks the other half: can the inverse dynamics drive a plan the planner made? From
an evaluation start it drives one fixed plan with no replanning, its target always the plan M
steps ahead as h was trained (a_t = h(s_t, p(t + M)), p the plan's jump states joined linearly
in time), and records when the ball enters the goal disc and how far it is from the plan's
state at each jump boundary.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from ctp.errors import CTPError

Act = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""(s (B, D), s_{k+M} (B, D)) raw states -> raw actions (B, A)."""


def tracking_starts(
    lengths: Sequence[int], steps: int, stride: int, count: int, seed: int = 0
) -> np.ndarray:
    """(count, 2) (episode, k) pairs, drawn uniformly over the positions k of episodes long
    enough that s_{k+steps+M} exists (k + steps + M < length)."""
    span = steps + stride
    room = np.maximum(np.asarray(lengths, dtype=np.int64) - span, 0)  # (E,) starts per episode
    if room.sum() == 0:
        raise CTPError(f"no episode is longer than steps + stride = {span}: nothing to track")
    rng = np.random.default_rng(seed)
    flat = rng.choice(int(room.sum()), size=count, replace=count > room.sum())  # (count,)
    episode = np.searchsorted(np.cumsum(room), flat, side="right")  # (count,)
    k = flat - (np.cumsum(room) - room)[episode]
    return np.stack([episode, k], axis=1)


def track(
    make_env: Callable[[], Any],
    observations: Sequence[np.ndarray],
    actions: Sequence[np.ndarray],
    starts: np.ndarray,
    *,
    steps: int,
    stride: int,
    act: Act | None = None,
    target_noise: Sequence[float] | float = 0.0,
    seed: int = 0,
    lost: float = 0.5,
) -> dict[str, Any]:
    """Follow the dataset's paths from `starts` (S, 2) (episode, k) for `steps` steps.

    observations, actions: per episode, (T_e, 4) and (T_e, 2) in D4RL's frame. act: the
    controller under test; None replays the dataset's actions (the zero-error check).
    target_noise: std of Gaussian noise added to every target s_{k+j+M} (one float, or one per
    state dim; raw units), a stand-in for a planner whose plans are a little off the data.
    make_env: () -> a Maze2D environment with `set_state(qpos, qvel)` (ctp.envs.maze2d).
    Returns the mean distance to the path over all steps, at the last step, its median, and
    the share of starts ending more than `lost` (D4RL's goal radius) from the path.
    """
    if steps < 1 or stride < 1:
        raise CTPError(f"steps and stride must be at least 1, got {steps} and {stride}")
    S = len(starts)
    rng = np.random.default_rng(seed)
    sigma = np.asarray(target_noise, dtype=np.float64)
    envs = [make_env() for _ in range(S)]
    try:
        s = np.stack(
            [
                envs[i].unwrapped.set_state(observations[e][k, :2], observations[e][k, 2:])
                for i, (e, k) in enumerate(starts)
            ]
        )  # (S, 4)
        errors = np.zeros((S, steps))
        for j in range(steps):
            if act is None:
                a = np.stack([actions[e][k + j] for e, k in starts])  # (S, A)
            else:
                target = np.stack([observations[e][k + j + stride] for e, k in starts])  # (S, 4)
                target = target + sigma * rng.standard_normal(target.shape)
                a = np.asarray(act(s, target))
            for i in range(S):
                s[i] = envs[i].step(a[i])[0]
            path = np.stack([observations[e][k + j + 1, :2] for e, k in starts])  # (S, 2)
            errors[:, j] = np.linalg.norm(s[:, :2] - path, axis=1)
    finally:
        for env in envs:
            env.close()
    final = errors[:, -1]
    return {
        "mean_error": float(errors.mean()),
        "final_error": float(final.mean()),
        "final_error_median": float(np.median(final)),
        "lost": float((final > lost).mean()),
        "starts": S,
        "steps": steps,
        "stride": stride,
        "target_noise": sigma.tolist(),
    }


def inverse_dynamics_act(models: Any) -> Act:
    """The run's inverse dynamics as an `Act`: normalise both states, h, unnormalise, clip to
    the action bounds [-1, 1] (Maze2D's)."""
    import torch

    states, actions = models.normalizers.states, models.normalizers.actions
    device = next(models.inverse_dynamics.parameters()).device

    def act(s: np.ndarray, s_next: np.ndarray) -> np.ndarray:
        def norm(x):
            return torch.as_tensor(states.normalize(np.asarray(x, np.float32)), device=device)

        with torch.no_grad():
            a = models.inverse_dynamics(norm(s), norm(s_next)).float().cpu().numpy()
        return np.clip(actions.unnormalize(a), -1.0, 1.0)

    return act


def follow_plans(
    make_env: Callable[[], Any],
    seeds: Sequence[int],
    plans: np.ndarray,
    act: Act,
    *,
    stride: int,
    goal: np.ndarray,
    radius: float,
    max_steps: int,
) -> dict[str, list]:
    """Drive each plan open loop from its start, env.reset(seed=seeds[i]).

    plans: (S, H, D) raw states, plans[i, 0] the start, plans[i, j] the state planned for step
    jM. At step t the target is the plan at step t + M, between its jump states linearly (the
    last state once past it), until the ball is within `radius` of `goal` (2,) or `max_steps`
    have run. Returns per start: "arrival", the 1-based step of entering the goal disc (None if
    never), and "off_plan", the mean distance from the ball to plan[i, j] at the jump
    boundaries t = jM passed before stopping (None if none).
    """
    if stride < 1:
        raise CTPError(f"stride must be at least 1, got {stride}")
    S, H = plans.shape[:2]
    if S == 0:
        return {"arrival": [], "off_plan": []}
    envs = [make_env() for _ in range(S)]
    try:
        s = np.stack([env.reset(seed=int(seed))[0] for env, seed in zip(envs, seeds, strict=True)])
        arrival: list[int | None] = [None] * S
        gaps: list[list[float]] = [[] for _ in range(S)]
        live = np.ones(S, dtype=bool)
        for t in range(max_steps):
            rows = np.flatnonzero(live)  # (S_live,)
            if len(rows) == 0:
                break
            j, frac = divmod(t + stride, stride)  # the plan at step t + M: jump j, then frac / M
            lo, hi = plans[rows, min(j, H - 1)], plans[rows, min(j + 1, H - 1)]  # (S_live, D)
            target = lo + (frac / stride) * (hi - lo)
            a = np.asarray(act(s[rows], target))  # (S_live, A)
            for k, i in enumerate(rows):
                s[i] = envs[i].step(a[k])[0]
                if (t + 1) % stride == 0 and (t + 1) // stride < H:
                    gaps[i].append(
                        float(np.linalg.norm(s[i, :2] - plans[i, (t + 1) // stride, :2]))
                    )
                if np.linalg.norm(s[i, :2] - goal) <= radius:
                    arrival[i], live[i] = t + 1, False
    finally:
        for env in envs:
            env.close()
    return {
        "arrival": arrival,
        "off_plan": [float(np.mean(g)) if g else None for g in gaps],
    }
