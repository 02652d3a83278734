"""benchmarks/maze2d_choice.py: the trajectory and candidate measures on hand-made cases, and
the replays end to end on a tiny run (they reproduce the evaluation's episode)."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest

from ctp.envs.maze2d import GOAL_RADIUS, MAZES
from ctp.eval.workflow import evaluate_run
from ctp.training.train import train
from helpers import tiny_config

UMAZE = MAZES["umaze"]  # rows "#####", "#GOO#", "###O#", "#OOO#", "#####"; goal (1, 1)


@pytest.fixture
def bench(tmp_path, monkeypatch, load_benchmark):
    module = load_benchmark("maze2d_choice.py")
    monkeypatch.setattr(module, "OUT", tmp_path / "maze2d-choice")
    monkeypatch.setattr(module, "REPORT", tmp_path / "maze2d-choice.md")
    monkeypatch.setattr(module, "CHECKPOINTS", tmp_path / "checkpoints")
    monkeypatch.setattr(module, "EVALUATIONS", tmp_path / "maze2d")
    return module


def test_a_trajectory_stuck_at_a_corner_then_arriving(bench):
    # 30 steps standing at (1, 2) (one cell from the goal), 5 moving, then 10 at the goal.
    q = np.concatenate([np.tile([1.0, 2.0], (30, 1)), np.linspace([1.0, 2.0], [1.0, 1.0], 5)])
    q = np.concatenate([q, np.tile([1.0, 1.0], (10, 1))])  # (45, 2)
    v = np.zeros_like(q)
    v[30:35] = [0.0, -1.0]
    row = bench.trajectory_summary(np.concatenate([q, v], axis=1), UMAZE, GOAL_RADIUS)
    first_near = int(np.argmax(np.linalg.norm(q - UMAZE.goal, axis=-1) <= GOAL_RADIUS))
    assert row["steps"] == 44 and row["arrival_step"] == first_near == 32
    assert (row["start_cells"], row["closest_cells"], row["final_cells"]) == (1, 0, 0)
    assert row["steps_in_goal_disc"] == 44 - first_near + 1
    assert row["steps_still_outside_goal"] == 29  # steps 1 .. 29 (step 0 is the reset state)
    assert row["longest_stay"].pop("clearance") == pytest.approx(0.3)  # wall (2, 2) below
    assert row["longest_stay"] == {
        "cell": [1, 2],
        "cells_from_goal": 1,
        "first_step": 0,
        "steps": 33,  # rows 0 .. 32: the cell (1, 2) ends at q1 = 1.3
        "still": 30,
    }
    assert bench.runs_of([1, 1, 0, 0, 0, 1]) == [[1, 2], [0, 3], [1, 1]]


def test_the_critic_choosing_the_corner_cut_is_counted_against_the_average(bench):
    # From (2, 3) to the goal (1, 1): around the corner of wall (2, 2) or straight past it.
    cut = np.array([[2.0, 3.0], [1.0, 2.0], [1.0, 1.0]])  # first chord clips (1.3, 2.3)
    around = np.array([[2.0, 3.0], [1.0, 3.0], [1.0, 2.0]])
    plans = np.stack([cut, around, around, around])[..., [0, 1, 0, 1]]  # (4, 3, 4) raw states
    m = bench.candidate_measures(plans, np.array([3.0, 1.0, 0.0, 2.0]), 0, UMAZE)
    assert (m["chosen_first_chord_blocked"], m["mean_first_chord_blocked"]) == (1.0, 0.25)
    assert (m["chosen_next_cells"], m["mean_next_cells"]) == (1.0, 1.75)
    np.testing.assert_allclose(m["chosen_first_jump"], np.sqrt(2.0))
    assert m["value_chosen_minus_median"] == 1.5
    for bad in ("ctm:1", "ctm:0:50", "heun:20:50", "ctm:1:x"):
        with pytest.raises(ValueError, match="is not sampler:steps:candidates"):
            bench.parse_setting(bad)
    assert bench.parse_setting("diffusion:20:50") == ("diffusion", 20, 50)


def test_replays_reproduce_the_evaluation_and_write_the_report(bench, tmp_path, umaze_dataset):
    run = "maze2d-umaze-v1-tiny"
    run_dir = tmp_path / "checkpoints" / run
    train(tiny_config(3), umaze_dataset, run_dir, progress=False)
    (tmp_path / "maze2d").mkdir()
    evaluated, _, _ = evaluate_run(
        run_dir,
        episodes=2,
        sampler="ctm",
        steps=1,
        candidates=3,
        num_envs=2,
        device="cpu",
        out=tmp_path / "maze2d" / f"{run}-ctm-1-n3.json",
        plot=False,
        progress=False,
    )
    settings = [("ctm", 1, 3), ("diffusion", 2, 1)]
    result = bench.measure(
        "maze2d-umaze-v1", [run], [1], settings, probe_every=100, probe_settings=[("ctm", 2, 2)]
    )
    replays = result["runs"][run]["replays"]
    assert list(replays) == ["CTP 1 step, N = 3", "diffusion K = 2, N = 1"]  # no probe-only one
    again = replays["CTP 1 step, N = 3"]["1"]
    assert again["normalized_score"] == again["evaluation_score"]
    assert again["evaluation_score"] == evaluated["episode_scores"][1]
    assert replays["diffusion K = 2, N = 1"]["1"]["evaluation_score"] is None
    probes = result["runs"][run]["probes"]
    assert list(probes) == ["CTP 1 step, N = 3, episode 1", "diffusion K = 2, N = 1, episode 1"]
    one = probes["diffusion K = 2, N = 1, episode 1"]["diffusion K = 2, N = 1"]
    assert one["probes"] == 3 and one["value_chosen_minus_median"] == 0.0
    assert one["chosen_next_cells"] == one["mean_next_cells"]  # one candidate: it is the mean
    planned_by = ["CTP 1 step, N = 3", "diffusion K = 2, N = 1", "CTP 2 steps, N = 2"]
    assert all(list(by) == planned_by for by in probes.values())
    assert probes["CTP 1 step, N = 3, episode 1"]["CTP 2 steps, N = 2"]["probes"] == 3
    assert {"git_commit", "device", "date", "command"} <= set(result)
    bench.OUT.mkdir()
    (bench.OUT / "maze2d-umaze-v1.json").write_text(json.dumps(result))
    (bench.OUT / "maze2d-umaze-v1-again.json").write_text(json.dumps(result))
    bench.write_report()
    md = bench.REPORT.read_text()
    assert "## maze2d-umaze-v1\n" in md and f"### `{run}`" in md
    assert "## maze2d-umaze-v1 (`maze2d-umaze-v1-again.json`)\n" in md
    assert "Planned at the probed states only, no replay: CTP 2 steps, N = 2." in md
    rows = [line for line in md.splitlines() if line.startswith("| CTP 1 step, N = 3 | 1 | ")]
    row = rows[0]
    assert rows == [row, row]  # one per file
    assert "(differs)" not in row and f"| {again['normalized_score']:.1f} |" in row


def test_refuses_a_bad_setting_or_no_run(bench, tmp_path, monkeypatch, capsys, umaze_dataset):
    run = "maze2d-umaze-v1-tiny"
    train(tiny_config(3), umaze_dataset, tmp_path / "checkpoints" / run, progress=False)
    for args, message in (
        (["--runs", run, "--settings", "ctm:1"], "setting 'ctm:1' is not sampler:steps:candidates"),
        ([], "--runs: name at least one run folder"),
        (["--runs", run, "--probe-every", "0"], "--probe-every positive"),
        (["--runs", run, "--probe-settings", "heun:2:1"], "setting 'heun:2:1' is not"),
        (["--runs", run, "--name", "../x"], "--name '../x': use letters, digits"),
    ):
        argv = ["maze2d_choice.py", "--maze", "umaze", *args]
        monkeypatch.setattr(sys, "argv", argv)
        with pytest.raises(SystemExit) as exc:
            bench.main()
        assert exc.value.code == 2 and message in capsys.readouterr().err
    assert not bench.REPORT.exists()
