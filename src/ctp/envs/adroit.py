"""Adroit hand (D4RL door/hammer/pen/relocate-*-v1) on gymnasium-robotics' AdroitHand*-v1.

gymnasium-robotics' AdroitHand{Door,Hammer,Pen,Relocate}-v1 are ports of D4RL's DAPG envs
(d4rl/hand_manipulation_suite/*_v0.py) with the same flat observations (39 / 46 / 45 / 39), the
same actions (28 / 26 / 24 / 30 in [-1, 1], scaled to the actuator ranges) and the same dense
rewards (the non-"Sparse" ids). Differences handled here:

* Time limits: D4RL registers door, hammer and relocate with 200 steps but pen with 100;
  gymnasium-robotics gives every env 200. D4RL's are used.
* D4RL's pen terminates when the pen drops (object z < 0.075, `PenEnvV0.step`);
  gymnasium-robotics never terminates. `PenDropTermination` restores D4RL's rule, reading the
  object's z from the observation (entry 26: qpos[:-6] (24) comes first, then the object xyz).

The simulator is MuJoCo 3.x instead of D4RL's 2.x, so returns (and D4RL normalized scores) are
comparable to published numbers only approximately. gymnasium-robotics 1.4.2 warns that its
*Dense* Adroit rewards changed in 1.2.1; that notice is about the Dense ids, which are not used.
"""

from __future__ import annotations

import contextlib
import io
from functools import partial
from typing import Any

import gymnasium
import numpy as np

from ctp.envs.registry import TaskInfo

PEN_OBJECT_Z = 26  # index of the pen's z in the pen observation
PEN_DROP_HEIGHT = 0.075  # D4RL pen_v0.py: done when the object's z falls below this

# task -> (gymnasium id, obs_dim, act_dim, D4RL max_episode_steps, REF_MIN_SCORE, REF_MAX_SCORE)
HANDS: dict[str, tuple[str, int, int, int, float, float]] = {
    "door": ("AdroitHandDoor-v1", 39, 28, 200, -56.512833, 2880.5693087298737),
    "hammer": ("AdroitHandHammer-v1", 46, 26, 200, -274.856578, 12794.134825156867),
    "pen": ("AdroitHandPen-v1", 45, 24, 100, 96.262799, 3076.8331017826877),
    "relocate": ("AdroitHandRelocate-v1", 39, 30, 200, -6.425911, 4233.877797728884),
}
DATASETS = ("expert", "human", "cloned")


class PenDropTermination(gymnasium.Wrapper):
    """Terminate the pen episode when the pen falls below z = 0.075, as D4RL's pen did."""

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        dropped = bool(obs[PEN_OBJECT_Z] < PEN_DROP_HEIGHT)
        return obs, reward, terminated or dropped, truncated, info


def make_adroit_env(
    hand: str,
    *,
    max_episode_steps: int | None = None,
    d4rl_termination: bool = True,
    **kwargs: Any,
) -> gymnasium.Env:
    """An AdroitHand*-v1 env with D4RL's observation layout (flat Box float64) and time limit.

    Args:
        hand: "door", "hammer", "pen" or "relocate".
        max_episode_steps: time limit; D4RL's (pen 100, others 200) when None.
        d4rl_termination: end pen episodes when the pen drops (D4RL's rule).
        **kwargs: passed to `gymnasium.make` (e.g. render_mode).
    """
    gym_id, _, _, d4rl_steps, _, _ = HANDS[hand]
    with contextlib.redirect_stderr(io.StringIO()):
        import gymnasium_robotics  # prints the Dense-reward notice on first import
    gymnasium.register_envs(gymnasium_robotics)
    env = gymnasium.make(gym_id, max_episode_steps=max_episode_steps or d4rl_steps, **kwargs)
    if hand == "pen" and d4rl_termination:
        env = PenDropTermination(env)
    return env


_PAPER = "CTP paper appendix (hyper-parameters)"
_REF = (
    "D4RL d4rl/infos.py and hand_manipulation_suite/__init__.py (*_RANDOM_SCORE / "
    "*_EXPERT_SCORE, the same for human/cloned/expert)"
)


def _task(hand: str, dataset: str) -> TaskInfo:
    gym_id, obs_dim, act_dim, max_steps, ref_min, ref_max = HANDS[hand]
    return TaskInfo(
        name=f"{hand}-{dataset}-v1",
        domain="adroit",
        obs_dim=obs_dim,
        act_dim=act_dim,
        max_episode_steps=max_steps,
        ref_min_score=ref_min,
        ref_max_score=ref_max,
        make_env=partial(make_adroit_env, hand),
        horizon=32,
        stride=2,
        depth=2,
        inference_steps=2,
        gamma=0.99,
        score_mode="sum",
        aliases=(f"D4RL/{hand}/{dataset}-v2",),
        sources={
            "obs_dim": f"gymnasium-robotics {gym_id} observation space (D4RL DAPG layout)",
            "act_dim": f"gymnasium-robotics {gym_id} action space",
            "max_episode_steps": (
                "D4RL d4rl/hand_manipulation_suite/__init__.py (door/hammer/relocate 200, pen 100)"
            ),
            "ref_min_score": _REF,
            "ref_max_score": _REF,
            "horizon": _PAPER + ": H = 32 in Adroit tasks",
            "stride": _PAPER + ": M = 2 in Adroit tasks",
            "depth": _PAPER + ": Transformer depth 2 in Adroit tasks",
            "inference_steps": _PAPER + ": N = 2 for CTP inference",
            "gamma": "not stated in the paper; 0.99 chosen for the critic's Monte-Carlo return",
            "score_mode": "D4RL: sum of dense rewards over the episode",
            "aliases": f"Minari D4RL/{hand}/{dataset}-v2 (recorded in {gym_id})",
        },
    )


TASKS: tuple[TaskInfo, ...] = tuple(_task(hand, dataset) for hand in HANDS for dataset in DATASETS)
