"""AntMaze (D4RL antmaze-*-v2) on gymnasium-robotics' AntMaze_*-v4, in D4RL's frame and dynamics.

Frames (S = maze_size_scaling = 4, an H×W map with rows i and columns j). D4RL's `MazeEnv`
(d4rl/locomotion/maze_env.py) puts cell (i, j) at

    x_d = S·j − S·j_r,   y_d = S·i − S·i_r

with (i_r, j_r) the reset cell "r", which is (1, 1) in every D4RL map: the ant starts at the
origin and y grows with the row. gymnasium-robotics' `Maze` centres the map and lets y *fall*
with the row: x = S·(j + ½) − S·W/2, y = S·H/2 − S·(i + ½). The two worlds are mirror images in
y; mapping one ant state onto the other would mean negating y, swapping the ant's legs and
flipping joint signs. Instead the gymnasium env is built from the map with its rows reversed
(row i becomes row H−1−i); its world is then D4RL's shifted by a constant,

    (x_d, y_d) = (x, y) + S·(W/2 − ½ − j_r, H/2 − ½ − i_r)       (`d4rl_offset`)

and the ant's state needs no other change: D4RL's 29-dim observation is
[qpos[0:2] + offset, qpos[2:15], qvel[0:14]] (`ant.AntEnv._get_obs` with expose_all_qpos).

Dynamics. D4RL's ant (d4rl/locomotion/assets/ant.xml) differs from gymnasium's Ant-v4 model in
three numbers, which `apply_d4rl_dynamics` sets on the loaded model: timestep 0.02 (gymnasium
0.01; frame_skip 5 in both, so one step is 0.1 s), motors with ctrlrange ±30 and gear 1 driven
through `NormalizedBoxEnv` (torque 30·a; gymnasium: gear 150, torque 150·a), and contact
solimp (0.8, 0.8, 0.01) on every geom, maze walls and floor included (gymnasium: MuJoCo's
(0.9, 0.95, 0.001)). The body tree, masses, joints, damping, armature and friction are equal.
The simulator is MuJoCo 3.x here, 2.x for D4RL's data, so rollouts agree statistically, not
bit for bit.

Evaluation protocol of antmaze-*-v2 (`eval=True`, `v2_resets=True`): each reset draws a new goal
in the map's goal cell "g", goal = cell + U(0, S/4) + U(0, S/8) per coordinate (then max(·, 0));
the ant resets at the origin with qpos noise U(−0.1, 0.1) and qvel noise N(0, 0.1²). The reward is
1 when ‖xy − goal‖ ≤ 0.5 and the episode then terminates (`goal_reaching_env.GoalReachingEnv`),
so a return is 0 or 1.

Minari's D4RL/antmaze datasets were recorded differently: in gymnasium's own frame and dynamics
(un-reversed map, gear 150, timestep 0.01), with gymnasium's reset noise U(−1, 1) on the start and
goal. Their observation is `[achieved_goal, observation]` (29, `flatten_minari_observation`).
Those ids are separate tasks here whose env uses that frame (`frame="minari"`), with D4RL's start
and goal cells (Minari's own eval_env_spec may use others) and D4RL's success rule.
`adapt_antmaze_dataset` flattens a Minari file's observations for those tasks and refuses them
for the D4RL-frame tasks.
"""

from __future__ import annotations

import contextlib
import io
import os
import warnings
from dataclasses import dataclass, replace
from functools import partial
from typing import Any, Literal

import gymnasium
import numpy as np
from gymnasium import spaces

from ctp.data.episodes import OfflineDataset
from ctp.envs.grid import GridRows
from ctp.envs.registry import TaskInfo, adapted_dataset, dataset_source, minari_layout
from ctp.errors import CTPError

Frame = Literal["d4rl", "minari"]

SCALE = 4.0  # maze_size_scaling in every D4RL antmaze registration
GOAL_RADIUS = 0.5  # success distance (D4RL goal_reaching_env.py)
RESET_QPOS_NOISE = 0.1  # qpos += U(-0.1, 0.1) per entry at reset (D4RL ant.AntEnv.reset_model)
RESET_QVEL_STD = 0.1  # qvel ~ N(0, 0.1^2) per entry at reset
D4RL_TIMESTEP = 0.02  # D4RL ant.xml <option timestep>
D4RL_MOTOR_GEAR = 30.0  # D4RL ctrlrange ±30 reached by NormalizedBoxEnv from actions in [-1, 1]
D4RL_SOLIMP = (0.8, 0.8, 0.01, 0.5, 2.0)  # D4RL ant.xml default geom solimp (+ MuJoCo's defaults)
OBS_DIM = 29  # qpos 15 + qvel 14
ACT_DIM = 8
N_QPOS = 15
N_QVEL = 14

