"""ctp.eval.hold: holding the Maze2D goal, with the inverse dynamics alone or the planner."""

import numpy as np
import pytest

from ctp.envs.maze2d import goal_state
from ctp.envs.registry import get_task
from ctp.errors import CTPError
from ctp.eval.hold import hold, hold_starts

ENV = "maze2d-umaze-v1"


def _make_env():
    return get_task(ENV).make_env()


def test_starts_lie_around_the_goal_and_repeat_with_the_seed():
    goal = goal_state(ENV)[:2]
    qpos, qvel = hold_starts(goal, 200, seed=3, offset=0.3, speed=0.5)
    assert qpos.shape == qvel.shape == (200, 2)
    assert (np.abs(qpos - goal) <= 0.3).all() and np.abs(qpos - goal).max() > 0.25
    assert 0.4 < qvel.std() < 0.6
    again = hold_starts(goal, 200, seed=3, offset=0.3, speed=0.5)
    assert np.array_equal(qpos, again[0]) and np.array_equal(qvel, again[1])
    at_rest = hold_starts(goal, 4, offset=0.0, speed=0.0)
    assert np.array_equal(at_rest[0], np.tile(goal, (4, 1))) and not at_rest[1].any()
    with pytest.raises(CTPError, match="count >= 1"):
        hold_starts(goal, 0)


def test_a_ball_at_rest_on_the_goal_with_no_force_holds_every_step():
    g = goal_state(ENV)
    qpos, qvel = hold_starts(g[:2], 3, offset=0.0, speed=0.0)
    calls = []

    def still(s, target):
        calls.append(target.copy())
        return np.zeros((len(s), 2))

    out = hold(_make_env, qpos, qvel, g, steps=30, act=still)
    assert out["hold"] == 1.0 and out["hold_se"] == 0.0 and out["hold_per_start"] == [1.0] * 3
    assert (out["starts"], out["steps"]) == (3, 30) and "chosen_next_distance" not in out
    assert len(calls) == 30 and all(np.array_equal(t, np.tile(g, (3, 1))) for t in calls)


def test_a_push_away_leaves_the_disc():
    # Full force along +q1 from rest on the goal: the first steps are still inside (the ball
    # starts at rest), then it leaves; the count is the same for identical starts.
    g = goal_state(ENV)
    qpos, qvel = hold_starts(g[:2], 2, offset=0.0, speed=0.0)

    def push(s, target):
        return np.tile([0.0, 1.0], (len(s), 1))

    out = hold(_make_env, qpos, qvel, g, steps=200, act=push)
    assert 0.0 < out["hold"] < 0.5
    assert out["hold_per_start"][0] == out["hold_per_start"][1]


def test_planner_distances_order_and_one_candidate_identity(tiny_planner):
    g = goal_state(ENV)
    qpos, qvel = hold_starts(g[:2], 3, seed=1)
    many = hold(_make_env, qpos, qvel, g, steps=4, planner=tiny_planner(candidates=6))
    assert 0.0 <= many["hold"] <= 1.0 and len(many["hold_per_start"]) == 3
    assert many["nearest_next_distance"] <= many["candidate_next_distance"]
    assert many["nearest_next_distance"] <= many["chosen_next_distance"]
    one = hold(_make_env, qpos, qvel, g, steps=4, planner=tiny_planner(candidates=1))
    assert one["chosen_next_distance"] == pytest.approx(one["candidate_next_distance"], rel=1e-6)
    assert one["nearest_next_distance"] == pytest.approx(one["chosen_next_distance"], rel=1e-6)


def test_refuses_no_or_two_controllers_and_no_steps(tiny_planner):
    g = goal_state(ENV)
    qpos, qvel = hold_starts(g[:2], 1)
    with pytest.raises(CTPError, match="exactly one controller"):
        hold(_make_env, qpos, qvel, g, steps=3)
    with pytest.raises(CTPError, match="exactly one controller"):
        hold(_make_env, qpos, qvel, g, steps=3, act=lambda s, t: s[:, :2], planner=tiny_planner())
    with pytest.raises(CTPError, match="steps must be at least 1"):
        hold(_make_env, qpos, qvel, g, steps=0, act=lambda s, t: s[:, :2])
