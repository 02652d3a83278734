"""Maze2D plans checked against the maze's walls, without stepping an environment.

A rollout pays one decision per environment step (300 to 800 per episode), so on two CPU cores
the diffusion baseline's score is affordable on few episodes and few step counts. The planner's
plans themselves are cheap to inspect: one decision per start state, N candidates each. This
module samples the decision at start states drawn as D4RL's reset draws them and asks geometric
questions of the plans, in D4RL's frame:

* a plan state whose position lies in a wall cell (or off the grid) is impossible: the point
  mass's centre never enters a wall;
* a plan *crosses* a wall when the straight chord between two consecutive plan states (M
  environment steps apart) passes through a wall cell. A real path bends, so a chord can clip an
  inner corner on a feasible plan; `chord_crossings` on the dataset's own windows measures how
  often (the false-alarm rate to read the planner's numbers against);
* a chosen plan is *valid* when it crosses no wall and comes within the reward radius of the
  goal somewhere (always true at its last state when the goal is inpainted at H - 1).

This is a proxy for the planner's quality, not a score: the inverse dynamics and the receding
horizon decide what the agent does with a plan.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ctp.envs.maze2d import CENTER_OFFSET, GOAL_RADIUS, RESET_NOISE, RESET_VEL_STD, MazeLayout
from ctp.errors import CTPError

CHORD_POINTS = 8  # points per chord (end points included) tested against the walls
BALL_RADIUS = 0.1  # the point mass's sphere (gymnasium-robotics assets/point/point.xml, size 0.1)


def in_wall(q: np.ndarray, layout: MazeLayout) -> np.ndarray:
    """(..., 2) D4RL-frame positions -> (...) bool: the position's cell is a wall or off the grid."""
    cell = layout.cell_of(q)  # (..., 2)
    rows, cols = cell[..., 0], cell[..., 1]
    inside = (rows >= 0) & (rows < layout.height) & (cols >= 0) & (cols < layout.width)
    walls = layout.walls
    hit = np.ones(rows.shape, dtype=bool)
    hit[inside] = walls[rows[inside], cols[inside]]
    return hit


def chords_in_wall(q: np.ndarray, layout: MazeLayout, points: int = CHORD_POINTS) -> np.ndarray:
    """(..., H, 2) position sequences -> (..., H - 1) bool: chord j, from position j to j + 1,
    has a point (of `points` evenly spaced, ends included) in a wall or off the grid."""
    if q.ndim < 2 or q.shape[-1] != 2 or q.shape[-2] < 2:
        raise CTPError(f"positions must have shape (..., H >= 2, 2), got {q.shape}")
    w = np.linspace(0.0, 1.0, points)[:, None]  # (P, 1)
    a, b = q[..., :-1, None, :], q[..., 1:, None, :]  # (..., H - 1, 1, 2) each
    dense = a + w * (b - a)  # (..., H - 1, P, 2)
    return in_wall(dense, layout).any(axis=-1)


def wall_clearance(q: np.ndarray, layout: MazeLayout) -> np.ndarray:
    """(..., 2) D4RL-frame positions -> (...) distance to the nearest wall cell (the grid's
    outside counts as wall), 0 inside one, capped at 1: walls beyond the 3 x 3 cells around a
    position are at least 1 away. The ball's centre can come no closer than BALL_RADIUS."""
    q = np.asarray(q, dtype=np.float64)
    cell = layout.cell_of(q)  # (..., 2)
    best = np.ones(q.shape[:-1])
    for offset in np.ndindex(3, 3):
        near = cell + np.asarray(offset) - 1  # (..., 2) a neighbouring cell
        rows, cols = near[..., 0], near[..., 1]
        inside = (rows >= 0) & (rows < layout.height) & (cols >= 0) & (cols < layout.width)
        wall = np.ones(rows.shape, dtype=bool)
        wall[inside] = layout.walls[rows[inside], cols[inside]]
        lo = near - 0.5 - CENTER_OFFSET  # (..., 2) the cell's lower corner; it spans lo + [0, 1)
        gap = np.maximum(np.maximum(lo - q, q - (lo + 1.0)), 0.0)  # (..., 2) per coordinate
        best = np.where(wall, np.minimum(best, np.linalg.norm(gap, axis=-1)), best)
    return best


def chord_clearance(q: np.ndarray, layout: MazeLayout, points: int = 4 * CHORD_POINTS):
    """(..., H, 2) position sequences -> (..., H - 1): the least wall clearance along chord j,
    from position j to j + 1 (`points` evenly spaced, ends included). Below BALL_RADIUS the
    ball cannot move along the chord: it clips a wall or a wall's corner."""
    if q.ndim < 2 or q.shape[-1] != 2 or q.shape[-2] < 2:
        raise CTPError(f"positions must have shape (..., H >= 2, 2), got {q.shape}")
    w = np.linspace(0.0, 1.0, points)[:, None]  # (P, 1)
    a, b = q[..., :-1, None, :], q[..., 1:, None, :]  # (..., H - 1, 1, 2) each
    return wall_clearance(a + w * (b - a), layout).min(axis=-1)  # (..., H - 1, P) -> (..., H - 1)


def chords_blocked(q: np.ndarray, layout: MazeLayout, tol: float = 0.01) -> np.ndarray:
    """(..., H, 2) position sequences -> (..., H - 1) bool: chord j comes closer to a wall than
    the ball can, BALL_RADIUS, and closer than its start point already is (less `tol`): it cuts
    through a wall or clips a corner. A chord from a ball pressed against a wall (its centre a
    radius away, or a hair less in contact) that moves off or along the wall is not blocked."""
    start = wall_clearance(q[..., :-1, :], layout)  # (..., H - 1)
    return chord_clearance(q, layout) < np.minimum(start, BALL_RADIUS) - tol