# D4RL maze_env.py *_TEST maps (the evaluation maps of antmaze-*-v2): "#" wall, "." free,
# "r" reset, "g" goal.
U_MAZE = ("#####", "#r..#", "###.#", "#g..#", "#####")
MEDIUM_MAZE = (
    "########",
    "#r.##..#",
    "#..#...#",
    "##...###",
    "#..#...#",
    "#.#..#.#",
    "#...#.g#",
    "########",
)
LARGE_MAZE = (
    "############",
    "#r...#.....#",
    "#.##.#.#.#.#",
    "#......#...#",
    "#.####.###.#",
    "#..#.#.....#",
    "##.#.#.#.###",
    "#..#...#.g.#",
    "############",
)
# maze -> (D4RL map, gymnasium-robotics env id, D4RL max_episode_steps)
MAZES: dict[str, tuple[tuple[str, ...], str, int]] = {
    "umaze": (U_MAZE, "AntMaze_UMaze-v4", 700),
    "medium": (MEDIUM_MAZE, "AntMaze_Medium-v4", 1000),
    "large": (LARGE_MAZE, "AntMaze_Large-v4", 1000),
}


@dataclass(frozen=True)
class AntMazeLayout(GridRows):
    """A D4RL ant maze map.

    rows: one string per row i (top to bottom as D4RL writes it), "#" wall, "." free, "r" the
    reset cell, "g" the goal cell; rows[i][j] is cell (i, j).
    """

    def __post_init__(self) -> None:
        cells = "".join(self.rows)
        if len({len(row) for row in self.rows}) != 1 or set(cells) - set("#.rg"):
            raise CTPError(f"ant maze {self.name!r}: rows must be equal-length strings of '#.rg'")
        if cells.count("r") != 1 or cells.count("g") != 1:
            raise CTPError(f"ant maze {self.name!r}: needs exactly one 'r' and one 'g' cell")

    def _find(self, mark: str) -> tuple[int, int]:
        for i, row in enumerate(self.rows):
            if mark in row:
                return i, row.index(mark)
        raise CTPError(f"ant maze {self.name!r} has no {mark!r} cell")

    @property
    def reset_cell(self) -> tuple[int, int]:
        """(i, j) of the reset cell "r"."""
        return self._find("r")

    @property
    def goal_cell(self) -> tuple[int, int]:
        """(i, j) of the goal cell "g"."""
        return self._find("g")

    def cell_xy(self, cell: tuple[int, int] | np.ndarray) -> np.ndarray:
        """(2,) float64, D4RL-frame xy of a cell's centre: S·(j − j_r, i − i_r)."""
        i, j = cell
        i_r, j_r = self.reset_cell
        return SCALE * np.array([j - j_r, i - i_r], dtype=np.float64)

    def d4rl_offset(self) -> np.ndarray:
        """(2,) float64, D4RL xy minus the xy of the row-reversed gymnasium maze."""
        i_r, j_r = self.reset_cell
        return SCALE * np.array(
            [self.width / 2 - 0.5 - j_r, self.height / 2 - 0.5 - i_r], dtype=np.float64
        )

    def gym_cell(self, cell: tuple[int, int], frame: Frame) -> np.ndarray:
        """(2,) int, the (row, col) of `cell` in the gymnasium map built for `frame`."""
        i, j = cell
        return np.array([self.height - 1 - i if frame == "d4rl" else i, j])

    def gym_maze_map(self, frame: Frame) -> list[list[int]]:
        """The 0/1 map to give gymnasium-robotics: rows reversed for D4RL's frame."""
        rows = self.rows[::-1] if frame == "d4rl" else self.rows
        return [[1 if c == "#" else 0 for c in row] for row in rows]


LAYOUTS = {name: AntMazeLayout(name, spec[0]) for name, spec in MAZES.items()}


