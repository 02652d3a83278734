"""The plan check against Maze2D walls: cell geometry, chords through walls, reset draws, the
dataset's false-alarm rate and the counting over candidates and chosen plans."""

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from ctp.envs.maze2d import MAZES
from ctp.errors import CTPError
from ctp.eval.maze_plans import (
    BALL_RADIUS,
    check_plans,
    chord_clearance,
    chord_crossings,
    chords_blocked,
    chords_in_wall,
    in_wall,
    reset_states,
    wall_clearance,
)
from ctp.planning.planner import PlanResult

UMAZE = MAZES["umaze"]  # rows "#####", "#GOO#", "###O#", "#OOO#", "#####"; goal (1, 1)


def test_in_wall_follows_d4rl_cells_and_the_grid_edge():
    # Cell (i, j) covers [i - 0.7, i + 0.3] x [j - 0.7, j + 0.3]: (1.29, 1) is in the goal
    # cell, (1.31, 1) in wall cell (2, 1); (2.0, 3.0) is in the corridor cell (2, 3).
    q = np.array([[1.0, 1.0], [1.29, 1.0], [1.31, 1.0], [2.0, 3.0], [0.0, 0.0], [-5.0, 1.0]])
    assert in_wall(q, UMAZE).tolist() == [False, False, True, False, True, True]
    assert in_wall(q.reshape(2, 3, 2), UMAZE).shape == (2, 3)


def test_a_chord_through_a_wall_is_caught_between_free_end_points():
    straight = np.array([[1.0, 1.0], [3.0, 1.0]])  # goal cell to (3, 1), through wall (2, 1)
    around = np.array([[1.0, 1.0], [1.0, 3.0], [3.0, 3.0], [3.0, 1.0]])  # along the U
    assert not in_wall(straight, UMAZE).any()
    assert chords_in_wall(np.stack([straight, straight]), UMAZE).tolist() == [[True], [True]]
    assert chords_in_wall(around, UMAZE).tolist() == [False, False, False]
    back = np.concatenate([around, straight[::-1]])  # (3, 1) -> (1, 1) is chord 4
    assert chords_in_wall(back, UMAZE).tolist() == [False, False, False, False, True]
    with pytest.raises(CTPError, match="positions must have shape"):
        chords_in_wall(np.zeros((1, 2)), UMAZE)


def test_wall_clearance_is_the_distance_to_the_nearest_wall_box():
    # The goal cell (1, 1) spans [0.3, 1.3) x [0.3, 1.3); walls (2, 1) below and (1, 0) left.
    q = np.array([[1.0, 1.0], [1.25, 1.0], [2.0, 1.0], [0.5, 0.5], [1.0, 2.0], [-3.0, -3.0]])
    expected = [0.3, 0.05, 0.0, 0.2, 0.3, 0.0]  # (1, 2): wall (2, 2) below at q0 = 1.3
    np.testing.assert_allclose(wall_clearance(q, UMAZE), expected, atol=1e-12)
    assert wall_clearance(q.reshape(3, 2, 2), UMAZE).shape == (3, 2)
    # Diagonal: the corner (1.3, 2.3) of wall (2, 2) is the nearest wall seen from (1.0, 2.6).
    np.testing.assert_allclose(wall_clearance(np.array([1.0, 2.6]), UMAZE), np.hypot(0.3, 0.3))


def test_a_chord_clipping_a_corner_has_no_clearance_though_no_point_is_in_a_wall():
    # (1, 2) -> (2, 3) around wall (2, 2): the straight chord passes its corner (1.3, 2.3).
    corner = np.array([[1.0, 2.0], [2.0, 3.0]])
    along = np.array([[1.0, 2.0], [1.0, 3.0]])  # the corridor's middle, 0.3 from the walls
    assert chords_in_wall(corner, UMAZE).tolist() == [False]
    assert chord_clearance(corner, UMAZE)[0] < BALL_RADIUS
    np.testing.assert_allclose(chord_clearance(np.stack([along, along]), UMAZE), [[0.3], [0.3]])
    with pytest.raises(CTPError, match="positions must have shape"):
        chord_clearance(np.zeros((3,)), UMAZE)


def test_a_ball_against_a_wall_is_blocked_only_by_moving_into_it_or_a_corner():
    # The ball rests against wall (2, 2) below, its centre 0.098 above q0 = 1.3 (in contact).
    pressed = np.array([1.3 - 0.098, 2.0])
    away = np.stack([pressed, [1.0, 2.0]])  # up, off the wall
    along = np.stack([pressed, [1.3 - 0.098, 1.5]])  # sideways along it
    into = np.stack([pressed, [1.6, 2.0]])  # down into the wall
    corner = np.stack([pressed, [2.0, 2.9]])  # around the corner (1.3, 2.3), cutting it
    paths = np.stack([away, along, into, corner])  # (4, 2, 2)
    assert chords_blocked(paths, UMAZE)[:, 0].tolist() == [False, False, True, True]
    assert (
        chord_clearance(paths, UMAZE)[:2, 0] < BALL_RADIUS
    ).all()  # a bare clearance test calls both blocked


def test_reset_states_are_seeded_draws_near_free_cells():
    a, b = reset_states(UMAZE, 200, seed=3), reset_states(UMAZE, 200, seed=3)
    assert a.shape == (200, 4) and a.dtype == np.float32 and np.array_equal(a, b)
    assert not in_wall(a[:, :2], UMAZE).any()
    offset = a[:, :2] - np.round(a[:, :2])
    assert np.abs(offset).max() <= 0.1 + 1e-6
    assert {tuple(c) for c in np.round(a[:, :2]).astype(int)} == {
        tuple(c) for c in UMAZE.free_cells
    }
    assert 0.05 < a[:, 2:].std() < 0.2


