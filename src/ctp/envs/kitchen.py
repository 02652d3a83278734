"""FrankaKitchen (D4RL kitchen-*-v0) on gymnasium-robotics' FrankaKitchen-v1, with D4RL's 60-dim obs.

D4RL's observation (`kitchen_multitask_v0.KitchenV0._get_obs`) is

    [robot qpos (9), object qpos (21), goal (30)]                                  (60,)

where the goal is `KitchenBase._get_task_goal()`: zeros except, for each of the task's four
subtasks, the target joint values `OBS_ELEMENT_GOALS[task]` at `OBS_ELEMENT_INDICES[task]`
(indices into the 30 joint positions, robot first). The goal is a constant per task, and the
D4RL generation script (`scripts/generation/generate_kitchen_datasets.py`) writes that same
constant into every dataset row.

gymnasium-robotics' `observation` (59,) is

    [robot qpos (9), robot qvel (9), object qpos (21), object qvel (20)]

(the kettle's free joint has 7 positions and 6 velocities), so D4RL's first 30 entries are
`observation[0:9]` and `observation[18:39]` and the goal is rebuilt from the task list: the
rebuild is exact, velocities are dropped. What is only approximated:

* Observation noise. D4RL adds uniform noise of `robot_noise_ratio` = 0.1 times each joint's
  `pos_noise_amp` to robot *and* object positions; gymnasium-robotics defaults to 0.01 (robot)
  and 0.0005 (objects) and indexes the object amplitudes one entry off. `make_kitchen_env` sets
  both ratios to D4RL's 0.1, which matches D4RL's noise scale but not each joint's amplitude.
* Subtask completion. D4RL tests the noisy object positions against the goal (distance < 0.3);
  gymnasium-robotics tests the noise-free positions.
* The simulator: MuJoCo 3.x here, MuJoCo 2.x for D4RL's data.

Reward, as in D4RL: the number of the task's subtasks first completed at this step (each counts
once; a completed subtask is removed), so an episode's return is at most 4. The episode
terminates when all four are done and is truncated at 280 steps.

Minari's D4RL/kitchen datasets store the nested Dict observation; the reader concatenates all
its leaves (83 for four subtasks) and `adapt_kitchen_dataset` keeps `observation` and rebuilds
D4RL's 60 entries from it.
"""

from __future__ import annotations

import contextlib
import io
import warnings
from collections.abc import Sequence
from dataclasses import replace
from functools import partial
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from ctp.data.episodes import OfflineDataset
from ctp.envs.registry import TaskInfo, adapted_dataset, dataset_source, minari_layout
from ctp.errors import CTPError

MAX_EPISODE_STEPS = 280  # D4RL d4rl/kitchen/__init__.py, FrankaKitchen-v1 default
NOISE_RATIO = 0.1  # D4RL KitchenV0.robot_noise_ratio, applied to robot and objects
N_ROBOT = 9  # robot joints (7 arm + 2 fingers)
N_OBJECT = 21  # object joint positions
OBS_DIM = 2 * (N_ROBOT + N_OBJECT)  # 60 = qpos (30) + goal (30)
GYM_OBS_DIM = 59  # gymnasium-robotics `observation`

# D4RL kitchen_envs.py: indices into the 30 joint positions and the subtask targets there.
OBS_ELEMENT_INDICES: dict[str, tuple[int, ...]] = {
    "bottom burner": (11, 12),
    "top burner": (15, 16),
    "light switch": (17, 18),
    "slide cabinet": (19,),
    "hinge cabinet": (20, 21),
    "microwave": (22,),
    "kettle": (23, 24, 25, 26, 27, 28, 29),
}
OBS_ELEMENT_GOALS: dict[str, tuple[float, ...]] = {
    "bottom burner": (-0.88, -0.01),
    "top burner": (-0.92, -0.01),
    "light switch": (-0.69, -0.05),
    "slide cabinet": (0.37,),
    "hinge cabinet": (0.0, 1.45),
    "microwave": (-0.75,),
    "kettle": (-0.23, 0.75, 1.62, 0.99, 0.0, 0.0, -0.06),
}
# D4RL kitchen_envs.py task classes; complete and partial share KitchenMicrowaveKettleLightSliderV0.
PARTIAL_TASKS = ("microwave", "kettle", "light switch", "slide cabinet")
MIXED_TASKS = ("microwave", "kettle", "bottom burner", "light switch")
TASK_SETS = {"complete": PARTIAL_TASKS, "partial": PARTIAL_TASKS, "mixed": MIXED_TASKS}


