"""benchmarks/maze2d_starts.py: the data's pace, the bands, the report and the refusals."""

from __future__ import annotations

import json
import sys
from types import SimpleNamespace

import numpy as np
import pytest

from ctp.envs.maze2d import MAZES


@pytest.fixture
def bench(tmp_path, monkeypatch, load_benchmark):
    module = load_benchmark("maze2d_starts.py")
    maze2d = sys.modules["maze2d"]  # the sibling the script reads evaluations through
    monkeypatch.setattr(maze2d, "OUT", tmp_path / "maze2d")
    monkeypatch.setattr(module, "OUT", tmp_path / "maze2d-starts")
    monkeypatch.setattr(module, "REPORT", tmp_path / "maze2d-starts.md")
    monkeypatch.setattr(module, "CHECKPOINTS", tmp_path / "checkpoints")
    (tmp_path / "maze2d").mkdir()
    return module


def _episode(start: tuple[int, int], end: tuple[int, int], length: int):
    """An episode of `length` states from the centre of cell `start` to that of `end`."""
    obs = np.zeros((length, 4))
    obs[:, :2] = np.array(start) - 0.2  # D4RL frame: cell (i, j) is centred at (i-0.2, j-0.2)
    obs[-1, :2] = np.array(end) - 0.2
    return SimpleNamespace(observations=obs)


def test_data_pace_is_the_median_length_per_cell_distance(bench):
    layout = MAZES["umaze"]  # (1,1) -> (1,3): 2 moves; (1,1) -> (3,1): 6 moves round the U
    episodes = [_episode((1, 1), (1, 3), 50 + i) for i in range(12)]  # median 55.5
    episodes += [_episode((1, 1), (3, 1), 120) for _ in range(10)]
    episodes += [_episode((1, 1), (1, 2), 7) for _ in range(3)]  # too few at d = 1
    episodes += [_episode((1, 1), (3, 1), 9999)]  # the last, cut by the end of the data
    paces, per_cell = bench.data_pace(layout, episodes)
    assert paces == {2: 55.5, 6: 120.0}
    assert per_cell == pytest.approx(
        np.median([(50 + i) / 2 for i in range(12)] + [20.0] * 10 + [7.0] * 3)
    )
    assert bench.pace_of(paces, per_cell, 6) == 120.0
    assert bench.pace_of(paces, per_cell, 4) == 4 * per_cell


def _run(scores, firsts) -> dict:
    n = len(scores)
    return {
        "sampler": "ctm",
        "steps": 1,
        "nfe_per_decision": 1,
        "candidates": 50,
        "seed": 0,
        "episodes": n,
        "normalized_score": {"mean": float(np.mean(scores)), "stderr": 1.0},
        "episode_scores": scores,
        "episode_successes": [f is not None for f in firsts],
        "episode_first_reward_steps": firsts,
    }


def test_bands_report_and_provenance(bench, tmp_path, umaze_dataset, monkeypatch):
    data = tmp_path / "data"
    data.mkdir()
    (data / "maze2d-umaze-v1.hdf5").symlink_to(umaze_dataset)
    name = "maze2d-umaze-v1-x"
    run = _run([100.0, 0.0, 50.0, 150.0], [60, None, 30, 0])
    (tmp_path / "maze2d" / f"{name}-ctm-1.json").write_text(json.dumps(run))
    result = bench.measure("maze2d-umaze-v1", name, data)
    d = np.array(result["start_distances"])
    assert len(d) == 4 and set(d) <= set(range(7))
    (row,) = result["rows"].values()
    assert list(result["rows"]) == ["CTP 1, N = 50"]
    everything = row["all"]
    assert everything["episodes"] == 4 and everything["success"] == 0.75
    assert everything["score"] == 75.0 and everything["first_arrival"] == 30.0
    assert sum(m["episodes"] for band, m in row.items() if band != "all") == 4
    paces = {int(k): v for k, v in result["data_pace_steps"].items()}
    per_cell = result["data_steps_per_cell"]
    far = [
        (f, x)
        for f, x in zip(run["episode_first_reward_steps"], d, strict=True)
        if f is not None and x > 0
    ]
    expected = np.median([f / bench.pace_of(paces, per_cell, int(x)) for f, x in far])
    assert everything["pace"] == (pytest.approx(expected) if far else None)
    assert {"git_commit", "device", "date", "command"} <= set(result)
    bench.OUT.mkdir()
    (bench.OUT / f"{name}.json").write_text(json.dumps(result))
    bench.write_report()
    md = bench.REPORT.read_text()
    assert "## maze2d-umaze-v1" in md and f"set `{name}`" in md
    assert "| CTP 1, N = 50 | all | 4 | 75 % | 75.0 |" in md
    assert "planned_arrival" not in everything  # no checkpoints: nothing to replan


