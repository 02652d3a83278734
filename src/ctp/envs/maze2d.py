"""Maze2D (D4RL maze2d-*-v1) on gymnasium-robotics' PointMaze, in D4RL's coordinate frame.

D4RL's point mass and gymnasium-robotics' PointMaze are the same MuJoCo model (timestep 0.01,
Euler, gear 100, damping 1, qvel clipped to ±5 before each step) placed differently. For an H×W
maze (H rows, W columns) the frames are related by

    q0 = H/2 - 0.7 - y,   q1 = x + W/2 - 0.7,   (v0, v1) = (-vy, vx),   action_gym = (a1, -a0),

where (x, y, vx, vy) is gymnasium-robotics' state and (q0, q1, v0, v1) is D4RL's observation.
In D4RL's frame q ≈ (row, col) of the cell: the integer point (i, j) lies 0.2 past the centre of
cell (i, j) in both coordinates (D4RL's particle body sits at (1.2, 1.2), its walls at (i+1, j+1)),
so cell (i, j) covers [i - 0.7, i + 0.3] × [j - 0.7, j + 0.3].

Minari's D4RL/pointmaze datasets were recorded in gymnasium-robotics' frame, with the Dict
observation {observation (x, y, vx, vy), achieved_goal, desired_goal}; `adapt_pointmaze_dataset`
maps them into D4RL's frame with the relations above.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import warnings
from collections import deque
from dataclasses import dataclass
from functools import cached_property, partial
from typing import Any, ClassVar

import gymnasium
import mujoco
import numpy as np
from gymnasium import spaces

from ctp.data.episodes import Episode, OfflineDataset
from ctp.envs.grid import GridRows
from ctp.envs.registry import TaskInfo, adapted_dataset, dataset_source, minari_layout
from ctp.errors import CTPError

# D4RL's maze strings (d4rl/pointmaze/maze_model.py): "#" wall, "O" empty, "G" goal, "\" new row.
U_MAZE = r"#####\#GOO#\###O#\#OOO#\#####"
MEDIUM_MAZE = r"########\#OO##OO#\#OO#OOO#\##OOO###\#OO#OOO#\#O#OO#O#\#OOO#OG#\########"
LARGE_MAZE = (
    r"############\#OOOO#OOOOO#\#O##O#O#O#O#\#OOOOOO#OOO#\#O####O###O#"
    r"\#OO#O#OOOOO#\##O#O#O#O###\#OO#OOO#OGO#\############"
)

CENTER_OFFSET = 0.2  # D4RL's integer point (i, j) minus the centre of cell (i, j), per coordinate
GOAL_RADIUS = 0.5  # sparse reward 1 within this distance of the goal (D4RL maze_model.py)
RESET_NOISE = 0.1  # reset position = free cell + U(-0.1, 0.1) per coordinate (D4RL)
RESET_VEL_STD = 0.1  # reset velocity ~ N(0, 0.1^2) per coordinate (D4RL)
MAX_SPEED = 5.0  # |qvel| clipped to this before every step, per coordinate (D4RL, PointMaze)


@dataclass(frozen=True)
class MazeLayout(GridRows):
    """A maze grid parsed from a D4RL maze string.

    rows: one string per maze row, "#" wall, "O" empty, "G" the goal cell.
    """

    @classmethod
    def from_d4rl(cls, name: str, spec: str) -> MazeLayout:
        """Parse a D4RL maze string ("\\" separates rows)."""
        rows = tuple(spec.split("\\"))
        if len({len(r) for r in rows}) != 1 or set("".join(rows)) - set("#OG"):
            raise CTPError(f"maze {name!r}: rows must be equal-length strings of '#', 'O', 'G'")
        if "".join(rows).count("G") != 1:
            raise CTPError(f"maze {name!r}: needs exactly one goal cell 'G'")
        return cls(name, rows)

    @property
    def goal_cell(self) -> tuple[int, int]:
        """(row, col) of the goal cell 'G'."""
        for i, row in enumerate(self.rows):
            if "G" in row:
                return i, row.index("G")
        raise AssertionError("unreachable: from_d4rl checks for one goal")

    @property
    def goal(self) -> np.ndarray:
        """(2,) float64, D4RL's fixed target: the goal cell (row, col) as floats."""
        return np.array(self.goal_cell, dtype=np.float64)

    @property
    def free_cells(self) -> np.ndarray:
        """(K, 2) int64, (row, col) of every empty-or-goal cell, in row-major order."""
        return np.argwhere(~self.walls)

    @cached_property
    def cell_distances(self) -> np.ndarray:
        """(K, K) int64 over the K `free_cells`: the number of 4-connected moves on a shortest
        path between two free cells (breadth-first search from each); -1 where none exists."""
        cells = self.free_cells
        index = {(int(r), int(c)): k for k, (r, c) in enumerate(cells)}
        dist = np.full((len(cells), len(cells)), -1, dtype=np.int64)
        for source, (sr, sc) in enumerate(cells):
            dist[source, source] = 0
            queue = deque([(int(sr), int(sc))])
            while queue:
                r, c = queue.popleft()
                here = dist[source, index[(r, c)]]
                for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
                    there = index.get((r + dr, c + dc))
                    if there is not None and dist[source, there] < 0:
                        dist[source, there] = here + 1
                        queue.append((r + dr, c + dc))
        dist.flags.writeable = False  # cached: shared by every caller
        return dist

    def cell_index(self, cell: tuple[int, int]) -> int:
        """The position of free cell (row, col) in `free_cells`."""
        (found,) = np.flatnonzero((self.free_cells == np.asarray(cell)).all(axis=1))
        return int(found)

    def cell_centers(self) -> np.ndarray:
        """(H, W, 2) float64, the geometric centre of every cell in D4RL's frame, (i-0.2, j-0.2)."""
        ii, jj = np.meshgrid(np.arange(self.height), np.arange(self.width), indexing="ij")
        return np.stack([ii, jj], axis=-1) - CENTER_OFFSET  # (H, W, 2)

    def extent(self) -> tuple[float, float, float, float]:
        """(q0_min, q0_max, q1_min, q1_max): the whole grid's bounds in D4RL's frame."""
        lo = -0.5 - CENTER_OFFSET
        return lo, lo + self.height, lo, lo + self.width

    def cell_of(self, q: np.ndarray) -> np.ndarray:
        """(..., 2) int64 (row, col) of the cell containing each D4RL-frame position q (..., 2)."""
        return np.floor(np.asarray(q) + 0.5 + CENTER_OFFSET).astype(np.int64)

    def gym_maze_map(self) -> list[list[int | str]]:
        """The grid as gymnasium-robotics' maze_map: 1 wall, 0 empty, "g" the goal cell."""
        code = {"#": 1, "O": 0, "G": "g"}
        return [[code[c] for c in row] for row in self.rows]


