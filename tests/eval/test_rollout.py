from __future__ import annotations

import numpy as np
import pytest

from ctp.errors import CTPError
from ctp.eval.metrics import results_dict
from ctp.eval.plots import plot_maze2d
from ctp.eval.rollout import SNAPSHOTS, evaluate

UMAZE = "maze2d-umaze-v1"


def _zeros(obs: np.ndarray) -> np.ndarray:
    return np.zeros((obs.shape[0], 1))


def _too_big(obs: np.ndarray) -> np.ndarray:
    return np.full((obs.shape[0], 1), 7.0)  # outside [-1, 1]: evaluate must clip


def test_countdown_lengths_returns_and_lockstep_batches(fake_planner, use_countdown):
    use_countdown("sum")
    planner = fake_planner(_too_big)
    run = evaluate(planner, "countdown-v0", episodes=7, num_envs=3, seed=10, progress=False)
    lengths = [min(3 + (10 + i) % 5, 6) for i in range(7)]  # termination, or truncation at 6
    assert run.lengths == lengths
    assert run.returns == [float(t) for t in lengths]
    assert run.normalized_scores == pytest.approx([25.0 * t for t in lengths])
    assert run.successes == [t >= 5 for t in lengths]
    assert run.first_rewards == [1] * 7  # a reward at every step
    assert run.has_success
    assert planner.reseeds == [10, 13, 16]
    # Batch {0,1,2} has lengths 3,4,5: 3 steps with 3 envs, then 2 and 1 envs.
    assert planner.batch_sizes[:5] == [3, 3, 3, 2, 1]
    assert run.batch_sizes == planner.batch_sizes
    assert len(run.latencies) == len(planner.batch_sizes) == sum(max(b) for b in _batches(lengths))


def _batches(lengths: list[int], E: int = 3) -> list[list[int]]:
    return [lengths[i : i + E] for i in range(0, len(lengths), E)]


@pytest.mark.parametrize(
    ("mode", "domain", "scores", "successes"),
    [
        ("kitchen", "kitchen", [3.0, 4.0, 4.0, 4.0, 4.0], [False, True, True, True, True]),
        ("success", "antmaze", [1.0] * 5, [False, False, True, True, True]),
    ],
)
def test_score_modes(fake_planner, use_countdown, mode, domain, scores, successes):
    use_countdown(mode, domain)
    run = evaluate(
        fake_planner(_zeros), "countdown-v0", episodes=5, num_envs=2, progress=False, parallel=False
    )
    assert run.returns == [3.0, 4.0, 5.0, 6.0, 6.0]  # seeds 0..4: lengths 3..7, truncated at 6
    assert run.scores == scores
    assert run.normalized_scores == pytest.approx([25.0 * s for s in scores])
    assert run.successes == successes


def test_results_do_not_depend_on_num_envs_in_the_maze(fake_planner, pd_controller):
    runs = {
        E: evaluate(
            fake_planner(pd_controller), UMAZE, episodes=4, num_envs=E, seed=3, progress=False
        )
        for E in (1, 3)
    }
    assert runs[1].returns == runs[3].returns
    assert runs[1].lengths == runs[3].lengths == [300] * 4
    assert runs[1].successes == runs[3].successes
    assert np.array_equal(runs[1].recordings[0].observations, runs[3].recordings[0].observations)
    # The PD controller reaches the goal from at least one start and fails from another.
    assert max(runs[1].returns) > 100 and min(runs[1].returns) < max(runs[1].returns)
    # Returns are the raw sum of rewards over the whole episode.
    assert runs[1].returns[0] == runs[1].recordings[0].rewards.sum()
    rewards = runs[1].recordings[0].rewards  # (T,)
    hits = np.flatnonzero(rewards > 0)
    assert runs[1].first_rewards[0] == (int(hits[0]) + 1 if hits.size else None)
    assert runs[1].first_rewards == runs[3].first_rewards
    assert None in runs[1].first_rewards and any(t is not None for t in runs[1].first_rewards)
    # Each episode's final state is the last observation of its executed trajectory.
    assert runs[1].final_states == runs[3].final_states
    assert runs[1].final_states[0] == runs[1].recordings[0].observations[-1].tolist()
    assert len({tuple(f) for f in runs[1].final_states}) == 4


