"""Per-episode noise seeds make evaluation independent of batching, and K processes that share
the episodes gather them into one results file equal to a single-process evaluation."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.multiprocessing as mp

from ctp.envs.registry import TaskInfo
from ctp.errors import CTPError
from ctp.eval.rollout import evaluate, merge_runs, noise_seed
from ctp.eval.workflow import evaluate_run
from ctp.planning.planner import Planner
from helpers import free_port, install_short_umaze, join_env, short_umaze

UMAZE = "maze2d-umaze-v1"
STEPS = 40  # episode length of these tests
SEED = 27  # reset seeds 27..30: episodes 0 and 3 start inside the goal radius, so R > 0
WORLD = 2


@pytest.fixture
def short_task(install_task) -> TaskInfo:
    return install_task(short_umaze(STEPS))


def test_noise_seed_is_the_documented_arithmetic():
    assert noise_seed(0, 0, 0) == 0
    assert noise_seed(2, 5, 7) == (2 * 1_000_003 + 5) * 10_007 + 7
    assert noise_seed(2**62, 1, 1) == ((2**62 * 1_000_003 + 1) * 10_007 + 1) % 2**63
    keys = {noise_seed(3, i, t) for i in range(50) for t in range(300)}
    assert len(keys) == 50 * 300


def test_seeded_rows_draw_their_own_noise(tiny_planner):
    planner = tiny_planner(candidates=3)
    N, H, D = 3, planner.cfg.data.horizon, 4
    sigma = planner.cfg.edm.sigma_max
    x_T = planner._noise(2, [5, 6])  # (2 * N, H, D)
    for row, seed in enumerate((5, 6)):
        own = sigma * torch.randn((N, H, D), generator=torch.Generator().manual_seed(seed))
        assert torch.equal(x_T[row * N : (row + 1) * N], own)
    planner.reseed(9)  # no seeds: the planner's one generator, as before
    expected = sigma * torch.randn((2 * N, H, D), generator=torch.Generator().manual_seed(9))
    planner.reseed(9)
    assert torch.equal(planner._noise(2, None), expected)

    obs = np.array([[1.0, 1.0, 0.0, 0.0], [3.0, 1.0, 0.1, -0.1], [3.0, 3.0, 0.0, 0.0]])
    batch = planner.plan(obs, seeds=[11, 12, 13])
    alone = planner.plan(obs[1:2], seeds=[12])
    torch.testing.assert_close(batch.candidates[1:2], alone.candidates, atol=1e-5, rtol=0)
    np.testing.assert_allclose(batch.actions[1:2], alone.actions, atol=1e-5)
    other = planner.plan(obs[1:2], seeds=[14])
    assert not torch.allclose(other.candidates, alone.candidates, atol=1e-3)
    with pytest.raises(CTPError, match="one int per observation"):
        planner.plan(obs, seeds=[1, 2])


def test_real_planner_episodes_do_not_depend_on_num_envs(tiny_run, short_task):
    runs = {}
    for E in (1, 3):
        planner = Planner.from_run(tiny_run, device="cpu")
        runs[E] = evaluate(
            planner, UMAZE, episodes=4, num_envs=E, seed=SEED, progress=False, record=4
        )
    one, three = runs[1], runs[3]
    assert one.returns == three.returns
    assert one.lengths == three.lengths == [STEPS] * 4
    assert one.returns[0] > 0 and one.returns[3] > 0
    for a, b in zip(one.recordings, three.recordings, strict=True):
        np.testing.assert_allclose(a.observations, b.observations, atol=1e-5)
        np.testing.assert_allclose(a.actions, b.actions, atol=1e-5)
    # The noise matters: other noise seeds move the same start differently.
    other = _actions_with_other_noise(tiny_run)
    assert not np.allclose(one.recordings[0].actions, other, atol=1e-3)


def _actions_with_other_noise(run: Path) -> np.ndarray:
    """Episode 0's actions (STEPS, 2) with every noise seed the evaluation passes shifted by one."""
    planner = Planner.from_run(run, device="cpu")
    plan = planner.plan

    def shifted(obs, goals=None, *, seeds):
        return plan(obs, goals, seeds=[s + 1 for s in seeds])

    planner.plan = shifted
    out = evaluate(planner, UMAZE, episodes=1, num_envs=1, seed=SEED, record=1, progress=False)
    return out.recordings[0].actions