def kitchen_goal(tasks: Sequence[str]) -> np.ndarray:
    """(30,) float64, D4RL's goal vector: subtask targets at their joint indices, zeros elsewhere."""
    goal = np.zeros(N_ROBOT + N_OBJECT)
    for task in tasks:
        goal[list(OBS_ELEMENT_INDICES[task])] = OBS_ELEMENT_GOALS[task]
    return goal


def d4rl_kitchen_observation(observation: np.ndarray, tasks: Sequence[str]) -> np.ndarray:
    """gymnasium-robotics observations (..., 59) -> D4RL observations (..., 60).

    Keeps robot qpos (0:9) and object qpos (18:39), drops the velocities, and appends the task's
    constant goal (30). Works on one observation or a (T, 59) batch (e.g. a Minari dataset's
    `observations/observation`).
    """
    observation = np.asarray(observation)
    goal = np.broadcast_to(kitchen_goal(tasks), (*observation.shape[:-1], N_ROBOT + N_OBJECT))
    robot_qpos = observation[..., :N_ROBOT]
    object_qpos = observation[..., 2 * N_ROBOT : 2 * N_ROBOT + N_OBJECT]
    return np.concatenate([robot_qpos, object_qpos, goal], axis=-1)  # (..., 60)


def adapt_kitchen_dataset(dataset: OfflineDataset, tasks: Sequence[str]) -> OfflineDataset:
    """A Minari D4RL/kitchen dataset -> D4RL's 60-dim layout; other files as they are.

    The Minari reader concatenates the Dict observation's leaves in sorted key order
    (`achieved_goal/*`, `desired_goal/*`, `observation`: (T, 83) for four subtasks); this slices
    out `observation` (T, 59) and maps it with `d4rl_kitchen_observation(., tasks)` (T, 60). A
    file without a Dict observation (D4RL's, ctp's) is returned unchanged for `check_dims`.

    Raises:
        CTPError: a Dict layout without a 59-wide `observation`, or a file whose subtasks (its
            `desired_goal/<subtask>` keys) are not `tasks`.
    """
    layout = minari_layout(dataset)
    if layout is None:
        return dataset
    source = dataset_source(dataset)
    if layout.get("observation") != GYM_OBS_DIM:
        raise CTPError(
            f"dataset {source} has Minari observation keys {sorted(layout)}; kitchen expects "
            f"FrankaKitchen-v1's, with an 'observation' of width {GYM_OBS_DIM}"
        )
    recorded = sorted(key.split("/", 1)[1] for key in layout if key.startswith("desired_goal/"))
    if recorded and recorded != sorted(tasks):
        raise CTPError(
            f"dataset {source} has subtasks {', '.join(recorded)}; this task's are "
            f"{', '.join(sorted(tasks))}"
        )
    start = 0
    for key, width in layout.items():
        if key == "observation":
            break
        start += width
    episodes = [
        replace(
            e,
            observations=d4rl_kitchen_observation(
                e.observations[:, start : start + GYM_OBS_DIM], tasks
            ).astype(np.float32),  # (T, 83) -> (T, 59) -> (T, 60)
        )
        for e in dataset.episodes
    ]
    return adapted_dataset(dataset, episodes, "Minari kitchen: observation -> D4RL's 60 entries")


class D4RLKitchenObservation(gymnasium.ObservationWrapper):
    """FrankaKitchen-v1's dict observation -> D4RL's flat Box(60) float64 observation."""

    def __init__(self, env: gymnasium.Env, tasks: Sequence[str]) -> None:
        super().__init__(env)
        self.tasks = tuple(tasks)
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(OBS_DIM,), dtype=np.float64)

    def observation(self, observation: dict[str, Any]) -> np.ndarray:
        return d4rl_kitchen_observation(observation["observation"], self.tasks)