def test_vector_envs_match_the_plain_list(fake_planner, use_countdown, monkeypatch):
    import ctp.eval.rollout as rollout

    use_countdown("kitchen", "kitchen")
    made: list[int] = []
    real_pool = rollout._VectorPool

    def spy(task, size):
        made.append(size)
        return real_pool(task, size)

    monkeypatch.setattr(rollout, "_VectorPool", spy)
    kwargs = {"episodes": 5, "num_envs": 2, "seed": 1, "progress": False}
    plain = evaluate(fake_planner(_too_big), "countdown-v0", parallel=False, **kwargs)
    vector = evaluate(fake_planner(_too_big), "countdown-v0", **kwargs)  # kitchen: async default
    assert vector.returns == plain.returns
    assert vector.lengths == plain.lengths
    assert vector.batch_sizes == plain.batch_sizes
    assert made == [2]  # only the kitchen-domain run used AsyncVectorEnv


def test_recording_and_plot(fake_planner, pd_controller, tmp_path):
    planner = fake_planner(pd_controller, candidates=4, horizon=6)
    run = evaluate(planner, UMAZE, episodes=3, num_envs=2, record=2, progress=False)
    assert [r.episode for r in run.recordings] == [0, 1]
    rec = run.recordings[0]
    assert rec.observations.shape == (301, 4) and rec.actions.shape == (300, 2)
    assert [s.step for s in rec.snapshots] == [0, 75, 150, 225]
    assert len(rec.snapshots) == SNAPSHOTS
    snap = rec.snapshots[1]
    assert snap.candidates.shape == (4, 6, 4) and snap.chosen.shape == (6, 4)
    np.testing.assert_allclose(snap.chosen[0], rec.observations[75])  # plans start at s_k
    assert rec.episode_return == run.returns[0]

    out = plot_maze2d(rec, UMAZE, tmp_path / "plots" / "umaze.png")
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    with pytest.raises(CTPError, match="maze2d"):
        plot_maze2d(rec, "hopper-medium-v2", tmp_path / "x.png")


def test_goal_inpainting_passes_the_maze_goal(fake_planner, pd_controller):
    planner = fake_planner(pd_controller)
    evaluate(planner, UMAZE, episodes=2, num_envs=2, progress=False, goal_inpainting=True)
    np.testing.assert_array_equal(planner.goals[0], [[1.0, 1.0, 0.0, 0.0]] * 2)
    evaluate(planner, UMAZE, episodes=1, num_envs=1, progress=False, record=0)
    assert planner.goals[-1] is None


def test_bad_arguments_raise_one_line_errors(fake_planner, pd_controller, use_countdown):
    planner = fake_planner(pd_controller)
    with pytest.raises(CTPError, match="episodes must be at least 1"):
        evaluate(planner, UMAZE, episodes=0, num_envs=1)
    with pytest.raises(CTPError, match="num_envs"):
        evaluate(planner, UMAZE, episodes=1, num_envs=0)
    use_countdown("sum")
    with pytest.raises(CTPError, match="maze2d tasks only"):
        evaluate(planner, "countdown-v0", episodes=1, num_envs=1, goal_inpainting=True)


def test_real_planner_in_the_maze(tiny_planner, short_umaze):
    planner = tiny_planner("ctm")
    run = evaluate(planner, UMAZE, episodes=3, num_envs=2, progress=False)
    assert run.lengths == [20, 20, 20]
    assert run.batch_sizes == [2] * 20 + [1] * 20 and all(s > 0 for s in run.latencies)
    assert [s.step for s in run.recordings[0].snapshots] == [0, 5, 10, 15]
    snap = run.recordings[0].snapshots[0]
    N, H = planner.candidates, planner.cfg.data.horizon
    assert snap.candidates.shape == (N, H, 4) and snap.values.shape == (N,)
    np.testing.assert_allclose(snap.candidates[:, 0], run.recordings[0].observations[[0] * N], 1e-5)
    np.testing.assert_allclose(snap.chosen, snap.candidates[snap.best], atol=1e-5)
    res = results_dict(run, planner, UMAZE, 3, 0, {})
    assert res["nfe_per_decision"] == 1 and res["decisions"] == 40
    assert res["episode_returns"] == run.returns and res["success_rate"] is not None