def d4rl_xy_from_gym(xy: np.ndarray, layout: AntMazeLayout) -> np.ndarray:
    """xy (..., 2) of the row-reversed gymnasium maze -> D4RL's frame (a translation)."""
    return np.asarray(xy, dtype=np.float64) + layout.d4rl_offset()


def gym_xy_from_d4rl(xy: np.ndarray, layout: AntMazeLayout) -> np.ndarray:
    """D4RL-frame xy (..., 2) -> xy of the row-reversed gymnasium maze."""
    return np.asarray(xy, dtype=np.float64) - layout.d4rl_offset()


def sample_d4rl_goal(layout: AntMazeLayout, rng: np.random.Generator) -> np.ndarray:
    """(2,) float64, D4RL's evaluation goal (`MazeEnv.goal_sampler`) in D4RL's frame.

    goal = centre of "g" + U(0, S/4) + U(0, 0.5)·S/4 per coordinate, clipped below at 0.
    """
    xy = layout.cell_xy(layout.goal_cell)
    xy = xy + rng.uniform(0.0, SCALE * 0.25, size=2) + rng.uniform(0.0, 0.5, size=2) * SCALE * 0.25
    return np.maximum(xy, 0.0)


def flatten_minari_observation(achieved_goal: np.ndarray, observation: np.ndarray) -> np.ndarray:
    """Minari / gymnasium dict parts (..., 2) and (..., 27) -> flat (..., 29) [xy, rest]."""
    return np.concatenate([np.asarray(achieved_goal), np.asarray(observation)], axis=-1)


def adapt_antmaze_dataset(
    dataset: OfflineDataset, maze: str, frame: Frame, minari_id: str
) -> OfflineDataset:
    """A Minari D4RL/antmaze dataset -> the 29-dim layout; other files as they are.

    Minari's Dict observation, read as observations (T, 27) plus extras achieved_goal (T, 2) and
    desired_goal (T, 2), becomes `flatten_minari_observation(achieved_goal, observation)`
    (T, 29), still in gymnasium-robotics' frame, for the Minari tasks (`frame="minari"`). A file
    without a Dict observation (D4RL's, ctp's) is returned unchanged for `check_dims`.
    `minari_id` is the task's Minari dataset id, named in the error for a D4RL-frame task.

    Raises:
        CTPError: Minari data for a D4RL-frame task (a mirrored world with other dynamics: the
            message names the Minari task to train instead), a Minari file of another ant maze,
            or another Dict layout.
    """
    layout = minari_layout(dataset)
    if layout is None:
        return dataset
    source = dataset_source(dataset)
    achieved = dataset.episodes[0].extras.get("achieved_goal")
    if layout != {"observation": OBS_DIM - 2} or achieved is None or achieved.shape[-1] != 2:
        raise CTPError(
            f"dataset {source} has Minari observation keys {sorted(layout)}; antmaze expects "
            f"Minari's layout (observation {OBS_DIM - 2}, achieved_goal 2, desired_goal 2)"
        )
    recorded_maze = MAZE_OF_TASK.get(dataset.env_id or "")
    if recorded_maze is not None and recorded_maze != maze:
        raise CTPError(
            f"dataset {source} is {dataset.env_id} ({recorded_maze} maze), not {maze} maze data"
        )
    if frame == "d4rl":
        hint = dataset.env_id if dataset.env_id in MINARI_IDS.values() else minari_id
        raise CTPError(
            f"dataset {source} is Minari antmaze data (gymnasium-robotics frame and dynamics); "
            f"train the Minari task {hint} instead of a D4RL antmaze id"
        )
    episodes = [
        replace(
            e,
            observations=flatten_minari_observation(
                e.extras["achieved_goal"], e.observations
            ).astype(np.float32),  # (T, 27) -> (T, 29)
        )
        for e in dataset.episodes
    ]
    return adapted_dataset(
        dataset, episodes, f"Minari antmaze ({maze}): [achieved_goal, observation]"
    )


def apply_d4rl_dynamics(model: Any) -> None:
    """Set D4RL's ant timestep, motor gear and contact solimp on a loaded gymnasium ant model."""
    model.opt.timestep = D4RL_TIMESTEP
    model.actuator_gear[:, 0] = D4RL_MOTOR_GEAR
    model.geom_solimp[:] = D4RL_SOLIMP