def make_kitchen_env(
    tasks: Sequence[str],
    *,
    max_episode_steps: int = MAX_EPISODE_STEPS,
    robot_noise_ratio: float = NOISE_RATIO,
    object_noise_ratio: float = NOISE_RATIO,
    native: bool = False,
    **kwargs: Any,
) -> gymnasium.Env:
    """FrankaKitchen-v1 with the given subtasks, observations in D4RL's 60-dim layout.

    Args:
        tasks: the four subtasks (`TASK_SETS[...]`).
        max_episode_steps: time limit (D4RL: 280).
        robot_noise_ratio, object_noise_ratio: observation noise scales (D4RL: 0.1 for both).
        native: return the dict-observation env itself (what Minari records) instead.
        **kwargs: passed to `gymnasium.make` (e.g. render_mode).
    """
    with contextlib.redirect_stderr(io.StringIO()):
        import gymnasium_robotics  # prints a notice about Adroit rewards on first import
    gymnasium.register_envs(gymnasium_robotics)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        env = gymnasium.make(
            "FrankaKitchen-v1",
            tasks_to_complete=list(tasks),
            max_episode_steps=max_episode_steps,
            robot_noise_ratio=robot_noise_ratio,
            object_noise_ratio=object_noise_ratio,
            # The checker warns that FrankaKitchen reuses its desired_goal arrays between steps.
            disable_env_checker=True,
            **kwargs,
        )
    return env if native else D4RLKitchenObservation(env, tasks)


_PAPER = "CTP paper appendix (hyper-parameters)"
_D4RL_INFOS = "D4RL d4rl/infos.py REF_MIN_SCORE / REF_MAX_SCORE"


def _task(dataset: str) -> TaskInfo:
    tasks = TASK_SETS[dataset]
    return TaskInfo(
        name=f"kitchen-{dataset}-v0",
        domain="kitchen",
        obs_dim=OBS_DIM,
        act_dim=9,
        max_episode_steps=MAX_EPISODE_STEPS,
        ref_min_score=0.0,
        ref_max_score=4.0,
        make_env=partial(make_kitchen_env, tasks),
        horizon=32,
        stride=4,
        depth=2,
        inference_steps=2,
        gamma=0.997,
        score_mode="kitchen",
        aliases=(f"D4RL/kitchen/{dataset}-v2",),
        adapt_dataset=partial(adapt_kitchen_dataset, tasks=tasks),
        sources={
            "obs_dim": "D4RL kitchen_multitask_v0._get_obs: qpos 9 + object qpos 21 + goal 30",
            "act_dim": "FrankaKitchen-v1 action space (9 joint velocities in [-1, 1])",
            "max_episode_steps": "D4RL d4rl/kitchen/__init__.py (max_episode_steps=280)",
            "ref_min_score": _D4RL_INFOS,
            "ref_max_score": _D4RL_INFOS,
            "horizon": _PAPER + ": H = 32 in Kitchen tasks",
            "stride": _PAPER + ": M = 4 in Kitchen tasks",
            "depth": _PAPER + ": Transformer depth 2 in Kitchen tasks",
            "inference_steps": _PAPER + ": N = 2 for CTP inference",
            "gamma": "not stated in the paper; 0.997 as in DiffusionVeteran kitchen",
            "score_mode": "D4RL: +1 per completed subtask, return clipped to [0, 4] (DV, Diffuser)",
            "tasks": f"D4RL kitchen_envs.py: {', '.join(tasks)}",
            "aliases": (
                "Minari D4RL/kitchen: D4RL's demonstrations replayed in FrankaKitchen-v1; map "
                "their observations with d4rl_kitchen_observation"
            ),
        },
    )


TASKS: tuple[TaskInfo, ...] = tuple(_task(dataset) for dataset in ("mixed", "partial", "complete"))