def test_shards_merge_into_the_whole_evaluation(tiny_run, short_task):
    def run(ids):
        planner = Planner.from_run(tiny_run, device="cpu")
        kwargs = {"episodes": 4, "num_envs": 2, "seed": SEED, "progress": False}
        return evaluate(planner, UMAZE, episode_ids=ids, **kwargs)

    whole, evens, odds = run(None), run([0, 2]), run([1, 3])
    assert evens.episodes == [0, 2] and len(evens.returns) == 2
    assert [r.episode for r in evens.recordings] == [0] and not odds.recordings
    merged = merge_runs([evens, odds])
    assert merged.episodes == whole.episodes == [0, 1, 2, 3]
    assert merged.returns == whole.returns
    assert merged.scores == whole.scores
    assert merged.normalized_scores == whole.normalized_scores
    assert merged.lengths == whole.lengths and merged.successes == whole.successes
    assert len(merged.latencies) == len(evens.latencies) + len(odds.latencies)
    assert [r.episode for r in merged.recordings] == [0]
    with pytest.raises(CTPError, match="more than one shard"):
        merge_runs([evens, evens])
    with pytest.raises(CTPError, match="outside range"):
        run([1, 4])
    with pytest.raises(CTPError, match="more than once"):
        run([1, 1])


def _worker(rank: int, port: int, run: str, out: str, dump: str) -> None:
    join_env(rank, WORLD, port)
    torch.set_num_threads(1)
    install_short_umaze(STEPS)
    results, path, png = evaluate_run(
        run, episodes=4, num_envs=2, seed=SEED, device="cpu", out=out, progress=False
    )
    record = {"results": results, "path": str(path), "png": None if png is None else str(png)}
    Path(dump, f"rank-{rank}.json").write_text(json.dumps(record))


PER_EPISODE = ("episode_returns", "episode_scores", "episode_lengths", "episode_successes")


def test_two_processes_write_one_results_file_equal_to_one_process(tmp_path, tiny_run, short_task):
    shared, dump = tmp_path / "shared", tmp_path / "dump"
    shared.mkdir()
    dump.mkdir()
    out = shared / "eval.json"
    mp.spawn(_worker, args=(free_port(), str(tiny_run), str(out), str(dump)), nprocs=WORLD)
    assert sorted(p.name for p in shared.iterdir()) == ["eval.json", "eval.png"]
    written = json.loads(out.read_text())
    ranks = [json.loads((dump / f"rank-{r}.json").read_text()) for r in range(WORLD)]
    assert ranks[0]["results"] == written and ranks[0]["png"] == str(out.with_suffix(".png"))
    assert ranks[1]["png"] is None and ranks[1]["path"] == str(out)
    assert written["processes"] == WORLD and written["episodes"] == 4

    single, _, png = evaluate_run(
        tiny_run,
        episodes=4,
        num_envs=2,
        seed=SEED,
        device="cpu",
        out=tmp_path / "one.json",
        progress=False,
    )
    assert png is not None and "processes" not in single
    for key in PER_EPISODE:
        assert written[key] == single[key], key
        assert ranks[1]["results"][key] == single[key], key
    assert written["return"] == single["return"]
    assert written["normalized_score"] == single["normalized_score"]
    assert single["episode_returns"][0] > 0


def test_more_processes_than_episodes_is_refused(tiny_run, monkeypatch):
    from ctp import distributed

    monkeypatch.setattr(distributed, "world_size", lambda: 3)
    with pytest.raises(CTPError, match="episodes=2 is fewer than the 3 evaluation processes"):
        evaluate_run(tiny_run, episodes=2, device="cpu", progress=False)