def reset_states(layout: MazeLayout, count: int, seed: int = 0) -> np.ndarray:
    """(count, 4) float32 start states as D4RL's reset draws them: a uniform free cell's integer
    point + U(-0.1, 0.1) per coordinate, velocity ~ N(0, 0.1^2)."""
    rng = np.random.default_rng(seed)
    cells = layout.free_cells[rng.integers(len(layout.free_cells), size=count)]  # (count, 2)
    q = cells + rng.uniform(-RESET_NOISE, RESET_NOISE, size=(count, 2))
    v = rng.normal(0.0, RESET_VEL_STD, size=(count, 2))
    return np.concatenate([q, v], axis=1).astype(np.float32)


def chord_crossings(observations: np.ndarray, stride: int, horizon: int, layout: MazeLayout):
    """Share of the dataset's own jump windows (s_k, s_{k+M}, ..., s_{k+(H-1)M}) of one
    trajectory (T, obs_dim) whose chords cross a wall: the check's false-alarm rate on paths
    that were driven, not sampled."""
    span = stride * (horizon - 1)
    if len(observations) <= span:
        raise CTPError(f"trajectory of {len(observations)} steps is shorter than a window ({span})")
    starts = np.arange(len(observations) - span)  # (K,)
    index = starts[:, None] + stride * np.arange(horizon)[None]  # (K, H)
    q = np.asarray(observations)[index, :2]  # (K, H, 2)
    return float(chords_in_wall(q, layout).any(axis=-1).mean())


def check_plans(
    planner: Any, layout: MazeLayout, starts: np.ndarray, *, batch: int = 20, seed: int = 0
) -> dict[str, Any]:
    """Plan once from each start state (S, obs_dim), `batch` at a time with per-start seeds, and
    measure the candidates and the critic's choices against the walls.

    Returns shares over all candidates (states in a wall, excluding the given first and goal
    states; plans with a state in a wall; plans whose chords cross a wall), over the chosen
    plans (chords crossing a wall; the first chord, s to plan[1], which the inverse dynamics
    acts on, crossing one; valid: no crossing and within GOAL_RADIUS of the goal), the same
    shares of candidates, chosen plans and chosen first chords *blocked* (`chords_blocked`:
    the ball's radius and wall corners counted, which the crossing test misses), the
    median first index of a chosen plan within GOAL_RADIUS of the goal (reaching plans only),
    and the planner's sampler, steps, NFE, candidate count and the number of starts.
    """
    starts = np.asarray(starts, dtype=np.float32)
    if starts.ndim != 2 or len(starts) == 0:
        raise CTPError(f"start states must have shape (S >= 1, obs_dim), got {starts.shape}")
    goal = layout.goal  # (2,)
    inner = slice(1, -1) if planner.goal is not None else slice(1, None)  # states sampled freely
    state_hits, plan_hits, chord_hits, chosen_chords, first_jumps = [], [], [], [], []
    plan_blocks, chosen_blocks, first_blocks = [], [], []
    reaches, arrivals = [], []
    for lo in range(0, len(starts), batch):
        obs = starts[lo : lo + batch]  # (E, obs_dim)
        seeds = [seed * 1_000_003 + lo + e for e in range(len(obs))]
        result = planner.plan(obs, seeds=seeds)
        E, N, H, D = result.candidates.shape
        flat = result.candidates.reshape(E * N * H, D).cpu().numpy()
        q = planner.models.normalizers.states.unnormalize(flat)[:, :2].reshape(E, N, H, 2)
        inside = in_wall(q[:, :, inner], layout)  # (E, N, H')
        state_hits.append(inside.reshape(-1))
        plan_hits.append(inside.any(axis=-1).reshape(-1))
        chord_hits.append(chords_in_wall(q, layout).any(axis=-1).reshape(-1))  # (E * N,)
        chosen = result.plans[:, :, :2]  # (E, H, 2) raw
        chords = chords_in_wall(chosen, layout)  # (E, H - 1)
        chosen_chords.append(chords.any(axis=-1))
        first_jumps.append(chords[:, 0])
        plan_blocks.append(chords_blocked(q, layout).any(axis=-1).reshape(-1))  # (E * N,)
        blocked = chords_blocked(chosen, layout)  # (E, H - 1)
        chosen_blocks.append(blocked.any(axis=-1))
        first_blocks.append(blocked[:, 0])
        near = np.linalg.norm(chosen - goal, axis=-1) <= GOAL_RADIUS  # (E, H)
        reaches.append(near.any(axis=-1))
        arrivals.extend(int(np.argmax(row)) for row in near if row.any())
    crossing, reach = np.concatenate(chosen_chords), np.concatenate(reaches)
    return {
        "sampler": planner.sampler,
        "steps": planner.steps,
        "nfe_per_decision": planner.nfe_per_decision,
        "candidates": planner.candidates,
        "starts": len(starts),
        "goal_inpainted": planner.goal is not None,
        "state_in_wall": float(np.concatenate(state_hits).mean()),
        "plan_in_wall": float(np.concatenate(plan_hits).mean()),
        "plan_crosses_wall": float(np.concatenate(chord_hits).mean()),
        "chosen_crosses_wall": float(crossing.mean()),
        "chosen_first_jump_crosses_wall": float(np.concatenate(first_jumps).mean()),
        "plan_blocked": float(np.concatenate(plan_blocks).mean()),
        "chosen_blocked": float(np.concatenate(chosen_blocks).mean()),
        "chosen_first_jump_blocked": float(np.concatenate(first_blocks).mean()),
        "chosen_reaches_goal": float(reach.mean()),
        "chosen_valid": float((~crossing & reach).mean()),
        "chosen_first_goal_index": float(np.median(arrivals)) if arrivals else None,
    }
