"""Regenerate D4RL's Maze2D datasets with D4RL's waypoint controller, fast.

D4RL's recipe (`scripts/generation/generate_maze2d_datasets.py`, `d4rl/pointmaze/
waypoint_controller.py`), in D4RL's frame (see `ctp.envs.maze2d`):

* A target is a random empty-or-goal cell + U(-0.1, 0.1) per coordinate.
* The controller follows a shortest 4-connected cell path to the target cell. Its waypoints are
  the next cells' integer points minus U(0, 1) * 0.2 per coordinate; the last one is the target.
  Action a = clip(p * (w - q) + d * v, -1, 1) with p = 10, d = -1, for waypoint w, position q and
  velocity v. A waypoint counts as reached when ||q - w|| < 0.1 and the last step moved < 0.1.
* The target is solved under the same test against the target; then (or after
  max_episode_steps steps on one target) a new target is drawn. The simulation is never reset,
  so the dataset is one continuous trajectory; `timeouts` marks the last step of each target.
* Rewards are relabelled against the task's fixed goal: r_k = 1 if ||q_k - goal|| <= 0.5.
* `noisy` adds N(0, 0.5^2) to each action before the final clip.

Two deliberate differences from D4RL's script: the stored state always advances to the
simulator's state (D4RL re-stores a stale observation on target changes, a one-step jump), and
episodes hold at most max_episode_steps steps (D4RL's hold one more).

Speed comes from stepping `mujoco.mj_step` on PointMaze's model in a tight loop of Python floats,
with shortest-path next cells precomputed for every (target, cell) pair.
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import mujoco
import numpy as np
from tqdm import tqdm

from ctp.data.d4rl import write_d4rl_file
from ctp.envs.maze2d import (
    CENTER_OFFSET,
    GOAL_RADIUS,
    MAX_SPEED,
    MAZE_OF_TASK,
    Maze2DEnv,
    MazeLayout,
    d4rl_from_gym,
)
from ctp.envs.registry import get_task
from ctp.errors import CTPError

DEFAULT_STEPS = {  # CTP paper appendix, dataset sizes
    "maze2d-umaze-v1": 1_000_000,
    "maze2d-medium-v1": 2_000_000,
    "maze2d-large-v1": 4_000_000,
}
P_GAIN = 10.0
D_GAIN = -1.0
SOLVE_THRESH = 0.1  # reach distance to a waypoint or the target
VEL_THRESH = 0.1  # largest displacement in the last step that still counts as "stopped"
WAYPOINT_JITTER = 0.2  # waypoint = cell - U(0, 1) * jitter, per coordinate
TARGET_NOISE = 0.1  # target = cell + U(-0.1, 0.1), per coordinate
ACTION_NOISE_STD = 0.5  # `noisy`: a + N(0, 0.5^2)
_PROGRESS_EVERY = 10_000
_NOISE_CHUNK = 1 << 16


def next_cell_table(layout: MazeLayout) -> np.ndarray:
    """Shortest-path successors on the free cells.

    Returns (K, K) int64 for the K free cells of `layout.free_cells`:
    table[target, cell] is the free cell one step from `cell` along a shortest 4-connected path
    to `target` (ties broken up, down, left, right), and `target` itself when cell == target.
    Raises CTPError if some free cell cannot reach another.
    """
    cells = layout.free_cells
    index = {(int(r), int(c)): k for k, (r, c) in enumerate(cells)}
    moves = ((-1, 0), (1, 0), (0, -1), (0, 1))
    dist = layout.cell_distances  # (K, K), symmetric
    if (dist < 0).any():
        raise CTPError(f"maze {layout.name!r}: not every free cell is reachable")
    table = np.empty((len(cells), len(cells)), dtype=np.int64)
    for target in range(len(cells)):
        for cell, (r, c) in enumerate(cells):
            if cell == target:
                table[target, cell] = target
                continue
            table[target, cell] = next(
                index[(r + dr, c + dc)]
                for dr, dc in moves
                if (r + dr, c + dc) in index
                and dist[target, index[(r + dr, c + dc)]] == dist[target, cell] - 1
            )
    return table


def generate_maze2d(
    env_id: str,
    out: Path,
    *,
    steps: int | None = None,
    seed: int = 0,
    noisy: bool = False,
    progress: bool = True,
) -> dict[str, float | int | str]:
    """Generate a D4RL-layout Maze2D dataset for `env_id` and write it atomically to `out`.

    The file holds observations (N, 4), actions (N, 2), rewards (N,), infos/goal (N, 2),
    infos/qpos (N, 2), infos/qvel (N, 2) as float32 and terminals (N,), timeouts (N,) as bool,
    all in D4RL's frame. An interrupted run leaves no file at `out`.

    Returns a summary: path, steps, episodes (targets followed), goals_reached (targets solved),
    loop_seconds (simulation + control), seconds (including the write) and steps_per_s
    (steps / loop_seconds).
    """
    task = get_task(env_id)
    if task.name not in MAZE_OF_TASK:
        raise CTPError(f"{env_id!r} is not a Maze2D task; use one of {', '.join(MAZE_OF_TASK)}")
    steps = DEFAULT_STEPS[task.name] if steps is None else int(steps)
    if steps < 1:
        raise CTPError(f"--steps must be at least 1, got {steps}")
    out = Path(out)

    start = time.perf_counter()
    env = Maze2DEnv(MAZE_OF_TASK[task.name])
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    loop_start = time.perf_counter()
    state, actions, segments, reached = _run_controller(env, steps, rng, noisy, progress)
    loop_seconds = time.perf_counter() - loop_start

    layout = env.layout
    observations = d4rl_from_gym(state, layout).astype(np.float32)  # (N, 4)
    goals = np.empty((steps, 2), dtype=np.float32)
    timeouts = np.zeros(steps, dtype=bool)
    bounds = [first for first, _ in segments] + [steps]
    for (first, target), end in zip(segments, bounds[1:], strict=True):
        goals[first:end] = target
        timeouts[end - 1] = True
    distance = np.linalg.norm(observations[:, :2].astype(np.float64) - layout.goal, axis=1)
    arrays = {
        "observations": observations,
        "actions": actions.astype(np.float32),
        "rewards": (distance <= GOAL_RADIUS).astype(np.float32),
        "terminals": np.zeros(steps, dtype=bool),
        "timeouts": timeouts,
        "infos/goal": goals,
        "infos/qpos": observations[:, :2],
        "infos/qvel": observations[:, 2:],
    }
    attrs = {
        "env_id": task.name,
        "ctp_format": "ctp",
        "generator": "ctp.datagen.maze2d (D4RL waypoint controller)",
        "seed": seed,
        "noisy": int(noisy),
        "steps": steps,
        "p_gain": P_GAIN,
        "d_gain": D_GAIN,
        "solve_thresh": SOLVE_THRESH,
        "vel_thresh": VEL_THRESH,
        "waypoint_jitter": WAYPOINT_JITTER,
        "target_noise": TARGET_NOISE,
        "action_noise_std": ACTION_NOISE_STD if noisy else 0.0,
        "max_episode_steps": task.max_episode_steps,
        "reward": "sparse, 1 if ||q - goal|| <= 0.5 for the fixed goal",
    }
    write_d4rl_file(out, arrays, attrs)
    env.close()
    seconds = time.perf_counter() - start
    return {
        "path": str(out),
        "steps": steps,
        "episodes": len(segments),
        "goals_reached": reached,
        "loop_seconds": loop_seconds,
        "seconds": seconds,
        "steps_per_s": steps / loop_seconds,
    }


def _run_controller(
    env: Maze2DEnv, steps: int, rng: np.random.Generator, noisy: bool, progress: bool
) -> tuple[np.ndarray, np.ndarray, list[tuple[int, tuple[float, float]]], int]:
    """Drive the ball with the waypoint controller for `steps` steps, never resetting.

    Returns state (N, 4) float64 in gymnasium-robotics' frame (x, y, vx, vy) before each step,
    actions (N, 2) float64 in D4RL's frame, the segments [(first step, target (q0, q1))] and the
    number of targets solved.
    """
    layout = env.layout
    cells = layout.free_cells
    cell_index = {(int(r), int(c)): k for k, (r, c) in enumerate(cells)}
    table = next_cell_table(layout).tolist()
    cell_points = cells.astype(np.float64).tolist()
    max_episode_steps = env.max_episode_steps

    model, data = env.model, env.data
    qpos, qvel, ctrl = data.qpos, data.qvel, data.ctrl
    mj_step = mujoco.mj_step
    c0 = layout.height / 2 - 0.5 - CENTER_OFFSET  # q0 = c0 - y
    c1 = layout.width / 2 - 0.5 - CENTER_OFFSET  # q1 = x + c1
    solve2 = SOLVE_THRESH * SOLVE_THRESH
    vel2 = VEL_THRESH * VEL_THRESH

    state = np.empty(4 * steps)  # flat (N * 4,), reshaped on return
    actions = np.empty(2 * steps)  # flat (N * 2,)
    segments: list[tuple[int, tuple[float, float]]] = []
    noise: list[list[float]] = []
    reached = 0

    x, y = qpos.tolist()
    prev0, prev1 = c0 - y, x + c1
    plan = True  # draw a target and plan a path at the top of the next step
    waypoints: list[list[float]] = []
    last = wp = since = 0
    g0 = g1 = 0.0

    with tqdm(total=steps, disable=not progress, file=sys.stderr, unit="step") as bar:
        for t in range(steps):
            x, y = qpos.tolist()
            vx, vy = qvel.tolist()
            k = 4 * t
            state[k] = x
            state[k + 1] = y
            state[k + 2] = vx
            state[k + 3] = vy
            q0, q1, v0, v1 = c0 - y, x + c1, -vy, vx

            if plan:
                target = int(rng.integers(len(cell_points)))
                g0 = cell_points[target][0] + rng.uniform(-TARGET_NOISE, TARGET_NOISE)
                g1 = cell_points[target][1] + rng.uniform(-TARGET_NOISE, TARGET_NOISE)
                waypoints = _waypoints(
                    table, cell_points, _cell_at(cell_index, layout, q0, q1), target, rng
                )
                waypoints[-1] = [g0, g1]
                last, wp, since, plan = len(waypoints) - 1, 0, 0, False
                segments.append((t, (g0, g1)))

            # D4RL's WaypointController.get_action
            d0, d1 = prev0 - q0, prev1 - q1
            slow = d0 * d0 + d1 * d1 < vel2
            solved = slow and (q0 - g0) ** 2 + (q1 - g1) ** 2 < solve2
            w0, w1 = (g0, g1) if solved else waypoints[wp]
            if not solved and slow and wp < last and (q0 - w0) ** 2 + (q1 - w1) ** 2 < solve2:
                wp += 1
            prev0, prev1 = q0, q1
            a0 = min(max(P_GAIN * (w0 - q0) + D_GAIN * v0, -1.0), 1.0)
            a1 = min(max(P_GAIN * (w1 - q1) + D_GAIN * v1, -1.0), 1.0)
            if noisy:
                if not noise:
                    noise = rng.normal(0.0, ACTION_NOISE_STD, size=(_NOISE_CHUNK, 2)).tolist()
                n0, n1 = noise.pop()
                a0 = min(max(a0 + n0, -1.0), 1.0)
                a1 = min(max(a1 + n1, -1.0), 1.0)
            actions[2 * t] = a0
            actions[2 * t + 1] = a1

            since += 1
            if solved or since >= max_episode_steps:
                reached += solved
                plan = True

            # PointEnv.step: clip the velocity, then one Euler step with gymnasium's action
            if vx > MAX_SPEED or vx < -MAX_SPEED:
                qvel[0] = min(max(vx, -MAX_SPEED), MAX_SPEED)
            if vy > MAX_SPEED or vy < -MAX_SPEED:
                qvel[1] = min(max(vy, -MAX_SPEED), MAX_SPEED)
            ctrl[0] = a1
            ctrl[1] = -a0
            mj_step(model, data)

            if (t + 1) % _PROGRESS_EVERY == 0:
                bar.update(_PROGRESS_EVERY)
        bar.update(steps - bar.n)
    return state.reshape(steps, 4), actions.reshape(steps, 2), segments, reached


def _cell_at(
    cell_index: dict[tuple[int, int], int], layout: MazeLayout, q0: float, q1: float
) -> int:
    """Index of the free cell containing D4RL-frame (q0, q1), else of the nearest free cell."""
    r = math.floor(q0 + 0.5 + CENTER_OFFSET)
    c = math.floor(q1 + 0.5 + CENTER_OFFSET)
    if (r, c) in cell_index:
        return cell_index[(r, c)]
    centers = layout.free_cells - CENTER_OFFSET  # (K, 2)
    return int(np.argmin(np.hypot(centers[:, 0] - q0, centers[:, 1] - q1)))


def _waypoints(
    table: list[list[int]],
    cell_points: list[list[float]],
    start: int,
    target: int,
    rng: np.random.Generator,
) -> list[list[float]]:
    """Jittered integer points of the cells after `start` on the path to `target` (target last).

    The last entry is the target cell's point without jitter; the caller replaces it with the
    noisy target. Returns [[q0, q1], ...], at least one entry.
    """
    path = []
    cell = start
    while cell != target:
        cell = table[target][cell]
        path.append(cell)
    points = []
    for cell in path[:-1]:
        j0, j1 = rng.uniform(0.0, 1.0, size=2).tolist()
        r, c = cell_points[cell]
        points.append([r - j0 * WAYPOINT_JITTER, c - j1 * WAYPOINT_JITTER])
    points.append(list(cell_points[target]))
    return points
