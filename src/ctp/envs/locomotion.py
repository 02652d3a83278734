"""Gym-MuJoCo locomotion (D4RL hopper/halfcheetah/walker2d-*-v2) on gymnasium's v5 environments.

D4RL's v2 datasets were recorded in gym's Hopper-v3, HalfCheetah-v3 and Walker2d-v3 (mujoco-py,
MuJoCo 2.x). Gymnasium's v5 environments keep the same observation layout, qpos[1:] (the x
position left out) followed by qvel, of width 11 / 17 / 17, and the same actions (3 / 6 / 6 in
[-1, 1]). Two v5 changes are undone here so that returns follow the v3 rules:

* Walker2d-v5 gives both feet friction 1.9; v3 had 0.9 on the right foot ("foot_geom") and 1.9 on
  the left. The v3 model ships with gymnasium as `walker2d.xml` and is loaded instead.
* v5 pays the survive bonus only while healthy; v3 also paid it on the step that ends the episode
  (`float(is_healthy or terminate_when_unhealthy) * healthy_reward`). `V3SurviveBonus` adds it back
  on that step, so a terminated episode's return matches v3.

What remains different is the simulator (MuJoCo 3.x instead of 2.x), so returns, and the D4RL
normalized scores computed from them, are comparable to published numbers only approximately.
"""

from __future__ import annotations

from functools import partial
from typing import Any

import gymnasium

from ctp.envs.registry import TaskInfo

MAX_EPISODE_STEPS = 1000  # D4RL gym-mujoco v2 registrations (d4rl/gym_mujoco/__init__.py)
HEALTHY_REWARD = 1.0  # v3 survive bonus per step, hopper and walker2d

# robot -> (gymnasium id, obs_dim, act_dim, REF_MIN_SCORE, REF_MAX_SCORE, v3 model file or None)
ROBOTS: dict[str, tuple[str, int, int, float, float, str | None]] = {
    "hopper": ("Hopper-v5", 11, 3, -20.272305, 3234.3, None),
    "halfcheetah": ("HalfCheetah-v5", 17, 6, -280.178953, 12135.0, None),
    "walker2d": ("Walker2d-v5", 17, 6, 1.629008, 4592.3, "walker2d.xml"),
}
DATASETS = ("medium", "medium-replay", "medium-expert")
# D4RL dataset -> Minari dataset of the same kind (Minari has no medium-expert mixture).
MINARI_DATASETS = {"medium": "medium-v0", "medium-replay": "medium-replay-v0"}


class V3SurviveBonus(gymnasium.Wrapper):
    """Add the survive bonus on the terminating step, as gym's v3 Hopper/Walker2d did.

    v5 terminates only when the robot is unhealthy, and pays `healthy_reward` only while healthy,
    so the terminating step is the one step whose reward lacks the bonus.
    """

    def __init__(self, env: gymnasium.Env, healthy_reward: float = HEALTHY_REWARD) -> None:
        super().__init__(env)
        self.healthy_reward = healthy_reward

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        if terminated:
            reward = float(reward) + self.healthy_reward
        return obs, reward, terminated, truncated, info


def make_locomotion_env(
    robot: str,
    *,
    max_episode_steps: int = MAX_EPISODE_STEPS,
    v3_rules: bool = True,
    **kwargs: Any,
) -> gymnasium.Env:
    """A gymnasium v5 locomotion env with D4RL's observation layout (Box(obs_dim) float64).

    Args:
        robot: "hopper", "halfcheetah" or "walker2d".
        max_episode_steps: time limit (D4RL: 1000).
        v3_rules: load the v3 Walker2d model and pay the v3 survive bonus on the terminating step
            (see the module docstring); False gives plain v5.
        **kwargs: passed to `gymnasium.make` (e.g. render_mode).
    """
    gym_id, _, _, _, _, v3_model = ROBOTS[robot]
    if v3_rules and v3_model is not None:
        kwargs.setdefault("xml_file", v3_model)
    env = gymnasium.make(gym_id, max_episode_steps=max_episode_steps, **kwargs)
    if v3_rules and robot != "halfcheetah":
        env = V3SurviveBonus(env)
    return env


_PAPER = "CTP paper appendix (hyper-parameters)"
_D4RL_INFOS = "D4RL d4rl/infos.py REF_MIN_SCORE / REF_MAX_SCORE"


def _task(robot: str, dataset: str) -> TaskInfo:
    gym_id, obs_dim, act_dim, ref_min, ref_max, _ = ROBOTS[robot]
    minari = MINARI_DATASETS.get(dataset)
    aliases = (f"mujoco/{robot}/{minari}",) if minari else ()
    return TaskInfo(
        name=f"{robot}-{dataset}-v2",
        domain="locomotion",
        obs_dim=obs_dim,
        act_dim=act_dim,
        max_episode_steps=MAX_EPISODE_STEPS,
        ref_min_score=ref_min,
        ref_max_score=ref_max,
        make_env=partial(make_locomotion_env, robot),
        horizon=4,
        stride=1,
        depth=2,
        inference_steps=2,
        gamma=0.997,
        score_mode="sum",
        aliases=aliases,
        sources={
            "obs_dim": f"gymnasium {gym_id} observation space (same layout as D4RL v2 / gym v3)",
            "act_dim": f"gymnasium {gym_id} action space",
            "max_episode_steps": "D4RL d4rl/gym_mujoco/__init__.py (max_episode_steps=1000)",
            "ref_min_score": _D4RL_INFOS,
            "ref_max_score": _D4RL_INFOS,
            "horizon": _PAPER + ": H = 4 in all MuJoCo tasks",
            "stride": _PAPER + ": M = 1 in all MuJoCo tasks",
            "depth": _PAPER + ": Transformer depth 2 in all MuJoCo tasks",
            "inference_steps": _PAPER + ": N = 2 for CTP inference",
            "gamma": "not stated in the paper; 0.997 as in Diffuser and DiffusionVeteran locomotion",
            "score_mode": "D4RL: sum of rewards until termination or the time limit",
            "aliases": (
                f"Minari mujoco/{robot}/{minari} (regenerated on {gym_id}, not D4RL's data)"
                if minari
                else "none: Minari has no medium-expert dataset"
            ),
        },
    )


TASKS: tuple[TaskInfo, ...] = tuple(
    _task(robot, dataset) for robot in ROBOTS for dataset in DATASETS
)