class D4RLAntMaze(gymnasium.Wrapper):
    """AntMaze with a flat Box(29) observation, D4RL's goal sampling, reward and termination.

    Observation [x, y, qpos[2:15], qvel[0:14]] with (x, y) in D4RL's frame (`frame="d4rl"`) or in
    gymnasium's (`frame="minari"`); reward 1.0 and termination when ‖xy − goal‖ ≤ 0.5.
    `info["goal"]` is the goal in the observation's frame, `info["success"]` the reward as bool.
    """

    def __init__(self, env: gymnasium.Env, layout: AntMazeLayout, frame: Frame) -> None:
        super().__init__(env)
        self.layout = layout
        self.frame = frame
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(OBS_DIM,), dtype=np.float64)
        self._offset = layout.d4rl_offset() if frame == "d4rl" else np.zeros(2)
        self._goal = np.zeros(2)

    @property
    def goal(self) -> np.ndarray:
        """(2,) float64, this episode's goal in the observation's frame."""
        return self._goal.copy()

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        """(qpos (15,), qvel (14,)) of the ant, with qpos[:2] in the observation's frame."""
        obs = self._observation()
        return obs[:N_QPOS], obs[N_QPOS:]

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        cells = {
            "goal_cell": self.layout.gym_cell(self.layout.goal_cell, self.frame),
            "reset_cell": self.layout.gym_cell(self.layout.reset_cell, self.frame),
        }
        self.env.reset(seed=seed, options={**cells, **(options or {})})
        inner = self.env.unwrapped
        if self.frame == "d4rl":
            rng = inner.np_random
            self._goal = sample_d4rl_goal(self.layout, rng)
            inner.goal = self._goal - self._offset
            inner.update_target_site_pos()
            ant = inner.ant_env
            qpos = ant.init_qpos.copy()
            qpos[:2] = -self._offset  # D4RL's origin
            qpos[:N_QPOS] += rng.uniform(-RESET_QPOS_NOISE, RESET_QPOS_NOISE, size=N_QPOS)
            qvel = rng.normal(0.0, RESET_QVEL_STD, size=N_QVEL)
            ant.set_state(qpos, qvel)
        else:
            self._goal = np.asarray(inner.goal, dtype=np.float64).copy()
        obs = self._observation()
        return obs, {"goal": self.goal, "success": self._success(obs)}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        _, _, _, truncated, info = self.env.step(action)
        obs = self._observation()
        success = self._success(obs)
        info = {**info, "goal": self.goal, "success": success}
        return obs, float(success), success, truncated, info

    def _observation(self) -> np.ndarray:
        data = self.env.unwrapped.ant_env.data
        obs = np.concatenate([data.qpos[:N_QPOS], data.qvel[:N_QVEL]])  # (29,)
        obs[:2] += self._offset
        return obs

    def _success(self, obs: np.ndarray) -> bool:
        return bool(np.hypot(*(obs[:2] - self._goal)) <= GOAL_RADIUS)


def make_antmaze_env(
    maze: str,
    *,
    frame: Frame = "d4rl",
    max_episode_steps: int | None = None,
    native: bool = False,
    **kwargs: Any,
) -> gymnasium.Env:
    """An AntMaze env in D4RL's observation layout (Box(29) float64).

    Args:
        maze: "umaze", "medium" or "large".
        frame: "d4rl" (D4RL's coordinates and dynamics, for D4RL's HDF5 files) or "minari"
            (gymnasium-robotics' coordinates and dynamics, for Minari's D4RL/antmaze datasets).
        max_episode_steps: time limit; D4RL's (700 umaze, 1000 otherwise) when None.
        native: return gymnasium-robotics' dict-observation env (what Minari records) without
            the `D4RLAntMaze` wrapper.
        **kwargs: passed to `gymnasium.make` (e.g. render_mode).
    """
    if maze not in MAZES:
        raise CTPError(f"unknown ant maze {maze!r}; known mazes: {', '.join(MAZES)}")
    layout = LAYOUTS[maze]
    _, gym_id, default_steps = MAZES[maze]
    with contextlib.redirect_stderr(io.StringIO()):
        import gymnasium_robotics  # prints a notice about Adroit rewards on first import
    gymnasium.register_envs(gymnasium_robotics)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # "AntMaze v4 is out of date"
        env = gymnasium.make(
            gym_id,
            maze_map=layout.gym_maze_map(frame),
            continuing_task=True,
            reset_target=False,
            max_episode_steps=max_episode_steps or default_steps,
            **kwargs,
        )
    inner = env.unwrapped
    # The maze's generated MJCF file is left in the temp dir; the model is already loaded.
    with contextlib.suppress(OSError):
        os.unlink(inner.tmp_xml_file_path)
    if frame == "d4rl":
        apply_d4rl_dynamics(inner.ant_env.model)
    return env if native else D4RLAntMaze(env, layout, frame)


