"""Adroit tasks: table entries, env dimensions, D4RL time limits and pen-drop termination."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from ctp.envs import adroit
from ctp.envs.registry import get_task

DIMS = {"door": (39, 28), "hammer": (46, 26), "pen": (45, 24), "relocate": (39, 30)}


@pytest.mark.parametrize("hand", list(DIMS))
def test_env_builds_with_d4rl_dims_and_time_limit(hand: str) -> None:
    task = get_task(f"{hand}-expert-v1")
    assert (task.obs_dim, task.act_dim) == DIMS[hand]
    assert task.max_episode_steps == (100 if hand == "pen" else 200)
    env = task.make_env()
    assert env.spec.max_episode_steps == task.max_episode_steps
    obs, _ = env.reset(seed=0)
    assert env.observation_space.shape == (task.obs_dim,) and obs.shape == (task.obs_dim,)
    assert env.action_space.shape == (task.act_dim,)
    env.action_space.seed(0)
    for _ in range(3):
        obs, reward, _, _, _ = env.step(env.action_space.sample())
    assert np.isfinite(obs).all() and np.isfinite(reward)
    env.close()


def test_table_entries_and_aliases() -> None:
    for hand in DIMS:
        for dataset in ("expert", "human", "cloned"):
            task = get_task(f"{hand}-{dataset}-v1")
            assert get_task(f"D4RL/{hand}/{dataset}-v2") is task
            assert (task.horizon, task.stride, task.depth, task.inference_steps) == (32, 2, 2, 2)
            assert task.score_mode == "sum"
    pen = get_task("pen-expert-v1")
    assert (pen.ref_min_score, pen.ref_max_score) == (96.262799, 3076.8331017826877)
    assert pen.normalized_score(3076.8331017826877) == pytest.approx(100.0)
    door = get_task("door-human-v1")
    assert (door.ref_min_score, door.ref_max_score) == (-56.512833, 2880.5693087298737)


def test_pen_terminates_when_dropped_as_in_d4rl() -> None:
    for d4rl_rule in (True, False):
        env = adroit.make_adroit_env("pen", d4rl_termination=d4rl_rule)
        env.reset(seed=0)
        inner = env.unwrapped
        inner.data.qpos[-6] = 0.2  # OBJTx slides the pen along -z: from z 0.25 to 0.05
        mujoco.mj_forward(inner.model, inner.data)
        obs, reward, terminated, _, _ = env.step(np.zeros(24))
        assert obs[adroit.PEN_OBJECT_Z] < adroit.PEN_DROP_HEIGHT
        assert reward < -4.0  # the dense reward's drop penalty (-5)
        assert terminated is d4rl_rule
        env.close()
    env = adroit.make_adroit_env("pen")
    obs, _ = env.reset(seed=0)
    _, _, terminated, _, _ = env.step(np.zeros(24))
    assert not terminated  # pen in hand: no termination
