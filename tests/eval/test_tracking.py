"""ctp.eval.tracking: the inverse dynamics following driven Maze2D paths, no planner."""

import numpy as np
import pytest

from ctp.data.loading import load_dataset
from ctp.envs.registry import get_task
from ctp.errors import CTPError
from ctp.eval.tracking import inverse_dynamics_act, track, tracking_starts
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