MAZES: dict[str, MazeLayout] = {
    "umaze": MazeLayout.from_d4rl("umaze", U_MAZE),
    "medium": MazeLayout.from_d4rl("medium", MEDIUM_MAZE),
    "large": MazeLayout.from_d4rl("large", LARGE_MAZE),
}
MAX_EPISODE_STEPS = {"umaze": 300, "medium": 600, "large": 800}  # D4RL maze2d-*-v1
GYM_IDS = {
    "umaze": "PointMaze_UMaze-v3",
    "medium": "PointMaze_Medium-v3",
    "large": "PointMaze_Large-v3",
}


def d4rl_from_gym(state: np.ndarray, layout: MazeLayout) -> np.ndarray:
    """gymnasium-robotics (x, y[, vx, vy]) (..., 2|4) -> D4RL (q0, q1[, v0, v1]), same shape."""
    state = np.asarray(state, dtype=np.float64)
    out = np.empty_like(state)
    out[..., 0] = layout.height / 2 - 0.5 - CENTER_OFFSET - state[..., 1]
    out[..., 1] = state[..., 0] + layout.width / 2 - 0.5 - CENTER_OFFSET
    if state.shape[-1] == 4:
        out[..., 2] = -state[..., 3]
        out[..., 3] = state[..., 2]
    return out