_PAPER = "CTP paper appendix (hyper-parameters)"
_D4RL_INFOS = "D4RL d4rl/infos.py REF_MIN_SCORE / REF_MAX_SCORE (antmaze-*-v2: 0 / 1)"
_DEPTH = {"umaze": 8, "medium": 8, "large": 12}


def _names(maze: str, dataset: str) -> tuple[str, str]:
    """(D4RL id, Minari id) of one ant maze dataset."""
    suffix = f"-{dataset}" if dataset else ""
    return f"antmaze-{maze}{suffix}-v2", f"D4RL/antmaze/{maze}{suffix}-v1"


def _task(maze: str, dataset: str, frame: Frame) -> TaskInfo:
    d4rl_name, minari_name = _names(maze, dataset)
    name = d4rl_name if frame == "d4rl" else minari_name
    depth_note = {
        "umaze": "not in the paper (no umaze results); medium's 8 used",
        "medium": "Transformer depth 8 in AntMaze-Medium tasks",
        "large": "Transformer depth 12 in AntMaze-Large tasks",
    }[maze]
    return TaskInfo(
        name=name,
        domain="antmaze",
        obs_dim=OBS_DIM,
        act_dim=ACT_DIM,
        max_episode_steps=MAZES[maze][2],
        ref_min_score=0.0,
        ref_max_score=1.0,
        make_env=partial(make_antmaze_env, maze, frame=frame),
        horizon=40,
        stride=25,
        depth=_DEPTH[maze],
        inference_steps=2,
        gamma=0.99,
        score_mode="success",
        aliases=(),
        adapt_dataset=partial(adapt_antmaze_dataset, maze=maze, frame=frame, minari_id=minari_name),
        sources={
            "obs_dim": "D4RL ant.AntEnv._get_obs (expose_all_qpos): qpos[:15] + qvel[:14]",
            "act_dim": "D4RL ant.xml: 8 motors",
            "max_episode_steps": "D4RL d4rl/locomotion/__init__.py (umaze 700, medium/large 1000)",
            "ref_min_score": _D4RL_INFOS,
            "ref_max_score": _D4RL_INFOS,
            "horizon": _PAPER + ": H = 40 in AntMaze tasks",
            "stride": _PAPER + ": M = 25 in AntMaze tasks",
            "depth": _PAPER + ": " + depth_note,
            "inference_steps": _PAPER + ": N = 2 for CTP inference",
            "gamma": "not stated in the paper; 0.99 so the critic prefers reaching the goal sooner",
            "score_mode": "D4RL: reward 1 within 0.5 of the goal, then termination; return 0/1",
            "goal": "D4RL maze_env.py *_TEST maps and MazeEnv.goal_sampler (v2_resets: per reset)",
            "frame": (
                "D4RL maze_env.py frame, dynamics of D4RL ant.xml"
                if frame == "d4rl"
                else "Minari D4RL/antmaze: gymnasium-robotics frame and AntMaze-v4 dynamics "
                "(minari-dataset-generation-scripts create_antmaze_dataset.py)"
            ),
        },
    )


_DATASETS = {"umaze": ("", "diverse"), "medium": ("play", "diverse"), "large": ("play", "diverse")}

TASKS: tuple[TaskInfo, ...] = tuple(
    _task(maze, dataset, frame)
    for frame in ("d4rl", "minari")
    for maze, datasets in _DATASETS.items()
    for dataset in datasets
)
# D4RL antmaze id -> the Minari dataset id of the same maze and data kind (a separate task here).
MINARI_IDS: dict[str, str] = dict(
    _names(maze, dataset) for maze, datasets in _DATASETS.items() for dataset in datasets
)
# Every antmaze task id (D4RL and Minari) -> its maze.
MAZE_OF_TASK: dict[str, str] = {
    name: maze
    for maze, datasets in _DATASETS.items()
    for dataset in datasets
    for name in _names(maze, dataset)
}
