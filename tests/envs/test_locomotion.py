"""Locomotion tasks: table entries, D4RL-layout envs, v3 reward and model rules."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from ctp.envs import locomotion
from ctp.envs.registry import get_task


def test_table_has_every_robot_and_dataset_with_d4rl_constants() -> None:
    refs = {"hopper": (-20.272305, 3234.3), "halfcheetah": (-280.178953, 12135.0)}
    refs["walker2d"] = (1.629008, 4592.3)
    dims = {"hopper": (11, 3), "halfcheetah": (17, 6), "walker2d": (17, 6)}
    for robot in refs:
        for dataset in ("medium", "medium-replay", "medium-expert"):
            task = get_task(f"{robot}-{dataset}-v2")
            assert task.domain == "locomotion"
            assert (task.obs_dim, task.act_dim) == dims[robot]
            assert (task.ref_min_score, task.ref_max_score) == refs[robot]
            assert task.max_episode_steps == 1000
            assert (task.horizon, task.stride, task.depth, task.inference_steps) == (4, 1, 2, 2)
            assert task.score_mode == "sum"
            assert {"horizon", "ref_min_score", "max_episode_steps"} <= set(task.sources)


def test_minari_aliases_map_only_matching_datasets() -> None:
    assert get_task("mujoco/hopper/medium-v0").name == "hopper-medium-v2"
    assert get_task("mujoco/walker2d/medium-replay-v0").name == "walker2d-medium-replay-v2"
    assert get_task("halfcheetah-medium-expert-v2").aliases == ()


def test_normalized_score_is_d4rl_formula() -> None:
    task = get_task("hopper-medium-v2")
    assert task.normalized_score(-20.272305) == pytest.approx(0.0)
    assert task.normalized_score(3234.3) == pytest.approx(100.0)
    assert task.normalized_score((3234.3 - 20.272305) / 2) == pytest.approx(50.0)


@pytest.mark.parametrize("robot", list(locomotion.ROBOTS))
def test_env_builds_in_d4rl_layout_and_steps(robot: str) -> None:
    task = get_task(f"{robot}-medium-v2")
    env = task.make_env()
    obs, _ = env.reset(seed=0)
    assert env.observation_space.shape == (task.obs_dim,)
    assert env.action_space.shape == (task.act_dim,)
    assert obs.shape == (task.obs_dim,)
    assert env.spec.max_episode_steps == 1000
    env.action_space.seed(0)
    for _ in range(5):
        obs, reward, _, _, _ = env.step(env.action_space.sample())
    assert obs.shape == (task.obs_dim,) and np.isfinite(reward)
    env.close()


def test_walker2d_uses_the_v3_feet_frictions() -> None:
    model = locomotion.make_locomotion_env("walker2d").unwrapped.model
    friction = {
        name: model.geom_friction[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name), 0]
        for name in ("foot_geom", "foot_left_geom")
    }
    assert friction == {"foot_geom": pytest.approx(0.9), "foot_left_geom": pytest.approx(1.9)}
    plain = locomotion.make_locomotion_env("walker2d", v3_rules=False).unwrapped.model
    foot = mujoco.mj_name2id(plain, mujoco.mjtObj.mjOBJ_GEOM, "foot_geom")
    assert plain.geom_friction[foot, 0] == pytest.approx(1.9)


def test_v3_survive_bonus_is_paid_on_the_terminating_step_only() -> None:
    v3 = locomotion.make_locomotion_env("hopper")
    v5 = locomotion.make_locomotion_env("hopper", v3_rules=False)
    action = np.zeros(3, dtype=np.float32)
    for env in (v3, v5):
        env.reset(seed=0)
    healthy = [env.step(action)[1] for env in (v3, v5)]
    assert healthy[0] == pytest.approx(healthy[1])  # a healthy step: same reward
    results = []
    for env in (v3, v5):
        qpos = env.unwrapped.init_qpos.copy()
        qpos[1] = 0.5  # torso height below Hopper's healthy range (z > 0.7): unhealthy
        env.unwrapped.set_state(qpos, np.zeros_like(env.unwrapped.init_qvel))
        results.append(env.step(action))
    (_, r3, done3, _, _), (_, r5, done5, _, _) = results
    assert done3 and done5
    assert r3 - r5 == pytest.approx(locomotion.HEALTHY_REWARD)


def test_random_halfcheetah_scores_near_d4rl_random_reference() -> None:
    # D4RL's REF_MIN_SCORE is a random policy's return, so random actions normalize to about 0.
    task = get_task("halfcheetah-medium-v2")
    env = task.make_env()
    env.reset(seed=0)
    env.action_space.seed(0)
    total, done = 0.0, False
    while not done:
        _, reward, terminated, truncated, _ = env.step(env.action_space.sample())
        total += reward
        done = terminated or truncated
    assert abs(task.normalized_score(total)) < 3.0
