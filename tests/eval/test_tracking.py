"""ctp.eval.tracking: the inverse dynamics following driven Maze2D paths, no planner."""

import numpy as np
import pytest

from ctp.data.loading import load_dataset
from ctp.envs.maze2d import MAZES
from ctp.envs.registry import get_task
from ctp.errors import CTPError
from ctp.eval.tracking import follow_plans, inverse_dynamics_act, track, tracking_starts
from helpers import tiny_models

STEPS, STRIDE = 20, 15


@pytest.fixture(scope="module")
def paths(umaze_dataset):
    ds = load_dataset(umaze_dataset, max_episode_steps=300)
    return [e.observations for e in ds.episodes], [e.actions for e in ds.episodes]


def test_starts_leave_room_for_every_target():
    lengths = [10, 50, 36, 200]
    starts = tracking_starts(lengths, STEPS, STRIDE, 500, seed=1)
    assert starts.shape == (500, 2)
    episode, k = starts[:, 0], starts[:, 1]
    assert set(episode.tolist()) == {1, 2, 3}  # 10 steps cannot hold a 35-step span
    assert (k >= 0).all() and (k + STEPS + STRIDE < np.take(lengths, episode)).all()
    assert (starts[episode == 2, 1] == 0).all()  # 36 steps: only k = 0 fits
    assert np.array_equal(starts, tracking_starts(lengths, STEPS, STRIDE, 500, seed=1))
    with pytest.raises(CTPError, match="no episode is longer than steps \\+ stride = 35"):
        tracking_starts([10, 35], STEPS, STRIDE, 5)


def _track(paths, act=None, noise=0.0, seed=0):
    """track() over 8 seeded starts of the U-Maze fixture's episodes."""
    observations, actions = paths
    starts = tracking_starts([len(o) for o in observations], STEPS, STRIDE, 8)
    make_env = get_task("maze2d-umaze-v1").make_env
    return track(
        make_env,
        observations,
        actions,
        starts,
        steps=STEPS,
        stride=STRIDE,
        act=act,
        target_noise=noise,
        seed=seed,
    )


def _still(s, target):
    return np.zeros((len(s), 2))


def test_replaying_the_datasets_actions_follows_its_paths_exactly(paths):
    replay = _track(paths)
    assert replay["mean_error"] < 1e-5 and replay["lost"] == 0.0
    still = _track(paths, act=_still)
    assert still["final_error"] > 0.1  # the data's controller moves; standing still falls behind


def test_a_controller_towards_the_target_beats_standing_still_and_noise_hurts_it(paths):
    def towards(s, target):  # a PD step towards the planned position, as a stand-in for h
        return np.clip(10.0 * (target[:, :2] - s[:, :2]) - s[:, 2:], -1.0, 1.0)

    still = _track(paths, act=_still)
    clean, noisy = _track(paths, towards), _track(paths, towards, noise=[1.0, 1.0, 0.0, 0.0])
    assert clean["mean_error"] < still["mean_error"]
    assert noisy["mean_error"] > clean["mean_error"]
    assert _track(paths, towards, noise=[1.0, 1.0, 0.0, 0.0]) == noisy  # seeded
    assert noisy["target_noise"] == [1.0, 1.0, 0.0, 0.0]


def test_the_runs_inverse_dynamics_gives_bounded_actions():
    act = inverse_dynamics_act(tiny_models(random_weights=True))
    s = np.array([[1.0, 1.0, 0.0, 0.0], [2.0, 1.0, 1.0, -1.0]])
    a = act(s, s + 0.5)
    assert a.shape == (2, 2) and (np.abs(a) <= 1.0).all()
    assert not np.allclose(a[0], a[1])


def _driven(seed: int, actions: np.ndarray) -> list[np.ndarray]:
    """The states (T + 1) of U-Maze driven from env.reset(seed) with `actions` (T, 2)."""
    env = get_task("maze2d-umaze-v1").make_env()
    states = [env.reset(seed=seed)[0]]
    states += [env.step(a)[0] for a in actions]
    env.close()
    return states


def test_following_a_driven_plan_with_its_own_actions_stays_on_it_and_arrives_with_it():
    umaze, stride, T = MAZES["umaze"], 5, 60
    goal = umaze.goal
    env = get_task("maze2d-umaze-v1").make_env()
    east = next(  # a start in the goal's row, east of it: heading west (-col) reaches the goal
        s for s in range(100) if tuple(umaze.cell_of(env.reset(seed=s)[0][:2])) in {(1, 2), (1, 3)}
    )
    env.close()
    actions = [np.tile([0.0, -1.0], (T, 1)), np.random.default_rng(0).uniform(-1, 1, (T, 2))]
    seeds = [east, east + 1]  # two starts, so that no state is in both runs
    runs = [_driven(seed, a) for seed, a in zip(seeds, actions, strict=True)]
    plans = np.stack([np.stack(states[::stride]) for states in runs])  # (2, T / stride + 1, 4)

    def replay(s, target):  # the driven actions, looked up by the exact state they were taken in
        return np.stack(
            [
                next(
                    a[t]
                    for states, a in zip(runs, actions, strict=True)
                    for t in range(T)
                    if np.array_equal(states[t], x)
                )
                for x in s
            ]
        )

    out = follow_plans(
        get_task("maze2d-umaze-v1").make_env,
        seeds,
        plans,
        replay,
        stride=stride,
        goal=goal,
        radius=0.5,
        max_steps=T,
    )
    inside = [
        next((t for t in range(1, T + 1) if np.linalg.norm(states[t][:2] - goal) <= 0.5), None)
        for states in runs
    ]
    assert out["arrival"] == inside and inside[0] is not None
    assert out["off_plan"] == [pytest.approx(0.0, abs=1e-12)] * 2


def test_follow_plans_refuses_a_stride_below_one_and_drives_no_plan_to_nothing():
    def drive(stride: int) -> dict:
        none = np.zeros((0, 2, 4))  # no plans of 2 states
        return follow_plans(
            lambda: None, [], none, None, stride=stride, goal=np.zeros(2), radius=0.5, max_steps=1
        )

    assert drive(1) == {"arrival": [], "off_plan": []}
    with pytest.raises(CTPError, match="stride must be at least 1"):
        drive(0)


def test_follow_plans_targets_the_plan_m_steps_ahead_between_its_jump_states():
    plan = np.arange(3, dtype=float)[:, None] * np.ones((3, 4))  # plan[j] = j: steps 0, 5, 10
    seen = []

    def record(s, target):
        seen.append(float(target[0, 0]))
        return np.zeros((len(s), 2))

    out = follow_plans(
        get_task("maze2d-umaze-v1").make_env,
        [0],
        plan[None],
        record,
        stride=5,
        goal=np.array([100.0, 100.0]),  # never reached
        radius=0.5,
        max_steps=8,
    )
    # step t aims at the plan at step t + 5; past step 10 the last state
    assert seen == pytest.approx([1.0, 1.2, 1.4, 1.6, 1.8, 2.0, 2.0, 2.0])
    assert out["arrival"] == [None] and out["off_plan"][0] > 0