def test_driven_windows_rarely_cross_and_teleports_always_do(umaze_dataset):
    from ctp.data.loading import load_dataset

    dataset = load_dataset(umaze_dataset, max_episode_steps=300)
    observations = np.concatenate([ep.observations for ep in dataset.episodes])
    rate = chord_crossings(observations, stride=15, horizon=8, layout=UMAZE)
    assert 0.0 <= rate < 0.05
    hops = np.array([[1.0, 1.0, 0, 0], [3.0, 1.0, 0, 0]] * 20)  # (40, 4): through wall (2, 1)
    assert chord_crossings(hops, stride=1, horizon=4, layout=UMAZE) == 1.0
    with pytest.raises(CTPError, match="shorter than a window"):
        chord_crossings(hops[:3], stride=1, horizon=4, layout=UMAZE)


class _Identity:
    def unnormalize(self, x):
        return x


class ScriptedPlanner:
    """Plans the same two candidates for every start: 0 through wall (2, 1), 1 along the U (or
    the `paths` (N, H, 2) given); the critic picks `best`."""

    sampler, steps, nfe_per_decision, candidates = "scripted", 1, 1, 2

    def __init__(self, best: int, goal: np.ndarray | None, paths: list | None = None):
        self.best, self.goal, self.paths = best, goal, paths
        self.models = SimpleNamespace(normalizers=SimpleNamespace(states=_Identity()))
        self.seeds: list[list[int]] = []

    def plan(self, observations, *, seeds):
        self.seeds.append(list(seeds))
        E = len(observations)
        through = [[3.0, 1.0], [2.0, 1.0], [1.0, 1.0], [1.0, 1.0]]  # (2, 1) is a wall
        around = [[3.0, 1.0], [3.0, 3.0], [1.0, 3.0], [1.0, 1.0]]
        pos = np.array(self.paths or [through, around])  # (N, H, 2)
        cand = np.concatenate([pos, np.zeros_like(pos)], axis=-1)  # (N, H, 4)
        cand = np.broadcast_to(cand, (E, *cand.shape)).copy()  # (E, N, H, 4)
        best = np.full(E, self.best)
        return PlanResult(
            torch.as_tensor(cand),
            torch.zeros(E, 2),
            torch.as_tensor(best),
            cand[:, self.best],
            np.zeros((E, 2)),
            0.0,
        )


@pytest.mark.parametrize("goal", [None, np.array([1.0, 1.0, 0.0, 0.0])])
def test_check_plans_counts_candidates_and_choices(goal):
    starts = reset_states(UMAZE, 5, seed=0)
    planner = ScriptedPlanner(best=1, goal=goal)
    r = check_plans(planner, UMAZE, starts, batch=2, seed=7)
    assert [len(s) for s in planner.seeds] == [2, 2, 1]
    assert len({s for batch in planner.seeds for s in batch}) == 5
    free_states = 2 if goal is not None else 3  # the first state, and the goal when given
    assert r["state_in_wall"] == pytest.approx(1 / (2 * free_states))
    assert r["plan_in_wall"] == r["plan_crosses_wall"] == 0.5
    assert r["chosen_crosses_wall"] == 0.0 and r["chosen_valid"] == 1.0
    assert r["chosen_first_jump_crosses_wall"] == 0.0
    assert r["chosen_first_goal_index"] == 3.0 and r["starts"] == 5
    assert r["plan_blocked"] == 0.5  # the ball's radius and corners counted: the same plans
    assert r["chosen_blocked"] == r["chosen_first_jump_blocked"] == 0.0
    assert r["goal_inpainted"] is (goal is not None)
    wrong = check_plans(ScriptedPlanner(best=0, goal=goal), UMAZE, starts)
    assert wrong["chosen_crosses_wall"] == 1.0 and wrong["chosen_valid"] == 0.0
    assert wrong["chosen_first_jump_crosses_wall"] == 1.0
    assert wrong["chosen_blocked"] == wrong["chosen_first_jump_blocked"] == 1.0
    assert wrong["chosen_reaches_goal"] == 1.0 and wrong["chosen_first_goal_index"] == 2.0


def test_check_plans_sees_a_corner_cut_that_crosses_no_wall():
    # (3, 3) -> (2, 3) -> (1, 2) -> (1, 1): the second chord clips the corner (1.3, 2.3).
    cut = [[3.0, 3.0], [2.0, 3.0], [1.0, 2.0], [1.0, 1.0]]
    around = [[3.0, 3.0], [2.0, 3.0], [1.0, 3.0], [1.0, 1.0]]
    planner = ScriptedPlanner(best=0, goal=None, paths=[cut, around])
    r = check_plans(planner, UMAZE, reset_states(UMAZE, 3))
    assert r["plan_crosses_wall"] == r["chosen_crosses_wall"] == 0.0
    assert r["plan_blocked"] == 0.5 and r["chosen_blocked"] == 1.0
    assert r["chosen_first_jump_blocked"] == 0.0  # (3, 3) -> (2, 3) runs down the corridor


def test_check_plans_on_a_real_planner_and_bad_starts(tiny_planner):
    planner = tiny_planner("ctm", candidates=4)
    r = check_plans(planner, UMAZE, reset_states(UMAZE, 3), batch=2)
    assert r["sampler"] == "ctm" and r["candidates"] == 4 and r["goal_inpainted"]
    for key in ("state_in_wall", "plan_in_wall", "plan_crosses_wall", "chosen_valid"):
        assert 0.0 <= r[key] <= 1.0
    # The goal is inpainted, so every chosen plan ends in the goal's reward radius.
    assert r["chosen_reaches_goal"] == 1.0
    with pytest.raises(CTPError, match="start states must have shape"):
        check_plans(planner, UMAZE, np.zeros((0, 4)))
