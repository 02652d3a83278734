"""Kitchen tasks: D4RL's 60-dim observation rebuild and the subtask reward/termination."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from ctp.envs import kitchen
from ctp.envs.registry import get_task


def test_goal_vector_is_d4rl_task_goal() -> None:
    goal = kitchen.kitchen_goal(kitchen.PARTIAL_TASKS)
    assert goal.shape == (30,)
    assert goal[22] == -0.75  # microwave
    np.testing.assert_array_equal(goal[23:30], [-0.23, 0.75, 1.62, 0.99, 0.0, 0.0, -0.06])
    np.testing.assert_array_equal(goal[17:19], [-0.69, -0.05])  # light switch
    assert goal[19] == 0.37  # slide cabinet
    untouched = np.ones(30, dtype=bool)
    untouched[[17, 18, 19, *range(22, 30)]] = False
    assert not goal[untouched].any()
    mixed = kitchen.kitchen_goal(kitchen.MIXED_TASKS)
    np.testing.assert_array_equal(mixed[11:13], [-0.88, -0.01])  # bottom burner
    assert mixed[19] == 0.0  # the slide cabinet is not a mixed subtask


def test_observation_rebuild_keeps_positions_drops_velocities() -> None:
    observation = np.arange(2 * 59, dtype=np.float64).reshape(2, 59)  # (T, 59)
    d4rl = kitchen.d4rl_kitchen_observation(observation, kitchen.MIXED_TASKS)
    assert d4rl.shape == (2, 60)
    np.testing.assert_array_equal(d4rl[:, :9], observation[:, :9])
    np.testing.assert_array_equal(d4rl[:, 9:30], observation[:, 18:39])
    np.testing.assert_array_equal(
        d4rl[:, 30:], np.tile(kitchen.kitchen_goal(kitchen.MIXED_TASKS), (2, 1))
    )


def test_tasks_and_aliases() -> None:
    for dataset, tasks in (("mixed", kitchen.MIXED_TASKS), ("partial", kitchen.PARTIAL_TASKS)):
        task = get_task(f"kitchen-{dataset}-v0")
        assert get_task(f"D4RL/kitchen/{dataset}-v2") is task
        assert (task.obs_dim, task.act_dim, task.max_episode_steps) == (60, 9, 280)
        assert (task.horizon, task.stride, task.depth, task.inference_steps) == (32, 4, 2, 2)
        assert task.score_mode == "kitchen"
        assert task.normalized_score(4.0) == pytest.approx(100.0)
        assert task.make_env.args == (tasks,)
    assert get_task("kitchen-complete-v0").make_env.args == (kitchen.PARTIAL_TASKS,)


def _complete(env, task: str) -> None:
    """Put a subtask's joints at their goal values (velocities zeroed)."""
    data = env.unwrapped.data
    data.qpos[list(kitchen.OBS_ELEMENT_INDICES[task])] = kitchen.OBS_ELEMENT_GOALS[task]
    data.qvel[:] = 0.0
    mujoco.mj_forward(env.unwrapped.model, data)


def test_env_observation_reward_and_termination() -> None:
    env = kitchen.make_kitchen_env(
        kitchen.PARTIAL_TASKS, robot_noise_ratio=0.0, object_noise_ratio=0.0
    )
    obs, _ = env.reset(seed=0)
    assert env.observation_space.shape == (60,) and obs.shape == (60,)
    np.testing.assert_array_equal(obs[:30], env.unwrapped.data.qpos)  # noise off: exact
    np.testing.assert_array_equal(obs[30:], kitchen.kitchen_goal(kitchen.PARTIAL_TASKS))
    zero = np.zeros(9)

    _complete(env, "microwave")
    _, reward, terminated, _, info = env.step(zero)
    assert reward == 1.0 and not terminated and info["step_task_completions"] == ["microwave"]
    _, reward, terminated, _, _ = env.step(zero)
    assert reward == 0.0 and not terminated  # a completed subtask counts once

    for task in ("kettle", "light switch", "slide cabinet"):
        _complete(env, task)
    _, reward, terminated, _, _ = env.step(zero)
    assert reward == 3.0 and terminated  # all four done: the episode ends, return 4
    env.close()


def test_default_noise_is_d4rl_scale() -> None:
    env = kitchen.make_kitchen_env(kitchen.MIXED_TASKS)
    obs, _ = env.reset(seed=0)
    qpos = env.unwrapped.data.qpos
    # D4RL: robot noise 0.1 * pos_noise_amp (0.1) = at most 0.01 per joint.
    assert 0.0 < np.abs(obs[:9] - qpos[:9]).max() <= 0.01
    env.close()