def test_the_first_decision_is_planned_again_as_the_evaluation_drew_it(
    bench, tmp_path, umaze_dataset
):
    from ctp.eval.rollout import evaluate
    from ctp.models import load_run
    from ctp.planning.planner import Planner
    from ctp.training.train import train
    from helpers import tiny_config

    run_dir = tmp_path / "checkpoints" / "maze2d-umaze-v1-tiny"
    train(tiny_config(3), umaze_dataset, run_dir, progress=False)
    models = load_run(run_dir)
    planner = Planner(models, sampler="ctm", steps=1, candidates=4, seed=0)
    inpaint = models.config.data.goal_inpainting
    done = evaluate(
        planner,
        "maze2d-umaze-v1",
        episodes=3,
        num_envs=2,
        record=3,
        progress=False,
        goal_inpainting=inpaint,
    )
    observations = bench.starts("maze2d-umaze-v1", 3)  # (3, 4)
    r = {"sampler": "ctm", "steps": 1, "candidates": 4, "seed": 0}
    plans = bench.first_plans(models, r, observations)  # (3, H, 4)
    for recording in done.recordings:
        np.testing.assert_array_equal(recording.observations[0], observations[recording.episode])
        assert recording.snapshots[0].step == 0
        np.testing.assert_allclose(plans[recording.episode], recording.snapshots[0].chosen)
    # through measure: the same first plans, their promised arrival and their open-loop drive
    data = tmp_path / "data"
    data.mkdir()
    (data / "maze2d-umaze-v1.hdf5").symlink_to(umaze_dataset)
    firsts = [f or None for f in done.first_rewards]
    evaluation = _run(list(done.normalized_scores), firsts) | {"candidates": 4}
    (tmp_path / "maze2d" / f"{run_dir.name}-ctm-1.json").write_text(json.dumps(evaluation))
    result = bench.measure("maze2d-umaze-v1", run_dir.name, data, plan_nfe=1)
    everything = result["rows"]["CTP 1, N = 4"]["all"]
    far = [i for i in range(3) if result["start_distances"][i] > 0]
    stride = models.config.data.stride
    promised = [bench.planned_arrival(MAZES["umaze"], plans[i], stride) for i in far]
    promised = [p for p in promised if p]
    assert everything["planned_arrival"] == (float(np.median(promised)) if promised else None)
    assert {"open_loop_arrives", "open_loop_arrival", "off_plan"} <= set(everything)
    if far:
        assert 0.0 <= everything["open_loop_arrives"] <= 1.0 and everything["off_plan"] >= 0.0


def test_planned_arrival_is_the_first_jump_in_the_goal_cell(bench):
    layout = MAZES["umaze"]  # goal cell (1, 1); (1, 3) two moves away; (2, 2) a wall
    plan = np.zeros((5, 4))
    plan[:, :2] = np.array([(1, 3), (2, 2), (1, 2), (1, 1), (1, 1)]) - 0.2  # cell centres
    assert layout.walls[2, 2]
    assert bench.goal_distances(layout, plan[:, :2]).tolist() == [2, -1, 1, 0, 0]
    assert bench.planned_arrival(layout, plan, stride=15) == 45
    assert bench.planned_arrival(layout, plan[:3], stride=15) is None