def gym_from_d4rl(state: np.ndarray, layout: MazeLayout) -> np.ndarray:
    """D4RL (q0, q1[, v0, v1]) (..., 2|4) -> gymnasium-robotics (x, y[, vx, vy]), same shape."""
    state = np.asarray(state, dtype=np.float64)
    out = np.empty_like(state)
    out[..., 0] = state[..., 1] - layout.width / 2 + 0.5 + CENTER_OFFSET
    out[..., 1] = layout.height / 2 - 0.5 - CENTER_OFFSET - state[..., 0]
    if state.shape[-1] == 4:
        out[..., 2] = state[..., 3]
        out[..., 3] = -state[..., 2]
    return out


class Maze2DEnv(gymnasium.Env):
    """D4RL's maze2d-*-v1 task on gymnasium-robotics' PointMaze model, in D4RL's frame.

    Observation (4,) float64 = (q0, q1, v0, v1); action (2,) in [-1, 1] in D4RL's frame.
    Reward is 1.0 when ||q - goal|| <= 0.5 after the step, else 0.0, for the fixed D4RL goal.
    Episodes never terminate and are truncated after `max_episode_steps`. Reset as D4RL:
    a uniformly random empty-or-goal cell + U(-0.1, 0.1) per coordinate, velocity ~ N(0, 0.1^2).

    Steps call `mujoco.mj_step` on PointMaze's model directly: the same dynamics as
    `PointMazeEnv.step` (clip action, clip qvel to ±5, one Euler step) without its
    dict-observation and goal bookkeeping, which costs more than the simulation itself.
    """

    metadata: ClassVar[dict[str, Any]] = {
        "render_modes": ["human", "rgb_array", "depth_array"],
        "render_fps": 100,
    }

    def __init__(
        self,
        maze: str = "umaze",
        *,
        max_episode_steps: int | None = None,
        render_mode: str | None = None,
    ) -> None:
        if maze not in MAZES:
            raise CTPError(f"unknown maze {maze!r}; known mazes: {', '.join(MAZES)}")
        from gymnasium_robotics.envs.maze.point_maze import PointMazeEnv

        self.layout = MAZES[maze]
        self.max_episode_steps = max_episode_steps or MAX_EPISODE_STEPS[maze]
        self.render_mode = render_mode
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(4,), dtype=np.float64)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)

        self._inner = PointMazeEnv(
            maze_map=self.layout.gym_maze_map(),
            render_mode=render_mode,
            continuing_task=True,
            reset_target=False,
        )
        # PointMaze leaves its generated MJCF file in the temp dir; the model is already loaded.
        with contextlib.suppress(OSError):
            os.unlink(self._inner.tmp_xml_file_path)
        self._inner.reset(seed=0)
        self._inner.goal = gym_from_d4rl(self.layout.goal, self.layout)
        self._inner.update_target_site_pos()

        self._goal = self.layout.goal
        self._elapsed = 0
        self._c0 = self.layout.height / 2 - 0.5 - CENTER_OFFSET  # q0 = c0 - y
        self._c1 = self.layout.width / 2 - 0.5 - CENTER_OFFSET  # q1 = x + c1

    @property
    def model(self) -> mujoco.MjModel:
        """PointMaze's MuJoCo model (gymnasium-robotics frame)."""
        return self._inner.point_env.model

    @property
    def data(self) -> mujoco.MjData:
        """PointMaze's MuJoCo data (gymnasium-robotics frame)."""
        return self._inner.point_env.data

    @property
    def goal(self) -> np.ndarray:
        """(2,) float64, the fixed goal in D4RL's frame (the goal cell's (row, col))."""
        return self._goal.copy()

    @property
    def gym_env(self) -> gymnasium.Env:
        """The wrapped gymnasium-robotics PointMazeEnv (for rendering and inspection)."""
        return self._inner

    @cached_property
    def _free_cells(self) -> np.ndarray:
        return self.layout.free_cells.astype(np.float64)

    def get_state(self) -> tuple[np.ndarray, np.ndarray]:
        """(qpos (2,), qvel (2,)) in D4RL's frame."""
        obs = self._obs()
        return obs[:2], obs[2:]

    def set_state(self, qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
        """Place the ball at D4RL-frame qpos (2,) with velocity qvel (2,); returns the obs (4,)."""
        state = gym_from_d4rl(np.concatenate([qpos, qvel]), self.layout)
        data = self.data
        data.qpos[:] = state[:2]
        data.qvel[:] = state[2:]
        mujoco.mj_forward(self.model, data)
        return self._obs()

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """D4RL's reset: random empty-or-goal cell + U(-0.1, 0.1), velocity ~ N(0, 0.1^2)."""
        super().reset(seed=seed)
        rng = self.np_random
        cell = self._free_cells[rng.integers(len(self._free_cells))]
        qpos = cell + rng.uniform(-RESET_NOISE, RESET_NOISE, size=2)
        qvel = rng.normal(0.0, RESET_VEL_STD, size=2)
        mujoco.mj_resetData(self.model, self.data)
        obs = self.set_state(qpos, qvel)
        self._elapsed = 0
        return obs, {"success": self._dist_to_goal(obs) <= GOAL_RADIUS}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """One 0.01 s step with D4RL-frame action (2,); info["success"] is reward == 1."""
        a0 = min(max(float(action[0]), -1.0), 1.0)
        a1 = min(max(float(action[1]), -1.0), 1.0)
        data = self.data
        np.clip(data.qvel, -MAX_SPEED, MAX_SPEED, out=data.qvel)
        data.ctrl[0] = a1  # gymnasium action = (a1, -a0)
        data.ctrl[1] = -a0
        mujoco.mj_step(self.model, data)
        obs = self._obs()
        self._elapsed += 1
        success = self._dist_to_goal(obs) <= GOAL_RADIUS
        truncated = self._elapsed >= self.max_episode_steps
        if self.render_mode == "human":
            self._inner.render()
        return obs, 1.0 if success else 0.0, False, truncated, {"success": success}

    def render(self) -> np.ndarray | None:
        return self._inner.render()

    def close(self) -> None:
        self._inner.close()

    def _obs(self) -> np.ndarray:
        x, y = self.data.qpos.tolist()
        vx, vy = self.data.qvel.tolist()
        return np.array([self._c0 - y, x + self._c1, -vy, vx])

    def _dist_to_goal(self, obs: np.ndarray) -> float:
        return math.hypot(obs[0] - self._goal[0], obs[1] - self._goal[1])


def make_maze2d_env(
    maze: str,
    *,
    max_episode_steps: int | None = None,
    native: bool = False,
    **kwargs: Any,
) -> gymnasium.Env:
    """`Maze2DEnv(maze)`, or with `native` gymnasium-robotics' PointMaze on the same map.

    The native env (Dict observation in gymnasium-robotics' frame, a fixed goal within 0.25 of
    the centre of D4RL's goal cell) is what Minari's D4RL/pointmaze datasets record. `kwargs` go
    to either constructor.
    """
    if not native:
        return Maze2DEnv(maze, max_episode_steps=max_episode_steps, **kwargs)
    if maze not in MAZES:
        raise CTPError(f"unknown maze {maze!r}; known mazes: {', '.join(MAZES)}")
    with contextlib.redirect_stderr(io.StringIO()):
        import gymnasium_robotics  # prints a notice about Adroit rewards on first import
    gymnasium.register_envs(gymnasium_robotics)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        env = gymnasium.make(
            GYM_IDS[maze],
            maze_map=MAZES[maze].gym_maze_map(),
            continuing_task=True,
            reset_target=False,
            max_episode_steps=max_episode_steps or MAX_EPISODE_STEPS[maze],
            **kwargs,
        )
    with contextlib.suppress(OSError):
        os.unlink(env.unwrapped.tmp_xml_file_path)
    return env


def d4rl_action_from_gym(action: np.ndarray) -> np.ndarray:
    """gymnasium-robotics actions (..., 2) (g0, g1) -> D4RL actions (-g1, g0), same shape.

    Inverse of `action_gym = (a1, -a0)`.
    """
    action = np.asarray(action)
    return np.stack([-action[..., 1], action[..., 0]], axis=-1)


def adapt_pointmaze_dataset(dataset: OfflineDataset, maze: str) -> OfflineDataset:
    """A Minari D4RL/pointmaze dataset -> D4RL's maze2d layout; other files as they are.

    Minari's Dict observation, read as observations (T, 4) = (x, y, vx, vy) plus extras
    achieved_goal (T, 2) and desired_goal (T, 2), all in gymnasium-robotics' frame, becomes
    observations (T, 4) = (q0, q1, v0, v1) and goals (T, 2) in D4RL's frame (`d4rl_from_gym`);
    actions (T, 2) become `d4rl_action_from_gym` of them. A file without a Dict observation
    (D4RL's, ctp's, a Box-observation Minari file) is returned unchanged, for `check_dims`
    to judge.

    Raises:
        CTPError: another Dict layout, or a Minari file whose recorded maze (its env_spec's
            maze_map) is not `maze`.
    """
    layout = minari_layout(dataset)
    if layout is None:
        return dataset
    source = dataset_source(dataset)
    extras = dataset.episodes[0].extras
    widths = {
        key: extras[key].shape[-1] for key in ("achieved_goal", "desired_goal") if key in extras
    }
    if layout != {"observation": 4} or widths != {"achieved_goal": 2, "desired_goal": 2}:
        raise CTPError(
            f"dataset {source} has Minari observation keys {sorted(layout)} with widths "
            f"{[*layout.values(), *widths.values()]}; maze2d expects Minari's pointmaze layout "
            "(observation 4, achieved_goal 2, desired_goal 2)"
        )
    grid = MAZES[maze]
    walls = _recorded_walls(dataset)
    if walls is not None and not np.array_equal(walls, grid.walls):
        raise CTPError(
            f"dataset {source} was recorded in a {walls.shape[0]}x{walls.shape[1]} maze that is "
            f"not D4RL's {maze} maze ({grid.height}x{grid.width}); pick the matching maze2d task"
        )
    episodes = [
        Episode(
            observations=d4rl_from_gym(e.observations, grid).astype(np.float32),  # (T, 4)
            actions=d4rl_action_from_gym(e.actions).astype(np.float32),  # (T, 2)
            rewards=e.rewards,
            terminals=e.terminals,
            timeouts=e.timeouts,
            extras={
                **e.extras,
                "achieved_goal": d4rl_from_gym(e.extras["achieved_goal"], grid),  # (T, 2)
                "desired_goal": d4rl_from_gym(e.extras["desired_goal"], grid),  # (T, 2)
            },
        )
        for e in dataset.episodes
    ]
    how = f"Minari pointmaze ({maze}): gymnasium-robotics frame -> D4RL frame"
    return adapted_dataset(dataset, episodes, how)


def _recorded_walls(dataset: OfflineDataset) -> np.ndarray | None:
    """(H, W) bool walls of the maze_map in a Minari file's env_spec, or None if it has none."""
    spec = dataset.metadata.get("env_spec")
    if isinstance(spec, str):
        try:
            spec = json.loads(spec)
        except ValueError:
            return None
    kwargs = spec.get("kwargs") if isinstance(spec, dict) else None
    maze_map = kwargs.get("maze_map") if isinstance(kwargs, dict) else None
    if not maze_map:
        return None
    return np.array([[cell == 1 for cell in row] for row in maze_map], dtype=bool)


_PAPER = "CTP paper appendix (hyper-parameters)"
_D4RL_INFOS = "D4RL d4rl/infos.py REF_MIN_SCORE / REF_MAX_SCORE"
_SOURCES = {
    "max_episode_steps": "D4RL d4rl/pointmaze/__init__.py (maze2d-*-v1 registrations)",
    "ref_min_score": _D4RL_INFOS,
    "ref_max_score": _D4RL_INFOS,
    "horizon": _PAPER + ": H = 32 in Maze2D",
    "stride": _PAPER + ": M = 15 in Maze2D",
    "depth": _PAPER + ": Transformer depth 2 in Maze2D",
    "inference_steps": "CTP paper, experiments: N = 1 denoising step for Maze2D",
    "gamma": "not stated in the paper; 0.99 chosen for the critic's Monte-Carlo return",
    "score_mode": "D4RL: normalized sum of sparse rewards over the episode",
    "aliases": "Minari's D4RL/pointmaze datasets (recorded in gymnasium-robotics' frame)",
    "inverse_dynamics_noise": "not in the paper; measured here per maze, 0.01 to 0.1 "
    "(docs/choices.md, 'Maze2D inverse dynamics, measured')",
    "cpu_lambda_dsm": "not in the paper; measured here per maze at the cpu preset's budget "
    "(docs/choices.md, 'The student under the `cpu` preset's critic, measured')",
    "cpu_teacher_steps": "not in the paper (1e6 teacher steps); measured here on Large "
    "(docs/choices.md, 'The Large teacher's budget, measured')",
}


def _task(
    name: str,
    maze: str,
    ref_min: float,
    ref_max: float,
    alias: str,
    id_noise: float,
    cpu_lambda_dsm: float | None = None,
    cpu_teacher_steps: int | None = None,
) -> TaskInfo:
    return TaskInfo(
        name=name,
        domain="maze2d",
        obs_dim=4,
        act_dim=2,
        max_episode_steps=MAX_EPISODE_STEPS[maze],
        ref_min_score=ref_min,
        ref_max_score=ref_max,
        make_env=partial(make_maze2d_env, maze),
        horizon=32,
        stride=15,
        depth=2,
        inference_steps=1,
        gamma=0.99,
        inverse_dynamics_noise=id_noise,
        cpu_lambda_dsm=cpu_lambda_dsm,
        cpu_teacher_steps=cpu_teacher_steps,
        score_mode="sum",
        aliases=(alias,),
        sources=dict(_SOURCES),
        adapt_dataset=partial(adapt_pointmaze_dataset, maze=maze),
    )


TASKS: tuple[TaskInfo, ...] = (
    _task("maze2d-umaze-v1", "umaze", 23.85, 161.86, "D4RL/pointmaze/umaze-v2", 0.02, 0.01),
    _task("maze2d-medium-v1", "medium", 13.13, 277.39, "D4RL/pointmaze/medium-v2", 0.02),
    _task(
        "maze2d-large-v1",
        "large",
        6.7,
        273.99,
        "D4RL/pointmaze/large-v2",
        0.05,
        cpu_teacher_steps=30_000,
    ),
)
MAZE_OF_TASK = {
    "maze2d-umaze-v1": "umaze",
    "maze2d-medium-v1": "medium",
    "maze2d-large-v1": "large",
}


def goal_state(env_id: str) -> np.ndarray:
    """(4,) float32, the task's fixed goal as a state at rest: (goal_row, goal_col, 0, 0), the
    state a goal-inpainted plan ends in."""
    if env_id not in MAZE_OF_TASK:
        raise CTPError(f"{env_id!r} is not a Maze2D task; use one of {', '.join(MAZE_OF_TASK)}")
    return np.r_[MAZES[MAZE_OF_TASK[env_id]].goal, 0.0, 0.0].astype(np.float32)
